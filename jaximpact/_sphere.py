"""Facts about the sphere on a plane that several modules share, written once here.

The observables an experiment measures of a rebounding sphere (the data files hold them,
`jaximpact.sphere_rebound` computes them, the sweep's sphere scene tabulates them) and the moment of
inertia of a solid sphere (the default of every sphere in the library). This module imports neither
JAX nor NumPy, so that the data loader and the command line's parser can use it cheaply.
"""

OBSERVABLES: tuple[str, ...] = (
    "normal_cor",
    "tangential_cor",
    "loss_coefficient",
    "rebound_spin_rad_s",
    "rebound_angle_deg",
)
"""The observables of a sphere's rebound, in their canonical order (also `jaximpact.QUANTITIES`,
the quantities a data file may hold: the same tuple).

| quantity | definition (`-` before impact, `+` after; n normal, t tangential) |
| --- | --- |
| `normal_cor` | `-v_n+ / v_n-` of the centre (Newton's kinematic coefficient) |
| `tangential_cor` | `v_t+ / v_t-` of the centre |
| `loss_coefficient` | `-DeltaT / T-`, the fraction of kinetic energy lost (with rotation) |
| `rebound_spin_rad_s` | magnitude of the angular velocity after impact, rad/s |
| `rebound_angle_deg` | angle of the centre's rebound velocity from the normal, degrees |
"""

SOLID_SPHERE: float = 0.4
"""`J / (m R^2)` of a homogeneous solid sphere about a diameter: `J = 2/5 m R^2`."""


def solid_sphere_inertia(mass, radius):
    """The moment of inertia `2/5 m R^2` of a homogeneous solid sphere about a diameter.

    Works on Python numbers and on NumPy or JAX arrays alike (the result has their type and dtype,
    `0.4` being a weak Python float)."""
    return SOLID_SPHERE * mass * radius * radius
