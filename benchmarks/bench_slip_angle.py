"""The loop-free slip-angle solve of the turning 3-D slip phase (`_slip_angle.angle_path`, issue 11):
throughput, compile times, gradient cost, float32, accuracy; measured side by side in one process.

- throughput: `jit(vmap(angle_path))` over N random turning contacts (`turning_contacts`, Newton's
  rule), float64 and float32, at N = 1e3 and 1e4; the rows it flags hard are counted (they go to the
  integrator);
- end to end: the default `solve` at rtol 1e-9 (`method="auto"`: this path, its hard rows gathered
  and integrated) at N = 1e3 and 1e4, and the diffrax path (`method="ode"`) at N = 1e3;
- gradients: the loss `sum |I|^2` over the batch, forward, reverse mode in `(mu, e)` and forward
  mode (`jax.jvp`, one tangent), ratios to the forward solve; each program's compile time; through
  the angle core and through the default `solve`;
- accuracy: the impulse against the independent scipy reference (`reference_rows`), relative to `|I|`.

Run: `python benchmarks/bench_slip_angle.py [smoke|quick|full]`; writes `results/cpu/slip_angle.json`.
"""

from __future__ import annotations

import sys

import numpy as np
from _common import (
    MODES,
    ROOT,
    Mode,
    compile_fn,
    log,
    machine_info,
    pick,
    reference_rows,
    save_json,
    time_call,
    time_interleaved,
    turning_contacts,
)

NAME = "slip_angle"


def _compile(fn, *args):
    """`compile_fn`, with the process's CPU time during the compilation (XLA compiles on one core:
    on a loaded machine the wall time is inflated, the CPU time much less) and the load average."""
    import os
    import time

    c0 = time.process_time()
    compiled, wall = compile_fn(fn, *args)
    return compiled, {
        "compile_s": wall,
        "compile_cpu_s": time.process_time() - c0,
        "load_compile": os.getloadavg()[0],
    }


def _time(call, mode: Mode) -> dict:
    """`time_call`, with the CPU time per call (every call made, warm-up included, counted) and the
    load average at the end."""
    import os
    import time

    calls = [0]

    def counted():
        calls[0] += 1
        return call()

    c0 = time.process_time()
    t = time_call(counted, mode)
    t["cpu_s"] = (time.process_time() - c0) / calls[0]
    t["load"] = os.getloadavg()[0]
    return t


def _angle_fn():
    from jaximpact._restitution import RuleSpec
    from jaximpact._slip_angle import angle_path

    def f(C, v, mu, e):
        import jax

        def one(C, v, mu, e):
            res = angle_path(C, v, mu, RuleSpec(0, e))
            return res.path.end.I, res.hard

        return jax.vmap(one)(C, v, mu, e)

    return f


CHUNK = 512


def _batch_fn():
    """`angle_batch`: the same rows in chunks of `CHUNK` (the library's batched entry)."""
    from jaximpact._restitution import RuleSpec
    from jaximpact._slip_angle import angle_batch

    def f(C, v, mu, e):
        res = angle_batch(C, v, mu, RuleSpec(0, e), chunk=CHUNK)
        return res.path.end.I, res.hard

    return f


def _solve_fn(path: str, rtol=None):
    import jax

    from jaximpact import Newton, solve

    def f(C, v, mu, e):
        def one(C, v, mu, e):
            kw = {} if rtol is None else {"rtol": rtol, "atol": rtol * 1e-2}
            sol = solve(
                C, v, mu=mu, rule=Newton(e), throw=False, method=path, stiff_solver=None, **kw
            )
            return sol.impulse, sol.used_ode

        return jax.vmap(one)(C, v, mu, e)

    return f


def _loss_fn(default: bool = False):
    """`sum |I|^2` over the batch as a function of `(mu, e)`: through `angle_path` (the core), or
    (`default`) through the default `solve` at rtol 1e-9."""
    import jax
    import jax.numpy as jnp

    from jaximpact import Newton, solve
    from jaximpact._restitution import RuleSpec
    from jaximpact._slip_angle import angle_path

    def impulse(C, v, mu, e):
        if default:
            sol = solve(C, v, mu=mu, rule=Newton(e), throw=False, rtol=1e-9, atol=1e-11)
            return sol.impulse
        return angle_path(C, v, mu, RuleSpec(0, e)).path.end.I

    def loss(theta, C, v):
        mu, e = theta[0], theta[1]
        I = jax.vmap(lambda C, v: impulse(C, v, mu, e))(C, v)
        return jnp.sum(I * I)

    return loss


def run(mode: Mode, info: dict, shared: dict) -> dict:
    if mode.smoke:  # about a minute of compiling: too much for the test suite's smoke run
        return {"name": NAME, "skipped": "not run in smoke mode"}
    import jax
    import jax.numpy as jnp

    res: dict = {"name": NAME, "series": {}}
    sizes = pick(mode, [256], [1000, 10000], [1000, 10000])
    n_ref = pick(mode, 4, 40, 100)
    host = turning_contacts(max(sizes))

    # throughput, float64 and float32, of vmap(angle_path) ("angle") and of angle_batch ("batch"):
    # every program compiled first, then timed in interleaved rounds (each round calls each program
    # once), so that a change of this shared machine's load weighs on every rate, and on the
    # float32 / float64 and N = 1e4 / 1e3 ratios, alike
    built = {}
    for dtype in ("float64", "float32"):
        for n, (prog, fn) in (
            (n, p) for n in sizes for p in (("angle", _angle_fn), ("batch", _batch_fn))
        ):
            args = tuple(jnp.asarray(x[:n], dtype) for x in host)
            compiled, c = _compile(fn(), *args)
            built[f"{prog}_{dtype}_{n}"] = (compiled, args, c, n)
    timed = time_interleaved(
        {k: (b[0], b[1]) for k, b in built.items()}, mode, pick(mode, 2, 15, 31), 60.0
    )
    load = timed["loadavg_end"][0]
    for key, (compiled, args, c, n) in built.items():
        prog, dtype = key.split("_")[:2]
        t = timed["programs"][key]
        I, hard = t.pop("output")
        res["series"][key] = {
            "n": n,
            **c,
            "median_s": t["median_s"],
            "iqr_s": t["iqr_s"],
            "rounds": timed["rounds"],
            "number": t["number"],
            "cpu_s": t["cpu_median_s"],
            "load": load,
            "impacts_per_s": n / t["median_s"],
            "impacts_per_cpu_s": n / t["cpu_median_s"],
            "hard_rows": int(np.asarray(hard).sum()),
        }
        log(
            f"{key}: {n / t['median_s']:.0f} impacts/s ({n / t['cpu_median_s']:.0f} per CPU s), "
            f"compile {c['compile_s']:.1f} s (CPU {c['compile_cpu_s']:.1f} s), "
            f"hard {int(hard.sum())}, load {load:.1f}"
        )
        if prog == "batch":
            res["series"][key]["chunk"] = CHUNK
            if dtype == "float64" and n == max(sizes):
                kept_batch = compiled
            continue
        if dtype == "float64" and n == max(sizes):
            kept = (compiled, args)
            ca = compiled.cost_analysis()
            ca = ca[0] if isinstance(ca, list) else ca
            if ca:
                res["series"][key]["cost_analysis_per_row"] = {
                    k: float(ca[k]) / n
                    for k in ("flops", "transcendentals", "bytes accessed")
                    if k in ca
                }
        if dtype == "float64" and n == min(sizes):
            res["angle_impulse_f64"] = np.asarray(I)
            res["angle_hard_f64"] = np.asarray(hard)
        if dtype == "float32" and n == min(sizes):
            res["angle_impulse_f32"] = np.asarray(I)

    # end to end through the default `solve` at rtol 1e-9 (the slip angle; its hard rows gathered and
    # integrated) at both sizes, and the diffrax path (`method="ode"`) at the small one
    for key, fn, n in (
        ("solve_default_rtol1e-9", _solve_fn("auto", 1e-9), min(sizes)),
        ("solve_default_rtol1e-9", _solve_fn("auto", 1e-9), max(sizes)),
        ("solve_ode_rtol1e-9", _solve_fn("ode", 1e-9), min(sizes)),
    ):
        args = tuple(jnp.asarray(x[:n]) for x in host)
        compiled, c = _compile(fn, *args)
        t = _time(lambda: compiled(*args), mode)
        I, used = t.pop("output")
        res["series"][f"{key}_{n}"] = {
            "n": n,
            **c,
            "median_s": t["median_s"],
            "cpu_s": t["cpu_s"],
            "load": t["load"],
            "impacts_per_s": n / t["median_s"],
            "integrated_rows": int(np.asarray(used).sum()),
        }
        if key.startswith("solve_default") and n == min(sizes):
            res["default_impulse_f64"] = np.asarray(I)
        log(f"{key}_{n}: {n / t['median_s']:.0f} impacts/s, compile {c['compile_s']:.1f} s")

    # gradients, through the angle core and through the default `solve` (rtol 1e-9: the hard rows'
    # derivatives by forward mode through the integrator, `_gather`)
    n = max(sizes)
    C = jnp.asarray(host[0][:n])
    v = jnp.asarray(host[1][:n])
    theta = jnp.asarray([0.5, 0.6])
    tangent = jnp.asarray([1.0, 0.0])
    for prefix, ratios_key, default in (
        ("grad", "gradient_ratios", False),
        ("grad_default", "default_gradient_ratios", True),
    ):
        loss = _loss_fn(default=default)
        progs = {
            "forward": loss,
            "reverse": jax.grad(loss),
            "forward_mode": lambda th, C, v, loss=loss: jax.jvp(
                lambda t: loss(t, C, v), (th,), (tangent,)
            ),
        }
        times = {}
        for key, fn in progs.items():
            compiled, c = _compile(fn, theta, C, v)
            t = _time(lambda compiled=compiled: compiled(theta, C, v), mode)
            t.pop("output")
            times[key] = t["median_s"]
            res["series"][f"{prefix}_{key}_{n}"] = {
                **c,
                "median_s": t["median_s"],
                "cpu_s": t["cpu_s"],
                "load": t["load"],
            }
            log(
                f"{prefix} {key}: {t['median_s'] * 1e3:.1f} ms, compile {c['compile_s']:.1f} s "
                f"(CPU {c['compile_cpu_s']:.1f} s)"
            )
        res[ratios_key] = {
            "reverse_over_forward": times["reverse"] / times["forward"],
            "forward_mode_over_forward": times["forward_mode"] / times["forward"],
        }

    # the scipy solve_ivp loop (DOP853 at rtol 1e-9, bench_baselines) on the first rows, in this
    # process and bracketed by two timings of the angle core at N = 1e4 (float64), so that the load
    # of the moment weighs on both sides of the ratio alike
    import os
    import time

    from bench_baselines import scipy_newton_3d

    compiled, args = kept
    big = max(sizes)
    before = _time(lambda: compiled(*args), mode)
    before_b = _time(lambda: kept_batch(*args), mode)
    n_sc = pick(mode, 5, 100, 300)
    c0 = time.process_time()
    t0 = time.perf_counter()
    for i in range(n_sc):
        scipy_newton_3d(host[0][i], host[1][i], host[2][i], host[3][i], 1e-9)
    scipy_s = time.perf_counter() - t0
    scipy_cpu = time.process_time() - c0
    after = _time(lambda: compiled(*args), mode)
    after_b = _time(lambda: kept_batch(*args), mode)
    scipy_rate = n_sc / scipy_s
    bracket = 2.0 * big / (before["median_s"] + after["median_s"])
    bracket_b = 2.0 * big / (before_b["median_s"] + after_b["median_s"])
    res["series"]["scipy_loop_dop853_rtol1e-9"] = {
        "n": n_sc,
        "impacts_per_s": scipy_rate,
        "impacts_per_cpu_s": n_sc / scipy_cpu,
        "load": os.getloadavg()[0],
        "angle_f64_bracket_impacts_per_s": bracket,
        "angle_f64_bracket_impacts_per_cpu_s": 2.0 * big / (before["cpu_s"] + after["cpu_s"]),
        "batch_f64_bracket_impacts_per_s": bracket_b,
        "batch_f64_bracket_impacts_per_cpu_s": 2.0 * big / (before_b["cpu_s"] + after_b["cpu_s"]),
    }
    log(
        f"scipy loop: {scipy_rate:.0f} impacts/s; angle core around it {bracket:.0f}/s, "
        f"angle_batch {bracket_b:.0f}/s"
    )

    # accuracy against the independent reference
    ref = reference_rows(*host, n=n_ref, shared=shared)
    rows = ref["rows"]
    rows = rows[rows < len(res["angle_impulse_f64"])]
    I = res.pop("angle_impulse_f64")[rows]
    I_default = res.pop("default_impulse_f64")[rows]
    I32 = res.pop("angle_impulse_f32")[rows]
    hard = res.pop("angle_hard_f64")[rows]
    R = ref["impulse"][: len(rows)]
    scale = np.linalg.norm(R, axis=1)
    err = np.abs(I - R).max(axis=1) / scale
    err32 = np.abs(I32 - R).max(axis=1) / scale
    res["accuracy"] = {
        "rows": len(rows),
        "hard_rows": int(hard.sum()),
        "max_rel_err_f64_unflagged": float(err[~hard].max()),
        "median_rel_err_f64": float(np.median(err)),
        "max_rel_err_f32_unflagged": float(err32[~hard].max()),
        "max_rel_err_default_f64": float((np.abs(I_default - R).max(axis=1) / scale).max()),
        "reference_s_per_impact": ref["s_per_impact"],
    }
    s = res["series"]
    res["ratios"] = {
        "angle_f64_over_ode_at_n_small": s[f"angle_float64_{min(sizes)}"]["impacts_per_s"]
        / s[f"solve_ode_rtol1e-9_{min(sizes)}"]["impacts_per_s"],
        # the bracketing timings of the angle core against the loop between them
        "angle_f64_over_scipy_loop": bracket / scipy_rate,
        "batch_f64_over_scipy_loop": bracket_b / scipy_rate,
        "batch_f64_over_scipy_loop_cpu": s["scipy_loop_dop853_rtol1e-9"][
            "batch_f64_bracket_impacts_per_cpu_s"
        ]
        / s["scipy_loop_dop853_rtol1e-9"]["impacts_per_cpu_s"],
        "batch_over_angle_f64": s[f"batch_float64_{big}"]["impacts_per_s"]
        / s[f"angle_float64_{big}"]["impacts_per_s"],
        "batch_f32_over_f64": s[f"batch_float32_{big}"]["impacts_per_s"]
        / s[f"batch_float64_{big}"]["impacts_per_s"],
        "batch_cost_per_impact_big_over_small": s[f"batch_float64_{min(sizes)}"]["impacts_per_s"]
        / s[f"batch_float64_{big}"]["impacts_per_s"],
        "angle_f64_over_scipy_loop_cpu": s["scipy_loop_dop853_rtol1e-9"][
            "angle_f64_bracket_impacts_per_cpu_s"
        ]
        / s["scipy_loop_dop853_rtol1e-9"]["impacts_per_cpu_s"],
        "solve_default_over_scipy_loop": s[f"solve_default_rtol1e-9_{big}"]["impacts_per_s"]
        / scipy_rate,
        "solve_default_over_ode_at_n_small": s[f"solve_default_rtol1e-9_{min(sizes)}"][
            "impacts_per_s"
        ]
        / s[f"solve_ode_rtol1e-9_{min(sizes)}"]["impacts_per_s"],
        "solve_default_cost_per_impact_big_over_small": s[f"solve_default_rtol1e-9_{min(sizes)}"][
            "impacts_per_s"
        ]
        / s[f"solve_default_rtol1e-9_{big}"]["impacts_per_s"],
        "f32_over_f64": s[f"angle_float32_{big}"]["impacts_per_s"]
        / s[f"angle_float64_{big}"]["impacts_per_s"],
        "cost_per_impact_big_over_small": s[f"angle_float64_{min(sizes)}"]["impacts_per_s"]
        / s[f"angle_float64_{big}"]["impacts_per_s"],
    }
    log(f"ratios {res['ratios']}, gradients {res['gradient_ratios']}, accuracy {res['accuracy']}")
    return res


if __name__ == "__main__":
    import jax

    jax.config.update("jax_enable_x64", True)
    mode = MODES[sys.argv[1] if len(sys.argv) > 1 else "quick"]
    info = machine_info()
    out = run(mode, info, {})
    out["machine"] = info
    save_json(ROOT / "results" / "cpu" / f"{NAME}.json", out)
