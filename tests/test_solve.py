"""`jaximpact.solve`: the contract, validation, statuses and what is (not) computed."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import ROD_C, ROD_V, SPHERE_C, solve_cases

import jaximpact as ji

C3 = jnp.array([[2.0, 0.3, 0.4], [0.3, 1.5, -0.2], [0.4, -0.2, 1.0]])
V3 = jnp.array([0.5, -0.4, -1.0])


def test_solution_fields():
    sol = ji.solve(ROD_C, ROD_V, mu=1.0, rule=ji.Newton(0.8))
    for name in (
        "impulse",
        "v_plus",
        "energy_change",
        "p_compression",
        "p_min_energy",
        "p_end",
        "p_stick",
        "stuck",
        "coefficients",
        "status",
        "num_steps",
    ):
        assert hasattr(sol, name)
    assert set(sol.coefficients.as_dict()) == {"newton", "poisson", "stronge", "ivanov"}
    assert sol.impulse.shape == (2,)
    assert int(sol.num_steps) == 0 and not bool(sol.used_ode)
    assert ji.status_name(sol.status_code) == "successful"
    # V+ = V- + C I (2.3) and Kelvin's formula (2.5)
    np.testing.assert_allclose(sol.v_plus, ROD_V + ROD_C @ sol.impulse, atol=1e-15)
    assert abs(float(sol.energy_change) - 0.5 * float((ROD_V + sol.v_plus) @ sol.impulse)) < 1e-15


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(C=jnp.array([[1.0, 0.5], [0.4, 1.0]])), "not symmetric"),
        (dict(C=jnp.array([[1.0, 2.0], [2.0, 1.0]])), "not positive definite"),
        (dict(C=jnp.array([[1.0, 0.0], [0.0, jnp.nan]])), "NaN or infinite"),
        (dict(v=jnp.array([jnp.inf, -1.0])), "NaN or infinite"),
        (dict(mu=-0.1), "mu is negative"),
        (dict(mu=jnp.nan), "NaN or infinite"),
        (dict(C=jnp.eye(3)), "v_minus must have shape"),
        (dict(C=jnp.eye(4), v=jnp.ones(4)), "C must have shape"),
    ],
)
def test_bad_input_raises_naming_the_argument(kwargs, match):
    C = kwargs.get("C", ROD_C)
    v = kwargs.get("v", ROD_V)
    mu = kwargs.get("mu", 0.5)
    with pytest.raises(ValueError, match=match):
        ji.solve(C, v, mu=mu, rule=ji.Newton(0.5))


@pytest.mark.parametrize(
    "cls,value",
    [(ji.Newton, 1.2), (ji.Poisson, -0.1), (ji.Stronge, 1.5), (ji.Ivanov, -1.5), (ji.Ivanov, 1.01)],
)
def test_coefficient_out_of_range_raises(cls, value):
    # the rule is built (so that throw=False can report the row); solve raises, naming the range
    rule = cls(value)
    lo, hi = cls.bounds
    with pytest.raises(ValueError, match=rf"{cls.__name__}'s coefficient .* must lie in \[{lo:g}"):
        ji.solve(ROD_C, ROD_V, mu=0.5, rule=rule)
    sol = ji.solve(ROD_C, ROD_V, mu=0.5, rule=rule, throw=False)
    assert ji.status_name(sol.status_code) == "coefficient_out_of_range"


def test_coefficient_out_of_range_traced_is_reported():
    f = jax.jit(
        lambda k: ji.solve(ROD_C, ROD_V, mu=0.5, rule=ji.Newton(k), throw=False).status_code
    )
    assert ji.status_name(f(1.5)) == "coefficient_out_of_range"
    assert ji.status_name(f(0.5)) == "successful"


def test_throw_inside_jit_raises():
    f = jax.jit(lambda mu: ji.solve(ROD_C, ROD_V, mu=mu, rule=ji.Newton(0.5)).p_end)
    with pytest.raises(Exception, match="mu is negative"):
        jax.block_until_ready(f(-1.0))


@pytest.mark.parametrize("vn", [0.0, 0.3])
def test_separating_or_resting_contact_is_no_impact(vn):
    v = jnp.array([0.7, vn])
    sol = ji.solve(ROD_C, v, mu=0.5, rule=ji.Poisson(0.5))
    assert ji.status_name(sol.status_code) == "no_impact"
    np.testing.assert_array_equal(sol.impulse, [0.0, 0.0])
    np.testing.assert_array_equal(sol.v_plus, v)
    assert float(sol.energy_change) == 0.0
    assert np.isnan(float(sol.coefficients.newton))
    assert "no impact" in sol.messages()


def test_vmap_bad_rows_do_not_poison_others():
    # planar rows (closed form); the same on the integrated path is in test_vmap.py
    R2 = jnp.array([[2.0, -0.7], [-0.7, 1.5]])
    good = [(ROD_C, ROD_V, 1.0), (R2, jnp.array([-0.3, -0.5]), 0.2)]
    Cs = jnp.stack([ROD_C, ROD_C.at[0, 1].set(9.0), ROD_C, R2, -ROD_C, ROD_C])
    vs = jnp.stack(
        [ROD_V, ROD_V, ROD_V.at[0].set(jnp.nan), good[1][1], ROD_V, jnp.array([0.2, 0.5])]
    )
    mus = jnp.array([1.0, 0.5, 0.5, 0.2, 0.5, 0.5])
    f = jax.jit(jax.vmap(lambda C, v, mu: ji.solve(C, v, mu=mu, rule=ji.Stronge(0.7), throw=False)))
    out = f(Cs, vs, mus)
    names = [ji.status_name(c) for c in np.asarray(out.status_code)]
    assert names == [
        "successful",
        "c_not_symmetric",
        "nonfinite_input",
        "successful",
        "c_not_positive_definite",
        "no_impact",
    ]
    for i, (C, v, mu) in zip([0, 3], good):
        one = ji.solve(C, v, mu=mu, rule=ji.Stronge(0.7))
        np.testing.assert_allclose(out.impulse[i], one.impulse, rtol=1e-13, atol=1e-15)
    assert np.all(np.isnan(np.asarray(out.impulse[1])))
    negmu = jax.vmap(lambda mu: ji.solve(ROD_C, ROD_V, mu=mu, rule=ji.Newton(0.5), throw=False))(
        jnp.array([0.3, -1.0])
    )
    assert [ji.status_name(c) for c in np.asarray(negmu.status_code)] == [
        "successful",
        "negative_mu",
    ]
    assert isinstance(out.messages(), list) and "not symmetric" in out.messages()[1]


def _has_while(fn, *args):
    return "while" in str(jax.make_jaxpr(fn)(*args))


def test_planar_solve_has_no_while_loop():
    fn = lambda C, v, mu, k: ji.solve(C, v, mu=mu, rule=ji.Ivanov(k)).p_end  # noqa: E731
    assert not _has_while(fn, ROD_C, ROD_V, 1.0, 0.5)
    fn = lambda C, v, mu, k: ji.solve(C, v, mu=mu, rule=ji.Ivanov(k), method="ode").p_end  # noqa: E731
    assert _has_while(fn, ROD_C, ROD_V, 1.0, 0.5)


def test_frictionless_scene_builds_no_friction_machinery():
    fn = lambda C, v, k: ji.solve(C, v, mu=None, rule=ji.Newton(k)).p_end  # noqa: E731
    jaxpr = str(jax.make_jaxpr(fn)(C3, V3, 0.5))
    assert "while" not in jaxpr
    sol = ji.solve(C3, V3, mu=None, rule=ji.Newton(0.5))
    # mu = 0: V_n linear with slope (C n, n); I along n
    np.testing.assert_allclose(sol.impulse[:2], [0.0, 0.0], atol=0)
    assert abs(float(sol.p_compression) - 1.0 / 1.0) < 1e-15
    np.testing.assert_allclose(
        sol.impulse,
        ji.solve(C3, V3, mu=0.0 * jnp.ones(()), rule=ji.Newton(0.5)).impulse,
        atol=1e-15,
    )
    # a 3-D contact integrates only when its slip direction can turn
    assert _has_while(lambda C, v: ji.solve(C, v, mu=0.5, rule=ji.Newton(0.5)).p_end, C3, V3)


def test_paths_agree_where_direction_cannot_turn():
    # planar: the closed form against the integrator, every rule (one batch each: the rules as data;
    # the rod with rule classes on both paths is in test_reference_problems)
    rules = [("newton", 0.6), ("poisson", 0.6), ("stronge", 0.6), ("ivanov", 0.6), ("ivanov", -0.4)]
    cases = [(ROD_C, ROD_V, 1.0, name, k) for name, k in rules]
    a = solve_cases(cases)
    b = solve_cases(cases, method="ode")
    assert np.all(b.used_ode) and not np.any(a.used_ode)
    np.testing.assert_allclose(a.impulse, b.impulse, rtol=1e-9, atol=1e-10)
    assert np.all(np.abs(a.energy_change - b.energy_change) < 1e-9)


def test_status_enumeration_messages():
    """`Status` is the one table: the names and the messages are read from it, by code."""
    assert len(ji.STATUS_NAMES) == len(set(ji.STATUS_NAMES)) == len(ji.Status)
    for i, name in enumerate(ji.STATUS_NAMES):
        item = getattr(ji.Status, name)
        assert int(item._value) == i  # pyright: ignore
        assert ji.status_name(i) == ji.status_name(item) == name
        assert ji.status_message(i) == ji.Status[item] and ji.status_message(i)
    for i, name in enumerate(ji.COMPLIANT_STATUS_NAMES):
        assert int(getattr(ji.CompliantStatus, name)._value) == i  # pyright: ignore
    assert len(ji.COMPLIANT_STATUS_NAMES) == len(ji.CompliantStatus)


@pytest.mark.parametrize("name,value", [("rtol", -1e-6), ("rtol", 0.0), ("atol", np.nan)])
def test_bad_tolerance_raises_naming_it(name, value):
    with pytest.raises(ValueError, match=f"{name} must be a finite number > 0"):
        ji.solve(ROD_C, ROD_V, mu=0.5, rule=ji.Newton(0.5), **{name: value})


def test_tolerances_are_data_one_compilation():
    # rtol/atol traced under jit and vmap: one trace for every value, each row within its own
    # tolerance of the solve at that value as a Python float (a vmapped adaptive solve steps
    # slightly differently: README, "Accuracy")
    C = jnp.array([[2.0, 0.3, 0.2], [0.3, 1.5, -0.1], [0.2, -0.1, 1.0]])
    v = jnp.array([0.7, -0.3, -1.0])
    traces = []

    def p_end(r):
        traces.append(1)
        return ji.solve(C, v, mu=0.4, rule=ji.Newton(0.5), rtol=r, atol=r / 100).p_end

    f = jax.jit(jax.vmap(p_end))
    got = f(jnp.array([1e-6, 1e-9]))
    got2 = f(jnp.array([1e-7, 1e-10]))
    assert len(traces) == 1
    for r, g in zip([1e-6, 1e-9, 1e-7, 1e-10], list(got) + list(got2)):
        sol = ji.solve(C, v, mu=0.4, rule=ji.Newton(0.5), rtol=r, atol=r / 100, method="ode")
        assert bool(sol.used_ode)
        np.testing.assert_allclose(g, sol.p_end, rtol=10 * r)
        # a concrete rtol from 1e-10 on: `method="auto"` solves the turning slip by the slip angle
        # (no integration on this contact), as accurate
        auto = ji.solve(C, v, mu=0.4, rule=ji.Newton(0.5), rtol=r, atol=r / 100)
        assert not bool(auto.used_ode)
        np.testing.assert_allclose(auto.p_end, sol.p_end, rtol=10 * r)
    # a traced rtol, or one tighter than the slip angle's accuracy: the integration
    assert bool(ji.solve(C, v, mu=0.4, rule=ji.Newton(0.5), rtol=1e-11, atol=1e-13).used_ode)


# --------------------------------------------------------------------------------------------------
# compliance= (issue 14): the compliant solve through solve and sphere_rebound, and its refusals

HM = ji.HertzMindlin(poisson_ratio=0.23)


def test_compliance_through_solve_and_sphere_rebound():
    """The same options give the same numbers as `solve_compliant` (and `compliant_sphere_rebound`)
    called directly; `None` fields take the compliant defaults."""
    opts = ji.SolveOptions(rtol=1e-8, atol=1e-10, max_phases=6)
    v = jnp.array([0.4, -1.0])
    a = ji.solve(SPHERE_C, v, mu=0.3, rule=ji.Stronge(0.9), compliance=HM, options=opts)
    b = ji.solve_compliant(
        SPHERE_C, v, mu=0.3, rule=ji.Stronge(0.9), compliance=HM, rtol=1e-8, atol=1e-10,
        max_phases=6,
    )  # fmt: skip
    assert isinstance(a, ji.CompliantSolution)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert int(a.num_transitions) >= 1  # sticks: the tangential spring is in play
    kw = dict(mu=0.3, rule=ji.Stronge(0.9), radius=0.01, mass=0.02)
    o = ji.sphere_rebound(25.0, 2.0, compliance=HM, options=opts, **kw)
    d = ji.compliant_sphere_rebound(
        25.0, 2.0, compliance=HM, rtol=1e-8, atol=1e-10, max_phases=6, **kw
    )
    for x, y in zip(jax.tree_util.tree_leaves(o), jax.tree_util.tree_leaves(d)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # the compliant rebound differs from the rigid one, which sticks at 5/7
    rigid = ji.sphere_rebound(25.0, 2.0, **kw)
    assert abs(float(rigid.tangential_cor) - 5 / 7) < 1e-12
    assert abs(float(o.tangential_cor) - 5 / 7) > 1e-2
    # issue 14's limits through sphere_rebound (the same compiled program, other data): gross
    # sliding throughout is the rigid sliding result; mu = 0 leaves the tangential velocity alone
    kw_slide = kw | dict(mu=0.05)
    slide = ji.sphere_rebound(80.0, 2.0, compliance=HM, options=opts, **kw_slide)
    rigid_slide = ji.sphere_rebound(80.0, 2.0, **kw_slide)
    assert int(slide.solution.num_transitions) == 0 and not bool(slide.solution.stuck)
    for name in ("tangential_cor", "normal_cor", "rebound_spin_rad_s"):
        np.testing.assert_allclose(
            getattr(slide, name), getattr(rigid_slide, name), rtol=100 * 1e-8
        )
    free = ji.sphere_rebound(25.0, 2.0, compliance=HM, options=opts, **(kw | dict(mu=0.0)))
    np.testing.assert_allclose(free.tangential_cor, 1.0, rtol=1e-15)
    np.testing.assert_allclose(free.normal_cor, 0.9, rtol=100 * 1e-8)  # eta* of the normal force


def test_rigid_solve_traces_no_compliant_code():
    # without compliance the rigid planar solve is closed form: no loop; the compliant one has its
    # phases' scan and while loops
    def rigid(v):
        return ji.solve(SPHERE_C, v, mu=0.3, rule=ji.Stronge(0.9)).impulse

    def compliant(v):
        return ji.solve(SPHERE_C, v, mu=0.3, rule=ji.Stronge(0.9), compliance=HM).impulse

    v = jnp.array([0.4, -1.0])
    assert "while" not in str(jax.make_jaxpr(rigid)(v))
    assert "while" in str(jax.make_jaxpr(compliant)(v))


@pytest.mark.parametrize(
    "call,error,match",
    [
        (dict(rule=ji.Newton(0.8)), ValueError, r"only Stronge's energetic coefficient.*Newton"),
        (dict(rule=ji.Ivanov(0.8)), ValueError, r"rule=jaximpact.Stronge\(eta\)"),
        (dict(method="ode"), ValueError, "always integrated in time: leave method='auto'"),
        (dict(compliance="hertz-mindlin"), TypeError, "compliance must be None"),
    ],
)
def test_compliance_refusals(call, error, match):
    kw = dict(mu=0.3, rule=ji.Stronge(0.9), compliance=HM) | call
    with pytest.raises(error, match=match):
        ji.solve(SPHERE_C, jnp.array([0.4, -1.0]), **kw)
    if "compliance" not in call:
        with pytest.raises(error, match=match):
            ji.sphere_rebound(25.0, 2.0, radius=0.01, mass=0.02, **kw)


def test_compliant_sphere_has_no_particle():
    with pytest.raises(ValueError, match="particle=True has no compliant model"):
        ji.sphere_rebound(
            25.0, 2.0, mu=0.3, rule=ji.Stronge(0.9), radius=0.01, mass=0.02, particle=True,
            compliance=HM,
        )  # fmt: skip
