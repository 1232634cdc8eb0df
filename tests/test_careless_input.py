"""Careless use of the library (issue 10): arguments of the wrong type, coefficients out of range in
a batch, overflow, outcomes a rule allows by formula but physics does not, and the sphere's domain.

The README's section "Which coefficients allow what" cites these tests. Most solves here are of the
paper's rod (planar, closed form: one small compiled program shared by the tests)."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import ROD_C, ROD_V, SPHERE_C

import jaximpact as ji


def names(sol):
    return [ji.status_name(c) for c in np.asarray(sol.status_code).ravel()]


def sphere_v(angle_deg):
    a = np.deg2rad(angle_deg)
    return jnp.array([np.sin(a), -np.cos(a)])


# ------------------------------------------------------------------------------ argument types


@pytest.mark.parametrize(
    "kwargs,error,match",
    [
        (dict(mu="0.3"), TypeError, r"jaximpact.solve: mu must be a number.*string '0.3'"),
        (dict(mu=[0.1, "x"]), TypeError, r"jaximpact.solve: mu must be"),
        (dict(C=[[4.0, -3.0], [-3.0]]), ValueError, r"C must be a \(3, 3\) or \(2, 2\).*2, 1"),
        (dict(C="eye"), TypeError, r"jaximpact.solve: C must be"),
        (dict(C=None), TypeError, r"jaximpact.solve: C must be .*got None"),
        (dict(v=["0.6", "-1"]), TypeError, r"jaximpact.solve: v_minus must be .*string values"),
        (dict(v=jnp.array([1j, -1.0])), TypeError, r"v_minus must be .*complex"),
        (dict(rule=ji.RuleSpec(0, "0.5")), TypeError, r"the rule's coefficient must be a number"),
    ],
)
def test_non_numeric_arguments_are_named(kwargs, error, match):
    C = kwargs.get("C", ROD_C)
    v = kwargs.get("v", ROD_V)
    with pytest.raises(error, match=match):
        ji.solve(C, v, mu=kwargs.get("mu", 0.5), rule=kwargs.get("rule", ji.Newton(0.5)))


@pytest.mark.parametrize("cls", [ji.Newton, ji.Poisson, ji.Stronge, ji.Ivanov])
def test_rule_with_a_string_coefficient_is_named(cls):
    with pytest.raises(
        TypeError, match=re.escape(f"{cls.__name__}: the coefficient {cls.symbol} must be")
    ):
        cls("0.8")


def test_sphere_rebound_names_a_non_numeric_argument():
    with pytest.raises(TypeError, match="sphere_rebound: speed_m_s must be a number"):
        ji.sphere_rebound(30.0, "fast", mu=0.1, rule=ji.Newton(0.8), radius=1.0, mass=1.0)


def test_error_under_jit_is_self_contained():
    # Under jax.jit the message arrives inside JAX's error text: it names the argument and the fix.
    f = jax.jit(lambda k: ji.solve(ROD_C, ROD_V, mu=0.5, rule=ji.Newton(k)).p_end)
    with pytest.raises(Exception) as info:
        jax.block_until_ready(f(1.5))
    text = str(info.value)
    assert "Newton's e, Poisson's kappa and Stronge's eta* must lie in [0, 1]" in text
    assert "throw=False" in text
    assert "EQX_ON_ERROR" in ji.solve.__doc__ and "equinox.filter_jit" in ji.solve.__doc__


# ---------------------------------------------------------------- coefficients out of range


def test_out_of_range_rules_are_built_and_reported_per_row():
    # The README's promise: throw=False reports a coefficient out of range per row. A batch of
    # rules with one bad row: the other rows are the single solves.
    ks = jnp.array([0.5, 1.5, 0.8, jnp.nan])
    rules = ji.Newton(ks)
    out = jax.vmap(lambda r: ji.solve(ROD_C, ROD_V, mu=1.0, rule=r, throw=False))(rules)
    assert names(out) == ["successful", "coefficient_out_of_range", "successful", "nonfinite_input"]
    for i in (0, 2):
        one = ji.solve(ROD_C, ROD_V, mu=1.0, rule=ji.Newton(float(ks[i])))
        np.testing.assert_array_equal(out.impulse[i], one.impulse)
    assert np.all(np.isnan(np.asarray(out.impulse[1])))
    with pytest.raises(ValueError, match=r"Newton's coefficient e = 1.5 must lie in \[0, 1\]"):
        ji.solve(ROD_C, ROD_V, mu=1.0, rule=ji.Newton(1.5))
    # Poisson's kappa > 1 is outside the rule's range as well
    kappa = ji.solve(ROD_C, ROD_V, mu=1.0, rule=ji.Poisson(1.2), throw=False)
    assert names(kappa) == ["coefficient_out_of_range"]


# ------------------------------------------------------------------------------------ overflow


def test_overflow_is_a_status_never_a_success():
    v = ROD_V * 1e200  # finite, but Kelvin's formula overflows
    sol = ji.solve(ROD_C, v, mu=1.0, rule=ji.Newton(0.5), throw=False)
    assert names(sol) == ["overflow"] and not bool(sol.ok)
    with pytest.raises(ValueError, match="overflowed.*rescale the inputs"):
        ji.solve(ROD_C, v, mu=1.0, rule=ji.Newton(0.5))
    batch = jax.vmap(lambda v: ji.solve(ROD_C, v, mu=1.0, rule=ji.Newton(0.5), throw=False))(
        jnp.stack([ROD_V, v])
    )
    assert names(batch) == ["successful", "overflow"]
    one = ji.solve(ROD_C, ROD_V, mu=1.0, rule=ji.Newton(0.5))
    np.testing.assert_array_equal(batch.impulse[0], one.impulse)


# --------------------------------------------------------------- which coefficients allow what


def test_negative_ivanov_eta_can_leave_the_bodies_approaching():
    # The case: the paper's rod with eta = -0.5 ends in compression, V_n+ = -0.339.
    sol = ji.solve(ROD_C, ROD_V, mu=1.0, rule=ji.Ivanov(-0.5))  # valid input: no exception
    assert names(sol) == ["still_approaching"] and not bool(sol.ok)
    assert float(sol.v_plus[-1]) == pytest.approx(-0.3391165, abs=1e-6)  # the values are kept
    assert float(sol.p_end) < float(sol.p_compression)
    # without friction I0 = I1, so every eta < 0 ends in compression
    free = ji.solve(ROD_C, ROD_V, mu=None, rule=ji.Ivanov(-0.1))
    assert names(free) == ["still_approaching"]
    # with friction I0 > I1: a small negative eta may end between them, after compression (the
    # paper's use of eta < 0): a success, and energy is still lost
    ok = ji.solve(SPHERE_C, sphere_v(60.0), mu=0.3, rule=ji.Ivanov(-0.05))
    assert names(ok) == ["successful"]
    assert float(ok.p_compression) < float(ok.p_end) < float(ok.p_min_energy)
    assert float(ok.v_plus[-1]) > 0 and float(ok.energy_change) < 0


def test_the_other_rules_in_range_end_separating():
    # Newton's e >= 0, Poisson's kappa >= 0, Stronge's eta* >= 0 and Ivanov's eta >= 0 all end at
    # or after the end of compression (V_n+ >= 0), on the rod and on an oblique sphere.
    kinds = jnp.repeat(jnp.arange(4), 3)
    ks = jnp.tile(jnp.array([0.0, 0.5, 1.0]), 4)
    Cs = jnp.stack([ROD_C, SPHERE_C])
    vs = jnp.stack([ROD_V, sphere_v(30.0)])
    mus = jnp.array([1.0, 0.3])

    def one(C, v, mu, kind, k):
        return ji.solve(C, v, mu=mu, rule=ji.RuleSpec(kind, k), throw=False)

    rows = jax.vmap(one, in_axes=(None, None, None, 0, 0))
    out = jax.vmap(rows, in_axes=(0, 0, 0, None, None))(Cs, vs, mus, kinds, ks)
    assert names(out) == ["successful"] * 24
    assert np.all(np.asarray(out.v_plus[..., -1]) >= -1e-15)


def test_energy_gain_is_reported_not_flagged():
    # Newton's rule creates energy on the rod (the paper's Delta T = +9/175): reported in
    # energy_change (and a sweep's energy_gain column), with status successful; Poisson's kappa,
    # Stronge's eta* and Ivanov's eta in range never create it.
    newton = ji.solve(ROD_C, ROD_V, mu=1.0, rule=ji.Newton(0.8))
    assert names(newton) == ["successful"]
    assert float(newton.energy_change) == pytest.approx(9 / 175, abs=1e-14)
    for rule in (ji.Poisson(1.0), ji.Stronge(1.0), ji.Ivanov(1.0), ji.Ivanov(-1.0)):
        sol = ji.solve(ROD_C, ROD_V, mu=1.0, rule=rule, throw=False)
        assert float(sol.energy_change) <= 1e-15, rule


# ---------------------------------------------------------------------- the sphere's domain


def test_sphere_domain_agrees_with_the_data_files():
    # angle in [0, 90] from the normal and speed >= 0; 90 degrees and speed 0 are no impact; a
    # no-impact row has no observables (NaN), an invalid one the status invalid_input.
    angles = jnp.array([30.0, 120.0, 90.0, 30.0, -5.0, 0.0])
    speeds = jnp.array([1.0, 1.0, 1.0, -1.0, 1.0, 0.0])
    f = jax.vmap(
        lambda a, s: ji.sphere_rebound(
            a, s, mu=0.2, rule=ji.Newton(0.8), radius=1.0, mass=1.0, throw=False
        )
    )
    o = f(angles, speeds)
    assert names(o.solution) == [
        "successful",
        "invalid_input",
        "no_impact",
        "invalid_input",
        "invalid_input",
        "no_impact",
    ]
    assert float(o.normal_cor[0]) == pytest.approx(0.8)
    for name in ji.OBSERVABLES:
        assert np.all(np.isnan(np.asarray(o.get(name))[1:])), name
    np.testing.assert_array_equal(o.velocity[2], [1.0, 0.0, 0.0])  # grazing: unchanged
    with pytest.raises(ValueError, match="angle_deg = 120.*outside the domain"):
        ji.sphere_rebound(120.0, 1.0, mu=0.2, rule=ji.Newton(0.8), radius=1.0, mass=1.0)
    with pytest.raises(ValueError, match="speed_m_s = -1"):
        ji.sphere_rebound(30.0, -1.0, mu=0.2, rule=ji.Newton(0.8), radius=1.0, mass=1.0)
