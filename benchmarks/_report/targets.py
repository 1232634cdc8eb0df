"""The issues' targets as data: one `Target` per row of the README's targets table.

A target is read in a context (a dict of the numbers one benchmark measured, built by the family's
`contexts` function); a family yields one context per instance (one per command, per gradient
kind...), so the table's order is families, then contexts, then the family's targets.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

from .fmt import fmt, rate, table


@dataclass(frozen=True)
class Target:
    name: str  # str.format template over the context
    value: Callable[[dict], float | None]  # the measured number compared with the goal
    goal: float | Callable[[dict], float]
    shown: Callable[[dict, float], str]  # the "measured" column
    goal_text: str  # template over the context and `goal`
    at_most: bool = False  # met when value <= goal (else value >= goal)
    digits: int = 1  # of the factor by which a target was missed
    margin: bool = False  # a met target says by how much ("2.5x the target"), not only "met"
    when: Callable[[dict], bool] = lambda c: True
    # a target of several conditions says itself whether it is met and by how much
    judge: Callable[[dict], tuple[bool, str]] | None = None


@dataclass(frozen=True)
class Family:
    contexts: Callable[[dict], Iterable[dict]]
    targets: tuple[Target, ...]


def verdict(ok: bool, by: float, digits: int, margin: float | None = None) -> str:
    """A target's last column: "met" (or its margin), or by what factor it was missed."""
    if ok:
        return "met" if margin is None else f"{margin:.2f}x the target"
    return f"missed by {by:.{digits}f}x"


def _judge(t: Target, c: dict, v, goal) -> tuple[bool, str]:
    if t.judge is not None:
        return t.judge(c)
    if v is None:
        return False, "not measured"
    ok = v <= goal if t.at_most else v >= goal
    by = v / goal if t.at_most else goal / v
    # the margin as its own quotient: 1 / by can round to a different last digit
    return ok, verdict(
        ok, by, t.digits, (goal / v if t.at_most else v / goal) if t.margin else None
    )


def evaluate(families: Iterable[Family], R: dict) -> list[dict]:
    rows = []
    for fam in families:
        for c in fam.contexts(R):
            for t in fam.targets:
                if not t.when(c):
                    continue
                v = t.value(c)
                goal = t.goal(c) if callable(t.goal) else t.goal
                ok, by = _judge(t, c, v, goal)
                rows.append(
                    {
                        "target": t.name.format_map(c),
                        "measured": t.shown(c, v),
                        "goal": t.goal_text.format_map(dict(c, goal=goal)),
                        "met": ok,
                        "by": by,
                        "note": "",
                    }
                )
    return rows


def targets_table(T: list[dict], first="target", bold=True) -> str:
    b = "**" if bold else ""
    rows = [[t["target"], t["measured"], t["goal"], b + _met(t["met"]) + b, t["by"]] for t in T]
    return table([first, "measured", "goal", "", "by how much"], rows)


def _met(ok: bool) -> str:
    return "met" if ok else "missed"


# --------------------------------------------------------------------------------------------------
# The contexts


def find(series, path, dtype):
    for s in series:
        if s["path"] == path and s["dtype"] == dtype:
            return s
    return None


def point(s, n):
    if not s:
        return None
    for p in s["points"]:
        if p["n"] == n:
            return p
    return None


def _throughput(R):
    tp = R.get("throughput")
    if not tp or "series" not in tp:
        return []
    n = max(p["n"] for p in tp["series"][0]["points"])
    n6 = 10**6 if n >= 10**6 else n

    def at(path, dtype, n=n6):
        return point(find(tp["series"], path, dtype), n)

    s = find(tp["series"], "planar", "float64")
    p = at("planar", "float64")
    return [
        {
            "n6": n6,
            "p": p,
            "soa": at("planar_soa", "float64"),
            "wl": ((s or {}).get("write_limit") or {}).get(str(n6)),
            "wo": ((s or {}).get("write_limit_outputs") or {}).get(str(n6)),
            "p7": at("planar", "float64", 10**7),
            "p32": at("planar", "float32"),
            "ps": at("sphere", "float64"),
            "ps32": at("sphere", "float32"),
        }
    ]


def _batch_tail(R):
    bt = R.get("batch_tail") or {}
    big = [p for p in bt.get("plain", []) if p["n"] >= 10_000]
    if not big:
        return []
    rem = bt.get("remedies", {}).items()
    best = max(rem, key=lambda kv: kv[1]["impacts_per_s"], default=None)
    return [{"p": big[-1], "n": big[-1]["n"], "best": best}]


def _baselines(R):
    bl = R.get("baselines")
    return [bl["ode3d"]] if bl and "ode3d" in bl else []


def _cli_cache(R):
    cc = R.get("cli_cache")
    if not cc or "commands" not in cc:
        return []
    cmds = cc["commands"]
    return [dict(cmds[k], name=k) for k in ("fit", "paper") if cmds.get(k)]


def _gradients(R):
    gr = R.get("gradients") or {}
    out = []
    for kind in ("closed_form", "ode"):
        g = gr.get(kind)
        if g:
            out.append(
                {
                    "label": "closed form" if kind == "closed_form" else "ODE path",
                    "ratios": g["ratios"],
                    "cpu": g.get("cpu_ratios") or {},
                    # issue 12: reverse mode at most 3x on the closed form (4x on the ODE path)
                    "rev_goal": 3 if kind == "closed_form" else 4,
                }
            )
    return out


def _sweep(R):
    sw = R.get("sweep")
    mem = (sw or {}).get("memory") or {}
    if not (sw and "error" not in sw and mem.get("rows", 0) >= 10**7 and "kernel" in mem):
        return []
    return [
        {
            "rows": mem["rows"],
            "r": mem["rows_per_s"],
            "kernel": mem["kernel"]["rows_per_s"],
            "peak": mem["peak_rss_bytes"],
            "goal": sw.get("target_rows_per_s", 10e6),
            "budget": sw["memory_budget_bytes"],
            "goal_m": sw.get("target_rows_per_s", 10e6) / 1e6,
            "budget_gb": sw["memory_budget_bytes"] / 1e9,
        }
    ]


def _slip_angle(R):
    """Issue 11's targets, measured on the loop-free slip-angle path (`bench_slip_angle.py`)."""
    sa = R.get("slip_angle")
    if not (sa and "series" in sa and "ratios" in sa):
        return []
    s, r = sa["series"], sa["ratios"]
    big = max(x["n"] for k, x in s.items() if k.startswith("angle_float64_"))
    # the library's batched entry (`angle_batch`, chunks) where it was measured, else vmap(angle_path)
    batch = f"batch_float64_{big}" in s and "batch_f64_over_scipy_loop" in r
    prog = "batch" if batch else "angle"
    return [
        {
            "big": big,
            "name": "`angle_batch`" if batch else "`vmap(angle_path)`",
            "sp": r[f"{prog}_f64_over_scipy_loop"],
            "sp_cpu": r.get(f"{prog}_f64_over_scipy_loop_cpu"),
            "x": s[f"{prog}_float64_{big}"],
            "err": sa["accuracy"]["max_rel_err_f64_unflagged"],
            "compile_fwd": s.get(f"angle_float64_{big}"),
            "compile_rev": s.get(f"grad_reverse_{big}"),
            "cost": r[
                "batch_cost_per_impact_big_over_small"
                if batch
                else "cost_per_impact_big_over_small"
            ],
            "grad": sa["gradient_ratios"],
            "f32": r["batch_f32_over_f64" if batch else "f32_over_f64"],
        }
    ]


def _default_path(R):
    """Issue 11's targets on the default `solve` at rtol 1e-9 (`method="auto"`: the slip angle, its
    hard rows gathered and integrated; `bench_slip_angle.py`)."""
    sa = R.get("slip_angle")
    if not (sa and "series" in sa and "default_gradient_ratios" in sa):
        return []
    s, r = sa["series"], sa["ratios"]
    sizes = sorted(x["n"] for k, x in s.items() if k.startswith("solve_default_rtol1e-9_"))
    small, big = sizes[0], sizes[-1]
    return [
        {
            "big": big,
            "x": s[f"solve_default_rtol1e-9_{big}"],
            "sp": r["solve_default_over_scipy_loop"],
            "err": sa["accuracy"]["max_rel_err_default_f64"],
            "rows": sa["accuracy"]["rows"],
            "cost": r["solve_default_cost_per_impact_big_over_small"],
            "compile_fwd": s[f"solve_default_rtol1e-9_{small}"],
            "compile_rev": s.get(f"grad_default_reverse_{big}"),
            "grad": sa["default_gradient_ratios"],
        }
    ]


# --------------------------------------------------------------------------------------------------
# The targets


def _rate_target(name, get, goal, goal_text, **kw) -> Target:
    return Target(
        name, get, goal, lambda c, v: rate(v), goal_text, margin=True, when=lambda c: get(c), **kw
    )


def _ratio(num, den):
    return lambda c: c[num]["impacts_per_s"] / c[den]["impacts_per_s"]


def _compile(key, label, goal, what="slip-angle") -> Target:
    return Target(
        f"{what} compile: {label} <= {goal:g} s",
        lambda c: c[key]["compile_s"],
        goal,
        lambda c, v: (
            f"{v:.1f} s"
            + (
                f" ({c[key]['compile_cpu_s']:.1f} s CPU)"
                if c[key].get("compile_cpu_s") is not None
                else ""
            )
        ),
        f"<= {goal:g} s",
        at_most=True,
        when=lambda c: c[key] and "compile_s" in c[key],
    )


def _grad(key, label, goal_key=None, goal=2, params="3 parameters") -> Target:
    def shown(c, v):
        cpu = c["cpu"].get(key)
        return f"{v:.2f}" + (f" ({cpu:.2f} in CPU time)" if cpu is not None else "")

    return Target(
        f"gradient / forward, {label}, {params}, {{label}}",
        lambda c: c["ratios"].get(key),
        (lambda c: c[goal_key]) if goal_key else goal,
        shown,
        "<= {goal}",
        at_most=True,
        digits=2,
        when=lambda c: c["ratios"].get(key) is not None,
    )


def _error_target(name: str) -> Target:
    """The relative error (`err` of the family context) within 10 x rtol, rtol 1e-9."""
    return Target(name, _m("err"), 1e-8, lambda c, v: fmt(v), "<= 1e-08", at_most=True)


def _gradient_ratios(what: str) -> tuple[Target, Target]:
    """Issue 11's gradient targets on a path whose family context has `grad` (the ratios)."""
    return (
        _ratio_at_most(
            f"{what} gradient / forward, reverse mode",
            lambda c: c["grad"]["reverse_over_forward"],
            4.0,
            "<= 4",
        ),
        _ratio_at_most(
            f"{what} gradient / forward, forward mode, one parameter",
            lambda c: c["grad"]["forward_mode_over_forward"],
            2.0,
            "<= 2",
        ),
    )


def _sweep_judge(c):
    fast, small = c["r"] >= c["goal"], c["peak"] <= c["budget"]
    misses = ([f"missed by {c['goal'] / c['r']:.1f}x"] if not fast else []) + (
        [f"{c['peak'] / c['budget']:.2f}x the budget"] if not small else []
    )
    return fast and small, "; ".join(misses) or "met"


def _write_limit_shown(c, v):
    wo, r = c["wo"], c["p"]["impacts_per_s"]
    # Beside the limit of the kernel's bytes, the stricter one of its output values alone. A ratio
    # below 1 means the kernel outruns fresh writes of all its bytes (its inputs are resident).
    alone = (
        f"; limit of its {wo['outputs']} output values alone: {rate(wo['rows_per_s'])}, "
        f"{wo['rows_per_s'] / r:.2f}x the kernel"
        if wo
        else ""
    )
    return (
        f"limit {v:.2f}x the kernel ({rate(c['wl']['rows_per_s'])} writing its "
        f"{c['wl']['outputs']} values per row{alone})"
    )


def _float32_target(name, k32, k):
    """float32 at least 1.5x the float64 rate of the same kernel (`k32` and `k` in the context)."""
    return Target(
        name,
        _ratio(k32, k),
        1.5,
        lambda c, v: f"{v:.2f}x ({rate(c[k32]['impacts_per_s'])})",
        ">= 1.5x",
        digits=2,
        when=lambda c: c[k] and c[k32],
    )


def _ratio_at_most(name, value, goal, goal_text):
    """A ratio that must not exceed `goal`, shown and judged to two digits."""
    return Target(name, value, goal, lambda c, v: f"{v:.2f}", goal_text, at_most=True, digits=2)


def _m(key):
    return lambda c: c[key]


FAMILIES = (
    Family(
        _throughput,
        (
            _rate_target(
                "planar `solve` >= 40 M impacts/s at N = {n6:.0e}",
                lambda c: c["p"] and c["p"]["impacts_per_s"],
                40e6,
                "40 M/s",
            ),
            Target(
                "planar `solve` >= 0.7x the hand-written column kernel (N = {n6:.0e})",
                _ratio("p", "soa"),
                0.7,
                lambda c, v: f"{v:.2f}x ({rate(c['soa']['impacts_per_s'])} column kernel)",
                ">= 0.7x",
                when=lambda c: c["p"] and c["soa"],
            ),
            Target(
                "planar `solve` within 3x of the write limit for its bytes (N = {n6:.0e})",
                lambda c: c["wl"]["rows_per_s"] / c["p"]["impacts_per_s"],
                3,
                _write_limit_shown,
                "<= 3x",
                at_most=True,
                when=lambda c: c["p"] and c["wl"],
            ),
            Target(
                "compile of the planar program <= 1 s",
                lambda c: c["p"]["timing"].get("compile_s"),
                1.0,
                lambda c, v: f"{v:.2f} s",
                "<= 1 s",
                at_most=True,
                when=lambda c: c["p"] and c["p"]["timing"].get("compile_s") is not None,
            ),
            _rate_target(
                "planar `solve` >= 30 M impacts/s at N = 1e7",
                lambda c: c["p7"] and c["p7"]["impacts_per_s"],
                30e6,
                "30 M/s",
            ),
            _float32_target("planar `solve` float32 >= 1.5x float64 (N = {n6:.0e})", "p32", "p"),
            _rate_target(
                "`sphere_rebound` (five observables) >= 30 M/s at N = {n6:.0e}",
                lambda c: c["ps"] and c["ps"]["impacts_per_s"],
                30e6,
                "30 M/s",
            ),
            _float32_target(
                "`sphere_rebound` float32 >= 1.5x float64 (N = {n6:.0e})", "ps32", "ps"
            ),
        ),
    ),
    Family(
        _batch_tail,
        (
            Target(
                "3-D ODE path (diffrax, tolerances as data), rtol 1e-9, >= 100 k impacts/s at N = {n:,} (one vmap)",
                lambda c: c["p"]["impacts_per_s"],
                1e5,
                lambda c, v: rate(v),
                "100 k/s",
                digits=0,
            ),
            Target(
                "3-D ODE path, rtol 1e-9, >= 100 k impacts/s at N = {n:,} (best remedy: {best[0]})",
                lambda c: c["best"][1]["impacts_per_s"],
                1e5,
                lambda c, v: rate(v),
                "100 k/s",
                digits=0,
                when=_m("best"),
            ),
        ),
    ),
    Family(
        _baselines,
        (
            Target(
                "3-D ODE path >= 100x the scipy loop per impact (rtol {rtol:g}, N = {n_batch:,})",
                _m("speedup_vs_scipy_dop853"),
                100,
                lambda c, v: (
                    f"{v:.0f}x (errors: jaximpact {fmt(c['jaximpact']['max_rel_err'])}, "
                    f"scipy DOP853 {fmt(c['scipy']['DOP853']['max_rel_err'])})"
                ),
                ">= 100x",
            ),
            Target(
                "3-D ODE path error within 10 x rtol of the reference (rtol {rtol:g})",
                lambda c: c["jaximpact"]["max_rel_err"],
                lambda c: 10 * c["rtol"],
                lambda c, v: fmt(v),
                "<= {goal:g}",
                at_most=True,
            ),
        ),
    ),
    Family(
        _cli_cache,
        (
            Target(
                "second `jaximpact {name}` >= 3x faster than the first (wall)",
                lambda c: c["first_s"] / c["second_s"],
                3,
                lambda c, v: (
                    f"{c['first_s']:.1f} s, then {c['second_s']:.1f} s: {v:.1f}x "
                    f"(CPU {c['first_cpu_s']:.1f} s, then {c['second_cpu_s']:.1f} s: "
                    f"{c['first_cpu_s'] / c['second_cpu_s']:.1f}x)"
                ),
                ">= 3x",
                digits=2,
                margin=True,
            ),
        ),
    ),
    Family(
        _gradients,
        (
            # issue 11's forward-mode target is one parameter (`jax.jvp`); `jacfwd` of all three
            # is held to the same bound
            _grad("forward_jvp_1", "forward mode", params="one parameter"),
            _grad("forward_jacfwd_3", "forward mode"),
            _grad("reverse_grad_3", "reverse mode", goal_key="rev_goal"),
        ),
    ),
    Family(
        _sweep,
        (
            Target(
                "sweep of {rows:.0e} sphere rows, observables in memory, >= {goal_m:g} M rows/s "
                "end to end within {budget_gb:g} GB",
                _m("r"),
                _m("goal"),
                lambda c, v: (
                    f"{rate(v)} (kernel alone {rate(c['kernel'])}), peak {c['peak'] / 1e9:.2f} GB"
                ),
                ">= {goal_m:g} M/s, <= {budget_gb:g} GB",
                judge=_sweep_judge,
            ),
        ),
    ),
    Family(
        _default_path,
        (
            Target(
                "default `solve` (rtol 1e-9), 3-D turning slip, >= 100 k impacts/s at N = {big:,} "
                "(one vmap)",
                lambda c: c["x"]["impacts_per_s"],
                1e5,
                lambda c, v: (
                    rate(v) + f" ({c['x']['integrated_rows']} rows gathered and integrated)"
                ),
                "100 k/s",
                digits=2,
            ),
            Target(
                "default `solve` (rtol 1e-9) >= 100x the scipy loop per impact (N = {big:,})",
                _m("sp"),
                100,
                lambda c, v: f"{v:.0f}x",
                ">= 100x",
            ),
            _error_target(
                "default `solve` error within 10 x rtol (1e-9) of the reference ({rows} rows)"
            ),
            _ratio_at_most(
                "default `solve` cost per impact at N = 1e4 over N = 1e3",
                _m("cost"),
                1.5,
                "<= 1.5",
            ),
            _compile("compile_fwd", "forward batch program", 10.0, "default `solve`"),
            _compile("compile_rev", "its reverse-mode gradient", 30.0, "default `solve`"),
            *_gradient_ratios("default `solve`"),
        ),
    ),
    Family(
        _slip_angle,
        (
            Target(
                "slip-angle path ({name}) >= 100x the scipy loop per impact (N = {big:,}, "
                "scipy DOP853 rtol 1e-9)",
                _m("sp"),
                100,
                lambda c, v: (
                    f"{v:.0f}x" + (f" ({c['sp_cpu']:.0f}x in CPU time)" if c["sp_cpu"] else "")
                ),
                ">= 100x",
            ),
            # the "about 100 k impacts/s here": the ratio alone rewards a slow scipy loop
            # (on a loaded machine the Python loop slows far more than the compiled batch)
            Target(
                "slip-angle path ({name}) >= 100 k impacts/s at N = {big:,} (the issue's absolute "
                "figure)",
                lambda c: c["x"]["impacts_per_s"],
                1e5,
                lambda c, v: (
                    rate(v)
                    + (
                        f" ({rate(c['x']['impacts_per_cpu_s'])} per CPU second)"
                        if c["x"].get("impacts_per_cpu_s")
                        else ""
                    )
                ),
                "100 k/s",
                digits=2,
            ),
            _error_target("slip-angle path error within 10 x rtol (1e-9) of the reference"),
            _compile("compile_fwd", "forward batch program", 10.0),
            _compile("compile_rev", "its reverse-mode gradient", 30.0),
            _ratio_at_most(
                "slip-angle cost per impact at N = 1e4 over N = 1e3 ({name})",
                _m("cost"),
                1.5,
                "<= 1.5",
            ),
            *_gradient_ratios("slip-angle"),
            Target(
                "slip-angle float32 over float64 rate ({name})",
                _m("f32"),
                1.5,
                lambda c, v: f"{v:.2f}",
                ">= 1.5",
                digits=2,
            ),
        ),
    ),
)


def targets(R: dict) -> list[dict]:
    return evaluate(FAMILIES, R)
