"""What experiments measure: a sphere rebounding from a fixed plane.

The plane is `z = 0`, its normal `n = +z` points into the sphere (body 1), the plane is body 2 (a fixed
half-space). The sphere approaches at `speed` with its centre's velocity at `angle_deg` from the
normal, in the `x-z` plane: `v- = speed (sin a, 0, -cos a)`. The contact point is `r = (0, 0, -R)` from
the centre, so the contact velocity is `V = v + w x r = (v_x - R w_y, v_y + R w_x, v_z)` (1.2) and, for a
sphere of mass `m` and moment of inertia `J`, `C = diag(k, k, 1/m)` with `k = 1/m + R^2/J` (2.3) in the
frame `(t1, t2, n) = (x, y, z)`. A particle (the paper's section 5) has `k = 1/m`.

Because `C` is isotropic tangentially and uncoupled from the normal, the slip direction of a sphere on
a plane never turns: every sphere impact is solved in closed form. With spin only about `y` (topspin or
backspin, the usual case and the data's) the scene is planar (the 2x2 contact of `solve`), else 3-D.
The closed form is the sphere's own (`_sphere_kernel`: the general one of `solve` reduced to scalar
formulas, equal to it to rounding, tested row for row with the same statuses); under
`jit(vmap(...))` its five observables are one loop over the batch. `method="ode"` (or `"angle"`)
solves through [`jaximpact.solve`][] instead, integrating the slip phase: a check.

The measured quantities, as the data files define them (`jaximpact/_data.py`):

- `normal_cor`: `-v_n+ / v_n-` of the centre;
- `tangential_cor`: `v_t+ / v_t-` of the centre (the component along the initial tangential velocity;
  NaN at normal incidence, where it is undefined);
- `loss_coefficient`: `-Delta T / T-`, translation and rotation;
- `rebound_spin_rad_s`: `|w+|`;
- `rebound_angle_deg`: the angle of the centre's rebound velocity from the normal.
"""

import functools
from typing import TYPE_CHECKING, Any, NamedTuple

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from ._bodies import _check_no_spin, _check_positive_scalar
from ._options import SolveOptions, legacy_options
from ._restitution import RULE_KINDS, AbstractRule, RuleSpec, _is_concrete, check_numeric
from ._safe_math import pack, safe_div, safe_sqrt
from ._solution import Coefficients, Solution, Status
from ._solve import default_tolerances, solve
from ._sphere import OBSERVABLES, solid_sphere_inertia
from ._sphere_kernel import approach_outside, body_outside, sphere_impact
from ._validation import _FAILURE_MESSAGES, _MESSAGES, _raise_eagerly

if TYPE_CHECKING:
    from ._compliance import AbstractCompliance


def _domain_text(where: str) -> str:
    return (
        f"{where}: the approach angle angle_deg must lie in [0, 90] degrees from the normal and the "
        "speed speed_m_s be >= 0 (pass throw=False to get the status invalid_input per row)"
    )


def _body_text(where: str) -> str:
    return (
        f"{where}: the radius, mass and moment of inertia must be > 0 (pass throw=False to get the "
        "status invalid_input per row)"
    )


def _domain_message(where: str, angle_deg, speed) -> str:
    a, v = np.atleast_1d(np.asarray(angle_deg)), np.atleast_1d(np.asarray(speed))
    a, v = np.broadcast_arrays(a, v)
    i = int(np.argmax(np.asarray(approach_outside(a, v))))
    return (
        f"{where}: angle_deg = {float(a[i]):g}, speed_m_s = {float(v[i]):g} is "
        "outside the domain: the approach angle must lie in [0, 90] degrees from the normal (90: "
        "grazing, no impact) and the speed be >= 0 (0: no impact); pass throw=False to get the "
        "status invalid_input per row"
    )


def sphere_domain(where: str, angle_deg, speed, mass, radius, inertia, spin, particle, throw):
    """The rows outside a sphere's domain: an approach angle outside `[0, 90]` degrees or a negative
    speed (the data files' domain), or a body that is not > 0 (`body_outside`). With `throw`, an
    error: raised where the inputs are concrete (a concrete body `check_sphere_inputs` refused
    already), else inside the program (`eqx.error_if` on the angle returned). Shared by the rigid
    and the compliant rebound. Returns `(angle_deg, outside)`."""
    angle_deg = jnp.asarray(angle_deg)
    speed = jnp.asarray(speed)
    approach = approach_outside(angle_deg, speed)
    _, _, m, R, J, _ = sphere_inputs(angle_deg, speed, mass, radius, inertia, spin)
    body = body_outside(m, R, J, particle)
    if throw:
        if _is_concrete(approach):
            if bool(np.any(np.asarray(approach))):
                raise ValueError(_domain_message(where, angle_deg, speed))
        else:
            angle_deg = eqx.error_if(angle_deg, approach, _domain_text(where))
        if not _is_concrete(body):
            angle_deg = eqx.error_if(angle_deg, body, _body_text(where))
    return angle_deg, approach | body


def sphere_approach(angle_deg, speed, a):
    """The centre's approach velocity `(v_x, v_y, v_z)` at `angle_deg` (`a` in radians), with no
    normal component at exactly 90 degrees (`cos(pi / 2)` is 6e-17 in floating point: grazing is no
    impact, as in the sphere's closed form)."""
    v_n = jnp.where(angle_deg == 90, 0.0, -speed * jnp.cos(a))
    return (speed * jnp.sin(a), jnp.zeros((), a.dtype), v_n)


class SphereRebound(eqx.Module):
    """The observables of one sphere-on-plane impact (a batch under `jax.vmap`), with the contact-level
    [`jaximpact.Solution`][] and the sphere's post-impact state.

    **Fields:** `normal_cor`, `tangential_cor`, `loss_coefficient`, `rebound_spin_rad_s`,
    `rebound_angle_deg` (see the module docstring), `velocity` and `spin` (the centre's velocity and
    the angular velocity after impact, world axes), `solution`.
    """

    normal_cor: Float[Array, "*batch"]
    tangential_cor: Float[Array, "*batch"]
    loss_coefficient: Float[Array, "*batch"]
    rebound_spin_rad_s: Float[Array, "*batch"]
    rebound_angle_deg: Float[Array, "*batch"]
    velocity: Float[Array, "*batch 3"]
    spin: Float[Array, "*batch 3"]
    solution: Solution

    def get(self, name: str) -> Array:
        """An observable by name (one of `jaximpact.OBSERVABLES`)."""
        if name not in OBSERVABLES:
            raise ValueError(
                f"unknown observable {name!r}: expected one of {', '.join(OBSERVABLES)}"
            )
        return getattr(self, name)


def sphere_rebound(
    angle_deg: Float[ArrayLike, ""],
    speed_m_s: Float[ArrayLike, ""],
    *,
    mu: Float[ArrayLike, ""] | float | None,
    rule: AbstractRule | RuleSpec,
    radius: float | Float[ArrayLike, ""],
    mass: float | Float[ArrayLike, ""],
    inertia: float | Float[ArrayLike, ""] | None = None,
    spin: Float[ArrayLike, ""] | Float[ArrayLike, "3"] | None = None,
    particle: bool = False,
    options: SolveOptions | None = None,
    compliance: "AbstractCompliance | None" = None,
    throw: bool = True,
    **solve_options,
) -> SphereRebound:
    """Rebound of a sphere from a fixed plane (module docstring), for any rule; jittable and vmappable
    over every numeric argument.

    **Arguments:**

    - `angle_deg`: angle of the approach velocity from the surface normal, degrees (0 = head-on).
    - `speed_m_s`: approach speed of the centre.
    - `mu`, `rule`: as for [`jaximpact.solve`][].
    - `radius`, `mass`: the sphere's; `inertia`: its moment of inertia about the centre (default a
      solid sphere, `2/5 m R^2`). Positive and finite (a `ValueError` naming the argument where
      they are concrete, as in [`jaximpact.sphere_on_plane`][]). Every numeric argument is one
      impact's scalar (`spin`: a scalar or a 3-vector): an array is a `ValueError` that points to
      `jax.vmap` and [`jaximpact.sweep`][].
    - `spin`: the angular velocity before impact: a scalar (rad/s about `+y`, the axis normal to the
      plane of incidence: the planar case) or a 3-vector (world axes: the 3-D case). Default none.
    - `particle`: treat the sphere as a particle (no rotation, `C = 1/m`): the paper's section 5.
      A nonzero `spin` is then a `ValueError` (as in [`jaximpact.sphere_on_plane`][]; a traced spin
      cannot be checked and is not felt).
    - `options`: the [`jaximpact.SolveOptions`][] of the contact's solve: the same `solution`
      as [`jaximpact.solve`][] of the sphere's `C` and contact velocity with these options.
    - `compliance`: `None` (the rigid contact) or a compliant contact law
      ([`jaximpact.HertzMindlin`][], [`jaximpact.LinearSpring`][]): the rebound of
      [`jaximpact.compliant_sphere_rebound`][] (same observables; `solution` is then a
      [`jaximpact.CompliantSolution`][]; `rule` must be `Stronge(eta)`; not with `particle`).
    - `throw`: as for [`jaximpact.solve`][] (`throw=False` in batches: per-row status).
    - `solve_options`: deprecated: the fields of `options` as keywords (a `DeprecationWarning`).

    **Returns:** a [`jaximpact.SphereRebound`][]. A row without an impact (status `no_impact`: an
    angle of 90 degrees, a speed of 0, or a spin that makes the contact separate) has NaN
    observables (nothing is measured), its `velocity` and `spin` unchanged. An angle outside
    `[0, 90]` or a negative speed is a `ValueError` (`throw=True`) or the status `invalid_input`
    with NaN values (`throw=False`): the same inputs the data files reject
    ([`jaximpact.load_csv`][]).
    """
    where = "jaximpact.sphere_rebound"
    check_sphere_inputs(
        where, angle_deg=angle_deg, speed_m_s=speed_m_s, radius=radius, mass=mass,
        inertia=inertia, spin=spin,
    )  # fmt: skip
    if particle:
        _check_no_spin(spin, where)  # as `sphere_on_plane`: a particle cannot spin
    options = legacy_options(options, solve_options, where)
    if compliance is not None:
        return _compliant_rebound(
            angle_deg, speed_m_s, mu, rule, radius, mass, inertia, spin, particle, options,
            compliance, throw,
        )  # fmt: skip
    planar = spin is None or jnp.ndim(spin) == 0
    speed = jnp.asarray(speed_m_s)
    angle_deg, outside = sphere_domain(
        where, angle_deg, speed, mass, radius, inertia, spin, particle, throw
    )
    call = _Call(angle_deg, speed, mu, rule, radius, mass, inertia, spin, particle, planar, options)
    if _kernel_applies(mu, rule, options):
        return _rebound_kernel(call, throw)
    return _rebound_solve(call, outside, throw)


class _Call(NamedTuple):
    """One `sphere_rebound` call's inputs as its checks leave them, which either way of solving it
    reads (`_rebound_kernel`: the sphere's closed form; `_rebound_solve`: through `solve`)."""

    angle_deg: Any
    speed: Any
    mu: Any
    rule: Any
    radius: Any
    mass: Any
    inertia: Any
    spin: Any
    particle: bool
    planar: bool
    options: SolveOptions

    def inputs(self):
        """`sphere_inputs`: the angle in radians, the speed, `m`, `R`, `J` and the spin, in one
        dtype."""
        return sphere_inputs(
            self.angle_deg, self.speed, self.mass, self.radius, self.inertia, self.spin
        )


def _kernel_applies(mu, rule, options: SolveOptions) -> bool:
    """Whether the sphere's own closed form (`_sphere_kernel`) serves the call: the paths that are
    exact for a sphere (`auto`, `closed_form`), a rule or `RuleSpec`, a scalar `mu`. Anything else
    (`method="ode"` or `"angle"`, arguments `solve` rejects) goes through `solve`, which integrates
    or raises as it always has. Of the options the closed form reads only `rtol` (the allowance of
    `still_approaching`); the others concern the integrated path, which a sphere never needs (its
    slip cannot turn)."""
    if options.method not in ("auto", "closed_form"):
        return False
    if not isinstance(rule, (AbstractRule, RuleSpec)):
        return False
    if isinstance(rule, RuleSpec):
        check_numeric(rule.k, "jaximpact.solve: the rule's coefficient", "a number")
    coef = rule.coefficient if isinstance(rule, AbstractRule) else rule.k
    if jnp.ndim(coef) != 0:
        return False
    if mu is not None:
        check_numeric(mu, "jaximpact.solve: mu", "a number (or None for no friction)")
        if jnp.ndim(mu) != 0:
            return False
    return True


def _rebound_kernel(c: _Call, throw: bool) -> SphereRebound:
    """`sphere_rebound` by the sphere's closed form: one fused loop under `jit(vmap(...))` for the
    five observables (issue 12)."""
    a, speed, m, R, J, w = c.inputs()
    dtype = a.dtype
    frictionless = c.mu is None or (isinstance(c.mu, (int, float)) and float(c.mu) == 0.0)
    muv = None if frictionless else jnp.asarray(c.mu, dtype)
    if isinstance(c.rule, AbstractRule):
        kind = int(RULE_KINDS[c.rule.name])
        coef = jnp.asarray(c.rule.coefficient, dtype)
        lo, hi = (jnp.asarray(b, dtype) for b in c.rule.bounds)
    else:
        kind = jnp.asarray(c.rule.kind, jnp.int32)
        coef = jnp.asarray(c.rule.k, dtype)
        lo = jnp.where(kind == RULE_KINDS["ivanov"], -1.0, 0.0).astype(dtype)
        hi = jnp.ones((), dtype)
    rtol = c.options.rtol
    rtol = jnp.asarray(default_tolerances(dtype)["rtol"] if rtol is None else rtol, dtype)
    r = sphere_impact(
        jnp.asarray(c.angle_deg, dtype),
        speed,
        (w[0], w[1], w[2]),
        muv,
        kind,
        coef,
        m,
        R,
        J,
        lo=lo,
        hi=hi,
        rtol=rtol,
        particle=c.particle,
        planar=c.planar,
    )
    code_dtype = jnp.asarray(Status.successful._value).dtype  # pyright: ignore
    status = jnp.asarray(r.status, code_dtype)
    eager = False
    if throw:
        # the errors `solve` raises, with its messages
        C, V = _contact_arrays(r, m, R, J, c.particle, c.planar, dtype)
        eager = all(_is_concrete(x) for x in (status, C, V, coef) + (() if muv is None else (muv,)))
        if eager:
            _raise_eagerly(C, V, muv, coef, lo, hi, c.rule)
            if int(np.asarray(status)) == int(Status.overflow._value):  # pyright: ignore
                raise ValueError(_FAILURE_MESSAGES[2])

    check = None
    if throw and not eager:
        # raised on the whole result, as `solve` does (no output can be used without the check)
        codes = sorted(_MESSAGES) + [int(Status.overflow._value)]  # pyright: ignore
        msgs = [_MESSAGES[c] for c in codes[:-1]] + [_FAILURE_MESSAGES[2]]
        hit = [status == c for c in codes]
        index = functools.reduce(
            lambda acc, i: jnp.where(hit[i], i, acc), range(len(codes)), jnp.zeros((), jnp.int32)
        )
        check = (functools.reduce(jnp.logical_or, hit), index, msgs)
    obs = dict(zip(OBSERVABLES, pack(*(r.observables[k] for k in OBSERVABLES))))
    sol = Solution(
        impulse=jnp.stack([*r.impulse_t, r.impulse_n]),
        v_plus=jnp.stack([*r.v_plus_t, r.v_plus_n]),
        energy_change=r.energy_change,
        energy_change_integral=r.energy_change_integral,
        normal_work=r.normal_work,
        p_compression=r.p_compression,
        p_min_energy=r.p_min_energy,
        p_end=r.p_end,
        p_stick=r.p_stick,
        stuck=r.stuck,
        reversed=r.reversed,
        coefficients=Coefficients(r.newton, r.poisson, r.stronge, r.ivanov),
        status=Status.successful,
        num_steps=jnp.zeros((), jnp.int32),
        used_ode=jnp.asarray(False),
    )
    sol = eqx.tree_at(lambda s: s.status._value, sol, status)  # pyright: ignore
    out = SphereRebound(**obs, velocity=jnp.stack(r.velocity), spin=jnp.stack(r.spin), solution=sol)
    if check is not None:
        out = eqx.branched_error_if(out, *check)
    return out


def _contact_arrays(r, m, R, J, particle, planar, dtype):
    """The contact's `C` and `V-` as `solve` receives them (for its eager validation's messages)."""
    k_t = 1.0 / m if particle else 1.0 / m + R * R / J
    if planar:
        C = jnp.diag(jnp.stack([jnp.asarray(k_t, dtype), jnp.asarray(1.0 / m, dtype)]))
    else:
        k_t = jnp.asarray(k_t, dtype)
        C = jnp.diag(jnp.stack([k_t, k_t, jnp.asarray(1.0 / m, dtype)]))
    V = jnp.stack([*r.v_minus_t, r.v_minus_n]).astype(dtype)
    return C, V


def _rebound_solve(c: _Call, outside, throw: bool) -> SphereRebound:
    """`sphere_rebound` through [`jaximpact.solve`][] (any method, e.g. `method="ode"`, which
    integrates the slip phase: a check of the closed form)."""
    a, speed, m, R, J, w = c.inputs()
    dtype = a.dtype
    if c.particle:
        w = jnp.zeros(3, dtype)
    # In components (tuples), stacked only where `solve` takes arrays (issue 12).
    zero = jnp.zeros((), dtype)
    v = sphere_approach(c.angle_deg, speed, a)
    if not throw:
        # solved as invalid (NaN), reported as invalid_input
        v = tuple(jnp.where(outside, jnp.nan, x) for x in v)
    # contact-point velocity, w x r with r = (0, 0, -R)
    V = (v[0] - R * w[1], v[1] + R * w[0], v[2])
    k_t = 1.0 / m if c.particle else 1.0 / m + R * R / J
    if c.planar:
        C = jnp.stack([jnp.stack([k_t, zero]), jnp.stack([zero, 1.0 / m])])
        sol = solve(
            C, jnp.stack([V[0], V[2]]), mu=c.mu, rule=c.rule, options=c.options, throw=throw
        )
        I = (sol.impulse[0], zero, sol.impulse[1])
    else:
        C = jnp.diag(jnp.stack([k_t, k_t, 1.0 / m]))
        sol = solve(C, jnp.stack(V), mu=c.mu, rule=c.rule, options=c.options, throw=throw)
        I = (sol.impulse[0], sol.impulse[1], sol.impulse[2])
    obs, v_plus, w_plus = rebound_observables(v, w, I, sol.energy_change, m, R, J, c.particle)
    if not throw:
        code = jnp.where(
            outside,
            Status.invalid_input._value,  # pyright: ignore
            sol.status_code,
        ).astype(sol.status_code.dtype)
        sol = eqx.tree_at(lambda s: s.status._value, sol, code)  # pyright: ignore
    # A row without an impact (or an invalid one) has nothing an experiment would measure. No impact
    # is `solve`'s own test (`V_n- >= 0` of valid data; an invalid row's values are NaN already),
    # written on the contact velocity rather than read from the status: the status depends on the
    # overflow check of every field of the solution, which the observables do not need (issue 12).
    unmeasured = (V[2] >= 0) | outside

    def measured(x):
        return jnp.where(unmeasured, jnp.nan, x)

    return SphereRebound(
        **{k: measured(x) for k, x in obs.items()}, velocity=v_plus, spin=w_plus, solution=sol
    )


def _compliant_rebound(
    angle_deg,
    speed_m_s,
    mu,
    rule,
    radius,
    mass,
    inertia,
    spin,
    particle,
    options,
    compliance,
    throw,
) -> SphereRebound:
    """`sphere_rebound(..., compliance=...)`: `compliant_sphere_rebound` with the options' fields
    (imported here: the rigid rebound never loads the compliant solve)."""
    from ._compliance import compliant_sphere_rebound

    if particle:
        raise ValueError(
            "jaximpact.sphere_rebound: particle=True has no compliant model (a compliant contact "
            "needs the sphere's rotation for its tangential spring): pass particle=False, or "
            "compliance=None for the rigid particle"
        )
    if options.method != "auto":
        raise ValueError(
            f"jaximpact.sphere_rebound: method={options.method!r} chooses a path of the rigid "
            "solve; a compliant contact is always integrated in time: leave method='auto'"
        )
    return compliant_sphere_rebound(
        angle_deg,
        speed_m_s,
        mu=0.0 if mu is None else mu,
        compliance=compliance,
        rule=rule,
        radius=radius,
        mass=mass,
        inertia=inertia,
        spin=spin,
        throw=throw,
        **options.compliant_kwargs(),
    )


def check_sphere_inputs(where: str, **inputs) -> None:
    """A sphere's inputs (by name), each numbers (`check_numeric`) and one impact's: every input a
    scalar, `spin` a scalar (about `+y`) or a 3-vector. Shapes are static, so this holds under
    `jit` and per row under `vmap`; a batch passed as arrays gets a `ValueError` naming the
    argument and the fix (not an error from deep inside the solve). The body (`radius`, `mass`,
    `inertia`) must be positive and finite where it is concrete, as for
    [`jaximpact.sphere_on_plane`][] (a traced body cannot be read, as every check there)."""
    for name, x in inputs.items():
        if x is None:
            continue
        check_numeric(x, f"{where}: {name}")
        shape = np.shape(x)  # a tuple or a list too; a tracer has a static shape
        if name == "spin":
            if shape not in ((), (3,)):
                raise ValueError(
                    f"{where}: spin must be a scalar (rad/s about +y, the planar case) or a "
                    f"3-vector (world axes), got shape {shape}"
                )
            continue
        if shape != ():
            raise ValueError(
                f"{where}: {name} must be a scalar (one impact per call), got shape {shape}; for a "
                "batch, use jax.vmap over the call or jaximpact.sweep"
            )
        if name in ("radius", "mass", "inertia"):
            _check_positive_scalar(x, name, where)


def sphere_inputs(angle_deg, speed, mass, radius, inertia, spin):
    """A sphere's inputs in one floating dtype: the approach angle in radians, the speed, `m`, `R`,
    `J` (default a solid sphere, `2/5 m R^2`) and the spin as a 3-vector (a scalar spin is about
    `+y`). Shared by every contact model of a sphere on a plane (rigid or compliant)."""
    a = jnp.deg2rad(jnp.asarray(angle_deg))
    speed = jnp.asarray(speed)
    dtype = jnp.result_type(a, speed, jnp.asarray(mass), jnp.asarray(radius))
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = jnp.result_type(float)
    m = jnp.asarray(mass, dtype)
    R = jnp.asarray(radius, dtype)
    J = solid_sphere_inertia(m, R) if inertia is None else jnp.asarray(inertia, dtype)
    if spin is None:
        w = jnp.zeros(3, dtype)
    elif jnp.ndim(spin) == 0:
        w = jnp.zeros(3, dtype).at[1].set(jnp.asarray(spin, dtype))
    else:
        w = jnp.asarray(spin, dtype)
    return a.astype(dtype), speed.astype(dtype), m, R, J, w


def rebound_observables(v, w, I, energy_change, m, R, J, particle: bool = False):
    """What an experiment measures of a sphere (centre velocity `v`, spin `w` before the impact)
    that receives the impulse `I` at its contact point `r = (0, 0, -R)` (the module docstring's
    definitions): the five observables by name, and the centre's velocity and the spin after it.
    Shared by every contact model of a sphere on a plane (rigid or compliant)."""
    # In components (issue 12): under vmap a `jnp.dot` of 3-vectors is a batched `dot` and a stacked
    # vector a concatenation, both materialised between XLA's loops; sums of component products fuse.
    vx, vy, vz = v[0], v[1], v[2]
    wx, wy, wz = w[0], w[1], w[2]
    ux, uy, uz = vx + I[0] / m, vy + I[1] / m, vz + I[2] / m  # v+
    if particle:
        ox, oy, oz = wx, wy, wz
        T_minus = 0.5 * m * (vx * vx + vy * vy + vz * vz)
    else:
        ox, oy, oz = wx + R * I[1] / J, wy - R * I[0] / J, wz  # w+
        T_minus = 0.5 * m * (vx * vx + vy * vy + vz * vz) + 0.5 * J * (wx * wx + wy * wy + wz * wz)
    speed2_t = vx * vx + vy * vy
    along = safe_div(ux * vx + uy * vy, speed2_t, speed2_t > 0, jnp.nan)
    obs = {
        "normal_cor": -uz / vz,
        "tangential_cor": along,
        "loss_coefficient": -energy_change / T_minus,
        "rebound_spin_rad_s": safe_sqrt(ox * ox + oy * oy + oz * oz),
        "rebound_angle_deg": jnp.rad2deg(jnp.arctan2(safe_sqrt(ux * ux + uy * uy), uz)),
    }
    return obs, jnp.stack([ux, uy, uz]), jnp.stack([ox, oy, oz])
