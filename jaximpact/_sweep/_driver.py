"""`jaximpact.sweep`: one scene evaluated over a grid or a table of inputs, in memory-bounded chunks,
sharded over devices, with a status per row.

How a sweep runs:

- The inputs are enumerated lazily (a Cartesian `grid` in C order, last axis fastest, or the rows of a
  `table`), once per rule; rows are ordered rule-major.
- Rows go through `jax.jit` of the vmapped solve in chunks whose size comes from
  `memory_budget_bytes`. Every chunk has the same shape (the last one is padded and the padding
  dropped), so one compiled program serves the whole sweep. Each device's rows are whole tiles of
  1024 rows: an elementwise row function (no matrix product) runs as one `vmap` over them, which XLA
  fuses into loops whose inner dimension is a tile; a row function with matrix products runs tile
  after tile (`lax.map` over tiles of `vmap`), so that XLA's batched products always have one shape.
  Either way the chunk size never changes a result.
- Chunk `i + 1` is dispatched before chunk `i` is fetched and copied into the preallocated result
  columns, so the devices compute while the host copies. A grid's columns are made on the host from
  periodic patterns (slices, no per-row arithmetic) on a CPU, and computed on the devices from the
  row index elsewhere (one scalar sent per chunk); the statuses are counted per chunk on the host.
- Each chunk is placed with `NamedSharding(mesh, PartitionSpec("batch"))` on a one-axis mesh of the
  chosen devices, so the batch is split over them and the output stays sharded. In a multi-process
  run (`jax.distributed.initialize`) every process makes the same `sweep` call; each feeds only the
  rows of its own devices (`jax.make_array_from_process_local_data`; nothing for a grid computed on
  the devices) and receives the gathered result.
- `solve(..., throw=False)` inside `vmap`: a bad row (NaN input, negative `mu`, coefficient out of
  range, an angle or speed outside the scene's domain, a failed integration) gets its status and NaN
  values; the other rows are untouched. Outcomes that are not a success (`overflow`,
  `still_approaching`) are statuses too (regime `failed`).
- Before anything is computed the output path is checked (`out=`: format, dependency, directory)
  and the sizes are estimated (the output file against the free disk, the kept result against the
  available memory): a sweep the machine cannot hold is refused unless `force=True`.
- Only what is needed is simulated: the sphere (tangentially isotropic `C`), every planar scene and
  every frictionless one are closed form and never trace the ODE path. For a 3-D scene with friction
  the closed-form kernel also reports which rows' slip direction can turn; only those rows are
  gathered into smaller chunks that go through diffrax.

Reproducibility: every device evaluates its rows in the same fixed tiles, so neither the chunk size
nor the number of devices or processes changes any bit of a closed-form row (tested: 1 vs 4
devices, 1 vs 2 processes, several chunk sizes, for the built-in rows and an elementwise one). Rows integrated by diffrax agree to the
integration tolerance only (XLA rounds a row slightly differently by its position in a batch, and
the adaptive step control amplifies it to about 1e-11 relative in float64).

Several machines. Start the same script on every host (by hand, `mpirun`, SLURM `srun`, ...), call
`jax.distributed.initialize(coordinator_address="HOST0:PORT", num_processes=P, process_id=i)`
before anything else touches JAX, then make the same `sweep(...)` call everywhere. The mesh spans
every process's devices; each process computes the inputs of each chunk but feeds only the rows of
its own devices (`jax.make_array_from_process_local_data`); every process receives the gathered
result, and with `out=` only process 0 writes the file. No scheduler of ours is involved:

    import jax
    jax.distributed.initialize(coordinator_address="10.0.0.1:12345", num_processes=2,
                               process_id=int(os.environ["RANK"]))
    from jaximpact import sweep
    res = sweep("sphere", grid={"angle_deg": ..., "mu": ...}, coef=0.8, out="sweep.parquet")
"""

import dataclasses
import mmap
import os
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import numpy as np

from .._optional import progress_bar
from .._options import SolveOptions, options_from
from .._restitution import AbstractRule
from .._solution import STATUS_NAMES
from ._kernel import _has_dot, _Kernel, _Placement
from ._plan import (
    _MAX_CHUNK_ROWS,
    _TILE_CF,
    _TILE_ODE,
    _build_plan,
    _check_size,
    _chunking,
    _default_budget,
    _Plan,
)
from ._result import SweepResult, _select_columns
from ._rows import CATEGORIES
from ._scenes import AbstractSweepScene
from ._tables import _FileSink, check_out
from ._values import _input_columns


def _want_progress(progress, n_chunks):
    if progress is None and n_chunks <= 1:
        return None
    return progress_bar(progress)


@dataclasses.dataclass
class _Programs:
    """The compiled programs of a sweep and how they are fed: the closed-form program of each rule
    (`kernels`), `compiled(rule, mode, rows)` for the ODE path's (compiled on first use), the chunk
    sizes, the replicated arguments of each mode (`consts`) and the row index's type."""

    placement: _Placement
    kernels: dict
    compiled: Callable
    chunk: int
    ode_chunk: int
    consts: dict
    index_dtype: Any


def sweep(
    scene: "str | Callable | AbstractSweepScene" = "sphere",
    *,
    grid: Mapping | None = None,
    table: Any = None,
    rules: str | type[AbstractRule] | Sequence[str | type[AbstractRule]] | None = None,
    columns: str | Sequence[str] = "all",
    out: str | os.PathLike | None = None,
    keep: str | Sequence[str] | None = None,
    memory_budget_bytes: int | None = None,
    chunk_size: int | None = None,
    devices: int | Sequence | None = None,
    progress: bool | None = None,
    dtype=None,
    options: SolveOptions | None = None,
    compliance: Any = None,
    solve_options: Mapping | None = None,
    force: bool = False,
    **scene_params,
) -> SweepResult:
    """Evaluate a scene over a grid or a table of inputs, for one or several rules.

    **Arguments:**

    - `scene`: `"sphere"` (a sphere on a fixed plane: [`jaximpact.SweepSphere`][], the rows of
        [`jaximpact.sphere_rebound`][]), `"rod"` (the end of a rod on a plane,
        [`jaximpact.SweepRod`][]), `"generic"` (`C` and `v_minus` given directly, per row or as
        constants: [`jaximpact.SweepGeneric`][]), a callable that maps a row's inputs (keyword
        arguments; all but `mu` and `coef`) to a [`jaximpact.Scene`][] or a pair `(C, v_minus)`
        ([`jaximpact.SweepCallable`][]; it must be traceable: it runs under `jax.vmap`), or a scene
        instance (e.g. `SweepSphere(particle=True)`, or of a new
        [`jaximpact.AbstractSweepScene`][]: the scene owns its inputs, their checks, its columns
        and its row).
    - `grid`: a mapping of input names to 1-D value lists: the Cartesian product is swept, C order
        (the last axis varies fastest).
    - `table`: a mapping of input names to equal-length arrays (or a pandas DataFrame): one row each.
        (Vector inputs such as `C`, `(N, 3, 3)`, carry their per-row shape.) Give `grid` or `table`;
        with neither, the constants make one row.
    - `rules`: a rule name or class, a sequence of them, or `"all"` (newton, poisson, stronge,
        ivanov); default `"ivanov"` (`"stronge"` with `compliance`). Each rule sweeps every input row; `coef` is that rule's coefficient (rows outside the rule's
        range get the status `coefficient_out_of_range`).
    - `columns`: the output columns to keep: `"all"` (default), `"observables"` (the sphere
        observables, or the coefficients and loss, with `regime`, `energy_gain`, `status`), or a
        list of names. Input columns, `rule` and `status` are always there.
    - `out`: a `.csv` or `.parquet` path to stream the table to, chunk by chunk (only process 0
        writes in a multi-process run). Then only the columns named in `keep` stay in memory
        (default none), so the result's size is not bounded by memory.
    - `keep`: with `out`, the columns also kept in memory (`"all"`, `"observables"` or a list).
    - `memory_budget_bytes`: the memory the sweep may use: the kept result plus the working memory
        of one chunk (inputs, outputs and XLA temporaries, on host and devices). The chunk size
        follows from it. Default: a quarter of the physical memory (at most 16 GiB). A kept result
        that alone exceeds the budget is a `ValueError` (stream it with `out=`, or keep fewer
        columns).
    - `chunk_size`: rows per chunk, overriding the budget (rounded up to whole tiles of 1024 rows
        per device). The chunk size does not change any result: each device evaluates its rows in
        tiles of a fixed size, so one tile program serves every chunk size.
    - `devices`: None (every device: all local ones, or every process's in a multi-process run),
        an int `N` (the first `N` local devices), or a list of devices.
    - `progress`: a progress bar over chunks (tqdm): None shows it for a multi-chunk sweep on a
        terminal unless `JAXIMPACT_NO_PROGRESS=1`, True always, False never.
    - `dtype`: the floating dtype (default JAX's default float: float64 under `jax_enable_x64`).
    - `options`: the [`jaximpact.SolveOptions`][] of every row's solve: a row's values are those
        of [`jaximpact.solve`][] (and [`jaximpact.sphere_rebound`][]) with the same options.
        `throw` is always False (a row's failure is its status).
    - `compliance`: `None` (the rigid contact) or a compliant contact law
        ([`jaximpact.HertzMindlin`][], [`jaximpact.LinearSpring`][]; by name:
        [`jaximpact.compliance_from_name`][]): every row is solved by `solve(...,
        compliance=...)` (for the sphere, [`jaximpact.sphere_rebound`][]`(..., compliance=...)`),
        with the tolerances, solver and step limits of `options`. A static choice per call (one
        law for every row; its parameters are constants). The rules must be `"stronge"` (the
        default then); every scene but a particle takes it. The output columns are then the
        compliant solution's (`impulse_*`, `v_plus_*`, `energy_change`, `p_compression`,
        `duration`, `stuck`, `start_stick`, `num_transitions`, `num_phases`, `num_steps`) with
        the sphere's observables, `loss_coefficient` (rod, a callable's `Scene`), `energy_gain`,
        `regime` (slip, stick, no_impact, failed) and `status`: a row's status is a
        [`jaximpact.Status`][] name, as in a rigid sweep (`max_phases_reached` when the contact
        had more stick/slip phases than `max_phases`).
    - `solve_options`: deprecated: the fields of `options` as a mapping (a `DeprecationWarning`).
    - `force`: start even when the size estimate says the machine cannot hold the result. Before
        anything is computed the sweep estimates the output file's size (rows times the bytes of
        a row in the chosen format and columns) against the free space of its disk, and the kept
        result against the available memory; above either it raises a `ValueError` stating the
        estimate and the fixes, unless `force=True`. The estimates are in `info`.
    - `scene_params`: constant inputs (the same for every row), e.g. `mu=0.12, radius=0.0025`, and
        static scene options (`particle=True` for the sphere). Each scene's inputs, their defaults
        and domains are in its class: [`jaximpact.SweepSphere`][] (`angle_deg`, `speed_m_s`,
        `spin_rad_s`, `spin_x_rad_s`, `spin_z_rad_s`, `mu`, `coef`, `radius`, `mass`, `inertia`),
        [`jaximpact.SweepRod`][] (`angle_deg`, `speed_m_s` or `v_n`, `v_t`; `phi`, `half_length`,
        `mass`, `inertia`, `omega`, `mu`, `coef`), [`jaximpact.SweepGeneric`][] (`C`, `v_minus`,
        `mu`, `coef`).

        A constant `mu` of 0 (or None) makes the sweep statically frictionless.

    **Returns:**

    A [`jaximpact.SweepResult`][]: per row the inputs, the rule, every field of the solution (vector
    fields by component: `impulse_t1`, ...; coefficients as `coef_newton`, ...), the sphere
    observables (sphere) or `loss_coefficient` (scenes with bodies), `regime`, `energy_gain` and
    `status`.
    """
    t_start = time.perf_counter()
    out_fmt = None if out is None else check_out(out)  # before any work
    options = _sweep_options(options, solve_options)
    plan = _build_plan(scene, grid, table, rules, options, dtype, scene_params, compliance)
    obs = plan.scene.observables
    cols = _select_columns(columns, plan.available, "columns", obs)
    plan.outputs = tuple(cols)
    if out is not None:
        kept = [] if keep is None else _select_columns(keep, cols, "keep", obs)
    elif keep is not None:
        raise ValueError("keep= is for a sweep streamed to a file (out=); use columns= instead")
    else:
        kept = cols
    budget = _default_budget() if memory_budget_bytes is None else int(memory_budget_bytes)
    if budget <= 0:
        raise ValueError(f"memory_budget_bytes must be positive, got {memory_budget_bytes}")
    placement = _Placement(devices)
    sink = None
    if out is not None:
        sink = _FileSink(out, {**CATEGORIES, "rule": plan.rules})
        if jax.process_index() != 0:
            sink = None  # only process 0 writes

    # The outputs' shapes, abstractly (no compilation).
    x_abs = {k: jax.ShapeDtypeStruct((8,) + s, d) for k, (s, d) in plan.x_spec.items()}
    out_spec = jax.eval_shape(jax.vmap(plan.row(plan.rules[0]), in_axes=(0, None)), x_abs, {})
    out_bytes_row = {
        k: int(np.dtype(v.dtype).itemsize * np.prod(v.shape[1:], dtype=np.int64))
        for k, v in out_spec.items()
    }
    ndev = placement.n
    unit = ndev * _TILE_CF
    # Every process compiles the same program, so `echo` depends on `out`, not on who writes.
    echo = out is not None or plan.partition
    bound = max(_MAX_CHUNK_ROWS, unit) if chunk_size is None else -(-int(chunk_size) // unit) * unit
    # One program form for every rule (their row functions differ in the rule only).
    tiled = any(_has_dot(plan.row(rn), x_abs) for rn in plan.rules)
    feed = plan.feed("cf", max(bound, 1), echo, tiled)
    row_bytes = {k: int(np.prod(plan.inputs.shapes[k], dtype=np.int64)) for k in plan.x_spec}
    in_bytes_row = sum(row_bytes[k] for k in feed.batched) * plan.dtype.itemsize
    echo_bytes_row = sum(row_bytes[k] for k in feed.grid) * plan.dtype.itemsize if echo else 0
    kept_total = plan.inputs.n * len(plan.rules) * sum(out_bytes_row[k] for k in kept)
    estimates = _check_size(plan, out, out_fmt, cols, kept, out_spec, kept_total, force)
    chunk, io_bytes, kept_bytes, chunk_budget = _chunking(
        plan,
        placement,
        kept,
        budget,
        chunk_size,
        out_bytes_row,
        in_bytes_row + echo_bytes_row,
        out is not None,
    )
    # int32 where the row index fits or is not used (the feed computes no grid on the devices)
    index_dtype = plan.index_dtype(chunk) or np.dtype(np.int32)
    consts = {"cf": plan.constants(feed, index_dtype)}

    def compiled(rn, mode, rows):
        tile = _TILE_CF if mode == "cf" else _TILE_ODE
        f = feed if mode == "cf" else plan.feed(mode, rows)
        c = consts.setdefault(mode, plan.constants(f, index_dtype))
        row = plan.row(rn, mode)
        k = _Kernel(row, plan.kernel_key(rn, mode), placement, rows, tile, f, tiled or mode != "cf")
        return k.compile(index_dtype, *plan.specs(f, c))

    first = compiled(plan.rules[0], "cf", chunk)
    t_compile = first.compile_s
    measured = None if first.memory is None else chunk * io_bytes + first.memory
    for _ in range(3):
        if chunk_size is not None or measured is None or measured <= budget - kept_bytes:
            break
        # XLA's temporaries exceed the estimate: shrink the chunk to what the budget allows
        # (the temporaries scale with the chunk's rows).
        per_row = io_bytes + (first.memory or 0) / chunk
        smaller = max(int((budget - kept_bytes) // per_row) // unit * unit, unit)
        if smaller >= chunk:
            break
        chunk = smaller
        first = compiled(plan.rules[0], "cf", chunk)
        t_compile += first.compile_s
        measured = None if first.memory is None else chunk * io_bytes + first.memory
    kernels = {plan.rules[0]: first}
    for rn in plan.rules[1:]:
        kernels[rn] = compiled(rn, "cf", chunk)
        t_compile += kernels[rn].compile_s
    ode_chunk = _TILE_ODE * ndev if plan.partition else 0

    plan.kept = tuple(kept)
    programs = _Programs(placement, kernels, compiled, chunk, ode_chunk, consts, index_dtype)
    run = _execute(plan, programs, out_spec, sink, progress)
    n_total = plan.inputs.n * len(plan.rules)
    info = {
        "rows": n_total,
        "chunk_size": chunk,
        "n_chunks": run["n_chunks"],
        "n_devices": ndev,
        "n_processes": jax.process_count(),
        "memory_budget_bytes": budget,
        "bytes_per_row": io_bytes,
        "tile_rows": _TILE_CF,
        # "fused": one vmap over each device's rows; "tiled": tiles one after the other (a row
        # function with matrix products, see `_has_dot`)
        "program": "tiled" if tiled else "fused",
        "grid_on_device": bool(feed.grid),
        "measured_chunk_bytes": measured,
        "kept_bytes": kept_bytes,
        "compile_s": t_compile + run["compile_s"],
        "run_s": run["run_s"],
        "total_s": time.perf_counter() - t_start,
        "rows_per_s": n_total / run["run_s"] if run["run_s"] > 0 else float("inf"),
        "n_ode_rows": run["n_ode"],
        "status_counts": run["status_counts"] if "status" in cols else None,
        "ode_chunk_size": ode_chunk,
        "dtype": str(plan.dtype),
        "out": None if out is None else str(out),
        **estimates,
    }
    return SweepResult(
        scene=plan.scene.display_name,
        rules=plan.rules,
        inputs_obj=plan.inputs,
        input_columns=_input_columns(plan.inputs),
        outputs=kept,
        data=run["data"],
        info=info,
        swept=plan.inputs.swept,
        available=plan.available,
    )


def _sweep_options(options, solve_options) -> SolveOptions:
    """The sweep's `SolveOptions`: `options=`, or the deprecated `solve_options=` mapping."""
    if solve_options is None:
        return options_from(options, {}, "jaximpact.sweep")
    if options is not None:
        raise TypeError(
            "jaximpact.sweep: pass options=SolveOptions(...) only (solve_options= is its "
            "deprecated old form)"
        )
    import warnings

    given = dict(solve_options)
    if "throw" in given:
        raise ValueError(
            "jaximpact.sweep: solve_options: throw is always False in a sweep (a row's failure is "
            "its status)"
        )
    warnings.warn(
        "jaximpact.sweep: solve_options= is deprecated; pass "
        f"options=jaximpact.SolveOptions({', '.join(f'{k}=...' for k in given)})",
        DeprecationWarning,
        stacklevel=3,
    )
    try:
        return options_from(None, given, "jaximpact.sweep: solve_options")
    except TypeError as e:
        raise ValueError(str(e)) from None


def _column(shape: tuple, dtype) -> np.ndarray:
    """An uninitialised result column. A large one is an anonymous `mmap` viewed as an array,
    not `np.empty`: numpy advises huge pages (`madvise(MADV_HUGEPAGE)`) for arrays from 4 MiB on,
    and where the kernel has none free it compacts memory at the first touch of each page. Measured
    on the 2-core benchmark machine (transparent huge pages in `madvise` mode, none available):
    writing 1e7 fresh rows of 43 bytes cost 66 to 103 ns per row with the hint, 17 ns without,
    and the 1e7-row sphere sweep ran at 8 to 14 M rows/s with it, 29 to 31 M rows/s without. The
    columns are written once, so where huge pages are free they save little. The array keeps its
    mapping alive and is released with it."""
    dtype = np.dtype(dtype)
    nbytes = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if nbytes < 1 << 22:
        return np.empty(shape, dtype)
    return np.frombuffer(mmap.mmap(-1, nbytes), dtype).reshape(shape)


def _execute(plan: _Plan, programs: _Programs, out_spec: dict, sink, progress) -> dict:
    """The chunk loop. Chunk `i + 1` is dispatched before chunk `i` is fetched (JAX dispatches
    asynchronously), so the devices compute while the host copies a finished chunk into the
    preallocated result columns (or writes it to the file). A grid's rows are computed on the
    devices from the chunk's first row index where `_Feed.grid` says so (then the host sends one
    scalar per chunk), else built on the host from periodic patterns (`_GridColumns`). The
    statuses are counted per chunk on the host (12 `count_nonzero` of the int8 column, about 1 ns
    per row; a sum per code on the CPU backend measured 10 ns, a scatter 3 ns)."""
    inputs = plan.inputs
    assert plan.outputs is not None
    cols, kept = plan.outputs, plan.kept
    placement, kernels, compiled = programs.placement, programs.kernels, programs.compiled
    chunk, ode_chunk, consts = programs.chunk, programs.ode_chunk, programs.consts
    index_dtype = programs.index_dtype
    n_in = inputs.n
    n_total = n_in * len(plan.rules)
    data = {k: _column((n_total,) + out_spec[k].shape[1:], out_spec[k].dtype) for k in kept}
    c_dev = placement.put_replicated(consts["cf"])
    n_blocks = -(-n_in // chunk)
    jobs = [(ri, b) for ri in range(len(plan.rules)) for b in range(n_blocks)]
    bar_cls = _want_progress(progress, len(jobs))
    bar = bar_cls(total=len(jobs), desc="sweep", unit="chunk") if bar_cls is not None else None
    input_cols = _input_columns(inputs)
    feed = kernels[plan.rules[0]].feed
    ode_kernels: dict = {}
    ode_c: dict = {}
    counters = {"n_ode": 0, "compile_s": 0.0}
    # Counted per chunk, so that a sweep streamed to a file reports them without keeping the column.
    status_counts = np.zeros(len(STATUS_NAMES), np.int64)
    n_status = len(STATUS_NAMES)
    single = not placement.multiprocess

    def launch(job):
        ri, b = job
        start = b * chunk
        n = min(start + chunk, n_in) - start
        x = inputs.take(start, start + n, feed.batched) if feed.batched else {}
        x_dev = placement.put_batch(_pad(x, chunk, n)) if x else {}
        first = start if feed.grid else 0  # the row index is used by a grid on the devices only
        s_dev = placement.put_replicated({"start": np.asarray(first, index_dtype)})["start"]
        out = kernels[plan.rules[ri]](s_dev, x_dev, c_dev)
        if single:  # start the copies to the host now (a no-op where the device is the CPU)
            for v in out.values():
                v.copy_to_host_async()
        return ri, start, n, x, out

    def ode_rows(rn, x, res):
        idx = np.nonzero(res.pop("_needs_ode"))[0]
        if not idx.size:
            return res
        kern = ode_kernels.get(rn)
        if kern is None:
            kern = ode_kernels[rn] = compiled(rn, "ode", ode_chunk)
            counters["compile_s"] += kern.compile_s
        if "c" not in ode_c:
            ode_c["c"] = placement.put_replicated(consts["ode"])
            ode_c["start"] = placement.put_replicated({"s": np.asarray(0, index_dtype)})["s"]
        counters["n_ode"] += int(idx.size)
        res = {k: np.array(v) for k, v in res.items()}  # writable copies
        if "status" in res:  # the closed form's statuses of these rows are replaced
            status_counts[:] -= _count_codes(res["status"][idx], n_status)
        for j in range(0, idx.size, ode_chunk):
            sub = idx[j : j + ode_chunk]
            xs = {
                k: x[k][sub]
                if k in x
                else np.broadcast_to(inputs.consts[k], (sub.size,) + inputs.shapes[k])
                for k in kern.feed.batched
            }
            x_dev = placement.put_batch(_pad(xs, ode_chunk, sub.size)) if xs else {}
            r2 = placement.fetch(kern(ode_c["start"], x_dev, ode_c["c"]))
            for k in res:
                res[k][sub] = r2[k][: sub.size]
        if "status" in res:
            status_counts[:] += _count_codes(res["status"][idx], n_status)
        return res

    t0 = time.perf_counter()
    try:
        pending = launch(jobs[0]) if jobs else None
        for i in range(len(jobs)):
            assert pending is not None  # launched for job i before the loop or in the last round
            ri, start, n, x, fut = pending
            pending = launch(jobs[i + 1]) if i + 1 < len(jobs) else None
            res = placement.fetch(fut)
            del fut
            if n < chunk:
                res = {k: v[:n] for k, v in res.items()}
            for name in feed.grid if feed.echo else ():
                x[name] = res.pop(f"_in_{name}")
            if "status" in res:
                status_counts += _count_codes(res["status"], n_status)
            if plan.partition:
                res = ode_rows(plan.rules[ri], x, res)
            off = ri * n_in + start
            for k in kept:
                data[k][off : off + n] = res[k]
            if sink is not None:
                block = {}
                for cname, name, comp in input_cols:
                    v = (
                        x[name]
                        if name in x
                        else np.broadcast_to(inputs.consts[name], (n,) + inputs.shapes[name])
                    )
                    block[cname] = v if comp is None else v.reshape(n, -1)[:, comp]
                block["rule"] = np.full(n, ri, np.int8)
                block.update({k: res[k] for k in cols})
                sink.write(block)
            del res
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
        if sink is not None:
            sink.close()
    return {
        "data": data,
        "n_chunks": len(jobs),
        "n_ode": counters["n_ode"],
        "status_counts": {STATUS_NAMES[i]: int(c) for i, c in enumerate(status_counts) if c},
        "compile_s": counters["compile_s"],
        "run_s": time.perf_counter() - t0 - counters["compile_s"],
    }


def _count_codes(codes: np.ndarray, n: int) -> np.ndarray:
    """Rows per code `0 .. n - 1` of a small-integer column (`np.bincount` converts to int64 first:
    3x slower on an int8 column)."""
    return np.array([np.count_nonzero(codes == i) for i in range(n)], np.int64)


def _pad(x: dict, chunk: int, n: int) -> dict:
    """Pad a block of `n` rows to `chunk` rows by repeating its first row (dropped afterwards)."""
    if n == chunk:
        return x
    out = {}
    for k, v in x.items():
        pad = np.broadcast_to(v[:1], (chunk - n,) + v.shape[1:])
        out[k] = np.concatenate([v, pad])
    return out
