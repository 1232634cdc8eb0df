"""The paper's worked results (Ivanov 1991), to the exact values of docs/PAPER_NOTES.md.

Closed-form paths are exact: checked to 1e-12 in float64.
"""

import math

import numpy as np
import pytest
from helpers import ROD_C, ROD_V

import jaximpact as ji


def test_rod_matrix_from_bodies():
    # Section 3.2: L = 1, m = 1, J = 1/6, phi = pi/4 gives C = [[4, -3], [-3, 4]] and Z(0) = -1.6.
    scene = ji.rod_on_plane(
        half_length=1.0, mass=1.0, inertia=1 / 6, phi=math.pi / 4, v_n=-1.0, v_t=0.6
    )
    np.testing.assert_allclose(scene.C, ROD_C, atol=1e-12)
    np.testing.assert_allclose(scene.v_minus, ROD_V, atol=1e-12)
    z0 = scene.v_minus[1] - 1.0 * abs(scene.v_minus[0])
    assert abs(float(z0) + 1.6) < 1e-12


@pytest.mark.parametrize("path", ["auto", "ode"])
def test_rod_newton_creates_energy(path):
    sol = ji.solve(ROD_C, ROD_V, mu=1.0, rule=ji.Newton(0.8), method=path)
    # The ODE path only integrates the slip phase (constant direction here) to its stick event:
    # its stated accuracy is 10 x rtol (1e-11 default), well inside 1e-9.
    atol = 1e-12 if path == "auto" else 1e-9
    assert bool(sol.ok)
    assert abs(float(sol.p_stick) - 0.6 / 7) < atol
    assert abs(float(sol.p_compression) - 11 / 35) < atol
    assert abs(float(sol.p_min_energy) - 11 / 35) < atol  # I1 = I0 in stick
    assert abs(float(sol.p_end) - 27 / 35) < atol
    assert abs(float(sol.energy_change) - 9 / 175) < atol
    assert float(sol.energy_change) > 0  # Newton's rule creates energy (the paper's point)
    assert abs(float(sol.coefficients.newton) - 0.8) < atol
    # the same outcome read as Poisson's kappa: 16/11 (the paper prints 1.48 from rounded 0.77/0.31)
    assert abs(float(sol.coefficients.poisson) - 16 / 11) < atol
    assert abs(float(sol.coefficients.stronge) - 1.315192) < 1e-6
    assert abs(float(sol.coefficients.ivanov) - 1.179536) < 1e-6
    assert bool(sol.stuck)
    assert abs(float(sol.energy_change_integral) - float(sol.energy_change)) < atol
    # I_tau on the stick line: 3/4 I_n - (7/4) I*  (docs/PAPER_NOTES.md, errata: the paper prints "- I_4 I*")
    I_t, I_n = np.asarray(sol.impulse)
    assert abs(I_t - (0.75 * I_n - 1.75 * 0.6 / 7)) < atol


def test_rod_no_slip_direction_erratum():
    # s = C^-1 n is (4/7, 3/7) in (n, tau) order, i.e. (3/7, 4/7) in (tau, n): the paper prints it
    # the other way round.
    s = np.linalg.solve(np.asarray(ROD_C), np.array([0.0, 1.0]))
    np.testing.assert_allclose(s, [3 / 7, 4 / 7], atol=1e-15)


def test_rod_poisson_and_energetic_rules_do_not_create_energy():
    for rule in (ji.Poisson(0.8), ji.Stronge(0.8), ji.Ivanov(0.8)):
        sol = ji.solve(ROD_C, ROD_V, mu=1.0, rule=rule)
        assert float(sol.energy_change) <= 0.0, rule


# Section 5: mu = 0.12, loss coefficients 0.53, 0.32, 0.07 at 0, 45, 75 degrees; the sphere as a
# particle (C = identity). Exact values from docs/PAPER_NOTES.md; the paper's rounded ones differ as documented
# there: kappa at 75 degrees is 1.4308 from the stated inputs (the paper prints 1.49).
SECTION5 = [
    (0.0, 0.53, 0.685565, 0.685565),
    (45.0, 0.32, 0.870993, 0.694585),
    (75.0, 0.07, 1.430800, 0.703084),
]


@pytest.mark.parametrize("angle,zeta,kappa,eta", SECTION5)
def test_section5_eta_reproduces_loss(angle, zeta, kappa, eta):
    o = ji.sphere_rebound(
        angle, 10.0, mu=0.12, rule=ji.Ivanov(eta), radius=1.0, mass=1.0, particle=True
    )
    # docs/PAPER_NOTES.md gives eta to 6 decimals: the loss follows to ~1e-6
    assert abs(float(o.loss_coefficient) - zeta) < 2e-6
    # read in Poisson's terms, the same outcome has the kappa of docs/PAPER_NOTES.md (> 1 at 75 degrees)
    assert abs(float(o.solution.coefficients.poisson) - kappa) < 2e-5
    # paper's rounding
    assert round(eta, 2) == {0.0: 0.69, 45.0: 0.69, 75.0: 0.70}[angle]


@pytest.mark.parametrize("angle,zeta,kappa,eta", SECTION5[:2])
def test_section5_kappa_reproduces_loss(angle, zeta, kappa, eta):
    o = ji.sphere_rebound(
        angle, 10.0, mu=0.12, rule=ji.Poisson(kappa), radius=1.0, mass=1.0, particle=True
    )
    assert abs(float(o.loss_coefficient) - zeta) < 2e-6


def test_section5_formula_5_2_and_eta_relation():
    # (5.2): 1 - zeta = kappa^2 cos^2 + (sin - mu (1 + kappa) cos)^2 while slipping throughout, and the
    # relation for eta; both against the solver, exactly.
    mu = 0.12
    for angle in (30.0, 45.0, 60.0, 75.0):
        a = math.radians(angle)
        for k in (0.3, 0.6, 0.9):
            o = ji.sphere_rebound(
                angle, 1.0, mu=mu, rule=ji.Poisson(k), radius=1.0, mass=1.0, particle=True
            )
            lhs = 1 - float(o.loss_coefficient)
            rhs = k**2 * math.cos(a) ** 2 + (math.sin(a) - mu * (1 + k) * math.cos(a)) ** 2
            assert abs(lhs - rhs) < 1e-12
            o = ji.sphere_rebound(
                angle, 1.0, mu=mu, rule=ji.Ivanov(k), radius=1.0, mass=1.0, particle=True
            )
            lhs = 1 - float(o.loss_coefficient)
            rhs = (
                (math.sin(a) - mu * math.cos(a)) ** 2 + k**2 * (math.cos(a) + mu * math.sin(a)) ** 2
            ) / (1 + mu**2)
            assert abs(lhs - rhs) < 1e-12


def test_formula_5_1_spheres_sliding_throughout():
    # (5.1): under Ivanov's rule Newton's e grows linearly with |V_tau-| / |V_n-| while slip persists,
    # tan(phi) >= mu (1 + eta) / (1 - mu^2 eta).
    mu = 0.2
    for eta in (0.3, 0.7):
        for angle in (50.0, 60.0, 70.0, 80.0):
            a = math.radians(angle)
            assert math.tan(a) >= mu * (1 + eta) / (1 - mu**2 * eta)
            o = ji.sphere_rebound(
                angle, 2.0, mu=mu, rule=ji.Ivanov(eta), radius=1.0, mass=1.0, particle=True
            )
            e51 = math.tan(a) * (1 + eta) * mu / (1 + mu**2) + (eta - mu**2) / (1 + mu**2)
            beta = math.atan(mu)
            e51b = (
                math.sin(a - beta) * math.sin(beta) + eta * math.cos(a - beta) * math.cos(beta)
            ) / math.cos(a)
            assert abs(e51 - e51b) < 1e-12
            assert abs(float(o.normal_cor) - e51) < 1e-12
            assert not bool(o.solution.stuck)


def test_lavendel_trend_sign():
    # Section 5: e rises with tangential speed at fixed normal speed (0.45 -> 0.63 in the experiment);
    # (5.1) predicts the rise, Poisson's rule (constant e for a constant slip direction) does not.
    vals = []
    for vt in (0.0, 2.5, 5.0):
        angle = math.degrees(math.atan2(vt, 1.0))
        speed = math.hypot(vt, 1.0)
        o = ji.sphere_rebound(
            angle, speed, mu=0.1, rule=ji.Ivanov(0.45), radius=1.0, mass=1.0, particle=True
        )
        vals.append(float(o.normal_cor))
    assert vals[0] < vals[1] < vals[2]


def test_cli_paper_numbers():
    from jaximpact._cli import paper_results

    res = paper_results()
    rod = res["rod"]
    assert abs(rod["p_end"] - 27 / 35) < 1e-12
    assert abs(rod["energy_change"] - 9 / 175) < 1e-12
    assert abs(rod["kappa"] - 16 / 11) < 1e-12
    for row, (_, _, kappa, eta) in zip(res["spheres"], SECTION5):
        assert abs(row["kappa"] - kappa) < 1e-6
        assert abs(row["eta"] - eta) < 1e-6
