"""Outcome criteria of a closed-loop run, shared by ``fsmc verify`` and campaigns.

One place for the numbers that decide what a simulated run *is*
(equations.md gives no criterion; these are the toolkit's, documented in
``verification.closed_loop``):

* **diverged** -- the run stopped at a non-finite or exploding state or record
  (:mod:`fsmc_sym.model.loop`, ``simulation.divergence_threshold``);
* **converged** -- it did not diverge and over the last ``tail_steps(N)``
  steps (10 %, at least one) ``max |e| < tol`` and ``max |S| < tol``
  (``verification.convergence_tol``);
* **bounded** -- neither.

The chattering index of a control signal is computed over the last
``N // 2`` steps: the sign-change rate ``rho`` of its increments and the mean
increment ``a = mean |du|``; the control *chatters* when ``rho > RATE_LIMIT``
and ``a > tol``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = [
    "OUTCOMES",
    "RATE_LIMIT",
    "TAIL_FRACTION",
    "tail_steps",
    "chattering_window",
    "chattering_metrics",
    "chatters",
    "classify",
]

#: Outcome labels, in the order of their integer codes (0, 1, 2).
OUTCOMES = ("converged", "bounded", "diverged")
#: Fraction of the run whose |e| and |S| decide convergence.
TAIL_FRACTION = 0.1
#: Sign-change rate of du above which the increments of u "alternate".
RATE_LIMIT = 0.5


def tail_steps(n_steps: int) -> int:
    """Number of final steps that decide convergence: ``max(1, ceil(0.1 N))``."""
    return max(1, math.ceil(TAIL_FRACTION * int(n_steps)))


def chattering_window(n_steps: int) -> int:
    """Number of final steps of the chattering index: ``N // 2``."""
    return int(n_steps) // 2


def chattering_metrics(u: np.ndarray) -> dict[str, Any]:
    """Chattering index of one control signal (use the last half of a run).

    Parameters
    ----------
    u : numpy.ndarray (N,)
        Control samples.

    Returns
    -------
    dict
        ``steps`` (N), ``sign_changes`` (count of j with du_j du_{j+1} < 0),
        ``sign_change_rate`` (count / (N - 2), in [0, 1]), ``total_variation``
        (sum |du|) and ``mean_abs_increment`` (TV / (N - 1)).
    """
    u = np.asarray(u, dtype=float).ravel()
    du = np.diff(u)
    prod = du[:-1] * du[1:]
    changes = int(np.count_nonzero(prod < 0))
    pairs = max(du.size - 1, 0)
    tv = float(np.sum(np.abs(du)))
    return {"steps": int(u.size), "sign_changes": changes,
            "sign_change_rate": changes / pairs if pairs else 0.0,
            "total_variation": tv,
            "mean_abs_increment": tv / du.size if du.size else 0.0}


def chatters(rate: float, mean_abs_increment: float, tol: float) -> bool:
    """The chattering criterion: ``rate > RATE_LIMIT and mean |du| > tol``."""
    return rate > RATE_LIMIT and mean_abs_increment > tol


def classify(diverged: bool, tail_max: float, tol: float) -> str:
    """``"diverged"``, ``"converged"`` (``tail_max < tol``) or ``"bounded"``.

    ``tail_max`` is max(|e|, |S|) over the last :func:`tail_steps` steps.
    """
    if diverged:
        return "diverged"
    return "converged" if tol - tail_max > 0 else "bounded"
