"""The finalists of a tune: ``fsmc verify`` only where it can change the choice.

Ranking needs the closed loop only (:mod:`tuning.objective`), which the
compiled campaign batch gives for every candidate. The expensive symbolic
checks -- Assumptions 1-2 (interval branch-and-bound with IPOPT as the
falsifier), Lemma 2 (an SDP), Lemma 1's estimate, and a closed-loop
certificate where :func:`verification.verify` has one (a check named
:data:`CERTIFICATE`) -- run in :func:`verification.verify` for the
:data:`FINALISTS` best candidates with the best's campaign outcome only (and
for counterexample suspects and ``best.toml``), each design verified once per
tune (:class:`VerifyCache`, keyed by :meth:`fsmc_sym.Design.hash`).

A finalist's verification replaces its recorded hypotheses (now every check
of Theorem 1 is known) and sets level 3 of its rank (certified or not), so
among equal campaign outcomes a certified finalist ranks first.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from fsmc_sym.design.tune_spec import DEFAULT_FINALISTS

from .hypotheses import summarize
from .objective import rank_key
from .params import candidate_design
from .search import Candidate, TuneRun

__all__ = ["FINALISTS", "CERTIFICATE", "VerifyCache", "certificate_status", "judge",
           "judge_finalists"]

#: Candidates verified after the search by default (``[tune].finalists``).
FINALISTS = DEFAULT_FINALISTS
#: Name of the closed-loop certificate check of ``verify()``, when it has one.
CERTIFICATE = "closed_loop_certificate"


class VerifyCache:
    """``verification.verify`` results by design hash: each design is verified once.

    The key is the hash of the design renamed to ``""`` (no check depends on
    the name); a design met again under another name (``best.toml``, a
    counterexample file) gets the stored checks under its own name and hash.
    """

    def __init__(self) -> None:
        self._results: dict[str, Any] = {}

    def verify(self, design):
        """The verification of ``design`` (computed on first use)."""
        from verification import verify

        h = replace(design, name="").hash()
        if h not in self._results:
            self._results[h] = verify(design)
        res = self._results[h]
        if res.design_name != design.name:
            res = replace(res, design_name=design.name, input_hash=design.hash())
        return res

    def __len__(self) -> int:
        return len(self._results)


def certificate_status(res) -> bool | None:
    """True / False when ``res`` holds :data:`CERTIFICATE` checks (all pass / not), else None."""
    checks = res.by_name(CERTIFICATE)
    if not checks:
        return None
    return all(c.passed for c in checks)


def judge(design, cand: Candidate, cache: VerifyCache, role: str):
    """Verify one candidate of ``design`` (the tune's design); record the result in it.

    Returns
    -------
    verification.VerificationResult
    """
    res = cache.verify(candidate_design(design, cand))
    summ = summarize(res.checks)
    cert = certificate_status(res)
    cl = res.by_name("closed_loop_simulation")
    cand.hypotheses = {**summ, "source": f"fsmc verify ({role})"}
    cand.score = {**cand.score, "certified": bool(cert),
                  "hypotheses_failed": summ["failed_count"]}
    cand.verified = {"role": role, "design_hash": res.input_hash, "counts": res.counts(),
                     "certificate": cert,
        "closed_loop": cl[0].message if cl else None,
        "closed_loop_passed": bool(cl) and all(c.passed for c in cl),
        "diverged": bool(cl) and bool(cl[0].evidence.get("diverged"))}
    return res


def judge_finalists(design, run: TuneRun, cache: VerifyCache, count: int = FINALISTS
                    ) -> list[Candidate]:
    """Verify the finalists: up to ``count`` best candidates of ``run`` (by the campaign
    rank) with the same campaign outcome as the best (levels 1-2 of
    :func:`tuning.objective.rank_key`), the only ones a certificate can reorder.

    Returns
    -------
    list of Candidate
        The finalists, best first by the campaign rank before verification.
    """
    ranked = run.ranked()
    if not ranked:
        return []
    top = rank_key(ranked[0].score)[:2]
    finals = [c for c in ranked if rank_key(c.score)[:2] == top][:count]
    for c in finals:
        judge(design, c, cache, "finalist")
    return finals
