"""Closed-form phases: stick and resumed-slip directions, reversal, the energetic rules' anchors,
and the reductions the paper proves for a constant slip direction. Exact: 1e-12 in float64."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import ROD_C, ROD_V, random_spd

import jaximpact as ji
from jaximpact._closed_form import blocks, resume_direction, stick_possible


def test_resume_direction_satisfies_condition_3_6():
    rng = np.random.default_rng(3)
    Cs = jnp.asarray(np.stack([random_spd(rng) for _ in range(400)]))
    mus = jnp.asarray(rng.uniform(0.0, 1.0, 400))

    def one(C, mu):
        bl = blocks(C)
        possible = stick_possible(bl, mu)
        theta0 = resume_direction(bl, mu, possible)
        b = C @ jnp.concatenate([-mu * theta0, jnp.ones(1)])
        return possible, theta0, b[:2]

    possible, theta0, bt = jax.jit(jax.vmap(one))(Cs, mus)
    sel = ~np.asarray(possible)
    assert sel.sum() > 50
    theta0, bt = np.asarray(theta0)[sel], np.asarray(bt)[sel]
    lam = np.sum(bt * theta0, axis=1)
    np.testing.assert_allclose(np.linalg.norm(theta0, axis=1), 1.0, atol=1e-13)
    assert np.all(lam > 0)  # |V_tau| grows
    np.testing.assert_allclose(bt, lam[:, None] * theta0, atol=1e-12)  # d theta / dp = 0


def test_stick_condition_trap_2():
    # stick iff |K^-1 c| <= mu; then s = C^-1 n and dV_n/dp = 1/s_n = C_nn - c K^-1 c
    rng = np.random.default_rng(4)
    for _ in range(50):
        C = random_spd(rng)
        K, c = C[:2, :2], C[:2, 2]
        r = np.linalg.norm(np.linalg.solve(K, c))
        s = np.linalg.solve(C, [0, 0, 1.0])
        bl = blocks(jnp.asarray(C))
        assert bool(stick_possible(bl, r * 1.001)) and not bool(stick_possible(bl, r * 0.999))
        assert abs(float(bl.schur) - 1 / s[2]) < 1e-12
        np.testing.assert_allclose(-np.asarray(bl.kinv_c), s[:2] / s[2], atol=1e-12)


def test_planar_slip_reversal():
    # stick impossible (|c / K| = 0.8 > mu = 0.3) and slip decelerating: V_t passes through 0 and slip
    # resumes in the opposite direction, theta0 = sign(c).
    C = jnp.array([[1.0, 0.8], [0.8, 1.0]])
    v = jnp.array([-0.5, -1.0])
    mu = 0.3
    sol = ji.solve(C, v, mu=mu, rule=ji.Poisson(0.9))
    # phase 1: theta = -1, d = (mu, 1), b = C d = (0.3 + 0.8, 0.24 + 1) -> V_t rises at 1.1
    assert abs(float(sol.p_stick) - 0.5 / 1.1) < 1e-12
    assert bool(sol.reversed) and not bool(sol.stuck)
    assert float(sol.v_plus[0]) > 0  # slip reversed
    # after reversal d = (-mu, 1): b = (-0.3 + 0.8, -0.24 + 1)
    p_s = 0.5 / 1.1
    vn_s = -1.0 + 1.24 * p_s
    p1 = p_s - vn_s / 0.76
    assert abs(float(sol.p_compression) - p1) < 1e-12
    assert abs(float(sol.p_end) - 1.9 * p1) < 1e-12


def test_planar_slip_reversal_theta0_is_not_the_previous_direction():
    C = jnp.array([[1.0, 0.8], [0.8, 1.0]])
    sol = ji.solve(C, jnp.array([0.0, -1.0]), mu=0.3, rule=ji.Newton(0.5))
    # no initial slip: slip starts along theta0 = sign(c) = +1 (docs/PAPER_NOTES.md, trap 4)
    assert float(sol.v_plus[0]) > 0
    assert float(sol.p_stick) == 0.0


@pytest.mark.parametrize("rule_cls", [ji.Newton, ji.Poisson, ji.Stronge])
def test_constant_direction_kappa_e_eta_star_coincide(rule_cls):
    # Section 3.1 / docs/PAPER_NOTES.md, trap 9: with a constant slip direction kappa = e = eta*; eta differs.
    C = jnp.array([[3.5, 0.0], [0.0, 1.0]])  # a solid sphere on a plane, per unit mass
    v = jnp.array([2.0, -1.0])
    sol = ji.solve(C, v, mu=0.1, rule=rule_cls(0.7))
    assert not bool(sol.stuck) and np.isnan(float(sol.p_stick))
    co = sol.coefficients
    for x in (co.newton, co.poisson, co.stronge):
        assert abs(float(x) - 0.7) < 1e-12
    assert abs(float(co.ivanov) - 0.7) > 1e-3


def test_ivanov_reduces_to_4_8_for_constant_direction():
    # (4.8): eta = -(V+, I') / (V-, I'), I' = n - mu theta-
    C = jnp.array([[2.0, 0.4], [0.4, 1.0]])
    v = jnp.array([3.0, -1.0])
    mu = 0.2
    for eta in (-0.6, 0.0, 0.3, 0.9):
        sol = ji.solve(C, v, mu=mu, rule=ji.Ivanov(eta))
        assert np.isnan(float(sol.p_stick))  # slip throughout
        Ip = jnp.array([-mu, 1.0])
        eta48 = -float(sol.v_plus @ Ip) / float(v @ Ip)
        assert abs(eta48 - eta) < 1e-12
        assert abs(float(sol.coefficients.ivanov) - eta) < 1e-12
        # T0 on the extended path at alpha0 (4.6)
        alpha0 = -float(v @ Ip) / float(Ip @ C @ Ip)
        assert abs(float(sol.p_min_energy) - alpha0) < 1e-12


@pytest.mark.parametrize(
    "rule,anchor",
    [
        (ji.Stronge(0.0), "p_compression"),
        (ji.Ivanov(0.0), "p_min_energy"),
        (ji.Newton(0.0), "p_compression"),
        (ji.Poisson(0.0), "p_compression"),
    ],
)
def test_zero_coefficient_ends_at_the_anchor(rule, anchor):
    # docs/PAPER_NOTES.md, trap 8: the target is touched, not crossed
    for C, v, mu in [
        (ROD_C, ROD_V, 1.0),
        (jnp.array([[2.0, 0.4], [0.4, 1.0]]), jnp.array([3.0, -1.0]), 0.2),
    ]:
        sol = ji.solve(C, v, mu=mu, rule=rule)
        assert abs(float(sol.p_end) - float(getattr(sol, anchor))) < 1e-14


def test_energy_minimum_beyond_end_gives_negative_eta():
    # docs/PAPER_NOTES.md, trap 7: grazing slip, Newton ends long before I0: the outcome's eta is negative
    C = jnp.array([[2.0, 0.4], [0.4, 1.0]])
    v = jnp.array([3.0, -0.05])
    sol = ji.solve(C, v, mu=0.2, rule=ji.Newton(0.5))
    assert float(sol.p_min_energy) > float(sol.p_end)
    assert float(sol.coefficients.ivanov) < 0


def test_stick_exactly_at_end_of_compression_trap_10():
    C = ROD_C
    v = jnp.array([1.0, -1.0])  # slip stops at p = 1/7 where V_n = -1 + 7/7 = 0
    for rule in (ji.Newton(0.5), ji.Poisson(0.5), ji.Stronge(0.5), ji.Ivanov(0.5)):
        sol = ji.solve(C, v, mu=1.0, rule=rule)
        assert abs(float(sol.p_stick) - 1 / 7) < 1e-15
        assert abs(float(sol.p_compression) - 1 / 7) < 1e-15
        # results continuous across the coincidence: nudge v_t both ways
        lo = ji.solve(C, v.at[0].set(1.0 - 1e-9), mu=1.0, rule=rule)
        hi = ji.solve(C, v.at[0].set(1.0 + 1e-9), mu=1.0, rule=rule)
        for s in (lo, hi):
            np.testing.assert_allclose(s.impulse, sol.impulse, atol=1e-8)


def test_frictionless_closed_form():
    C = jnp.array([[2.0, 0.3, 0.4], [0.3, 1.5, -0.2], [0.4, -0.2, 1.0]])
    v = jnp.array([0.5, -0.4, -1.0])
    for e in (0.0, 0.5, 1.0):
        sol = ji.solve(C, v, mu=None, rule=ji.Newton(e))
        p1 = 1.0 / 1.0  # V_n = -1 + C_nn p
        assert abs(float(sol.p_compression) - p1) < 1e-15
        assert abs(float(sol.p_end) - (1 + e) * p1) < 1e-15
        # without friction all four definitions coincide (section 4)
        for x in sol.coefficients.as_dict().values():
            assert abs(float(x) - e) < 1e-12
        assert abs(float(sol.energy_change) + 0.5 * (1 - e**2) * p1) < 1e-15


def test_vmapped_closed_form_float32():
    C = ROD_C.astype(jnp.float32)
    v = ROD_V.astype(jnp.float32)
    f = jax.vmap(lambda e: ji.solve(C, v, mu=jnp.float32(1.0), rule=ji.Newton(e)))
    sol = f(jnp.array([0.8, 0.5], jnp.float32))
    assert sol.p_end.dtype == jnp.float32
    eps = np.finfo(np.float32).eps
    assert abs(float(sol.p_end[0]) - 27 / 35) < 16 * eps
    assert abs(float(sol.energy_change[0]) - 9 / 175) < 64 * eps


def _newton_rows():
    """Planar contacts `(K, c, cnn, vt, vn, mu, coefficient)` on every path of Newton's rule (slip throughout,
    stick, reversal, the end on either phase) and at its traps: no initial slip, `mu = 0`, `e = 0`,
    grazing, no coupling, and slip stopping exactly at the end of compression (`vt = (mu K - c) / b_n`
    with `V_n- = -1`, trap 10)."""
    rng = np.random.default_rng(12)
    n = 200
    K = rng.uniform(1.0, 3.5, n)
    cnn = rng.uniform(0.5, 2.0, n)
    c = rng.uniform(-0.6, 0.6, n) * np.sqrt(K * cnn)
    vt = rng.normal(size=n)
    vn = -rng.uniform(0.1, 2.0, n)
    mu = rng.uniform(0.05, 1.0, n)
    e = rng.uniform(0.0, 1.0, n)
    rows = [np.stack([K, c, cnn, vt, vn, mu, e], axis=1)]
    traps = [
        (3.0, 0.4, 1.2, 0.0, -1.0, 0.5, 0.6),  # no initial slip, stick possible
        (3.0, 0.4, 1.2, 0.0, -1.0, 0.1, 0.6),  # no initial slip, slip starts
        (3.0, 0.4, 1.2, 0.7, -1.0, 0.0, 0.6),  # mu = 0
        (3.0, 0.4, 1.2, 0.7, -1.0, 0.5, 0.0),  # e = 0
        (3.0, 0.4, 1.2, 0.7, -1e-9, 0.5, 0.6),  # grazing
        (3.0, 0.0, 1.2, 0.7, -1.0, 0.5, 0.6),  # no coupling
        (3.0, 0.4, 1.2, -2.0, -1.0, 2.0, 0.6),  # stick from the start of phase 2
        # Poisson's end exactly where slip stops: kappa = p_stick / p1 - 1 (stop 2 / 1.9, p1 1 / 1.08)
        (3.5, 0.2, 1.2, 2.0, -1.0, 0.6, (2.0 / 1.9) * 1.08 - 1.0),
    ]
    for K_, c_, cnn_, mu_ in ((3.5, 0.2, 1.0, 0.5), (2.0, -0.3, 1.5, 0.8), (3.0, -0.5, 2.0, 1.0)):
        traps.append((K_, c_, cnn_, (mu_ * K_ - c_) / (cnn_ - mu_ * c_), -1.0, mu_, 0.7))
    rows.append(np.asarray(traps))
    return np.concatenate(rows)


@pytest.mark.parametrize("kind", [0, 1], ids=["newton", "poisson"])
def test_end_impulse_derivative_is_the_generic_one(kind):
    # `_end_impulse` (the planar end impulse under Newton's or Poisson's rule, whose derivative is
    # written out by hand and computed in one loop) against the generic derivative of the same
    # formulas, in forward and reverse mode, with every input differentiated and with a subset (the
    # others symbolic zeros): equal to rounding, and finite at every trap.
    from jaximpact._closed_form import _end_impulse, _end_lin, _Lin

    def generic(*x):
        return jnp.stack(_end_lin(kind, *x, *([_Lin({})] * 7))[0])

    def custom(*x):
        # a row to solve (flags 0): the Jacobian is not cut
        return jnp.stack(_end_impulse(kind, *x, jnp.zeros((), x[0].dtype))[:2])

    def jacobians(x):
        args = tuple(x)
        allargs = tuple(range(7))
        sub = lambda f: lambda vt, vn, mu, e: f(*args[:3], vt, vn, mu, e)  # noqa: E731
        # the coefficient alone and V_n- alone: under Newton's rule one of them is differentiated
        # through the other's columns (`_end_impulse_jvp`)
        only_e = lambda f: lambda e: f(*args[:6], e)  # noqa: E731
        only_vn = lambda f: lambda vn: f(*args[:4], vn, *args[5:])  # noqa: E731
        return (
            jnp.stack(jax.jacfwd(generic, allargs)(*args), -1),
            jnp.stack(jax.jacfwd(custom, allargs)(*args), -1),
            jnp.stack(jax.jacrev(custom, allargs)(*args), -1),
            jnp.stack(jax.jacfwd(sub(custom), (0, 1, 2, 3))(*args[3:]), -1),
            jnp.stack(jax.jacrev(sub(custom), (0, 1, 2, 3))(*args[3:]), -1),
            jnp.stack(
                [jax.jacfwd(only_vn(custom))(args[4]), jax.jacfwd(only_e(custom))(args[6])], -1
            ),
            jnp.stack(
                [jax.jacrev(only_vn(custom))(args[4]), jax.jacrev(only_e(custom))(args[6])], -1
            ),
            generic(*args),
            custom(*args),
        )

    X = jnp.asarray(_newton_rows())
    J, Jf, Jr, Jsf, Jsr, J1f, J1r, I, I_custom = (
        np.asarray(a) for a in jax.jit(jax.vmap(jacobians))(X)
    )
    assert np.all(np.isfinite(J)) and np.all(np.isfinite(I))
    np.testing.assert_array_equal(I_custom, I)  # the same value
    scale = np.max(np.abs(J), axis=(1, 2), keepdims=True)  # per row

    def close(got, want, s):
        err = np.abs(got - want) / (np.abs(want) + s)
        assert np.max(err) <= 1e-12, (np.max(err), np.argwhere(err > 1e-12)[:5])

    for got in (Jf, Jr):
        close(got, J, scale)
    for got in (Jsf, Jsr):
        close(got, J[..., 3:], scale)
    for got in (J1f, J1r):
        close(got, J[..., 4::2], scale)
