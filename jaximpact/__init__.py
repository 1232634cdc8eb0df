"""jaximpact: exact, stable, differentiable impulse-space frictional impact of rigid bodies.

After A. P. Ivanov, "Energetics of a collision with friction" (J. Appl. Math. Mech., 1991).
"""

from ._restitution import (
    AbstractRule as AbstractRule,
    Ivanov as Ivanov,
    Newton as Newton,
    Poisson as Poisson,
    Stronge as Stronge,
    rule_from_name as rule_from_name,
)
from ._solution import (
    STATUS_NAMES as STATUS_NAMES,
    Coefficients as Coefficients,
    Solution as Solution,
    Status as Status,
    status_message as status_message,
    status_name as status_name,
)
from ._solve import default_tolerances as default_tolerances, solve as solve

__version__ = "0.1.0"
