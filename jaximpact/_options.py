"""`jaximpact.SolveOptions`: the solver options of every entry point, as one validated Module.

`solve`, `impulse_path`, `sphere_rebound`, `sweep` and `fit` take `options=SolveOptions(...)`, and the
command line builds one from its flags (`_cli.solve_options_from_args`), so the same options give the
same numbers through every entry point. `solve`'s keywords (`rtol=`, `method=`, ...) are a shorthand
that builds the same Module.

Static structure (the solvers, the adjoint, the step limits, the method) is static: a change of one
of them is a new compiled program. The tolerances and the stick threshold are data (a Python float or
an array, also a traced one): one compiled solve serves every value.
"""

import dataclasses
import math
import warnings
from typing import Any, Literal

import diffrax as dfx
import equinox as eqx
import numpy as np
from jaxtyping import ArrayLike, Float

from ._restitution import _is_concrete

Method = Literal["auto", "closed_form", "ode", "angle"]
METHODS: tuple[str, ...] = ("auto", "closed_form", "ode", "angle")
"""The values of `SolveOptions.method`."""

_KVAERNO5 = dfx.Kvaerno5()

#: The solvers the command line names (`--solver`).
SOLVER_NAMES: dict[str, type[dfx.AbstractAdaptiveSolver]] = {
    "dopri5": dfx.Dopri5,
    "dopri8": dfx.Dopri8,
    "tsit5": dfx.Tsit5,
    "kvaerno5": dfx.Kvaerno5,
}


def _check_tolerance(name: str, x: Any, allow_zero: bool = False) -> None:
    if x is None:
        return
    numeric = isinstance(x, (int, float, np.ndarray, np.generic)) or hasattr(x, "shape")
    if isinstance(x, (str, bytes, bool)) or not numeric:  # (a jax array or tracer has a shape)
        raise TypeError(
            f"jaximpact.SolveOptions: {name} must be a number or a scalar array (or None for the "
            f"dtype's default); got {type(x).__name__}"
        )
    if np.ndim(x) != 0:
        raise ValueError(
            f"jaximpact.SolveOptions: {name} must be a scalar (one value for the whole call); got "
            f"shape {np.shape(x)}. For per-row tolerances, vmap over a function that builds the "
            "options from its argument."
        )
    if _is_concrete(x):
        value = float(np.asarray(x))
        ok = math.isfinite(value) and (value >= 0 if allow_zero else value > 0)
        if not ok:
            bound = ">= 0" if allow_zero else "> 0"
            raise ValueError(
                f"jaximpact.SolveOptions: {name} must be a finite number {bound}; got {value:g}. "
                f"Pass e.g. {name}=1e-8, or None for the dtype's default."
            )


class SolveOptions(eqx.Module):
    """How a contact is solved: the options of [`jaximpact.solve`][] (and of every entry point that
    solves: `impulse_path`, `sphere_rebound`, `sweep`, `fit`, the command line).

    Every field has a default that depends on nothing but the dtype (`None` where the dtype decides).

    **Fields:**

    - `rtol`, `atol`: tolerances of the integration, relative to the contact's own scale (`|V-|`
        and `tr(C) / dim`). Default (`None`): [`jaximpact.default_tolerances`][] (`1e-11`, `1e-13`
        in float64; `1e-5`, `1e-7` in float32); for a compliant contact
        [`jaximpact.default_compliant_tolerances`][]. Data, not static: a Python float or a
        scalar array (also a traced one).
    - `solver`: any adaptive diffrax solver. Default: `diffrax.Dopri8()` in float64,
        `diffrax.Tsit5()` in float32; for a compliant contact `diffrax.Dopri5()`.
    - `max_steps`: the step limit of each integrated phase (static).
    - `stick_tol`: the slip speed, relative to `|V-|`, below which a rigid slip phase is closed
        analytically (default `10 rtol`, never below `100 atol`). Data. Not used by a compliant
        contact.
    - `method`: `"auto"` (the cheapest path that meets `rtol`), `"closed_form"` (treat the slip
        direction as fixed: exact only where it cannot turn), `"ode"` (integrate every slip phase,
        planar ones included) or `"angle"` (a turning 3-D slip phase solved loop-free in the slip
        angle; the rows it flags as hard, about 1 in 100 random contacts, are integrated, gathered
        into blocks of 64 under `jax.vmap` so that the integration runs over them only). `"auto"`
        takes the closed form where the slip direction cannot turn, and for a turning 3-D slip
        `"angle"` where the rtol asked for is no tighter than its accuracy (`rtol >= 1e-10` in
        float64, `>= 1e-5` in float32, a concrete number), else the integration (so at the
        float64 default rtol of 1e-11, and at a traced rtol, the diffrax path). Static. A
        compliant contact is always integrated in time and takes only `"auto"`.
    - `stiff_solver`: the implicit solver used instead of `solver` when `C` is ill-conditioned
        (`cond(C) > 1e5`); `None` never switches. Default `diffrax.Kvaerno5()`. Not used by a
        compliant contact.
    - `adjoint`: how the integrated slip phase is differentiated. Default (`None`): in forward
        mode whatever mode the caller differentiates in: its Jacobian in the inputs being
        differentiated (one forward-mode pass per input, batched) applied as a linear map, which
        reverse mode transposes (`jaximpact/_gather.py`), so that every order of `jit`, `vmap`,
        `jvp` and `grad` works with the defaults; a reverse-mode program of the integrated path
        then stores no checkpoints of every step, and runs 2 to 4 times faster than one through
        `diffrax.RecursiveCheckpointAdjoint` (measured: `jaximpact/_gather.py`). A diffrax
        adjoint instance is used as given on the integrated path (`RecursiveCheckpointAdjoint()`
        for diffrax's own reverse mode, `ForwardMode()` for forward mode only); the rows that the
        slip-angle path (`"angle"`, or `"auto"` at an rtol it meets) hands to the integrator are
        differentiated in forward mode whatever it says. The compliant contact's default is
        `RecursiveCheckpointAdjoint`, or `ForwardMode` where its inputs are differentiated in
        forward mode only (see [`jaximpact.solve`][]).
    - `max_phases`: the most loading/unloading and stick/slip phases of a compliant contact
        (static: the length of its scan). Not used by the rigid model.

    Invalid values are a `ValueError` (or `TypeError`) at construction naming the field and the fix.
    `options.replace(rtol=1e-8)` is a copy with some fields changed (validated again).
    """

    rtol: Float[ArrayLike, ""] | None = None
    atol: Float[ArrayLike, ""] | None = None
    solver: dfx.AbstractAdaptiveSolver | None = eqx.field(default=None, static=True)
    max_steps: int = eqx.field(default=4096, static=True)
    stick_tol: Float[ArrayLike, ""] | None = None
    method: Method = eqx.field(default="auto", static=True)
    stiff_solver: dfx.AbstractAdaptiveSolver | None = eqx.field(default=_KVAERNO5, static=True)
    adjoint: dfx.AbstractAdjoint | None = eqx.field(default=None, static=True)
    max_phases: int = eqx.field(default=8, static=True)

    def __check_init__(self):
        _check_tolerance("rtol", self.rtol)
        _check_tolerance("atol", self.atol)
        _check_tolerance("stick_tol", self.stick_tol)
        for name in ("max_steps", "max_phases"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(
                    f"jaximpact.SolveOptions: {name} must be a whole number >= 1 (static: one "
                    f"compiled program per value); got {value!r}"
                )
        if self.method not in METHODS:
            raise ValueError(
                f"jaximpact.SolveOptions: method must be one of {', '.join(map(repr, METHODS))}; "
                f"got {self.method!r}"
            )
        for name in ("solver", "stiff_solver"):
            value = getattr(self, name)
            if value is not None and not isinstance(value, dfx.AbstractAdaptiveSolver):
                raise TypeError(
                    f"jaximpact.SolveOptions: {name} must be an adaptive diffrax solver instance "
                    f"(e.g. diffrax.Dopri8()), or None; got {type(value).__name__}"
                )
        if self.adjoint is not None and not isinstance(self.adjoint, dfx.AbstractAdjoint):
            raise TypeError(
                "jaximpact.SolveOptions: adjoint must be a diffrax adjoint instance (e.g. "
                f"diffrax.ForwardMode()), or None; got {type(self.adjoint).__name__}"
            )

    def replace(self, **changes: Any) -> "SolveOptions":
        """A copy with the named fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def compliant_kwargs(self, adjoint: dfx.AbstractAdjoint | None = None) -> dict[str, Any]:
        """The keyword arguments of [`jaximpact.solve_compliant`][] these options give (its own
        defaults where a field is `None`); `adjoint` replaces a `None` adjoint."""
        return dict(
            rtol=self.rtol,
            atol=self.atol,
            solver=self.solver,
            max_steps=self.max_steps,
            max_phases=self.max_phases,
            adjoint=self.adjoint if self.adjoint is not None else adjoint,
        )


FIELDS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(SolveOptions))
"""The field names of [`jaximpact.SolveOptions`][], in order."""


def options_from(
    options: "SolveOptions | None", keywords: dict[str, Any], where: str
) -> SolveOptions:
    """The one `SolveOptions` of a call that takes `options=` and (as a shorthand, or deprecated)
    the same fields as keywords: both together are an error; `path=` is the deprecated name of
    `method=`; an unknown keyword is a `TypeError` naming the fields."""
    keywords = dict(keywords)
    if "path" in keywords:
        if "method" in keywords:
            raise TypeError(f"{where}: pass method= only (path= is its deprecated old name)")
        warnings.warn(
            f"{where}: path= is deprecated, use method= (the same values)",
            DeprecationWarning,
            stacklevel=3,
        )
        keywords["method"] = keywords.pop("path")
    unknown = [k for k in keywords if k not in FIELDS]
    if unknown:
        raise TypeError(
            f"{where}: unknown option {unknown[0]!r}; the solver options are "
            f"{', '.join(FIELDS)} (jaximpact.SolveOptions)"
        )
    if options is None:
        return SolveOptions(**keywords)
    if not isinstance(options, SolveOptions):
        raise TypeError(
            f"{where}: options must be a jaximpact.SolveOptions; got {type(options).__name__}"
        )
    if keywords:
        raise TypeError(
            f"{where}: pass the solver options either as options=SolveOptions(...) or as keywords "
            f"({', '.join(keywords)}), not both; options.replace({next(iter(keywords))}=...) "
            "changes a field of an options object"
        )
    return options


def legacy_options(
    options: "SolveOptions | None", keywords: dict[str, Any], where: str
) -> SolveOptions:
    """`options_from` for the entry points beyond `solve`, whose solver keywords (`**solve_options`)
    are deprecated in favour of `options=`: they still work, with a `DeprecationWarning`."""
    if keywords:
        warnings.warn(
            f"{where}: solver options as keywords ({', '.join(keywords)}) are deprecated; pass "
            f"options=jaximpact.SolveOptions({', '.join(f'{k}=...' for k in keywords)})",
            DeprecationWarning,
            stacklevel=3,
        )
    return options_from(options, keywords, where)
