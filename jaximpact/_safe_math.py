"""Arithmetic for the closed forms that stays exact and fused under `jit(vmap(...))` and its
derivatives: small-vector algebra written out in components, divisions and square roots whose untaken
branch never sees 0 (no `0 * inf = NaN` in reverse mode), reciprocals whose tangent reuses the stored
value, a row's validation stored once for every derivative loop (`cut_where`, `masked`), and `pack`,
which makes XLA's CPU backend compute several outputs in one loop.
"""

import functools

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from ._custom_types import Scalar

# --------------------------------------------------------------------------------------------------
# Small-vector algebra written out in components. Under `jax.vmap` a `C @ d`, `jnp.dot` or `jnp.sum`
# over the 2 or 3 components of a row becomes a batched `dot` or a reduction, which XLA does not fuse
# with the elementwise work around it: each writes an N-row intermediate to memory. Sums of products
# of the components are elementwise and fuse (issue 12).


def vdot(a: Float[Array, " k"], b: Float[Array, " k"]) -> Scalar:
    """`a . b` as a sum of component products."""
    out = a[0] * b[0]
    for i in range(1, a.shape[0]):
        out = out + a[i] * b[i]
    return out


def matvec(C: Float[Array, "k k"], x: Float[Array, " k"]) -> Float[Array, " k"]:
    """`C x` row by row as component sums."""
    return jnp.stack([vdot(C[i], x) for i in range(C.shape[0])])


def safe_norm(x: Float[Array, " k"]) -> Scalar:
    if x.shape[0] == 1:
        return jnp.abs(x[0])
    n2 = vdot(x, x)
    pos = n2 > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, n2, 1.0)), 0.0)


# Derivative rules for the quotient and the square root whose tangents do not reuse the primal
# result. XLA's CPU backend does not fuse a division or square root into more than one consumer: a
# result used by both the value and its derivative is written to memory between loops, and every
# loop then recomputes the cheap work it needs. `num / den` has the tangent
# `dnum (1 / den) - dden num / den^2`: two new quotients, each used once (and their transposes in
# reverse mode are products), so the gradient program fuses like the forward one (issue 12).


# --------------------------------------------------------------------------------------------------
# Gradient-safe primitives: the untaken branch of a `where` never sees 0 under a sqrt or a division,
# so reverse mode does not produce 0 * inf = NaN (jax-ml/jax#1052 and friends).


@jax.custom_jvp
def div(num: Scalar, den: Scalar) -> Scalar:
    """`num / den`, differentiated without reusing the quotient (above)."""
    return num / den


@div.defjvp
def _div_jvp(primals, tangents):
    num, den = primals
    dnum, dden = tangents
    return num / den, dnum * (1.0 / den) - dden * (num / (den * den))


@jax.custom_jvp
def sqrt(x: Scalar) -> Scalar:
    """`sqrt(x)` for `x > 0`, differentiated as `dx rsqrt(x) / 2` (no reuse of the root, above)."""
    return jnp.sqrt(x)


@sqrt.defjvp
def _sqrt_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    return jnp.sqrt(x), dx * (0.5 * jax.lax.rsqrt(x))


@jax.custom_jvp
def recip(x: Scalar) -> Scalar:
    """`1 / x`, differentiated as `-dx r^2` with the reciprocal `r` itself.

    The planar closed form divides by multiplying with reciprocals. A quotient's generic derivative
    adds divisions (`dnum / den` and `den^-2`: each an expensive operation that XLA's CPU backend keeps
    out of a loop that reads it more than once, so each becomes a loop of its own); here the tangent
    is two products with `r`, which a derivative program stores anyway (it feeds the value and the
    tangent), so the derivative adds no division at all (issue 12)."""
    return 1.0 / x


@recip.defjvp
def _recip_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    r = 1.0 / x
    return r, -dx * (r * r)


def safe_recip(den: Scalar, ok: Bool[Array, ""], fill=0.0) -> Scalar:
    return jnp.where(ok, recip(jnp.where(ok, den, 1.0)), fill)


def safe_sqrt(x: Scalar) -> Scalar:
    pos = x > 0
    return jnp.where(pos, sqrt(jnp.where(pos, x, 1.0)), 0.0)


def safe_div(num: Scalar, den: Scalar, ok: Bool[Array, ""], fill=0.0) -> Scalar:
    return jnp.where(ok, div(num, jnp.where(ok, den, 1.0)), fill)


def _stored(x):
    """`x`, as a value XLA's CPU backend computes into memory rather than into each consumer: a
    reduction (`_pack_impl`), which it counts as expensive and does not fuse into a loop that reads
    an element more than once (`optimization_barrier` is removed before fusion there). A division
    by a 1 it cannot fold does the same at the cost of a division per row."""
    if not jnp.issubdtype(x.dtype, jnp.floating):
        return x
    return _pack_impl(x)[0]


def row_code(invalid: Bool[Array, ""], no_impact: Bool[Array, ""], dtype) -> Scalar:
    """A row's flags as one number: 2 for invalid input, 1 for no impact, 0 for a row to solve."""
    return jnp.where(invalid, 2.0, jnp.where(no_impact, 1.0, 0.0)).astype(dtype)


def row_flags(code: Scalar) -> tuple[Bool[Array, ""], Bool[Array, ""]]:
    """`(invalid, no_impact)` from `row_code`'s number."""
    return code > 1.5, (code > 0.5) & (code < 1.5)


def _flags_in_memory(code: Scalar, stored: bool):
    """The flags of a derivative program's row, decoded from a number in memory.

    The flags depend on every input (the validation): a derivative program needs them in each of
    its loops (a tangent or cotangent is cut where a row is not solved), and XLA's CPU backend
    would recompute the whole validation in every one. Read from one number per row, each loop
    decodes it. `stored`: the number is already an output of the program's main loop (the end
    impulse's, `_closed_form._end_impulse`); otherwise it is stored here, by a loop of its own."""
    return row_flags(code if stored else _stored(code))


@functools.partial(jax.custom_jvp, nondiff_argnums=(2,))
def cut_where(x: Array, code: Scalar, stored: bool = False) -> Array:
    """`x`, with the derivative cut (a zero tangent, hence a zero cotangent) on a row that is not
    solved (`row_code` nonzero)."""
    return x


@cut_where.defjvp
def _cut_where_jvp(stored, primals, tangents):
    x, code = primals
    dx = tangents[0]
    inv, rest = _flags_in_memory(code, stored)
    return x, jnp.where(inv | rest, jnp.zeros_like(dx), dx)


@functools.partial(jax.custom_jvp, nondiff_argnums=(3,))
def masked(x: Array, at_rest: Array, code: Scalar, stored: bool = False) -> Array:
    """An output of a row: NaN if its input is invalid, `at_rest` if it is no impact, else `x`
    (`row_code`'s number `code`)."""
    inv, rest = row_flags(code)
    return jnp.where(inv, jnp.asarray(jnp.nan, x.dtype), jnp.where(rest, at_rest, x))


@masked.defjvp
def _masked_jvp(stored, primals, tangents):
    x, at_rest, code = primals
    dx, drest = tangents[0], tangents[1]
    inv, rest = _flags_in_memory(code, stored)
    zero = jnp.zeros_like(dx)
    # The value from the flags in memory too: a derivative program reads it in its tangent loops (a
    # loss's derivative multiplies the tangent by the value), which would otherwise redo the
    # validation for every element of every tangent (issue 12).
    value = jnp.where(inv, jnp.asarray(jnp.nan, x.dtype), jnp.where(rest, at_rest, x))
    return value, jnp.where(inv, zero, jnp.where(rest, drest, dx))


def _select_stack(xs):
    """`jnp.stack(xs)` of scalars as selects between broadcasts: elementwise, with no branch."""
    idx = jax.lax.iota(jnp.int32, len(xs))
    out = jnp.broadcast_to(xs[-1], (len(xs),))
    for i in range(len(xs) - 2, -1, -1):
        out = jnp.where(idx == i, xs[i], out)
    return out


@jax.custom_jvp
def stack(*xs):
    """`jnp.stack(xs)` of a row's scalar outputs; its derivative stacks by selects.

    Under `vmap` a stack is a concatenation along the row's components, which XLA's CPU backend
    emits inside a loop as a branch on the component: the loop that combines a derivative's
    tangents (several per row under `jax.jacfwd`) cannot be vectorised then. By selects each element
    computes every component's tangent and keeps one, without a branch (the value too, which a
    derivative program reads from memory)."""
    return jnp.stack(xs)


@stack.defjvp
def _stack_jvp(primals, tangents):
    return _select_stack(primals), _select_stack(tangents)


def _pack_impl(*xs):
    # A reduction over a padded axis of two: XLA's CPU backend emits one loop for all the outputs
    # of a variadic reduce (its other operations get one loop per output array). The padding is
    # the reduction's identity (-0.0 for addition, exact for every value including -0.0; 0 or
    # False for integers and booleans), so each output equals its input bit for bit.
    inits = tuple(
        jnp.asarray(-0.0, x.dtype)
        if jnp.issubdtype(x.dtype, jnp.floating)
        else jnp.zeros((), x.dtype)
        for x in xs
    )
    arrs = tuple(jnp.stack([x, i]) for x, i in zip(xs, inits))
    return tuple(jax.lax.reduce(arrs, inits, _combine, (0,)))


def _combine(a, b):
    # One function for every call: `lax.reduce` caches the reduction's jaxpr by this function, so an
    # eager `pack` (outside `jit`) compiles once per signature, not at every call (a closure here
    # recompiled it each time: 910 compiles of the test suite).
    return tuple(ai | bi if ai.dtype == jnp.bool_ else ai + bi for ai, bi in zip(a, b))


@jax.custom_jvp
def pack(*xs):
    """The scalars `xs` unchanged, computed by one loop under `jit(vmap(...))` (see
    `_pack_impl`); differentiated as the identity."""
    return _pack_impl(*xs)


@pack.defjvp
def _pack_jvp(primals, tangents):
    return pack(*primals), tuple(tangents)
