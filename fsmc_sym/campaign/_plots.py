"""Figures of a campaign (no pyplot): outcome scatter maps and metric histograms.

Axes of initial states are named by the plant's outputs (``y1(0)``, ``y1(1)``,
``ybar1(0)``, or the plant's own names and units, e.g. ``q1(0) [rad]``), with
the table column in parentheses; see :func:`axis_labels`.
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from fsmc_sym.base._escape import mathtext
from fsmc_sym.model.outcome import OUTCOMES

#: Colours of the outcome classes ("bounded": tables written before issue 20).
_COLORS = {"converged": "#2ca02c", "small": "#1f77b4", "large": "#ff7f0e",
           "bounded": "#ff7f0e", "diverged": "#d62728"}
#: Classes drawn, in order: today's and the old label of older tables.
_DRAWN = (*OUTCOMES, "bounded")


def axis_labels(design) -> dict[str, str]:
    """Axis names of the state columns ``x0[j]`` / ``xr0[j]`` of a campaign table.

    The state of (1) is laid out per subsystem i as ``[y_{i,k}, ..., y_{i,k+r_i-1}]``
    (equations.md section 1), so ``x0[j]`` is ``y_i(l)``, the output i at step l of
    the initial state, and ``xr0[j]`` the reference model's ``ybar_i(l)`` (2).
    """
    plant = design.plant
    out: dict[str, str] = {}
    j = 0
    for i, ri in enumerate(plant.r):
        name = plant.output_names[i] if i < len(plant.output_names) else f"y{i + 1}"
        unit = plant.output_units[i] if i < len(plant.output_units) else ""
        for lag in range(ri):
            u = f" [{unit}]" if unit else ""
            out[f"x0[{j}]"] = f"{name}({lag}){u}  (x0[{j}])"
            out[f"xr0[{j}]"] = f"ybar{i + 1}({lag}){u}  (xr0[{j}])"
            j += 1
    return out


def _class_label(o: str, n: int, summary: dict) -> str:
    """Legend entry of an outcome class with its threshold (tail max(|e|, |S|), last 10 %)."""
    tol, small = summary.get("convergence_tol"), summary.get("small_tol")
    what = {"converged": f"tail max |e|,|S| < {tol:g}" if tol is not None else "",
            "small": f"tail max |e|,|S| < {small:g}" if small is not None else "",
            "large": f"finite, tail max >= {small:g}" if small is not None else ""}.get(o, "")
    return f"{o} ({n})" + (f": {what}" if what else "")


def plot_scatter(res, ax, x: str | None, y: str | None, title: str) -> Figure:
    """Runs over two columns of the table, coloured by outcome."""
    cols = res.table.column_names
    for c in (x, y):
        if c is None or c not in cols:
            raise ValueError(f"need two columns of the campaign table to plot; got {x!r}, "
                             f"{y!r} (columns: {', '.join(cols)})")
    if ax is None:
        fig = Figure(figsize=(6.0, 5.0), layout="constrained")
        ax = fig.add_subplot(1, 1, 1)
    else:
        fig = ax.figure
    out = res.table.column("outcome").to_numpy(zero_copy_only=False)
    xv = res.table.column(x).to_numpy()
    yv = res.table.column(y).to_numpy()
    size = max(2.0, min(30.0, 6000.0 / max(len(out), 1)))
    for o in _DRAWN:
        sel = out == o
        if np.any(sel):
            ax.scatter(xv[sel], yv[sel], s=size, c=_COLORS[o],
                       label=_class_label(o, int(sel.sum()), res.summary), edgecolors="none")
    ax.set_xlabel(mathtext(x))
    ax.set_ylabel(mathtext(y))
    ax.set_title(f"{mathtext(res.summary.get('design', ''))}: {title}")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    names = res.summary.get("axis_labels") or {}     # older summaries: the column names
    ax.set_xlabel(mathtext(names.get(x, x)))
    ax.set_ylabel(mathtext(names.get(y, y)))
    return fig


def plot_histograms(res, ax=None) -> Figure:
    """Histograms of final |e| (log10, finite runs) and of the chattering index."""
    if ax is None:
        fig = Figure(figsize=(9.0, 3.6), layout="constrained")
        axes = [fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)]
    else:
        fig = ax.figure
        axes = [ax, ax]
    fe = res.table.column("final_e").to_numpy()
    out = res.table.column("outcome").to_numpy(zero_copy_only=False)
    ch = res.table.column("chattering").to_numpy()
    for o in _DRAWN:
        sel = (out == o) & np.isfinite(fe) & (fe > 0)
        if np.any(sel):
            axes[0].hist(np.log10(fe[sel]), bins=40, alpha=0.6, color=_COLORS[o], label=o)
        sel = (out == o) & np.isfinite(ch)
        if np.any(sel):
            axes[1].hist(ch[sel], bins=40, range=(0, 1), alpha=0.6, color=_COLORS[o], label=o)
    axes[0].set_xlabel("log10 final |e|")
    axes[1].set_xlabel("chattering index (sign-change rate of du, last half)")
    for a in axes:
        a.set_ylabel("runs")
        a.grid(True, alpha=0.3)
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=8)
    fig.suptitle(f"{mathtext(res.summary.get('design', ''))}: final |e| and chattering")
    return fig
