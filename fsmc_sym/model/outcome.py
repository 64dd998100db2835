"""Outcome classes of a closed-loop run, shared by ``fsmc verify``, campaigns and tunes.

One place for the numbers that decide what a simulated run *is*
(equations.md gives no criterion; these are the toolkit's, documented in
``verification.closed_loop``). With ``tail_max`` = max(|e|, |S|) over the last
``tail_steps(N)`` steps (10 %, at least one), the classes (:data:`OUTCOMES`) are

* **converged** -- the run did not diverge and ``tail_max < tol``
  (``verification.convergence_tol``, default 0.01);
* **small** -- not converged, but ``tail_max < small_tol``
  (``verification.small_tol``, default :data:`SMALL_TOL` = 1.0): finite and near the
  reference at the end, not within tol;
* **large** -- not diverged, but ``tail_max >= small_tol``: finite (below
  ``simulation.divergence_threshold``), far from the reference at the end;
* **diverged** -- the run stopped at a non-finite or exploding state or record
  (:mod:`fsmc_sym.model.loop`, ``simulation.divergence_threshold``).

Issue 20 item 5: these replace the old label "bounded" (= small or large), which
covered runs ending with |e| = 5.8e7. Readers of old files: a campaign's
``summary.json`` still holds ``counts["bounded"]`` = small + large
(:func:`with_bounded`), and the compiled batch still returns the codes 0 converged /
1 not converged / 2 diverged (:data:`BATCH_CODES`) with ``tail_max`` beside, from which
:func:`classes_of_codes` derives small / large.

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
    "BATCH_CODES",
    "SMALL_TOL",
    "classes_of_codes",
    "with_bounded",
    "RATE_LIMIT",
    "TAIL_FRACTION",
    "tail_steps",
    "chattering_window",
    "chattering_metrics",
    "chatters",
    "classify",
]

#: Outcome classes, best first.
OUTCOMES = ("converged", "small", "large", "diverged")
#: What the integer codes 0, 1, 2 of the compiled batch mean (1: small or large).
BATCH_CODES = ("converged", "not converged", "diverged")
#: Default of ``verification.small_tol``: the bound of tail max(|e|, |S|) of a "small" run.
SMALL_TOL = 1.0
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


def classify(diverged: bool, tail_max: float, tol: float, small_tol: float = SMALL_TOL
             ) -> str:
    """The outcome class of one run: ``"diverged"``, ``"converged"`` (``tail_max < tol``),
    ``"small"`` (``tail_max < small_tol``) or ``"large"`` (module docstring).

    ``tail_max`` is max(|e|, |S|) over the last :func:`tail_steps` steps; a NaN
    ``tail_max`` of a run that did not diverge is "large" (never converged or small).
    """
    if diverged:
        return "diverged"
    if tol - tail_max > 0:
        return "converged"
    return "small" if small_tol - tail_max > 0 else "large"


def classes_of_codes(codes: np.ndarray, tail_max: np.ndarray, small_tol: float = SMALL_TOL
                     ) -> np.ndarray:
    """Outcome classes (str array) from the compiled batch's codes (:data:`BATCH_CODES`)
    and tail max(|e|, |S|): code 1 splits into small / large at ``small_tol``.

    Raises
    ------
    ValueError
        For a code other than 0, 1, 2.
    """
    c = np.asarray(codes)
    bad = ~np.isin(c, (0, 1, 2))
    if bad.any():
        raise ValueError(f"outcome codes must be 0, 1 or 2, got {c[bad].tolist()[0]!r}")
    tm = np.asarray(tail_max, dtype=float)
    out = np.where(c == 0, "converged", np.where(c == 2, "diverged", "large")).astype(object)
    out[(c == 1) & (small_tol - tm > 0)] = "small"
    return out.astype(str)


def with_bounded(counts: dict[str, int]) -> dict[str, int]:
    """Counts by class plus ``"bounded"`` = small + large, the old label, for old readers."""
    return {**counts, "bounded": int(counts.get("small", 0)) + int(counts.get("large", 0))}
