"""Standard figures of a sweep (matplotlib, imported lazily: `pip install jaximpact[plot]`).

- `observables_vs_angle`: each observable against the attack angle, one line per rule (and per value
  of any other input that varies).
- `regime_map`: the regime of every row over two swept inputs (slip throughout, stick, reversal or
  resumption, no impact, failed), with the rows that gain energy flagged; one panel per rule.

Both draw on a new `matplotlib.figure.Figure` (no pyplot state, no GUI backend needed) unless given
axes, and return the figure.
"""

from typing import Any

import numpy as np

from ._optional import require
from ._sphere import OBSERVABLES
from ._sweep import REGIMES, SweepResult

__all__ = ["REGIME_COLORS", "observables_vs_angle", "regime_map"]

#: Colours of the regimes in `regime_map`.
REGIME_COLORS: dict[str, str] = {
    "slip": "#4c72b0",
    "stick": "#55a868",
    "reversal": "#dd8452",
    "no_impact": "#cccccc",
    "failed": "#c44e52",
}

_LABELS = {
    "normal_cor": "normal COR  $-v_n^+/v_n^-$",
    "tangential_cor": "tangential COR  $v_t^+/v_t^-$",
    "loss_coefficient": "loss coefficient  $-\\Delta T/T^-$",
    "rebound_spin_rad_s": "rebound spin (rad/s)",
    "rebound_angle_deg": "rebound angle (deg)",
    "angle_deg": "angle of attack (deg)",
    "speed_m_s": "speed (m/s)",
    "mu": "friction coefficient $\\mu$",
    "coef": "coefficient of restitution",
    "spin_rad_s": "initial spin (rad/s)",
    "coef_newton": "Newton's $e$",
    "coef_poisson": "Poisson's $\\kappa$",
    "coef_stronge": "Stronge's $\\eta_*$",
    "coef_ivanov": "Ivanov's $\\eta$",
    "energy_change": "$\\Delta T$",
}


def _mpl():
    return require("matplotlib.figure", "plotting").Figure


def _check(result):
    if not isinstance(result, SweepResult):
        raise TypeError(f"expected a jaximpact SweepResult, got {type(result).__name__}")


def _filtered(result: SweepResult, conditions: dict) -> SweepResult:
    return result.select(**conditions) if conditions else result


def _varying(result: SweepResult, exclude) -> list[str]:
    """Input columns (and `rule`) that take more than one value among the rows."""
    out = []
    for name in result.inputs:
        if name in exclude:
            continue
        col = result[name]
        if len(col) and len(np.unique(col)) > 1:
            out.append(name)
    return out


def _groups(res: SweepResult, names: list[str]):
    """A group index per row (one per combination of the named columns' values) and labels."""
    if not names:
        return np.zeros(len(res), np.int64), [""]
    inverses, uniques = [], []
    for name in names:
        u, inv = np.unique(res[name], return_inverse=True)
        uniques.append(u)
        inverses.append(inv.ravel())
    flat = np.ravel_multi_index(inverses, [len(u) for u in uniques])
    used, group = np.unique(flat, return_inverse=True)
    labels = []
    for code in used:
        idx = np.unravel_index(code, [len(u) for u in uniques])
        labels.append(
            ", ".join(
                str(u[i]) if name == "rule" else f"{name}={_fmt(u[i])}"
                for name, u, i in zip(names, uniques, idx)
            )
        )
    return group.ravel(), labels


def _fmt(v) -> str:
    if isinstance(v, (float, np.floating)):
        return f"{v:.4g}"
    return str(v)


def observables_vs_angle(
    result: SweepResult,
    observables=None,
    *,
    x: str = "angle_deg",
    max_lines: int = 16,
    fig=None,
    axes=None,
    ok_only: bool = True,
    **conditions,
):
    """Each observable against the attack angle (or another input `x`), one line per rule and per
    combination of the other inputs that vary.

    **Arguments:**

    - `result`: a [`jaximpact.SweepResult`][].
    - `observables`: the output columns to plot (default: the sphere observables that the result
      has, else the equivalent coefficients and the loss).
    - `x`: the input on the horizontal axis (default `angle_deg`).
    - `max_lines`: more line groups than this is an error (fix some inputs with `conditions`).
    - `fig`, `axes`: draw into this figure or these axes (one per observable); default a new figure.
    - `ok_only`: leave out rows whose status is not `successful`.
    - `conditions`: select rows first, e.g. `rule="ivanov"`, `speed_m_s=2.0` (see `SweepResult.select`).

    **Returns:** the matplotlib `Figure`.
    """
    Figure = _mpl()
    _check(result)
    res = _filtered(result, conditions)
    if x not in res.columns:
        raise ValueError(f"x: no column {x!r}; inputs: {', '.join(res.inputs)}")
    if observables is None:
        observables = [c for c in OBSERVABLES if c in res.columns]
        if "normal_cor" not in res.columns:
            observables += [
                c
                for c in ("coef_newton", "coef_poisson", "coef_stronge", "coef_ivanov")
                if c in res.columns
            ]
    elif isinstance(observables, str):
        observables = [observables]
    observables = list(observables)
    for o in observables:
        if o not in res.columns:
            raise ValueError(
                f"observables: no column {o!r} in this sweep (kept: {', '.join(res.outputs)})"
            )
    if not observables:
        raise ValueError("observables: nothing to plot")
    groups_by = _varying(res, exclude={x})
    group, labels = _groups(res, groups_by)
    if len(labels) > max_lines:
        raise ValueError(
            f"observables_vs_angle: {len(labels)} lines (one per combination of "
            f"{', '.join(groups_by)}); fix some of them, e.g. "
            f"observables_vs_angle(result, {groups_by[-1]}=...), or raise max_lines"
        )
    n = len(observables)
    if axes is None:
        if fig is None:
            ncols = min(n, 3)
            nrows = -(-n // ncols)
            fig = Figure(figsize=(4.2 * ncols, 3.3 * nrows), layout="constrained")
        axes = fig.subplots(-(-n // min(n, 3)), min(n, 3), squeeze=False).ravel()
        for ax in axes[n:]:
            ax.set_visible(False)
    else:
        axes = np.atleast_1d(axes).ravel()
        if len(axes) < n:
            raise ValueError(f"axes: {len(axes)} axes for {n} observables")
        fig = axes[0].figure
    xs = np.asarray(res[x], float)
    ok = res.ok if ok_only else np.ones(len(res), bool)
    for ax, obs in zip(axes, observables):
        ys = np.asarray(res[obs], float)
        for gi, label in enumerate(labels):
            sel = ok & (group == gi)
            if not sel.any():
                continue
            order = np.argsort(xs[sel], kind="stable")
            style = "-" if sel.sum() > 1 else "o"
            ax.plot(xs[sel][order], ys[sel][order], style, label=label or None, lw=1.4)
        ax.set_xlabel(_LABELS.get(x, x))
        ax.set_ylabel(_LABELS.get(obs, obs))
        ax.grid(True, alpha=0.3)
    if groups_by:
        axes[0].legend(fontsize="small")
    title = ", ".join(f"{k}={_fmt(v)}" for k, v in conditions.items())
    fig.suptitle(f"{result.scene} sweep" + (f" ({title})" if title else ""))
    return fig


def regime_map(
    result: SweepResult,
    x: str = "angle_deg",
    y: str = "mu",
    *,
    fig=None,
    axes=None,
    flag_energy_gain: bool = True,
    **conditions,
):
    """The regime of every row over two swept inputs, one panel per rule: slip throughout, stick,
    reversal (or resumption, in 3-D), no impact, failed; rows that gain energy (`energy_gain`) are
    marked with a black `x`.

    On a grid (every `(x, y)` pair once per rule) the map is drawn as cells; otherwise as points.
    Other inputs that vary must be fixed with `conditions` (e.g. `speed_m_s=2.0`).

    **Returns:** the matplotlib `Figure`.
    """
    Figure = _mpl()
    _check(result)
    res = _filtered(result, conditions)
    for name, what in ((x, "x"), (y, "y")):
        if name not in res.inputs or name == "rule":
            raise ValueError(
                f"{what}: {name!r} is not an input of this sweep ({', '.join(res.inputs)})"
            )
    if x == y:
        raise ValueError("x and y must be different inputs")
    if "regime" not in res.columns:
        raise ValueError(
            "regime_map needs the 'regime' column (sweep with columns='all' or 'observables')"
        )
    others = [v for v in _varying(res, exclude={x, y, "rule"})]
    if others:
        raise ValueError(
            f"regime_map: {', '.join(others)} also vary; fix them, e.g. "
            f"regime_map(result, {x!r}, {y!r}, {others[0]}=...)"
        )
    rules = [r for r in res.rules if r in set(res["rule"])]
    if axes is None:
        if fig is None:
            fig = Figure(figsize=(4.6 * len(rules) + 1.2, 4.0), layout="constrained")
        axes = fig.subplots(1, len(rules), squeeze=False).ravel()
    else:
        axes = np.atleast_1d(axes).ravel()
        if len(axes) < len(rules):
            raise ValueError(f"axes: {len(axes)} axes for {len(rules)} rules")
        fig = axes[0].figure
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.patches import Patch

    cmap = ListedColormap([REGIME_COLORS[r] for r in REGIMES])
    norm = BoundaryNorm(np.arange(len(REGIMES) + 1) - 0.5, len(REGIMES))
    present = set()
    any_gain = False
    for ax, rule in zip(axes, rules):
        sub = res.select(rule=rule)
        xs = np.asarray(sub[x], float)
        ys = np.asarray(sub[y], float)
        codes = sub.codes("regime").astype(int)
        present |= {REGIMES[c] for c in np.unique(codes)}
        ux, uy = np.unique(xs), np.unique(ys)
        gain = (
            np.asarray(sub["energy_gain"], bool)
            if (flag_energy_gain and "energy_gain" in sub.columns)
            else np.zeros(len(sub), bool)
        )
        on_grid = len(ux) * len(uy) == len(sub) and len(sub) > 1 and len(ux) > 1 and len(uy) > 1
        img = None
        if on_grid:
            ix = np.searchsorted(ux, xs)
            iy = np.searchsorted(uy, ys)
            img = np.full((len(uy), len(ux)), -1)
            img[iy, ix] = codes
            if (img < 0).any():
                img = None  # not a full grid: scatter instead
        if img is not None:
            ax.pcolormesh(_edges(ux), _edges(uy), img, cmap=cmap, norm=norm, shading="flat")
        else:
            ax.scatter(xs, ys, c=codes, cmap=cmap, norm=norm, s=18, edgecolors="none")
        if gain.any():
            any_gain = True
            ax.plot(xs[gain], ys[gain], "x", color="k", ms=3.5, mew=0.8, ls="none")
        ax.set_title(rule)
        ax.set_xlabel(_LABELS.get(x, x))
        ax.set_ylabel(_LABELS.get(y, y))
    handles: list[Any] = [
        Patch(color=REGIME_COLORS[r], label=r.replace("_", " ")) for r in REGIMES if r in present
    ]
    if any_gain:
        from matplotlib.lines import Line2D

        handles.append(Line2D([], [], marker="x", color="k", ls="none", label="energy gain"))
    try:
        fig.legend(handles=handles, loc="outside right center", fontsize="small")
    except (ValueError, TypeError):  # a figure without constrained layout
        fig.legend(handles=handles, loc="center right", fontsize="small")
    title = ", ".join(f"{k}={_fmt(v)}" for k, v in conditions.items())
    fig.suptitle(f"{result.scene}: regimes" + (f" ({title})" if title else ""))
    return fig


def _edges(u: np.ndarray) -> np.ndarray:
    """Cell edges around sorted centres."""
    if len(u) == 1:
        return np.array([u[0] - 0.5, u[0] + 0.5])
    mid = 0.5 * (u[1:] + u[:-1])
    return np.concatenate([[u[0] - (mid[0] - u[0])], mid, [u[-1] + (u[-1] - mid[-1])]])
