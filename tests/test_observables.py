"""`jaximpact.sphere_rebound`: the measured quantities of a sphere rebounding from a fixed plane.

Definitions as the data files give them (`jaximpact/_data.py`); cross-checked against the scene machinery
(`sphere_on_plane` + `solve` + `Scene.bodies_after`); jit and vmap over rows; the paper's section 5:
(5.1) for Newton's coefficient under Ivanov's rule, (5.2) for the loss under Poisson's, and the
Vinogradov numbers.
"""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaximpact import (
    OBSERVABLES,
    Ivanov,
    Newton,
    Poisson,
    SolveOptions,
    Stronge,
    solve,
    sphere_on_plane,
    sphere_rebound,
)

jax.config.update("jax_enable_x64", True)

from helpers import RULE_CLASSES as RULES, tol  # noqa: E402

RADIUS, MASS = 0.0025, 2.618e-4  # Kharaz's alumina sphere
INERTIA = 0.4 * MASS * RADIUS**2


def rebound(angle, speed=3.9, mu=0.1, rule=None, **kw):
    rule = Ivanov(0.8) if rule is None else rule
    kw.setdefault("radius", RADIUS)
    kw.setdefault("mass", MASS)
    if "method" in kw:
        kw["options"] = SolveOptions(method=kw.pop("method"))
    return sphere_rebound(angle, speed, mu=mu, rule=rule, **kw)


# --------------------------------------------------------------------------------------------------
# Definitions


@pytest.mark.parametrize("rule_cls", RULES, ids=lambda r: r.name)
@pytest.mark.parametrize("angle", [5.0, 30.0, 60.0, 85.0])
def test_definitions(rule_cls, angle):
    speed, mu = 3.9, 0.15
    o = rebound(angle, speed, mu, rule_cls(0.7))
    a = math.radians(angle)
    v_minus = np.array([speed * math.sin(a), 0.0, -speed * math.cos(a)])
    v, w = np.asarray(o.velocity), np.asarray(o.spin)
    assert float(o.normal_cor) == pytest.approx(-v[2] / v_minus[2], rel=1e-13)
    assert float(o.tangential_cor) == pytest.approx(v[0] / v_minus[0], rel=1e-13)
    T_minus = 0.5 * MASS * v_minus @ v_minus
    T_plus = 0.5 * MASS * v @ v + 0.5 * INERTIA * w @ w
    assert float(o.loss_coefficient) == pytest.approx(1 - T_plus / T_minus, rel=1e-12)
    assert float(o.rebound_spin_rad_s) == pytest.approx(np.linalg.norm(w), rel=1e-13)
    assert float(o.rebound_angle_deg) == pytest.approx(
        math.degrees(math.atan2(math.hypot(v[0], v[1]), v[2])), rel=1e-13
    )
    # the solve's Kelvin energy change is the bodies' energy change
    assert float(o.solution.energy_change) == pytest.approx(T_plus - T_minus, rel=1e-12)
    for name in OBSERVABLES:
        assert o.get(name) is getattr(o, name)


def test_get_unknown_name():
    with pytest.raises(ValueError, match="unknown observable 'spin'"):
        rebound(30.0).get("spin")


def test_head_on_tangential_cor_is_nan_and_the_rest_is_exact():
    for rule_cls in RULES:
        o = rebound(0.0, 2.0, 0.3, rule_cls(0.6))
        assert math.isnan(float(o.tangential_cor))
        assert float(o.normal_cor) == pytest.approx(0.6, rel=1e-13)
        assert float(o.loss_coefficient) == pytest.approx(1 - 0.36, rel=1e-13)
        assert float(o.rebound_spin_rad_s) == 0.0
        assert float(o.rebound_angle_deg) == 0.0


def test_sphere_rules_agree_except_ivanov():
    # The sphere's C is diagonal: the normal motion does not feel friction, so Newton's e, Poisson's
    # kappa and Stronge's eta* give the same outcome (the paper's section 5); Ivanov's eta differs
    # once the sphere slides.
    for angle in (10.0, 45.0, 80.0):
        outs = [np.array([rebound(angle, rule=r(0.7)).get(q) for q in OBSERVABLES]) for r in RULES]
        np.testing.assert_allclose(outs[1], outs[0], rtol=1e-13)
        np.testing.assert_allclose(outs[2], outs[0], rtol=1e-13)
        assert float(rebound(angle, rule=Newton(0.7)).normal_cor) == pytest.approx(0.7, rel=1e-13)
    assert not np.allclose(float(rebound(80.0, rule=Ivanov(0.7)).normal_cor), 0.7, rtol=1e-3), (
        "Ivanov's normal_cor rises with the tangential speed"
    )


def test_rolling_plateau_below_the_stick_angle():
    # A solid sphere that sticks leaves rolling: v_t+ = R w+, so tangential_cor = 5/7 and
    # spin = (5/7) v_t- / R, whatever mu (above the stick threshold) and the rule.
    for rule_cls in RULES:
        o = rebound(10.0, 3.9, 0.3, rule_cls(0.9))
        assert bool(o.solution.stuck)
        assert float(o.tangential_cor) == pytest.approx(5 / 7, rel=1e-12)
        vt = 3.9 * math.sin(math.radians(10.0))
        assert float(o.rebound_spin_rad_s) == pytest.approx(5 / 7 * vt / RADIUS, rel=1e-12)
        v, w = np.asarray(o.velocity), np.asarray(o.spin)
        assert v[0] == pytest.approx(-RADIUS * -w[1], rel=1e-12)


def test_sliding_throughout_formulas():
    # Slip persists: the friction impulse is mu times the normal one, I_n = (1 + e) m |v_n-|.
    mu, e, speed = 0.1, 0.9, 3.9
    for angle in (50.0, 70.0):
        o = rebound(angle, speed, mu, Newton(e))
        assert not bool(o.solution.stuck)
        a = math.radians(angle)
        vt, vn = speed * math.sin(a), speed * math.cos(a)
        dv_t = mu * (1 + e) * vn
        assert float(o.tangential_cor) == pytest.approx(1 - dv_t / vt, rel=1e-12)
        assert float(o.rebound_spin_rad_s) == pytest.approx(
            RADIUS * MASS * dv_t / INERTIA, rel=1e-12
        )
        assert float(o.rebound_angle_deg) == pytest.approx(
            math.degrees(math.atan2(vt - dv_t, e * vn)), rel=1e-12
        )


# --------------------------------------------------------------------------------------------------
# Cross-check with the scene machinery


@pytest.mark.parametrize("rule_cls", RULES, ids=lambda r: r.name)
@pytest.mark.parametrize("angle,spin", [(8.0, 0.0), (40.0, -300.0), (70.0, 500.0)])
def test_matches_scene_solve_and_bodies_after(rule_cls, angle, spin):
    speed, mu = 3.9, 0.2
    rule = rule_cls(0.6)
    scene = sphere_on_plane(
        radius=RADIUS, mass=MASS, speed_m_s=speed, angle_deg=angle, spin=(0.0, spin, 0.0)
    )
    assert scene.planar
    sol = solve(scene.C, scene.v_minus, mu=mu, rule=rule)
    body, _ = scene.bodies_after(sol.impulse)
    o = rebound(angle, speed, mu, rule, spin=spin)
    np.testing.assert_allclose(o.velocity, body.velocity, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(o.spin, body.angular_velocity, rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(o.solution.impulse, sol.impulse, rtol=1e-13, atol=1e-18)
    T_minus = scene.kinetic_energy()
    T_plus = body.kinetic_energy()
    assert float(o.loss_coefficient) == pytest.approx(float(1 - T_plus / T_minus), rel=1e-12)


def test_three_dimensional_spin_matches_scene():
    # Spin with an x component moves the contact point sideways: a 3-D contact. The sphere's C is
    # tangentially isotropic, so the slip direction cannot turn and the closed form is exact.
    speed, mu, angle = 3.9, 0.2, 35.0
    spin = np.array([400.0, -200.0, 50.0])
    rule = Ivanov(0.7)
    scene = sphere_on_plane(radius=RADIUS, mass=MASS, speed_m_s=speed, angle_deg=angle, spin=spin)
    assert not scene.planar
    sol = solve(scene.C, scene.v_minus, mu=mu, rule=rule, method="closed_form")
    body, _ = scene.bodies_after(sol.impulse)
    o = rebound(angle, speed, mu, rule, spin=spin, method="closed_form")
    np.testing.assert_allclose(o.velocity, body.velocity, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(o.spin, body.angular_velocity, rtol=1e-12, atol=1e-10)
    assert float(o.rebound_spin_rad_s) == pytest.approx(np.linalg.norm(body.angular_velocity))
    # the 3-D contact with spin about y only equals the planar one
    o3 = rebound(angle, speed, mu, rule, spin=np.array([0.0, -200.0, 0.0]), method="closed_form")
    o2 = rebound(angle, speed, mu, rule, spin=-200.0)
    for q in OBSERVABLES:
        assert float(o3.get(q)) == pytest.approx(float(o2.get(q)), rel=1e-12), q


def test_particle_is_the_papers_sphere():
    # particle=True: no rotation, C = identity / m; the spin stays zero and I = m (v+ - v-).
    m = 4.084e-6
    o = rebound(45.0, 10.0, 0.12, Ivanov(0.7), particle=True, radius=5e-4, mass=m)
    assert float(o.rebound_spin_rad_s) == 0.0
    np.testing.assert_allclose(o.solution.impulse[0] / m, o.velocity[0] - 10 * math.sqrt(0.5))
    np.testing.assert_allclose(o.solution.impulse[1] / m, o.velocity[2] + 10 * math.sqrt(0.5))
    T_minus = 0.5 * m * 100.0
    T_plus = 0.5 * m * float(o.velocity @ o.velocity)
    assert float(o.loss_coefficient) == pytest.approx(1 - T_plus / T_minus, rel=1e-12)


# --------------------------------------------------------------------------------------------------
# jit, vmap, float32


def test_vmap_over_rows_and_jit():
    n = 17
    angles = jnp.linspace(1.0, 85.0, n)
    speeds = jnp.linspace(1.0, 6.0, n)
    mus = jnp.linspace(0.0, 0.5, n)
    coefs = jnp.linspace(0.2, 0.95, n)
    radii = jnp.linspace(1e-3, 1e-2, n)

    def row(a, s, mu, k, r):
        o = sphere_rebound(a, s, mu=mu, rule=Ivanov(k), radius=r, mass=MASS, throw=False)
        return jnp.stack([o.get(q) for q in OBSERVABLES])

    args = (angles, speeds, mus, coefs, radii)
    batched = jax.vmap(row)(*args)
    jitted = jax.jit(jax.vmap(row))(*args)
    loop = np.stack([np.asarray(row(*x)) for x in zip(*args)])
    assert np.isnan(loop).sum() == 0
    np.testing.assert_allclose(batched, loop, rtol=1e-12)
    np.testing.assert_allclose(jitted, loop, rtol=1e-12)


def test_float32():
    f32 = np.float32
    o32 = sphere_rebound(
        f32(40.0), f32(3.9), mu=f32(0.1), rule=Ivanov(f32(0.8)), radius=f32(RADIUS), mass=f32(MASS)
    )
    o64 = rebound(40.0, 3.9, 0.1, Ivanov(0.8))
    for q in OBSERVABLES:
        assert o32.get(q).dtype == jnp.float32, q
        assert float(o32.get(q)) == pytest.approx(
            float(o64.get(q)), rel=float(tol(np.float32, 10))
        ), q


# --------------------------------------------------------------------------------------------------
# The paper's section 5


def eq_5_1(phi, mu, eta):
    """Newton's coefficient e of an outcome of Ivanov's rule, a particle sliding throughout."""
    return math.tan(phi) * (1 + eta) * mu / (1 + mu**2) + (eta - mu**2) / (1 + mu**2)


def eq_5_2_loss(phi, mu, kappa):
    """The loss of a particle sliding throughout, under Poisson's (= Newton's = Stronge's) rule."""
    return 1 - (
        kappa**2 * math.cos(phi) ** 2 + (math.sin(phi) - mu * (1 + kappa) * math.cos(phi)) ** 2
    )


def ivanov_loss(phi, mu, eta):
    """The paper's relation for Ivanov's eta, a particle sliding throughout."""
    s, c = math.sin(phi), math.cos(phi)
    return 1 - ((s - mu * c) ** 2 + eta**2 * (c + mu * s) ** 2) / (1 + mu**2)


def particle(angle, speed, mu, rule):
    return sphere_rebound(angle, speed, mu=mu, rule=rule, radius=1.0, mass=1.0, particle=True)


@pytest.mark.parametrize("mu,eta", [(0.12, 0.7), (0.3, 0.45), (0.05, 0.9)])
def test_eq_5_1_newton_coefficient_rises_linearly_with_tangential_speed(mu, eta):
    for angle in (50.0, 65.0, 80.0):
        phi = math.radians(angle)
        assert math.tan(phi) >= mu * (1 + eta) / (1 - mu**2 * eta)  # slip persists
        o = particle(angle, 10.0, mu, Ivanov(eta))
        assert float(o.normal_cor) == pytest.approx(eq_5_1(phi, mu, eta), rel=1e-12)
        # the paper's other form of (5.1), with beta = arctan mu
        beta = math.atan(mu)
        alt = (
            math.sin(phi - beta) * math.sin(beta) + eta * math.cos(phi - beta) * math.cos(beta)
        ) / math.cos(phi)
        assert alt == pytest.approx(eq_5_1(phi, mu, eta), rel=1e-12)
        # ... whereas Newton's rule keeps e fixed
        assert float(particle(angle, 10.0, mu, Newton(eta)).normal_cor) == pytest.approx(eta)


def test_lavendel_rise_of_e_is_linear_in_tangential_speed():
    # Lavendel & Subach: V_n- = -1 m/s, V_tau- from 0 to 5 m/s. Under Ivanov's rule e is linear in
    # |V_tau-| once slip persists (5.1); under Newton's it is constant.
    mu, eta = 0.05, 0.45
    vts = np.array([2.0, 3.0, 4.0, 5.0])
    es = []
    for vt in vts:
        angle = math.degrees(math.atan2(vt, 1.0))
        es.append(float(particle(angle, math.hypot(vt, 1.0), mu, Ivanov(eta)).normal_cor))
    slope = np.diff(es) / np.diff(vts)
    np.testing.assert_allclose(slope, (1 + eta) * mu / (1 + mu**2), rtol=1e-10)
    assert float(particle(0.0, 1.0, mu, Ivanov(eta)).normal_cor) == pytest.approx(eta)


@pytest.mark.parametrize("rule_cls", (Newton, Poisson, Stronge), ids=lambda r: r.name)
def test_eq_5_2_loss_of_the_kinematic_and_kinetic_rules(rule_cls):
    mu, kappa = 0.12, 0.8
    for angle in (45.0, 60.0, 75.0):
        phi = math.radians(angle)
        o = particle(angle, 10.0, mu, rule_cls(kappa))
        assert float(o.loss_coefficient) == pytest.approx(eq_5_2_loss(phi, mu, kappa), rel=1e-12)


def test_ivanov_loss_relation():
    mu, eta = 0.12, 0.7
    for angle in (45.0, 60.0, 75.0):
        phi = math.radians(angle)
        o = particle(angle, 10.0, mu, Ivanov(eta))
        assert float(o.loss_coefficient) == pytest.approx(ivanov_loss(phi, mu, eta), rel=1e-12)


def test_vinogradov_numbers():
    # Section 5: mu = 0.12, loss 0.53, 0.32, 0.07 at 0, 45, 75 degrees (docs/PAPER_NOTES.md: exact values).
    mu = 0.12
    for angle, zeta, kappa, eta in (
        (0.0, 0.53, 0.685565, 0.685565),
        (45.0, 0.32, 0.870993, 0.694585),
        (75.0, 0.07, 1.430800, 0.703084),
    ):
        o = particle(angle, 10.0, mu, Ivanov(eta))
        assert float(o.loss_coefficient) == pytest.approx(zeta, abs=2e-6)
        if kappa <= 1:
            o = particle(angle, 10.0, mu, Poisson(kappa))
            assert float(o.loss_coefficient) == pytest.approx(zeta, abs=2e-6)
        else:
            # Poisson would need kappa > 1 (outside (1.4)): even kappa = 1 loses too much energy
            assert eq_5_2_loss(math.radians(angle), mu, kappa) == pytest.approx(zeta, abs=2e-6)
            best = float(particle(angle, 10.0, mu, Poisson(1.0)).loss_coefficient)
            assert best > zeta + 0.04


@pytest.mark.parametrize("compliant", [False, True], ids=["rigid", "compliant"])
def test_a_batch_as_arrays_or_a_bad_body_is_refused_naming_the_argument(compliant):
    """One impact per call: an array of angles (or speeds, radii, masses) gets a `ValueError` that
    names it and points to `jax.vmap` / `sweep` (it used to fail deep inside with "only
    0-dimensional arrays can be converted"), a spin that is neither a scalar nor a 3-vector is
    refused (a 2-vector used to be accepted), and so is a body that is not positive."""
    import jaximpact as ji

    if compliant:
        call = functools.partial(
            ji.compliant_sphere_rebound,
            compliance=ji.HertzMindlin(poisson_ratio=0.3),
            rule=ji.Stronge(0.8),
        )
        where = "compliant_sphere_rebound"
    else:
        call = functools.partial(sphere_rebound, rule=Newton(0.8))
        where = "sphere_rebound"
    base = dict(angle_deg=30.0, speed_m_s=2.0, radius=0.01, mass=0.05)
    for name in ("angle_deg", "speed_m_s", "radius", "mass", "inertia"):
        args = dict(base, **{name: np.full(4, base.get(name, 2e-6))})
        a, s = args.pop("angle_deg"), args.pop("speed_m_s")
        with pytest.raises(
            ValueError, match=rf"{where}: {name} must be a scalar .* got shape \(4,\); for a batch"
        ):
            call(a, s, mu=0.3, **args)
    with pytest.raises(ValueError, match=rf"{where}: spin must be a scalar .* got shape \(2,\)"):
        call(30.0, 2.0, mu=0.3, radius=0.01, mass=0.05, spin=np.ones(2))
    # the body, as sphere_on_plane checks it: a negative radius or inertia used to give a
    # "successful" rebound of no body, a zero mass an error that named C and v_minus
    for name, bad in (("radius", -0.01), ("mass", 0.0), ("inertia", -1.0), ("radius", np.nan)):
        args = {"radius": 0.01, "mass": 0.05} | {name: bad}
        with pytest.raises(ValueError, match=rf"{where}: `{name}` must be positive and finite"):
            call(30.0, 2.0, mu=0.3, **args)
    # per row under vmap every input is a scalar: the batch the message points to is accepted
    # (traced only: the shapes are what is checked)
    out = jax.eval_shape(
        jax.vmap(lambda a, s: call(a, s, mu=0.3, radius=0.01, mass=0.05, spin=s * 40.0)),
        jnp.asarray([20.0, 40.0]),
        jnp.asarray([2.0, 3.0]),
    )
    assert out.normal_cor.shape == (2,)


@pytest.mark.parametrize("method", ["auto", "angle"], ids=["kernel", "through_solve"])
def test_a_bad_body_in_a_batch_is_its_own_rows_status(method):
    """Traced (a vmapped batch with `throw=False`), a body that is not > 0 is `invalid_input` on its
    own row, NaN there and nothing else touched (a negative radius or inertia used to pass as a
    `successful` rebound); with `throw=True` the program raises naming the body. Both routes: the
    sphere's closed form and `solve` (`method="angle"`, which serves a planar sphere exactly)."""
    import jaximpact as ji

    def row(R, m, J, throw=False):
        o = sphere_rebound(
            30.0, 3.0, mu=0.3, rule=Newton(0.7), radius=R, mass=m, inertia=J, throw=throw,
            options=ji.SolveOptions(method=method),
        )  # fmt: skip
        return o.normal_cor, o.solution.status_code

    R = jnp.asarray([0.01, -0.01, 0.01, 0.01, 0.01])
    m = jnp.asarray([0.05, 0.05, 0.0, 0.05, -0.05])
    J = jnp.asarray([2e-6, 2e-6, 2e-6, -1.0, 2e-6])
    cor, code = jax.jit(jax.vmap(row))(R, m, J)
    names = [ji.status_name(int(c)) for c in np.asarray(code)]
    assert names == ["successful"] + ["invalid_input"] * 4, names
    assert float(cor[0]) == pytest.approx(0.7, rel=1e-12) and np.all(np.isnan(np.asarray(cor[1:])))
    assert "radius, mass and moment of inertia be > 0" in ji.status_message(int(code[1]))
    with pytest.raises(Exception, match="the radius, mass and moment of inertia must be > 0"):
        jax.block_until_ready(jax.jit(lambda R: row(R, 0.05, None, throw=True))(-0.01))


def test_compliant_rows_outside_the_domain_are_invalid_and_measure_nothing():
    """The compliant rebound reports its batch as the rigid one does: an angle outside [0, 90], a
    negative speed or a body that is not > 0 is `invalid_input` with NaN values (they used to be
    `no_impact` with a normal_cor of -1, or a `successful` rebound of a negative radius), and 90
    degrees is exactly no impact with NaN observables (it was a rebound of the 6e-17 normal
    velocity that cos(pi / 2) leaves)."""
    import jaximpact as ji

    hm = ji.HertzMindlin(poisson_ratio=0.3)

    def row(a, s, R):
        o = ji.compliant_sphere_rebound(
            a, s, mu=0.3, compliance=hm, rule=ji.Stronge(0.8), radius=R, mass=0.05, throw=False
        )
        return o.normal_cor, o.velocity, o.solution.status._value

    a = jnp.asarray([30.0, 120.0, 30.0, 30.0, 90.0])
    s = jnp.asarray([3.0, 3.0, -1.0, 3.0, 3.0])
    R = jnp.asarray([0.01, 0.01, 0.01, -0.01, 0.01])
    cor, vel, code = jax.jit(jax.vmap(row))(a, s, R)
    names = [ji.COMPLIANT_STATUS_NAMES[int(c)] for c in np.asarray(code)]
    assert names == ["successful"] + ["invalid_input"] * 3 + ["no_impact"], names
    cor, vel = np.asarray(cor), np.asarray(vel)
    assert np.isfinite(cor[0]) and np.all(np.isnan(cor[1:]))
    assert np.all(np.isnan(vel[1:4])) and np.all(np.isfinite(vel[[0, 4]]))
    np.testing.assert_array_equal(vel[4], [3.0, 0.0, 0.0])  # grazing: unchanged, v_n exactly 0
    with pytest.raises(ValueError, match="compliant_sphere_rebound: angle_deg = 120"):
        ji.compliant_sphere_rebound(
            120.0, 3.0, mu=0.3, compliance=hm, rule=ji.Stronge(0.8), radius=0.01, mass=0.05
        )


def test_a_particle_cannot_spin_in_either_sphere():
    """`sphere_rebound` and `sphere_on_plane` take the same `spin` (a scalar about `+y`, or a
    3-vector) and refuse it alike on a particle, naming the argument; a zero spin is accepted."""
    import re

    for spin in (1.5, (0.0, 1.5, 0.0), (0.3, 0.0, 0.0)):
        shown = re.escape(str(np.asarray(spin, float)))
        with pytest.raises(
            ValueError, match=rf"sphere_rebound: a particle cannot spin, got `spin` = {shown}"
        ):
            sphere_rebound(
                30.0, 2.0, mu=0.1, rule=Newton(0.8), radius=1.0, mass=1.0, spin=spin, particle=True
            )
        with pytest.raises(
            ValueError, match=rf"sphere_on_plane: a particle cannot spin, got `spin` = {shown}"
        ):
            sphere_on_plane(
                radius=1.0, mass=1.0, speed_m_s=2.0, angle_deg=30.0, spin=spin, particle=True
            )
    still = sphere_rebound(
        30.0, 2.0, mu=0.1, rule=Newton(0.8), radius=1.0, mass=1.0, spin=0.0, particle=True
    )
    plain = sphere_rebound(30.0, 2.0, mu=0.1, rule=Newton(0.8), radius=1.0, mass=1.0, particle=True)
    assert float(still.normal_cor) == float(plain.normal_cor) == pytest.approx(0.8, rel=1e-12)
    scene = sphere_on_plane(
        radius=1.0, mass=1.0, speed_m_s=2.0, angle_deg=30.0, spin=0.0, particle=True
    )
    assert scene.rotation == (False, False)
