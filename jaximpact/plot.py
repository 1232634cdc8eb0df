"""Matplotlib figures of fits and sweeps.

matplotlib is imported only when a figure is drawn (`pip install jaximpact[plot]`).
"""

from ._plot_fit import plot_fit as plot_fit
from ._plot_sweep import (
    REGIME_COLORS as REGIME_COLORS,
    observables_vs_angle as observables_vs_angle,
    regime_map as regime_map,
)
