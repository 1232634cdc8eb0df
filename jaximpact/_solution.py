"""The result of a solve: values, the four equivalent coefficients, a status and solver statistics."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int


class Status(eqx.Enumeration):
    """Outcome codes of [`jaximpact.solve`][]. `int(status)` order is stable (used in tables)."""

    successful = "the collision was solved"
    no_impact = (
        "separating or resting contact (V_n- >= 0): no impact; the result is the identity "
        "(zero impulse)"
    )
    nonfinite_input = "an input is NaN or infinite: check C, v_minus, mu and the rule's coefficient"
    c_not_symmetric = "C is not symmetric: pass the symmetric inverse effective mass (eq 2.3)"
    c_not_positive_definite = (
        "C is not positive definite: the inverse effective mass (eq 2.3) must be SPD"
    )
    negative_mu = "mu is negative: the friction coefficient must be >= 0"
    coefficient_out_of_range = (
        "the rule's coefficient is out of range: e, kappa and eta* lie in [0, 1], Ivanov's eta in "
        "[-1, 1]"
    )
    max_steps_reached = (
        "the slip-phase integration reached max_steps: raise max_steps or loosen rtol/atol"
    )
    solver_failed = "the slip-phase integration failed (diffrax reported an error)"
    still_approaching = (
        "the rule ended the collision with the bodies still approaching (V_n+ < 0), a physically "
        "impossible outcome: Ivanov's eta < 0 can end it before the end of compression (always, "
        "without friction); the values are the rule's formula, kept for inspection"
    )
    overflow = (
        "the result is not finite although the inputs are (overflow of the dtype): rescale the "
        "inputs, e.g. to units in which velocities and C are of order 1"
    )
    invalid_input = (
        "an input of the scene is outside its domain: a sphere's approach angle must lie in "
        "[0, 90] degrees from the normal, its speed be >= 0 (90 degrees or speed 0: no impact), "
        "and its radius, mass and moment of inertia be > 0"
    )
    max_phases_reached = (
        "a compliant contact had more stick/slip phases than max_phases: raise max_phases "
        "(SolveOptions; a tangential oscillation with many transitions)"
    )


def enumeration_names(enumeration: type[eqx.Enumeration]) -> tuple[str, ...]:
    """The item names of an `eqx.Enumeration`, in the order of their integer codes: the class is
    the one table of its outcomes, and every list of names is read from it."""
    items = enumeration._name_to_item  # pyright: ignore[reportAttributeAccessIssue]
    return tuple(sorted(items, key=lambda name: int(items[name]._value)))


STATUS_NAMES: tuple[str, ...] = enumeration_names(Status)
"""The names of [`jaximpact.Status`][], indexed by status code (`STATUS_NAMES[code]`)."""


def status_name(code) -> str:
    """The name of a status code (an `int`, or a scalar `Status` item)."""
    value = int(np.asarray(getattr(code, "_value", code)))
    return STATUS_NAMES[value]


def status_message(code) -> str:
    """The human message of a status code (an `int`, or a scalar `Status` item)."""
    return Status[getattr(Status, status_name(code))]


#: The per-contact scalar fields of a `Solution`, in the order tables and JSON list them.
SCALAR_FIELDS: tuple[str, ...] = (
    "energy_change",
    "energy_change_integral",
    "normal_work",
    "p_compression",
    "p_min_energy",
    "p_end",
    "p_stick",
    "stuck",
    "reversed",
)


class Coefficients(eqx.Module):
    """The four definitions of the coefficient of restitution evaluated on one collision.

    Whatever rule ended the collision, each field reads the same outcome in another definition's terms
    (the paper's method of comparison, section 3.3).

    - `newton`: `-V_n+ / V_n-` (1.5).
    - `poisson`: `I2 / I1 - 1` (1.4).
    - `stronge`: `sign(I2 - I1) sqrt(|W(I1..I2) / W(0..I1)|)` (4.3).
    - `ivanov`: `sign(I2 - I0) sqrt(|(T+ - T0) / (T- - T0)|)` (4.1), signed as (4.8) is.
    """

    newton: Float[Array, "*batch"]
    poisson: Float[Array, "*batch"]
    stronge: Float[Array, "*batch"]
    ivanov: Float[Array, "*batch"]

    def as_dict(self) -> dict[str, Array]:
        return {
            "newton": self.newton,
            "poisson": self.poisson,
            "stronge": self.stronge,
            "ivanov": self.ivanov,
        }


class Solution(eqx.Module):
    """The result of [`jaximpact.solve`][] for one contact (or a batch, under `jax.vmap`).

    Impulses and velocities are in the contact frame, components ordered `(t1, t2, n)` (or `(t, n)` for
    a planar contact). `p_*` are values of the normal impulse `I_n` (the independent variable).

    **Fields:**

    - `impulse`: the total impulse `I*` on body 1.
    - `v_plus`: the relative contact velocity after impact, `V+ = V- + C I*` (2.3).
    - `energy_change`: `Delta T` by Kelvin's formula (2.5), `0.5 (V- + V+, I*)`.
    - `energy_change_integral`: `Delta T` as the integral of `Z dI_n` along the path (2.10); equal to
      `energy_change` to the integration accuracy (exactly, on closed-form paths): a self-check.
    - `normal_work`: `W(I2)`, the work of the normal reaction `integral of V_n dI_n` (4.2), (4.3).
    - `p_compression`: `I1`, the normal impulse at the end of compression (first `V_n = 0`).
    - `p_min_energy`: `I0`, where `Z = V_n - mu |V_tau| = 0`, the kinetic-energy minimum `T0`
      (Theorem 1); located on the path extended past the end if the collision ends first.
    - `p_end`: `I2`, the normal impulse at the end of the collision.
    - `p_stick`: where slip first stops (`V_tau = 0`), whether it then sticks or resumes; `0` if there is
      no slip initially; NaN if slip does not stop before the end.
    - `stuck`: True if the collision ends on the line of no slip.
    - `reversed`: True if slip stopped and then resumed in a new fixed direction before the end (slip
      reversal in a planar contact, condition 3.6 in 3D).
    - `coefficients`: [`jaximpact.Coefficients`][] of this outcome.
    - `status`: a [`jaximpact.Status`][] item; `status_code` is its integer value.
    - `num_steps`: accepted integrator steps over all slip-phase solves (0 on closed-form paths).
    - `used_ode`: True if the slip phase was integrated (diffrax), False on the closed form.
    """

    impulse: Float[Array, "*batch dim"]
    v_plus: Float[Array, "*batch dim"]
    energy_change: Float[Array, "*batch"]
    energy_change_integral: Float[Array, "*batch"]
    normal_work: Float[Array, "*batch"]
    p_compression: Float[Array, "*batch"]
    p_min_energy: Float[Array, "*batch"]
    p_end: Float[Array, "*batch"]
    p_stick: Float[Array, "*batch"]
    stuck: Bool[Array, "*batch"]
    reversed: Bool[Array, "*batch"]
    coefficients: Coefficients
    status: Status
    num_steps: Int[Array, "*batch"]
    used_ode: Bool[Array, "*batch"]

    @property
    def status_code(self) -> Int[Array, "*batch"]:
        """The integer value of `status` (see `jaximpact.STATUS_NAMES`)."""
        return self.status._value  # pyright: ignore

    @property
    def ok(self) -> Bool[Array, "*batch"]:
        """True where the status is `successful`."""
        return self.status_code == Status.successful._value  # pyright: ignore

    def messages(self) -> list[str] | str:
        """The human message of `status` (a list for a batch)."""
        codes = np.asarray(self.status_code)
        if codes.ndim == 0:
            return status_message(int(codes))
        return [status_message(int(c)) for c in codes.ravel()]


def _nan_like(x):
    return jnp.full_like(x, jnp.nan)
