"""Restitution rules: where a collision with friction ends.

Each rule is a final `equinox.Module` whose coefficient is a differentiable array leaf, so a rule can be
vmapped over and differentiated with respect to its coefficient. The rule only states *what* it tracks
and *which value ends the collision*; the path machinery (`_closed_form.py`, `_slip_ode.py`) finds where
along the impulse path that value is reached.

Notation (the paper's): `p = I_n` the normal impulse, `I1` the end of compression (`V_n = 0`), `I0` the
kinetic-energy minimum (`Z = V_n - mu |V_tau| = 0`, Theorem 1), `I2` the end of the collision,
`W(p) = integral of V_n dI_n` the work of the normal reaction and `E(p) = T(p) - T-` the energy change
along the path.
"""

import abc
from typing import TYPE_CHECKING, ClassVar, NamedTuple

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, Int

from ._custom_types import Scalar


def _is_concrete(x) -> bool:
    try:
        np.asarray(x)
    except Exception:  # a tracer
        return False
    return True


class AbstractRule(eqx.Module):
    """Base class of the restitution rules (abstract).

    Concrete rules: [`jaximpact.Newton`][], [`jaximpact.Poisson`][], [`jaximpact.Stronge`][],
    [`jaximpact.Ivanov`][]. Each has one field, `coefficient`, an array leaf.

    A rule is built from any real number: the coefficient's range (`bounds`) is checked by
    [`jaximpact.solve`][], which raises on a value outside it (`throw=True`) or reports the status
    `coefficient_out_of_range` for that row (`throw=False`), so that a batch of rules may hold bad
    rows without stopping the others. A non-numeric coefficient (a string, `None`) is a `TypeError`
    at construction.
    """

    coefficient: eqx.AbstractVar[Float[Array, "..."]]

    #: the closed interval of admissible coefficients
    bounds: ClassVar[tuple[float, float]] = (0.0, 1.0)
    #: the name of the rule in tables and on the command line
    name: ClassVar[str] = ""
    #: the paper's equation that defines the rule
    equation: ClassVar[str] = ""
    #: the name of the coefficient
    symbol: ClassVar[str] = ""

    if TYPE_CHECKING:
        # every concrete rule is built from its coefficient alone (`RULES[name](coefficient)`)
        def __init__(self, coefficient: ArrayLike, /) -> None: ...

    @abc.abstractmethod
    def describe(self) -> str:
        """A one-line human description of the rule."""


def check_numeric(x, name: str, expected: str = "a number") -> None:
    """Raise a clear error when `x` is not real numbers (a string, `None`, a ragged nested list,
    complex or boolean values). Arrays and tracers of a numeric dtype pass without a copy.

    `name` names the argument in the message (e.g. `"jaximpact.solve: mu"`), `expected` says what
    it should be (e.g. `"a (2, 2) or (3, 3) array"`)."""
    dtype = getattr(x, "dtype", None)
    if dtype is not None and hasattr(x, "shape"):  # an array or a tracer
        if jnp.issubdtype(dtype, jnp.floating) or jnp.issubdtype(dtype, jnp.integer):
            return  # (bfloat16 and friends included)
        raise TypeError(f"{name} must be {expected} (real numbers), got an array of dtype {dtype}")
    if isinstance(x, (str, bytes)):
        raise TypeError(
            f"{name} must be {expected}, got the string {x!r}; convert it first, e.g. float({x!r})"
        )
    if x is None:
        raise TypeError(f"{name} must be {expected}, got None")
    try:
        arr = np.asarray(x)
    except (ValueError, TypeError):
        lengths = None
        if isinstance(x, (list, tuple)):
            lengths = [len(r) if isinstance(r, (list, tuple)) else "a scalar" for r in x]
        raise ValueError(
            f"{name} must be {expected}: got a ragged nested sequence"
            + (f" (rows of lengths {', '.join(str(n) for n in lengths)})" if lengths else "")
            + "; every row must have the same number of entries"
        ) from None
    if arr.dtype == object:
        raise TypeError(f"{name} must be {expected}, got {type(x).__name__} {x!r}")
    if arr.dtype.kind not in "iuf":
        what = {"b": "boolean", "c": "complex", "U": "string", "S": "bytes"}.get(
            arr.dtype.kind, str(arr.dtype)
        )
        raise TypeError(f"{name} must be {expected} (real numbers), got {what} values")


def _as_coefficient(x: ArrayLike, rule: str = "the rule", symbol: str = "coefficient") -> Scalar:
    check_numeric(x, f"{rule}: the coefficient {symbol}")
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.result_type(float))
    return x


class Newton(AbstractRule):
    """Newton's kinematic rule (1.5): the collision ends when `V_n+ = -e V_n-`.

    The end is the first upward crossing of `V_n = e |V_n-|`. With friction and a turning slip direction
    this rule can create energy (the paper's rod example, section 3.2: Delta T = +9/175 for e = 0.8).

    **Arguments:**

    - `e`: the kinematic coefficient of restitution, in [0, 1].
    """

    coefficient: Float[Array, "..."]
    name: ClassVar[str] = "newton"
    equation: ClassVar[str] = "1.5"
    symbol: ClassVar[str] = "e"

    def __init__(self, e: ArrayLike):
        self.coefficient = _as_coefficient(e, "Newton", "e")

    @property
    def e(self):
        return self.coefficient

    def describe(self) -> str:
        return "Newton's kinematic rule (1.5): V_n+ = -e V_n-"


class Poisson(AbstractRule):
    """Poisson's kinetic rule (1.4): the collision ends at `I2 = (1 + kappa) I1`.

    For `kappa <= 1` the energy never increases (the corollary of Theorem 2).

    **Arguments:**

    - `kappa`: the kinetic coefficient of restitution, in [0, 1].
    """

    coefficient: Float[Array, "..."]
    name: ClassVar[str] = "poisson"
    equation: ClassVar[str] = "1.4"
    symbol: ClassVar[str] = "kappa"

    def __init__(self, kappa: ArrayLike):
        self.coefficient = _as_coefficient(kappa, "Poisson", "kappa")

    @property
    def kappa(self):
        return self.coefficient

    def describe(self) -> str:
        return "Poisson's kinetic rule (1.4): I2 = (1 + kappa) I1"


class Stronge(AbstractRule):
    """Stronge's energetic rule (4.3): the work of the normal reaction in restitution is
    `eta*^2` times minus its work in compression.

    The collision ends where `W(I2) - W(I1) = -eta*^2 W(I1)`, `W = integral of V_n dI_n` carried through
    every phase of the path.

    **Arguments:**

    - `eta`: the energetic coefficient `eta*`, in [0, 1].
    """

    coefficient: Float[Array, "..."]
    name: ClassVar[str] = "stronge"
    equation: ClassVar[str] = "4.3"
    symbol: ClassVar[str] = "eta*"

    def __init__(self, eta: ArrayLike):
        self.coefficient = _as_coefficient(eta, "Stronge", "eta*")

    @property
    def eta(self):
        return self.coefficient

    def describe(self) -> str:
        return "Stronge's energetic rule (4.3): -W(I1..I2) = eta*^2 W(0..I1)"


class Ivanov(AbstractRule):
    """Ivanov's energy coefficient (4.1): `T+ - T0 = eta^2 (T- - T0)`, `T0` the minimum of the kinetic
    energy along the impulse path (where `Z = 0`, Theorem 1).

    For `eta >= 0` the collision ends after the energy minimum `I0`; a negative `eta` (allowed in
    [-1, 1], as in the paper's section 4 after (4.8)) ends it before `I0`, so that the energy decreases
    over the whole collision. For a constant slip direction the rule reduces to (4.8):
    `eta = -(V+, I') / (V-, I')`.

    **Arguments:**

    - `eta`: the energy coefficient, in [-1, 1].
    """

    coefficient: Float[Array, "..."]
    bounds: ClassVar[tuple[float, float]] = (-1.0, 1.0)
    name: ClassVar[str] = "ivanov"
    equation: ClassVar[str] = "4.1"
    symbol: ClassVar[str] = "eta"

    def __init__(self, eta: ArrayLike):
        self.coefficient = _as_coefficient(eta, "Ivanov", "eta")

    @property
    def eta(self):
        return self.coefficient

    def describe(self) -> str:
        return "Ivanov's energy rule (4.1): T+ - T0 = eta^2 (T- - T0)"


class RuleSpec(NamedTuple):
    """A rule as data, for the path machinery: `kind` (0 Newton, 1 Poisson, 2 Stronge, 3 Ivanov) and
    the coefficient `k`, both arrays. One compiled path then serves every rule, and a vmapped batch
    may mix rules."""

    kind: Int[Array, ""]
    k: Float[Array, ""]


RULES: dict[str, type[AbstractRule]] = {
    "newton": Newton,
    "poisson": Poisson,
    "stronge": Stronge,
    "ivanov": Ivanov,
}

# A rule's kind is its place in RULES (stable: tables and mixed batches store it).
RULE_KINDS: dict[str, int] = {name: kind for kind, name in enumerate(RULES)}


def rule_spec(rule: "AbstractRule", dtype=None) -> RuleSpec:
    k = jnp.asarray(rule.coefficient, dtype)
    return RuleSpec(jnp.asarray(RULE_KINDS[rule.name], jnp.int32), k)


def rule_class(rule: "str | type[AbstractRule] | AbstractRule") -> type[AbstractRule]:
    """The rule class that `rule` names: a name (`newton`, `poisson`, `stronge`, `ivanov`, any
    case), one of the four classes, or a rule (its class). The one place a rule name is resolved
    (`rule_from_name`, `fit`, `compare_rules` and `sweep` call it). Raises `ValueError` otherwise."""
    if isinstance(rule, str):
        try:
            return RULES[rule.lower()]
        except KeyError:
            raise ValueError(f"unknown rule {rule!r}: expected one of {', '.join(RULES)}") from None
    if isinstance(rule, type) and issubclass(rule, AbstractRule) and rule.name in RULES:
        return rule
    if isinstance(rule, AbstractRule):
        return type(rule)
    raise ValueError(
        f"rule must be a rule name ({', '.join(RULES)}) or one of the classes jaximpact.Newton, "
        f"Poisson, Stronge, Ivanov; got {rule!r}"
    )


def rule_from_name(name: str, coefficient: ArrayLike) -> AbstractRule:
    """Build a rule from its name (`newton`, `poisson`, `stronge`, `ivanov`) and coefficient."""
    return rule_class(name)(coefficient)
