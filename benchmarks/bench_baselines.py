"""Baselines, in the same run as the library: what users write today.

- 3-D slip (the ODE path): scipy `solve_ivp` (DOP853, and RK45, scipy's default) in a Python loop,
  integrating in `p = I_n` with the slip direction `theta = V_tau / |V_tau|`, terminal events at the
  collision's end (Newton) and at stick, the phase after stick closed by hand. Against
  `jaximpact.solve` vmapped over a batch at the same `rtol`; both errors are measured against the
  high-accuracy reference (`tests/helpers.reference_solve` at rtol 1e-13), so "equal accuracy" is
  checked, not assumed.
- Planar closed form: a pure-Python implementation (one impact at a time, `math`), and the same
  formulas vectorised with numpy, against `jax.jit(jax.vmap(jaximpact.solve))`. Both baselines are
  checked against the library before they are timed.
"""

from __future__ import annotations

import math
import time

import numpy as np
from _common import (
    Mode,
    bench_jit,
    log,
    ode_fn,
    pick,
    planar_contacts,
    reference_module,
    reference_rows,
    time_python,
    turning_contacts,
)

NAME = "baselines"

# --------------------------------------------------------------------------------------------------
# Planar closed form, Newton's rule: slip along theta = sign(V_t-) until V_t = 0, then stick along
# the line of no slip if |c / K| <= mu, else slip reversed along sign(c); the end where V_n = -e V_n-.


def planar_python(C, v, mu, e):
    """One planar impact in pure Python. Returns the impulse `(I_t, I_n)`."""
    K, c, cnn = C[0][0], C[0][1], C[1][1]
    vt, vn = v[0], v[1]
    th = (vt > 0) - (vt < 0)
    d1t = -mu * th
    b1t = K * d1t + c
    b1n = c * d1t + cnn
    if th == 0:
        L1 = 0.0
    else:
        rate = b1t * th
        L1 = abs(vt) / -rate if rate < 0 else math.inf
    target = (1.0 + e) * -vn  # the rise of V_n from V_n- to -e V_n-
    if b1n > 0 and target / b1n <= L1:
        p2 = target / b1n
        return (d1t * p2, p2)
    if abs(c) <= mu * K:
        d2t = -c / K
    else:
        d2t = -mu * ((c > 0) - (c < 0))
    b2n = c * d2t + cnn
    vn1 = vn + b1n * L1
    x = max(-e * vn - vn1, 0.0) / b2n
    return (d1t * L1 + d2t * x, L1 + x)


def planar_columns(xp, K, c, cnn, vt, vn, mu, e):
    """The same formulas on columns (structure of arrays), in numpy (`xp = np`) or in jax.numpy
    (`xp = jnp`, `bench_throughput.planar_soa`): the one hand-written column kernel of the
    benchmarks. Returns `(I_t, I_n)`."""
    th = xp.sign(vt)
    d1t = -mu * th
    b1t = K * d1t + c
    b1n = c * d1t + cnn
    rate = b1t * th
    decel = (th != 0) & (rate < 0)
    L1 = xp.where(th == 0, 0.0, xp.where(decel, xp.abs(vt) / xp.where(decel, -rate, 1.0), xp.inf))
    target = (1.0 + e) * -vn
    p_a = target / b1n
    in1 = (b1n > 0) & (p_a <= L1)
    d2t = xp.where(xp.abs(c) <= mu * K, -c / K, -mu * xp.sign(c))
    b2n = c * d2t + cnn
    L1f = xp.where(xp.isfinite(L1), L1, 0.0)
    vn1 = vn + b1n * L1f
    x = xp.maximum(-e * vn - vn1, 0.0) / b2n
    p2 = xp.where(in1, p_a, L1f + x)
    It = xp.where(in1, d1t * p_a, d1t * L1f + d2t * x)
    return It, p2


def planar_numpy(C, v, mu, e):
    """`planar_columns` vectorised with numpy over rows. Returns the impulses, shape `(N, 2)`."""
    with np.errstate(divide="ignore", invalid="ignore"):
        It, p2 = planar_columns(np, C[:, 0, 0], C[:, 0, 1], C[:, 1, 1], v[:, 0], v[:, 1], mu, e)
    return np.stack([It, p2], axis=1)


# --------------------------------------------------------------------------------------------------
# 3-D slip with scipy, the way it is usually written.


def scipy_newton_3d(C, v, mu, e, rtol, method="DOP853", stick_tol=None):
    """One 3-D impact with `scipy.integrate.solve_ivp` in `p = I_n`. Returns the impulse."""
    from scipy.integrate import solve_ivp

    stick_tol = 10 * rtol if stick_tol is None else stick_tol
    scale = float(np.linalg.norm(v))
    K, c = C[:2, :2], C[:2, 2]

    def V_of(y, p):
        return v + C @ np.array([y[0], y[1], p])

    def rhs(p, y):
        V = V_of(y, p)
        w = math.hypot(V[0], V[1])
        return [-mu * V[0] / w, -mu * V[1] / w]

    def end(p, y):
        return V_of(y, p)[2] + e * v[2]

    end.terminal, end.direction = True, 1

    def stick(p, y):
        V = V_of(y, p)
        return math.hypot(V[0], V[1]) - stick_tol * scale

    stick.terminal, stick.direction = True, -1
    pmax = 100.0 * scale / float(np.min(np.linalg.eigvalsh(C)))
    sol = solve_ivp(
        rhs,
        (0.0, pmax),
        [0.0, 0.0],
        method=method,
        rtol=rtol,
        atol=1e-3 * rtol * scale,
        events=(end, stick),
    )
    p = float(sol.t[-1])
    I = np.array([sol.y[0, -1], sol.y[1, -1], p])
    if len(sol.t_events[0]):
        return I
    # stuck: stick along the line of no slip if friction can hold, else slip resumes along theta0
    kinv_c = np.linalg.solve(K, c)
    if np.linalg.norm(kinv_c) <= mu:
        d = np.array([-kinv_c[0], -kinv_c[1], 1.0])
    else:
        th0 = reference_module()._theta0(K, c, mu)
        d = np.array([-mu * th0[0], -mu * th0[1], 1.0])
    Vn = V_of(I[:2], p)[2]
    x = max(-e * v[2] - Vn, 0.0) / float((C @ d)[2])
    return I + d * x


# --------------------------------------------------------------------------------------------------


def _rel_err(I, ref):
    return np.linalg.norm(np.asarray(I) - ref, axis=-1) / np.linalg.norm(ref, axis=-1)


def run(mode: Mode, info: dict, shared: dict) -> dict:
    import jax
    import jax.numpy as jnp

    from jaximpact import Newton, solve

    res: dict = {"name": NAME}

    # ---- planar closed form
    n_np = pick(mode, 10_000, 1_000_000, 1_000_000)
    n_py = pick(mode, 200, 5_000, 20_000)
    C, v, mu, e = planar_contacts(n_np, seed=1)
    f = jax.vmap(lambda C, v, mu, e: solve(C, v, mu=mu, rule=Newton(e), throw=False).impulse)
    args = tuple(jnp.asarray(x) for x in (C, v, mu, e))
    t_jax, I_jax = bench_jit(f, args, mode)
    I_jax = np.asarray(I_jax)
    I_np = planar_numpy(C, v, mu, e)
    rows = [(C[i].tolist(), v[i].tolist(), float(mu[i]), float(e[i])) for i in range(n_py)]
    I_py = np.array([planar_python(*r) for r in rows])
    err_np = float(np.max(_rel_err(I_np, I_jax)))
    err_py = float(np.max(_rel_err(I_py, I_jax[:n_py])))
    if not (err_np < 1e-9 and err_py < 1e-9):
        raise AssertionError(f"planar baselines disagree with jaximpact: {err_np}, {err_py}")
    t_np = time_python(lambda: planar_numpy(C, v, mu, e), mode)
    t_py = time_python(lambda: [planar_python(*r) for r in rows], mode, repeats=3)
    rate_jax = n_np / t_jax["median_s"]
    rate_np = n_np / t_np["median_s"]
    rate_py = n_py / t_py["median_s"]
    res["planar"] = {
        "dtype": "float64",
        "n": n_np,
        "n_python": n_py,
        "jaximpact": {"impacts_per_s": rate_jax, **t_jax},
        "numpy": {"impacts_per_s": rate_np, "max_rel_diff": err_np, **t_np},
        "python": {"impacts_per_s": rate_py, "max_rel_diff": err_py, **t_py},
        "speedup_vs_numpy": rate_jax / rate_np,
        "speedup_vs_python": rate_jax / rate_py,
    }
    log(
        f"baselines planar: jaximpact {rate_jax:.3g}/s, numpy {rate_np:.3g}/s, python {rate_py:.3g}/s"
    )

    # ---- 3-D slip: scipy loop against the vmapped solve, both against the reference
    rtol = 1e-9
    n_ref = pick(mode, 2, 10, 48)
    n_batch = pick(mode, 16, 10_000, 10_000)
    C, v, mu, e = turning_contacts(n_batch, seed=0)
    refd = reference_rows(C, v, mu, e, n_ref, shared, n_check=pick(mode, 1, 4, 12))
    ref, rows_ref = refd["impulse"], refd["rows"]
    tail = shared.get("tail_out")
    solver = "Dopri8"  # solve's float64 default
    reuse = tail is not None and (
        mode.smoke or (tail["n"] == n_batch and tail["solver"] == solver and tail["rtol"] == rtol)
    )
    if reuse:
        # The batch-tail benchmark already timed this very program (`solve` at rtol 1e-9 on the
        # same rows, one vmap, tolerances as data): its output and rate, not a second compilation.
        I_ode = tail["impulse"]
        rate_ode = tail["impacts_per_s"]
        t_ode = {"note": "the plain N-row batch of bench_batch_tail (same rows, same program)"}
        solver = tail["solver"]
    else:
        g = jax.vmap(ode_fn(solver, traced=False, rtol=rtol, method="ode"))
        args = tuple(jnp.asarray(x) for x in (C, v, mu, e))
        t_ode, out = bench_jit(g, args, mode, repeats=pick(mode, 2, 3, 5))
        I_ode = np.asarray(out[0])
        rate_ode = n_batch / t_ode["median_s"]
    err_ode = _rel_err(I_ode[rows_ref], ref)
    sc = {}
    for method in ("DOP853", "RK45") if not mode.smoke else ("DOP853",):
        t0 = time.perf_counter()
        I_sc = np.array([scipy_newton_3d(C[i], v[i], mu[i], e[i], rtol, method) for i in rows_ref])
        dt = (time.perf_counter() - t0) / n_ref
        err = _rel_err(I_sc, ref)
        sc[method] = {
            "s_per_impact": dt,
            "impacts_per_s": 1.0 / dt,
            "max_rel_err": float(err.max()),
            "median_rel_err": float(np.median(err)),
        }
    res["ode3d"] = {
        "dtype": "float64",
        "rtol": rtol,
        "solver": solver,
        "n_batch": n_batch,
        "n_reference_rows": n_ref,
        "reference_skipped_rows": refd["skipped_rows"],
        "reference_s_per_impact": shared["reference"]["s_per_impact"],
        "jaximpact": {
            "impacts_per_s": rate_ode,
            "max_rel_err": float(err_ode.max()),
            "median_rel_err": float(np.median(err_ode)),
            **t_ode,
        },
        "scipy": sc,
        "speedup_vs_scipy_dop853": rate_ode / sc["DOP853"]["impacts_per_s"],
        "speedup_vs_scipy_rk45": rate_ode / sc["RK45"]["impacts_per_s"] if "RK45" in sc else None,
    }
    log(
        f"baselines 3-D: jaximpact {rate_ode:.3g}/s (err {err_ode.max():.2g}), scipy DOP853 "
        f"{sc['DOP853']['impacts_per_s']:.3g}/s (err {sc['DOP853']['max_rel_err']:.2g})"
    )
    return res
