"""The scenes a sweep evaluates, one class each: what a scene is (its inputs and their defaults, its
validation, its output columns and its row function, rigid and compliant) belongs to the scene, so
that the driver never asks which scene it runs.

A scene is a frozen dataclass, not an equinox Module: it holds no arrays, only static choices (a
sphere's `particle`, a user's callable), and is part of the key of the compiled programs' cache.
"""

import abc
import dataclasses
import math
from collections.abc import Callable, Mapping
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from .._observables import sphere_rebound
from .._options import SolveOptions
from .._restitution import RULE_KINDS
from .._safe_math import pack
from .._solution import SCALAR_FIELDS, STATUS_NAMES
from .._solve import default_tolerances
from .._sphere import OBSERVABLES, solid_sphere_inertia
from .._sphere_kernel import approach_outside, sphere_impact
from ._rows import (
    SUCCESS,
    compliant_status,
    components,
    contact_columns,
    energy_gain,
    ode_mask,
    output_names,
    regime,
    solution_columns,
)

__all__ = [
    "AbstractSweepScene",
    "SweepCallable",
    "SweepGeneric",
    "SweepRod",
    "SweepSphere",
]

#: The columns of `columns="observables"` for a scene without the sphere's observables.
_CONTACT_OBSERVABLES = (
    "loss_coefficient",
    "coef_newton",
    "coef_poisson",
    "coef_stronge",
    "coef_ivanov",
    "regime",
    "energy_gain",
    "status",
)


@dataclasses.dataclass(frozen=True)
class AbstractSweepScene(abc.ABC):
    """A scene of [`jaximpact.sweep`][]: its inputs, their defaults and checks, its output columns and
    the row function that evaluates one row (under `jax.vmap`).

    A subclass sets the class attributes and implements `row`; the other methods have defaults that
    suit a scene whose inputs are scalars and whose row solves a contact (`contact_row`). The sweep
    calls, in order: `with_options` (the static keyword options of `sweep(...)`), `complete`
    (validate the given inputs and add the defaults), `check` (the inputs' per-row shapes and, where
    constant or swept, their values), `configure` (the contact's dimension and static choices),
    `output_names`, then `row` inside the compiled program.

    **Class attributes:**

    - `name`: the scene's name (`sweep("sphere")` resolves it through `SWEEP_SCENES`).
    - `inputs`: its input names, in table order (None: any, as for a user's callable).
    - `defaults`: the default of an input (None: optional, absent unless given).
    - `required`: the inputs that must be given (swept or constant).
    - `options`: the static keyword options (fields of the dataclass; not sweepable).
    - `observables`: the columns of `columns="observables"`.
    """

    name: ClassVar[str]
    inputs: ClassVar[tuple[str, ...] | None] = None
    defaults: ClassVar[Mapping[str, Any]] = {}
    required: ClassVar[tuple[str, ...]] = ("mu", "coef")
    options: ClassVar[tuple[str, ...]] = ()
    observables: ClassVar[tuple[str, ...]] = _CONTACT_OBSERVABLES
    scalar_inputs: ClassVar[bool] = True  # every input one number per row
    # Whether a 3-D frictional row's slip can turn (then the rows that turn go through diffrax:
    # `configure` sets `static["partition"]`); a sphere's never does.
    may_turn: ClassVar[bool] = True

    @property
    def display_name(self) -> str:
        """The scene's name in the result (`SweepResult.scene`)."""
        return self.name

    def key(self):
        """A hashable key of the scene's compiled rows (None: do not cache them)."""
        try:
            hash(self)
        except TypeError:
            return None
        return self

    def with_options(self, params: dict) -> "AbstractSweepScene":
        """The scene with its static options taken out of `params` (the sweep's keyword inputs)."""
        for k in _ALL_OPTIONS:
            if k in params and k not in self.options:
                owners = [s.name for s in SWEEP_SCENES.values() if k in s.options]
                raise ValueError(f"{k}= is an option of the {', '.join(owners)} scene only")
        given = {k: bool(params.pop(k)) for k in self.options if k in params}
        return dataclasses.replace(self, **given) if given else self

    def complete(self, swept: dict, consts: dict, given: set) -> None:
        """Check the input names, and add the defaults to the constants `consts` (in place)."""
        if self.inputs is not None:
            unknown = [k for k in list(swept) + list(consts) if k not in self.inputs]
            if unknown:
                raise ValueError(
                    f"{self.name} scene: unknown input {unknown[0]!r}; its inputs are "
                    f"{', '.join(self.inputs)}"
                    + (f" (and the option {', '.join(self.options)})" if self.options else "")
                )
        for k, d in self.defaults.items():
            if k not in given and d is not None:
                consts.setdefault(k, d)
        missing = [k for k in self.required if k not in swept and k not in consts]
        if missing:
            raise ValueError(
                f"{self.display_name} scene: the input {missing[0]!r} is required: sweep it "
                f"(grid/table) or pass it as a constant ({missing[0]}=...)"
            )

    def order(self, names) -> list[str]:
        """The input names in table order."""
        if self.inputs is None:
            return list(names)
        rank = {k: i for i, k in enumerate(self.inputs)}
        return sorted(names, key=lambda k: rank[k])

    def check(self, shapes: dict, values: Callable[[str], np.ndarray | None]) -> None:
        """Check the inputs' per-row `shapes`, and their values where known (`values(name)`: the
        constant or the swept values, None if absent)."""
        if self.scalar_inputs:
            for k, s in shapes.items():
                if s != ():
                    raise ValueError(
                        f"{self.name} scene: {k} must be a scalar per row, got shape {s}"
                    )

    def check_compliance(self) -> None:
        """Refuse a compliant sweep of this scene where it has no compliant model (the default:
        every scene that solves a contact has one, `solve(..., compliance=...)`)."""
        return None

    def configure(self, inputs, static: dict, dtype, options: SolveOptions, compliance) -> int:
        """Set the scene's static choices in `static` (`frictionless` is set already) and return
        the contact's dimension (2 or 3). The default: a planar contact."""
        return 2

    def partition(self, dim: int, static: dict, options: SolveOptions, compliance) -> bool:
        """Whether the rows whose slip can turn are integrated apart from the closed-form rows."""
        return bool(
            self.may_turn
            and dim == 3
            and not static["frictionless"]
            and options.method == "auto"
            and compliance is None  # (a compliant row is always integrated)
        )

    def has_bodies(self, static: dict) -> bool:
        """Whether the scene has bodies (then `loss_coefficient`, the bodies' energy lost)."""
        return True

    def output_names(self, dim: int, static: dict, compliant: bool) -> list[str]:
        """The output columns of a row, in table order."""
        first = ("loss_coefficient",) if self.has_bodies(static) else ()
        return output_names(components(dim), compliant, first)

    @abc.abstractmethod
    def row(self, g: dict, *, rule_cls, static: dict, options: SolveOptions, mode: str,
            compliance) -> dict:  # fmt: skip
        """The output columns of one row: `g` maps every input to its value in the row (constants
        included), `rule_cls` is the rule, `static` the scene's static choices, `mode` `"cf"` (the
        closed-form program; with `static["partition"]` it also returns `_needs_ode`, the rows to
        integrate) or `"ode"` (the rows integrated), `compliance` a compliant law or None."""


@dataclasses.dataclass(frozen=True)
class SweepSphere(AbstractSweepScene):
    """A sphere on a fixed plane ([`jaximpact.sphere_rebound`][]): `sweep("sphere")`.

    Inputs (default): `angle_deg` (required; in `[0, 90]` degrees from the normal, as in the data
    files: outside it, or with a negative speed, a row's status is `invalid_input`; 90 degrees or
    speed 0 is `no_impact`, with NaN observables), `speed_m_s` (1), `spin_rad_s` (0, spin about
    `+y`: the planar case), `spin_x_rad_s`, `spin_z_rad_s` (absent; giving either makes the scene
    3-D, still closed form), `mu`, `coef` (required), `radius` (1), `mass` (1), `inertia` (a solid
    sphere, `2/5 m R^2`).

    **Arguments:**

    - `particle`: a particle (no rotation, `C = 1/m`: the paper's section 5); then a nonzero spin
        input is a `ValueError`, as in [`jaximpact.sphere_rebound`][]. Also `sweep(...,
        particle=True)`.

    Output columns: the observables ([`jaximpact.OBSERVABLES`][]), the centre's velocity and the
    angular velocity after impact (`centre_velocity_x`, ..., `angular_velocity_z`), then the
    solution's (`impulse_t1`, ...). A sphere's slip never turns: every row is closed form.
    """

    particle: bool = False

    name = "sphere"
    inputs = (
        "angle_deg",
        "speed_m_s",
        "spin_rad_s",
        "spin_x_rad_s",
        "spin_z_rad_s",
        "mu",
        "coef",
        "radius",
        "mass",
        "inertia",
    )
    defaults = {
        "speed_m_s": 1.0,
        "spin_rad_s": 0.0,
        "spin_x_rad_s": None,
        "spin_z_rad_s": None,
        "radius": 1.0,
        "mass": 1.0,
        "inertia": None,
    }
    required = ("angle_deg", "mu", "coef")
    options = ("particle",)
    observables = (*OBSERVABLES, "regime", "energy_gain", "status")
    may_turn = False  # C is tangentially isotropic: the slip never turns

    _SPINS = ("spin_rad_s", "spin_x_rad_s", "spin_z_rad_s")

    def check(self, shapes, values):
        super().check(shapes, values)
        if self.particle:
            # as `sphere_on_plane` and `sphere_rebound`: a particle cannot spin
            for k in self._SPINS:
                v = values(k)
                if v is not None and np.any(v != 0):
                    raise ValueError(
                        f"sphere scene: a particle cannot spin, got {k} = "
                        f"{np.unique(v[v != 0])[:3]}; drop it or set particle=False"
                    )

    def configure(self, inputs, static, dtype, options, compliance):
        static["three_d"] = bool({"spin_x_rad_s", "spin_z_rad_s"} & set(inputs.shapes))
        return 3  # (a planar row's t2 components are 0)

    def output_names(self, dim, static, compliant):
        first = [*OBSERVABLES]
        first += [f"centre_velocity_{c}" for c in "xyz"]
        first += [f"angular_velocity_{c}" for c in "xyz"]
        return output_names(components(dim), compliant, first)

    @staticmethod
    def _spins(g, static, dtype) -> tuple:
        """The row's spin components `(w_x, w_y, w_z)` (`w_y` alone in the plane: `(0, w_y, 0)`)."""
        zero = jnp.zeros((), dtype)
        if static["three_d"]:
            return (g.get("spin_x_rad_s", zero), g["spin_rad_s"], g.get("spin_z_rad_s", zero))
        return (zero, g["spin_rad_s"], zero)

    @classmethod
    def _spin(cls, g, static, dtype):
        """The row's `spin` argument of `sphere_rebound`: a 3-vector, or `w_y` in the plane."""
        if static["three_d"]:
            return jnp.stack(cls._spins(g, static, dtype))
        return g["spin_rad_s"]

    def check_compliance(self):
        if self.particle:
            raise ValueError(
                "sweep: particle=True has no compliant model (the tangential spring needs the "
                "sphere's rotation): drop particle, or compliance=None for the rigid particle"
            )

    def _inertia(self, g):
        return (
            solid_sphere_inertia(g["mass"], g["radius"])
            if g.get("inertia") is None
            else g["inertia"]
        )

    def row(self, g, *, rule_cls, static, options, mode, compliance):
        if compliance is not None:
            return self.compliant_row(g, rule_cls=rule_cls, static=static, options=options,
                                      compliance=compliance)  # fmt: skip
        if options.method not in ("auto", "closed_form"):
            return self.solve_row(g, rule_cls=rule_cls, static=static, options=options)
        return self.kernel_row(g, rule_cls=rule_cls, static=static, options=options)

    def kernel_row(self, g, *, rule_cls, static, options):
        """A sphere's row by its own closed form (`_sphere_kernel`, the kernel of `sphere_rebound`):
        the observables, `regime`, `energy_gain` and `status` come out of one loop (`pack`), the
        other columns are the same formulas' other results."""
        three_d = static["three_d"]
        dtype = g["angle_deg"].dtype
        # Every input as a per-row value (a constant plus 0 * the row's angle: exact for a finite
        # angle, NaN with a NaN angle, whose row is invalid either way), so that no arithmetic on
        # the constants alone is hoisted out of the loop: where XLA computes it (a scalar before
        # the loop, or in the loop, contracted into a multiply-add) depends on how the rows are
        # split over the devices, and the last bit of a result with it.
        row_zero = 0.0 * g["angle_deg"]
        g = {k: (v + row_zero if k != "angle_deg" and v is not None else v) for k, v in g.items()}
        zero = jnp.zeros((), dtype)
        spin = self._spins(g, static, dtype)
        mu = None if static["frictionless"] else jnp.asarray(g["mu"], dtype)
        m = jnp.asarray(g["mass"], dtype)
        R = jnp.asarray(g["radius"], dtype)
        J = self._inertia(g)
        rtol = options.rtol
        rtol = default_tolerances(dtype)["rtol"] if rtol is None else rtol
        lo, hi = rule_cls.bounds
        r = sphere_impact(
            jnp.asarray(g["angle_deg"], dtype),
            jnp.asarray(g["speed_m_s"], dtype),
            spin,
            mu,
            int(RULE_KINDS[rule_cls.name]),
            jnp.asarray(g["coef"], dtype),
            m,
            R,
            jnp.asarray(J, dtype),
            lo=jnp.asarray(lo, dtype),
            hi=jnp.asarray(hi, dtype),
            rtol=jnp.asarray(rtol, dtype),
            particle=self.particle,
            planar=not three_d,
        )
        # the contact frame (t1, t2, n); a planar row's t2 components are 0
        t2 = (zero,) if not three_d else ()
        I = (*r.impulse_t, *t2, r.impulse_n)
        Vp = (*r.v_plus_t, *t2, r.v_plus_n)
        Vm = (*r.v_minus_t, *t2, r.v_minus_n)
        code = r.status
        gain = energy_gain(Vm, Vp, I, r.energy_change)
        packed = (*(r.observables[k] for k in OBSERVABLES), regime(code, r.stuck, r.reversed))
        packed = pack(*packed, gain, code.astype(jnp.int8))
        out = dict(zip(OBSERVABLES, packed[:5]))
        for c, x in zip("xyz", r.velocity):
            out[f"centre_velocity_{c}"] = x
        for c, x in zip("xyz", r.spin):
            out[f"angular_velocity_{c}"] = x
        for c, x in zip(("t1", "t2", "n"), I):
            out[f"impulse_{c}"] = x
        for c, x in zip(("t1", "t2", "n"), Vp):
            out[f"v_plus_{c}"] = x
        for name in SCALAR_FIELDS:
            out[name] = getattr(r, name)
        for name in ("newton", "poisson", "stronge", "ivanov"):
            out[f"coef_{name}"] = getattr(r, name)
        out["num_steps"] = jnp.zeros((), jnp.int32)
        out["used_ode"] = jnp.asarray(False)
        out["regime"] = packed[5]
        out["status"] = packed[7]
        out["energy_gain"] = packed[6]
        return out

    def _embedded(self, sol, static, dtype):
        """The solution's impulse and `V+` in the frame `(t1, t2, n)` (a planar row's t2 is 0)."""
        if static["three_d"]:
            return sol.impulse, sol.v_plus
        z = jnp.zeros((), dtype)
        I = jnp.stack([sol.impulse[0], z, sol.impulse[1]])
        v_plus = jnp.stack([sol.v_plus[0], z, sol.v_plus[1]])
        return I, v_plus

    @staticmethod
    def _body_columns(o, unmeasured=None) -> dict:
        out = {name: getattr(o, name) for name in OBSERVABLES}
        if unmeasured is not None:
            out = {k: jnp.where(unmeasured, jnp.nan, v) for k, v in out.items()}
        for i, c in enumerate("xyz"):
            out[f"centre_velocity_{c}"] = o.velocity[i]
        for i, c in enumerate("xyz"):
            out[f"angular_velocity_{c}"] = o.spin[i]
        return out

    def _rebound(self, g, static, rule_cls, options, angle_deg, speed, mu, **kwargs):
        """`sphere_rebound` of the row (`throw=False`: a row's failure is its status)."""
        return sphere_rebound(
            angle_deg,
            speed,
            mu=mu,
            rule=rule_cls(g["coef"]),
            radius=g["radius"],
            mass=g["mass"],
            inertia=g.get("inertia"),
            spin=self._spin(g, static, g["angle_deg"].dtype),
            throw=False,
            options=options,
            **kwargs,
        )

    def _k_t(self, g):
        """The tangential entry of the sphere's `C = diag(k_t, k_t, 1/m)` (2.3)."""
        m, R = g["mass"], g["radius"]
        return 1.0 / m if self.particle else 1.0 / m + R * R / self._inertia(g)

    def solve_row(self, g, *, rule_cls, static, options):
        """A sphere's row through `sphere_rebound` on `solve`'s path (any `method`)."""
        dtype = g["angle_deg"].dtype
        mu = None if static["frictionless"] else g["mu"]
        # A sphere's slip never turns: "auto" is the closed form, asked for directly so that no
        # integrator is built into the program.
        if options.method == "auto":
            options = options.replace(method="closed_form")
        o = self._rebound(g, static, rule_cls, options, g["angle_deg"], g["speed_m_s"], mu,
                          particle=self.particle)  # fmt: skip
        sol = o.solution
        I, v_plus = self._embedded(sol, static, dtype)
        m, k_t = g["mass"], self._k_t(g)
        CI = jnp.stack([k_t * I[0], k_t * I[1], I[2] / m])
        out = self._body_columns(o)
        out.update(solution_columns(sol, ("t1", "t2", "n"), v_plus - CI, I, v_plus))
        return out

    def compliant_row(self, g, *, rule_cls, static, options, compliance):
        """A sphere row of a compliant sweep: `sphere_rebound(..., compliance=...)`."""
        from .._validation import _invalid_codes

        dtype = g["angle_deg"].dtype
        zero = jnp.zeros((), dtype)
        deg, speed = g["angle_deg"], g["speed_m_s"]
        outside = approach_outside(deg, speed)
        mu = zero if static["frictionless"] else g["mu"]
        deg_in = jnp.where(outside, jnp.nan, deg)
        speed_in = jnp.where(deg == 90, 0.0, speed)  # grazing: no impact (cos(pi/2) is not 0)
        o = self._rebound(g, static, rule_cls, options, deg_in, speed_in, mu, compliance=compliance)
        sol = o.solution
        m, k_t = g["mass"], self._k_t(g)
        I, v_plus = self._embedded(sol, static, dtype)
        if static["three_d"]:
            C = jnp.diag(jnp.stack([k_t, k_t, 1.0 / m]))
        else:
            C = jnp.diag(jnp.stack([k_t, 1.0 / m]))
        v_minus = v_plus - jnp.stack([k_t * I[0], k_t * I[1], I[2] / m])
        vm = v_minus if static["three_d"] else jnp.stack([v_minus[0], v_minus[2]])
        status = compliant_status(sol, _invalid_codes(C, vm, mu, g["coef"], 0.0, 1.0), outside)
        unmeasured = (status != SUCCESS) & (status != STATUS_NAMES.index("max_phases_reached"))
        unmeasured = unmeasured & (status != STATUS_NAMES.index("max_steps_reached"))
        out = self._body_columns(o, unmeasured)
        out.update(solution_columns(sol, ("t1", "t2", "n"), v_minus, I, v_plus, status=status))
        return out


@dataclasses.dataclass(frozen=True)
class SweepRod(AbstractSweepScene):
    """The end of a rod on a plane ([`jaximpact.rod_on_plane`][]): `sweep("rod")`.

    Inputs (default): the contact velocity as `angle_deg` (from the normal, in `[0, 90]`, as the
    sphere's) and `speed_m_s` (1), or as `v_n` and `v_t` (0); `phi` (pi/4 rad, in `(0, pi)`),
    `half_length` (1), `mass` (1), `inertia` (`m L^2 / 3`, a uniform thin rod), `omega` (0), `mu`,
    `coef`. Output columns: `loss_coefficient`, then the planar solution's (`impulse_t`, ...).
    """

    name = "rod"
    inputs = (
        "angle_deg",
        "speed_m_s",
        "v_n",
        "v_t",
        "phi",
        "half_length",
        "mass",
        "inertia",
        "omega",
        "mu",
        "coef",
    )
    defaults = {
        "angle_deg": None,
        "speed_m_s": None,
        "v_n": None,
        "v_t": None,
        "phi": math.pi / 4,
        "half_length": 1.0,
        "mass": 1.0,
        "inertia": None,
        "omega": 0.0,
    }

    def complete(self, swept, consts, given):
        nt, at = bool({"v_n", "v_t"} & given), bool({"angle_deg", "speed_m_s"} & given)
        if nt and at:
            raise ValueError(
                "rod scene: give the contact velocity either as angle_deg/speed_m_s or as v_n/v_t, "
                "not both"
            )
        if nt and "v_n" not in given:
            raise ValueError("rod scene: v_t is given but v_n (the normal velocity) is not")
        if not nt and "angle_deg" not in given:
            raise ValueError(
                "rod scene: the input 'angle_deg' is required (or give the contact velocity as "
                "v_n, v_t): sweep it (grid/table) or pass it as a constant"
            )
        if nt and "v_t" not in given:
            consts["v_t"] = 0.0
        if not nt and "speed_m_s" not in given:
            consts["speed_m_s"] = 1.0
        super().complete(swept, consts, given)

    def check(self, shapes, values):
        super().check(shapes, values)
        phi = values("phi")
        if phi is not None and not np.all((phi > 0) & (phi < math.pi)):
            raise ValueError(
                "rod scene: phi (radians) must lie in (0, pi) so that the rod rises from the plane"
            )
        for k in ("half_length", "inertia"):
            v = values(k)
            if v is not None and not np.all(np.isfinite(v) & (v > 0)):
                raise ValueError(f"rod scene: {k} must be positive and finite")

    def configure(self, inputs, static, dtype, options, compliance):
        static["velocity"] = "nt" if "v_n" in inputs.shapes else "angle"
        return 2

    def row(self, g, *, rule_cls, static, options, mode, compliance):
        from .._scenes import rod_on_plane

        outside = None
        if static["velocity"] == "nt":
            v_n, v_t = g["v_n"], g["v_t"]
        else:
            # the sphere's domain (and the data files'): [0, 90] degrees, speed >= 0; 90 is grazing
            deg, speed = g["angle_deg"], g["speed_m_s"]
            a = jnp.deg2rad(deg)
            outside = approach_outside(deg, speed)
            v_n = jnp.where(deg == 90, 0.0, -speed * jnp.cos(a))
            v_n = jnp.where(outside, jnp.nan, v_n)
            v_t = speed * jnp.sin(a)
        m, L = g["mass"], g["half_length"]
        J = m * L * L / 3.0 if g.get("inertia") is None else g["inertia"]
        scene = rod_on_plane(
            half_length=L, mass=m, inertia=J, phi=g["phi"], v_n=v_n, v_t=v_t, omega=g["omega"]
        )
        mu = None if static["frictionless"] else g["mu"]
        return contact_columns(
            scene.C, scene.v_minus, g, rule_cls, mu, options,
            kinetic_energy=scene.kinetic_energy(), outside=outside, compliance=compliance,
        )  # fmt: skip


@dataclasses.dataclass(frozen=True)
class SweepGeneric(AbstractSweepScene):
    """A contact given directly: `C` (`(3, 3)` or `(2, 2)` per row) and `v_minus`, with `mu` and
    `coef`: `sweep("generic")`."""

    name = "generic"
    inputs = ("C", "v_minus", "mu", "coef")
    required = ("C", "v_minus", "mu", "coef")
    scalar_inputs = False

    def configure(self, inputs, static, dtype, options, compliance):
        sc, sv = inputs.shapes["C"], inputs.shapes["v_minus"]
        if len(sc) != 2 or sc[0] != sc[1] or sc[0] not in (2, 3):
            raise ValueError(
                "generic scene: C must be (3, 3) or (2, 2) per row (a table column of shape "
                f"(N, 3, 3)), got per-row shape {sc}"
            )
        if sv != (sc[0],):
            raise ValueError(
                f"generic scene: v_minus must have per-row shape ({sc[0]},) to match C, got {sv}"
            )
        return sc[0]

    def has_bodies(self, static):
        return False

    def contact(self, g):
        """The row's `C`, `V-` and the bodies' kinetic energy before impact (None: no bodies)."""
        return g["C"], g["v_minus"], None

    def row(self, g, *, rule_cls, static, options, mode, compliance):
        C, v, kinetic = self.contact(g)
        if static["partition"]:
            options = options.replace(method="closed_form" if mode == "cf" else "auto")
        mu = None if static["frictionless"] else g["mu"]
        out = contact_columns(
            C, v, g, rule_cls, mu, options, kinetic_energy=kinetic, compliance=compliance
        )
        if static["partition"] and mode == "cf":
            out["_needs_ode"] = ode_mask(C, v, g["mu"])
        return out


@dataclasses.dataclass(frozen=True)
class SweepCallable(SweepGeneric):
    """A user's scene: `fn` maps a row's inputs (keyword arguments; all but `mu` and `coef`) to a
    [`jaximpact.Scene`][] or a pair `(C, v_minus)`; it must be traceable (it runs under
    `jax.vmap`). `sweep(fn)`."""

    fn: Callable = None  # type: ignore[assignment]

    name = "callable"
    inputs = None
    required = ("mu", "coef")

    @property
    def display_name(self) -> str:
        return getattr(self.fn, "__name__", "callable")

    def configure(self, inputs, static, dtype, options, compliance):
        """Trace the user's scene once (abstractly): its dimension, and whether it has bodies and
        friction."""
        row = {k: jax.ShapeDtypeStruct(s, dtype) for k, s in inputs.shapes.items()
               if k not in ("mu", "coef")}  # fmt: skip
        box = {}

        def f(r):
            made = self.fn(**r)
            if hasattr(made, "C") and hasattr(made, "v_minus"):
                box["scene"] = True
                box["friction"] = bool(getattr(made, "friction", True))
                return made.C, made.v_minus
            try:
                C, v = made
            except (TypeError, ValueError):
                raise ValueError(
                    "scene callable must return a jaximpact.Scene or a pair (C, v_minus); got "
                    f"{type(made).__name__}"
                ) from None
            box["scene"] = False
            box["friction"] = True
            return jnp.asarray(C), jnp.asarray(v)

        C, v = jax.eval_shape(f, row)
        if len(C.shape) != 2 or C.shape[0] != C.shape[1] or C.shape[0] not in (2, 3):
            raise ValueError(f"scene callable: C must be (3, 3) or (2, 2), got {C.shape}")
        if v.shape != (C.shape[0],):
            raise ValueError(f"scene callable: v_minus must be ({C.shape[0]},), got {v.shape}")
        static["bodies"] = box["scene"]
        static["frictionless"] = static["frictionless"] or not box["friction"]
        return C.shape[0]

    def has_bodies(self, static):
        return static["bodies"]

    def contact(self, g):
        kwargs = {k: val for k, val in g.items() if k not in ("mu", "coef")}
        made = self.fn(**kwargs)
        kinetic = None
        if hasattr(made, "C") and hasattr(made, "v_minus"):
            C, v, kinetic = made.C, made.v_minus, made.kinetic_energy()
        else:
            C, v = made
        return jnp.asarray(C, g["coef"].dtype), jnp.asarray(v, g["coef"].dtype), kinetic


#: The built-in scenes by name (`sweep("sphere")`); a callable is a `SweepCallable`.
SWEEP_SCENES: dict[str, AbstractSweepScene] = {
    s.name: s for s in (SweepSphere(), SweepRod(), SweepGeneric())
}
_ALL_OPTIONS = tuple(k for s in SWEEP_SCENES.values() for k in s.options)

#: The built-in scenes' names; `scene` may also be a callable or a scene instance (see `sweep`).
SCENES: tuple[str, ...] = tuple(SWEEP_SCENES)


def resolve_scene(scene) -> AbstractSweepScene:
    """The scene of `sweep(scene)`: a name, a scene instance, or a callable."""
    if isinstance(scene, AbstractSweepScene):
        return scene
    if isinstance(scene, type) and issubclass(scene, AbstractSweepScene):
        return scene()
    if isinstance(scene, str) and scene in SWEEP_SCENES:
        return SWEEP_SCENES[scene]
    if callable(scene) and not isinstance(scene, str):
        return SweepCallable(fn=scene)
    raise ValueError(
        f"scene must be one of {', '.join(SCENES)}, a jaximpact.AbstractSweepScene or a callable "
        f"returning a Scene or (C, v_minus); got {scene!r}"
    )
