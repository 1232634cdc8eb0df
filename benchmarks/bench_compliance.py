"""The compliant contact (issue 14, item 5): sphere rebounds with a Hertz-Mindlin contact, vmapped.

- `jaximpact.compliant_sphere_rebound`, `jax.jit(jax.vmap(...))` over 1e4 random rebounds (angle
  0-85 degrees, speed, mu, eta* and spin: `_common.sphere_inputs`), float64, default tolerances;
- against the rigid closed form `jaximpact.sphere_rebound` (Stronge's rule, the same rows);
- against a Python loop of scipy `solve_ivp` (DOP853) integrating the same compliant model
  (`tests/test_compliance.reference`, the tests' independent implementation) at rtol 1e-10, on a
  subset of the rows; its outcomes are checked against the library's before the rate is reported.

Standalone: `python benchmarks/bench_compliance.py [--smoke|--quick|--full]` writes
`results/<platform>/compliance.json`; `run(mode, info, shared)` is the harness entry point.
"""

from __future__ import annotations

import sys
import time

import numpy as np
from _common import REPO, SPHERE, Mode, bench_jit, log, pick, sphere_inputs

from jaximpact._sphere import solid_sphere_inertia

NAME = "compliance"
POISSON = 0.25


def _reference():
    tests = str(REPO / "tests")
    if tests not in sys.path:
        sys.path.insert(0, tests)
    import test_compliance  # noqa: PLC0415

    return test_compliance.reference


def run(mode: Mode, info: dict, shared: dict) -> dict:
    if mode.smoke:  # its compilation alone would be a minute of the test suite's smoke run
        return {"name": NAME, "skipped": "not run in smoke mode"}
    import jax
    import jax.numpy as jnp

    import jaximpact as ji

    n = pick(mode, 64, 10_000, 10_000)
    n_scipy = pick(mode, 4, 40, 200)
    angle, speed, mu, e, spin = sphere_inputs(n, seed=14)
    eta = np.clip(e, 0.2, 1.0)
    R, m = SPHERE["radius"], SPHERE["mass"]
    hm = ji.HertzMindlin(poisson_ratio=POISSON)

    def compliant(a, s, mu, eta, w):
        out = ji.compliant_sphere_rebound(
            a, s, mu=mu, compliance=hm, rule=ji.Stronge(eta), radius=R, mass=m, spin=w, throw=False
        )
        return out.solution.v_plus, out.tangential_cor, out.solution.status._value

    def rigid(a, s, mu, eta, w):
        out = ji.sphere_rebound(
            a, s, mu=mu, rule=ji.Stronge(eta), radius=R, mass=m, spin=w, throw=False
        )
        return out.solution.v_plus, out.tangential_cor

    args = tuple(jnp.asarray(x) for x in (angle, speed, mu, eta, spin))
    t_c, (V_c, tcor_c, status) = bench_jit(
        jax.vmap(compliant), args, mode, repeats=pick(mode, 2, 3, 5)
    )
    t_r, (V_r, tcor_r) = bench_jit(jax.vmap(rigid), args, mode)
    V_c = np.asarray(V_c)
    ok = np.asarray(status) == 0
    if not ok.all():
        raise AssertionError(f"compliant rebounds failed: {np.flatnonzero(~ok)[:10]}")

    # the scipy loop of the same model, on the contact: C = diag(1/m + R^2/J, 1/m), V- with spin
    reference = _reference()
    J = solid_sphere_inertia(m, R)
    C = np.diag([1 / m + R * R / J, 1 / m])
    kappa = float(ji.mindlin_ratio(POISSON))
    a = np.deg2rad(angle)
    V_minus = np.stack([speed * np.sin(a) - R * spin, -speed * np.cos(a)], axis=1)
    rows = np.arange(n_scipy)
    t0 = time.perf_counter()
    V_sc = np.array(
        [reference(C, V_minus[i], mu[i], kappa, eta[i], 1.5, rtol=1e-10)[1] for i in rows]
    )
    dt = (time.perf_counter() - t0) / n_scipy
    scale = np.abs(V_minus[rows, 1])[:, None]
    diff = float(np.max(np.abs(V_sc - V_c[rows]) / scale))
    if diff > 1e-7:
        raise AssertionError(f"the scipy loop disagrees with jaximpact: {diff}")

    rate_c = n / t_c["median_s"]
    rate_r = n / t_r["median_s"]
    rate_sc = 1.0 / dt
    # how far the rigid model is from the compliant one on these rows (tangential COR)
    tc, tr = np.asarray(tcor_c), np.asarray(tcor_r)
    # (away from head-on incidence, where v_t- -> 0 makes the ratio meaningless)
    fin = np.isfinite(tc) & np.isfinite(tr) & (angle >= 10.0)
    res = {
        "name": NAME,
        "dtype": "float64",
        "n": n,
        "n_scipy": n_scipy,
        "compliance": f"HertzMindlin(poisson_ratio={POISSON})",
        "jaximpact_compliant": {"impacts_per_s": rate_c, **t_c},
        "jaximpact_rigid_closed_form": {"impacts_per_s": rate_r, **t_r},
        "scipy_dop853_loop": {
            "impacts_per_s": rate_sc,
            "s_per_impact": dt,
            "rtol": 1e-10,
            "max_rel_diff_v_plus": diff,
        },
        "speedup_vs_scipy": rate_c / rate_sc,
        "rigid_over_compliant": rate_r / rate_c,
        "max_abs_diff_tangential_cor_rigid_vs_compliant_above_10_deg": float(
            np.max(np.abs(tc - tr)[fin])
        ),
    }
    log(
        f"compliance: jaximpact {rate_c:.3g}/s (compile {t_c['compile_s']:.1f} s), rigid closed form "
        f"{rate_r:.3g}/s, scipy loop {rate_sc:.3g}/s (diff {diff:.2g}): {rate_c / rate_sc:.0f}x"
    )
    return res


if __name__ == "__main__":
    import argparse

    from _common import MODES, ROOT, machine_info, save_json, setup_jax

    ap = argparse.ArgumentParser(description=__doc__)
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--smoke", action="store_true")
    g.add_argument("--quick", action="store_true")
    g.add_argument("--full", action="store_true")
    opts = ap.parse_args()
    mode = MODES["smoke" if opts.smoke else "quick" if opts.quick else "full"]
    setup_jax()
    info = machine_info()
    info["mode"] = mode.name
    res = run(mode, info, {})
    res["machine"] = info
    res["mode"] = mode.name
    save_json(ROOT / "results" / info["platform"] / f"{NAME}.json", res)
