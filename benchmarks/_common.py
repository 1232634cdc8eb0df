"""Shared machinery of the benchmarks: machine and version record, timing, data, JSON.

Method (issue 5): every timed function is compiled ahead of time (`jit(...).lower(...).compile()`), so
compile time is measured and reported on its own; the compiled function is then called once to warm
up and timed over `repeats` repeats of `number` calls each, each call ending in `block_until_ready`.
We report the median time per call and the spread (min, max, interquartile range). Ratios are only
ever formed between numbers measured in the same process run.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent
REPO = ROOT.parent

# --------------------------------------------------------------------------------------------------
# Modes


@dataclass(frozen=True)
class Mode:
    """Sizes of one harness run. `smoke`: seconds, for the test suite (numbers meaningless); `quick`:
    under 5 minutes on a 2-core CPU; `full`: the sizes the issue names."""

    name: str
    repeats: int
    min_repeat_s: float  # each repeat runs enough calls to last about this long

    @property
    def smoke(self) -> bool:
        return self.name == "smoke"

    @property
    def quick(self) -> bool:
        return self.name == "quick"

    @property
    def full(self) -> bool:
        return self.name == "full"


MODES = {
    "smoke": Mode("smoke", repeats=2, min_repeat_s=0.0),
    "quick": Mode("quick", repeats=5, min_repeat_s=0.05),
    "full": Mode("full", repeats=7, min_repeat_s=0.2),
}


def pick(mode: Mode, smoke, quick, full):
    return {"smoke": smoke, "quick": quick, "full": full}[mode.name]


# --------------------------------------------------------------------------------------------------
# JAX set-up (benchmarks are scripts, not library code: they may switch float64 on)


def setup_jax():
    import jax

    jax.config.update("jax_enable_x64", True)
    return jax


# --------------------------------------------------------------------------------------------------
# Machine record


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _mem_total_gb() -> float | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemTotal:"):
                    return round(int(line.split()[1]) / 1024**2, 1)
    except OSError:
        pass
    return None


def _version(mod: str) -> str | None:
    try:
        from importlib.metadata import version

        return version(mod)
    except Exception:
        return None


def _git(*args) -> str | None:
    try:
        out = subprocess.run(
            ["git", *args], cwd=REPO, capture_output=True, text=True, timeout=10, check=True
        )
        return out.stdout.strip()
    except Exception:
        return None


def machine_info() -> dict[str, Any]:
    """CPU model, cores, memory, the JAX device, versions, date and commit: recorded with every
    result file and stamped on every figure."""
    import jax

    dev = jax.devices()[0]
    try:
        cores_avail = len(os.sched_getaffinity(0))
    except AttributeError:
        cores_avail = os.cpu_count()
    status = _git("status", "--porcelain", "--untracked-files=no")
    return {
        "cpu": _cpu_model(),
        "cores": os.cpu_count(),
        "cores_available": cores_avail,
        "memory_gb": _mem_total_gb(),
        "platform": dev.platform,
        "device": f"{dev.platform}:{getattr(dev, 'device_kind', '?')}",
        "device_count": jax.device_count(),
        "python": platform.python_version(),
        "versions": {
            m: _version(m)
            for m in (
                "jaximpact",
                "jax",
                "jaxlib",
                "diffrax",
                "equinox",
                "optimistix",
                "numpy",
                "scipy",
            )
        },
        "date": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "commit": _git("rev-parse", "--short", "HEAD"),
        "dirty": bool(status) if status is not None else None,
        "loadavg_start": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }


def short_machine(info: dict) -> str:
    v = info["versions"]
    return (
        f"{info['cpu']} ({info['cores_available']} cores), {info['device']}; jax {v['jax']}, "
        f"diffrax {v['diffrax']}, numpy {v['numpy']}; {info['date']}"
    )


def stamp(fig, info: dict, extra: str = ""):
    """The machine, versions, date (and dtype, N given in `extra`) at the foot of a figure."""
    text = short_machine(info) + (f"\n{extra}" if extra else "")
    fig.text(0.005, 0.003, text, fontsize=6, color="0.35", ha="left", va="bottom")


# --------------------------------------------------------------------------------------------------
# Timing


def block(x):
    import jax

    return jax.block_until_ready(x)


_COMPILE_TIMES: list = []


def compile_times_seen() -> list:
    """Every compile time of this process's run (trace + XLA), for the run's total."""
    return list(_COMPILE_TIMES)


def compile_fn(fn: Callable, *args):
    """`jit(fn)` compiled for `args` ahead of time: `(compiled, compile_seconds)`."""
    import jax

    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    dt = time.perf_counter() - t0
    _COMPILE_TIMES.append(dt)
    return compiled, dt


def compile_many(items: list[tuple[Any, Callable, tuple]], workers: int = 2) -> dict:
    """`compile_fn` for several `(key, fn, args)`: each traced (Python, one at a time, in the order
    given: put the slowest first) and handed at once to a pool of `workers` threads that compile
    (XLA compiles outside the GIL, mostly on one core). Returns `{key: (compiled, compile_seconds)}`;
    each time is that program's own lowering plus compilation, measured while others may be
    compiling (so on a 2-core machine with 2 workers, up to about 2x its compile time alone)."""
    import concurrent.futures as cf

    import jax

    def comp(lowered, t_lower):
        t0 = time.perf_counter()
        return lowered.compile(), t_lower + time.perf_counter() - t0

    futs = {}
    with cf.ThreadPoolExecutor(max_workers=workers) as pool:
        for key, f, args in items:
            t0 = time.perf_counter()
            lowered = jax.jit(f).lower(*args)
            futs[key] = pool.submit(comp, lowered, time.perf_counter() - t0)
        out = {key: fut.result() for key, fut in futs.items()}
    _COMPILE_TIMES.extend(t for _, t in out.values())
    return out


def time_call(
    call: Callable[[], Any], mode: Mode, repeats: int | None = None, budget_s: float | None = None
) -> dict[str, Any]:
    """Median and spread of the time of `call()` after one warm-up call; `call` need not block (its
    output is blocked on). Calls that take long get fewer repeats, so that the measurement stays
    within `budget_s` (by mode); the repeats actually made are recorded. The last output is returned
    under `"output"` (popped by `bench_jit`)."""
    repeats = mode.repeats if repeats is None else repeats
    budget_s = (
        {"smoke": 2.0, "quick": 3.0, "full": 60.0}[mode.name] if budget_s is None else budget_s
    )
    t0 = time.perf_counter()
    out = block(call())  # warm up
    warm = time.perf_counter() - t0
    if warm > budget_s:
        # a call longer than the whole budget: its warm-up is the measurement (one-time costs are
        # negligible against it)
        return {
            "median_s": float(warm),
            "min_s": float(warm),
            "max_s": float(warm),
            "iqr_s": 0.0,
            "warmup_s": float(warm),
            "repeats": 1,
            "number": 1,
            "warmup_only": True,
            "output": out,
        }
    if warm > 0.5:
        number = 1
        repeats = max(1, min(repeats, int(budget_s / warm)))
    else:
        t0 = time.perf_counter()
        block(call())
        one = time.perf_counter() - t0
        number = max(1, min(10_000, math.ceil(mode.min_repeat_s / max(one, 1e-7))))
    ts, cs = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        c0 = time.process_time()
        for _ in range(number):
            out = call()
        block(out)
        ts.append((time.perf_counter() - t0) / number)
        cs.append((time.process_time() - c0) / number)
    ts = np.asarray(ts)
    return {
        "median_s": float(np.median(ts)),
        # CPU time of this process (all its threads) per call: less sensitive than the wall time to
        # other processes on a shared machine
        "cpu_median_s": float(np.median(cs)),
        "min_s": float(ts.min()),
        "max_s": float(ts.max()),
        "iqr_s": float(np.percentile(ts, 75) - np.percentile(ts, 25)),
        "warmup_s": float(warm),
        "repeats": int(repeats),
        "number": int(number),
        "output": out,
    }


def time_interleaved(calls: dict, mode: Mode, reps: int, budget_s: float) -> dict[str, Any]:
    """Median times of compiled programs `calls[key] = (compiled, args)`, measured in interleaved
    rounds: each round times every program once (`number` calls in a row, enough to last
    `mode.min_repeat_s`), so that a change of the machine's load during the measurement weighs on
    all of them alike. At most `reps` rounds, fewer where they would exceed `budget_s`.

    Returns `{"programs": {key: {"warmup_s", "number", "median_s", "min_s", "max_s", "iqr_s",
    "cpu_median_s", "repeats", "output"}}, "rounds", "loadavg_start", "loadavg_end"}`: CPU time is
    the process's (all threads) per call, the output the last call's."""
    out = {}
    for k, (c, args) in calls.items():
        t0 = time.perf_counter()
        res = block(c(*args))  # warm-up
        warm = time.perf_counter() - t0
        number = max(1, int(mode.min_repeat_s / max(warm, 1e-6)))
        out[k] = {"warmup_s": warm, "number": number, "output": res, "ts": [], "cs": []}
    per_round = sum(o["warmup_s"] * o["number"] for o in out.values())
    rounds = max(1, min(reps, int(budget_s / max(per_round, 1e-9))))
    load_start = os.getloadavg()
    for _ in range(rounds):
        for k, (c, args) in calls.items():
            o = out[k]
            t0, c0 = time.perf_counter(), time.process_time()
            for _ in range(o["number"]):
                res = c(*args)
            o["output"] = block(res)
            o["ts"].append((time.perf_counter() - t0) / o["number"])
            o["cs"].append((time.process_time() - c0) / o["number"])
    load_end = os.getloadavg()
    for o in out.values():
        ts, cs = np.asarray(o.pop("ts")), np.asarray(o.pop("cs"))
        q1, q3 = np.percentile(ts, [25, 75])
        o.update(
            median_s=float(np.median(ts)),
            min_s=float(ts.min()),
            max_s=float(ts.max()),
            iqr_s=float(q3 - q1),
            cpu_median_s=float(np.median(cs)),
            repeats=len(ts),
        )
    return {
        "programs": out,
        "rounds": rounds,
        "loadavg_start": list(load_start),
        "loadavg_end": list(load_end),
    }


def entry_ops(hlo: str) -> dict:
    """The top-level operations of a compiled program's entry computation (each top-level fusion or
    `dot` writes an intermediate array to memory)."""
    import collections
    import re

    entry = hlo[hlo.index("ENTRY") :] if "ENTRY" in hlo else hlo
    ops = collections.Counter(re.findall(r"= \S+ (\w[\w-]*)\(", entry))
    for k in ("parameter", "constant", "tuple", "get-tuple-element", "bitcast"):
        ops.pop(k, None)
    return dict(ops)


def program_stats(compiled) -> dict:
    """XLA's cost analysis (flops, bytes accessed) and the entry computation's top-level operations."""
    out: dict = {}
    try:
        ca = compiled.cost_analysis()
        if isinstance(ca, (list, tuple)):
            ca = ca[0]
        out["flops"] = float(ca.get("flops", float("nan")))
        out["bytes_accessed"] = float(ca.get("bytes accessed", float("nan")))
    except Exception:
        pass
    try:
        out["entry_ops"] = entry_ops(compiled.as_text())
    except Exception:
        pass
    return out


def bench_jit(
    fn: Callable, args: tuple, mode: Mode, repeats: int | None = None, stats: bool = False
) -> tuple[dict, Any]:
    """Compile `fn` for `args` (timed), then time the compiled call. Returns `(timing, output)`;
    `stats=True` adds the program's `program_stats`."""
    compiled, c = compile_fn(fn, *args)
    t = time_call(lambda: compiled(*args), mode, repeats)
    out = t.pop("output")
    t["compile_s"] = c
    if stats:
        t["program"] = program_stats(compiled)
    return t, out


def time_python(
    call: Callable[[], Any], mode: Mode, repeats: int | None = None
) -> dict[str, float]:
    """Time a plain Python/numpy call (no compile)."""
    t = time_call(call, mode, repeats)
    t.pop("output")
    return t


# --------------------------------------------------------------------------------------------------
# Data


def turning_contacts(n: int, seed: int = 0, dtype=np.float64):
    """`n` random 3-D contacts whose slip direction turns: `C` SPD (random rotation, eigenvalues in
    [0.2, 3], as `tests/helpers.random_spd`), an approach velocity with a tangential part
    (`random_approach`), `mu` in [0.2, 1], Newton's `e` in [0.2, 0.9]. Vectorised, and row-stable:
    the first k rows are the same whatever `n` (blocks of 1024 rows, each from its own seed), so
    benchmarks of different sizes share rows (and the reference solutions of the first rows)."""
    out = [[], [], [], []]
    for b in range(-(-n // 1024)):
        rng = np.random.default_rng([seed, b])
        m = 1024
        A = rng.normal(size=(m, 3, 3))
        Q, R = np.linalg.qr(A)
        Q = Q * np.sign(np.diagonal(R, axis1=1, axis2=2))[:, None, :]
        eig = rng.uniform(0.2, 3.0, size=(m, 3))
        C = np.einsum("nij,nj,nkj->nik", Q, eig, Q)
        C = 0.5 * (C + np.swapaxes(C, 1, 2))
        v = rng.normal(size=(m, 3))
        v[:, 2] = -np.abs(v[:, 2]) - 0.1
        mu = rng.uniform(0.2, 1.0, size=m)
        e = rng.uniform(0.2, 0.9, size=m)
        for lst, x in zip(out, (C, v, mu, e)):
            lst.append(x)
    return tuple(np.concatenate(x)[:n].astype(dtype) for x in out)


def planar_contacts(n: int, seed: int = 0, dtype=np.float64):
    """`n` random planar contacts `(C 2x2 ordered (t, n), v, mu, e)`: every regime (slip throughout,
    stick, reversal) occurs."""
    rng = np.random.default_rng(seed)
    K = rng.uniform(1.0, 3.5, n)
    cnn = rng.uniform(0.5, 2.0, n)
    c = rng.uniform(-0.6, 0.6, n) * np.sqrt(K * cnn)
    C = np.empty((n, 2, 2))
    C[:, 0, 0] = K
    C[:, 1, 1] = cnn
    C[:, 0, 1] = C[:, 1, 0] = c
    v = np.stack([rng.normal(size=n), -rng.uniform(0.1, 2.0, n)], axis=1)
    mu = rng.uniform(0.05, 1.0, n)
    e = rng.uniform(0.1, 0.9, n)
    return tuple(np.asarray(x, dtype) for x in (C, v, mu, e))


def sphere_inputs(n: int, seed: int = 0, dtype=np.float64):
    """`n` sphere-on-plane impacts `(angle_deg, speed, mu, e, spin)` (planar spin about +y)."""
    rng = np.random.default_rng(seed)
    angle = rng.uniform(0.0, 85.0, n)
    speed = rng.uniform(1.0, 10.0, n)
    mu = rng.uniform(0.05, 0.8, n)
    e = rng.uniform(0.2, 0.95, n)
    spin = rng.uniform(-200.0, 200.0, n)
    return tuple(np.asarray(x, dtype) for x in (angle, speed, mu, e, spin))


SPHERE = dict(radius=0.02, mass=0.0027)  # a table-tennis ball


def _with_alarm(seconds, fn, *a, **k):
    """`fn(*a, **k)`, or None if it takes more than `seconds` (SIGALRM: Unix, main thread)."""
    import signal

    if not hasattr(signal, "SIGALRM"):
        return fn(*a, **k)

    class _Late(Exception):
        pass

    def handler(sig, frame):
        raise _Late

    old = signal.signal(signal.SIGALRM, handler)
    # re-armed every 50 ms: an alarm that lands in a callback which swallows exceptions (JAX's GC
    # callback prints "Exception ignored" and goes on) is followed by another one
    signal.setitimer(signal.ITIMER_REAL, seconds, 0.05)
    try:
        return fn(*a, **k)
    except _Late:
        return None
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


REFERENCE_TIME_LIMIT_S = 3.0


def reference_row(C, v, mu, e, i, *, rtol, stick_tol, limit_s=REFERENCE_TIME_LIMIT_S):
    """Row `i`'s reference impulse under Newton's rule (`tests/helpers.reference_solve`), or `None`
    when it does not finish within `limit_s` seconds."""
    return _with_alarm(
        limit_s,
        reference_module().reference_solve,
        C[i],
        v[i],
        mu[i],
        "newton",
        e[i],
        rtol=rtol,
        stick_tol=stick_tol,
    )


def reference_rows(C, v, mu, e, n: int, shared: dict, n_check: int = 4) -> dict:
    """The high-accuracy reference (`tests/helpers.reference_solve`, scipy DOP853 at rtol 1e-13, stick
    threshold 1e-12) of the first `n` rows of `turning_contacts(..., seed=0)` for which it finishes
    within `REFERENCE_TIME_LIMIT_S` (rows close to the stick boundary make its integration in
    `p = I_n` stiff: those are skipped and counted), computed once per run (`shared`), with a
    convergence check against rtol 1e-12 / threshold 1e-11.

    Returns `rows` (the row indices used), `impulse` (their reference impulses) and statistics."""
    have = shared.get("reference")
    if have is not None and len(have["rows"]) >= n and have["rows"][n - 1] < len(C):
        rows = have["rows"][:n]
        if np.array_equal(have["C"][: len(rows)], C[rows]):
            return {k: (v_[:n] if k in ("impulse", "C", "rows") else v_) for k, v_ in have.items()}

    def reference(i, rtol, stick_tol):
        return reference_row(C, v, mu, e, i, rtol=rtol, stick_tol=stick_tol)

    rows, ref, ref2, skipped, times = [], [], [], [], []
    for i in range(len(C)):
        if len(rows) == n:
            break
        t0 = time.perf_counter()
        r = reference(i, 1e-13, 1e-12)
        dt = time.perf_counter() - t0
        r2 = None
        if r is not None and len(rows) >= n_check:
            r2 = r  # the convergence check runs on the first n_check rows only
        elif r is not None:
            r2 = reference(i, 1e-12, 1e-11)
        if r is None or r2 is None:
            skipped.append(i)
            continue
        rows.append(i)
        ref.append(r.impulse)
        ref2.append(r2.impulse)
        times.append(dt)
    ref, ref2 = np.array(ref), np.array(ref2)
    m = min(n_check, len(rows))
    conv = np.linalg.norm(ref2[:m] - ref[:m], axis=1) / np.linalg.norm(ref[:m], axis=1)
    out = {
        "rows": np.array(rows),
        "impulse": ref,
        "C": np.asarray(C[rows]),
        "conv": conv,
        "skipped_rows": skipped,
        "time_limit_s": REFERENCE_TIME_LIMIT_S,
        "s_per_impact": float(np.mean(times)),
        "convergence_rows": m,
        "convergence_max_rel_diff": float(conv.max()),
        "convergence_median_rel_diff": float(np.median(conv)),
    }
    shared["reference"] = out
    return out


# --------------------------------------------------------------------------------------------------
# The reference


def reference_module():
    """`tests/helpers.py`: the independent scipy DOP853 reference solver."""
    tests = str(REPO / "tests")
    if tests not in sys.path:
        sys.path.insert(0, tests)
    import helpers  # noqa: PLC0415

    return helpers


# --------------------------------------------------------------------------------------------------
# JSON


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        x = float(x)
        return x if math.isfinite(x) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.bool_,)):
        return bool(x)
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    return x


def save_json(path: Path, obj: dict):
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as f:
        json.dump(_jsonable(obj), f, indent=1)
        f.write("\n")


def load_json(path: Path) -> dict | None:
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, json.JSONDecodeError):
        return None


def log(msg: str):
    print(f"[bench {time.strftime('%H:%M:%S')}] {msg}", flush=True)


# --------------------------------------------------------------------------------------------------
# The library's functions as timed here, and a cache of compiled executables shared by the
# benchmarks of one run (a diffrax solve takes 10-20 s to trace and compile: the same signature is
# compiled once and serves the work-precision, throughput, batch-tail and baseline measurements).

_COMPILED: dict = {}


def compiled_cached(key, fn: Callable, args: tuple):
    """`(compiled, compile_s, was_cached)` for `fn` at `args`'s shapes, keyed by `key` (which must
    name everything static: solver, rule, options, shapes, dtype)."""
    if key in _COMPILED:
        c, t = _COMPILED[key]
        return c, t, True
    c, t = compile_fn(fn, *args)
    _COMPILED[key] = (c, t)
    return c, t, False


def precompile(items: list[tuple[Any, Callable, tuple]], workers: int = 2) -> None:
    """Fill `compiled_cached`'s cache for several `(key, fn, args)` at once (`compile_many`)."""
    _COMPILED.update(compile_many([it for it in items if it[0] not in _COMPILED], workers))


SOLVERS = ("Tsit5", "Dopri5", "Dopri8")


def make_solver(name: str):
    import diffrax as dfx

    return getattr(dfx, name)()


def _extra_solve_kw() -> dict:
    """`stiff_solver=None` where `solve` has it: the benchmark contacts have cond(C) <= 15, so the
    implicit branch for cond(C) > 1e5 never runs on them, but under `jit` with traced `C` `solve`
    builds it anyway (twice the program to trace and compile)."""
    import inspect

    from jaximpact import solve

    return {"stiff_solver": None} if "stiff_solver" in inspect.signature(solve).parameters else {}


EXTRA_SOLVE_KW: dict = {}


def init_solve_kw():
    EXTRA_SOLVE_KW.clear()
    EXTRA_SOLVE_KW.update(_extra_solve_kw())
    return dict(EXTRA_SOLVE_KW)


def ode_fn(
    solver: str, *, traced: bool, rtol: float | None = None, max_steps: int = 4096, **solve_kw
):
    """`f(C, v, mu, e[, rtol, atol]) -> (impulse, num_steps, status)`: one 3-D impact with Newton's
    rule through `jaximpact.solve(..., throw=False)`; `traced=True` takes the tolerances as
    arguments (one compilation for all of them), else `rtol` is fixed (atol = rtol / 100)."""
    from jaximpact import Newton, solve

    s = make_solver(solver)
    solve_kw = {**EXTRA_SOLVE_KW, **solve_kw}
    if traced:

        def f(C, v, mu, e, rtol, atol):
            # `solve` takes the tolerances as data: one compiled program serves every rtol
            sol = solve(
                C,
                v,
                mu=mu,
                rule=Newton(e),
                rtol=rtol,
                atol=atol,
                solver=s,
                max_steps=max_steps,
                throw=False,
                **solve_kw,
            )
            return sol.impulse, sol.num_steps, sol.status_code

    else:

        def f(C, v, mu, e):
            sol = solve(
                C,
                v,
                mu=mu,
                rule=Newton(e),
                rtol=rtol,
                atol=rtol * 1e-2,
                solver=s,
                max_steps=max_steps,
                throw=False,
                **solve_kw,
            )
            return sol.impulse, sol.num_steps, sol.status_code

    return f
