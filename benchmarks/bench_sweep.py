"""Benchmark of `jaximpact.sweep`: a 1e7-row sphere sweep (closed-form path, Ivanov's rule, float64)
under a 2 GB memory budget; throughput, the kernel's share and peak memory.

Each measurement runs in a fresh subprocess, which reports its own peak resident set size
(`VmHWM` from `/proc/self/status`, read just after the sweep; it counts XLA's allocations, unlike
`tracemalloc`). Not `ru_maxrss` from `os.wait4`: on Linux a child's `ru_maxrss` keeps the high-water
mark of the forked parent from before `exec`, so a child of a large benchmark process reports the
parent's size. The runs:

- `memory`: the observables (and the status) kept in memory as numpy columns (the target: at least
  10 M rows/s end to end, compile excluded, within the 2 GB budget). In the same process, after
  the sweep: the kernel alone, i.e. the sweep's compiled chunk program called for every chunk with
  its inputs already on the device and nothing fetched (dispatch pipelined, as the sweep does);
  the driver's overhead per row is the difference of the two times over the rows.
- `driver`: the same sweep with a trivially cheap row function (a test hook replaces the sphere's
  row by a few multiplies producing the same columns), so that the time is the driver's own
  (inputs, dispatch, fetch, copies into the result, status counts) plus a near-free kernel.
- `stream`: every column (43) streamed chunk by chunk to a Parquet file, nothing kept.

A fourth subprocess does a 1-row sweep to measure the baseline (Python, JAX, the compiled program).
Every run records its CPU time (`time.process_time`) and the load average before and after.

    python benchmarks/bench_sweep.py            # 1e7 rows, all runs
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


def _trivial_row(self, g, *, rule_cls, static, options):
    """A near-free stand-in for the sphere's row (the `driver` run): the same output columns and
    dtypes, each a multiply-add of an input, no matrix product (the sweep's fused program)."""
    import jax.numpy as jnp

    a, mu = g["angle_deg"], g["mu"]
    out = {}
    for i, name in enumerate(
        (
            "normal_cor",
            "tangential_cor",
            "loss_coefficient",
            "rebound_spin_rad_s",
            "rebound_angle_deg",
        )
    ):
        out[name] = a * (1.0 + i) + mu
    out["energy_gain"] = a > 1e300
    out["regime"] = (a > 45).astype(jnp.int8)
    out["status"] = (g["coef"] > 2).astype(jnp.int8)
    return out


def _kernel_only(kwargs: dict, res, repeats: int = 3) -> dict:
    """The sweep's compiled chunk program (taken from its cache: the one the sweep ran) called
    for every chunk, inputs on the device, nothing fetched; the best of `repeats`."""
    import jax
    import numpy as np

    import jaximpact._sweep as sw

    rules = sw._rule_names(kwargs["rules"])
    plan = sw._build_plan("sphere", kwargs["grid"], None, rules, None, None, {})
    plan.outputs = tuple(res.outputs)
    placement = sw._Placement(None)
    x_abs = {k: jax.ShapeDtypeStruct((8,) + s, d) for k, (s, d) in plan.x_spec.items()}
    tiled = any(sw._has_dot(plan.row(r), x_abs) for r in rules)
    chunk = res.info["chunk_size"]
    feed = plan.feed("cf", max(sw._MAX_CHUNK_ROWS, placement.n * sw._TILE_CF), False, tiled)
    index_dtype = plan.index_dtype(chunk)
    c = plan.constants(feed, index_dtype)
    kern = sw._Kernel(
        plan.row(rules[0]),
        plan.kernel_key(rules[0], "cf"),
        placement,
        chunk,
        sw._TILE_CF,
        feed,
        tiled,
    ).compile(index_dtype, *plan.specs(feed, c))
    c_dev = placement.put_replicated(c)
    n_chunks = res.info["n_chunks"]
    starts = [
        placement.put_replicated({"s": np.asarray(i * chunk, index_dtype)})["s"]
        for i in range(n_chunks)
    ]
    # one chunk's inputs for every call (the same work; n_chunks of them would cost memory)
    x = plan.inputs.take(0, chunk, feed.batched) if feed.batched else {}
    x_dev = placement.put_batch(x) if x else {}
    jax.block_until_ready(kern(starts[0], x_dev, c_dev))
    program = {}
    try:
        from bench_throughput import row_loops

        compiled = kern._compiled
        assert compiled is not None
        # the chunk program's loops over its rows (the sphere's row kernel packs the kept columns
        # into one: issue 12)
        program = row_loops(compiled.as_text(), sw._TILE_CF)  # rows are (devices, tiles, tile)
    except Exception as e:  # the HLO text is informative only
        program = {"error": repr(e)}
    best = None
    for _ in range(repeats):
        load = os.getloadavg()[0]
        t0, c0 = time.perf_counter(), time.process_time()
        pending = []
        for s in starts:
            pending.append(kern(s, x_dev, c_dev))
            if len(pending) > 2:  # two in flight, as in the sweep
                jax.block_until_ready(pending.pop(0))
        jax.block_until_ready(pending)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        if best is None or wall < best["wall_s"]:
            best = {"wall_s": wall, "cpu_s": cpu, "load_1min": load}
    assert best is not None
    best["rows"] = n_chunks * chunk
    best["hlo"] = program
    best["rows_per_s"] = best["rows"] / best["wall_s"]
    best["cached"] = kern.compile_s == 0.0
    return best


def _first_touch(res) -> dict:
    """The floor of keeping the result: the time to write as many bytes as the kept columns into
    freshly allocated memory, allocated as the sweep allocates its columns (`_driver._column`),
    then a copy from a warm chunk-sized buffer, as the sweep copies each chunk: first-touch page
    faults plus the copy, in this process."""
    import numpy as np

    from jaximpact._sweep._driver import _column

    nbytes = sum(res._data[k].nbytes for k in res.outputs)
    src = np.ones(2**19)
    t0, c0 = time.perf_counter(), time.process_time()
    dst = _column((nbytes // 8,), np.float64)
    for i in range(0, dst.size, src.size):
        dst[i : i + src.size] = src[: dst.size - i]
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    del dst
    return {
        "bytes": nbytes,
        "wall_s": wall,
        "cpu_s": cpu,
        "ns_per_row": wall / len(res) * 1e9,
        "bytes_per_row": nbytes / len(res),
    }


def _child(n_rows: int, mode: str, budget: int) -> dict:
    t0 = time.perf_counter()
    import jax

    jax.config.update("jax_enable_x64", True)
    import jaximpact._sweep as sw
    from jaximpact._sweep import sweep

    if mode == "driver":
        sw.SweepSphere.kernel_row = _trivial_row  # the hook: the driver with a near-free kernel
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
    load0 = os.getloadavg()[0]
    t1, c1 = time.perf_counter(), time.process_time()
    res = sweep("sphere", **kwargs)
    wall, cpu = time.perf_counter() - t1, time.process_time() - c1
    peak = _peak_rss_self()
    out = {
        "rows": len(res),
        "mode": mode,
        "columns": len(res.columns) if mode != "stream" else None,
        "import_s": t_import,
        "sweep_wall_s": wall,
        "sweep_cpu_s": cpu,
        "load_1min_before": load0,
        "load_1min_after": os.getloadavg()[0],
        "compile_s": res.info["compile_s"],
        "run_s": res.info["run_s"],
        "rows_per_s": res.info["rows_per_s"],
        "chunk_size": res.info["chunk_size"],
        "n_chunks": res.info["n_chunks"],
        "n_devices": res.info["n_devices"],
        "program": res.info["program"],
        "grid_on_device": res.info["grid_on_device"],
        "kept_bytes": res.info["kept_bytes"],
        "measured_chunk_bytes": res.info["measured_chunk_bytes"],
        "status": res.status_counts() if mode != "stream" else None,
        "peak_rss_bytes": peak,
    }
    if mode != "stream" and n_rows > 1:
        k = _kernel_only(kwargs, res)
        out["kernel"] = k
        out["driver_ns_per_row"] = (
            (res.info["run_s"] - k["wall_s"] * len(res) / k["rows"]) / len(res) * 1e9
        )
        out["first_touch"] = _first_touch(res)
        # a second sweep in the same process (its memory already faulted in once)
        t2 = time.perf_counter()
        again = sweep("sphere", **kwargs)
        out["repeat"] = {
            "run_s": again.info["run_s"],
            "rows_per_s": again.info["rows_per_s"],
            "wall_s": time.perf_counter() - t2,
            "load_1min": os.getloadavg()[0],
        }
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


TARGET_ROWS_PER_S = 10e6


def run(quick: bool = False) -> dict:
    """Measure; returns a dict with the baseline and the `memory`, `driver` and `stream` runs."""
    n_rows = 10**7
    n_stream = 2 * 10**5 if quick else 10**7
    baseline = _measure(1, "memory")
    runs = {
        "memory": _measure(n_rows, "memory"),
        "driver": _measure(n_rows, "driver"),
        "stream": _measure(n_stream, "stream"),
    }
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
        "target_rows_per_s": TARGET_ROWS_PER_S,
        "cpu_count": os.cpu_count(),
        "baseline_peak_rss_bytes": baseline["peak_rss_bytes"],
        **runs,
    }


def _markdown(res: dict) -> str:
    rows = [
        "| run | rows | sweep wall (s) | compile (s) | run (s) | rows/s | kernel alone rows/s | "
        "driver ns/row | peak RSS (GB) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for mode in ("memory", "driver", "stream"):
        r = res[mode]
        k = r.get("kernel") or {}
        rows.append(
            f"| {mode} | {r['rows']:.0e} | {r['sweep_wall_s']:.1f} | {r['compile_s']:.1f} | "
            f"{r['run_s']:.2f} | {r['rows_per_s']:.3g} | {k.get('rows_per_s', float('nan')):.3g} | "
            f"{r.get('driver_ns_per_row', float('nan')):.1f} | {r['peak_rss_bytes'] / 1e9:.2f} |"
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
