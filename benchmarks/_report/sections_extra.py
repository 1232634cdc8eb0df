"""The sections of the benchmarks run on their own or outside `--quick` (sweep, command-line cache,
slip-angle path, compliant contact), and the step-count history, as `Section` descriptions."""

from __future__ import annotations

from .fmt import fmt, rate, template
from .render import Col, Ctx, Section, Table

# --------------------------------------------------------------------------------------------------
# Sphere sweep

_SWEEP_MODES = (
    ("memory", "observables in memory"),
    ("driver", "observables in memory, near-free row (driver only)"),
    ("stream", "all columns to Parquet"),
)


def _sweep_rows(c: Ctx):
    return [
        (label, c.r[mode], c.r["memory_budget_bytes"])
        for mode, label in _SWEEP_MODES
        if c.r.get(mode)
    ]


def _sw(f):
    return lambda x: f(x[1])


def _sweep_cols(c: Ctx):
    budget = c.r["memory_budget_bytes"]
    return (
        Col("result held", lambda x: x[0]),
        Col("rows", _sw(lambda r: f"{r['rows']:.0e}")),
        Col("columns", _sw(lambda r: str(r["columns"]))),
        Col("sweep wall (s)", _sw(lambda r: f"{r['sweep_wall_s']:.1f}")),
        Col("compile (s)", _sw(lambda r: f"{r['compile_s']:.1f}")),
        Col("run (s)", _sw(lambda r: f"{r['run_s']:.2f}")),
        Col("CPU (s)", _sw(lambda r: f"{r['sweep_cpu_s']:.2f}" if "sweep_cpu_s" in r else "-")),
        Col("rows/s", _sw(lambda r: fmt(r["rows_per_s"]))),
        Col("kernel alone rows/s", _sw(lambda r: fmt((r.get("kernel") or {}).get("rows_per_s")))),
        Col("driver ns/row", _sw(lambda r: fmt(r.get("driver_ns_per_row")))),
        Col(
            "load before / after",
            _sw(
                lambda r: (
                    f"{r['load_1min_before']:.1f} / {r['load_1min_after']:.1f}"
                    if "load_1min_before" in r
                    else "-"
                )
            ),
        ),
        Col("peak RSS (GB)", _sw(lambda r: f"{r['peak_rss_bytes'] / 1e9:.2f}")),
        Col(
            f"within {budget / 1e9:g} GB",
            _sw(lambda r: "yes" if r["peak_rss_bytes"] <= budget else "**no**"),
        ),
        Col("chunk x chunks", _sw(lambda r: f"{r['chunk_size']} x {r['n_chunks']}")),
        Col("program", _sw(lambda r: r.get("program", "-"))),
    )


def _sweep_target(c: Ctx) -> str | None:
    mem, budget = c.r.get("memory") or {}, c.r["memory_budget_bytes"]
    if mem.get("rows", 0) < 10**7:
        return None
    ok = mem["peak_rss_bytes"] <= budget
    return f"Target (issue 4: a 1e7-row sphere sweep within a {budget / 1e9:g} GB budget): " + (
        f"**met**: {mem['rows']:.0e} rows in {mem['sweep_wall_s']:.1f} s, peak "
        f"{mem['peak_rss_bytes'] / 1e9:.2f} GB."
        if ok
        else f"**missed**: peak {mem['peak_rss_bytes'] / 1e9:.2f} GB."
    )


def sweep_profile(sw) -> str:
    """Where the sweep's time goes (kernel, driver, first touch); also in *Why targets are missed*."""
    mem, drv = sw["memory"], sw.get("driver") or {}
    k = mem["kernel"]
    txt = (
        f"End to end the {mem['rows']:.0e}-row sweep ran at {rate(mem['rows_per_s'])}; its compiled "
        f"chunk program alone (inputs on the device, nothing fetched, same process) at "
        f"{rate(k['rows_per_s'])} ({k['wall_s'] / k['rows'] * 1e9:.1f} ns per row"
        + (
            f", {k['cpu_s'] / k['rows'] * 1e9:.1f} ns of CPU per row at a load average of "
            f"{k['load_1min']:.1f}"
            if "cpu_s" in k and "load_1min" in k
            else ""
        )
        + f", program `{mem.get('program', '?')}`): the kernel is "
        f"{k['wall_s'] * mem['rows'] / k['rows'] / mem['run_s']:.0%} of the run, the driver adds "
        f"{mem['driver_ns_per_row']:.1f} ns per row."
    )
    hlo = k.get("hlo") or {}
    if "row_loops" in hlo:
        txt += (
            f" The chunk program has {hlo['row_loops']} loop(s) over its rows ("
            + ", ".join(f"{v} top-level `{op}`" for op, v in hlo["ops"].items())
            + ")."
        )
    if drv.get("kernel"):
        txt += " " + template(
            "sweep_driver",
            rate=rate(drv["rows_per_s"]),
            kernel=rate(drv["kernel"]["rows_per_s"]),
            ns=drv["driver_ns_per_row"],
        )
    ft = mem.get("first_touch")
    if ft:
        txt += (
            f" Of that, keeping the result is the floor: writing its {ft['bytes_per_row']:.0f} bytes "
            f"per row into freshly allocated memory (allocated as the sweep's columns are, "
            f"without numpy's huge-page hint, then a copy, same process) took "
            f"{ft['ns_per_row']:.1f} ns per row (first-touch page faults)"
        )
        rep = mem.get("repeat")
        txt += (
            f"; a second sweep in the same process, whose freed memory is mapped already, ran at "
            f"{rate(rep['rows_per_s'])}."
            if rep
            else "."
        )
    if mem.get("program") == "tiled":
        txt += " " + template("sweep_tiled")
    return txt


SWEEP = Section(
    "sweep",
    "Sphere sweep (`bench_sweep.py`)",
    optional=True,
    blocks=(
        lambda c: f"{c.r['description']}. " + template("sweep"),
        Table(_sweep_cols, _sweep_rows),
        lambda c: template("sweep_columns"),
        lambda c: (
            f"Baseline (a 1-row sweep in the same set-up): peak RSS "
            f"{c.r['baseline_peak_rss_bytes'] / 1e9:.2f} GB; {c.r['cpu_count']} CPUs."
        ),
        lambda c: sweep_profile(c.r) if (c.r.get("memory") or {}).get("kernel") else None,
        _sweep_target,
    ),
)

# --------------------------------------------------------------------------------------------------
# The slip-angle path

_ANGLE_PROGRAMS = (
    ("angle_float64_1000", "angle core, float64, N = 1e3"),
    ("angle_float64_10000", "angle core, float64, N = 1e4"),
    ("angle_float32_1000", "angle core, float32, N = 1e3"),
    ("angle_float32_10000", "angle core, float32, N = 1e4"),
    ("batch_float64_1000", "`angle_batch` (chunks of {chunk}), float64, N = 1e3"),
    ("batch_float64_10000", "`angle_batch` (chunks of {chunk}), float64, N = 1e4"),
    ("batch_float32_1000", "`angle_batch` (chunks of {chunk}), float32, N = 1e3"),
    ("batch_float32_10000", "`angle_batch` (chunks of {chunk}), float32, N = 1e4"),
    ("solve_default_rtol1e-9_1000", "default `solve`, rtol 1e-9, end to end, N = 1e3"),
    ("solve_default_rtol1e-9_10000", "default `solve`, rtol 1e-9, end to end, N = 1e4"),
    ("solve_ode_rtol1e-9_1000", "`solve(method='ode')` (diffrax), rtol 1e-9, N = 1e3"),
    ("scipy_loop_dop853_rtol1e-9", "scipy DOP853 loop, rtol 1e-9"),
)


def _angle_rows(c: Ctx):
    s = c.r["series"]
    return [
        (label.format(chunk=s[key].get("chunk", "?")), s[key])
        for key, label in _ANGLE_PROGRAMS
        if s.get(key)
    ]


def _angle_intro(c: Ctx) -> str:
    m = c.r.get("machine", {})
    return template(
        "slip_angle", commit=m.get("commit", "?"), load=m.get("loadavg_start", ["?"])[0]
    )


def _angle_summary(c: Ctx) -> str:
    a, r, g = c.r["accuracy"], c.r["ratios"], c.r["gradient_ratios"]
    return template(
        "slip_angle_summary",
        rows=a["rows"],
        err=a["max_rel_err_f64_unflagged"],
        median=a["median_rel_err_f64"],
        err32=a["max_rel_err_f32_unflagged"],
        over_ode=r["angle_f64_over_ode_at_n_small"],
        over_scipy=r["angle_f64_over_scipy_loop"],
        solve_over_scipy=r["solve_default_over_scipy_loop"],
        solve_over_ode=r["solve_default_over_ode_at_n_small"],
        solve_cost=r["solve_default_cost_per_impact_big_over_small"],
        solve_reverse=c.r["default_gradient_ratios"]["reverse_over_forward"],
        solve_forward=c.r["default_gradient_ratios"]["forward_mode_over_forward"],
        solve_err=a["max_rel_err_default_f64"],
        cost=r["cost_per_impact_big_over_small"],
        f32=r["f32_over_f64"],
        reverse=g["reverse_over_forward"],
        forward=g["forward_mode_over_forward"],
    )


def _angle_batch(c: Ctx) -> str | None:
    r = c.r["ratios"]
    if "batch_over_angle_f64" not in r:
        return None
    return template(
        "slip_angle_batch",
        chunk=c.r["series"].get("batch_float64_10000", {}).get("chunk", "?"),
        over_angle=r["batch_over_angle_f64"],
        over_scipy=r["batch_f64_over_scipy_loop"],
        f32=r["batch_f32_over_f64"],
        cost=r["batch_cost_per_impact_big_over_small"],
    )


def _angle_cpu(c: Ctx) -> str | None:
    s = c.r["series"]
    big = max(x["n"] for k, x in s.items() if k.startswith("angle_float64_"))
    core, sc = s.get(f"angle_float64_{big}"), s.get("scipy_loop_dop853_rtol1e-9")
    if not (core and sc and "impacts_per_cpu_s" in core and "impacts_per_cpu_s" in sc):
        return None
    return (
        "In CPU time (the process's, all threads; less inflated by the load than the wall time): "
        f"the angle core {rate(sc['angle_f64_bracket_impacts_per_cpu_s'])} per CPU second around "
        f"the scipy loop's {rate(sc['impacts_per_cpu_s'])} (load average {sc.get('load', 0):.1f}); "
        "compile CPU time "
        + ", ".join(
            f"{k}: {x['compile_cpu_s']:.1f} s"
            for k, x in s.items()
            if isinstance(x, dict) and "compile_cpu_s" in x
        )
        + "."
    )


SLIP_ANGLE = Section(
    "slip_angle",
    "The loop-free slip-angle solve and the default 3-D `solve` (`bench_slip_angle.py`)",
    optional=True,
    blocks=(
        Table(
            (
                Col("program", lambda x: x[0]),
                Col("impacts/s", lambda x: rate(x[1]["impacts_per_s"])),
                Col(
                    "CPU us per row",
                    lambda x: (
                        f"{x[1]['cpu_s'] / x[1]['n'] * 1e6:.1f}"
                        if "cpu_s" in x[1] and "n" in x[1]
                        else "-"
                    ),
                ),
                Col(
                    "compile s",
                    lambda x: f"{x[1]['compile_s']:.1f}" if "compile_s" in x[1] else "-",
                ),
                Col(
                    "rows flagged hard / integrated",
                    lambda x: str(x[1].get("hard_rows", x[1].get("integrated_rows", "-"))),
                ),
            ),
            _angle_rows,
            intro=_angle_intro,
        ),
        _angle_summary,
        _angle_batch,
        _angle_cpu,
    ),
)

# --------------------------------------------------------------------------------------------------
# The compliant contact


def _compliance_intro(c: Ctx) -> str:
    sc = c.r["scipy_dop853_loop"]
    return template(
        "compliance",
        n=c.r["n"],
        compliance=c.r["compliance"],
        dtype=c.r["dtype"],
        rtol=sc["rtol"],
        n_scipy=c.r["n_scipy"],
        diff=sc["max_rel_diff_v_plus"],
    )


def _compliance_rows(c: Ctx):
    comp, rigid = c.r["jaximpact_compliant"], c.r["jaximpact_rigid_closed_form"]
    return (
        ("compliant (`compliant_sphere_rebound`)", comp["impacts_per_s"], comp["compile_s"]),
        ("rigid closed form (`sphere_rebound`)", rigid["impacts_per_s"], rigid["compile_s"]),
        ("scipy loop of the compliant model", c.r["scipy_dop853_loop"]["impacts_per_s"], None),
    )


def _compliance_result(c: Ctx) -> str:
    sp = c.r["speedup_vs_scipy"]
    return template(
        "compliance_result",
        speedup=sp,
        verdict="met" if sp >= 100 else "**missed**",
        rigid=c.r["rigid_over_compliant"],
        cor=c.r["max_abs_diff_tangential_cor_rigid_vs_compliant_above_10_deg"],
    )


COMPLIANCE = Section(
    "compliance",
    "The compliant contact (`bench_compliance.py`)",
    optional=True,
    blocks=(
        Table(
            (
                Col("path", lambda x: x[0]),
                Col("impacts/s", lambda x: rate(x[1])),
                Col("compile s", lambda x: "-" if x[2] is None else f"{x[2]:.1f}"),
            ),
            _compliance_rows,
            intro=_compliance_intro,
        ),
        _compliance_result,
    ),
)

# --------------------------------------------------------------------------------------------------
# The command line's compilation cache


def _cli_imports(c: Ctx) -> str | None:
    imp = c.r.get("imports") or {}
    if not (imp and "everything" in imp):
        return None

    def t(k):
        return f"{imp[k]['wall_s']:.2f} s ({imp[k]['cpu_s']:.2f} s CPU)"

    return template(
        "cli_cache_imports",
        jax=t("jax"),
        jaximpact=t("jaximpact"),
        fit=t("jaximpact._fit"),
        everything=t("everything"),
    )


def _cli_profile(c: Ctx) -> str | None:
    # the split of a warm run belongs to the imports' paragraph: shown only where they were measured
    if "everything" not in (c.r.get("imports") or {}):
        return None
    prof = [
        (name, r["warm_profile"]) for name, r in c.r["commands"].items() if r.get("warm_profile")
    ]
    if not prof:
        return None
    return (
        "A second run split in two (one more run with the filled cache): "
        + "; ".join(
            f"`{name}`: `import jax` {p['import_jax_s']:.2f} s "
            f"({p['import_jax_cpu_s']:.2f} s CPU), then the command "
            f"{p['command_s']:.2f} s ({p['command_cpu_s']:.2f} s CPU), importing "
            + (", ".join(p["imported"]) if p["imported"] else "none")
            for name, p in prof
        )
        + " (of diffrax, optax, optimistix, lineax, equinox, scipy and matplotlib)."
    )


def _cli_measured(c: Ctx) -> str | None:
    cc = c.r
    host = cc.get("host") or cc.get("machine") or {}
    load = cc.get("loadavg_start"), cc.get("loadavg_end")
    if not (host or all(load)):
        return None
    busy = all(load) and max(load[0][0], load[1][0]) > (host.get("cores_available") or 2)
    return (
        "Measured"
        + (f" {host['date']}, commit `{host['commit']}`" if host else "")
        + (
            f"; load average (1 min) {load[0][0]:.1f} / {load[1][0]:.1f} at start / end"
            if all(load)
            else ""
        )
        + (
            ": more than the cores, other processes competed, which inflates the wall times "
            "(the CPU times much less)"
            if busy
            else ""
        )
        + "."
    )


CLI_CACHE = Section(
    "cli_cache",
    "The command line's compilation cache (`bench_cli_cache.py`)",
    optional=True,
    blocks=(
        Table(
            (
                Col("command", lambda r: f"`{' '.join(r['argv']).replace('{tmp}/', '')}`"),
                Col(
                    "first run, wall (CPU) s",
                    lambda r: f"{r['first_s']:.1f} ({r['first_cpu_s']:.1f})",
                ),
                Col("second run", lambda r: f"{r['second_s']:.1f} ({r['second_cpu_s']:.1f})"),
                Col(
                    "first / second",
                    lambda r: (
                        f"{r['first_s'] / r['second_s']:.1f} x "
                        f"({r['first_cpu_s'] / r['second_cpu_s']:.1f} x)"
                    ),
                ),
                Col("`--no-cache`", lambda r: f"{r['no_cache_s']:.1f} ({r['no_cache_cpu_s']:.1f})"),
                Col(
                    "cache entries, size",
                    lambda r: f"{r['cache_entries']}, {r['cache_bytes'] / 1e6:.1f} MB",
                ),
            ),
            lambda c: c.r["commands"].values(),
            intro=lambda c: template("cli_cache", entry_point=c.r["entry_point"]),
        ),
        _cli_imports,
        _cli_profile,
        _cli_measured,
    ),
)

# --------------------------------------------------------------------------------------------------
# Step-count history


def _history_rows(H):
    for h in H["runs"][-12:]:
        o, w = h.get("ode") or {}, h.get("wp") or {}
        yield [
            h.get("date", "?"),
            f"`{h.get('commit')}`{'+' if h.get('dirty') else ''}",
            h.get("mode", "?"),
            h.get("platform", "?"),
            f"{o.get('solver', '-')} {o.get('rtol', '-')}",
            f"{o['n']:,}" if isinstance(o.get("n"), int) else "-",
            fmt(o.get("steps_mean")),
            o.get("steps_max", "-"),
            f"{o['failed_fraction']:.2%}" if "failed_fraction" in o else "-",
            "; ".join(f"{k}: {v}" for k, v in w.items()),
        ]


HISTORY = Section(
    "history",
    "Step-count history (solver versions)",
    optional=True,
    ready=lambda H: bool(H.get("runs")),
    blocks=(
        lambda c: template("history"),
        Table(
            [
                Col(h, lambda row, i=i: row[i])
                for i, h in enumerate(
                    (
                        "date",
                        "commit",
                        "mode",
                        "platform",
                        "ODE solver, rtol",
                        "N",
                        "mean steps",
                        "max steps",
                        "failed",
                        "work-precision max steps by solver (rtol 1e-3 / 1e-6 / 1e-9 / 1e-12)",
                    )
                )
            ],
            lambda c: _history_rows(c.r),
        ),
    ),
)
