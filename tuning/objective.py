"""The ranking of tuning candidates: the closed loop first (issue 17).

A candidate is judged by its campaign (the closed loop (15) + (17) on the
plant (1) from ``samples`` initial states, over the tune's horizon), in this
lexicographic order (lower is better; :func:`rank_key`):

1. the fraction of its campaign runs that do **not** converge;
2. the outcome of the runs that do not converge, over the four classes of
   :mod:`fsmc_sym.model.outcome` (the classes of ``fsmc campaign``, best first:
   converged, small, large, diverged): first the fraction that diverge, then the
   fraction that end large (``tail max(|e|, |S|) >= verification.small_tol``), so
   small beats large beats diverged; then one minus the mean survival
   (``diverged_step / steps`` for a diverged run, 1 for the others: among diverging
   designs the one that stays finite longer ranks first, and the search is not left
   on a flat landscape when every candidate diverges);
3. not certified: 0 when its verification holds a check named
   ``closed_loop_certificate`` and every instance passes, else 1 (only the
   finalists are verified, so this orders finalists among equal outcomes);
4. the mean over runs of the integral of squared error ISE (squashed,
   ``s(v) = v / (1 + v)``, s(inf) = 1 for a diverged run);
5. the mean settling horizon over the horizon (1 for a run that does not
   converge): the shortest horizon of the ladder of
   :func:`tuning._execution.ladder` at which the run is classified converged;
6. the mean chattering index (squashed);
7. the mean max |u| (squashed);
8. the number of checked hypotheses that do not PASS ((16) and the
   discrete-time reaching condition per subsystem, and for finalists the rest
   of Theorem 1's): a tie-breaker only, reported in the claim audit.

The paper's hypotheses do not decide the rank: a design that converges
beats one that meets every hypothesis and diverges.

scipy's differential evolution needs one float; :attr:`Score.value` is
``1e14 (1 - f_conv) + 1e10 f_div + 1e6 f_large + 1e2 (1 - survival) + s(ISE)
+ 1e-3 settle + 1e-6 s(chat) + 1e-9 s(max|u|)``. For up to :data:`MAX_RUNS` runs
per candidate one run changes level 1 by at least 1e11 > 1e10 + 1e6 + 1e2 + 2, the
fraction diverged by at least 1e7 > 1e6 + 1e2 + 2 and the fraction large by at
least 1e3 > 1e2 + 2, so levels 1-2 are exact in the scalar too (the lowest terms
are below its rounding when level 1 is not 0); the final choice uses
:func:`rank_key`, exact on every level.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["Score", "score", "squash", "rank_key", "MAX_RUNS", "OUTCOME_LEVELS", "OUTCOMES"]

#: Largest number of runs per candidate for which levels 1-2 of the scalar are exact.
MAX_RUNS = 1000
_W_CONV, _W_DIV, _W_LARGE, _W_SURV = 1e14, 1e10, 1e6, 1e2
#: The outcome classes of a run, best first (those of :mod:`fsmc_sym.model.outcome`).
OUTCOMES = ("converged", "small", "large", "diverged")
#: How many leading entries of :func:`rank_key` are the campaign outcome (levels 1-2):
#: candidates equal on them are the ones a certificate (level 3) can reorder.
OUTCOME_LEVELS = 4


def squash(v: float) -> float:
    """``v / (1 + v)`` for ``v >= 0``; 1 for inf or NaN."""
    if not math.isfinite(v) or v < 0:
        return 1.0
    return v / (1.0 + v)


@dataclass(frozen=True)
class Score:
    """The rank of one candidate and its levels.

    Attributes
    ----------
    value : float
        The scalar objective of the search (lower is better).
    runs, converged, small, large, diverged : int
        Campaign counts per outcome class (:data:`OUTCOMES`).
    survival : float
        Mean over runs of ``diverged_step / steps`` (diverged) or 1 (level 2).
    ise, settling, chattering, max_u : float
        Means over runs of the squashed ISE, settling fraction, chattering
        and max |u| (levels 4-7).
    hypotheses_failed : int
        Level 8 (tie-breaker).
    certified : bool
        Level 3: the verification holds a passing ``closed_loop_certificate``.
    """

    value: float
    runs: int
    converged: int
    small: int
    large: int
    diverged: int
    survival: float
    ise: float
    settling: float
    chattering: float
    max_u: float
    hypotheses_failed: int = 0
    certified: bool = False

    @property
    def fraction_converged(self) -> float:
        """Converged runs / runs."""
        return self.converged / self.runs

    def to_dict(self) -> dict[str, float | int | bool]:
        """The levels as a JSON-serializable dict (what ``candidates.jsonl`` stores)."""
        d = asdict(self)
        d.pop("value")
        return d


def rank_key(s: Mapping[str, float | int | bool]) -> tuple[float, ...]:
    """The exact lexicographic rank of a candidate from its :meth:`Score.to_dict` levels."""
    R = int(s["runs"])
    return ((R - int(s["converged"])) / R, int(s["diverged"]) / R, int(s["large"]) / R,
            1.0 - float(s.get("survival", 1.0)), 0.0 if s.get("certified") else 1.0,
            float(s["ise"]), float(s["settling"]), float(s["chattering"]), float(s["max_u"]),
            float(s.get("hypotheses_failed", 0)))


def score(metrics: Mapping[str, np.ndarray], settle: np.ndarray, steps: int, *,
          hypotheses_failed: int = 0, certified: bool = False) -> Score:
    """Score one candidate from its campaign's metric arrays.

    Parameters
    ----------
    metrics : mapping
        ``outcome``, ``ise``, ``chattering``, ``max_u`` arrays over the runs, and
        ``diverged_step`` (needed when a run diverged).
    settle : numpy.ndarray
        Settling horizon per run (inf when the run does not converge).
    steps : int
        The horizon (settling is normalized by it).
    hypotheses_failed : int
        Checked hypotheses not PASS (the tie-breaker).
    certified : bool
        A passing ``closed_loop_certificate`` in the candidate's verification.

    Raises
    ------
    ValueError
        For no runs, more than :data:`MAX_RUNS` runs, or an unknown outcome.
    """
    out = np.asarray(metrics["outcome"]).astype(str)
    R = int(out.size)
    if not 1 <= R <= MAX_RUNS:
        raise ValueError(f"a candidate needs 1..{MAX_RUNS} runs, got {R}")
    bad = set(out.tolist()) - set(OUTCOMES)
    if bad:
        raise ValueError(f"unknown outcome {sorted(bad)[0]!r}")
    nc = int(np.count_nonzero(out == "converged"))
    nd = int(np.count_nonzero(out == "diverged"))
    nl = int(np.count_nonzero(out == "large"))

    def level(name: str) -> float:
        vals = np.asarray(metrics[name], dtype=float)
        vals = np.where(out == "diverged", np.inf, vals) if name != "chattering" else vals
        return float(np.mean([squash(float(v)) for v in vals]))

    ise, chat, mu = level("ise"), level("chattering"), level("max_u")
    div = out == "diverged"
    surv = np.ones(R)
    if div.any():
        ds = np.asarray(metrics["diverged_step"], dtype=float)
        surv[div] = np.clip(ds[div] / float(steps), 0.0, 1.0)
    survival = float(np.mean(surv))
    st = np.asarray(settle, dtype=float)
    settling = float(np.mean(np.where(np.isfinite(st) & (out == "converged"),
                                      np.minimum(st / float(steps), 1.0), 1.0)))
    value = (_W_CONV * (1 - nc / R) + _W_DIV * (nd / R) + _W_LARGE * (nl / R)
             + _W_SURV * (1.0 - survival) + ise + 1e-3 * settling + 1e-6 * chat + 1e-9 * mu)
    return Score(value, R, nc, R - nc - nd - nl, nl, nd, survival, ise, settling, chat, mu,
                 int(hypotheses_failed), bool(certified))
