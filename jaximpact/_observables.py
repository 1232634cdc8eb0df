"""What experiments measure: a sphere rebounding from a fixed plane.

The plane is `z = 0`, its normal `n = +z` points into the sphere (body 1), the plane is body 2 (a fixed
half-space). The sphere approaches at `speed` with its centre's velocity at `angle_deg` from the
normal, in the `x-z` plane: `v- = speed (sin a, 0, -cos a)`. The contact point is `r = (0, 0, -R)` from
the centre, so the contact velocity is `V = v + w x r = (v_x - R w_y, v_y + R w_x, v_z)` (1.2) and, for a
sphere of mass `m` and moment of inertia `J`, `C = diag(k, k, 1/m)` with `k = 1/m + R^2/J` (2.3) in the
frame `(t1, t2, n) = (x, y, z)`. A particle (the paper's section 5) has `k = 1/m`.

Because `C` is isotropic tangentially and uncoupled from the normal, the slip direction of a sphere on
a plane never turns: every sphere impact is solved in closed form. With spin only about `y` (topspin or
backspin, the usual case and the data's) the scene is planar and uses the 2x2 closed form.

The measured quantities, as in `shared/data/README.md`:

- `normal_cor`: `-v_n+ / v_n-` of the centre;
- `tangential_cor`: `v_t+ / v_t-` of the centre (the component along the initial tangential velocity;
  NaN at normal incidence, where it is undefined);
- `loss_coefficient`: `-Delta T / T-`, translation and rotation;
- `rebound_spin_rad_s`: `|w+|`;
- `rebound_angle_deg`: the angle of the centre's rebound velocity from the normal.
"""

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from ._closed_form import safe_div, safe_norm
from ._restitution import AbstractRule, RuleSpec
from ._solution import Solution
from ._solve import solve

OBSERVABLES: tuple[str, ...] = (
    "normal_cor",
    "tangential_cor",
    "loss_coefficient",
    "rebound_spin_rad_s",
    "rebound_angle_deg",
)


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
    **solve_options,
) -> SphereRebound:
    """Rebound of a sphere from a fixed plane (module docstring), for any rule; jittable and vmappable
    over every numeric argument.

    **Arguments:**

    - `angle_deg`: angle of the approach velocity from the surface normal, degrees (0 = head-on).
    - `speed_m_s`: approach speed of the centre.
    - `mu`, `rule`: as for [`jaximpact.solve`][].
    - `radius`, `mass`: the sphere's; `inertia`: its moment of inertia about the centre (default a
      solid sphere, `2/5 m R^2`).
    - `spin`: the angular velocity before impact: a scalar (rad/s about `+y`, the axis normal to the
      plane of incidence: the planar case) or a 3-vector (world axes: the 3-D case). Default none.
    - `particle`: treat the sphere as a particle (no rotation, `C = 1/m`): the paper's section 5.
    - `solve_options`: passed to [`jaximpact.solve`][] (e.g. `throw=False` in batches).

    **Returns:** a [`jaximpact.SphereRebound`][].
    """
    planar = spin is None or jnp.ndim(spin) == 0
    a = jnp.deg2rad(jnp.asarray(angle_deg))
    speed = jnp.asarray(speed_m_s)
    dtype = jnp.result_type(a, speed, jnp.asarray(mass), jnp.asarray(radius))
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = jnp.result_type(float)
    a = a.astype(dtype)
    speed = speed.astype(dtype)
    m = jnp.asarray(mass, dtype)
    R = jnp.asarray(radius, dtype)
    J = 0.4 * m * R * R if inertia is None else jnp.asarray(inertia, dtype)
    if spin is None:
        w = jnp.zeros(3, dtype)
    elif planar:
        w = jnp.zeros(3, dtype).at[1].set(jnp.asarray(spin, dtype))
    else:
        w = jnp.asarray(spin, dtype)
    if particle:
        w = jnp.zeros(3, dtype)
    v = jnp.stack([speed * jnp.sin(a), jnp.zeros((), dtype), -speed * jnp.cos(a)])
    # contact-point velocity, w x r with r = (0, 0, -R)
    V = v + jnp.stack([-R * w[1], R * w[0], jnp.zeros((), dtype)])
    k_t = 1.0 / m if particle else 1.0 / m + R * R / J
    if planar:
        C = jnp.diag(jnp.stack([k_t, 1.0 / m]))
        sol = solve(C, jnp.stack([V[0], V[2]]), mu=mu, rule=rule, **solve_options)
        I = jnp.stack([sol.impulse[0], jnp.zeros((), dtype), sol.impulse[1]])
    else:
        C = jnp.diag(jnp.stack([k_t, k_t, 1.0 / m]))
        sol = solve(C, V, mu=mu, rule=rule, **solve_options)
        I = sol.impulse
    v_plus = v + I / m
    if particle:
        w_plus = w
        T_minus = 0.5 * m * jnp.dot(v, v)
    else:
        w_plus = w + jnp.stack([R * I[1], -R * I[0], jnp.zeros((), dtype)]) / J
        T_minus = 0.5 * m * jnp.dot(v, v) + 0.5 * J * jnp.dot(w, w)
    vn_minus = v[2]
    normal_cor = -v_plus[2] / vn_minus
    vt_minus = v[:2]
    speed_t = safe_norm(vt_minus)
    has_t = speed_t > 0
    along = safe_div(jnp.dot(v_plus[:2], vt_minus), speed_t * speed_t, has_t, jnp.nan)
    loss = -sol.energy_change / T_minus
    spin_out = safe_norm(w_plus)
    angle_out = jnp.rad2deg(jnp.arctan2(safe_norm(v_plus[:2]), v_plus[2]))
    return SphereRebound(
        normal_cor=normal_cor,
        tangential_cor=along,
        loss_coefficient=loss,
        rebound_spin_rad_s=spin_out,
        rebound_angle_deg=angle_out,
        velocity=v_plus,
        spin=w_plus,
        solution=sol,
    )
