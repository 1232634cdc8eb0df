"""Benchmark of `jaximpact.sweep`: a 1e7-row sphere sweep (closed-form path, Ivanov's rule, float64)
under a 2 GB memory budget; throughput and peak memory.

Each measurement runs in a fresh subprocess, which reports its own peak resident set size
(`VmHWM` from `/proc/self/status`, read just before it exits; it counts XLA's allocations, unlike
`tracemalloc`). Not `ru_maxrss` from `os.wait4`: on Linux a child's `ru_maxrss` keeps the high-water
mark of the forked parent from before `exec`, so a child of a large benchmark process reports the
parent's size. Two ways to hold the result:

- `memory`: the observables (and the status) kept in memory as numpy columns;
- `stream`: every column (43) streamed chunk by chunk to a Parquet file, nothing kept.

A third subprocess does a 1-row sweep to measure the baseline (Python, JAX, the compiled program).

    python benchmarks/bench_sweep.py            # 1e7 rows, both ways
    python benchmarks/bench_sweep.py --quick    # 1e7 rows in memory, 2e5 streamed (the Parquet
                                                # writer, not the solver, dominates streaming)

`run(quick)` returns the numbers as a dict (used by `benchmarks/run.py`).
"""

import json
import os
import subprocess
import sys
import tempfile
import time

BUDGET = 2_000_000_000


def _grid(n_rows: int) -> dict:
    import numpy as np

    if n_rows >= 10**7:
        n_angle, n_mu, n_coef = 1000, 100, n_rows // 100_000
    elif n_rows >= 10**5:
        n_angle, n_mu, n_coef = 100, 10, n_rows // 1000
    else:
        n_angle, n_mu, n_coef = max(n_rows, 1), 1, 1
    return {
        "angle_deg": np.linspace(0.0, 89.9, n_angle),
        "mu": np.linspace(0.0, 0.5, n_mu),
        "coef": np.linspace(0.05, 1.0, n_coef),
    }


def _child(n_rows: int, mode: str, budget: int) -> dict:
    t0 = time.perf_counter()
    import jax

    jax.config.update("jax_enable_x64", True)
    from jaximpact._sweep import sweep

    t_import = time.perf_counter() - t0
    grid = _grid(n_rows)
    kwargs = dict(grid=grid, rules="ivanov", memory_budget_bytes=budget, progress=False)
    path = None
    if mode == "stream":
        fd, path = tempfile.mkstemp(suffix=".parquet")
        os.close(fd)
        kwargs.update(out=path, columns="all")
    else:
        kwargs.update(columns="observables")
    t1 = time.perf_counter()
    res = sweep("sphere", **kwargs)
    wall = time.perf_counter() - t1
    out = {
        "rows": len(res),
        "mode": mode,
        "columns": len(res.columns) if mode == "memory" else None,
        "import_s": t_import,
        "sweep_wall_s": wall,
        "compile_s": res.info["compile_s"],
        "run_s": res.info["run_s"],
        "rows_per_s": res.info["rows_per_s"],
        "chunk_size": res.info["chunk_size"],
        "n_chunks": res.info["n_chunks"],
        "n_devices": res.info["n_devices"],
        "kept_bytes": res.info["kept_bytes"],
        "measured_chunk_bytes": res.info["measured_chunk_bytes"],
        "status": res.status_counts() if mode == "memory" else None,
    }
    out["peak_rss_bytes"] = _peak_rss_self()
    if path is not None:
        import pyarrow.parquet as pq

        meta = pq.ParquetFile(path).metadata
        out["file_rows"] = meta.num_rows
        out["columns"] = meta.num_columns
        out["file_bytes"] = os.path.getsize(path)
        os.remove(path)
    return out


def _peak_rss_self() -> int:
    """This process's peak resident set size in bytes (`VmHWM`; `ru_maxrss` where /proc is absent)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    import resource

    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


def _measure(n_rows: int, mode: str, budget: int = BUDGET, timeout: float = 1800) -> dict:
    """One measurement in a fresh process, which reports its own peak RSS."""
    with tempfile.TemporaryFile(mode="w+") as fout, tempfile.TemporaryFile(mode="w+") as ferr:
        cmd = [sys.executable, os.path.abspath(__file__), "--child", str(n_rows), mode, str(budget)]
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=fout, stderr=ferr)
        deadline = t0 + timeout
        while True:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            if time.perf_counter() > deadline:
                proc.kill()
                pid, status, usage = os.wait4(proc.pid, 0)
                raise TimeoutError(f"bench_sweep child ({n_rows} rows, {mode}) timed out")
            time.sleep(0.05)
        proc.returncode = os.waitstatus_to_exitcode(status)
        wall = time.perf_counter() - t0
        fout.seek(0)
        ferr.seek(0)
        text, err = fout.read(), ferr.read()
    if proc.returncode != 0:
        raise RuntimeError(f"bench_sweep child failed ({proc.returncode}):\n{err[-3000:]}")
    result = json.loads(text.strip().splitlines()[-1])
    result["process_wall_s"] = wall
    # for comparison only (inflated by the parent's size, see the module docstring)
    result["wait4_ru_maxrss_bytes"] = int(usage.ru_maxrss) * 1024
    return result


def run(quick: bool = False) -> dict:
    """Measure; returns a dict with the baseline and the `memory` and `stream` runs."""
    n_rows = 10**7
    n_stream = 2 * 10**5 if quick else 10**7
    baseline = _measure(1, "memory")
    runs = {"memory": _measure(n_rows, "memory"), "stream": _measure(n_stream, "stream")}
    for r in runs.values():
        r["peak_rss_over_baseline_bytes"] = r["peak_rss_bytes"] - baseline["peak_rss_bytes"]
        r["within_budget"] = r["peak_rss_bytes"] <= BUDGET
    return {
        "name": "sweep",
        "description": (
            f"sphere sweep, {n_rows:.0e} rows in memory and {n_stream:.0e} streamed to Parquet "
            "(angle x mu x coef grid), Ivanov's rule, float64, closed-form path, memory budget 2e9 "
            "bytes; one process, default device(s)"
        ),
        "rows": n_rows,
        "memory_budget_bytes": BUDGET,
        "cpu_count": os.cpu_count(),
        "baseline_peak_rss_bytes": baseline["peak_rss_bytes"],
        "memory": runs["memory"],
        "stream": runs["stream"],
    }


def _markdown(res: dict) -> str:
    rows = [
        "| result held | rows | columns | sweep wall (s) | compile (s) | run (s) | rows/s | peak RSS "
        "(GB) | chunk x chunks |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for mode, label in (("memory", "observables in memory"), ("stream", "all columns to Parquet")):
        r = res[mode]
        rows.append(
            f"| {label} | {r['rows']:.0e} | {r['columns']} | {r['sweep_wall_s']:.1f} | "
            f"{r['compile_s']:.1f} | {r['run_s']:.1f} | {r['rows_per_s']:.3g} | "
            f"{r['peak_rss_bytes'] / 1e9:.2f} | {r['chunk_size']} x {r['n_chunks']} |"
        )
    rows.append(
        f"\nBaseline (1-row sweep, same process set-up): peak RSS "
        f"{res['baseline_peak_rss_bytes'] / 1e9:.2f} GB; {res['cpu_count']} CPUs."
    )
    return "\n".join(rows)


if __name__ == "__main__":
    if len(sys.argv) >= 2 and sys.argv[1] == "--child":
        print(json.dumps(_child(int(sys.argv[2]), sys.argv[3], int(sys.argv[4]))))
        sys.exit(0)
    result = run(quick="--quick" in sys.argv)
    print(json.dumps(result, indent=2))
    print()
    print(_markdown(result))
