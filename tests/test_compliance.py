"""The compliant contact (`jaximpact/_compliance.py`): its limits, an independent scipy integration of
the same equations, the scaling invariance, energy, float32, gradients and validation.

Tolerances are multiples of the solve's `rtol` (float64 default 1e-10, float32 1e-6). Every batch has
`N` rows so that each jitted function compiles once.
"""

import functools

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import jaximpact as ji
from jaximpact._compliance import (
    CompliantStatus,
    HertzMindlin,
    LinearSpring,
    _solve_arrays,
    compliant_sphere_rebound,
    default_compliant_tolerances,
    mindlin_ratio,
    solve_compliant,
)

N = 8
RTOL64 = default_compliant_tolerances(jnp.float64)["rtol"]
RTOL32 = default_compliant_tolerances(jnp.float32)["rtol"]
SPHERE = np.diag([3.5, 1.0])  # a solid sphere on a plane, m = 1, R = 1: (t, n)


@functools.cache
def batched(dim: int, dtype=jnp.float64):
    """The solve jitted and vmapped over (C, v, mu, kappa, exponent, eta): one compilation per
    (dim, dtype), both laws (the private array entry point that `solve_compliant` calls)."""

    def one(C, v, mu, kappa, exponent, eta):
        return _solve_arrays(C, v, mu, kappa, exponent, eta, throw=False, **DEFAULTS)

    return jax.jit(jax.vmap(one))


DEFAULTS = dict(rtol=None, atol=None, solver=None, max_steps=4096, max_phases=8, adjoint=None)


def embed(C, v):
    """A planar contact `(t, n)` as a spatial one `(t1, t2, n)` with `t2` uncoupled and at rest: the
    same outcome, and every batch then shares one compiled 3-D solve."""
    C, v = np.asarray(C, float), np.asarray(v, float)
    if C.shape[-1] == 3:
        return C, v
    C3 = np.zeros(C.shape[:-2] + (3, 3))
    C3[..., 0, 0], C3[..., 0, 2], C3[..., 2, 0], C3[..., 2, 2] = (
        C[..., 0, 0], C[..., 0, 1], C[..., 1, 0], C[..., 1, 1],
    )  # fmt: skip
    C3[..., 1, 1] = C[..., 0, 0]
    v3 = np.stack([v[..., 0], np.zeros_like(v[..., 0]), v[..., 1]], axis=-1)
    return C3, v3


def run(exponent, C, v, mu, kappa, eta, dtype=jnp.float64):
    """One batch of N contacts (planar ones embedded in 3-D); planar results are returned in `(t, n)`."""
    planar = np.shape(v)[-1] == 2
    C, v = embed(C, v)
    mu, kappa, ex, eta = (
        np.broadcast_to(np.asarray(x, float), (N,)) for x in (mu, kappa, exponent, eta)
    )
    C = np.broadcast_to(C, (N, 3, 3))
    v = np.broadcast_to(v, (N, 3))
    args = [jnp.asarray(x, dtype) for x in (C, v, mu, kappa, ex, eta)]
    sol = batched(3, dtype)(*args)
    if planar:
        sol = eqx.tree_at(
            lambda s: (s.impulse, s.v_plus), sol, (sol.impulse[:, ::2], sol.v_plus[:, ::2])
        )
    return sol


@functools.cache
def rigid_batched():
    return jax.jit(jax.vmap(lambda C, v, mu, eta: ji.solve(C, v, mu=mu, rule=ji.Stronge(eta))))


def assert_close(x, ref, tol):
    """`|x - ref| <= tol` elementwise (`tol` broadcast), with the worst offender in the message."""
    x, ref = np.asarray(x), np.asarray(ref)
    err = np.abs(x - ref) - np.broadcast_to(tol, x.shape)
    assert np.all(err <= 0), f"max excess {err.max():.3g}\n{x}\n{ref}"


def planar_v(angle_deg, spin_ratio=0.0):
    a = np.deg2rad(np.asarray(angle_deg, float))
    return np.stack([np.sin(a) - spin_ratio * np.cos(a), -np.cos(a)], axis=-1)


# --------------------------------------------------------------------------------------------------
# An independent reference: the same equations integrated in dimensional units with scipy (DOP853),
# one solve_ivp per phase with terminal events, in plain numpy.


def reference(C, v, mu, kappa, eta, m, k=1.0, rtol=1e-12):
    C = np.asarray(C, float)
    v = np.asarray(v, float)
    D = len(v)
    # a start closer to first touch than the library's (1e-5 of its time scale)
    U = -v[-1]
    dstar = ((m + 1) * U * U / (2 * k * C[-1, -1])) ** (1 / (m + 1))
    t0 = 1e-7 * dstar / U
    vt = v[:-1]

    def Fn(d, unload, dp):
        if unload:
            return k * eta ** (-2 * m) * max(d - dp, 0.0) ** m
        return k * max(d, 0.0) ** m

    def kt(d, unload, dp):
        # kappa times the slope of the current branch of F_n
        if unload:
            return kappa * m * k * eta ** (-2 * m) * max(d - dp, 0.0) ** (m - 1)
        return kappa * m * k * max(d, 0.0) ** (m - 1)

    def force(y, ph, dp):
        d, q = y[D], y[D + 1 :]
        fn = Fn(d, ph >= 2, dp)
        if ph in (1, 3):
            return mu * fn * q / np.linalg.norm(q), fn
        return (q if ph == 0 else -kt(d, True, dp) * q), fn

    def rhs(t, y, ph, dp):
        V = v + C @ y[:D]
        ft, fn = force(y, ph, dp)
        Vt = V[:-1]
        if ph == 0:
            dq = -kt(y[D], False, dp) * Vt
        elif ph == 2:
            dq = Vt
        else:
            e = y[D + 1 :] / np.linalg.norm(y[D + 1 :])
            k_t = kt(y[D], ph >= 2, dp)
            # the library's floor on the relaxation length mu F_n / k_t of e: 1e-6 delta*
            tau = 1e-6 * dstar
            rate = k_t / (mu * fn + tau * k_t) if k_t > 0 else 1 / tau
            dq = -rate * (Vt - e * (e @ Vt))
        return np.concatenate([ft, [fn], [-V[-1]], dq])

    def slip_rate(y, ph, dp):
        # lambda of the slip phase: d xi/dt = V_tau + lambda e; stick where it falls to 0
        V = v + C @ y[:D]
        d = y[D]
        e = y[D + 1 :] / np.linalg.norm(y[D + 1 :])
        if ph == 1:
            dfn = m * k * d ** (m - 1) * (-V[-1])
            return -(V[:-1] @ e) - mu * dfn / kt(d, False, dp)
        # on the unloading branch F_n / k_t = (d - dp) / (kappa m)
        return -(V[:-1] @ e) - mu * (-V[-1]) / (kappa * m)

    def events(ph, dp):
        def trans(t, y, *_):
            ft, fn = force(y, ph, dp)
            if ph == 0:
                return np.linalg.norm(ft) / fn - mu
            if ph == 2:
                return np.linalg.norm(ft) - mu * fn
            return -slip_rate(y, ph, dp) if mu > 0 else -1.0

        def end(t, y, *_):
            if ph < 2:
                return (v + C @ y[:D])[-1]
            return dp - y[D]

        for f in (trans, end):
            f.terminal, f.direction = True, 1
        return [trans, end]

    s = t0
    fn0 = k * (U * t0) ** m
    stick = kappa * np.linalg.norm(vt) < mu * U
    if stick:
        q = -kappa * fn0 * vt / U
        ft = q
    else:
        q = -vt / np.linalg.norm(vt)
        ft = mu * fn0 * q
    y = np.concatenate([np.append(ft, fn0) * t0 / (m + 1), [U * t0], q])
    ph, dp, transitions = (0 if stick else 1), 0.0, 0
    scale = (m + 1) * U / (2 * C[-1, -1])
    fscale = k * dstar**m
    for _ in range(40):
        qscale = {0: fscale, 2: dstar}.get(ph, 1.0)
        atol = np.concatenate([np.full(D, scale), [dstar], np.full(D - 1, qscale)])
        sol = solve_ivp(
            rhs, (s, s + 100 * dstar / U), y, method="DOP853", args=(ph, dp),
            events=events(ph, dp), rtol=rtol, atol=atol * rtol * 1e-2,
        )  # fmt: skip
        hit = [len(t) > 0 for t in sol.t_events]
        assert any(hit), (
            f"reference: a phase without an event ({ph}, {sol.message}, {s}, {sol.t[-1]}, {y})"
        )
        which = int(np.argmin([t[0] if len(t) else np.inf for t in sol.t_events]))
        s, y = sol.t_events[which][0], sol.y_events[which][0]
        ft, fn = force(y, ph, dp)
        if which == 1 and ph >= 2:
            break
        if which == 1:
            dp = (1 - eta * eta) * y[D]
            new = ph + 2
        else:
            new = ph - 1 if ph in (1, 3) else ph + 1
            transitions += 1
        if new == 0:
            q = ft
        elif new == 2:
            q = -ft / kt(y[D], True, dp)
        else:
            q = ft / np.linalg.norm(ft)
        y = np.concatenate([y[: D + 1], q])
        ph = new
    impulse = y[:D]
    return impulse, v + C @ impulse, transitions


# --------------------------------------------------------------------------------------------------
# Limits


@pytest.mark.parametrize("exponent", [1.5, 1.0])
def test_gross_sliding_is_the_rigid_result(exponent):
    # large angles slide throughout: the rigid Stronge result exactly, for any kappa
    angles = np.linspace(62.0, 85.0, N)
    mu = np.linspace(0.05, 0.25, N)
    eta = np.linspace(0.4, 1.0, N)
    kappa = np.linspace(0.6, 1.3, N)
    v = planar_v(angles)
    # coupled C too: constant slip direction in a planar contact
    C = np.array([[3.5, 0.3], [0.3, 1.2]])
    for CC in (SPHERE, C):
        sol = run(exponent, CC, v, mu, kappa, eta)
        assert np.all(np.asarray(sol.status._value) == 0)
        assert np.all(np.asarray(sol.num_transitions) == 0)
        assert not np.any(np.asarray(sol.start_stick))
        # the rigid planar closed form (a program of its own that compiles in about a second; the
        # 3-D rigid solve of the embedded contact, which could integrate, took two minutes)
        rigid = rigid_batched()(
            jnp.asarray(np.broadcast_to(CC, (N, 2, 2))), jnp.asarray(v), mu, jnp.asarray(eta)
        )
        np.testing.assert_allclose(
            np.asarray(sol.impulse), np.asarray(rigid.impulse), rtol=0, atol=100 * RTOL64
        )


@pytest.mark.parametrize("exponent", [1.5, 1.0])
def test_no_friction_or_no_tangential_stiffness_leaves_v_t(exponent):
    v = planar_v(np.linspace(3.0, 80.0, N))
    # mu = 0, any kappa; kappa = 0 (and tiny), any mu: the sphere's tangential velocity is unchanged
    for mu, kappa, tol in ((0.0, 0.9, 0.0), (0.4, 0.0, 0.0), (0.4, 1e-9, 1e-7)):
        sol = run(exponent, SPHERE, v, mu, kappa, 0.8)
        assert np.all(np.asarray(sol.status._value) == 0)
        dv = np.asarray(sol.v_plus[:, 0]) - v[:, 0]
        assert np.max(np.abs(dv)) <= tol + 10 * RTOL64
        # the normal outcome is Stronge's: V_n+ = eta* |V_n-| for an uncoupled C
        np.testing.assert_allclose(np.asarray(sol.v_plus[:, 1]), -0.8 * v[:, 1], rtol=100 * RTOL64)


# --------------------------------------------------------------------------------------------------
# Against scipy


def _cases_planar():
    rng = np.random.default_rng(14)
    angles = np.concatenate([[4.0, 12.0, 25.0, 40.0], rng.uniform(2.0, 60.0, N - 4)])
    spin = np.concatenate([[0.0, 0.0, 0.0, 0.0], rng.uniform(-0.5, 0.5, N - 4)])
    mu = np.concatenate([[0.3, 0.3, 0.5, 0.4], rng.uniform(0.1, 0.6, N - 4)])
    kappa = np.concatenate([[0.8, 0.8, 0.9, 1.0], rng.uniform(0.5, 1.2, N - 4)])
    eta = np.concatenate([[1.0, 0.7, 1.0, 0.9], rng.uniform(0.4, 1.0, N - 4)])
    return planar_v(angles, spin), mu, kappa, eta


@pytest.mark.parametrize("exponent", [1.5, 1.0])
def test_against_scipy_planar(exponent):
    v, mu, kappa, eta = _cases_planar()
    sol = run(exponent, SPHERE, v, mu, kappa, eta)
    assert np.all(np.asarray(sol.status._value) == 0)
    reversed_ = 0
    for r in range(N):
        I_ref, V_ref, n_ref = reference(SPHERE, v[r], mu[r], kappa[r], eta[r], exponent)
        I = np.asarray(sol.impulse[r])
        # relative to the impulse: 10 rtol (measured: at most 4.6e-10, 4.6 rtol, with Dopri5)
        assert_close(I, I_ref, 10 * RTOL64 * np.linalg.norm(I_ref))
        assert int(sol.num_transitions[r]) == n_ref
        reversed_ += int(np.sign(V_ref[0]) == -np.sign(v[r, 0]))
    # the tangential spring reverses the contact point's tangential velocity in some of them
    assert reversed_ >= 1


def test_against_scipy_3d_and_coupled():
    rng = np.random.default_rng(7)
    Cs, vs, mus, ks, etas = [], [], [], [], []
    for _ in range(N):
        A = rng.normal(size=(3, 3)) * 0.3
        C = np.diag([3.5, 2.5, 1.0]) + A @ A.T
        a = np.deg2rad(rng.uniform(10, 50))
        phi = rng.uniform(0, 2 * np.pi)
        vs.append(np.array([np.sin(a) * np.cos(phi), np.sin(a) * np.sin(phi), -np.cos(a)]))
        Cs.append(C)
        mus.append(rng.uniform(0.2, 0.6))
        ks.append(rng.uniform(0.6, 1.2))
        etas.append(rng.uniform(0.6, 1.0))
    sol = run(1.5, np.stack(Cs), np.stack(vs), mus, ks, etas)
    ok = np.asarray(sol.status._value) == 0
    assert np.all(ok), np.asarray(sol.status._value)
    for r in range(N):
        I_ref, _, n_ref = reference(Cs[r], vs[r], mus[r], ks[r], etas[r], 1.5)
        I = np.asarray(sol.impulse[r])
        assert_close(I, I_ref, 10 * RTOL64 * np.linalg.norm(I_ref))


def test_invariance_elastic_hertz():
    # the outcome of the elastic Hertz contact depends on neither Young's modulus, nor the radius,
    # nor the speed: the scaled solve makes it exact to rounding (a sphere of mass m: C = SPHERE / m;
    # E and R enter only k, which the solve never sees) ...
    speed = np.geomspace(0.1, 30.0, N)
    m = np.geomspace(1e-3, 10.0, N)
    v = speed[:, None] * planar_v(20.0)
    kappa = float(mindlin_ratio(0.25))
    sol = run(1.5, SPHERE[None] / m[:, None, None], v, 0.3, kappa, 1.0)
    V = np.asarray(sol.v_plus) / speed[:, None]
    assert_close(V, V[0], 10 * RTOL64)
    # ... and the dimensional scipy reference, run with other stiffnesses and speeds, agrees
    for k, U in ((1.0, 1.0), (3e4, 0.02), (1e-3, 50.0)):
        _, V_ref, _ = reference(SPHERE, U * planar_v(20.0), 0.3, kappa, 1.0, 1.5, k=k)
        assert_close(V_ref / U, V[0], 100 * RTOL64)


def test_energy_never_increases():
    rng = np.random.default_rng(3)
    v = planar_v(rng.uniform(0.0, 85.0, N), rng.uniform(-1.0, 1.0, N))
    for exponent in (1.5, 1.0):
        sol = run(
            exponent,
            SPHERE,
            v,
            rng.uniform(0, 1, N),
            rng.uniform(0, 1.4, N),
            rng.uniform(0.05, 1, N),
        )
        assert np.all(np.asarray(sol.status._value) == 0)
        T = 0.5 * np.einsum("bi,ij,bj->b", v, np.linalg.inv(SPHERE), v)
        assert np.all(np.asarray(sol.energy_change) <= 10 * RTOL64 * T)


def test_float32_matches_float64():
    v, mu, kappa, eta = _cases_planar()
    s64 = run(1.5, SPHERE, v, mu, kappa, eta)
    s32 = run(1.5, SPHERE, v, mu, kappa, eta, dtype=jnp.float32)
    assert s32.impulse.dtype == jnp.float32
    assert np.all(np.asarray(s32.status._value) == 0)
    np.testing.assert_array_equal(np.asarray(s32.num_transitions), np.asarray(s64.num_transitions))
    scale = np.linalg.norm(np.asarray(s64.impulse), axis=1, keepdims=True)
    assert_close(s32.impulse, s64.impulse, 100 * RTOL32 * scale)


# --------------------------------------------------------------------------------------------------
# Gradients


MASS, RADIUS, SPEED, ANGLE = 0.05, 0.01, 2.0, 25.0


def _outcome(theta, dtype, adjoint=None):
    # the public API end to end: the sphere's rebound, the Poisson ratio through HertzMindlin
    mu, eta, nu = theta[0], theta[1], theta[2]
    out = compliant_sphere_rebound(
        jnp.asarray(ANGLE, dtype),
        jnp.asarray(SPEED, dtype),
        mu=mu,
        compliance=HertzMindlin(poisson_ratio=nu),
        rule=ji.Stronge(eta),
        radius=jnp.asarray(RADIUS, dtype),
        mass=jnp.asarray(MASS, dtype),
        throw=False,
        adjoint=adjoint,
    )
    return out.solution.v_plus, out


THETA = (0.35, 0.85, 0.25)  # mu, eta*, nu: stick, slip, stick (two transitions)


def _reverse(dtype):
    theta = jnp.asarray(THETA, dtype)
    return jax.jit(jax.jacrev(lambda t: _outcome(t, dtype), has_aux=True))(theta)


def test_sphere_rebound_and_gradients():
    J_rev, out = _reverse(jnp.float64)
    assert np.all(np.isfinite(np.asarray(J_rev)))
    # the same contact as a batch of the 3-D solve: values, and central differences in mu, eta, nu
    # (truncation h^2 ~ 1e-10, rounding ~ 10 rtol / h ~ 1e-4)
    h = 1e-5
    th = np.asarray(THETA) + np.concatenate([np.eye(3), -np.eye(3), np.zeros((2, 3))]) * h
    v = SPEED * planar_v(ANGLE)
    sol = run(1.5, SPHERE / MASS, v, th[:, 0], np.asarray(mindlin_ratio(th[:, 2])), th[:, 1])
    n = np.asarray(sol.num_transitions)
    assert n[0] >= 2 and np.all(n == n[0])  # stick and slip, no change of sequence within h
    vp = np.asarray(sol.v_plus)
    assert_close(out.solution.v_plus, vp[-1], 10 * RTOL64 * SPEED)
    J_fd = (vp[:3] - vp[3:6]).T / (2 * h)
    # The gradient of the solve converges more slowly than its values (the Mindlin stiffness's
    # sqrt(delta) has an infinite derivative where the contact closes and opens): measured 1e-5
    # relative at rtol 1e-10 (the exact d V_n+ / d mu is 0; the gradient gives 8e-6).
    np.testing.assert_allclose(np.asarray(J_rev), J_fd, rtol=1e-3, atol=1e-4 * SPEED)
    # the observables, by the definitions of sphere_rebound (centre velocity v = v_contact + R w y)
    v_c = np.asarray(out.velocity)
    np.testing.assert_allclose(float(out.normal_cor), -v_c[2] / v[1], rtol=1e-12)
    np.testing.assert_allclose(float(out.tangential_cor), v_c[0] / v[0], rtol=1e-12)
    w_y = float(out.spin[1])
    np.testing.assert_allclose(v_c[0] - RADIUS * w_y, vp[-1, 0], rtol=1e-8)


@pytest.mark.slow
def test_gradients_forward_mode_and_float32():
    J_rev, _ = _reverse(jnp.float64)
    theta = jnp.asarray(THETA)
    J_fwd = jax.jit(jax.jacfwd(lambda t: _outcome(t, jnp.float64, dfx.ForwardMode())[0]))(theta)
    np.testing.assert_allclose(np.asarray(J_fwd), np.asarray(J_rev), rtol=1e-6, atol=1e-6)
    # float32: finite through the same stick/slip sequence, and near the float64 gradient
    J32, out32 = _reverse(jnp.float32)
    assert int(out32.solution.num_transitions) >= 2
    assert np.all(np.isfinite(np.asarray(J32)))
    scale = np.max(np.abs(np.asarray(J_rev)))
    assert_close(J32, J_rev, 1e-2 * scale)


# --------------------------------------------------------------------------------------------------
# The laws and validation


def test_mindlin_ratio():
    for nu in (-0.5, 0.0, 0.25, 0.5):
        expected = 2 * (1 - nu) / (2 - nu)
        np.testing.assert_allclose(float(HertzMindlin(poisson_ratio=nu).stiffness_ratio), expected)
        same = HertzMindlin(poisson_ratio=nu, plane_poisson_ratio=nu)
        np.testing.assert_allclose(float(same.stiffness_ratio), expected)
        both = HertzMindlin(nu, nu, young_modulus=2e11, plane_young_modulus=2e11)
        np.testing.assert_allclose(float(both.stiffness_ratio), expected)
    # two materials, from E* and G* directly: alumina (370 GPa, 0.22) on glass (63 GPa, 0.2)
    E1, n1, E2, n2 = 370e9, 0.22, 63e9, 0.2
    Es = 1 / ((1 - n1**2) / E1 + (1 - n2**2) / E2)
    G1, G2 = E1 / (2 * (1 + n1)), E2 / (2 * (1 + n2))
    Gs = 1 / ((2 - n1) / G1 + (2 - n2) / G2)
    hm = HertzMindlin(n1, n2, young_modulus=E1, plane_young_modulus=E2)
    np.testing.assert_allclose(float(hm.stiffness_ratio), 4 * Gs / Es, rtol=1e-14)
    # a very stiff plane is the rigid one
    stiff = HertzMindlin(n1, n2, young_modulus=E1, plane_young_modulus=E1 * 1e12)
    np.testing.assert_allclose(float(stiff.stiffness_ratio), float(mindlin_ratio(n1)), rtol=1e-10)
    assert float(HertzMindlin.from_stiffness_ratio(0.7).stiffness_ratio) == 0.7
    assert float(LinearSpring(0.5).stiffness_ratio) == 0.5


def test_validation_and_refused_rules():
    with pytest.raises(ValueError, match="Poisson ratios"):
        HertzMindlin(poisson_ratio=0.6)
    with pytest.raises(ValueError, match="exactly one"):
        HertzMindlin()
    with pytest.raises(ValueError, match=">= 0"):
        LinearSpring(-1.0)
    with pytest.raises(ValueError, match="both young_modulus"):
        HertzMindlin(0.3, young_modulus=1e9, plane_poisson_ratio=0.2)
    hm = HertzMindlin(poisson_ratio=0.3)
    v = jnp.array([0.3, -1.0])
    for rule in (ji.Newton(0.8), ji.Poisson(0.8), ji.Ivanov(0.8)):
        with pytest.raises(ValueError, match=r"Stronge\(eta\)"):
            solve_compliant(SPHERE, v, mu=0.3, compliance=hm, rule=rule)
    with pytest.raises(ValueError, match="eta"):
        solve_compliant(SPHERE, v, mu=0.3, compliance=hm, rule=ji.Stronge(0.0))
    with pytest.raises(ValueError, match="invalid"):
        solve_compliant(SPHERE, v, mu=-0.1, compliance=hm, rule=ji.Stronge(0.9))


def test_status_rows():
    v = np.tile(planar_v(30.0), (N, 1))
    v[1, 1] = 0.5  # separating
    mu = np.full(N, 0.3)
    mu[2] = -1.0  # invalid
    sol = run(1.5, SPHERE, v, mu, 0.8, 0.9)
    codes = np.asarray(sol.status._value)
    assert ji.STATUS_NAMES  # the rigid names are unchanged
    names = [CompliantStatus.successful, CompliantStatus.no_impact, CompliantStatus.invalid_input]
    expect = [int(np.asarray(n._value)) for n in names]  # pyright: ignore
    assert codes[0] == expect[0] and codes[1] == expect[1] and codes[2] == expect[2]
    assert np.all(np.asarray(sol.impulse[1]) == 0)
    assert np.all(codes[3:] == 0)


def test_compliance_from_name():
    hm = ji.compliance_from_name("Hertz_Mindlin", poisson_ratio=0.23)
    assert isinstance(hm, ji.HertzMindlin)
    np.testing.assert_allclose(
        float(hm.stiffness_ratio), 2 * (1 - 0.23) / (2 - 0.23), rtol=1e-14, atol=0
    )
    given = ji.compliance_from_name("hertz-mindlin", stiffness_ratio=0.8)
    assert float(given.stiffness_ratio) == 0.8
    spring = ji.compliance_from_name("linear-spring", stiffness_ratio=0.5)
    assert isinstance(spring, ji.LinearSpring)
    assert set(ji.COMPLIANCE_NAMES) == {"hertz-mindlin", "linear-spring"}
    with pytest.raises(ValueError, match="needs a Poisson ratio"):
        ji.compliance_from_name("hertz-mindlin")
    with pytest.raises(ValueError, match="not both"):
        ji.compliance_from_name("hertz-mindlin", poisson_ratio=0.2, stiffness_ratio=0.8)
    with pytest.raises(ValueError, match="not a Poisson ratio"):
        ji.compliance_from_name("linear-spring", poisson_ratio=0.2)
    with pytest.raises(ValueError, match="needs a stiffness ratio"):
        ji.compliance_from_name("linear-spring")
    with pytest.raises(ValueError, match="unknown compliance 'hertz'"):
        ji.compliance_from_name("hertz", poisson_ratio=0.2)
