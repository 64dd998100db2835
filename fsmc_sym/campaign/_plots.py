"""Figures of a campaign (no pyplot): outcome scatter maps and metric histograms."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from fsmc_sym.base._escape import mathtext
from fsmc_sym.model.outcome import OUTCOMES

_COLORS = {"converged": "#2ca02c", "bounded": "#ff7f0e", "diverged": "#d62728"}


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
    for o in OUTCOMES:
        sel = out == o
        if np.any(sel):
            ax.scatter(xv[sel], yv[sel], s=size, c=_COLORS[o], label=f"{o} ({int(sel.sum())})",
                       edgecolors="none")
    ax.set_xlabel(mathtext(x))
    ax.set_ylabel(mathtext(y))
    ax.set_title(f"{mathtext(res.summary.get('design', ''))}: {title}")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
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
    for o in OUTCOMES:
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
