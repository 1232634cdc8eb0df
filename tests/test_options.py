"""`jaximpact.SolveOptions`: validation, the one way per call, and the same numbers through every entry
point (solve, impulse_path, sphere_rebound, sweep, fit, the command line).

The options of the entry-point tests are `rtol = 0.5` on head-on sphere impacts with Ivanov's
`eta = -0.2`: the rule ends the collision in compression (`V_n+ < 0`), which `solve` reports as
`still_approaching` unless `V_n+` is within `100 rtol |V-|` of zero: with these options the status is
`successful`. So an entry point that dropped the options would show it in the status, and the values
(closed form: no compilation of an integrator) are compared bit for bit (the sweep's sphere row, the
sphere kernel, to rounding).
"""

import json
import warnings

import diffrax as dfx
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import ROD_C, ROD_V

import jaximpact as ji
from jaximpact._cli import main

OPTS = ji.SolveOptions(rtol=0.5)
RULE = ji.Ivanov(-0.2)
MASS, RADIUS = 0.01, 0.005
ANGLES = np.array([0.0, 0.5, 1.0])
SPEED = 2.0


def _sphere_contact(angle_deg):
    """The sphere's planar `C` and contact velocity, as `sphere_rebound` builds them."""
    m, R = jnp.asarray(MASS), jnp.asarray(RADIUS)
    J = 0.4 * m * R * R
    k_t = 1.0 / m + R * R / J
    zero = jnp.zeros(())
    C = jnp.stack([jnp.stack([k_t, zero]), jnp.stack([zero, 1.0 / m])])
    a = jnp.deg2rad(jnp.asarray(angle_deg))
    speed = jnp.asarray(SPEED)
    v = jnp.stack([speed * jnp.sin(a), jnp.where(a == 90, 0.0, -speed * jnp.cos(a))])
    return C, v


def _assert_same(a, b):
    for x, y in zip(
        (a.impulse, a.v_plus, a.p_end, a.status_code), (b.impulse, b.v_plus, b.p_end, b.status_code)
    ):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.parametrize(
    "kwargs,error,match",
    [
        (dict(rtol=-1.0), ValueError, "rtol must be a finite number > 0"),
        (dict(atol=np.nan), ValueError, "atol must be a finite number > 0"),
        (dict(rtol=np.ones(2)), ValueError, "rtol must be a scalar"),
        (dict(rtol="1e-8"), TypeError, "rtol must be a number"),
        (dict(stick_tol=np.inf), ValueError, "stick_tol must be a finite number"),
        (dict(max_steps=0), ValueError, "max_steps must be a whole number >= 1"),
        (dict(max_steps=10.5), ValueError, "max_steps must be a whole number"),
        (dict(max_phases=0), ValueError, "max_phases must be a whole number >= 1"),
        (dict(method="rk4"), ValueError, "method must be one of 'auto'"),
        (dict(solver="dopri8"), TypeError, r"solver must be an adaptive diffrax solver.*Dopri8"),
        (dict(stiff_solver=dfx.Euler()), TypeError, "stiff_solver must be an adaptive"),
        (dict(adjoint="forward"), TypeError, "adjoint must be a diffrax adjoint"),
    ],
)
def test_invalid_options_name_the_field_and_the_fix(kwargs, error, match):
    with pytest.raises(error, match=match):
        ji.SolveOptions(**kwargs)
    with pytest.raises(error, match=match):  # a copy is validated again
        ji.SolveOptions().replace(**kwargs)


def test_static_fields_and_replace():
    o = ji.SolveOptions(rtol=1e-6, method="ode", solver=dfx.Tsit5())
    assert o.replace(rtol=1e-7) == ji.SolveOptions(rtol=1e-7, method="ode", solver=dfx.Tsit5())
    assert hash(o) == hash(ji.SolveOptions(rtol=1e-6, method="ode", solver=dfx.Tsit5()))
    # a tolerance is data (a leaf), the method and the solver structure (static)
    import jax

    assert jax.tree_util.tree_leaves(o) == [1e-6]


def test_one_way_per_call():
    base = ji.solve(ROD_C, ROD_V, mu=1.0, rule=ji.Newton(0.5), options=OPTS)
    with pytest.raises(TypeError, match="either as options=SolveOptions.*not both"):
        ji.solve(ROD_C, ROD_V, mu=1.0, rule=ji.Newton(0.5), options=OPTS, rtol=1e-3)
    with pytest.raises(TypeError, match="unknown option 'rtl'; the solver options are rtol"):
        ji.solve(ROD_C, ROD_V, mu=1.0, rule=ji.Newton(0.5), rtl=1e-3)
    with pytest.raises(TypeError, match="options must be a jaximpact.SolveOptions"):
        ji.solve(ROD_C, ROD_V, mu=1.0, rule=ji.Newton(0.5), options={"rtol": 0.5})
    # the keywords are a shorthand for the same Module: the same program, the same numbers
    _assert_same(ji.solve(ROD_C, ROD_V, mu=1.0, rule=ji.Newton(0.5), rtol=0.5), base)
    with pytest.warns(DeprecationWarning, match="path= is deprecated, use method="):
        old = ji.solve(ROD_C, ROD_V, mu=1.0, rule=ji.Newton(0.5), path="closed_form", rtol=0.5)
    _assert_same(old, base)
    with pytest.raises(TypeError, match="method= only"):
        ji.solve(ROD_C, ROD_V, mu=1.0, rule=ji.Newton(0.5), path="ode", method="ode")


def test_the_options_change_the_outcome():
    """The premise of the entry-point tests: these options give another status than the defaults."""
    C, v = _sphere_contact(0.0)
    assert ji.status_name(ji.solve(C, v, mu=0.2, rule=RULE).status_code) == "still_approaching"
    assert ji.status_name(ji.solve(C, v, mu=0.2, rule=RULE, options=OPTS).status_code) == (
        "successful"
    )


def test_solve_and_impulse_path():
    a = ji.solve(ROD_C, ROD_V, mu=1.0, rule=RULE, options=OPTS)
    path = ji.impulse_path(ROD_C, ROD_V, mu=1.0, rule=RULE, options=OPTS, num=5)
    _assert_same(path.solution, a)
    assert ji.status_name(a.status_code) == "successful"
    with pytest.warns(DeprecationWarning, match="impulse_path: solver options as keywords"):
        old = ji.impulse_path(ROD_C, ROD_V, mu=1.0, rule=RULE, rtol=0.5, num=5)
    _assert_same(old.solution, a)


def test_sphere_rebound():
    for angle in ANGLES:
        o = ji.sphere_rebound(
            angle, SPEED, mu=0.2, rule=RULE, radius=RADIUS, mass=MASS, options=OPTS
        )
        C, v = _sphere_contact(angle)
        _assert_same(o.solution, ji.solve(C, v, mu=0.2, rule=RULE, options=OPTS))
        assert ji.status_name(o.solution.status_code) == "successful"
    with pytest.warns(DeprecationWarning, match="sphere_rebound: solver options as keywords"):
        old = ji.sphere_rebound(0.0, SPEED, mu=0.2, rule=RULE, radius=RADIUS, mass=MASS, rtol=0.5)
    assert ji.status_name(old.solution.status_code) == "successful"


def test_sweep():
    kw = dict(grid={"angle_deg": ANGLES}, speed_m_s=SPEED, mu=0.2, coef=-0.2, rules="ivanov")
    kw.update(radius=RADIUS, mass=MASS, progress=False)
    r = ji.sweep("sphere", options=OPTS, **kw)
    assert list(r["status"]) == ["successful"] * len(ANGLES)
    for i, angle in enumerate(ANGLES):
        C, v = _sphere_contact(angle)
        s = ji.solve(C, v, mu=0.2, rule=RULE, options=OPTS)
        # the sweep's sphere row is the sphere kernel (`_sphere_kernel`): `solve`'s closed form to
        # rounding (its status above is what shows the options arrived)
        eps = 4 * np.finfo(np.float64).eps
        np.testing.assert_allclose(r["impulse_t1"][i], s.impulse[0], rtol=eps, atol=0)
        np.testing.assert_allclose(r["impulse_n"][i], s.impulse[1], rtol=eps, atol=0)
        np.testing.assert_allclose(r["v_plus_n"][i], s.v_plus[1], rtol=eps, atol=0)
    assert list(ji.sweep("sphere", **kw)["status"]) == ["still_approaching"] * len(ANGLES)
    with pytest.warns(DeprecationWarning, match="solve_options= is deprecated"):
        old = ji.sweep("sphere", solve_options={"rtol": 0.5}, **kw)
    assert list(old["status"]) == ["successful"] * len(ANGLES)
    with pytest.raises(TypeError, match="options=SolveOptions"):
        ji.sweep("sphere", options=OPTS, solve_options={"rtol": 0.5}, **kw)


def test_fit_normalises_its_options():
    """The fit's options are a static argument of its programs: hashable, "auto" as the closed form
    (a sphere's slip never turns), the default as None (the stored default program)."""
    from jaximpact._fit import _fit_options

    assert _fit_options(None) is None and _fit_options(ji.SolveOptions()) is None
    got = _fit_options(ji.SolveOptions(rtol=np.float64(1e-3)))
    assert got == ji.SolveOptions(rtol=1e-3, method="closed_form") and type(got.rtol) is float
    assert hash(got) == hash(ji.SolveOptions(rtol=1e-3, method="closed_form"))
    with pytest.raises(TypeError, match="options must be a jaximpact.SolveOptions"):
        _fit_options({"rtol": 1e-3})


@pytest.mark.slow  # a fit program of its own (its options are static): ~20 s of compilation
def test_fit_passes_its_options_to_the_model():
    """`fit(options=...)`: the fitted model's values are `sphere_rebound`'s with the same options."""
    data = ji.load_dataset("kharaz2001").select(max_angle=20)
    opts = ji.SolveOptions(rtol=1e-3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ji.FitWarning)
        f = ji.fit(data, rule="newton", options=opts, starts=1, max_iter=2, polish_iter=1)
    assert f._model.options == opts.replace(method="closed_form")
    got = f.predict(data.angle_deg, "tangential_cor", data.speed_m_s)
    s = data.setup
    for i, (a, v) in enumerate(zip(data.angle_deg, data.speed_m_s)):
        o = ji.sphere_rebound(
            a, v, mu=f.mu, rule=ji.Newton(f.coefficient), radius=s.radius_m, mass=s.mass_kg,
            inertia=s.inertia_kg_m2, options=opts.replace(method="closed_form"),
        )  # fmt: skip
        np.testing.assert_allclose(got[i], o.tangential_cor, rtol=1e-14)


def test_command_line_builds_the_same_options(capsys):
    from jaximpact import _cli, _compliance, _options

    assert _cli.METHOD_NAMES == _options.METHODS
    assert _cli.SOLVER_CHOICES == tuple(_options.SOLVER_NAMES)
    assert _cli.COMPLIANCE_CHOICES == _compliance.COMPLIANCE_NAMES
    argv = ["solve", "--C", "4,-3;-3,4", "--v-minus", "0.6,-1", "--mu", "1", "--rule", "ivanov"]
    argv += ["--coef", "-0.2", "--rtol", "0.5", "--method", "closed_form"]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    sol = ji.solve(ROD_C, ROD_V, mu=1.0, rule=RULE, options=ji.SolveOptions(rtol=0.5))
    assert out["status"] == "successful"
    np.testing.assert_array_equal(out["impulse"], np.asarray(sol.impulse))
    assert main(argv[:-4]) == 1  # without the options: still approaching (exit 1)
    capsys.readouterr()
    assert main(argv[:-2] + ["--rtol", "-1"]) == 2
    assert "--rtol: rtol must be a finite number > 0" in capsys.readouterr().err


def test_every_solving_command_has_the_option_flags():
    from jaximpact._cli import build_parser, solve_options_from_args

    parser = build_parser()
    flags = ["--method", "ode", "--rtol", "1e-7", "--atol", "1e-9", "--max-steps", "100"]
    flags += ["--solver", "tsit5"]
    want = ji.SolveOptions(method="ode", rtol=1e-7, atol=1e-9, max_steps=100, solver=dfx.Tsit5())
    for command in (["solve"], ["fit"], ["sweep", "--angles", "30", "--out", "x.csv"]):
        args = parser.parse_args(command + flags)
        assert solve_options_from_args(args) == want
    old = parser.parse_args(["solve", "--path", "angle"])  # the deprecated flag
    assert solve_options_from_args(old) == ji.SolveOptions(method="angle")
    assert solve_options_from_args(parser.parse_args(["fit"])) == ji.SolveOptions()
