"""The columns a sweep's row produces, shared by every scene: a solution's columns (rigid or
compliant), the regime, the energy-gain check, the compliant status, and the table order of the
output columns."""

from typing import Any

import equinox as eqx
import jax.numpy as jnp

from .._closed_form import safe_norm, turn_rate
from .._solution import SCALAR_FIELDS, STATUS_NAMES
from .._solve import solve

#: The regimes of a collision (the `regime` column): slip throughout (also frictionless contacts and
#: slip that stops exactly at the end), stick (ends on the line of no slip), reversal (slip stopped,
#: then resumed in a new fixed direction: slip reversal in 2-D, resumption along theta0 (3.6) in
#: 3-D), no impact (a separating or resting contact) and failed (any other non-successful status).
REGIMES: tuple[str, ...] = ("slip", "stick", "reversal", "no_impact", "failed")

#: The fields of a `CompliantSolution` a compliant sweep writes (besides impulse, v_plus and status).
COMPLIANT_FIELDS: tuple[str, ...] = (
    "energy_change",
    "p_compression",
    "duration",
    "stuck",
    "start_stick",
    "num_transitions",
    "num_phases",
    "num_steps",
)

SUCCESS = STATUS_NAMES.index("successful")
NO_IMPACT = STATUS_NAMES.index("no_impact")
#: The categorical columns and their names (`rule`'s are the sweep's rules).
CATEGORIES = {"rule": None, "status": STATUS_NAMES, "regime": REGIMES}
_COEFFICIENTS = ("newton", "poisson", "stronge", "ivanov")


def components(dim: int) -> tuple[str, ...]:
    """The names of a contact vector's components: `(t1, t2, n)` in 3-D, `(t, n)` in the plane."""
    return ("t1", "t2", "n") if dim == 3 else ("t", "n")


def energy_gain(v_minus, v_plus, impulse, energy_change):
    """`Delta T > 0` beyond the rounding of Kelvin's formula (2.5), `0.5 (V- + V+, I)`: the bound is
    a few eps times the magnitudes of its terms. NaN (invalid rows) is no gain. Vectors, or tuples of
    components (the sphere's kernel: a reduction over the three would be a loop of its own)."""
    eps = jnp.finfo(energy_change.dtype).eps
    if isinstance(v_minus, tuple):  # components (the sphere's kernel)
        scale = sum(
            (jnp.abs(a) + jnp.abs(b)) * jnp.abs(i) for a, b, i in zip(v_minus, v_plus, impulse)
        )
    else:
        scale = jnp.sum((jnp.abs(v_minus) + jnp.abs(v_plus)) * jnp.abs(impulse))
    return energy_change > 64 * eps * scale


def regime(code, stuck, reversed: Any = False):
    """The `regime` column's code (see `REGIMES`) from a row's status code and its stick and
    reversal flags (a compliant contact has no reversal flag: its slip phases are its own)."""
    return jnp.where(
        code == NO_IMPACT,
        3,
        jnp.where(code != SUCCESS, 4, jnp.where(stuck, 1, jnp.where(reversed, 2, 0))),
    ).astype(jnp.int8)


def solution_columns(sol, comps, v_minus, I=None, v_plus=None, status=None) -> dict:
    """The columns of a row's solution: `impulse_*`, `v_plus_*` (of `I`, `v_plus`: the solution's
    unless given, e.g. a planar sphere's embedded in 3-D), the solution's fields, `energy_gain`,
    `regime` and `status`. A rigid `Solution` (`status` None) gives `SCALAR_FIELDS`, the four
    coefficients, `num_steps` and `used_ode`; a `CompliantSolution` gives `COMPLIANT_FIELDS` with
    `status` its sweep status code (`compliant_status`)."""
    I = sol.impulse if I is None else I
    v_plus = sol.v_plus if v_plus is None else v_plus
    out = {f"impulse_{c}": I[i] for i, c in enumerate(comps)}
    out.update({f"v_plus_{c}": v_plus[i] for i, c in enumerate(comps)})
    if status is None:
        for name in SCALAR_FIELDS:
            out[name] = getattr(sol, name)
        for name, value in sol.coefficients.as_dict().items():
            out[f"coef_{name}"] = value
        out["used_ode"] = sol.used_ode
        status = sol.status_code.astype(jnp.int8)
        out["regime"] = regime(status, sol.stuck, sol.reversed)
    else:
        for name in COMPLIANT_FIELDS:
            out[name] = getattr(sol, name)
        out["regime"] = regime(status, sol.stuck)
    out["num_steps"] = sol.num_steps
    out["energy_gain"] = energy_gain(v_minus, v_plus, I, sol.energy_change)
    out["status"] = status
    return out


def compliant_status(sol, invalid_code, outside=None):
    """The sweep's `Status` code of a `CompliantSolution`: its own codes by name, and for an invalid
    row the reason (`invalid_code`: the rigid validation's code of the same inputs, or 0 where
    that found nothing, then the coefficient: `eta* = 0` is refused by the compliant model only)."""
    from .._compliance import CompliantStatus

    c = sol.status._value  # pyright: ignore
    code = lambda name: STATUS_NAMES.index(name)  # noqa: E731
    cs = lambda name: getattr(CompliantStatus, name)._value  # noqa: E731
    invalid = jnp.where(invalid_code != 0, invalid_code, code("coefficient_out_of_range"))
    out = jnp.select(
        [c == cs(n) for n in ("successful", "no_impact", "max_phases_reached", "max_steps_reached")]
        + [c == cs("solver_failed")],
        [code(n) for n in ("successful", "no_impact", "max_phases_reached", "max_steps_reached")]
        + [code("solver_failed")],
        invalid,
    )
    if outside is not None:
        out = jnp.where(outside, code("invalid_input"), out)
    return out.astype(jnp.int8)


def contact_columns(C, v, g, rule_cls, mu, options, *, kinetic_energy=None, outside=None,
                    compliance=None) -> dict:  # fmt: skip
    """A row solved by `solve` (rigid, or compliant with `compliance`) from its `C` and `V-`:
    `solution_columns`, with `loss_coefficient` where the scene has bodies (`kinetic_energy`, the
    bodies' energy before impact). `outside`: rows whose inputs lie outside the scene's domain
    (status `invalid_input`)."""
    from .._validation import _invalid_codes

    comps = components(C.shape[0])
    if compliance is not None:
        mu = jnp.zeros((), C.dtype) if mu is None else mu
        sol = solve(
            C, v, mu=mu, rule=rule_cls(g["coef"]), throw=False, options=options,
            compliance=compliance,
        )  # fmt: skip
        status = compliant_status(sol, _invalid_codes(C, v, mu, g["coef"], 0.0, 1.0), outside)
        out = solution_columns(sol, comps, v, status=status)
    else:
        sol = solve(C, v, mu=mu, rule=rule_cls(g["coef"]), throw=False, options=options)
        if outside is not None:
            code = jnp.where(outside, STATUS_NAMES.index("invalid_input"), sol.status_code)
            sol = eqx.tree_at(lambda s: s.status._value, sol, code.astype(sol.status_code.dtype))
        out = solution_columns(sol, comps, v)
    if kinetic_energy is not None:
        # no impact: nothing measured (NaN), as for the sphere's observables
        loss = -sol.energy_change / kinetic_energy
        out["loss_coefficient"] = jnp.where(out["status"] == NO_IMPACT, jnp.nan, loss)
    return out


def ode_mask(C, v, mu):
    """Rows whose slip direction can turn: a superset of the rows that `solve(method="auto")`
    integrates (any initial slip, `mu > 0`, and a turn rate above a quarter of solve's threshold),
    so that the closed form serves exactly the others; a row of the superset that solve itself
    closes in closed form costs nothing in the while loop."""
    Cs = 0.5 * (C + C.T)
    vscale = safe_norm(v)
    eps = jnp.finfo(C.dtype).eps
    can = (safe_norm(v[:-1]) > 0) & (mu > 0)
    turning = turn_rate(Cs, v, mu) > 16 * eps * jnp.trace(Cs) * vscale
    ok = jnp.all(jnp.isfinite(C)) & jnp.all(jnp.isfinite(v)) & jnp.isfinite(mu)
    return can & turning & ok


def output_names(comps, compliant: bool, first=()) -> list[str]:
    """The output columns of a row in table order: the scene's own `first` (the sphere's
    observables, a body scene's `loss_coefficient`), then the solution's (see `solution_columns`)."""
    names = list(first)
    names += [f"impulse_{c}" for c in comps] + [f"v_plus_{c}" for c in comps]
    if compliant:
        return names + [*COMPLIANT_FIELDS, "energy_gain", "regime", "status"]
    names += [
        *SCALAR_FIELDS,
        *(f"coef_{name}" for name in _COEFFICIENTS),
        "energy_gain",
        "regime",
        "num_steps",
        "used_ode",
        "status",
    ]
    return names
