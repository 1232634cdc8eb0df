"""jaxtyping aliases shared by the package.

Named axes: `dim` is the contact-frame dimension (2 for a planar contact ordered (t, n), 3 for a spatial
one ordered (t1, t2, n)); `tan` is the tangential dimension (`dim - 1`).
"""

from typing import TypeAlias

from jaxtyping import Array, ArrayLike, Bool, Float, Int

Scalar: TypeAlias = Float[Array, ""]
ScalarLike: TypeAlias = float | Float[ArrayLike, ""]
BoolScalar: TypeAlias = Bool[Array, ""]
IntScalar: TypeAlias = Int[Array, ""]
Vec: TypeAlias = Float[Array, " dim"]
Mat: TypeAlias = Float[Array, "dim dim"]
Vec3: TypeAlias = Float[Array, "3"]
Mat3: TypeAlias = Float[Array, "3 3"]
TanVec: TypeAlias = Float[Array, " tan"]
TanMat: TypeAlias = Float[Array, "tan tan"]
