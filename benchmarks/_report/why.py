"""*Why targets are missed*: one explanation per kind of missed target, each with the numbers that
show it. An explanation is a function of the results and the missed targets that returns its
paragraphs (none where its targets were met or its benchmark did not run); `why` writes them in
order under one heading."""

from __future__ import annotations

from .fmt import fmt, ops_list, per, rate, template
from .sections_extra import sweep_profile
from .targets import find, point


def _slip_angle(R, missed) -> list[str]:
    sa = R.get("slip_angle")
    if not sa or "series" not in sa or not any("slip-angle" in t["target"] for t in missed):
        return []
    s = sa["series"]
    big = max(x["n"] for k, x in s.items() if k.startswith("angle_float64_"))
    x = s[f"angle_float64_{big}"]
    txt = (
        f"- **Slip-angle path.** At N = {big:,} the loop-free solve costs "
        f"{x.get('cpu_s', x['median_s']) / big * 1e6:.0f} us of CPU per row"
    )
    ca = x.get("cost_analysis_per_row")
    if ca:
        txt += (
            f" (XLA's cost analysis per row: {ca.get('flops', 0) / 1e3:.0f} k flops, "
            f"{ca.get('transcendentals', 0):.0f} transcendental functions, "
            f"{ca.get('bytes accessed', 0) / 1e3:.0f} kB accessed)"
        )
    return [txt + ": " + template("why_slip_angle")]


def _default_path(R, missed) -> list[str]:
    sa = R.get("slip_angle")
    if not (
        sa
        and "default_gradient_ratios" in sa
        and any("default `solve`" in t["target"] for t in missed)
    ):
        return []
    s = sa["series"]
    sizes = sorted(x["n"] for k, x in s.items() if k.startswith("solve_default_rtol1e-9_"))
    small, big = sizes[0], sizes[-1]
    d = s[f"solve_default_rtol1e-9_{big}"]
    txt = template(
        "why_default_path",
        integrated=d["integrated_rows"],
        big=big,
        core=rate(s[f"angle_float64_{big}"]["impacts_per_s"]),
        default=rate(d["impacts_per_s"]),
        fwd=s[f"solve_default_rtol1e-9_{small}"]["compile_s"],
        core_c=s[f"angle_float64_{small}"]["compile_s"],
        ode_c=s[f"solve_ode_rtol1e-9_{small}"]["compile_s"],
        rev_c=s[f"grad_default_reverse_{big}"]["compile_s"],
        core_fwd=sa["gradient_ratios"]["forward_mode_over_forward"],
    )
    return ["- **Default `solve` (turning 3-D slip).** " + txt]


def _load1(res) -> str:
    la = (res.get("machine") or {}).get("loadavg_start")
    return f"{la[0]:.1f}" if la else "?"


def _ops_txt(tp) -> str:
    ops = tp.get("hlo_entry_ops")
    if not ops:
        return ""
    soa = tp.get("hlo_entry_ops_soa") or {}
    txt = (
        ". Its compiled program is "
        + ", ".join(f"{v} top-level `{k}`" for k, v in sorted(ops.items(), key=lambda kv: -kv[1]))
        + " (each writes an N-row intermediate to memory"
        + (
            ", the `dot`s are the batched `C @ d` of the small "
            "matrices, which XLA does not fuse with the elementwise work"
            if "dot" in ops
            else ""
        )
        + ")"
    )
    if soa:
        txt += "; the column kernel's is " + ops_list(soa)
    return txt


def _closed_form(R, missed) -> list[str]:
    tp = R.get("throughput")
    if not (
        tp
        and "series" in tp
        and any(
            ("solve`" in t["target"] or "sphere_rebound" in t["target"])
            and "gradient" not in t["target"]
            for t in missed
        )
    ):
        return []
    s = find(tp["series"], "planar", "float64")
    soa = find(tp["series"], "planar_soa", "float64")
    n6 = 10**6 if point(s, 10**6) else max(p["n"] for p in s["points"])
    p, q = point(s, n6), point(soa, n6)
    wl = (s.get("write_limit") or {}).get(str(n6))
    ca = p.get("cost_analysis") or {}
    txt = (
        f"- **Closed form.** At N = {n6:.0e} the planar `solve` runs at {rate(p['impacts_per_s'])}"
        + (f", the hand-written column kernel at {rate(q['impacts_per_s'])}" if q else "")
        + (
            f", and `jax.jit` fills fresh outputs of the same bytes ({wl['outputs']} values per "
            f"row) at {rate(wl['rows_per_s'])}"
            if wl
            else ""
        )
        + f", in the same process (load average at the start {_load1(tp)})"
        + (
            f". XLA counts {fmt(per(ca, 'flops', p['n']))} flops and "
            f"{fmt(per(ca, 'bytes_accessed', p['n']))} bytes accessed per impact"
            if ca
            else ""
        )
        + _ops_txt(tp)
        + ". "
        + template("why_closed_form_load")
    )
    sph = tp.get("hlo_entry_ops_sphere")
    if sph:
        txt += " The `sphere_rebound` program has " + ", ".join(
            f"{v} top-level `{k}`" for k, v in sph.items()
        )
        loops = tp.get("hlo_row_loops_sphere")
        if loops is None:
            txt += ": " + template("why_sphere_no_loops")
        else:
            txt += ", " + template("why_sphere_loops", loops=loops)
    return [txt]


def _ode_throughput(R, missed) -> list[str]:
    bt = R.get("batch_tail")
    if not (
        bt
        and "plain" in bt
        and any("ODE path" in t["target"] and "impacts/s" in t["target"] for t in missed)
    ):
        return []
    p = ([q for q in bt["plain"] if q["n"] >= 10_000] or bt["plain"])[-1]
    per_iter = p["s_per_impact"] / max(p["steps_max"], 1)
    txt = template(
        "why_ode_throughput",
        n=p["n"],
        steps_max=p["steps_max"],
        steps_mean=p["steps_mean"],
        tail=p["steps_max"] / max(p["steps_mean"], 1e-9),
        ns=per_iter * 1e9,
        solver=bt["solver"],
        iterations=1e-5 / per_iter,
        untailed=rate(1 / (per_iter * max(p["steps_mean"], 1))),
    )
    sr = bt.get("slow_rows")
    if sr:
        buckets = sr["by_distance_from_stick_boundary"]
        near = [b for b in buckets if b["hi"] is not None and b["hi"] <= 0.03]
        far = [b for b in buckets if b["lo"] >= 0.3]
        if near and far:
            txt += (
                " The slow rows sit at the stick boundary: rows with `|K^-1 c| / mu` within 3 % of "
                f"1 take up to {max(b['steps_max'] for b in near)} steps, rows more than 30 % from "
                f"it at most {max(b['steps_max'] for b in far)}."
            )
    return [txt + " " + template("why_ode_diagnosis")]


def _loose_tolerances(R, missed) -> list[str]:
    wp = R.get("work_precision")
    if not (wp and "curves" in wp):
        return []
    loose = [
        (c, q)
        for c in wp["curves"]
        for q in c["points"]
        if q["rtol"] >= 1e-3 and q.get("failed_fraction", 0) > 0
    ]
    if not loose:
        return []
    c, q = loose[0]
    return [
        template(
            "why_loose",
            rtol=q["rtol"],
            solver=c["solver"],
            dtype=c["dtype"],
            failed=q["failed_fraction"],
            steps_max=q["steps_max"],
        )
    ]


def _grad_profile(g) -> str:
    tf = g["timings"]["forward"].get("program") or {}
    parts = []
    for k in ("reverse_grad_3", "forward_jacfwd_3"):
        t = g["timings"].get(k, {}).get("program") or {}
        if tf.get("flops") and t.get("flops"):
            ops_f = sum((tf.get("entry_ops") or {}).values())
            ops_t = sum((t.get("entry_ops") or {}).values())
            parts.append(
                f"{k}: {t['flops'] / tf['flops']:.1f}x the forward's flops, "
                f"{t['bytes_accessed'] / tf['bytes_accessed']:.1f}x its bytes, {ops_t} top-level "
                f"operations against {ops_f}"
            )
    txt = ". XLA's profile of the programs: " + "; ".join(parts) if parts else ""
    return txt + ". " + template("why_gradients_closed_form")


def _gradients(R, missed) -> list[str]:
    gr = R.get("gradients")
    if not (gr and any("gradient" in t["target"] for t in missed)):
        return []
    out = []
    for kind in ("closed_form", "ode"):
        g = gr.get(kind)
        if not g:
            continue
        bad = [
            (k, r)
            for k, r in g["ratios"].items()
            if (k.startswith("forward_jac") and r > 2)
            or (k.startswith("reverse") and r > (3 if kind == "closed_form" else 4))
        ]
        if bad:
            out.append(
                f"- **Gradients, {kind}.** "
                + "; ".join(f"{k}: {r:.2f}x the forward" for k, r in bad)
                + (". " + template("why_gradients_ode") if kind == "ode" else _grad_profile(g))
            )
    return out


def _sweep(R, missed) -> list[str]:
    sw = R.get("sweep") or {}
    if any(t["target"].startswith("sweep of") for t in missed) and "kernel" in sw.get("memory", {}):
        return ["- **Sweep.** " + sweep_profile(sw)]
    return []


def _cli_cache(R, missed) -> list[str]:
    cc = R.get("cli_cache")
    slow = [t for t in missed if t["target"].startswith("second `jaximpact")]
    if not (cc and slow):
        return []
    imp = cc.get("imports") or {}
    out = []
    for t in slow:
        name = t["target"].split("`")[1].split()[-1]
        r = cc["commands"][name]
        p = r.get("warm_profile") or {}
        txt = (
            f"- **A second `jaximpact {name}`** takes {r['second_s']:.1f} s "
            f"({r['second_cpu_s']:.1f} s CPU)"
        )
        if p:
            txt += (
                f": `import jax` {p['import_jax_s']:.2f} s ({p['import_jax_cpu_s']:.2f} s CPU) of "
                f"it in the profiled run, the command {p['command_s']:.2f} s "
                f"({p['command_cpu_s']:.2f} s CPU), importing {', '.join(p['imported']) or 'none'} "
                "of the heavy dependencies"
            )
        if "jax" in imp:
            j = imp["jax"]
            txt += ". " + template(
                "why_cli_jax", wall=j["wall_s"], cpu=j["cpu_s"], floor=3 * j["wall_s"]
            )
        if all(cc.get(k) for k in ("loadavg_start", "loadavg_end")):
            txt += (
                f"; load average {cc['loadavg_start'][0]:.1f} / {cc['loadavg_end'][0]:.1f} at "
                "start / end"
            )
        out.append(txt + ".")
    return out


EXPLANATIONS = (
    _default_path,
    _slip_angle,
    _closed_form,
    _ode_throughput,
    _loose_tolerances,
    _gradients,
    _sweep,
    _cli_cache,
)


def why(R: dict, T: list[dict]) -> str:
    missed = [t for t in T if not t["met"]]
    if not missed:
        return ""
    lines = ["## Why targets are missed (and the profile that shows it)", ""]
    for explain in EXPLANATIONS:
        lines += explain(R, missed)
    return "\n".join(lines + [""])
