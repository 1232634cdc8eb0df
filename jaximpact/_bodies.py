"""Rigid bodies, the contact frame, and the map between impulse and velocity of a collision.

Conventions (Ivanov 1991, section 1): the unit normal `n` points from body 2 into body 1; `r_i` runs
from the centre of mass of body `i` to the contact point; `I` is the impulse on body 1 (body 2
receives `-I`); `V` is body 1's contact-point velocity minus body 2's (1.2), so approach means
`V_n < 0`. The impulse changes the velocities by (1.1), hence `ΔV = C I` with the symmetric positive
definite `C` of (2.3).

Contact-level vectors and `C` are expressed in the right-handed orthonormal contact frame
`(t1, t2, n)`, with components in that order; a planar scene keeps the components `(t, n) = (t1, n)`
only.
"""

import abc
import math
from typing import ClassVar, Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.core import Tracer
from jaxtyping import Array, ArrayLike, Float

from ._custom_types import Mat, Mat3, Scalar, ScalarLike, Vec, Vec3
from ._sphere import solid_sphere_inertia

__all__ = [
    "AbstractBody",
    "Contact",
    "FixedHalfSpace",
    "Particle",
    "RigidBody",
    "Scene",
    "apply_impulse",
    "box_corner_on_plane",
    "contact_frame",
    "generic_scene",
    "inverse_effective_mass",
    "relative_velocity",
    "rod_on_plane",
    "sphere_on_plane",
    "two_spheres",
]

Vec3Like = Float[ArrayLike, "3"] | tuple[float, float, float]
Mat3Like = Float[ArrayLike, "3 3"]
# Shape strings live in aliases: typeguard parses a string constant inside a signature as a forward
# reference, and "3 3" is not a Python expression.
_SquareMat = Float[Array, "d d"]
_Corners = Float[Array, "8 3"]


# --------------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------------


def _is_concrete(*values) -> bool:
    # Validation needs numbers; under jit/vmap/grad the leaves are tracers and the checks are
    # skipped.
    return not any(isinstance(leaf, Tracer) for leaf in jax.tree.leaves(values))


def _dtype(*values):
    # Python scalars (also inside tuples) are weakly typed, so float32 arrays stay float32 next to
    # literals, while integers are promoted to the default float.
    return jnp.result_type(float, *jax.tree.leaves(values))


def _eps(dtype) -> float:
    return float(jnp.finfo(dtype).eps)


def _skew(r: Vec3) -> Mat3:
    # [r]x with [r]x v = r x v.
    zero = jnp.zeros((), r.dtype)
    return jnp.array(
        [
            [zero, -r[2], r[1]],
            [r[2], zero, -r[0]],
            [-r[1], r[0], zero],
        ],
        dtype=r.dtype,
    )


def _symmetrise(a: _SquareMat) -> _SquareMat:
    # (a + a^T) / 2 is exactly symmetric in floating point because addition commutes.
    return 0.5 * (a + a.T)


def _check_shape(value, shape: tuple[int, ...], name: str, owner: str) -> None:
    if np.shape(value) != shape:
        raise ValueError(
            f"{owner}: `{name}` must have shape {shape}, got shape {np.shape(value)}; pass "
            + ("a scalar." if shape == () else f"an array of shape {shape}.")
        )


def _check_positive_scalar(value, name: str, owner: str) -> None:
    if not _is_concrete(value):
        return
    x = np.asarray(value)
    if not (np.isfinite(x) and x > 0):
        raise ValueError(
            f"{owner}: `{name}` must be positive and finite, got {x}; pass a value > 0."
        )


def _check_finite(value, name: str, owner: str) -> None:
    if not _is_concrete(value):
        return
    x = np.asarray(value)
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{owner}: `{name}` must be finite, got {x}.")


def _check_spd(value, name: str, owner: str) -> None:
    if not _is_concrete(value):
        return
    a = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{owner}: `{name}` must be finite, got\n{a}.")
    scale = np.max(np.abs(a))
    # sqrt(eps) tolerates a tensor assembled as R diag R^T in the input precision, and still catches
    # real asymmetry (a wrong sign or a transposed block).
    tol = math.sqrt(_eps(jnp.asarray(value).dtype)) * scale
    if np.max(np.abs(a - a.T)) > tol:
        raise ValueError(
            f"{owner}: `{name}` must be symmetric, got\n{a}\n"
            f"(max |J - J^T| = {np.max(np.abs(a - a.T)):.3g}); pass the inertia tensor about the "
            "centre of mass, e.g. R @ diag(moments) @ R.T."
        )
    eigenvalues = np.linalg.eigvalsh(0.5 * (a + a.T))
    if not eigenvalues[0] > 0:
        raise ValueError(
            f"{owner}: `{name}` must be positive definite, got eigenvalues {eigenvalues}; every "
            "principal moment of inertia must be > 0 (use `Particle` for a body that does not "
            "rotate)."
        )


def _check_rotation(value, name: str, owner: str) -> None:
    _check_shape(value, (3, 3), name, owner)
    if not _is_concrete(value):
        return
    rot = np.asarray(value, dtype=np.float64)
    tol = 1e3 * _eps(jnp.asarray(value).dtype)
    if not np.all(np.isfinite(rot)) or np.max(np.abs(rot.T @ rot - np.eye(3))) > tol:
        raise ValueError(
            f"{owner}: `{name}` must be an orthonormal 3x3 matrix (columns = body axes in world "
            f"axes), got\n{rot}."
        )
    if np.linalg.det(rot) < 0:
        raise ValueError(
            f"{owner}: `{name}` must be a proper rotation (det = +1), got det = "
            f"{np.linalg.det(rot):.6g}; flip the sign of one column."
        )


def _unit(vector: Vec3, name: str, owner: str) -> Vec3:
    if _is_concrete(vector):
        x = np.asarray(vector)
        norm = np.linalg.norm(x)
        if not (np.all(np.isfinite(x)) and norm > 0):
            raise ValueError(f"{owner}: `{name}` must be a nonzero finite 3-vector, got {x}.")
    return vector / jnp.linalg.norm(vector)


# --------------------------------------------------------------------------------------------------
# Bodies
# --------------------------------------------------------------------------------------------------


class AbstractBody(eqx.Module):
    """A body taking part in a collision, at the instant of impact.

    The concrete bodies are [`jaximpact.RigidBody`][], [`jaximpact.Particle`][] and
    [`jaximpact.FixedHalfSpace`][]. Every vector is in world axes.
    """

    rotates: eqx.AbstractClassVar[bool]
    """Whether the impulse changes the body's angular velocity (the second line of (1.1))."""

    @abc.abstractmethod
    def point_velocity(self, r: Vec3) -> Vec3:
        """Velocity of the body point at offset `r` from the centre of mass: `v + w x r`, as in
        (1.2).
        """

    @abc.abstractmethod
    def point_compliance(self, r: Vec3) -> Mat3:
        """The matrix `K` with `Δ(point velocity at r) = K P` for an impulse `P` applied at `r`.

        `K = E / m + [r]x^T J^-1 [r]x`: this body's share of `C` in (2.3), in world axes.
        """

    @abc.abstractmethod
    def receive_impulse(self, r: Vec3, impulse: Vec3) -> "AbstractBody":
        """The body after the impulse `impulse` (world axes) acts at offset `r` from its centre
        of mass (1.1).
        """

    @abc.abstractmethod
    def kinetic_energy(self) -> Scalar:
        """Kinetic energy `m |v|^2 / 2 + (J w, w) / 2`."""


class RigidBody(AbstractBody):
    """A rigid body of finite mass that rotates.

    **Arguments:**

    - `mass`: the mass `m > 0`.
    - `inertia`: the 3x3 inertia tensor `J` about the centre of mass, in world axes at the instant
        of impact; symmetric positive definite. It is symmetrised on construction.
    - `velocity`: the velocity of the centre of mass before impact (default 0).
    - `angular_velocity`: the angular velocity before impact, in world axes (default 0).

    All four take one floating dtype, the promotion of the inputs' dtypes. Use
    [`jaximpact.RigidBody.from_principal`][] to build `J` from principal moments and axes.
    """

    mass: Scalar
    inertia: Mat3
    velocity: Vec3
    angular_velocity: Vec3

    rotates: ClassVar[bool] = True  # pyright: ignore[reportIncompatibleVariableOverride]

    def __init__(
        self,
        mass: ScalarLike,
        inertia: Mat3Like,
        velocity: Vec3Like | None = None,
        angular_velocity: Vec3Like | None = None,
    ):
        dtype = _dtype(mass, inertia, velocity, angular_velocity)
        self.mass = jnp.asarray(mass, dtype)
        inertia = jnp.asarray(inertia, dtype)
        _check_shape(inertia, (3, 3), "inertia", "RigidBody")
        # Checked before symmetrising, so that an asymmetric tensor is reported rather than silently
        # averaged.
        _check_spd(inertia, "inertia", "RigidBody")
        self.inertia = _symmetrise(inertia)
        self.velocity = jnp.zeros(3, dtype) if velocity is None else jnp.asarray(velocity, dtype)
        self.angular_velocity = (
            jnp.zeros(3, dtype)
            if angular_velocity is None
            else jnp.asarray(angular_velocity, dtype)
        )

    def __check_init__(self):
        _check_shape(self.mass, (), "mass", "RigidBody")
        _check_shape(self.velocity, (3,), "velocity", "RigidBody")
        _check_shape(self.angular_velocity, (3,), "angular_velocity", "RigidBody")
        _check_positive_scalar(self.mass, "mass", "RigidBody")
        _check_finite(self.velocity, "velocity", "RigidBody")
        _check_finite(self.angular_velocity, "angular_velocity", "RigidBody")

    @classmethod
    def from_principal(
        cls,
        mass: ScalarLike,
        moments: Vec3Like,
        rotation: Mat3Like | None = None,
        velocity: Vec3Like | None = None,
        angular_velocity: Vec3Like | None = None,
    ) -> "RigidBody":
        """A rigid body from its principal moments of inertia and principal axes.

        **Arguments:**

        - `mass`: the mass `m > 0`.
        - `moments`: the three principal moments of inertia about the centre of mass, each > 0.
        - `rotation`: a proper rotation matrix whose columns are the principal axes in world axes
            (default: the world axes). Then `J = R diag(moments) R^T`.
        - `velocity`, `angular_velocity`: as for [`jaximpact.RigidBody`][] (default 0).

        **Returns:**

        A [`jaximpact.RigidBody`][].
        """
        dtype = _dtype(mass, moments, rotation, velocity, angular_velocity)
        moments = jnp.asarray(moments, dtype)
        _check_shape(moments, (3,), "moments", "RigidBody.from_principal")
        if _is_concrete(moments) and not np.all(np.asarray(moments) > 0):
            raise ValueError(
                "RigidBody.from_principal: every entry of `moments` must be > 0, got "
                f"{np.asarray(moments)}; use `Particle` for a body that does not rotate."
            )
        if rotation is None:
            inertia = jnp.diag(moments)
        else:
            rotation = jnp.asarray(rotation, dtype)
            _check_rotation(rotation, "rotation", "RigidBody.from_principal")
            inertia = (rotation * moments) @ rotation.T
        return cls(mass, inertia, velocity, angular_velocity)

    def point_velocity(self, r: Vec3) -> Vec3:
        return self.velocity + jnp.cross(self.angular_velocity, r)

    def point_compliance(self, r: Vec3) -> Mat3:
        skew = _skew(jnp.asarray(r, self.inertia.dtype))
        # [r]x^T J^-1 [r]x through a solve rather than an explicit inverse.
        rotational = skew.T @ jnp.linalg.solve(self.inertia, skew)
        return _symmetrise(jnp.eye(3, dtype=skew.dtype) / self.mass + rotational)

    def receive_impulse(self, r: Vec3, impulse: Vec3) -> "RigidBody":
        velocity = self.velocity + impulse / self.mass
        angular_velocity = self.angular_velocity + jnp.linalg.solve(
            self.inertia, jnp.cross(r, impulse)
        )
        return eqx.tree_at(
            lambda b: (b.velocity, b.angular_velocity), self, (velocity, angular_velocity)
        )

    def kinetic_energy(self) -> Scalar:
        w = self.angular_velocity
        return 0.5 * self.mass * jnp.dot(self.velocity, self.velocity) + 0.5 * jnp.dot(
            w, self.inertia @ w
        )

    def linear_momentum(self) -> Vec3:
        """`m v`."""
        return self.mass * self.velocity

    def angular_momentum(self, r: Vec3) -> Vec3:
        """Angular momentum about the point at offset `r` from the centre of mass: `J w - r x m v`.

        About the contact point it is unchanged by the impact, since the impulse passes through that
        point.
        """
        return self.inertia @ self.angular_velocity - jnp.cross(r, self.mass * self.velocity)


class Particle(AbstractBody):
    """A body of finite mass that does not rotate (inertia effectively infinite), e.g. the paper's
    sphere in section 5: with `m = 1` its `C` is the identity.

    The offset `r` from the centre of mass to the contact point plays no part: the impulse acts on
    the centre.

    **Arguments:**

    - `mass`: the mass `m > 0`.
    - `velocity`: the velocity before impact (default 0).
    """

    mass: Scalar
    velocity: Vec3

    rotates: ClassVar[bool] = False  # pyright: ignore[reportIncompatibleVariableOverride]

    def __init__(self, mass: ScalarLike, velocity: Vec3Like | None = None):
        dtype = _dtype(mass, velocity)
        self.mass = jnp.asarray(mass, dtype)
        self.velocity = jnp.zeros(3, dtype) if velocity is None else jnp.asarray(velocity, dtype)

    def __check_init__(self):
        _check_shape(self.mass, (), "mass", "Particle")
        _check_shape(self.velocity, (3,), "velocity", "Particle")
        _check_positive_scalar(self.mass, "mass", "Particle")
        _check_finite(self.velocity, "velocity", "Particle")

    def point_velocity(self, r: Vec3) -> Vec3:
        return self.velocity

    def point_compliance(self, r: Vec3) -> Mat3:
        return jnp.eye(3, dtype=self.velocity.dtype) / self.mass

    def receive_impulse(self, r: Vec3, impulse: Vec3) -> "Particle":
        return eqx.tree_at(lambda b: b.velocity, self, self.velocity + impulse / self.mass)

    def kinetic_energy(self) -> Scalar:
        return 0.5 * self.mass * jnp.dot(self.velocity, self.velocity)

    def linear_momentum(self) -> Vec3:
        """`m v`."""
        return self.mass * self.velocity


class FixedHalfSpace(AbstractBody):
    """An immovable body: infinite mass, at rest, no rotation. It adds nothing to `C` or `V` and is
    unchanged by the impact. Use it as body 2 (the normal then points out of the half-space, into
    body 1).
    """

    rotates: ClassVar[bool] = False  # pyright: ignore[reportIncompatibleVariableOverride]

    def point_velocity(self, r: Vec3) -> Vec3:
        return jnp.zeros_like(r)

    def point_compliance(self, r: Vec3) -> Mat3:
        return jnp.zeros((3, 3), jnp.result_type(r))

    def receive_impulse(self, r: Vec3, impulse: Vec3) -> "FixedHalfSpace":
        return self

    def kinetic_energy(self) -> Scalar:
        # Weakly typed, so that adding it to a float32 energy keeps float32.
        return jnp.asarray(0.0)


# --------------------------------------------------------------------------------------------------
# Contact
# --------------------------------------------------------------------------------------------------


def _least_aligned_axis(n: Vec3) -> Vec3:
    # The world axis with the smallest |n_k|; argmin breaks ties towards the lowest index (x, then
    # y, then z), so the frame is a deterministic function of n. Its projection has norm
    # sqrt(1 - n_k^2) >= sqrt(2/3), far from the cancellation of a nearly parallel axis.
    return jax.nn.one_hot(jnp.argmin(jnp.abs(n)), 3, dtype=n.dtype)


def contact_frame(normal: Vec3Like, tangent_hint: Vec3Like | None = None) -> Mat3:
    """The right-handed orthonormal contact frame `(t1, t2, n)`.

    `t1` is the projection onto the tangent plane of `tangent_hint`, or, without a hint, of the
    world axis least aligned with `n` (ties go to x before y before z: for `n = +z` this gives
    `t1 = +x`, `t2 = +y`; for `n = +y`, `t1 = +x`, `t2 = -z`). Then `t2 = n x t1`, so that
    `t1 x t2 = n`.

    **Arguments:**

    - `normal`: the contact normal, from body 2 into body 1; normalised here.
    - `tangent_hint`: optional preferred direction of `t1`; must not be parallel to `normal`. Under
        tracing a hint parallel to the normal cannot be reported and falls back to the default axis.

    **Returns:**

    A 3x3 array whose rows are `t1`, `t2`, `n` in world axes. A world vector `x` has contact
    components `frame @ x`; contact components `y` are the world vector `frame.T @ y`.
    """
    dtype = _dtype(normal, tangent_hint)
    normal = jnp.asarray(normal, dtype)
    _check_shape(normal, (3,), "normal", "contact_frame")
    n = _unit(normal, "normal", "contact_frame")
    default = _least_aligned_axis(n)
    if tangent_hint is None:
        axis = default
    else:
        hint = jnp.asarray(tangent_hint, dtype)
        _check_shape(hint, (3,), "tangent_hint", "contact_frame")
        hint_norm = jnp.linalg.norm(hint)
        projected_norm = jnp.linalg.norm(hint - jnp.dot(hint, n) * n)
        # sqrt(eps) relative: below it the direction of the projection is mostly rounding error.
        usable = projected_norm > math.sqrt(_eps(dtype)) * hint_norm
        if _is_concrete(usable) and not bool(usable):
            raise ValueError(
                f"contact_frame: `tangent_hint` {np.asarray(hint)} is (nearly) parallel to the "
                f"normal {np.asarray(n)}; pass a direction with a tangential component, or None."
            )
        axis = jnp.where(usable, hint, default)
    t1 = axis - jnp.dot(axis, n) * n
    t1 = t1 / jnp.linalg.norm(t1)
    t2 = jnp.cross(n, t1)
    return jnp.stack([t1, t2, n])


class Contact(eqx.Module):
    """The geometry of the contact point at the instant of impact.

    **Arguments:**

    - `normal`: the contact normal in world axes, pointing from body 2 into body 1; normalised on
        construction (a zero normal is an error).
    - `r1`: from body 1's centre of mass to the contact point (world axes).
    - `r2`: from body 2's centre of mass to the contact point (default 0; ignored for a
        [`jaximpact.FixedHalfSpace`][] or a [`jaximpact.Particle`][]).
    - `tangent_hint`: optional preferred direction of `t1` (see [`jaximpact.contact_frame`][]).
    """

    normal: Vec3
    r1: Vec3
    r2: Vec3
    tangent_hint: Vec3 | None

    def __init__(
        self,
        normal: Vec3Like,
        r1: Vec3Like,
        r2: Vec3Like | None = None,
        tangent_hint: Vec3Like | None = None,
    ):
        dtype = _dtype(normal, r1, r2, tangent_hint)
        normal = jnp.asarray(normal, dtype)
        _check_shape(normal, (3,), "normal", "Contact")
        # Checked on the raw value: once normalised, a zero normal would only show up as NaN.
        self.normal = _unit(normal, "normal", "Contact")
        self.r1 = jnp.asarray(r1, dtype)
        self.r2 = jnp.zeros(3, dtype) if r2 is None else jnp.asarray(r2, dtype)
        self.tangent_hint = None if tangent_hint is None else jnp.asarray(tangent_hint, dtype)

    def __check_init__(self):
        _check_shape(self.r1, (3,), "r1", "Contact")
        _check_shape(self.r2, (3,), "r2", "Contact")
        _check_finite(self.r1, "r1", "Contact")
        _check_finite(self.r2, "r2", "Contact")
        if self.tangent_hint is not None:
            _check_shape(self.tangent_hint, (3,), "tangent_hint", "Contact")

    def frame(self) -> Mat3:
        """The contact frame, rows `(t1, t2, n)`: see [`jaximpact.contact_frame`][]."""
        return contact_frame(self.normal, self.tangent_hint)


# --------------------------------------------------------------------------------------------------
# Equations (1.1), (1.2), (2.3)
# --------------------------------------------------------------------------------------------------


def _world_compliance(body1: AbstractBody, body2: AbstractBody, contact: Contact) -> Mat3:
    return body1.point_compliance(contact.r1) + body2.point_compliance(contact.r2)


def _world_relative_velocity(body1: AbstractBody, body2: AbstractBody, contact: Contact) -> Vec3:
    return body1.point_velocity(contact.r1) - body2.point_velocity(contact.r2)


def inverse_effective_mass(body1: AbstractBody, body2: AbstractBody, contact: Contact) -> Mat3:
    """The matrix `C` of (2.3), with `ΔV = C I`, in the contact frame.

    `C = (1/m1 + 1/m2) E + Σ_i [r_i]x^T J_i^-1 [r_i]x`, i.e., for the frame directions
    `e = (t1, t2, n)`,

        c_ij = (1/m1 + 1/m2) δ_ij + (J1^-1 (r1 x e_i), r1 x e_j) + (J2^-1 (r2 x e_i), r2 x e_j).

    A particle contributes `E / m` only, a fixed half-space nothing.

    **Arguments:**

    - `body1`, `body2`: the bodies; `contact.normal` points from body 2 into body 1.
    - `contact`: the contact geometry.

    **Returns:**

    `C`, 3x3, ordered `(t1, t2, n)`, exactly symmetric (symmetrised), positive definite unless both
    bodies are fixed.
    """
    frame = contact.frame()
    return _symmetrise(frame @ _world_compliance(body1, body2, contact) @ frame.T)


def relative_velocity(body1: AbstractBody, body2: AbstractBody, contact: Contact) -> Vec3:
    """The relative velocity of (1.2) at the contact point, in the contact frame.

    `V = v1 + w1 x r1 - v2 - w2 x r2`; approach is `V_n < 0`.

    **Arguments:**

    - `body1`, `body2`: the bodies; `contact.normal` points from body 2 into body 1.
    - `contact`: the contact geometry.

    **Returns:**

    `V`, ordered `(t1, t2, n)`.
    """
    return contact.frame() @ _world_relative_velocity(body1, body2, contact)


def _apply_world_impulse(
    body1: AbstractBody, body2: AbstractBody, contact: Contact, impulse: Vec3
) -> tuple[AbstractBody, AbstractBody]:
    return body1.receive_impulse(contact.r1, impulse), body2.receive_impulse(contact.r2, -impulse)


def apply_impulse(
    body1: AbstractBody,
    body2: AbstractBody,
    contact: Contact,
    impulse_in_frame: Vec3Like,
) -> tuple[AbstractBody, AbstractBody]:
    """The bodies after the impulse, by (1.1).

    `m1 Δv1 = I`, `J1 Δw1 = r1 x I`; body 2 receives `-I`: `m2 Δv2 = -I`, `J2 Δw2 = -r2 x I`. A
    fixed half-space is returned unchanged; a particle's angular velocity does not exist.

    **Arguments:**

    - `body1`, `body2`: the bodies before impact.
    - `contact`: the contact geometry.
    - `impulse_in_frame`: the impulse `I` on body 1, ordered `(t1, t2, n)`.

    **Returns:**

    `(body1_after, body2_after)`, with
    `relative_velocity(body1_after, body2_after, contact) = V- + C I`.
    """
    frame = contact.frame()
    impulse = frame.T @ jnp.asarray(impulse_in_frame, frame.dtype)
    return _apply_world_impulse(body1, body2, contact, impulse)


# --------------------------------------------------------------------------------------------------
# Scenes
# --------------------------------------------------------------------------------------------------


class Scene(eqx.Module):
    """A collision ready for the solver: `C` (2.3) and `V-` (1.2) in the contact frame, plus what is
    needed to map a contact impulse back onto the bodies (1.1).

    A spatial scene (`planar=False`) has `dim = 3`, components `(t1, t2, n)`. A planar scene
    (`planar=True`) has `dim = 2`, components `(t, n) = (t1, n)`: the contact problem decouples
    exactly when `c_{t1,t2} = c_{t2,n} = 0` and `V_t2- = 0`, for then an impulse in the `(t1, n)`
    plane never produces `V_t2`. Planarity is a static choice (a keyword of the constructors), never
    inferred inside a traced computation; when the numbers are concrete a planar scene that does not
    decouple is an error.

    **Arguments:**

    - `body1`, `body2`: the bodies before impact ([`jaximpact.RigidBody`][],
        [`jaximpact.Particle`][] or [`jaximpact.FixedHalfSpace`][]); not both fixed.
    - `contact`: the contact geometry; its normal points from body 2 into body 1.
    - `friction`: whether the contact can carry a tangential impulse; `False` tells the solver to
        treat the contact as frictionless whatever `mu`.
    - `planar`: keep only the `(t1, n)` components (see above).

    **Fields:**

    - `C`: `dim x dim`, exactly symmetric positive definite.
    - `v_minus`: the relative contact velocity before impact, `dim`.
    - `body1`, `body2`, `contact`: as given.
    - `frame`: the 3x3 contact frame, rows `(t1, t2, n)` in world axes.
    - `embedding`: `dim x 3`, rows the world directions of the scene's components (`frame` itself,
        or its rows `t1` and `n` when planar); the world impulse is `embedding.T @ impulse`.
    - `friction`, `planar` (static bools) and `rotation` (static `(bool, bool)`: whether body 1
        and body 2 rotate).
    """

    C: Mat
    v_minus: Vec
    body1: AbstractBody
    body2: AbstractBody
    contact: Contact
    frame: Float[Array, "3 3"]
    embedding: Float[Array, "dim 3"]
    friction: bool = eqx.field(static=True)
    planar: bool = eqx.field(static=True)
    rotation: tuple[bool, bool] = eqx.field(static=True)

    def __init__(
        self,
        body1: AbstractBody,
        body2: AbstractBody,
        contact: Contact,
        *,
        friction: bool = True,
        planar: bool = False,
    ):
        if isinstance(body1, FixedHalfSpace) and isinstance(body2, FixedHalfSpace):
            raise ValueError(
                "Scene: `body1` and `body2` are both fixed; at least one body must move."
            )
        frame = contact.frame()
        c3 = _symmetrise(frame @ _world_compliance(body1, body2, contact) @ frame.T)
        v3 = frame @ _world_relative_velocity(body1, body2, contact)
        planar = bool(planar)
        if planar:
            # Checked here, where the spatial C and V still exist.
            if _is_concrete(c3, v3):
                c, v = np.asarray(c3), np.asarray(v3)
                tol = math.sqrt(_eps(c3.dtype))
                coupling = max(abs(c[0, 1]), abs(c[1, 2]))
                if coupling > tol * np.max(np.abs(c)) or abs(v[1]) > tol * np.max(np.abs(v)):
                    raise ValueError(
                        "Scene: `planar=True` but the contact is not planar in the (t1, n) plane: "
                        f"c_(t1,t2) = {c[0, 1]:.3g}, c_(t2,n) = {c[1, 2]:.3g}, V_t2- = {v[1]:.3g} "
                        "must vanish; pass planar=False, or choose the contact's tangent_hint "
                        "along the plane of motion."
                    )
            # Rows and columns 0 and 2: (t1, n).
            self.C = c3[::2, ::2]
            self.v_minus = v3[::2]
            self.embedding = frame[::2]
        else:
            self.C = c3
            self.v_minus = v3
            self.embedding = frame
        self.body1 = body1
        self.body2 = body2
        self.contact = contact
        self.frame = frame
        self.friction = bool(friction)
        self.planar = planar
        self.rotation = (body1.rotates, body2.rotates)

    def __check_init__(self):
        dim = 2 if self.planar else 3
        _check_shape(self.C, (dim, dim), "C", "Scene")
        _check_shape(self.v_minus, (dim,), "v_minus", "Scene")

    @property
    def dim(self) -> int:
        """2 for a planar scene `(t, n)`, 3 for a spatial one `(t1, t2, n)`."""
        return 2 if self.planar else 3

    def world_impulse(self, impulse: Vec) -> Vec3:
        """The impulse on body 1 in world axes, from its scene components (ordered as `C`)."""
        return self.embedding.T @ jnp.asarray(impulse, self.embedding.dtype)

    def relative_velocity_after(self, impulse: Vec) -> Vec:
        """`V = V- + C I` (2.3), in the scene's components."""
        return self.v_minus + self.C @ jnp.asarray(impulse, self.C.dtype)

    def bodies_after(self, impulse: Vec) -> tuple[AbstractBody, AbstractBody]:
        """The bodies after the impulse `impulse` (scene components, ordered as `C`) acts on body 1
        (1.1).

        **Returns:**

        `(body1_after, body2_after)`; a fixed half-space is returned unchanged.
        """
        return _apply_world_impulse(
            self.body1, self.body2, self.contact, self.world_impulse(impulse)
        )

    def kinetic_energy(self) -> Scalar:
        """Total kinetic energy of the bodies before impact."""
        return self.body1.kinetic_energy() + self.body2.kinetic_energy()


def generic_scene(
    body1: AbstractBody,
    body2: AbstractBody,
    contact: Contact,
    *,
    friction: bool = True,
    planar: bool = False,
) -> Scene:
    """A scene from any two bodies and a contact: the same as [`jaximpact.Scene`][].

    **Arguments:**

    - `body1`, `body2`, `contact`: see [`jaximpact.Scene`][]; the normal points from body 2 into
        body 1.
    - `friction`: whether the contact carries friction.
    - `planar`: keep the `(t1, n)` components only; the contact must decouple (see
        [`jaximpact.Scene`][]).

    **Returns:**

    A [`jaximpact.Scene`][].
    """
    return Scene(body1, body2, contact, friction=friction, planar=planar)


def sphere_on_plane(
    *,
    radius: ScalarLike,
    mass: ScalarLike,
    speed: ScalarLike,
    angle_deg: ScalarLike,
    inertia: ScalarLike | None = None,
    spin: Vec3Like = (0.0, 0.0, 0.0),
    particle: bool = False,
    friction: bool = True,
    planar: bool | None = None,
) -> Scene:
    """A sphere striking the fixed plane `z = 0` (the setting of section 5).

    The normal is `+z`; the sphere's centre is above the plane, so `r1 = (0, 0, -radius)`. The
    centre approaches at `speed`, at `angle_deg` from the normal in the x-z plane:
    `v = (speed sin a, 0, -speed cos a)`, so `V_n- = -speed cos a` and the tangential velocity of
    the centre is along `+x`. The contact frame is `(t1, t2, n) = (+x, +y, +z)`; a planar scene
    keeps `(t, n) = (+x, +z)`.

    For a rotating sphere `C = diag(1/m + R^2/J, 1/m + R^2/J, 1/m)` (3.5/m tangentially for a solid
    sphere); for a particle `C = E / m` (the identity for `m = 1`, as in section 5).

    **Arguments:**

    - `radius`: the sphere's radius `R > 0`.
    - `mass`: its mass `m > 0`.
    - `speed`: the speed of the centre before impact.
    - `angle_deg`: the angle of attack from the normal, in degrees (0 is head-on).
    - `inertia`: the moment of inertia about a diameter (default `2/5 m R^2`, a solid sphere;
        `2/3 m R^2` is a thin shell).
    - `spin`: the sphere's angular velocity before impact, world axes (default 0). Spin `w_y > 0`
        is forward roll (topspin) for motion along `+x`: `V_t- = speed sin a - w_y R`; spin about
        `x` moves the contact point along `y` (`V_t2- = w_x R`); spin about the normal `z` is a
        twist that a point contact does not feel.
    - `particle`: treat the sphere as a non-rotating particle (then `spin` must be 0 and
        `rotation = (False, False)`).
    - `friction`: whether the contact carries friction.
    - `planar`: `None` (default) decides from the concrete `spin`: planar exactly when its x
        component is 0 (spin about y and z keeps the contact problem in the x-z plane). When `spin`
        is traced, pass `planar` explicitly. `True` demands a planar contact, `False` gives the 3D
        scene.

    **Returns:**

    A [`jaximpact.Scene`][] with body 2 a [`jaximpact.FixedHalfSpace`][].
    """
    dtype = _dtype(radius, mass, speed, angle_deg, inertia, spin)
    _check_shape(spin, (3,), "spin", "sphere_on_plane")
    if planar is None:
        # Read from the raw argument: inside jit even a literal becomes a tracer once converted.
        if not _is_concrete(spin):
            raise ValueError(
                "sphere_on_plane: `spin` is traced, so planarity cannot be read from it; pass "
                "planar=True (spin about y or z only) or planar=False."
            )
        planar = bool(np.asarray(spin)[0] == 0)
    radius = jnp.asarray(radius, dtype)
    mass = jnp.asarray(mass, dtype)
    speed = jnp.asarray(speed, dtype)
    spin = jnp.asarray(spin, dtype)
    _check_positive_scalar(radius, "radius", "sphere_on_plane")
    _check_finite(speed, "speed", "sphere_on_plane")
    angle = jnp.deg2rad(jnp.asarray(angle_deg, dtype))
    velocity = jnp.stack([speed * jnp.sin(angle), jnp.zeros((), dtype), -speed * jnp.cos(angle)])
    if particle:
        if inertia is not None:
            raise ValueError(
                "sphere_on_plane: a particle has no `inertia`; drop it or set particle=False."
            )
        if _is_concrete(spin) and np.any(np.asarray(spin) != 0):
            raise ValueError(
                f"sphere_on_plane: a particle cannot spin, got `spin` = {np.asarray(spin)}; drop "
                "it or set particle=False."
            )
        body1 = Particle(mass, velocity)
    else:
        moment = (
            solid_sphere_inertia(mass, radius) if inertia is None else jnp.asarray(inertia, dtype)
        )
        _check_shape(moment, (), "inertia", "sphere_on_plane")
        _check_positive_scalar(moment, "inertia", "sphere_on_plane")
        body1 = RigidBody(mass, moment * jnp.eye(3, dtype=dtype), velocity, spin)
    zero = jnp.zeros((), dtype)
    contact = Contact(normal=jnp.array([0.0, 0.0, 1.0], dtype), r1=jnp.stack([zero, zero, -radius]))
    return Scene(body1, FixedHalfSpace(), contact, friction=friction, planar=planar)


def rod_on_plane(
    *,
    half_length: ScalarLike,
    mass: ScalarLike,
    inertia: ScalarLike,
    phi: ScalarLike,
    v_n: ScalarLike,
    v_t: ScalarLike,
    omega: ScalarLike = 0.0,
    friction: bool = True,
    velocity_at: Literal["contact", "centre"] = "contact",
) -> Scene:
    """The paper's planar example of section 3: one end of a rod of length `2L` strikes a fixed
    half-space.

    Geometry (world axes): the half-space is `y <= 0`, the normal `n = +y`, the tangent `t = +x`,
    the motion is in the x-y plane and the rotation about `+z` (counter-clockwise from `t` towards
    `n`); the 3D contact frame is `(t1, t2, n) = (+x, -z, +y)`. The *lower* end `A` touches the
    plane and the rod rises from it towards `+t` at the angle `phi` to the plane: the centre is
    `G = A + L (cos phi, sin phi, 0)`, so `r1 = GA = -L (cos phi, sin phi, 0)`. In the order
    `(t, n)`,

        C = [[1/m + L^2 sin^2 phi / J, -L^2 sin phi cos phi / J],
             [-L^2 sin phi cos phi / J, 1/m + L^2 cos^2 phi / J]],

    which for `L = m = 1`, `J = 1/6`, `phi = pi/4` is `[[4, -3], [-3, 4]]`, the paper's matrix. The
    off-diagonal is negative because the touching end lies on the `-t` side of the centre, i.e. the
    contact point slides (for `v_t > 0`) towards the side over which the rod leans; the mirror image
    (`phi -> pi - phi`) flips its sign.

    **Arguments:**

    - `half_length`: `L > 0`.
    - `mass`: `m > 0`.
    - `inertia`: the moment of inertia `J > 0` about the centre, perpendicular to the rod
        (`m L^2 / 3` for a uniform thin rod; the paper uses `1/6`). The moment about the rod's own
        axis cannot matter here, because `r1` lies along the axis and `r1 x e` is perpendicular to
        it; the body is given `J E`.
    - `phi`: the angle between the rod and the plane, in radians, in `(0, pi)`.
    - `v_n`, `v_t`: the approach velocity. With `velocity_at="contact"` (default) these are the
        components `(V_t-, V_n-)` of the contact point's velocity (1.2), as the paper gives them
        (`V_n- = -1`, `V_tau- = 0.6`), and the centre moves at `(v_t, v_n) - omega z x r1`. With
        `velocity_at="centre"` they are the components of the centre's velocity and `V-` follows
        from (1.2). They coincide when `omega = 0`.
    - `omega`: the angular velocity about `+z` before impact (default 0).
    - `friction`: whether the contact carries friction.
    - `velocity_at`: `"contact"` or `"centre"`, see above.

    **Returns:**

    A planar [`jaximpact.Scene`][], components `(t, n)`, body 2 a [`jaximpact.FixedHalfSpace`][].
    """
    if velocity_at not in ("contact", "centre"):
        raise ValueError(
            f"rod_on_plane: `velocity_at` must be 'contact' or 'centre', got {velocity_at!r}."
        )
    dtype = _dtype(half_length, mass, inertia, phi, v_n, v_t, omega)
    half_length = jnp.asarray(half_length, dtype)
    inertia = jnp.asarray(inertia, dtype)
    phi = jnp.asarray(phi, dtype)
    omega = jnp.asarray(omega, dtype)
    _check_positive_scalar(half_length, "half_length", "rod_on_plane")
    _check_positive_scalar(inertia, "inertia", "rod_on_plane")
    if _is_concrete(phi) and not 0 < float(phi) < math.pi:
        raise ValueError(
            "rod_on_plane: `phi` must lie in (0, pi) radians so that the rod rises from the plane, "
            f"got {float(phi)}."
        )
    zero = jnp.zeros((), dtype)
    r1 = -half_length * jnp.stack([jnp.cos(phi), jnp.sin(phi), zero])
    angular_velocity = jnp.stack([zero, zero, omega])
    given = jnp.stack([jnp.asarray(v_t, dtype), jnp.asarray(v_n, dtype), zero])
    if velocity_at == "contact":
        velocity = given - jnp.cross(angular_velocity, r1)
    else:
        velocity = given
    body1 = RigidBody(mass, inertia * jnp.eye(3, dtype=dtype), velocity, angular_velocity)
    contact = Contact(normal=jnp.array([0.0, 1.0, 0.0], dtype), r1=r1)
    return Scene(body1, FixedHalfSpace(), contact, friction=friction, planar=True)


def two_spheres(
    *,
    radius1: ScalarLike,
    mass1: ScalarLike,
    radius2: ScalarLike,
    mass2: ScalarLike,
    velocity1: Vec3Like,
    velocity2: Vec3Like,
    spin1: Vec3Like = (0.0, 0.0, 0.0),
    spin2: Vec3Like = (0.0, 0.0, 0.0),
    normal: Vec3Like,
    inertia1: ScalarLike | None = None,
    inertia2: ScalarLike | None = None,
    friction: bool = True,
    tangent_hint: Vec3Like | None = None,
) -> Scene:
    """Two spheres in contact, in 3D.

    Sphere 1 lies on the `+normal` side: `r1 = -radius1 n`, `r2 = +radius2 n`, and
    `V = v1 + w1 x r1 - v2 - w2 x r2` (1.2).

    **Arguments:**

    - `radius1`, `mass1`, `radius2`, `mass2`: radii and masses, all > 0.
    - `velocity1`, `velocity2`: the centres' velocities before impact (world axes).
    - `spin1`, `spin2`: the angular velocities before impact (world axes, default 0).
    - `normal`: the contact normal, from sphere 2 towards sphere 1 (normalised).
    - `inertia1`, `inertia2`: moments of inertia about a diameter (default `2/5 m R^2`).
    - `friction`: whether the contact carries friction.
    - `tangent_hint`: optional preferred direction of `t1` (see [`jaximpact.contact_frame`][]).

    **Returns:**

    A 3D [`jaximpact.Scene`][] (the pair is not assumed planar).
    """
    dtype = _dtype(
        radius1,
        mass1,
        radius2,
        mass2,
        velocity1,
        velocity2,
        spin1,
        spin2,
        normal,
        inertia1,
        inertia2,
    )
    bodies = []
    for index, (radius, mass, velocity, spin, inertia) in enumerate(
        [
            (radius1, mass1, velocity1, spin1, inertia1),
            (radius2, mass2, velocity2, spin2, inertia2),
        ],
        start=1,
    ):
        radius = jnp.asarray(radius, dtype)
        mass = jnp.asarray(mass, dtype)
        _check_positive_scalar(radius, f"radius{index}", "two_spheres")
        moment = (
            solid_sphere_inertia(mass, radius) if inertia is None else jnp.asarray(inertia, dtype)
        )
        _check_shape(moment, (), f"inertia{index}", "two_spheres")
        _check_positive_scalar(moment, f"inertia{index}", "two_spheres")
        bodies.append(RigidBody(mass, moment * jnp.eye(3, dtype=dtype), velocity, spin))
    normal = jnp.asarray(normal, dtype)
    _check_shape(normal, (3,), "normal", "two_spheres")
    n = _unit(normal, "normal", "two_spheres")
    contact = Contact(
        normal=n,
        r1=-jnp.asarray(radius1, dtype) * n,
        r2=jnp.asarray(radius2, dtype) * n,
        tangent_hint=tangent_hint,
    )
    return Scene(bodies[0], bodies[1], contact, friction=friction, planar=False)


def _corner_signs(dtype) -> _Corners:
    # Corner k has sign +1 along body axis j when bit j of k is set.
    bits = (np.arange(8)[:, None] >> np.arange(3)[None, :]) & 1
    return jnp.asarray(2 * bits - 1, dtype)


def box_corner_on_plane(
    *,
    half_extents: Vec3Like,
    mass: ScalarLike,
    rotation: Mat3Like,
    velocity: Vec3Like,
    angular_velocity: Vec3Like,
    corner: int | Vec3Like | None = None,
    friction: bool = True,
) -> Scene:
    """A corner of a solid box striking the fixed plane `z = 0`, in 3D.

    The normal is `+z`, the contact frame `(+x, +y, +z)`. The box's centre is above the plane and
    the touching corner is `r1 = R (s * half_extents)` from the centre, for a sign vector `s` in
    `{-1, +1}^3` (body axes).

    **Arguments:**

    - `half_extents`: the box's half side lengths along its body axes, each > 0.
    - `mass`: `m > 0`; the inertia is that of a solid box, principal moments
        `m/3 (h_y^2 + h_z^2, h_x^2 + h_z^2, h_x^2 + h_y^2)` about the body axes.
    - `rotation`: the box's orientation, a proper rotation whose columns are the body axes in world
        axes.
    - `velocity`, `angular_velocity`: the centre's velocity and the angular velocity before impact
        (world axes).
    - `corner`: which corner touches: `None` (default) for the lowest one (ties go to the lowest
        index), an index `k` in `0..7` (bit `j` of `k` set means `s_j = +1`), or the sign vector `s`
        itself. With concrete values a corner that is not the lowest is an error (the plane would
        cut the box).
    - `friction`: whether the contact carries friction.

    **Returns:**

    A 3D [`jaximpact.Scene`][] with body 2 a [`jaximpact.FixedHalfSpace`][].
    """
    owner = "box_corner_on_plane"
    dtype = _dtype(half_extents, mass, rotation, velocity, angular_velocity)
    half_extents = jnp.asarray(half_extents, dtype)
    rotation = jnp.asarray(rotation, dtype)
    _check_shape(half_extents, (3,), "half_extents", owner)
    if _is_concrete(half_extents) and not np.all(np.asarray(half_extents) > 0):
        raise ValueError(
            f"{owner}: every entry of `half_extents` must be > 0, got {np.asarray(half_extents)}."
        )
    _check_rotation(rotation, "rotation", owner)
    offsets = (_corner_signs(dtype) * half_extents) @ rotation.T  # (8, 3): every corner, world axes
    heights = offsets[:, 2]
    if corner is None:
        r1 = offsets[jnp.argmin(heights)]
    else:
        corner = jnp.asarray(corner)
        if corner.shape == ():
            if not jnp.issubdtype(corner.dtype, jnp.integer):
                raise ValueError(
                    f"{owner}: a corner index must be an integer in 0..7, got {corner}."
                )
            if _is_concrete(corner) and not 0 <= int(corner) <= 7:
                raise ValueError(f"{owner}: `corner` index must lie in 0..7, got {int(corner)}.")
            signs = 2 * ((corner >> jnp.arange(3)) & 1) - 1
        else:
            _check_shape(corner, (3,), "corner", owner)
            if _is_concrete(corner) and not np.all(np.abs(np.asarray(corner)) == 1):
                raise ValueError(
                    f"{owner}: a `corner` sign vector must have entries +1 or -1, got "
                    f"{np.asarray(corner)}."
                )
            signs = corner
        r1 = rotation @ (signs.astype(dtype) * half_extents)
        if _is_concrete(r1, heights):
            lowest = float(np.min(np.asarray(heights)))
            tol = 1e3 * _eps(dtype) * float(np.max(np.asarray(half_extents)))
            if float(r1[2]) > lowest + tol:
                raise ValueError(
                    f"{owner}: `corner` is at height {float(r1[2]):.6g} above the centre but the "
                    f"lowest corner is at {lowest:.6g}; the plane z = 0 would cut the box. Pass "
                    "corner=None for the lowest corner."
                )
    h2 = half_extents**2
    moments = mass / 3.0 * jnp.stack([h2[1] + h2[2], h2[0] + h2[2], h2[0] + h2[1]])
    body1 = RigidBody.from_principal(mass, moments, rotation, velocity, angular_velocity)
    contact = Contact(normal=jnp.array([0.0, 0.0, 1.0], dtype), r1=r1)
    return Scene(body1, FixedHalfSpace(), contact, friction=friction, planar=False)
