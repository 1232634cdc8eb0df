"""The paper's theorems as property tests (hypothesis) on random SPD C and random V-.

Planar contacts are exact (closed form); the 3-D cases integrate turning slip, whose samples come from
the same dense solve (tolerances: a few times the default rtol, relative to the contact's scale).
"""

import numpy as np
from helpers import ROD_C, ROD_V, RULE_CLASSES as RULES
from hypothesis import HealthCheck, example, given, settings, strategies as st

import jaximpact as ji


def _spd(seed, dim):
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.normal(size=(dim, dim)))
    C = Q @ np.diag(rng.uniform(0.2, 3.0, dim)) @ Q.T
    return 0.5 * (C + C.T)


def _velocity(seed, dim):
    rng = np.random.default_rng(seed + 1)
    v = rng.normal(size=dim)
    v[-1] = -abs(v[-1]) - 0.05
    return v


contact = st.tuples(
    st.integers(0, 2**31 - 1),
    st.sampled_from([2, 2, 2, 3]),
    st.floats(0.0, 2.0),
    st.integers(0, 3),
    st.floats(0.0, 1.0),
)
# derandomize: CI must be reproducible; the cases hypothesis found once are pinned as examples below
SETTINGS = settings(
    max_examples=30,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)


def _found(test):
    # found by hypothesis in CI: a tiny mu on a turning 3-D contact put I0 within rounding of I1
    # (the energy-minimum stage then ran to max_steps)
    for args in [(0, 3, 1.8095996956472407e-197, 0, 0.0), (0, 3, 1.28639458e-207, 0, 0.5)]:
        test = example(args)(test)
    return test


def _property(test):
    """A property over random contacts (`contact`), with the found cases, under `SETTINGS`."""
    return SETTINGS(given(contact)(_found(test)))


def _path(seed, dim, mu, kind, k):
    C, v = _spd(seed, dim), _velocity(seed, dim)
    rule = RULES[kind](k)
    return C, v, ji.impulse_path(C, v, mu=mu, rule=rule, num=241)


@_property
def test_theorem_1_Z_increases(args):
    seed, dim, mu, kind, k = args
    C, v, path = _path(seed, dim, mu, kind, k)
    Z = np.asarray(path.Z)
    scale = np.linalg.norm(v)
    assert Z[0] < 0  # Z(0) = V_n- - mu |V_tau-| < 0 for an impact
    assert np.all(np.diff(Z) > -1e-9 * scale)


@_property
def test_theorem_2_Z_prime_non_increasing(args):
    seed, dim, mu, kind, k = args
    C, v, path = _path(seed, dim, mu, kind, k)
    Z = np.asarray(path.Z)
    scale = np.linalg.norm(v)
    # Z is concave on the path: second differences <= 0 (jumps of Z' at stick are <= 0, (3.5), (3.7))
    assert np.all(np.diff(Z, 2) < 1e-8 * scale)


@_property
def test_energetic_and_poisson_rules_never_create_energy(args):
    # Corollary of Theorem 2 (kappa <= 1), and the energetic definitions (section 4)
    seed, dim, mu, kind, k = args
    if kind == 0:
        kind = 1  # Newton's rule can create energy (test_reference_problems); not claimed here
    C, v = _spd(seed, dim), _velocity(seed, dim)
    sol = ji.solve(C, v, mu=mu, rule=RULES[kind](k))
    scale = float(v @ v)
    assert float(sol.energy_change) <= 1e-9 * scale


@_property
def test_kelvin_equals_integral_of_Z_and_V_plus(args):
    seed, dim, mu, kind, k = args
    C, v = _spd(seed, dim), _velocity(seed, dim)
    sol = ji.solve(C, v, mu=mu, rule=RULES[kind](k))
    scale = float(v @ v) * float(np.linalg.norm(sol.impulse))
    exact = dim == 2 or not bool(sol.used_ode)
    tol = 1e-13 if exact else 1e-9
    # Kelvin's formula (2.5) against the integral of Z dI_n (2.10), carried along the path
    assert abs(float(sol.energy_change) - float(sol.energy_change_integral)) <= tol * max(
        scale, 1e-12
    )
    # V+ = V- + C I (2.3)
    np.testing.assert_allclose(
        sol.v_plus, v + C @ np.asarray(sol.impulse), atol=1e-13 * np.linalg.norm(v)
    )


@_property
def test_impulse_stays_in_the_friction_cone(args):
    seed, dim, mu, kind, k = args
    C, v, path = _path(seed, dim, mu, kind, k)
    I = np.asarray(path.impulse)
    It = np.linalg.norm(I[:, :-1], axis=1)
    scale = float(np.max(np.abs(I[:, -1]))) + 1e-300
    assert np.all(It <= mu * I[:, -1] + 1e-9 * scale)


def test_newton_rule_can_create_energy_poisson_cannot():
    # the paper's section 3 example: Newton e = 0.8 creates energy; the same e as kappa does not
    C, v = ROD_C, ROD_V
    assert float(ji.solve(C, v, mu=1.0, rule=ji.Newton(0.8)).energy_change) > 0
    assert float(ji.solve(C, v, mu=1.0, rule=ji.Poisson(0.8)).energy_change) < 0
