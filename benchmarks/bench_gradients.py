"""Gradient cost: gradient time over forward time, forward and reverse mode, closed form and ODE path.

A loss over a batch, as in fitting: `L(theta) = sum_i |I_i(theta)|^2` (the impulses' squared norms),
with up to three shared parameters `theta = (mu, e, s)`: the friction coefficient, Newton's
coefficient and a scale of the approach velocities (`v_i -> s v_i`). Timed, each compiled on its
own, same rows, same process:

- forward: `L(theta)`;
- forward mode: `jax.jvp` with one tangent (one parameter) and `jax.jacfwd` (all three);
- reverse mode: `jax.grad(L)` (all three).

All programs are compiled first (two at a time, in threads: the compile times recorded are each
program's own while another may be compiling), then timed in interleaved rounds (each round times each program
once), so that a change of the machine's load during the measurement affects all ratios alike.

Closed form: planar contacts. ODE path: 3-D turning contacts at rtol 1e-9 with the default solver;
forward mode is timed with `adjoint=diffrax.ForwardMode()` (one pass per tangent direction, where
the default adjoint's forward mode computes the slip phase's Jacobian in every input being
differentiated: five here, `v`, `mu` and `e`), so its primal is timed too; reverse mode with the
default adjoint (the transpose of that Jacobian). Ratios are `time(gradient) / time(forward with the default adjoint)`.
"""

from __future__ import annotations

import numpy as np
from _common import (
    Mode,
    compile_many,
    log,
    pick,
    planar_contacts,
    program_stats,
    time_interleaved,
    turning_contacts,
)

NAME = "gradients"
RTOL = 1e-9


def _loss_fn(kind: str, adjoint=None):
    import jax
    import jax.numpy as jnp

    from jaximpact import Newton, solve

    # the ODE path is the diffrax integration (`method="ode"`: at rtol 1e-9 the default `solve`
    # would take the slip angle, whose gradients bench_slip_angle measures)
    kw = {} if kind == "closed_form" else {"rtol": RTOL, "method": "ode"}
    if adjoint is not None:
        kw["adjoint"] = adjoint

    def loss(theta, C, v):
        mu, e, s = theta[0], theta[1], theta[2]
        I = jax.vmap(
            lambda C, v: solve(C, s * v, mu=mu, rule=Newton(e), throw=False, **kw).impulse
        )(C, v)
        return jnp.sum(I * I)

    return loss


def _programs(kind: str, theta, mode: Mode, with_jvp: bool) -> dict:
    import diffrax as dfx
    import jax
    import jax.numpy as jnp

    loss = _loss_fn(kind)
    loss_f = loss if kind == "closed_form" else _loss_fn(kind, adjoint=dfx.ForwardMode())
    progs = {
        "forward": loss,
        "reverse_grad_3": jax.grad(loss),
        "forward_jacfwd_3": jax.jacfwd(loss_f),
    }
    if kind != "closed_form" and not mode.quick:
        progs["forward_forwardmode_adjoint"] = loss_f
    if with_jvp:
        tangent = jnp.zeros_like(theta).at[0].set(1.0)
        progs["forward_jvp_1"] = lambda th, C, v: jax.jvp(
            lambda x: loss_f(x, C, v), (th,), (tangent,)
        )
    return progs


def _measure(progs: dict, built: dict, kind: str, args: tuple, mode: Mode, reps: int) -> dict:
    budget = {"smoke": 2.0, "quick": 10.0, "full": 120.0}[mode.name]
    timed = time_interleaved({k: (built[(kind, k)][0], args) for k in progs}, mode, reps, budget)
    out, outs = {}, {}
    for k in progs:
        c, tc = built[(kind, k)]
        t = timed["programs"][k]
        outs[k] = t.pop("output")
        out[k] = {"compile_s": tc, "program": program_stats(c), **t}
    load_start, load_end, rounds = timed["loadavg_start"], timed["loadavg_end"], timed["rounds"]
    base = out["forward"]["median_s"]
    ratios = {k: v_["median_s"] / base for k, v_ in out.items() if k != "forward"}
    # the same ratios in CPU time (both cores' work: a program that uses one core while another
    # session holds the other is not cheaper for it)
    base_cpu = out["forward"]["cpu_median_s"]
    cpu_ratios = {k: v_["cpu_median_s"] / base_cpu for k, v_ in out.items() if k != "forward"}
    g_rev, g_fwd = np.asarray(outs["reverse_grad_3"]), np.asarray(outs["forward_jacfwd_3"])
    agree = float(np.max(np.abs(g_rev - g_fwd)) / max(np.max(np.abs(g_rev)), 1e-300))
    return {
        "timings": out,
        "ratios": ratios,
        "cpu_ratios": cpu_ratios,
        "loadavg_start": load_start,
        "loadavg_end": load_end,
        "loss": float(outs["forward"]),
        "grad": g_rev.tolist(),
        "fwd_rev_rel_diff": agree,
        "rounds": rounds,
    }


def run(mode: Mode, info: dict, shared: dict) -> dict:
    import jax.numpy as jnp

    res: dict = {
        "name": NAME,
        "loss": "sum_i |I_i|^2",
        "parameters": ["mu", "e", "s"],
        "rtol_ode": RTOL,
    }
    n_cf = pick(mode, 100, 10_000, 100_000)
    n_ode = pick(mode, 8, 300, 10_000)
    # rounds of the closed form's programs (each round a fraction of a second in quick mode): enough
    # for a median that a few slow moments of this shared machine do not move
    reps = pick(mode, 2, 25, 50)

    C, v, _, _ = planar_contacts(n_cf, seed=5)
    theta = jnp.asarray([0.4, 0.6, 1.0])
    # the rows are arguments, not constants (no constant folding of the batch)
    jobs = {
        "closed_form": (
            _programs("closed_form", theta, mode, not mode.smoke),
            (theta, jnp.asarray(C), jnp.asarray(v)),
        )
    }
    if not mode.smoke:  # a reverse-mode diffrax compilation alone exceeds the smoke budget
        C3, v3, _, _ = turning_contacts(n_ode, seed=6)
        jobs["ode"] = (
            _programs("ode", theta, mode, not mode.smoke),
            (theta, jnp.asarray(C3), jnp.asarray(v3)),
        )

    # Every program compiled before any is timed, two at a time in threads (XLA compiles outside the
    # GIL), the slowest first: the ODE path's reverse-mode program alone takes about a minute here.
    def slow_first(item):
        (kind, name), _, _ = item
        return ("grad" not in name, kind != "ode", name)

    built = compile_many(
        sorted(
            (
                ((kind, name), f, args)
                for kind, (progs, args) in jobs.items()
                for name, f in progs.items()
            ),
            key=slow_first,
        ),
        workers=1 if mode.smoke else 2,
    )

    progs, args = jobs["closed_form"]
    r = _measure(progs, built, "closed_form", args, mode, reps)
    res["closed_form"] = {"n": n_cf, "dtype": "float64", **r}
    log(
        f"gradients closed form N={n_cf}: "
        + ", ".join(f"{k} {x:.2f}" for k, x in r["ratios"].items())
    )
    if mode.smoke:
        res["ode"] = None
        return res
    progs, args = jobs["ode"]
    r = _measure(progs, built, "ode", args, mode, pick(mode, 2, 3, 5))
    res["ode"] = {"n": n_ode, "dtype": "float64", **r}
    log(f"gradients ODE N={n_ode}: " + ", ".join(f"{k} {x:.2f}" for k, x in r["ratios"].items()))
    return res
