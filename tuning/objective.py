"""The robust objective that ranks tuning candidates (minimized).

Lexicographic, in this order:

1. the number of checkable hypotheses that do not PASS (Theorem 1's
   hypotheses and the discrete-time reaching condition,
   :data:`tuning.hypotheses.TUNE_HYPOTHESES`, counted per subsystem): a
   design must meet them;
2. the fraction of the candidate's campaign runs (initial states around x0)
   that do **not** converge;
3. the fraction that diverge (bounded beats diverged);
4. the mean over runs of the integral of squared error ISE (squashed);
5. the mean chattering index (squashed);
6. the mean max |u| (squashed).

scipy's optimizers need one float, so the levels are weighted:
``f = 1e12 (H + s(V)) + 1e8 (1 - f_conv) + 1e4 (1 - f_not_div) + s(ISE) + 1e-3 s(chat) +
1e-6 s(max|u|)`` with ``s(v) = v / (1 + v)`` in [0, 1] (s(inf) = 1, a diverged
run's ISE) and V the sum of the failing checks' negative margins (a
penalty-method tie-breaker that leads the search towards the feasible set
without reordering H). Each weight exceeds the largest possible sum of the levels below it
for up to 1000 runs per candidate (one run changes level 2 by at least 1e8/1000
= 1e5 > 1e4 + 2), so the order is exact for levels 1-3; levels 4-6 are exact
unless two candidates' ISE terms differ by less than 1e-3.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

__all__ = ["Score", "score", "squash", "MAX_RUNS"]

#: Largest number of runs per candidate for which levels 1-3 are exact.
MAX_RUNS = 1000
_W_HYP, _W_CONV, _W_DIV = 1e12, 1e8, 1e4


def squash(v: float) -> float:
    """``v / (1 + v)`` for ``v >= 0``; 1 for inf or NaN."""
    if not math.isfinite(v) or v < 0:
        return 1.0
    return v / (1.0 + v)


@dataclass(frozen=True)
class Score:
    """The objective of one candidate and its levels.

    Attributes
    ----------
    value : float
        The scalar objective (lower is better).
    hypotheses_failed : int
        Level 1.
    runs, converged, bounded, diverged : int
        Campaign counts.
    ise, chattering, max_u : float
        Means over runs of the squashed metrics (levels 4-6).
    """

    value: float
    hypotheses_failed: int
    runs: int
    converged: int
    bounded: int
    diverged: int
    ise: float
    chattering: float
    max_u: float

    @property
    def fraction_converged(self) -> float:
        """Converged runs / runs."""
        return self.converged / self.runs


def score(hypotheses_failed: int, metrics: Mapping[str, np.ndarray],
          violation: float = 0.0) -> Score:
    """Score one candidate from its hypothesis count and its campaign's metric arrays.

    Parameters
    ----------
    hypotheses_failed : int
        Number of hypotheses not PASS.
    violation : float
        How far the failing ones miss (sum of negative margins, >= 0): level 1
        is ``hypotheses_failed + s(violation)``, in ``[H, H + 1)``.
    metrics : mapping
        ``outcome``, ``ise``, ``chattering``, ``max_u`` arrays over the runs.

    Raises
    ------
    ValueError
        For no runs, more than :data:`MAX_RUNS` runs, or an unknown outcome.
    """
    out = np.asarray(metrics["outcome"]).astype(str)
    R = int(out.size)
    if not 1 <= R <= MAX_RUNS:
        raise ValueError(f"a candidate needs 1..{MAX_RUNS} runs, got {R}")
    bad = set(out.tolist()) - {"converged", "bounded", "diverged"}
    if bad:
        raise ValueError(f"unknown outcome {sorted(bad)[0]!r}")
    nc = int(np.count_nonzero(out == "converged"))
    nd = int(np.count_nonzero(out == "diverged"))

    def level(name: str) -> float:
        vals = np.asarray(metrics[name], dtype=float)
        vals = np.where(out == "diverged", np.inf, vals) if name != "chattering" else vals
        return float(np.mean([squash(float(v)) for v in vals]))

    ise, chat, mu = level("ise"), level("chattering"), level("max_u")
    value = (_W_HYP * (int(hypotheses_failed) + squash(float(violation)))
             + _W_CONV * (1 - nc / R) + _W_DIV * (nd / R)
             + ise + 1e-3 * chat + 1e-6 * mu)
    return Score(value, int(hypotheses_failed), R, nc, R - nc - nd, nd, ise, chat, mu)
