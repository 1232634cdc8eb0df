"""The closed form as one fused kernel (issue 12): what the compiled programs contain, the derivative
rules of the quotient, the reciprocal and the square root, and the derivatives of a batch with rows that are not
solved.

Speed is measured in `benchmarks/`, never here; these tests check the structure that makes it (no
batched small-matrix `dot`, no integrator loop, no library call in the planar and sphere programs)
and that the rules that make the gradient program cheaper keep it exact.
"""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaximpact as ji
from jaximpact._safe_math import div, recip, safe_div, safe_recip, safe_sqrt, sqrt

jax.config.update("jax_enable_x64", True)


def _planar_batch(n, seed=0, dtype=np.float64):
    rng = np.random.default_rng(seed)
    K = rng.uniform(1.0, 3.5, n)
    cnn = rng.uniform(0.5, 2.0, n)
    c = rng.uniform(-0.6, 0.6, n) * np.sqrt(K * cnn)
    C = np.stack([np.stack([K, c], -1), np.stack([c, cnn], -1)], -2)
    v = np.stack([rng.normal(size=n), -rng.uniform(0.1, 2.0, n)], -1)
    mu = rng.uniform(0.05, 1.0, n)
    e = rng.uniform(0.1, 0.9, n)
    return tuple(jnp.asarray(x, dtype) for x in (C, v, mu, e))


def _entry(hlo: str) -> str:
    return hlo[hlo.index("ENTRY") :]


def _top_level(hlo: str) -> dict:
    ops: dict = {}
    for op in re.findall(r"= \S+ (\w[\w-]*)\(", _entry(hlo)):
        ops[op] = ops.get(op, 0) + 1
    return ops


@pytest.mark.parametrize("rule", [ji.Newton, ji.Poisson, ji.Stronge, ji.Ivanov])
def test_planar_program_is_elementwise(rule):
    """`jit(vmap(solve))` on planar contacts: a few fused loops, no `dot`, no `while` (the integrator
    is not built for planar inputs), no library call."""

    def f(C, v, mu, e):
        return ji.solve(C, v, mu=mu, rule=rule(e), throw=False).impulse

    hlo = jax.jit(jax.vmap(f)).lower(*_planar_batch(64)).compile().as_text()
    ops = _top_level(hlo)
    assert "dot" not in ops, ops
    assert "custom-call" not in hlo and "custom_call_target" not in hlo
    assert " while(" not in hlo
    assert ops.get("fusion", 0) <= 6, ops


def test_sphere_program_is_elementwise():
    def f(a, s, mu, e, w):
        r = ji.sphere_rebound(
            a, s, mu=mu, rule=ji.Newton(e), spin=w, throw=False, radius=0.02, mass=0.0027
        )
        return tuple(r.get(k) for k in ji.OBSERVABLES)

    x = tuple(jnp.linspace(lo, hi, 64) for lo, hi in ((0, 85), (1, 10), (0.05, 0.8), (0.2, 0.9)))
    hlo = jax.jit(jax.vmap(f)).lower(*x, jnp.linspace(-200, 200, 64)).compile().as_text()
    ops = _top_level(hlo)
    assert "dot" not in ops, ops
    assert " while(" not in hlo


def test_frictionless_3d_program_has_no_integrator():
    def f(C, v, e):
        return ji.solve(C, v, mu=None, rule=ji.Newton(e), throw=False).impulse

    C = jnp.broadcast_to(jnp.diag(jnp.asarray([2.0, 2.0, 1.0])), (8, 3, 3))
    v = jnp.broadcast_to(jnp.asarray([0.3, 0.1, -1.0]), (8, 3))
    hlo = jax.jit(jax.vmap(f)).lower(C, v, jnp.full(8, 0.5)).compile().as_text()
    assert " while(" not in hlo
    assert "dot" not in _top_level(hlo)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_div_and_sqrt_rules_match_finite_differences(dtype):
    rng = np.random.default_rng(3)
    for _ in range(10):
        a, b = (jnp.asarray(x, dtype) for x in rng.uniform(0.3, 3.0, 2))
        h = jnp.asarray(1e-3 if dtype == jnp.float32 else 1e-6, dtype)
        tol = 2e-2 if dtype == jnp.float32 else 1e-8
        g = jax.grad(div, argnums=(0, 1))(a, b)
        fd_a = (div(a + h, b) - div(a - h, b)) / (2 * h)
        fd_b = (div(a, b + h) - div(a, b - h)) / (2 * h)
        np.testing.assert_allclose(g, (fd_a, fd_b), rtol=tol)
        np.testing.assert_allclose(g, (1 / b, -a / b**2), rtol=8 * jnp.finfo(dtype).eps)
        t = jax.jvp(sqrt, (a,), (jnp.ones_like(a),))[1]
        np.testing.assert_allclose(t, 0.5 / jnp.sqrt(a), rtol=8 * jnp.finfo(dtype).eps)
        fd = (sqrt(a + h) - sqrt(a - h)) / (2 * h)
        np.testing.assert_allclose(jax.grad(sqrt)(a), fd, rtol=tol)
        # the reciprocal: -1 / b^2 (from the reciprocal itself), in both modes
        np.testing.assert_allclose(jax.grad(recip)(b), -1 / b**2, rtol=8 * jnp.finfo(dtype).eps)
        t = jax.jvp(recip, (b,), (jnp.ones_like(b),))[1]
        np.testing.assert_allclose(t, -1 / b**2, rtol=8 * jnp.finfo(dtype).eps)
        fd = (recip(b + h) - recip(b - h)) / (2 * h)
        np.testing.assert_allclose(jax.grad(recip)(b), fd, rtol=tol)


def test_safe_division_and_root_gradients_are_finite_on_the_untaken_branch():
    # the untaken branch (den = 0, x <= 0) gives a zero derivative, never NaN (both modes)
    f = lambda n, d: safe_div(n, d, d != 0, 0.0)  # noqa: E731
    assert np.all(np.isfinite(jax.grad(f, argnums=(0, 1))(1.0, 0.0)))
    assert np.isfinite(jax.jvp(lambda d: f(1.0, d), (0.0,), (1.0,))[1])
    g = lambda d: safe_recip(d, d != 0, 0.0)  # noqa: E731
    assert jax.grad(g)(0.0) == 0.0
    assert jax.jvp(g, (0.0,), (1.0,))[1] == 0.0
    for x in (0.0, -1.0):
        assert jax.grad(safe_sqrt)(x) == 0.0
        assert jax.jvp(safe_sqrt, (x,), (1.0,))[1] == 0.0


def test_batch_gradient_with_unsolved_rows_is_that_of_the_solved_rows():
    """Invalid rows (NaN or infinite input, a C that is not positive definite) and rows without an impact are
    solved on their data as given (no stand-ins); their derivatives are cut at both ends, so the
    gradient of a batch loss over shared parameters is finite and equals that over the solved rows
    alone, in reverse and forward mode."""
    C, v, mu, e = _planar_batch(12, seed=7)
    C = C.at[0, 0, 0].set(jnp.nan)  # nonfinite input
    C = C.at[1].set(jnp.asarray([[1.0, 2.0], [2.0, 1.0]]))  # not positive definite
    v = v.at[2, 1].set(0.4)  # separating: no impact
    C = C.at[3, 1, 1].set(
        jnp.inf
    )  # nonfinite input (in C: s v of an infinite v has a NaN d/ds anyway)
    good = np.arange(12) >= 4

    def loss(theta, C, v):
        sol = jax.vmap(
            lambda C, v: ji.solve(
                C, theta[2] * v, mu=theta[0], rule=ji.Newton(theta[1]), throw=False
            )
        )(C, v)
        I = jnp.where(jnp.isfinite(sol.impulse), sol.impulse, 0.0)
        return jnp.sum(I * I) + jnp.sum(jnp.where(jnp.isfinite(sol.v_plus), sol.v_plus, 0.0))

    theta = jnp.asarray([0.4, 0.6, 1.1])
    # jitted: eagerly, each operation of the loss and its derivatives is a program of its own
    grad, jacfwd = jax.jit(jax.grad(loss)), jax.jit(jax.jacfwd(loss))
    g_all = grad(theta, C, v)
    g_fwd = jacfwd(theta, C, v)
    g_good = grad(theta, C[good], v[good])
    # the no-impact row contributes v_plus = s v (its derivative in s), the others nothing
    g_rest = grad(theta, C[2:3], v[2:3])
    assert np.all(np.isfinite(g_all)) and np.all(np.isfinite(g_fwd))
    np.testing.assert_allclose(g_all, g_good + g_rest, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(g_fwd, g_all, rtol=1e-10, atol=1e-12)
    status = jax.vmap(
        lambda C, v: ji.solve(C, v, mu=0.4, rule=ji.Newton(0.6), throw=False).status_code
    )(C, v)
    names = [ji.status_name(s) for s in np.asarray(status)[:4]]
    assert names == ["nonfinite_input", "c_not_positive_definite", "no_impact", "nonfinite_input"]


def test_float32_planar_matches_float64():
    C, v, mu, e = _planar_batch(256, seed=11)

    def f(C, v, mu, e):
        return ji.solve(C, v, mu=mu, rule=ji.Newton(e), throw=False).impulse

    I64 = jax.jit(jax.vmap(f))(C, v, mu, e)
    I32 = jax.jit(jax.vmap(f))(*(x.astype(jnp.float32) for x in (C, v, mu, e)))
    assert I32.dtype == jnp.float32
    # float32 rounding of a closed form of O(1) data: a few hundred ulps at most
    np.testing.assert_allclose(I32, I64, rtol=0, atol=500 * np.finfo(np.float32).eps)
