"""A per-row computation that, under `jax.vmap`, runs on the rows that need it only.

The loop-free slip-angle solve flags a few rows (about 1 in 100 random turning contacts) as hard; the
diffrax integration solves those. Written per row and vmapped, the integration's while loop would
run over the whole batch (every loop iteration costs every row, and the loop runs as long as the
slowest row): the hard rows of a 10,000-row batch would cost as much as integrating all of them.
`gathered` wraps such a per-row function so that its batched form gathers the rows marked `active`
into padded blocks of `chunk` rows, runs the function on the blocks that hold any (a `lax.cond` per
block skips the others), and scatters the results back.

A `jax.custom_batching.custom_vmap` gives the batched form; it is not reverse-differentiable, and
forward mode through it works only where `vmap` is applied inside the derivative. So the
derivatives do not go through it: a `jax.custom_jvp` gives the function's tangent as `J @ t`, with
the Jacobian `J` of the active rows computed in forward mode (by the same gathered batching)
whenever a derivative is taken. `J @ t` is linear, so reverse mode transposes it; every order of
`jit`, `vmap`, `jvp`, `grad` and `jacrev` works and gathers.

The same derivative serves the integrated path of `method="ode"` (and of the default method where
it integrates every turning row) without the gathering (`chunk=None`): there reverse mode
transposes the forward-mode Jacobian instead of differentiating the integration backwards, a
program half the size of diffrax's `RecursiveCheckpointAdjoint` (measured: the reverse-mode batch
program of 64 rows compiles in 30 s of CPU time instead of 58 s, and runs in 17 ms instead of 70 ms;
the gradient benchmark's loss in three parameters over 300 rows costs 4.9 forward evaluations
instead of 9.3).
"""

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree


def _zeros_like_shape(s):
    return jnp.zeros(s.shape, s.dtype)


def _batched_rule(per_row: Callable, chunk: int):
    """The vmap rule of `per_row(active, diff, nondiff)`: the active rows in blocks of `chunk`."""

    def rule(axis_size, in_batched, active, diff, nondiff):
        n = axis_size

        def full(x, b):
            return x if b else jnp.broadcast_to(x, (n,) + jnp.shape(x))

        active = full(active, in_batched[0])
        diff = jax.tree_util.tree_map(full, diff, in_batched[1])
        nondiff = jax.tree_util.tree_map(full, nondiff, in_batched[2])
        k = max(1, min(chunk, n))
        nb = -(-n // k)
        m = nb * k
        # Active rows first (a stable sort keeps their order); padding rows are copies of row 0,
        # inactive.
        order = jnp.argsort(jnp.logical_not(active).astype(jnp.int8), stable=True)
        count = jnp.sum(active.astype(jnp.int32))
        pad = jnp.zeros((m - n,), order.dtype)
        idx = jnp.concatenate([order, pad])
        act = jnp.concatenate([active[order], jnp.zeros((m - n,), bool)]).reshape(nb, k)

        def blocks_of(x):
            return x[idx].reshape((nb, k) + x.shape[1:])

        d_blocks = jax.tree_util.tree_map(blocks_of, diff)
        nd_blocks = jax.tree_util.tree_map(blocks_of, nondiff)
        # One trace of the batched function (for an integration, tracing costs seconds), evaluated
        # inside the branch; its output shapes give the skipped branch's zeros.
        closed, shapes = jax.make_jaxpr(jax.vmap(per_row), return_shape=True)(
            act[0],
            jax.tree_util.tree_map(lambda x: x[0], d_blocks),
            jax.tree_util.tree_map(lambda x: x[0], nd_blocks),
        )
        out_tree = jax.tree_util.tree_structure(shapes)

        def batched(a, d, nd):
            leaves = jax.tree_util.tree_leaves((a, d, nd))
            outs = jax.core.eval_jaxpr(closed.jaxpr, closed.consts, *leaves)
            return jax.tree_util.tree_unflatten(out_tree, outs)

        def block(xs):
            i, a, d, nd = xs
            # The predicate is one value for the batch (a real branch, not a select): the blocks
            # past the last active row cost nothing.
            return jax.lax.cond(
                i * k < count,
                lambda: batched(a, d, nd),
                lambda: jax.tree_util.tree_map(_zeros_like_shape, shapes),
            )

        out = jax.lax.map(block, (jnp.arange(nb), act, d_blocks, nd_blocks))

        def scatter(y):
            y = y.reshape((m,) + y.shape[2:])[:n]
            return jnp.zeros_like(y).at[order].set(y, unique_indices=True)

        out = jax.tree_util.tree_map(scatter, out)
        return out, jax.tree_util.tree_map(lambda _: True, out)

    return rule


def _custom_vmapped(per_row: Callable, chunk: int) -> Callable:
    f = jax.custom_batching.custom_vmap(per_row)
    f.def_vmap(_batched_rule(per_row, chunk))
    return f


def _float0_zeros(x):
    return np.zeros(jnp.shape(x), dtype=jax.dtypes.float0)


def gathered(fn: Callable, *, chunk: int | None = 64) -> Callable:
    """`fn(active, diff, nondiff) -> (out, aux)` for one row, run under `jax.vmap` on the rows
    with `active` true only (module docstring).

    **Arguments:**

    - `fn`: the per-row function. `active` is a boolean scalar (on an inactive row `fn` must return
        finite values; they are not used), `diff` a pytree of floating arrays (the inputs it is
        differentiated in), `nondiff` a pytree of arrays it is not (integers, flags); `out` is a
        pytree of floating arrays, `aux` of integer or boolean arrays. `fn` must be
        forward-differentiable in `diff` (`jax.jvp`) when called with `forward=True`, and is called
        with `forward=False` otherwise (e.g. to pick a diffrax adjoint).
    - `chunk`: rows per block (static); `None`: no gathering (the batched form is `fn`'s own
        `vmap`, every row in it), only the derivative by forward mode below.

    **Returns:**

    A function of the same arguments and results. Under `vmap` an inactive row holds zeros where
    its block had no active row (the function is not run there) and `fn`'s inactive value
    otherwise; unbatched, `fn`'s value. Its derivative in
    `diff` is exact on active rows (forward mode through `fn`) and zero on inactive ones.
    """

    def value(active, diff, nondiff):
        return fn(active, diff, nondiff, forward=False)

    def value_and_jacobian(mask: tuple[bool, ...]):
        """The values and the Jacobian in the leaves of `diff` that `mask` marks (those with a
        tangent that is not a symbolic zero: the inputs being differentiated)."""

        def vj(active, diff, nondiff):
            leaves, treedef = jax.tree_util.tree_flatten(diff)
            picked = [x for x, m in zip(leaves, mask) if m]
            flat, unravel = ravel_pytree(picked)
            eye = jnp.eye(flat.shape[0], dtype=flat.dtype)

            def along(t):
                parts = iter(unravel(t))
                tl = [next(parts) if m else jnp.zeros_like(x) for x, m in zip(leaves, mask)]
                return jax.jvp(
                    lambda d: fn(active, d, nondiff, forward=True),
                    (diff,),
                    (jax.tree_util.tree_unflatten(treedef, tl),),
                    has_aux=True,
                )

            # vmap over the basis: the primal does not depend on the tangent, computed once
            out, tout, aux = jax.vmap(along)(eye)
            out = jax.tree_util.tree_map(lambda y: y[0], out)
            aux = jax.tree_util.tree_map(lambda y: y[0], aux)
            # no derivative on inactive rows, nor of a value that is not finite (p_stick is inf
            # where slip does not stop): a NaN there would meet a zero cotangent and make a NaN
            jac = jax.tree_util.tree_map(
                lambda J, y: jnp.where(active & jnp.isfinite(y), J, jnp.zeros_like(J)), tout, out
            )
            return out, jac, aux

        return vj

    def wrap(g):
        return g if chunk is None else _custom_vmapped(g, chunk)

    fast = wrap(value)

    @jax.custom_jvp
    def f(active, diff, nondiff):
        return fast(active, diff, nondiff)

    def f_jvp(primals, tangents):
        active, diff, nondiff = primals
        leaves = jax.tree_util.tree_leaves(diff)
        t_leaves = jax.tree_util.tree_leaves(tangents[1], is_leaf=_is_symbolic_zero)
        mask = tuple(not _is_symbolic_zero(t) for t in t_leaves)
        if not any(mask):
            out, aux = fast(active, diff, nondiff)
            tout = jax.tree_util.tree_map(jnp.zeros_like, out)
        else:
            fast_jac = wrap(value_and_jacobian(mask))
            out, jac, aux = fast_jac(active, diff, nondiff)
            # the tangents of the picked leaves in the order `vj` ravelled their basis
            t, _ = ravel_pytree([t.astype(x.dtype) for t, x, m in zip(t_leaves, leaves, mask) if m])
            tout = jax.tree_util.tree_map(lambda J: jnp.tensordot(t, J, axes=1), jac)
        return (out, aux), (tout, jax.tree_util.tree_map(_float0_zeros, aux))

    # symbolic zeros: only the inputs being differentiated get a column of the Jacobian (a fit in
    # `mu` and the rule's coefficient: two forward-mode passes through the integration, not 14)
    f.defjvp(f_jvp, symbolic_zeros=True)

    def call(active, diff, nondiff) -> Any:
        return f(jnp.asarray(active), diff, nondiff)

    return call


def _is_symbolic_zero(x) -> bool:
    return isinstance(x, jax.custom_derivatives.SymbolicZero)
