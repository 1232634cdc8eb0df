"""`jaximpact.sweep`: grids and tables, per-row status, chunking, columns, tables out, plots and the
`jaximpact sweep` command.

Compilation dominates the cost here (a few seconds per rule and signature), so most tests share one
signature: the sphere, Ivanov's rule, float64, chunks of 1024 rows (the compiled kernels are cached
between sweeps)."""

import math
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaximpact import Ivanov, Newton, _sweep, rod_on_plane, solve, sphere_on_plane, sphere_rebound
from jaximpact._cli import main
from jaximpact._sweep import REGIMES, SweepResult, _build_plan, parse_values, sweep

CHUNK = 1024  # one tile: the smallest chunk on one device
ANGLES = [0.0, 10.0, 30.0, 45.0, 60.0, 75.0, 89.0]
SPEEDS = [1.0, 3.0]
MUS = [0.0, 0.12, 0.5]


@pytest.fixture(scope="module")
def base():
    """The shared sweep: 7 angles x 2 speeds x 3 mu, Ivanov eta = 0.8."""
    return sweep(
        "sphere",
        grid={"angle_deg": ANGLES, "speed_m_s": SPEEDS, "mu": MUS},
        coef=0.8,
        rules="ivanov",
        chunk_size=CHUNK,
    )


BIG = {"angle_deg": np.linspace(0.0, 89.0, 90), "speed_m_s": [0.5, 1.0, 2.0, 4.0], "mu": MUS}


@pytest.fixture(scope="module")
def big():
    """1080 rows: two chunks of 1024."""
    return sweep("sphere", grid=BIG, coef=0.8, rules="ivanov", chunk_size=CHUNK)


@pytest.fixture(scope="module")
def reference():
    """One row at a time, jitted but not vmapped: the library's own sphere_rebound."""

    @jax.jit
    def one(angle, speed, mu):
        o = sphere_rebound(angle, speed, mu=mu, rule=Ivanov(0.8), radius=1.0, mass=1.0, throw=False)
        return {
            "normal_cor": o.normal_cor,
            "tangential_cor": o.tangential_cor,
            "loss_coefficient": o.loss_coefficient,
            "rebound_spin_rad_s": o.rebound_spin_rad_s,
            "rebound_angle_deg": o.rebound_angle_deg,
            "p_end": o.solution.p_end,
            "energy_change": o.solution.energy_change,
            "coef_newton": o.solution.coefficients.newton,
            "status": o.solution.status_code,
        }

    return lambda *row: {k: np.asarray(v) for k, v in one(*row).items()}


# --------------------------------------------------------------------------------------------------
# Ranges


def test_parse_values():
    np.testing.assert_array_equal(parse_values("2.5"), [2.5])
    np.testing.assert_array_equal(parse_values("1, 2,5"), [1.0, 2.0, 5.0])
    assert len(parse_values("0:89:0.5")) == 179
    assert parse_values("0:89:0.5")[-1] == 89.0
    np.testing.assert_array_equal(parse_values("0:1:0.3"), [0.0, 0.3, 0.6, 0.9])
    # decimal: the same floats as the literals
    assert parse_values("0:1:0.1").tolist() == [float(f"0.{i}") for i in range(10)] + [1.0]
    np.testing.assert_array_equal(parse_values("10:0:-5"), [10.0, 5.0, 0.0])
    np.testing.assert_array_equal(parse_values("0:2:1,5"), [0.0, 1.0, 2.0, 5.0])
    np.testing.assert_array_equal(parse_values("1e-3:3e-3:1e-3"), [0.001, 0.002, 0.003])
    assert np.isnan(parse_values("nan")[0])


@pytest.mark.parametrize(
    "text, match",
    [
        ("1:2", "expected start:stop:step"),
        ("0:1:2:3", "expected start:stop:step"),
        ("a:1:0.1", "not a number"),
        ("0:1:0", "nonzero"),
        ("1:0:1", "never reaches"),
        ("0:inf:1", "finite"),
        ("", "empty value"),
        ("1,,2", "empty value"),
        ("x", "not a number"),
    ],
)
def test_parse_values_errors(text, match):
    with pytest.raises(ValueError, match=match) as e:
        parse_values(text, "--angles")
    assert "--angles" in str(e.value) and "\n" not in str(e.value)


# --------------------------------------------------------------------------------------------------
# Values, order, status


def test_grid_rows_match_sphere_rebound(base, reference):
    assert isinstance(base, SweepResult)
    assert len(base) == len(ANGLES) * len(SPEEDS) * len(MUS)
    # C order: the last axis (mu) varies fastest
    assert base["angle_deg"][:4].tolist() == [0.0, 0.0, 0.0, 0.0]
    assert base["mu"][:4].tolist() == [0.0, 0.12, 0.5, 0.0]
    assert base["speed_m_s"][:4].tolist() == [1.0, 1.0, 1.0, 3.0]
    assert set(base["rule"]) == {"ivanov"}
    assert np.all(base.ok)
    assert base.info["n_ode_rows"] == 0 and not base["used_ode"].any()
    for i in (0, 5, 17, 26, 40):
        ref = reference(base["angle_deg"][i], base["speed_m_s"][i], base["mu"][i])
        for k, v in ref.items():
            got = base.codes(k)[i] if k == "status" else base[k][i]
            np.testing.assert_allclose(got, v, rtol=1e-12, atol=1e-14, err_msg=f"{k} row {i}")


def test_table_equals_grid(base):
    rows = np.arange(len(base))[::-1]  # any order
    table = {k: base[k][rows] for k in ("angle_deg", "speed_m_s", "mu")}
    res = sweep("sphere", table=table, coef=0.8, rules="ivanov", chunk_size=CHUNK)
    assert res.swept == ("angle_deg", "speed_m_s", "mu")
    for k in base.outputs:
        np.testing.assert_array_equal(res[k], base[k][rows], err_msg=k)


def test_chunk_size_does_not_change_results(big):
    other = sweep("sphere", grid=BIG, coef=0.8, rules="ivanov", chunk_size=2 * CHUNK)
    assert big.info["n_chunks"] == 2 and other.info["n_chunks"] == 1
    assert big.info["chunk_size"] == CHUNK and other.info["chunk_size"] == 2 * CHUNK
    for k in big.outputs:
        np.testing.assert_array_equal(other[k], big[k], err_msg=k)


def test_grid_columns_are_the_rows_of_the_grid():
    """The host's grid columns (slices of periodic patterns, runs of the slow axes) are the
    rows of the grid in C order, bit for bit, for any range; a vector-valued axis too."""
    from jaximpact._sweep import _Inputs

    rng = np.random.default_rng(0)
    for shape in [(7, 2, 3), (1, 5), (3, 1, 4, 6), (2, 3000)]:
        grid = {f"a{i}": rng.normal(size=n) for i, n in enumerate(shape)}
        grid["a0"] = rng.normal(size=(shape[0], 2, 2))  # per-row shape (2, 2)
        shapes = {k: v.shape[1:] for k, v in grid.items()}
        inputs = _Inputs(grid=grid, table=None, consts={}, dtype=np.float64, shapes=shapes)
        n = inputs.n
        for rows in (1, 5, 64, 4096):
            for start in {0, 1, 2, 13, max(n - rows, 0), n // 2} & set(range(n)):
                stop = min(start + rows, n)
                want = inputs.take_index(np.arange(start, stop))
                got = inputs.take(start, stop, tuple(grid))
                for k in grid:
                    np.testing.assert_array_equal(got[k], want[k], err_msg=f"{shape} {start} {k}")


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_grid_on_the_devices_matches_the_host(big, tmp_path, monkeypatch, fmt):
    """A grid computed on the devices from the row index (the default off the CPU) gives the
    rows, statuses and file of the grid built on the host, over several chunks and padding."""
    import jaximpact._sweep as sw

    got = {}
    for on_device in (True, False):
        monkeypatch.setattr(sw._plan, "_GRID_ON_DEVICE", on_device)
        path = tmp_path / f"{on_device}.{fmt}"
        r = sweep("sphere", grid=BIG, coef=0.8, chunk_size=CHUNK, out=path, keep="all")
        assert r.info["grid_on_device"] is on_device
        assert r.info["n_chunks"] == -(-len(r) // CHUNK) >= 2 and len(r) % CHUNK  # padded
        got[on_device] = (r, path)
    (dev, dev_path), (host, host_path) = got[True], got[False]
    assert dev.status_counts() == host.status_counts() == big.status_counts()
    for k in host.outputs:
        np.testing.assert_array_equal(dev._raw(k), host._raw(k), err_msg=k)
        np.testing.assert_array_equal(host._raw(k), big._raw(k), err_msg=k)
    if fmt == "csv":
        assert dev_path.read_text() == host_path.read_text()
    else:
        import pandas as pd
        import pyarrow.parquet as pq

        a, b = pq.read_table(dev_path), pq.read_table(host_path)
        assert a.schema.equals(b.schema)
        pd.testing.assert_frame_equal(a.to_pandas(), b.to_pandas(), check_exact=True)


def _fake_ode_rows(monkeypatch, extra=None):
    """Replace the sweep's ODE row (and its compiled-kernel cache key) by a cheap one that marks the
    rows it receives: the outputs' structure, zeros, `num_steps = -7`, plus `extra(x)`'s columns."""
    import jaximpact._sweep as sw

    real_row = sw._Plan.row

    def fake_row(self, rule_name, mode="cf"):
        f = real_row(self, rule_name, "cf")
        if mode == "cf":
            return f

        def marked(x, c):
            spec = jax.eval_shape(f, x, c)
            spec.pop("_needs_ode")
            out = {k: jnp.zeros(v.shape, v.dtype) for k, v in spec.items()}
            out["num_steps"] = jnp.asarray(-7, spec["num_steps"].dtype)
            if extra is not None:
                out.update(extra(x))
            return out

        return marked

    monkeypatch.setattr(sw._Plan, "row", fake_row)
    real_key = sw._Plan.kernel_key
    monkeypatch.setattr(
        sw._Plan,
        "kernel_key",
        lambda self, r, mode: None if mode == "ode" else real_key(self, r, mode),
    )


def test_grid_on_the_devices_feeds_the_ode_rows(monkeypatch):
    """A 3-D grid computed on the devices: the closed-form program returns the rows' inputs, and
    the rows that can turn go to the ODE program with them (a cheap fake that returns `mu`)."""
    import jaximpact._sweep as sw

    _fake_ode_rows(monkeypatch, lambda x: {"p_end": x["mu"] + 1000.0})
    monkeypatch.setattr(sw._plan, "_GRID_ON_DEVICE", True)
    C = np.array([[2.0, 0.3, 0.2], [0.3, 1.5, 0.1], [0.2, 0.1, 1.0]])
    mus = np.linspace(0.0, 0.9, 10)
    grid = {"mu": mus, "v_minus": np.array([[0.5, 0.2, -1.0], [0.0, 0.0, -1.0]])}
    res = sweep("generic", grid=grid, C=C, coef=0.6, rules="newton")
    assert res.info["grid_on_device"]
    turning = (res["mu"] > 0) & (res["v_minus_0"] != 0)
    assert turning.sum() == 9 and res.info["n_ode_rows"] == 9
    np.testing.assert_array_equal(res["num_steps"] == -7, turning)
    np.testing.assert_array_equal(res["p_end"][turning], res["mu"][turning] + 1000.0)
    np.testing.assert_array_equal(res["mu"], np.repeat(mus, 2))


def test_chunk_size_from_budget():
    grid = {"angle_deg": np.linspace(0, 89, 50), "mu": np.linspace(0, 1, 30)}
    res = sweep("sphere", grid=grid, coef=0.8)
    assert res.info["chunk_size"] == 2 * CHUNK and res.info["n_chunks"] == 1  # 1500 rows
    # a budget with room for 1.5 tiles of rows besides the kept columns and the tile temporaries
    import jaximpact._sweep as sw

    info = res.info
    tight = (
        info["kept_bytes"] + sw._TEMP_BYTES_PER_ROW * CHUNK + 3 * CHUNK * info["bytes_per_row"] // 2
    )
    small = sweep("sphere", grid=grid, coef=0.8, memory_budget_bytes=tight)
    assert small.info["chunk_size"] == CHUNK and small.info["n_chunks"] == 2
    np.testing.assert_array_equal(small["normal_cor"], res["normal_cor"])
    assert res.info["measured_chunk_bytes"] < res.info["memory_budget_bytes"]


def test_bad_rows_get_statuses_and_good_rows_their_values(base, tmp_path):
    good = {k: base[k][[3, 20, 33]] for k in ("angle_deg", "speed_m_s", "mu")}
    table = {
        "angle_deg": [good["angle_deg"][0], 30.0, good["angle_deg"][1], 45.0, good["angle_deg"][2]],
        "speed_m_s": [
            good["speed_m_s"][0],
            np.nan,
            good["speed_m_s"][1],
            2.0,
            good["speed_m_s"][2],
        ],
        "mu": [good["mu"][0], 0.3, good["mu"][1], -0.2, good["mu"][2]],
    }
    res = sweep("sphere", table=table, coef=0.8, rules="ivanov", chunk_size=CHUNK)
    assert res.status.tolist() == [
        "successful",
        "nonfinite_input",
        "successful",
        "negative_mu",
        "successful",
    ]
    assert np.isnan(res["normal_cor"][[1, 3]]).all() and np.isnan(res["p_end"][[1, 3]]).all()
    assert res["regime"][1] == "failed" and not res["energy_gain"][1]
    assert res.status_counts() == {"successful": 3, "nonfinite_input": 1, "negative_mu": 1}
    for k in base.outputs:
        np.testing.assert_array_equal(res[k][[0, 2, 4]], base[k][[3, 20, 33]], err_msg=k)
    # Streamed to a file with nothing kept in memory, the counts are still there (counted per
    # chunk); a selection does not claim the whole sweep's counts as its own.
    streamed = sweep(
        "sphere", table=table, coef=0.8, rules="ivanov", chunk_size=CHUNK, out=tmp_path / "s.csv"
    )
    assert tuple(streamed.outputs) == ()
    assert streamed.status_counts() == res.status_counts()
    assert res.select(rule="ivanov").status_counts() == res.status_counts()


def test_no_impact_invalid_input_and_coefficient_range_rows():
    # The data files' domain: an angle in [0, 90] from the normal, a speed >= 0. Outside it a row
    # is invalid_input (100 or 120 degrees, a speed of -1); 90 degrees (grazing) and speed 0 are
    # no impact, with no observables (NaN, not a normal COR of -1); coef = 1.5 is out of range.
    res = sweep(
        "sphere",
        table={
            "angle_deg": [100.0, 30.0, 120.0, 30.0, 90.0, 30.0],
            "speed_m_s": [1.0, 1.0, 1.0, -1.0, 1.0, 0.0],
            "mu": [0.1] * 6,
        },
        coef=0.8,
        rules="ivanov",
        chunk_size=CHUNK,
    )
    assert res.status.tolist() == [
        "invalid_input",
        "successful",
        "invalid_input",
        "invalid_input",
        "no_impact",
        "no_impact",
    ]
    assert res["regime"].tolist()[4:] == ["no_impact", "no_impact"]
    for name in ("normal_cor", "tangential_cor", "loss_coefficient", "rebound_angle_deg"):
        assert np.isnan(res[name][[0, 2, 3, 4, 5]]).all(), name
    assert res["normal_cor"][1] > 0
    bad = sweep(
        "sphere",
        table={"angle_deg": [30.0], "speed_m_s": [1.0], "mu": [0.1], "coef": [1.5]},
        rules="ivanov",
        chunk_size=CHUNK,
    )
    assert bad.status.tolist() == ["coefficient_out_of_range"]


def test_rule_names_resolve_as_everywhere_else():
    """The sweep resolves a rule as `fit` and `rule_from_name` do (one resolver): any case, a
    class, `all`; an unknown name gets the same message."""
    from jaximpact import fit, rule_from_name

    assert _sweep._rule_names(("Newton", Ivanov)) == ("newton", "ivanov")
    assert _sweep._rule_names(Newton) == ("newton",)
    assert _sweep._rule_names("ALL") == ("newton", "poisson", "stronge", "ivanov")
    message = "unknown rule 'hertz': expected one of newton, poisson, stronge, ivanov"
    for call in (
        lambda: _sweep._rule_names("hertz"),
        lambda: rule_from_name("hertz", 0.5),
        lambda: fit("kharaz2001", rule="hertz"),
    ):
        with pytest.raises(ValueError, match=message):
            call()


def test_several_rules_are_rule_major(base):
    res = sweep(
        "sphere",
        grid={"angle_deg": ANGLES, "speed_m_s": SPEEDS, "mu": MUS},
        coef=0.8,
        rules=("newton", "ivanov"),
        chunk_size=CHUNK,
    )
    n = len(base)
    assert len(res) == 2 * n and res.rules == ("newton", "ivanov")
    assert res["rule"][:n].tolist() == ["newton"] * n and res["rule"][n:].tolist() == ["ivanov"] * n
    for k in base.outputs:
        np.testing.assert_array_equal(res[k][n:], base[k], err_msg=k)
    # Newton's rule ends where the normal coefficient is e
    newton = res.select(rule="newton")
    np.testing.assert_allclose(newton["coef_newton"][newton.ok], 0.8, rtol=1e-12)
    np.testing.assert_allclose(newton["normal_cor"][newton.ok], 0.8, rtol=1e-12)


def test_float32_sweep(base):
    res = sweep(
        "sphere",
        grid={"angle_deg": ANGLES, "speed_m_s": SPEEDS, "mu": MUS},
        coef=0.8,
        rules="ivanov",
        chunk_size=CHUNK,
        dtype=jnp.float32,
    )
    assert res["normal_cor"].dtype == np.float32 and res["angle_deg"].dtype == np.float32
    assert res.info["dtype"] == "float32" and np.all(res.ok)
    for k in ("normal_cor", "loss_coefficient", "rebound_angle_deg", "p_end"):
        np.testing.assert_allclose(res[k], base[k], rtol=2e-4, atol=2e-5, err_msg=k)
    np.testing.assert_array_equal(res["regime"], base["regime"])


# --------------------------------------------------------------------------------------------------
# What is simulated


def _jaxpr_text(plan, mode="cf"):
    x = {k: jnp.zeros((4,) + s, plan.dtype) for k, (s, _) in plan.x_spec.items()}
    return str(jax.make_jaxpr(jax.vmap(plan.row(plan.rules[0], mode), in_axes=(0, None)))(x, {}))


@pytest.mark.parametrize(
    "scene, params",
    [
        ("sphere", dict(angle_deg=30.0, mu=0.2, coef=0.8)),  # planar
        ("sphere", dict(angle_deg=30.0, mu=0.2, coef=0.8, spin_x_rad_s=3.0)),  # 3-D, isotropic
        ("sphere", dict(angle_deg=30.0, mu=0.0, coef=0.8)),  # frictionless
        ("rod", dict(angle_deg=30.0, mu=1.0, coef=0.8)),
        ("generic", dict(C=np.diag([2.0, 1.0]), v_minus=[0.5, -1.0], mu=0.3, coef=0.5)),
        (
            "generic",
            dict(C=np.eye(3) + 0.3, v_minus=[0.5, 0.2, -1.0], mu=0.0, coef=0.5),
        ),  # 3-D frictionless
    ],
)
def test_closed_form_sweeps_have_no_while_loop(scene, params):
    plan = _build_plan(scene, None, None, "ivanov", None, None, params)
    assert not plan.partition
    assert "while" not in _jaxpr_text(plan)


def test_3d_friction_sweep_partitions():
    plan = _build_plan(
        "generic",
        None,
        None,
        "newton",
        None,
        None,
        dict(C=np.eye(3) + 0.3, v_minus=[0.5, 0.2, -1.0], mu=0.4, coef=0.5),
    )
    assert plan.partition
    assert "while" not in _jaxpr_text(plan, "cf")  # every row first: closed form and the mask


def _generic_table(n=40, seed=3):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, 3, 3))
    C = np.einsum("nij,nkj->nik", A, A) + 0.5 * np.eye(3)
    v = rng.normal(size=(n, 3))
    v[:, 2] = -np.abs(v[:, 2]) - 0.2
    mu = rng.uniform(0.1, 1.0, n)
    v[:8, :2] = 0.0  # no initial slip: cannot turn
    C[8:16] = np.diag([2.0, 2.0, 1.0])  # tangentially isotropic and uncoupled: cannot turn
    mu[16:20] = 0.0
    return {"C": C, "v_minus": v, "mu": mu}


def test_3d_sweep_sends_only_turning_rows_to_the_ode(monkeypatch):
    """The plumbing, without compiling diffrax: the ODE kernel is replaced by one that marks the
    rows it receives; they must be exactly the rows that can turn, and land back in place."""

    table = _generic_table()
    _fake_ode_rows(monkeypatch)
    res = sweep("generic", table=table, coef=0.6, rules="newton")
    turning = np.arange(40) >= 20
    np.testing.assert_array_equal(res["num_steps"] == -7, turning)
    np.testing.assert_array_equal(res["p_end"][turning], 0.0)  # written back in place
    assert np.all(res["p_end"][~turning] > 0)
    assert res.info["n_ode_rows"] == 20 and res.info["ode_chunk_size"] == 128


@pytest.mark.slow
def test_3d_sweep_with_ode_rows_matches_solve():
    table = _generic_table()
    res = sweep("generic", table=table, coef=0.6, rules="newton")
    assert res.info["n_ode_rows"] == 20
    np.testing.assert_array_equal(res["used_ode"], np.arange(40) >= 20)
    for i in (0, 9, 17, 25, 39):
        sol = solve(
            table["C"][i], table["v_minus"][i], mu=table["mu"][i], rule=Newton(0.6), throw=False
        )
        # ODE rows agree to the integration tolerance (XLA rounds a row differently by its
        # position in a batch, and the adaptive step control amplifies it), closed form exactly.
        tol = 1e-9 if res["used_ode"][i] else 1e-13
        np.testing.assert_allclose(res["impulse_n"][i], sol.impulse[2], rtol=tol)
        np.testing.assert_allclose(res["energy_change"][i], sol.energy_change, rtol=tol, atol=tol)


# --------------------------------------------------------------------------------------------------
# Other scenes


def test_rod_paper_example():
    # Section 3.2: L = m = 1, J = 1/6, phi = pi/4, mu = 1, Newton e = 0.8, V- = (0.6, -1).
    res = sweep(
        "rod",
        table={"mu": [1.0, 0.05]},
        v_n=-1.0,
        v_t=0.6,
        inertia=1.0 / 6.0,
        coef=0.8,
        rules="newton",
    )
    assert res["p_end"][0] == pytest.approx(27 / 35, rel=1e-12)
    assert res["energy_change"][0] == pytest.approx(9 / 175, rel=1e-12)
    assert res["p_stick"][0] == pytest.approx(0.6 / 7, rel=1e-12)
    assert res["energy_gain"][0] and res["regime"][0] == "stick"
    # mu = 0.05 < |c / k| = 3/4: slip stops but cannot stick, so it reverses
    assert res["regime"][1] == "reversal" and res["reversed"][1] and not res["stuck"][1]
    scene = rod_on_plane(
        half_length=1.0, mass=1.0, inertia=1 / 6, phi=math.pi / 4, v_n=-1.0, v_t=0.6
    )
    loss = -res["energy_change"][0] / float(scene.kinetic_energy())
    assert res["loss_coefficient"][0] == pytest.approx(loss, rel=1e-12)
    assert res.columns[:3] == ("mu", "v_n", "v_t")


def test_callable_scene_matches_the_sphere(base):
    def my_sphere(angle_deg, speed_m_s):
        return sphere_on_plane(
            radius=1.0, mass=1.0, speed_m_s=speed_m_s, angle_deg=angle_deg, planar=True
        )

    sub = base.select(mu=0.5)
    res = sweep(
        my_sphere,
        table={"angle_deg": sub["angle_deg"], "speed_m_s": sub["speed_m_s"]},
        mu=0.5,
        coef=0.8,
        rules="ivanov",
    )
    assert res.scene == "my_sphere" and "impulse_t" in res.columns
    np.testing.assert_allclose(res["impulse_n"], sub["impulse_n"], rtol=1e-12)
    np.testing.assert_allclose(res["loss_coefficient"], sub["loss_coefficient"], rtol=1e-12)
    np.testing.assert_array_equal(res["regime"], sub["regime"])


def test_a_scene_instance_and_a_new_scene_class():
    """`sweep` takes a scene instance (the same rows as its name with the same options), and a new
    scene class runs through the unchanged driver: its inputs, defaults, validation, columns and
    row are all its own."""
    import dataclasses

    from jaximpact import AbstractSweepScene, Newton, SweepSphere

    table = {"angle_deg": [0.0, 30.0, 60.0], "speed_m_s": [1.0, 2.0, 3.0]}
    by_name = sweep("sphere", table=table, mu=0.2, coef=0.7, particle=True, rules="newton")
    by_instance = sweep(SweepSphere(particle=True), table=table, mu=0.2, coef=0.7, rules="newton")
    assert by_instance.scene == "sphere" and by_instance.columns == by_name.columns
    for k in by_name.outputs:
        np.testing.assert_array_equal(by_instance[k], by_name[k], err_msg=k)

    @dataclasses.dataclass(frozen=True)
    class HeadOn(AbstractSweepScene):
        """A unit particle striking the plane head-on at `speed` (C = identity)."""

        name = "head_on"
        inputs = ("speed", "mu", "coef")
        defaults = {"speed": 1.0}

        def output_names(self, dim, static, compliant):
            return ["impulse_n", "status"]

        def row(self, g, *, rule_cls, static, options, mode, compliance):
            v = jnp.stack([0.0 * g["speed"], -g["speed"]])
            sol = solve(jnp.eye(2), v, mu=g["mu"], rule=rule_cls(g["coef"]), throw=False)
            return {"impulse_n": sol.impulse[1], "status": sol.status_code.astype(jnp.int8)}

    speeds = np.array([0.5, 1.0, 4.0])
    res = sweep(HeadOn(), grid={"speed": speeds}, mu=0.3, coef=0.6, rules=Newton)
    assert res.scene == "head_on" and res.outputs == ("impulse_n", "status")
    np.testing.assert_allclose(res["impulse_n"], 1.6 * speeds, rtol=1e-12)  # (1 + e) m |V_n-|
    assert res.status_counts() == {"successful": 3}
    assert sweep(HeadOn(), mu=0.3, coef=0.6)["impulse_n"][0] == pytest.approx(1.6)  # the default
    with pytest.raises(ValueError, match="head_on scene: unknown input 'angle_deg'"):
        sweep(HeadOn(), grid={"angle_deg": [1.0]}, mu=0.3, coef=0.6)


# --------------------------------------------------------------------------------------------------
# Validation


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(scene="box"), "scene must be one of"),
        (dict(grid={"angle_deg": [1.0]}, table={"angle_deg": [1.0]}), "not both"),
        (dict(grid={"angel_deg": [1.0]}), "unknown input 'angel_deg'"),
        (dict(grid={"angle_deg": [1.0]}, coef=None, mu=0.1), "expected numbers"),
        (dict(grid={"speed_m_s": [1.0]}), "'angle_deg' is required"),
        (dict(grid={"angle_deg": []}), "empty"),
        (dict(grid={"angle_deg": ["a"]}), "expected numbers"),
        (dict(table={"angle_deg": [1.0, 2.0], "mu": [0.1]}), "different lengths"),
        (dict(table={"angle_deg": 1.0}), "scalar"),
        (dict(grid={"angle_deg": [1.0]}, angle_deg=2.0), "both as a constant"),
        (dict(grid={"angle_deg": [1.0]}, rules="coulomb"), "unknown rule 'coulomb'"),
        (dict(grid={"angle_deg": [1.0]}, rules=()), "at least one rule"),
        (dict(grid={"angle_deg": [1.0]}, rules=["newton", "Newton"]), "names a rule twice"),
        (dict(grid={"angle_deg": [1.0]}, rules=[Ivanov(0.5)]), "give the coefficient as"),
        (dict(grid={"angle_deg": [1.0]}, solve_options={"throw": True}), "throw is always False"),
        (dict(grid={"angle_deg": [1.0]}, columns=["normal_cor", "nope"]), "unknown column 'nope'"),
        (dict(grid={"angle_deg": [1.0]}, keep="all"), "keep= is for a sweep streamed"),
        (dict(grid={"angle_deg": [1.0]}, devices=64), "simulate more with XLA_FLAGS"),
        (dict(grid={"angle_deg": [1.0]}, dtype=np.int32), "floating dtype"),
        (dict(grid={"angle_deg": [1.0]}, out="x.txt"), "must end in .csv or .parquet"),
        (dict(grid={"angle_deg": [1.0]}, memory_budget_bytes=1000), "too small"),
        (dict(scene="rod", grid={"angle_deg": [1.0]}, phi=4.0), "phi"),
        (dict(scene="rod", grid={"angle_deg": [1.0]}, v_n=-1.0), "either as angle_deg"),
        (dict(scene="rod", grid={"angle_deg": [1.0]}, particle=True), "sphere scene only"),
        (
            dict(grid={"spin_rad_s": [0.0, 2.0]}, angle_deg=1.0, particle=True),
            r"a particle cannot spin, got spin_rad_s = \[2\.\]",
        ),
        (dict(grid={"angle_deg": [1.0]}, spin_x_rad_s=0.5, particle=True), "spin_x_rad_s"),
        (dict(scene="generic", C=np.eye(4), v_minus=np.ones(4)), "C must be"),
        (dict(scene="generic", C=np.eye(3), v_minus=np.ones(2)), "v_minus must have"),
    ],
)
def test_validation_errors(kwargs, match):
    kwargs = dict(kwargs)
    scene = kwargs.pop("scene", "sphere")
    kwargs.setdefault("mu", 0.1)
    kwargs.setdefault("coef", 0.5)
    kwargs = {k: v for k, v in kwargs.items() if v is not None or k == "coef"}
    with pytest.raises(ValueError, match=match):
        sweep(scene, **kwargs)


def test_memory_budget_message_fits_the_call(tmp_path):
    # Streamed already (out=): no advice to stream; both spellings of the budget are named.
    grid = {"angle_deg": [1.0]}
    with pytest.raises(ValueError, match="too small") as e:
        sweep(
            "sphere", grid=grid, mu=0.1, coef=0.5, out=tmp_path / "s.csv", memory_budget_bytes=1000
        )
    text = str(e.value)
    assert "memory_budget_bytes=; --memory-budget on the command line" in text
    assert "stream" not in text.replace("streamed", "") and "--columns" in text
    with pytest.raises(ValueError, match=r"stream the table to a file \(out=\.\.\.\)"):
        sweep("sphere", grid=grid, mu=0.1, coef=0.5, memory_budget_bytes=1000)


def _no_compile(monkeypatch):
    def fail(*args, **kwargs):
        raise AssertionError("compiled before the output path was checked")

    monkeypatch.setattr(_sweep._Kernel, "compile", fail)


@pytest.mark.parametrize(
    "out,match",
    [
        ("nodir/s.csv", "does not exist"),
        (".", "is a directory"),
        ("s.txt", "must end in .csv or .parquet"),
        ("file.csv/s.csv", "is not a directory"),
    ],
)
def test_output_path_is_checked_before_any_work(tmp_path, monkeypatch, out, match):
    (tmp_path / "file.csv").write_text("x")
    _no_compile(monkeypatch)
    with pytest.raises(ValueError, match=match):
        sweep("sphere", grid={"angle_deg": [1.0]}, mu=0.1, coef=0.5, out=tmp_path / out)


def test_parquet_without_pyarrow_is_refused_before_any_work(tmp_path, monkeypatch):
    _no_compile(monkeypatch)
    monkeypatch.setitem(sys.modules, "pyarrow", None)
    with pytest.raises(
        ImportError, match=r"writing Parquet needs pyarrow: pip install 'jaximpact\[tables\]'"
    ):
        sweep("sphere", grid={"angle_deg": [1.0]}, mu=0.1, coef=0.5, out=tmp_path / "s.parquet")


def test_sizes_are_estimated_and_refused_unless_forced(tmp_path, monkeypatch):
    grid = {"angle_deg": ANGLES, "speed_m_s": SPEEDS, "mu": MUS}  # the shared signature
    real = _sweep._plan.shutil.disk_usage
    usage = real(tmp_path)
    monkeypatch.setattr(_sweep._plan.shutil, "disk_usage", lambda p: usage._replace(free=1000))
    out = tmp_path / "s.csv"
    with pytest.raises(ValueError, match=r"would take about .* GB .*rows x about .* bytes per row"):
        sweep("sphere", grid=grid, coef=0.8, out=out, chunk_size=CHUNK)
    assert not out.exists()
    res = sweep("sphere", grid=grid, coef=0.8, out=out, chunk_size=CHUNK, force=True)
    est = res.info["estimated_output_bytes"]
    assert 0.7 < est / out.stat().st_size < 1.5  # the estimate is close to what is written
    monkeypatch.setattr(_sweep._plan.shutil, "disk_usage", real)
    monkeypatch.setattr(_sweep._plan, "_available_memory", lambda: 1000)
    with pytest.raises(ValueError, match=r"in memory needs about .* force=True \(--force"):
        sweep("sphere", grid=grid, coef=0.8, chunk_size=CHUNK)
    kept = sweep("sphere", grid=grid, coef=0.8, chunk_size=CHUNK, force=True)
    assert kept.info["estimated_kept_bytes"] > 1000


def test_absurd_sweep_is_refused_at_once(tmp_path, monkeypatch):
    # 1e9 rows to CSV: refused from the estimate, long before any row is computed
    _no_compile(monkeypatch)
    grid = {g: np.linspace(0, 1, 1000) for g in ("angle_deg", "mu", "coef")}
    monkeypatch.setattr(
        _sweep._plan.shutil,
        "disk_usage",
        lambda p: _sweep._plan.shutil._ntuple_diskusage(10**12, 0, 78 * 10**9),
    )
    with pytest.raises(ValueError, match=r"1000000000 rows .* 78 GB free"):
        sweep("sphere", grid=grid, out=tmp_path / "s.csv")


def test_memory_budget_bounds_kept_result():
    # 1e6 rows x every column (~280 B a row) does not fit 100 MB; the observables do.
    grid = {"angle_deg": np.linspace(0, 89, 1000), "mu": np.linspace(0, 1, 1000)}
    with pytest.raises(ValueError, match="out=") as e:
        sweep("sphere", grid=grid, coef=0.8, memory_budget_bytes=100_000_000)
    assert "GB" in str(e.value)


# --------------------------------------------------------------------------------------------------
# Tables out


def test_columns_and_tables(base, tmp_path):
    assert base.columns[: len(base.inputs)] == base.inputs
    assert base.inputs[:3] == ("angle_deg", "speed_m_s", "mu") and base.inputs[-1] == "rule"
    for name in (
        "normal_cor",
        "tangential_cor",
        "loss_coefficient",
        "rebound_spin_rad_s",
        "rebound_angle_deg",
        "impulse_t1",
        "v_plus_n",
        "p_min_energy",
        "coef_stronge",
        "status",
        "regime",
        "energy_gain",
        "num_steps",
        "used_ode",
    ):
        assert name in base.columns, name
    df = base.to_pandas()
    assert list(df.columns) == list(base.columns) and len(df) == len(base)
    assert str(df["status"].dtype) == "category" and set(df["rule"]) == {"ivanov"}
    base.to_csv(tmp_path / "t.csv")
    base.to_parquet(tmp_path / "t.parquet")
    import pandas as pd

    csv = pd.read_csv(tmp_path / "t.csv")
    pq = pd.read_parquet(tmp_path / "t.parquet")
    for frame in (csv, pq):
        assert list(frame.columns) == list(base.columns)
        np.testing.assert_allclose(frame["normal_cor"], base["normal_cor"], rtol=1e-15)
        assert list(frame["status"].astype(str)) == list(base.status)
    assert set(REGIMES) >= set(base["regime"])
    sub = base.select(rule="ivanov", mu=[0.0, 0.5], speed_m_s=3.0)
    assert len(sub) == len(ANGLES) * 2 and set(sub["mu"]) == {0.0, 0.5}
    with pytest.raises(ValueError, match="no column"):
        base.select(nope=1)
    with pytest.raises(ValueError, match="has no value"):
        base.select(rule="coulomb")
    assert "SweepResult(scene='sphere'" in repr(base)


def test_observable_columns_and_streaming(base, big, tmp_path):
    grid = {"angle_deg": ANGLES, "speed_m_s": SPEEDS, "mu": MUS}
    obs = sweep("sphere", grid=grid, coef=0.8, columns="observables", chunk_size=CHUNK)
    assert obs.outputs == (
        "normal_cor",
        "tangential_cor",
        "loss_coefficient",
        "rebound_spin_rad_s",
        "rebound_angle_deg",
        "energy_gain",
        "regime",
        "status",
    )
    np.testing.assert_array_equal(obs["normal_cor"], base["normal_cor"])
    with pytest.raises(KeyError, match="not kept"):
        obs["p_end"]
    import pandas as pd

    for suffix in ("csv", "parquet"):
        path = tmp_path / f"s.{suffix}"
        streamed = sweep(
            "sphere", grid=BIG, coef=0.8, out=path, keep=["p_end"], chunk_size=CHUNK, progress=False
        )
        assert streamed.outputs == ("p_end", "status") and streamed.info["n_chunks"] == 2
        np.testing.assert_array_equal(streamed["p_end"], big["p_end"])
        frame = pd.read_csv(path) if suffix == "csv" else pd.read_parquet(path)
        assert list(frame.columns) == list(big.columns) and len(frame) == len(big)
        np.testing.assert_allclose(frame["rebound_angle_deg"], big["rebound_angle_deg"], rtol=1e-15)
        assert list(frame["regime"].astype(str)) == list(big["regime"])


def test_missing_pandas_message(base, monkeypatch):
    monkeypatch.setitem(sys.modules, "pandas", None)
    with pytest.raises(
        ImportError, match=r"to_pandas needs pandas: pip install 'jaximpact\[tables\]'"
    ):
        base.to_pandas()


def test_progress_bar(capsys, big):
    sweep("sphere", grid=BIG, coef=0.8, chunk_size=CHUNK, progress=True)
    assert "sweep" in capsys.readouterr().err
    sweep("sphere", grid=BIG, coef=0.8, chunk_size=CHUNK)
    assert capsys.readouterr().err == ""  # not a terminal: no bar by default


# --------------------------------------------------------------------------------------------------
# Plots


def test_plots(base, tmp_path, monkeypatch):
    from jaximpact._plot_sweep import observables_vs_angle, regime_map

    fig = observables_vs_angle(base)
    assert len([ax for ax in fig.axes if ax.get_visible()]) == 5
    assert len(fig.axes[0].lines) == len(SPEEDS) * len(MUS)
    fig.savefig(tmp_path / "obs.png")
    fig = observables_vs_angle(base, ["normal_cor"], speed_m_s=1.0, mu=0.12)
    assert len(fig.axes[0].lines) == 1
    with pytest.raises(ValueError, match="lines"):
        observables_vs_angle(base, max_lines=3)
    fig = regime_map(base, "angle_deg", "mu", speed_m_s=1.0)
    fig.savefig(tmp_path / "regimes.png")
    assert (tmp_path / "regimes.png").stat().st_size > 1000
    with pytest.raises(ValueError, match="speed_m_s also vary"):
        regime_map(base, "angle_deg", "mu")
    with pytest.raises(ValueError, match="not an input"):
        regime_map(base, "angle_deg", "normal_cor")
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    with pytest.raises(
        ImportError, match=r"plotting needs matplotlib: pip install 'jaximpact\[plot\]'"
    ):
        observables_vs_angle(base)


# --------------------------------------------------------------------------------------------------
# Command line


def test_cli_sweep(tmp_path, capsys, base):
    import pandas as pd

    out = tmp_path / "s.csv"
    argv = ["sweep", "--angles", "0,10,30:60:15,75,89", "--speeds", "1,3", "--mu", "0,0.12,0.5"]
    argv += ["--coef", "0.8", "--out", str(out), "--chunk-size", str(CHUNK)]
    argv += ["--plot", str(tmp_path / "s.png"), "--regime-plot", str(tmp_path / "r.png")]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert f"wrote {len(base)} rows" in text and "r.png" in text
    frame = pd.read_csv(out)
    assert list(frame.columns[:4]) == ["angle_deg", "speed_m_s", "mu", "coef"]
    for col in ("rule", "normal_cor", "tangential_cor", "loss_coefficient", "rebound_spin_rad_s"):
        assert col in frame.columns
    assert "rebound_angle_deg" in frame.columns and "status" in frame.columns
    np.testing.assert_allclose(frame["normal_cor"], base["normal_cor"], rtol=1e-15)
    assert (tmp_path / "s.png").exists() and (tmp_path / "r.png").exists()


@pytest.mark.parametrize(
    "extra, match",
    [
        (["--angles", "0:89"], "malformed range '0:89'"),
        (["--angles", "0:89:0"], "step must be nonzero"),
        (["--angles", "10", "--mu", "0.1:x:1"], "--mu"),
        (["--angles", "10", "--rule", "coulomb"], "unknown rule"),
        (["--angles", "10", "--memory-budget", "lots"], "--memory-budget"),
        (["--angles", "10", "--devices", "64"], "--devices 64"),
        (["--angles", "10", "--spins", "0,1", "--particle"], "a particle cannot spin"),
    ],
)
def test_cli_sweep_errors(tmp_path, capsys, extra, match):
    jax.devices()  # the backend is up: --devices cannot change this process's device count
    code = main(["sweep", "--out", str(tmp_path / "x.csv"), *extra])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert match in err and err.startswith("jaximpact sweep: error:") and "\n" not in err


# --------------------------------------------------------------------------------------------------
# sweep(..., compliance=...) and `jaximpact sweep --compliance` (issue 14): one grid, one compiled
# compliant program (the command line's run below hits the library's cached kernel)

COMPLIANT_GRID = {
    "angle_deg": [30.0, 90.0, 95.0],
    "speed_m_s": [1.0],
    "mu": [0.2, -0.1],
    "coef": [0.9, 0.0],
}
# per row (C order: angle, mu, coef): eta* = 0 is refused by the compliant model (it would not
# separate), 90 degrees is no impact, 95 outside the sphere's domain
COMPLIANT_STATUS = (
    ["successful", "coefficient_out_of_range", "negative_mu", "negative_mu"]
    + ["no_impact", "coefficient_out_of_range", "negative_mu", "negative_mu"]
    + ["invalid_input"] * 4
)


@pytest.fixture(scope="module")
def compliant():
    from jaximpact import HertzMindlin

    law = HertzMindlin(poisson_ratio=0.23)
    return law, sweep("sphere", grid=COMPLIANT_GRID, compliance=law, progress=False)


def test_compliant_sweep_rows_and_status(compliant):
    from jaximpact import Stronge, compliant_sphere_rebound

    law, r = compliant
    assert r.rules == ("stronge",)  # the default rule of a compliant sweep
    assert list(r["status"]) == COMPLIANT_STATUS
    assert list(r["regime"][:2]) == ["stick", "failed"] and r["regime"][4] == "no_impact"
    assert "duration" in r and "num_transitions" in r and "coef_newton" not in r
    d = compliant_sphere_rebound(
        30.0, 1.0, mu=0.2, compliance=law, rule=Stronge(0.9), radius=1.0, mass=1.0
    )
    # the sweep's rows are a vmapped adaptive solve: the same steps up to rounding
    for name in ("tangential_cor", "normal_cor", "rebound_spin_rad_s"):
        np.testing.assert_allclose(r[name][0], getattr(d, name), rtol=1e-12)
    np.testing.assert_allclose(r["impulse_t1"][0], d.solution.impulse[0], rtol=1e-12)
    np.testing.assert_allclose(r["duration"][0], d.solution.duration, rtol=1e-12)
    assert int(r["num_transitions"][0]) == int(d.solution.num_transitions) >= 1
    assert not r["energy_gain"][0]
    assert np.all(np.isnan(r["tangential_cor"][1:]))  # nothing measured where nothing was solved


def test_compliant_status_codes_map_to_status():
    """Every `CompliantStatus` has its `Status` of the same name (an invalid row gets the reason)."""
    import equinox as eqx

    from jaximpact import COMPLIANT_STATUS_NAMES, STATUS_NAMES, CompliantStatus
    from jaximpact._sweep._rows import compliant_status as _compliant_status

    codes = jnp.arange(len(COMPLIANT_STATUS_NAMES), dtype=jnp.int32)
    status = eqx.tree_at(lambda s: s._value, CompliantStatus.successful, codes)

    class Sol:
        pass

    sol = Sol()
    sol.status = status  # pyright: ignore[reportAttributeAccessIssue]
    reason = STATUS_NAMES.index("negative_mu")
    got = [STATUS_NAMES[int(c)] for c in _compliant_status(sol, jnp.asarray(reason))]
    want = [n if n != "invalid_input" else "negative_mu" for n in COMPLIANT_STATUS_NAMES]
    assert got == want


def test_compliant_sweep_refusals():
    from jaximpact import HertzMindlin, SolveOptions

    law = HertzMindlin(poisson_ratio=0.23)
    grid = {"angle_deg": [30.0]}
    with pytest.raises(ValueError, match=r"only Stronge's energetic coefficient, not Newton"):
        sweep("sphere", grid=grid, coef=0.9, rules="newton", compliance=law)
    with pytest.raises(ValueError, match="particle=True has no compliant model"):
        sweep("sphere", grid=grid, coef=0.9, particle=True, compliance=law)
    with pytest.raises(ValueError, match="always integrated in time"):
        sweep("sphere", grid=grid, coef=0.9, compliance=law, options=SolveOptions(method="ode"))
    with pytest.raises(TypeError, match="compliance must be None"):
        sweep("sphere", grid=grid, coef=0.9, compliance="hertz-mindlin")


def test_cli_sweep_compliance(tmp_path, capsys, compliant):
    import pandas as pd

    _, r = compliant
    out = tmp_path / "c.csv"
    argv = [
        "sweep",
        "--angles",
        "30,90,95",
        "--mu",
        "0.2,-0.1",
        "--coef",
        "0.9,0",
        "--out",
        str(out),
    ]
    argv += ["--compliance", "hertz-mindlin", "--poisson-ratio", "0.23"]
    assert main(argv) == 1  # failed rows (their status is in the table)
    assert "10 of 12 rows failed" in capsys.readouterr().err
    frame = pd.read_csv(out)
    assert list(frame["status"]) == COMPLIANT_STATUS and set(frame["rule"]) == {"stronge"}
    np.testing.assert_array_equal(frame["tangential_cor"], r["tangential_cor"])
    np.testing.assert_array_equal(frame["impulse_n"], r["impulse_n"])


@pytest.mark.parametrize(
    "extra, match",
    [
        (["--poisson-ratio", "0.23"], "add --compliance hertz-mindlin"),
        (["--compliance", "linear-spring"], "needs a stiffness ratio"),
        (["--compliance", "hertz-mindlin"], "needs a Poisson ratio"),
        (["--compliance", "hertz-mindlin", "--poisson-ratio", "0.7"], "poisson_ratio"),
        (
            ["--compliance", "linear-spring", "--stiffness-ratio", "0.8", "--rule", "ivanov"],
            "only Stronge's energetic coefficient",
        ),
        (["--compliance", "hertz-mindlin", "--stiffness-ratio", "0.8", "--particle"], "particle"),
        (["--max-steps", "0"], "--max-steps: max_steps must be a whole number >= 1"),
    ],
)
def test_cli_sweep_compliance_errors(tmp_path, capsys, extra, match):
    code = main(["sweep", "--angles", "30", "--out", str(tmp_path / "x.csv"), *extra])
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert match in err and err.startswith("jaximpact sweep: error:") and "\n" not in err


def test_result_columns_are_mapped_without_the_huge_page_hint():
    # large columns: an anonymous mapping viewed as an array (writable, released with the array);
    # small ones: plain numpy arrays
    from jaximpact._sweep._driver import _column

    big = _column((1 << 20, 3), np.float32)
    assert big.shape == (1 << 20, 3) and big.dtype == np.float32 and big.flags.writeable
    big[:] = 2.0
    assert float(big[:, 1].sum()) == 2.0 * (1 << 20)
    assert big.base is not None and not big.flags.owndata
    small = _column((10,), np.int8)
    assert small.flags.owndata and small.shape == (10,)
    assert _column((0, 2), np.float64).shape == (0, 2)
