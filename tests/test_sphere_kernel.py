"""The sphere's own closed form (`jaximpact._sphere_kernel`, behind `sphere_rebound` and the sweep's
sphere rows): row for row the values and statuses of the general closed form of `solve`, its
elementary functions (polynomial sine, cosine and arctangent) to the dtype's rounding, the packing
of outputs bit for bit, and exact, NaN-free gradients at the regime switches.

Cost: each comparison is one vmapped call over every case (the rules mixed as a `RuleSpec`, whose
kind is data), so each side compiles once per contact dimension.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaximpact._observables as observables
from jaximpact import (
    OBSERVABLES,
    Ivanov,
    Newton,
    RuleSpec,
    SolveOptions,
    sphere_rebound,
)
from jaximpact._safe_math import pack
from jaximpact._solution import SCALAR_FIELDS
from jaximpact._sphere_kernel import atan2_deg, sincos_deg

jax.config.update("jax_enable_x64", True)

from helpers import RULE_CLASSES as RULES, tol  # noqa: E402


def _cases(rng, n):
    """Rows `(angle, speed, spin, mu, kind, coef, radius, mass, J / (m R^2))`: random impacts of every
    regime and rule (Ivanov's eta down to -1: still approaching), then the traps and invalid rows."""
    kind = rng.integers(0, 4, n)
    lo = np.where(kind == 3, -1.0, 0.0)
    speed = rng.uniform(0.5, 10.0, n)
    radius = rng.uniform(1e-3, 0.05, n)
    rows = np.stack(
        [
            rng.uniform(0.0, 90.0, n),
            speed,
            rng.uniform(-0.3, 0.3, n) * speed / radius,
            rng.uniform(0.0, 0.8, n),
            kind,
            rng.uniform(lo, 1.0),
            radius,
            rng.uniform(0.01, 2.0, n),
            rng.uniform(0.3, 0.7, n),
        ],
        axis=1,
    )
    base = [30.0, 3.0, 0.0, 0.3, 0, 0.7, 0.01, 0.05, 0.4]
    special = []
    for change in (
        {0: 0.0},  # head-on
        {0: 0.0, 2: 80.0},  # head-on with spin: the contact point slips
        {0: 90.0},  # grazing: no impact
        {0: 89.99},
        {1: 0.0},  # at rest: no impact
        {3: 0.0},  # mu = 0
        {5: 0.0},  # a coefficient of 0
        {4: 3, 5: 0.0},
        {4: 3, 5: -0.5},  # Ivanov's eta < 0: still approaching
        {4: 3, 0: 80.0, 5: -0.9},
        {2: -300.0},  # strong backspin: the contact point slips backwards
        {3: -0.1},  # invalid rows
        {3: np.nan},
        {5: 1.5},
        {4: 3, 5: -1.5},
        {7: -1.0},  # a body that is not > 0 (mass, radius, inertia): outside the domain
        {6: -0.01},
        {8: -0.4},
        {0: 120.0},  # outside the sphere's domain
        {1: -1.0},
        {0: np.nan},
        {2: np.inf},
    ):
        row = list(base)
        for i, x in change.items():
            row[i] = x
        special.append(row)
    # every rule on the special rows
    special = [r[:4] + [k] + r[5:] if r[4] == 0 else r for r in special for k in range(4)]
    return np.concatenate([rows, np.array(special)])


def _fields(o):
    sol = o.solution
    out = {q: o.get(q) for q in OBSERVABLES}
    out.update({f: getattr(sol, f) for f in SCALAR_FIELDS})
    out.update({f"coef_{k}": v for k, v in sol.coefficients.as_dict().items()})
    out["impulse"] = sol.impulse
    out["v_plus"] = sol.v_plus
    out["velocity"] = o.velocity
    out["spin"] = o.spin
    out["status"] = sol.status_code
    out["stuck"] = sol.stuck
    out["reversed"] = sol.reversed
    return out


def _run(cases, planar, kernel, monkeypatch):
    def row(a, s, w, mu, kind, coef, R, m, f):
        spin = w if planar else jnp.stack([0.4 * w, w, -0.3 * w])
        o = sphere_rebound(
            a,
            s,
            mu=mu,
            rule=RuleSpec(kind.astype(jnp.int32), coef),
            radius=R,
            mass=m,
            inertia=f * m * R * R,
            spin=spin,
            throw=False,
            options=SolveOptions(method="closed_form"),
        )
        return _fields(o)

    with monkeypatch.context() as mp:
        if not kernel:
            mp.setattr(observables, "_kernel_applies", lambda *args: False)
        out = jax.jit(jax.vmap(row))(*(jnp.asarray(c) for c in cases.T))
    return {k: np.array(v) for k, v in out.items()}


@pytest.mark.parametrize("planar", [True, False], ids=["planar", "3d"])
def test_kernel_equals_the_general_closed_form(planar, monkeypatch):
    cases = _cases(np.random.default_rng(12 + planar), 200)
    got = _run(cases, planar, True, monkeypatch)
    ref = _run(cases, planar, False, monkeypatch)
    np.testing.assert_array_equal(got["status"], ref["status"])
    np.testing.assert_array_equal(got["stuck"], ref["stuck"])
    np.testing.assert_array_equal(got["reversed"], ref["reversed"])
    # every regime, every outcome the statuses name
    codes = set(got["status"].tolist())
    # (a sphere's C is positive definite whenever its body is valid: no code 4)
    assert {0, 1, 2, 5, 6, 9, 11} <= codes, codes
    assert got["stuck"].sum() >= 20 and (~got["stuck"] & (got["status"] == 0)).sum() >= 20
    # An invalid row measures nothing: every observable NaN (the general path gave a rebound spin
    # of 0 there, `safe_sqrt` of NaN).
    invalid = ~np.isin(got["status"], (0, 1, 9, 10))
    assert invalid.sum() >= 20
    for q in OBSERVABLES:
        assert np.isnan(got[q][invalid]).all(), q
        ref[q][invalid] = np.nan
    for name, r in ref.items():
        if name in ("status", "stuck", "reversed"):
            continue
        g = got[name]
        np.testing.assert_array_equal(np.isnan(g), np.isnan(r), err_msg=name)
        # rounding of the same formulas (the sine and arctangent differ from libm's by an ulp),
        # relative to each column's scale: cancellation (tangential_cor near 0) is absolute
        scale = np.nanmax(np.abs(r), axis=0)
        atol = 1e-12 * float(np.max(scale))
        np.testing.assert_allclose(g, r, rtol=1e-11, atol=atol, err_msg=name)


def test_float32_kernel_matches_float64():
    rng = np.random.default_rng(7)
    n = 64
    args = (
        rng.uniform(1.0, 89.0, n),
        rng.uniform(0.5, 10.0, n),
        rng.uniform(-30.0, 30.0, n),
        rng.uniform(0.05, 0.8, n),
        rng.uniform(0.1, 0.95, n),
    )

    def row(a, s, w, mu, e):
        o = sphere_rebound(a, s, mu=mu, rule=Ivanov(e), spin=w, radius=0.02, mass=0.0027)
        return jnp.stack([o.get(q) for q in OBSERVABLES]), o.solution.status_code

    f = jax.jit(jax.vmap(lambda *x: row(*x)))
    v64, s64 = f(*(jnp.asarray(x) for x in args))
    v32, s32 = f(*(jnp.asarray(x, jnp.float32) for x in args))
    assert v32.dtype == jnp.float32
    np.testing.assert_array_equal(s32, s64)
    for j, q in enumerate(OBSERVABLES):
        ref = np.asarray(v64[:, j])
        atol = 1e-5 * float(np.max(np.abs(ref)))
        np.testing.assert_allclose(
            v32[:, j], ref, rtol=float(tol(np.float32, 10)), atol=atol, err_msg=q
        )


# --------------------------------------------------------------------------------------------------
# Elementary functions and the packing


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_sincos_and_atan2_to_rounding(dtype):
    eps = float(np.finfo(dtype).eps)
    a = np.linspace(0.0, 90.0, 20001)
    s, c = jax.jit(jax.vmap(sincos_deg))(jnp.asarray(a, dtype))
    assert s.dtype == dtype
    x = np.radians(a)  # float64 references (libm), within 1e-16 of the exact values
    # absolute error in units of eps: the function's value is at most 1
    assert np.max(np.abs(np.asarray(s, float) - np.sin(x))) <= 4 * eps
    assert np.max(np.abs(np.asarray(c, float) - np.cos(x))) <= 4 * eps
    ends = jax.vmap(sincos_deg)(jnp.asarray([0.0, 90.0], dtype))
    np.testing.assert_array_equal(np.asarray(ends), [[0.0, 1.0], [1.0, 0.0]])  # exactly
    rng = np.random.default_rng(3)
    y = np.abs(rng.normal(size=20000)) * 10.0 ** rng.uniform(-4, 4, 20000)
    xx = rng.normal(size=20000) * 10.0 ** rng.uniform(-4, 4, 20000)
    ang = jax.jit(jax.vmap(atan2_deg))(jnp.asarray(y, dtype), jnp.asarray(xx, dtype))
    ref = np.degrees(np.arctan2(y.astype(dtype).astype(float), xx.astype(dtype).astype(float)))
    assert np.max(np.abs(np.asarray(ang, float) - ref) / np.abs(ref)) <= 8 * eps
    special = jax.vmap(atan2_deg)(
        jnp.asarray([0.0, 1.0, 0.0, 1.0, 2.0], dtype),
        jnp.asarray([0.0, 0.0, -1.0, 1.0, 0.0], dtype),
    )
    np.testing.assert_allclose(special, [0.0, 90.0, 180.0, 45.0, 90.0], rtol=2 * eps, atol=0)


def test_elementary_derivatives():
    a = jnp.asarray([0.0, 10.0, 45.0, 60.0, 90.0])
    ds = jax.vmap(jax.grad(lambda x: sincos_deg(x)[0]))(a)
    dc = jax.vmap(jax.grad(lambda x: sincos_deg(x)[1]))(a)
    d = math.pi / 180
    np.testing.assert_allclose(ds, np.cos(np.radians(a)) * d, rtol=1e-14, atol=1e-17)
    np.testing.assert_allclose(dc, -np.sin(np.radians(a)) * d, rtol=1e-14, atol=1e-17)
    y, x = 0.3, -0.7
    gy, gx = jax.grad(atan2_deg, argnums=(0, 1))(y, x)
    r2 = x * x + y * y
    np.testing.assert_allclose([gy, gx], np.degrees([x / r2, -y / r2]), rtol=1e-14)
    assert np.all(np.isfinite(jax.grad(atan2_deg, argnums=(0, 1))(0.0, 0.0)))


def test_pack_is_the_identity_bit_for_bit():
    xs = jnp.asarray([-0.0, 0.0, np.nan, np.inf, -np.inf, 1e-310, -3.5, 1e308])
    ints = jnp.asarray([-128, 0, 1, 5, 127, -1, 3, 2], jnp.int8)
    bools = jnp.asarray([True, False] * 4)
    out = jax.jit(jax.vmap(pack))(xs, ints, bools)
    assert out[0].dtype == xs.dtype and out[1].dtype == jnp.int8 and out[2].dtype == jnp.bool_
    np.testing.assert_array_equal(np.asarray(out[0]).view(np.int64), np.asarray(xs).view(np.int64))
    np.testing.assert_array_equal(out[1], ints)
    np.testing.assert_array_equal(out[2], bools)
    assert jax.grad(lambda x: pack(x, 2.0 * x)[1])(1.5) == 2.0


def test_eager_pack_compiles_once_per_signature():
    # outside jit (an eager `vmap`, as a user's un-jitted sweep or the fit's statistics run it), a
    # second call of the same shapes reuses the compiled reduction
    compiles = []

    def listen(event, duration, **_):
        if event == "/jax/core/compile/backend_compile_duration":
            compiles.append(duration)

    f = jax.vmap(pack)
    x, y = jnp.linspace(0.0, 1.0, 5), jnp.arange(5)
    f(x, y)
    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        out = f(x, y)
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    np.testing.assert_array_equal(out[0], x)
    assert compiles == [], f"{len(compiles)} compiles on the second call"


# --------------------------------------------------------------------------------------------------
# Gradients at the regime switches and on the 3-D contact (finite differences)


def _observables_of(rule_cls, planar):
    def f(theta):
        angle, speed, spin, mu, coef = theta
        w = spin if planar else jnp.stack([0.5 * spin, spin, 0.2 * spin])
        o = sphere_rebound(
            angle, speed, mu=mu, rule=rule_cls(coef), spin=w, radius=0.02, mass=0.05, throw=False
        )
        return jnp.concatenate(
            [jnp.stack([o.get(q) for q in OBSERVABLES]), o.solution.impulse, o.velocity, o.spin]
        )

    return f


def _one_sided(f, theta, h):
    """Left and right difference quotients (columns: parameters)."""
    eye = np.eye(len(theta))
    cols_l, cols_r = [], []
    f0 = np.asarray(f(jnp.asarray(theta)))
    for i in range(len(theta)):
        cols_r.append((np.asarray(f(jnp.asarray(theta + h * eye[i]))) - f0) / h)
        cols_l.append((f0 - np.asarray(f(jnp.asarray(theta - h * eye[i])))) / h)
    return np.stack(cols_l, -1), np.stack(cols_r, -1)


@pytest.mark.parametrize("rule_cls", RULES, ids=lambda r: r.name)
def test_gradients_at_the_switches_are_one_sided_derivatives(rule_cls):
    """Stick exactly at the end of compression (tan a = mu k m, k m = 3.5 for a solid sphere) and
    exactly at the end (tan a = 3.5 mu (1 + e)), without spin: the gradient is finite, the same in
    forward and reverse mode, and equals one of the one-sided derivatives."""
    mu, e = 0.2, 0.6
    f = jax.jit(_observables_of(rule_cls, True))
    jf, jr = jax.jit(jax.jacfwd(f)), jax.jit(jax.jacrev(f))
    for tan in (3.5 * mu, 3.5 * mu * (1 + e)):
        theta = np.array([math.degrees(math.atan(tan)), 3.0, 0.0, mu, e])
        Jf, Jr = np.asarray(jf(jnp.asarray(theta))), np.asarray(jr(jnp.asarray(theta)))
        assert np.all(np.isfinite(Jf)) and np.all(np.isfinite(Jr))
        np.testing.assert_allclose(Jf, Jr, rtol=1e-10, atol=1e-12)
        left, right = _one_sided(f, theta, 1e-7)
        # one-sided quotients: truncation O(h), rounding up to a few eps |f| / h
        f0 = np.abs(np.asarray(f(jnp.asarray(theta))))[:, None]
        floor = 16 * np.finfo(float).eps * f0 / 1e-7
        diff = np.minimum(np.abs(Jf - left), np.abs(Jf - right))
        err = diff - 1e-5 * np.maximum(np.abs(left), np.abs(right)) - floor
        assert np.max(err) <= 0, (rule_cls, tan, np.unravel_index(np.argmax(err), err.shape))


@pytest.mark.parametrize("rule_cls", RULES, ids=lambda r: r.name)
def test_three_dimensional_gradients(rule_cls):
    """Spin about all three axes (the contact slips obliquely): forward and reverse mode equal
    central differences; and at the traps (head-on, grazing at exactly 90 degrees, mu = 0, a
    coefficient of 0) every derivative is finite."""
    f = jax.jit(_observables_of(rule_cls, False))
    jf, jr = jax.jit(jax.jacfwd(f)), jax.jit(jax.jacrev(f))
    h = 1e-6
    for theta in (
        [35.0, 3.0, 40.0, 0.3, 0.7],
        [12.0, 5.0, -90.0, 0.5, 0.4],
        [70.0, 2.0, 10.0, 0.1, 0.8],
    ):
        theta = np.array(theta)
        Jf, Jr = np.asarray(jf(jnp.asarray(theta))), np.asarray(jr(jnp.asarray(theta)))
        eye = np.eye(len(theta))
        fd = np.stack(
            [
                (
                    np.asarray(f(jnp.asarray(theta + h * eye[i])))
                    - np.asarray(f(jnp.asarray(theta - h * eye[i])))
                )
                / (2 * h)
                for i in range(len(theta))
            ],
            -1,
        )
        scale = np.max(np.abs(fd), axis=1, keepdims=True) + 1e-9
        assert np.max(np.abs(Jf - fd) / scale) < 1e-6, rule_cls
        np.testing.assert_allclose(Jf, Jr, rtol=1e-9, atol=1e-12 * float(np.max(scale)))
    traps = (
        [0.0, 3.0, 0.0, 0.3, 0.7],
        [90.0, 3.0, 0.0, 0.3, 0.7],
        [40.0, 3.0, 0.0, 0.0, 0.7],
        [40.0, 3.0, 0.0, 0.3, 0.0],
    )
    for theta in traps:
        Jf, Jr = jf(jnp.asarray(theta)), jr(jnp.asarray(theta))
        assert np.all(np.isfinite(Jf)) and np.all(np.isfinite(Jr)), (rule_cls, theta)


def test_errors_under_jit_carry_solves_messages():
    """`throw=True` under `jax.jit`: the kernel raises what `solve` raises, on every output."""
    f = jax.jit(
        lambda k: sphere_rebound(30.0, 1.0, mu=0.2, rule=Newton(k), radius=1.0, mass=1.0).normal_cor
    )
    assert float(f(0.5)) == pytest.approx(0.5, rel=1e-13)
    with pytest.raises(Exception) as info:
        jax.block_until_ready(f(1.5))
    assert "Newton's e, Poisson's kappa and Stronge's eta* must lie in [0, 1]" in str(info.value)
