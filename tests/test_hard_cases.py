"""Hard cases that must stay numerically stable, in float64 and float32: results finite, status
success, values equal to the closed forms or limits, gradients finite (no NaN from |V_tau| at 0)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import ROD_C, random_spd

import jaximpact as ji

_rng = np.random.default_rng(5)
C3 = random_spd(_rng)
C_ILL = random_spd(_rng, cond=1e8)
C_ILL32 = random_spd(_rng, cond=1e4)


def _two_spheres_mass_ratio():
    sc = ji.two_spheres(
        radius1=0.01,
        mass1=1e-3,
        radius2=0.5,
        mass2=1e3,
        velocity1=(0.3, 0.2, -1.0),
        velocity2=(0.0, 0.0, 0.0),
        spin1=(0.0, 5.0, 1.0),
        spin2=(0.0, 0.0, 0.0),
        normal=(0.0, 0.0, 1.0),
    )
    return np.asarray(sc.C), np.asarray(sc.v_minus)


C_MR, V_MR = _two_spheres_mass_ratio()

CASES = {
    "grazing": (C3, np.array([1.0, 0.5, -1e-12 * np.sqrt(1.25)]), 0.5),
    "grazing_planar": (ROD_C, np.array([0.6, -1e-12 * 0.6]), 1.0),
    "no_initial_slip": (C3, np.array([0.0, 0.0, -1.0]), 0.5),
    "mu_zero": (C3, np.array([0.7, -0.3, -1.0]), 0.0),
    "mu_1e3": (C3, np.array([0.7, -0.3, -1.0]), 1e3),
    "stick_at_end_of_compression": (ROD_C, np.array([1.0, -1.0]), 1.0),
    "planar_reversal": (np.array([[1.0, 0.8], [0.8, 1.0]]), np.array([-0.5, -1.0]), 0.3),
    "ill_conditioned": (C_ILL, np.array([0.7, -0.3, -1.0]), 0.5),
    "mass_ratio_1e6": (C_MR, V_MR, 0.4),
}
# Ivanov's eta = 0 last: a zero coefficient, whose gradient must be finite too
RULES = [
    ji.Newton(0.5),
    ji.Poisson(0.5),
    ji.Stronge(0.5),
    ji.Ivanov(0.5),
    ji.Ivanov(-0.5),
    ji.Ivanov(0.0),
]


# the rules of RULES as data (RuleSpec kinds and coefficients)
KINDS = np.array([ji.RULE_KINDS[r.name] for r in RULES])
KS = np.array([float(r.coefficient) for r in RULES])
# The cases in two groups, each solved in one vmapped call (one compiled program per group and
# dtype, shared by every case in it: compiling the solve, not running it, is the cost of this file):
# 3-D contacts and planar ones (closed form). In float64 the 3-D group holds cond(C) = 1e8, which
# takes the stiff solver: its program has both slip-phase solvers (the inputs are traced), each row
# integrated by the one it needs. cond(C) = 1e8 is beyond float32's resolution (eps 6e-8: C is
# numerically singular there), so float32 checks cond(C) = 1e4 instead (README, accuracy), with the
# explicit solver only.
GROUPS = {
    "3-D": ["grazing", "no_initial_slip", "mu_zero", "mu_1e3", "mass_ratio_1e6", "ill_conditioned"],
    "planar": ["grazing_planar", "stick_at_end_of_compression", "planar_reversal"],
}


def _case(name, dtype):
    C, v, mu = CASES[name]
    if dtype == jnp.float32 and name == "ill_conditioned":
        C = C_ILL32
    return C, v, mu


def _solve_group(names, dtype, stiff):
    """Every case of `names` with every rule of RULES: `(sols, grads)` with rows case-major, the
    gradients those of `energy_change + p_end` in `mu` and the coefficient (reverse mode). The
    inputs are arguments, not constants, so the solve's static choices must be given: the slip-phase
    solvers (`stiff_solver=None`: explicit only; otherwise also the default stiff solver, which the
    row of cond(C) = 1e8 needs)."""
    rows = [_case(n, dtype) for n in names]
    C = jnp.asarray(np.stack([np.asarray(r[0]) for r in rows for _ in RULES]), dtype)
    v = jnp.asarray(np.stack([r[1] for r in rows for _ in RULES]), dtype)
    mu = jnp.asarray([r[2] for r in rows for _ in RULES], dtype)
    kind = jnp.asarray(np.tile(KINDS, len(rows)), jnp.int32)
    k = jnp.asarray(np.tile(KS, len(rows)), dtype)
    options = {} if stiff else {"stiff_solver": None}

    def f(C, v, mu, kind, k):
        return ji.solve(C, v, mu=mu, rule=ji.RuleSpec(kind, k), throw=False, **options)

    def energy(*a):
        sol = f(*a)
        return sol.energy_change + sol.p_end, sol

    # the solutions come with the gradient, from the one program (compiling is the cost here)
    (_, sols), grads = jax.vmap(jax.value_and_grad(energy, argnums=(2, 4), has_aux=True))(
        C, v, mu, kind, k
    )
    return sols, grads


@pytest.mark.parametrize(
    "group, dtype",
    [(g, d) for d in (jnp.float64, jnp.float32) for g in GROUPS],
    ids=lambda x: x if isinstance(x, str) else jnp.dtype(x).name,
)
def test_hard_cases_are_stable(group, dtype):
    names = GROUPS[group]
    sols, grads = _solve_group(names, dtype, stiff=group == "3-D" and dtype == jnp.float64)
    for i, name in enumerate(names):
        C, v, mu = _case(name, dtype)
        rows = slice(len(RULES) * i, len(RULES) * (i + 1))
        sol = jax.tree_util.tree_map(lambda x: x[rows], sols)
        codes = [ji.status_name(c) for c in np.asarray(sol.status_code)]
        # Ivanov's eta = -0.5 ends before the energy minimum: where that is still in compression
        # the bodies are approaching (V_n+ < 0), flagged as still_approaching with the values kept.
        # (Within the solve's accuracy of |V-| a tiny V_n+ < 0 is not flagged: grazing cases.)
        assert codes[:4] + codes[5:] == ["successful"] * 5, (name, codes)
        vn_plus, scale = float(sol.v_plus[4, -1]), float(np.linalg.norm(v))
        if codes[4] == "still_approaching":
            assert vn_plus < 0, name
        else:
            assert codes[4] == "successful" and vn_plus > -1e-3 * scale, (name, codes, vn_plus)
        for field in (
            "impulse",
            "v_plus",
            "energy_change",
            "p_end",
            "p_compression",
            "p_min_energy",
        ):
            assert np.all(np.isfinite(np.asarray(getattr(sol, field)))), (name, field)
        for g in grads:
            assert np.all(np.isfinite(np.asarray(g)[rows])), name
        # Poisson's and the energetic rules dissipate
        assert np.all(np.asarray(sol.energy_change)[1:] <= 1e-5 * float(np.dot(v, v))), name
        if group == "planar":  # the planar slip never turns: closed form, no integration
            assert not np.asarray(sol.used_ode).any(), name


def test_grazing_limit_values():
    # grazing 3-D slip: V_n can keep falling; Newton's end is found, I2 finite, and the energy
    # minimum lies far beyond it (docs/PAPER_NOTES.md, traps 6 and 7)
    C, v, mu = CASES["grazing"]
    s = ji.solve(C, v, mu=mu, rule=ji.Newton(0.5))
    assert float(s.p_end) > 0 and np.isfinite(float(s.coefficients.poisson))
    # planar grazing: the exact limit is a slip-free compression of size |V_n-| / (C n . (n - mu theta))
    C, v, mu = CASES["grazing_planar"]
    s = ji.solve(C, v, mu=mu, rule=ji.Poisson(0.5))
    b_n = C[1, 1] - mu * C[1, 0] * np.sign(v[0])
    assert abs(float(s.p_compression) - (-v[1]) / b_n) < 1e-12 * abs(v[1]) / b_n


def test_mu_zero_equals_frictionless():
    C, v, _ = CASES["mu_zero"]
    a = ji.solve(C, v, mu=jnp.asarray(0.0), rule=ji.Stronge(0.7))
    b = ji.solve(C, v, mu=None, rule=ji.Stronge(0.7))
    np.testing.assert_allclose(a.impulse, b.impulse, atol=1e-14)


def test_mu_1e3_sticks_like_infinite_friction():
    # with mu large the contact sticks at once if it can: same as no initial slip in the limit
    C, v, mu = CASES["mu_1e3"]
    s = ji.solve(C, v, mu=mu, rule=ji.Poisson(0.5))
    assert bool(s.stuck)
    np.testing.assert_allclose(s.v_plus[:2], [0.0, 0.0], atol=1e-9)


def test_ill_conditioned_converges_in_rtol():
    # cond(C) = 1e8 takes the stiff solver. The scipy reference (integrating in p) cannot check it:
    # at rtol 1e-12 and 1e-13 it differs from itself by 1.4e-7 relative (and takes 25 s). The
    # library's answer is checked by convergence instead: rtol 1e-9 against the default 1e-11
    # (measured: 6e-14 relative; bound 10 x the looser rtol), and by Kelvin = integral of Z.
    C, v, mu = CASES["ill_conditioned"]
    s = ji.solve(C, v, mu=mu, rule=ji.Poisson(0.5))
    loose = ji.solve(C, v, mu=mu, rule=ji.Poisson(0.5), rtol=1e-9, atol=1e-11)
    assert bool(s.ok) and bool(s.used_ode) and bool(loose.ok)
    scale = float(np.linalg.norm(s.impulse))
    np.testing.assert_allclose(loose.impulse, s.impulse, rtol=0, atol=1e-8 * scale)
    assert abs(float(s.energy_change) - float(s.energy_change_integral)) < 1e-8 * float(v @ v)


def test_no_impact_gradient_is_zero():
    # a resting contact: no impact, the identity, whose gradient is exactly zero (the gradients at
    # a zero coefficient are in test_hard_cases_are_stable: Ivanov's eta = 0 on every case)
    g = jax.grad(
        lambda mu: (
            ji.solve(
                ROD_C, np.array([0.5, 0.0]), mu=mu, rule=ji.Newton(0.5), throw=False
            ).energy_change
        )
    )(0.3)
    assert float(g) == 0.0


def test_slip_below_stick_threshold_is_continuous_with_no_slip():
    # a 3-D slip too small to integrate starts from no slip: no O(1) jump as it shrinks (found by the
    # notebook session: the closed form used to hold the tiny direction fixed)
    C = np.array([[4.1546, -0.3295, 2.2995], [-0.3295, 4.6474, -1.6132], [2.2995, -1.6132, 3.198]])
    ref = np.asarray(ji.solve(C, np.array([0.0, 0.0, -1.0]), mu=0.4, rule=ji.Newton(0.5)).impulse)
    for eps in (1e-9, 1e-11, 1e-13):
        s = ji.solve(C, np.array([eps, 0.0, -1.0]), mu=0.4, rule=ji.Newton(0.5))
        assert np.max(np.abs(np.asarray(s.impulse) - ref)) < 10 * max(eps, 1e-12)


@pytest.mark.parametrize("rule", RULES, ids=lambda r: f"{r.name}{float(r.coefficient):+}")
def test_tiny_mu_tends_to_frictionless(rule):
    # mu |V_tau| below the rounding of V_n at the end of compression puts the energy minimum I0 within
    # rounding of I1: its stage starts with its condition already met and must end there, not run to
    # max_steps (found by hypothesis in CI: mu = 1.8e-197 on a turning 3-D contact)
    C, v = C3, np.array([0.7, -0.3, -1.0])
    ref = ji.solve(C, v, mu=None, rule=rule)
    for mu in (1e-300, 1.8e-197, 1e-30, 1e-17, 1e-15):
        s = ji.solve(C, v, mu=mu, rule=rule, throw=False)
        # the frictionless solve's status: successful, or for eta < 0 still_approaching (without
        # friction Ivanov's eta < 0 always ends in compression)
        want = "still_approaching" if float(rule.coefficient) < 0 else "successful"
        assert ji.status_name(s.status_code) == ji.status_name(ref.status_code) == want, (
            mu,
            ji.status_message(s.status),
        )
        # the turning 3-D path is integrated: within the ODE path's stated 10 x rtol (default rtol
        # 1e-11) relative to |I|. Measured: 1e-14 for every rule. Before events were re-stepped
        # (`_slip_ode._polish`) energetic ends read W or E from Dopri8's dense output and were
        # 15-130 x rtol off here (README, "Accuracy").
        scale = float(np.linalg.norm(ref.impulse))
        np.testing.assert_allclose(s.impulse, ref.impulse, rtol=0, atol=1e-10 * scale)
