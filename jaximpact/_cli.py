"""The `jaximpact` command: a thin layer over the public API.

Subcommands: `paper` (the paper's worked results recomputed), `solve` (one impact as JSON), and the
`fit` and `sweep` commands, each defined in its own module (`_cli_fit.py`, `_cli_sweep.py`) with
`add_parser(subparsers)` and `run(args) -> int`.
"""

import argparse
import importlib
import json
import math
import sys
from typing import Any

_SUBCOMMAND_MODULES = ("jaximpact._cli_fit", "jaximpact._cli_sweep")


class CLIError(Exception):
    """A user error: printed as one line, exit status 2."""


def _enable_x64():
    # The command line computes in float64 (library code never switches this itself).
    import jax

    jax.config.update("jax_enable_x64", True)


def _jsonable(x):
    import numpy as np

    a = np.asarray(x)
    if a.dtype == bool:
        return a.tolist()
    if a.ndim == 0:
        f = float(a)
        return None if math.isnan(f) else f
    return [None if (isinstance(u, float) and math.isnan(u)) else u for u in a.tolist()]


def solution_to_dict(sol) -> dict:
    """A [`jaximpact.Solution`][] of one contact as a JSON-ready dict."""
    from ._solution import SCALAR_FIELDS, status_message, status_name

    out = {}
    for name in ("impulse", "v_plus", *SCALAR_FIELDS):
        out[name] = _jsonable(getattr(sol, name))
    out["coefficients"] = {k: _jsonable(v) for k, v in sol.coefficients.as_dict().items()}
    out["status"] = status_name(sol.status_code)
    out["message"] = status_message(sol.status_code)
    out["num_steps"] = int(sol.num_steps)
    out["used_ode"] = bool(sol.used_ode)
    return out


# --------------------------------------------------------------------------------------------------
# jaximpact paper


def paper_results() -> dict:
    """The paper's worked examples recomputed by the library (section 3.2 rod, section 5 spheres)."""
    import jax.numpy as jnp

    from ._observables import sphere_rebound
    from ._restitution import Ivanov, Newton, Poisson
    from ._solve import solve

    # Section 3.2: the end of a rod (L = 1, m = 1, J = 1/6) on a plane at phi = pi/4.
    L, m, J, phi = 1.0, 1.0, 1.0 / 6.0, math.pi / 4
    r1, r2 = L * math.cos(phi), L * math.sin(phi)
    C = jnp.array([[1 / m + r1 * r1 / J, -r1 * r2 / J], [-r1 * r2 / J, 1 / m + r2 * r2 / J]])
    v = jnp.array([0.6, -1.0])
    sol = solve(C, v, mu=1.0, rule=Newton(0.8))
    rod = {
        "C": [[float(c) for c in row] for row in C],
        "Z0": float(v[1] - 1.0 * abs(v[0])),
        "p_stick": float(sol.p_stick),
        "p_compression": float(sol.p_compression),
        "p_end": float(sol.p_end),
        "energy_change": float(sol.energy_change),
        "kappa": float(sol.coefficients.poisson),
        "eta_star": float(sol.coefficients.stronge),
        "eta": float(sol.coefficients.ivanov),
        "paper": {"p_stick": 0.086, "p_end": 0.77, "energy_change": 0.051, "kappa": 1.48},
    }

    # Section 5: mu = 0.12, loss coefficients at 0, 45, 75 degrees; the sphere as a particle.
    import optimistix as optx

    rows = []
    for angle, zeta, k_paper, e_paper in (
        (0.0, 0.53, 0.69, 0.69),
        (45.0, 0.32, 0.87, 0.69),
        (75.0, 0.07, 1.49, 0.71),
    ):

        def loss_residual(coef, args, rule_cls):
            o = sphere_rebound(
                angle, 10.0, mu=0.12, rule=rule_cls(coef), radius=1.0, mass=1.0, particle=True
            )
            return o.loss_coefficient - zeta

        # kappa may exceed 1 (it does at 75 degrees): solve (5.2) for it directly.
        c = math.cos(math.radians(angle))
        s = math.sin(math.radians(angle))
        mu = 0.12
        if s <= mu * c:  # no slip: kappa = sqrt(1 - zeta)
            kappa = math.sqrt(1.0 - zeta)
        else:
            # 1 - zeta = k^2 c^2 + (s - mu (1 + k) c)^2 -> quadratic in k
            A = c * c + mu * mu * c * c
            B = -2 * (s - mu * c) * mu * c
            Cq = (s - mu * c) ** 2 - (1 - zeta)
            kappa = (-B + math.sqrt(B * B - 4 * A * Cq)) / (2 * A)
        sol_eta = optx.root_find(
            lambda x, a: loss_residual(x, a, Ivanov),
            optx.Bisection(rtol=1e-12, atol=1e-12),
            jnp.asarray(0.5),
            options=dict(lower=0.0, upper=1.0),
            throw=False,
        )
        eta = float(sol_eta.value)
        check_k = None
        if kappa <= 1.0:
            check_k = float(
                sphere_rebound(
                    angle, 10.0, mu=mu, rule=Poisson(kappa), radius=1.0, mass=1.0, particle=True
                ).loss_coefficient
            )
        rows.append(
            {
                "angle_deg": angle,
                "loss_coefficient": zeta,
                "kappa": kappa,
                "kappa_paper": k_paper,
                "eta": eta,
                "eta_paper": e_paper,
                "loss_check_poisson": check_k,
            }
        )
    return {"rod": rod, "spheres": rows}


def _cmd_paper(args) -> int:
    _enable_x64()
    res = paper_results()
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    rod = res["rod"]
    print("Ivanov (1991), section 3.2: the end of a rod on a plane, Newton's rule e = 0.8, mu = 1")
    print(f"  C = {rod['C']},  Z(0) = {rod['Z0']:.4f}")
    print(
        f"  slip stops at I_n = {rod['p_stick']:.6f}   (exact 0.6/7 = {0.6 / 7:.6f}; paper 0.086)"
    )
    print(f"  end of compression I1 = {rod['p_compression']:.6f}   (exact 11/35; paper 0.31)")
    print(f"  end of collision I2 = {rod['p_end']:.6f}   (exact 27/35 = {27 / 35:.6f}; paper 0.77)")
    print(
        f"  Delta T = {rod['energy_change']:+.6f}   (exact +9/175 = {9 / 175:+.6f}; paper +0.051): energy is created"
    )
    print(
        f"  the same outcome read as Poisson's kappa = {rod['kappa']:.6f}   (exact 16/11; paper 1.48 from rounded 0.77/0.31)"
    )
    print(f"  ... as Stronge's eta* = {rod['eta_star']:.6f}, as Ivanov's eta = {rod['eta']:.6f}")
    print()
    print("Section 5: steel sphere on steel, 10 m/s, mu = 0.12, sphere as a particle")
    print("  angle  loss   kappa (paper)      eta (paper)")
    for r in res["spheres"]:
        print(
            f"  {r['angle_deg']:5.0f}  {r['loss_coefficient']:.2f}   {r['kappa']:.4f} ({r['kappa_paper']:.2f})   "
            f"{r['eta']:.4f} ({r['eta_paper']:.2f})"
        )
    print(
        "  kappa > 1 at 75 degrees is outside Poisson's range (1.4): the paper's 1.49 is 1.4308 from its"
    )
    print(
        "  stated inputs; eta stays near 0.69-0.70, which is the paper's case for the energy coefficient."
    )
    return 0


# --------------------------------------------------------------------------------------------------
# jaximpact solve


def _parse_vector(text: str, name: str) -> list[float]:
    try:
        vals = [float(x) for x in text.replace(";", ",").split(",") if x.strip()]
    except ValueError:
        raise CLIError(f"--{name}: expected comma-separated numbers, got {text!r}") from None
    return vals


def _parse_matrix(text: str) -> list[list[float]]:
    rows = [r for r in text.split(";") if r.strip()]
    try:
        M = [[float(x) for x in r.split(",")] for r in rows]
    except ValueError:
        raise CLIError(
            f"--C: expected rows separated by ';' and entries by ',', got {text!r}"
        ) from None
    if len({len(r) for r in M}) != 1:
        raise CLIError(f"--C: rows of unequal length in {text!r}")
    return M


def _cmd_solve(args) -> int:
    _enable_x64()
    import jax.numpy as jnp

    from ._restitution import rule_from_name
    from ._solve import solve

    spec = {}
    if args.file:
        try:
            with open(args.file) as f:
                spec = json.load(f)
        except FileNotFoundError:
            raise CLIError(f"{args.file}: no such file") from None
        except json.JSONDecodeError as e:
            raise CLIError(f"{args.file}: not valid JSON ({e.msg}, line {e.lineno})") from None
        if not isinstance(spec, dict):
            raise CLIError(
                f"{args.file}: expected a JSON object with keys C, v_minus, mu, rule, coef"
            )
    C = _parse_matrix(args.C) if args.C else spec.get("C")
    v = _parse_vector(args.v_minus, "v-minus") if args.v_minus else spec.get("v_minus")
    mu: Any = args.mu if args.mu is not None else spec.get("mu")
    rule = args.rule or spec.get("rule", "newton")
    coef: Any = args.coef if args.coef is not None else spec.get("coef")
    path = args.path or spec.get("path", "auto")
    for name, val in (("C", C), ("v-minus", v), ("mu", mu), ("coef", coef)):
        if val is None:
            raise CLIError(f"--{name} is required (on the command line or in the JSON file)")
    try:
        r = rule_from_name(str(rule), float(coef))
        sol = solve(jnp.asarray(C, float), jnp.asarray(v, float), mu=float(mu), rule=r, path=path)
    except (ValueError, TypeError) as e:
        raise CLIError(str(e)) from None
    print(json.dumps(solution_to_dict(sol), indent=2))
    return 0


# --------------------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jaximpact",
        description="Frictional rigid-body impact in impulse space (Ivanov 1991), in JAX.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("paper", help="recompute the paper's worked results")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_cmd_paper)

    s = sub.add_parser("solve", help="one impact from command-line values or a JSON file")
    s.add_argument("--file", help="JSON file with keys C, v_minus, mu, rule, coef (optional path)")
    s.add_argument("--C", help="matrix C, rows separated by ';', e.g. '4,-3;-3,4'")
    s.add_argument("--v-minus", dest="v_minus", help="relative contact velocity, e.g. '0.6,-1'")
    s.add_argument("--mu", type=float, help="friction coefficient")
    s.add_argument("--rule", choices=["newton", "poisson", "stronge", "ivanov"])
    s.add_argument("--coef", type=float, help="the rule's coefficient")
    s.add_argument("--path", choices=["auto", "closed_form", "ode"])
    s.set_defaults(func=_cmd_solve)

    for modname in _SUBCOMMAND_MODULES:
        try:
            mod = importlib.import_module(modname)
        except ModuleNotFoundError as e:
            if e.name == modname:
                continue
            raise
        mod.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except CLIError as e:
        print(f"jaximpact {args.command}: error: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # an OSError: caught first (`jaximpact sweep ... | head` is no error)
        return 0
    except (ValueError, OSError) as e:
        # Loader and validation errors name the file, line, argument and fix: one line, no traceback.
        print(f"jaximpact {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
