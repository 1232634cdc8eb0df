"""Work-precision of the 3-D slip phase (the ODE path): error against a high-accuracy reference versus
time per impact, for several diffrax solvers and tolerances, float64 and float32, one impact at a time
(`jit(solve)`) and vmapped batches (`jit(vmap(solve))`).

- Contacts: `_common.turning_contacts` (random SPD `C`, approach velocities with a tangential part:
  the slip direction turns, every row takes the ODE path); Newton's rule.
- Reference: `tests/helpers.reference_solve` (scipy DOP853 in `p = I_n`, independent of the library)
  at rtol 1e-13 with a stick threshold of 1e-12, on the first rows of the batch; its convergence is
  checked against a second reference at rtol 1e-12 / threshold 1e-11 on the same rows.
- Error: `|I - I_ref| / |I_ref|` of the total impulse, the maximum (and median) over the reference
  rows.
- `atol = rtol / 100`; the stick threshold is `solve`'s default for those tolerances.
- The tolerances enter one compiled program per (solver, dtype, batch shape) as traced arguments
  (`_common.ode_fn(traced=True)`): `solve` takes `rtol` and `atol` as data, so no value of them is
  a new compilation.
"""

from __future__ import annotations

import numpy as np
from _common import (
    SOLVERS,
    Mode,
    compiled_cached,
    log,
    ode_fn,
    pick,
    precompile,
    reference_rows,
    time_call,
    turning_contacts,
)

NAME = "work_precision"


def batch_signature(solver, dtype, n, max_steps=4096):
    return ("ode", solver, "traced", dtype, n, max_steps)


def batch_program(solver: str, dtype: str, n: int, max_steps: int = 4096):
    """The traced-tolerance program `(C, v, mu, e, rtol, atol) -> (impulse, num_steps, status)` for
    `n` rows, compiled once per run (shared by the benchmarks)."""
    return compiled_cached(*_batch_item(solver, dtype, n, max_steps))


def _batch_item(solver: str, dtype: str, n: int, max_steps: int = 4096):
    import jax

    f = jax.vmap(ode_fn(solver, traced=True, max_steps=max_steps), in_axes=(0, 0, 0, 0, None, None))
    dt = np.dtype(dtype)
    shapes = (
        jax.ShapeDtypeStruct((n, 3, 3), dt),
        jax.ShapeDtypeStruct((n, 3), dt),
        jax.ShapeDtypeStruct((n,), dt),
        jax.ShapeDtypeStruct((n,), dt),
        jax.ShapeDtypeStruct((), dt),
        jax.ShapeDtypeStruct((), dt),
    )
    return batch_signature(solver, dtype, n, max_steps), f, shapes


def run(mode: Mode, info: dict, shared: dict) -> dict:
    import jax
    import jax.numpy as jnp

    n_batch = pick(mode, 16, 2_000, 10_000)
    n_ref = pick(mode, 2, 10, 48)
    rtols64 = pick(mode, [1e-6], [1e-3, 1e-6, 1e-9, 1e-12], [10.0**-k for k in range(3, 13)])
    rtols32 = pick(mode, [], [1e-3, 1e-4, 1e-5], [1e-3, 1e-4, 1e-5, 1e-6])
    solvers64 = pick(mode, ["Tsit5"], list(SOLVERS), list(SOLVERS))
    solvers32 = pick(mode, [], ["Tsit5"], list(SOLVERS))
    single64 = pick(mode, [], ["Dopri8"], list(SOLVERS))
    single32 = pick(mode, [], [], ["Tsit5"])
    reps = pick(mode, 2, 2, 5)

    C, v, mu, e = turning_contacts(n_batch, seed=0)
    log(f"work-precision: reference on {n_ref} rows (rtol 1e-13)")
    ref = reference_rows(C, v, mu, e, n_ref, shared, n_check=pick(mode, 1, 4, 12))
    R = ref["impulse"]
    rows_ref = ref["rows"]

    res: dict = {
        "name": NAME,
        "n_batch": n_batch,
        "n_reference_rows": n_ref,
        "rule": "newton",
        "atol_over_rtol": 1e-2,
        "solve_kwargs": {k: repr(v_) for k, v_ in shared.get("solve_kw", {}).items()},
        "reference": {k: v_ for k, v_ in ref.items() if k not in ("impulse", "C", "conv")},
        "reference_rows": rows_ref,
        "curves": [],
    }

    def errs(I, on_ref_rows=False):
        I = np.asarray(I, np.float64)
        I = I if on_ref_rows else I[rows_ref]
        err = np.linalg.norm(I - R, axis=1) / np.linalg.norm(R, axis=1)
        err = np.where(np.isfinite(err), err, np.inf)
        return float(np.max(err)), float(np.median(err))

    # every batch program compiled up front, two at a time (threads); compile times recorded per
    # program are then each one's own while another may be compiling
    precompile(
        [_batch_item(s, "float64", n_batch) for s in solvers64]
        + [_batch_item(s, "float32", n_batch) for s in solvers32],
        workers=1 if mode.smoke else 2,
    )
    for dtype, solvers, rtols, singles in (
        ("float64", solvers64, rtols64, single64),
        ("float32", solvers32, rtols32, single32),
    ):
        np_dt = np.dtype(dtype)
        args = tuple(jnp.asarray(x.astype(np_dt)) for x in (C, v, mu, e))
        for solver in solvers:
            prog, t_compile, _ = batch_program(solver, dtype, n_batch)
            log(f"  {dtype} {solver} batch N={n_batch}: compiled in {t_compile:.1f} s")
            curve = {
                "solver": solver,
                "dtype": dtype,
                "kind": "batch",
                "n": n_batch,
                "compile_s": t_compile,
                "points": [],
            }
            for rtol in rtols:
                rt = jnp.asarray(rtol, np_dt)
                at = jnp.asarray(rtol * 1e-2, np_dt)
                t = time_call(lambda: prog(*args, rt, at), mode, repeats=reps)  # noqa: B023
                I, steps, status = (np.asarray(x) for x in t.pop("output"))
                emax, emed = errs(I)
                pt = {
                    "rtol": rtol,
                    "s_per_impact": t["median_s"] / n_batch,
                    "impacts_per_s": n_batch / t["median_s"],
                    "timing": t,
                    "max_rel_err": emax,
                    "median_rel_err": emed,
                    "steps_mean": float(steps.mean()),
                    "steps_p99": float(np.percentile(steps, 99)),
                    "steps_max": int(steps.max()),
                    "failed_fraction": float(np.mean(status != 0)),
                }
                curve["points"].append(pt)
                log(
                    f"  {dtype} {solver} rtol {rtol:.0e}: {pt['impacts_per_s']:.3g}/s, err "
                    f"{emax:.2g}, steps mean {pt['steps_mean']:.1f} max {pt['steps_max']}, failed "
                    f"{pt['failed_fraction']:.3%}"
                )
            res["curves"].append(curve)

        for solver in singles:
            f1 = ode_fn(solver, traced=True)
            tol = jax.ShapeDtypeStruct((), np_dt)
            shapes = (
                jax.ShapeDtypeStruct((3, 3), np_dt),
                jax.ShapeDtypeStruct((3,), np_dt),
                tol,
                tol,
                tol,
                tol,
            )
            prog, t_compile, _ = compiled_cached(("ode1", solver, "traced", dtype), f1, shapes)
            log(f"  {dtype} {solver} single: compiled in {t_compile:.1f} s")
            rows = [tuple(a[i] for a in args) for i in rows_ref]
            curve = {
                "solver": solver,
                "dtype": dtype,
                "kind": "single",
                "n": 1,
                "compile_s": t_compile,
                "points": [],
            }
            for rtol in rtols:
                rt = jnp.asarray(rtol, np_dt)
                at = jnp.asarray(rtol * 1e-2, np_dt)

                def loop():
                    return [prog(*r, rt, at) for r in rows]  # noqa: B023

                t = time_call(lambda: jax.block_until_ready(loop()), mode, repeats=reps)
                outs = t.pop("output")
                I = np.stack([np.asarray(o[0]) for o in outs])
                emax, emed = errs(I, on_ref_rows=True)
                st = np.array([int(o[1]) for o in outs])
                curve["points"].append(
                    {
                        "rtol": rtol,
                        "s_per_impact": t["median_s"] / n_ref,
                        "impacts_per_s": n_ref / t["median_s"],
                        "timing": t,
                        "max_rel_err": emax,
                        "median_rel_err": emed,
                        "steps_mean": float(st.mean()),
                        "steps_max": int(st.max()),
                    }
                )
                log(
                    f"  single {dtype} {solver} rtol {rtol:.0e}: {t['median_s'] / n_ref * 1e6:.0f} us/impact, err {emax:.2g}"
                )
            res["curves"].append(curve)
    return res
