"""`_gather.gathered`: a per-row function whose `vmap` runs on the active rows only, in blocks, with
exact derivatives in every order of `jit`, `vmap`, `jvp`, `grad` and `jacrev` (`J @ t` from forward
mode; the batched form itself is a `custom_vmap`, which reverse mode could not go through).

The test function has a data-dependent `lax.while_loop` (as the diffrax integration has), which
reverse mode cannot differentiate directly; the reference computes the same values with a masked
`lax.scan` of fixed length, which it can."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaximpact._gather import gathered

N = 11
MAX_ITERS = 6


def _loop(active, diff, nondiff, *, forward):
    x, y = diff
    (n,) = nondiff

    def body(c):
        i, s = c
        return i + 1, s * x + y

    i, s = jax.lax.while_loop(
        lambda c: (c[0] < n) & active, body, (jnp.zeros((), jnp.int32), jnp.ones_like(x))
    )
    return (s, x * y), i


def _reference(active, diff, nondiff):
    x, y = diff
    (n,) = nondiff

    def body(c, _):
        i, s = c
        go = (i < n) & active
        return (jnp.where(go, i + 1, i), jnp.where(go, s * x + y, s)), None

    (i, s), _ = jax.lax.scan(body, (jnp.zeros((), jnp.int32), jnp.ones_like(x)), None, MAX_ITERS)
    return (s, x * y), i


def _data(seed=0):
    rng = np.random.default_rng(seed)
    x = jnp.asarray(rng.uniform(0.5, 1.0, N))
    y = jnp.asarray(rng.uniform(0.0, 1.0, N))
    n = jnp.asarray(rng.integers(1, MAX_ITERS, N), jnp.int32)
    active = jnp.asarray(rng.uniform(size=N) < 0.4)
    assert 0 < int(active.sum()) < N
    return active, x, y, n


G = gathered(_loop, chunk=4)  # 11 rows: three blocks, the last one padded


def _close(a, b, active):
    a, b = np.asarray(a), np.asarray(b)
    mask = np.asarray(active).reshape((-1,) + (1,) * (a.ndim - 1))
    np.testing.assert_allclose(np.where(mask, a, 0), np.where(mask, b, 0), rtol=1e-14, atol=1e-14)


def test_values_on_the_active_rows():
    active, x, y, n = _data()
    (s, p), i = jax.jit(jax.vmap(G))(active, (x, y), (n,))
    (s0, p0), i0 = jax.vmap(_reference)(active, (x, y), (n,))
    _close(s, s0, active)
    _close(p, p0, active)
    np.testing.assert_array_equal(np.where(active, i, 0), np.where(active, i0, 0))
    # an inactive row: the function's inactive value (1 here) in a block with active rows, zeros
    # where its block was skipped (two of the three blocks hold only inactive rows)
    rest = np.asarray(s)[~np.asarray(active)]
    assert np.all((rest == 0) | (rest == 1)) and np.sum(rest == 0) >= 4, rest
    # one row, unbatched: the function itself
    (s1, _), i1 = G(active[0] | True, (x[0], y[0]), (n[0],))
    (s2, _), i2 = _reference(True, (x[0], y[0]), (n[0],))
    assert float(s1) == pytest.approx(float(s2), rel=1e-15) and int(i1) == int(i2)


def test_no_active_row_runs_nothing():
    _, x, y, n = _data()
    (s, _), i = jax.jit(jax.vmap(G))(jnp.zeros(N, bool), (x, y), (n,))
    assert np.all(np.asarray(s) == 0) and np.all(np.asarray(i) == 0)


def _loss(f, x, y, active, n):
    (s, p), _ = jax.vmap(f)(active, (x, y), (n,))
    return jnp.sum(jnp.where(active, s + p**2, 0.0))


@pytest.mark.parametrize("mode", ["grad", "jvp", "jacfwd", "jit_grad"])
def test_derivatives_of_a_loss_over_the_batch(mode):
    # vmap inside the derivative: the batched form is differentiated through its J @ t
    active, x, y, n = _data(1)

    def loss(f):
        return lambda x: _loss(f, x, y, active, n)

    if mode == "grad":
        a, b = jax.grad(loss(G))(x), jax.grad(loss(_reference))(x)
    elif mode == "jit_grad":
        a, b = jax.jit(jax.grad(loss(G)))(x), jax.grad(loss(_reference))(x)
    elif mode == "jvp":
        a = jax.jvp(loss(G), (x,), (y,))[1]
        b = jax.jvp(loss(_reference), (x,), (y,))[1]
    else:
        a, b = jax.jacfwd(loss(G))(x), jax.jacfwd(loss(_reference))(x)
    np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-14)


def test_only_the_inputs_differentiated_get_a_jacobian():
    # in both inputs (every column), in neither (the derivative of a factor outside: no column)
    active, x, y, n = _data(4)
    a = jax.grad(lambda x, y: _loss(G, x, y, active, n), argnums=(0, 1))(x, y)
    b = jax.grad(lambda x, y: _loss(_reference, x, y, active, n), argnums=(0, 1))(x, y)
    for u, w in zip(a, b):
        np.testing.assert_allclose(u, w, rtol=1e-13, atol=1e-14)
    g = jax.grad(lambda z: z * _loss(G, x, y, active, n))(2.0)
    assert float(g) == pytest.approx(float(_loss(_reference, x, y, active, n)), rel=1e-14)


@pytest.mark.parametrize("mode", ["grad", "jacrev", "jacfwd", "grad_of_jit"])
def test_per_row_derivatives_under_vmap(mode):
    # the derivative inside vmap (per-row gradients), also through a jit that hides it
    active, x, y, n = _data(2)

    def s_of(f):
        return lambda x, a, y, n: f(a, (x, y), (n,))[0][0]

    ref = jax.vmap(jax.grad(s_of(_reference)))(x, active, y, n)
    if mode == "grad":
        got = jax.vmap(jax.grad(s_of(G)))(x, active, y, n)
    elif mode == "jacrev":
        got = jax.jit(jax.vmap(jax.jacrev(s_of(G))))(x, active, y, n)
    elif mode == "jacfwd":
        got = jax.vmap(jax.jacfwd(s_of(G)))(x, active, y, n)
    else:
        got = jax.vmap(jax.grad(jax.jit(s_of(G))))(x, active, y, n)
    _close(got, ref, active)
    # no derivative on the rows not computed
    assert np.all(np.asarray(got)[~np.asarray(active)] == 0)


def test_float32():
    active, x, y, n = _data(3)
    x32, y32 = x.astype(jnp.float32), y.astype(jnp.float32)
    (s, _), _ = jax.vmap(G)(active, (x32, y32), (n,))
    assert s.dtype == jnp.float32
    g = jax.grad(lambda x: _loss(G, x, y32, active, n))(x32)
    g0 = jax.grad(lambda x: _loss(_reference, x, y32, active, n))(x32)
    assert g.dtype == jnp.float32
    np.testing.assert_allclose(g, g0, rtol=1e-5)
