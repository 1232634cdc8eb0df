"""The integrated 3-D slip phase against an independent high-accuracy integration (scipy DOP853 in
p = I_n at rtol 1e-13, stick threshold 1e-12, `helpers.reference_solve`), and against the closed
form where the slip direction cannot turn. The stated accuracy of the ODE path is 10 x rtol (default
rtol 1e-11): checked to 1e-10 relative to the impulse. The reference's own error is at most 5e-12
on the 52 default cases (measured against rtol 3e-14, threshold 1e-13); at its former rtol 1e-12,
threshold 1e-10 it was 4e-10, too coarse to check 10 x rtol."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import (
    RESUME,
    RULES,
    TURN_90,
    ReferenceTooSlow,
    random_approach,
    reference_solve,
    solve_cases,
    turning_cases,
)

import jaximpact as ji

# 10 x the default rtol (1e-11)
TOL = 1e-10
# the reference takes 0.1-2.5 s on most cases; a few at the stick boundary take minutes
REFERENCE_TIME_LIMIT_S = 20.0


def _assert_solved(sol):
    """Every row solved: a success or, where Ivanov's eta < 0 ends the collision in compression,
    still_approaching (V_n+ < 0, the values kept)."""
    names = np.array([ji.status_name(c) for c in np.asarray(sol.status_code)])
    approaching = names == "still_approaching"
    assert np.all((names == "successful") | approaching), sorted(set(names))
    assert np.all(np.asarray(sol.v_plus)[approaching, -1] < 0)


def _check_against_reference(cases, tol_rel):
    sol = solve_cases(cases)
    _assert_solved(sol)
    assert np.asarray(sol.used_ode).sum() >= len(cases) - 2
    checked = 0
    for i, (C, v, mu, name, coef) in enumerate(cases):
        try:
            ref = reference_solve(C, v, mu, name, coef, time_limit_s=REFERENCE_TIME_LIMIT_S)
        except (ValueError, ReferenceTooSlow):
            # the scipy reference's own root bracketing failed, or its integration in p is too stiff
            # (at the stick boundary): not a library result
            continue
        checked += 1
        scale = np.linalg.norm(ref.impulse)
        np.testing.assert_allclose(
            sol.impulse[i], ref.impulse, atol=tol_rel * scale, err_msg=f"case {i} {name}"
        )
        # An energetic end is located where E (Ivanov) or W (Stronge) reaches its target: the
        # error of E or W divides by the slope there, Z or V_n, which vanishes as eta -> 0.
        vnorm = np.linalg.norm(v)
        z_end = ref.v_plus[-1] - mu * np.linalg.norm(ref.v_plus[:-1])
        slope = {"ivanov": z_end, "stronge": ref.v_plus[-1]}.get(name, vnorm)
        cond_end = vnorm / max(abs(slope), 1e-2 * vnorm)
        for field, r, c in (
            ("p_compression", ref.p1, 1.0),
            ("p_min_energy", ref.p0, 1.0),
            ("p_end", ref.p_end, cond_end),
        ):
            err = abs(float(getattr(sol, field)[i]) - r)
            assert err <= c * tol_rel * max(abs(r), scale), (i, field)
        energy_scale = abs(float(v @ v)) * scale
        assert abs(float(sol.energy_change[i]) - ref.energy_change) <= tol_rel * energy_scale
        # Kelvin's Delta T (2.5) equals the integral of Z dI_n (2.10) to the integration accuracy
        assert (
            abs(float(sol.energy_change[i]) - float(sol.energy_change_integral[i]))
            <= tol_rel * energy_scale
        )
        assert abs(float(sol.normal_work[i]) - ref.normal_work) <= tol_rel * energy_scale
        if np.isfinite(ref.p_stick):
            # the slip phase stops at |V_tau| = 10 rtol |V-| and closes the sliver analytically
            assert abs(float(sol.p_stick[i]) - ref.p_stick) <= tol_rel * scale
    assert checked >= 0.95 * len(cases)
    return sol


def test_ode_path_against_reference_50_cases_all_rules():
    cases = turning_cases(52, seed=20261213)
    sol = _check_against_reference(cases, tol_rel=TOL)
    # the sample exercises stick, slip to the end, and resumption
    assert np.asarray(sol.stuck).any() and (~np.asarray(sol.stuck)).any()
    assert np.asarray(sol.reversed).any()


def test_ode_path_float32_within_10_rtol():
    # float32's default rtol is 1e-5; the float64 solve (checked above to 1e-10) is the reference.
    # Measured on these 54 cases: 1.2e-5 on the impulse, 3.5e-6 on p_end (relative to |I|).
    cases = turning_cases(52, seed=20261213)
    ref, sol = solve_cases(cases), solve_cases(cases, jnp.float32, method="ode")
    assert sol.impulse.dtype == jnp.float32
    _assert_solved(sol)
    assert np.asarray(sol.used_ode).sum() >= len(cases) - 2
    scale = np.linalg.norm(np.asarray(ref.impulse), axis=1)
    err = np.abs(np.asarray(sol.impulse, float) - np.asarray(ref.impulse)).max(axis=1) / scale
    assert err.max() <= 10 * 1e-5, err.max()
    for field in ("p_compression", "p_min_energy", "p_end"):
        d = np.abs(np.asarray(getattr(sol, field), float) - np.asarray(getattr(ref, field)))
        assert np.all(d <= 10 * 1e-5 * scale), field


def test_impulse_path_samples_agree_with_the_solve():
    # impulse_path samples the slip phase from the dense output, which `solve` does not use at its
    # milestones (they are re-stepped): the samples at I1 and I2 agree with the solve to 100 x rtol
    # (measured: 6e-11 relative, median 2e-13)
    cases = turning_cases(24, seed=11)
    sols = solve_cases(cases)
    checked = 0
    for i, (C, v, mu, name, k) in enumerate(cases):
        p = np.array([0.0, sols.p_compression[i], sols.p_end[i]])
        if not (sols.used_ode[i] and p[1] < p[2]):
            continue
        path = ji.impulse_path(C, v, mu=mu, rule=RULES[name](k), p=p)
        scale = float(np.linalg.norm(sols.impulse[i]))
        np.testing.assert_allclose(path.impulse[-1], sols.impulse[i], rtol=0, atol=1e-9 * scale)
        assert abs(float(path.velocity[1, -1])) <= 1e-9 * float(np.linalg.norm(v))  # V_n(I1) = 0
        checked += 1
    assert checked >= 20


@pytest.mark.slow
def test_ode_path_against_reference_200_more_cases():
    _check_against_reference(turning_cases(200, seed=7), tol_rel=TOL)


def test_turn_by_more_than_90_degrees_then_stick():
    C, v, mu = (jnp.asarray(x) for x in TURN_90)
    sol = ji.solve(C, v, mu=mu, rule=ji.Newton(0.6))
    assert bool(sol.used_ode) and bool(sol.stuck)
    # most of the turn happens in the last 1e-6 of the slip phase (the swirl of docs/PAPER_NOTES.md, trap 11):
    # sample geometrically towards the stick point
    ps = float(sol.p_stick)
    grid = ps * (1.0 - np.geomspace(1.0, 1e-9, 300))
    path = ji.impulse_path(C, v, mu=mu, rule=ji.Newton(0.6), p=grid)
    vt = np.asarray(path.velocity[:, :2])
    ang = np.unwrap(np.arctan2(vt[:, 1], vt[:, 0]))
    assert abs(ang[-1] - ang[0]) > np.pi / 2
    assert np.all(np.isfinite(np.asarray(sol.impulse)))
    assert np.all(np.diff(np.linalg.norm(vt, axis=1)) < 0)  # slip decelerates to the stick point


def test_slip_resumption_in_3d():
    C, v, mu = (jnp.asarray(x) for x in RESUME)
    sol = ji.solve(C, v, mu=mu, rule=ji.Ivanov(0.5))
    assert bool(sol.reversed) and not bool(sol.stuck)
    # after resumption V_tau+ lies along theta0 with (C (n - mu theta0))_tau = lambda theta0
    vt = np.asarray(sol.v_plus[:2])
    theta0 = vt / np.linalg.norm(vt)
    bt = (np.asarray(C) @ np.concatenate([-float(mu) * theta0, [1.0]]))[:2]
    np.testing.assert_allclose(bt, (bt @ theta0) * theta0, atol=1e-8)


def test_ode_equals_closed_form_when_direction_cannot_turn():
    rng = np.random.default_rng(5)
    # a sphere-like C (tangentially isotropic, uncoupled) never turns; nor does slip along an
    # eigen-direction of K with c = 0
    contacts = []
    for _ in range(6):
        k = rng.uniform(1.5, 4.0)
        contacts.append((np.diag([k, k, 1.0]), random_approach(rng)))
    cases = [
        (C, v, 0.3, name, coef)
        for name, coef in (("newton", 0.7), ("stronge", 0.7), ("ivanov", 0.4))
        for C, v in contacts
    ]
    a = solve_cases(cases)
    b = solve_cases(cases, method="ode")
    assert not np.any(a.used_ode) and np.all(b.used_ode)
    np.testing.assert_allclose(b.impulse, a.impulse, rtol=1e-9, atol=1e-10)


# Programs of their own (eager derivatives of one contact, and diffrax's reverse mode through every
# step): the slow suite's. The default suite differentiates the integrated path in both modes
# against finite differences (test_grad.test_ode_path_gradients).
@pytest.mark.slow
def test_forward_and_reverse_mode_through_solve_with_the_defaults():
    # Issue 11 item 4: with the default adjoint the integrated slip phase is differentiated in
    # forward mode in every mode (`_gather`), so `jax.jvp` works wherever it is applied (also
    # outside a `jax.jit` around `solve`, which the earlier default could not see) and `jax.grad`
    # transposes the same Jacobian; diffrax's own adjoints, given explicitly, give the same
    # derivative of an integrated path (the turn by more than 90 degrees, then stick).
    import diffrax as dfx

    C, v, mu = (jnp.asarray(x) for x in TURN_90)

    def f(mu, **options):
        sol = ji.solve(C, v, mu=mu, rule=ji.Newton(0.5), **options)
        return sol.impulse

    assert bool(ji.solve(C, v, mu=mu, rule=ji.Newton(0.5)).used_ode)
    _, tangent = jax.jvp(f, (mu,), (jnp.ones(()),))
    _, tangent_outside = jax.jvp(jax.jit(f), (mu,), (jnp.ones(()),))
    jac_fwd = jax.jacfwd(f)(mu)
    jac_rev = jax.jacrev(f)(mu)
    assert np.all(np.isfinite(np.asarray(tangent)))
    # the same derivative in both modes, to the integration's accuracy (rtol 1e-11)
    np.testing.assert_allclose(np.asarray(tangent), np.asarray(jac_rev), rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(np.asarray(jac_fwd), np.asarray(jac_rev), rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(np.asarray(tangent_outside), np.asarray(tangent), rtol=1e-12)
    # diffrax's adjoints as given: its reverse mode through every step, its forward mode
    rc = jax.jacrev(lambda m: f(m, adjoint=dfx.RecursiveCheckpointAdjoint()))(mu)
    _, fm = jax.jvp(lambda m: f(m, adjoint=dfx.ForwardMode()), (mu,), (jnp.ones(()),))
    np.testing.assert_allclose(np.asarray(rc), np.asarray(jac_rev), rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(np.asarray(fm), np.asarray(jac_rev), rtol=1e-8, atol=1e-10)
    # diffrax's reverse-mode adjoint has no forward mode: JAX's error, as the docstring says
    with pytest.raises(TypeError, match="custom_vjp"):
        jax.jvp(lambda m: f(m, adjoint=dfx.RecursiveCheckpointAdjoint()), (mu,), (jnp.ones(()),))


def test_default_adjoint_follows_the_differentiation_mode():
    # no tracer, reverse mode, forward mode, and forward over reverse (the Hessian's jacfwd(jacrev))
    import diffrax as dfx

    from jaximpact._solve import default_adjoint

    seen = []

    def f(x):
        seen.append(type(default_adjoint(x)))
        return x * x

    f(1.0)
    jax.grad(f)(1.0)
    jax.jvp(f, (1.0,), (1.0,))
    jax.jacfwd(f)(1.0)
    jax.jacfwd(jax.jacrev(f))(1.0)
    jax.vmap(lambda x: jax.jvp(f, (x,), (x,)))(jnp.ones(2))
    rc, fm = dfx.RecursiveCheckpointAdjoint, dfx.ForwardMode
    assert seen == [rc, rc, fm, fm, rc, fm]
