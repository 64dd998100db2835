"""The claim audit of Theorem 1 over every candidate a tune evaluated.

Theorem 1 claims that its hypotheses -- the plant class (1), Assumptions 1-2,
Schur-stable sliding and reference polynomials, Lemma 2 and the gain
conditions (16) (:data:`tuning.hypotheses.THEOREM1_HYPOTHESES`) -- make e and
S converge. Over every evaluated candidate this module counts:

* the contingency table {(16) holds, (16) fails} x {converged, small, large,
  diverged} (the four outcome classes of ``fsmc campaign``) of the nominal run
  (from the design's x0: what ``fsmc verify`` judges), and the same over every
  campaign run;
* the table {every Theorem-1 hypothesis holds, some fails, not every one
  checked} x outcomes (Assumptions 1-2 and Lemma 2 are checked only for the
  finalists and the counterexample suspects, :mod:`tuning.finalists`);
* the table {(16) holds / fails} x {reaching condition (a diagnostic) holds / fails}
  x outcomes;
* counterexamples: candidates meeting every checkable hypothesis of Theorem
  1 whose nominal run diverges; suspects: those meeting (16) with no
  Theorem-1 hypothesis known to fail whose nominal run diverges (what
  ``fsmc tune`` verifies).

The outcome maps draw k_{i,1} against k_{i,2} per subsystem, coloured by the
nominal outcome, in slices of (alpha_i, beta_i, G_scale_i): each searched one
of the three is split at the midpoint of its range (up to 8 panels), drawn as a
grid of at most 4 columns (2 rows of 4 for 8 slices), one block per subsystem.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from .objective import OUTCOMES as _OUTCOMES
from .search import Candidate
from .space import TuneSpace

__all__ = ["OUTCOMES", "contingency", "claim_audit", "counterexample_candidates",
           "counterexample_suspects", "plot_outcome_maps"]

#: The outcome classes of a run, best first: those of ``fsmc campaign``
#: (:data:`fsmc_sym.model.outcome.OUTCOMES`, with ``verification.small_tol``).
OUTCOMES = _OUTCOMES
#: The colours of ``fsmc campaign``'s figures, class by class.
_COLORS = {"converged": "#2ca02c", "small": "#1f77b4", "large": "#ff7f0e",
           "bounded": "#ff7f0e", "diverged": "#d62728"}
#: Classes drawn in the maps, in order: today's and "bounded" (= small or large) of
#: candidates written before the four classes (as ``fsmc campaign``'s figures do).
_DRAWN = (*OUTCOMES, "bounded")


def contingency(cands: Sequence[Candidate], rows: dict[str, Callable[[Candidate], bool]],
                per_run: bool = False) -> dict[str, dict[str, int]]:
    """``{row: {outcome: count}}``: nominal outcomes (or every run's with ``per_run``)."""
    out = {r: dict.fromkeys(OUTCOMES, 0) for r in rows}
    for c in cands:
        for r, pred in rows.items():
            if pred(c):
                if per_run:
                    for o in c.outcomes:
                        out[r][o] += 1
                else:
                    out[r][c.nominal["outcome"]] += 1
    return out


def _g16(c: Candidate) -> bool:
    return bool(c.hypotheses["gain_16"])


def _reach(c: Candidate) -> bool:
    return bool(c.hypotheses["reaching"])


def counterexample_candidates(cands: Sequence[Candidate]) -> list[Candidate]:
    """Candidates meeting every checkable Theorem-1 hypothesis whose nominal run diverges."""
    return [c for c in cands if c.hypotheses["theorem1"] is True
            and c.nominal["outcome"] == "diverged"]


def counterexample_suspects(cands: Sequence[Candidate]) -> list[Candidate]:
    """Candidates meeting (16), with no Theorem-1 hypothesis known to fail, whose nominal
    run diverges: the ones worth an ``fsmc verify``."""
    return [c for c in cands if _g16(c) and c.hypotheses["theorem1"] is not False
            and c.nominal["outcome"] == "diverged"]


def claim_audit(cands: Sequence[Candidate]) -> dict[str, Any]:
    """Every table of the audit (module docstring) as a JSON-serializable dict."""
    g16 = {"(16) holds": _g16, "(16) fails": lambda c: not _g16(c)}
    th1 = {"every Theorem-1 hypothesis holds": lambda c: c.hypotheses["theorem1"] is True,
           "some Theorem-1 hypothesis fails": lambda c: c.hypotheses["theorem1"] is False,
           "not every Theorem-1 hypothesis checked":
               lambda c: c.hypotheses["theorem1"] is None}
    mech = {f"(16) {a}, reaching {b}": (lambda c, a=a, b=b: (_g16(c) == (a == "holds"))
                                        and (_reach(c) == (b == "holds")))
            for a in ("holds", "fails") for b in ("holds", "fails")}
    failed_th1: dict[str, int] = {}
    for c in cands:
        for name in c.hypotheses["failed"]:
            failed_th1[name] = failed_th1.get(name, 0) + 1
    cex = counterexample_candidates(cands)
    return {
        "candidates": len(cands),
        "runs": sum(len(c.outcomes) for c in cands),
        "gain16_x_outcome": contingency(cands, g16),
        "gain16_x_outcome_all_runs": contingency(cands, g16, per_run=True),
        "theorem1_x_outcome": contingency(cands, th1),
        "gain16_reaching_x_outcome": contingency(cands, mech),
        "candidates_failing_each_check": failed_th1,
        "counterexamples_found": len(cex),
        "counterexample_indices": [c.index for c in cex],
        "counterexample_suspects": len(counterexample_suspects(cands)),
    }


def _slices(space: TuneSpace, i: int) -> list[tuple[str, Callable[[Candidate], bool]]]:
    cuts = [(r.name, r.key, 0.5 * (r.lo + r.hi)) for r in space.ranges
            if r.subsystem == i and r.name in ("alpha", "beta", "G_scale")]
    slices: list[tuple[str, Callable[[Candidate], bool]]] = [("all", lambda c: True)]
    for name, key, mid in cuts:
        nxt = []
        for label, pred in slices:
            for side in ("<", ">="):
                lab = ("" if label == "all" else label + ", ") + f"{name} {side} {mid:.3g}"
                nxt.append((lab, lambda c, p=pred, k=key, m=mid, s=side:
                            p(c) and ((c.params[k] < m) == (s == "<"))))
        slices = nxt
    return slices


#: At most this many panels per row of the outcome-map grid (then the slices of a
#: subsystem wrap onto further rows): 8 slices make 2 rows of 4, not a 1 x 8 strip.
_GRID_COLS = 4


def plot_outcome_maps(cands: Sequence[Candidate], space: TuneSpace, m: int,
                      title: str = "", bbar: dict[int, tuple[float, float]] | None = None
                      ) -> Figure:
    """k1 x k2 outcome maps per subsystem and (alpha, beta, G) slice; returns the Figure.

    The panels form a grid of at most ``_GRID_COLS`` columns: each subsystem takes
    ``ceil(slices / _GRID_COLS)`` rows, the panels of a subsystem share their k1 and k2
    axes, and the figure has one legend. ``bbar`` (subsystem -> (bbar_i, c_{i,r})) adds
    the line ``c_r bbar (k1 + k2 bbar) = 1`` of the one-step reaching argument (sign
    switching).
    """
    bbar = bbar or {}
    keys = {r.key for r in space.ranges}
    subs = [i for i in range(1, m + 1) if f"k1[{i}]" in keys and f"k2[{i}]" in keys]
    n_sl = max((len(_slices(space, i)) for i in subs), default=1)
    ncol = min(_GRID_COLS, n_sl)
    per_sub = -(-n_sl // ncol)
    nrow = max(1, len(subs)) * per_sub
    width, height = 2.8 * ncol + 0.6, 2.6 * nrow + 1.2
    fig = Figure(figsize=(width, height))
    # a fixed layout in inches: constrained layout measured every tick label of every panel
    # and cost more than drawing them (issue 21)
    fig.subplots_adjust(left=0.75 / width, right=1 - 0.2 / width, top=1 - 0.75 / height,
                        bottom=1.0 / height, wspace=0.3, hspace=0.55)
    fig.suptitle(title or "k1 x k2 outcome maps (nominal run); o: (16) holds, x: fails",
                 fontsize=9, wrap=True)
    if not subs:
        ax = fig.add_subplot(1, 1, 1)
        ax.text(0.5, 0.5, "k1 and k2 were not both searched", ha="center",
                transform=ax.transAxes)
        return fig
    handles: dict[str, Any] = {}
    for s_row, i in enumerate(subs):
        first = None
        for col, (label, pred) in enumerate(_slices(space, i)):
            pos = (s_row * per_sub + col // ncol) * ncol + col % ncol + 1
            ax = fig.add_subplot(nrow, ncol, pos, sharex=first, sharey=first)
            first = first or ax
            _draw_panel(ax, cands, pred, i, bbar.get(i, (None, None)), handles)
            ax.set_title(f"subsystem {i}: {label}", fontsize=7, wrap=True)
    fig.legend(list(handles.values()), list(handles), loc="lower center",
               bbox_to_anchor=(0.5, 0.02 / height), ncol=min(4, max(1, len(handles))),
               fontsize=7, frameon=False)
    return fig


def _draw_panel(ax, cands: Sequence[Candidate], pred: Callable[[Candidate], bool], i: int,
                line: tuple[float | None, float | None], handles: dict[str, Any]) -> None:
    """One k1 x k2 panel of subsystem ``i``: the candidates ``pred`` keeps, by outcome."""
    for o in _DRAWN:
        for holds, marker in ((True, "o"), (False, "x")):
            pts = [c for c in cands if pred(c) and c.nominal["outcome"] == o
                   and _g16(c) == holds]
            if pts:
                h = ax.scatter([c.params[f"k1[{i}]"] for c in pts],
                               [c.params[f"k2[{i}]"] for c in pts], s=14,
                               marker=marker, color=_COLORS[o])
                handles.setdefault(f"{o}, (16) {'holds' if holds else 'fails'}", h)
    b, c_r = line
    if b and c_r and c_r > 0:
        k1s = np.linspace(0.0, 1.0 / (c_r * b), 20)
        (h,) = ax.plot(k1s, (1.0 / (c_r * b) - k1s) / b, "k--", lw=0.7)
        handles.setdefault("c_r bbar (k1 + k2 bbar) = 1", h)
    ax.set_xlabel(f"k1[{i}]", fontsize=7)
    ax.set_ylabel(f"k2[{i}]", fontsize=7)
    ax.tick_params(labelsize=6)
    ax.grid(True, alpha=0.3)
