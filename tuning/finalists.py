"""The finalists of a tune: ``fsmc verify`` only where it can change the choice.

Ranking needs the closed loop only (:mod:`tuning.objective`), which the
compiled campaign batch gives for every candidate. The expensive symbolic
checks -- Assumptions 1-2 (interval branch-and-bound with IPOPT as the
falsifier), Lemma 2 (an SDP), Lemma 1's estimate, and a closed-loop
certificate where :func:`verification.verify` has one (a check named
:data:`CERTIFICATE`) -- run in :func:`verification.verify` for the finalists
(and for counterexample suspects and ``best.toml``), each design verified once
per tune (:class:`VerifyCache`, keyed by :meth:`fsmc_sym.Design.hash`).

The finalists are the best candidates with the best's campaign outcome (levels
1-2 of :func:`tuning.objective.rank_key`), at most ``[tune].finalists`` of them
(default :data:`FINALISTS`), verified in rank order until one is certified: a
certified finalist ranks above every candidate with its campaign outcome that
comes after it (level 3 decides before levels 4-8), so verifying the later ones
could not change the choice of the best, the status or the exit code. With
:data:`CERTIFICATE` absent from every verification (or never passing) every
finalist is verified, as before.

A finalist's verification replaces its recorded hypotheses (now every check
of Theorem 1 is known) and sets level 3 of its rank (certified or not), so
among equal campaign outcomes a certified finalist ranks first.

Execution: :meth:`VerifyCache.start` verifies the designs a tune will ask for
in up to two worker processes *forked* from the tune (nothing is imported
again, no design is pickled; each result comes back as a
:class:`verification.VerificationResult`), in the order given; the tune then
takes the results in its own order, so what it records does not depend on
how many processes ran. Work still running when the tune has what it needs
(a later finalist after a certified one) is stopped. Without ``fork`` (or
with one CPU) everything runs in-process, with the same results.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

from fsmc_sym.design.tune_spec import DEFAULT_FINALISTS

from .hypotheses import summarize
from .objective import OUTCOME_LEVELS, rank_key
from .params import candidate_design
from .search import Candidate, TuneRun

__all__ = ["FINALISTS", "CERTIFICATE", "VerifyCache", "certificate_status", "judge",
           "judge_finalists", "finalist_pool", "default_jobs"]

#: Candidates verified after the search at most, by default (``[tune].finalists``).
FINALISTS = DEFAULT_FINALISTS
#: Name of the closed-loop certificate check of ``verify()``, when it has one.
CERTIFICATE = "closed_loop_certificate"
#: Worker processes of :meth:`VerifyCache.start` at most (the machine has 2 cores).
MAX_JOBS = 2


def default_jobs() -> int:
    """Worker processes for the verifications: the CPUs this process may use, at most
    :data:`MAX_JOBS`; 1 (in-process) where ``fork`` is not available."""
    if "fork" not in multiprocessing.get_all_start_methods():
        return 1
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cpus = os.cpu_count() or 1
    return max(1, min(MAX_JOBS, cpus))


#: What the forked workers run: set just before the fork, read by :func:`_run_job`.
_JOB: Callable[[Any], Any] | None = None
_ITEMS: list[Any] = []


def _child_signals() -> None:
    """A worker ignores Ctrl-C (the tune stops it) and dies on SIGTERM (no handler)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _run_job(i: int) -> Any:
    return _JOB(_ITEMS[i])


class VerifyCache:
    """``verification.verify`` results by design hash: each design is verified once.

    The key is the hash of the design renamed to ``""`` (no check depends on
    the name); a design met again under another name (``best.toml``, a
    counterexample file) gets the stored checks under its own name and hash.
    ``len()`` counts the designs whose verification the tune used (not the
    work of :meth:`start` that it stopped or never asked for).

    Parameters
    ----------
    jobs : int, optional
        Worker processes of :meth:`start` (default :func:`default_jobs`; 1: none).
    """

    def __init__(self, jobs: int | None = None) -> None:
        self._results: dict[str, Any] = {}
        self._pending: dict[str, Any] = {}
        self._pools: list[Any] = []
        self.jobs = default_jobs() if jobs is None else max(1, int(jobs))
        self.used: set[str] = set()

    @staticmethod
    def key(design) -> str:
        """The cache key of a design: its hash under the empty name."""
        return replace(design, name="").hash()

    def compute(self, design):
        """One verification (:func:`verification.verify`, without the gain-synthesis
        hints, which cannot change the choice): what the cache stores."""
        from verification import verify

        return verify(design, hints=False)

    def start(self, designs: Sequence[Any]) -> None:
        """Begin verifying ``designs`` (in this order) in forked worker processes.

        The designs not yet known get a pool of up to :attr:`jobs` workers (forked
        now: they inherit the designs, nothing is pickled but the results); does
        nothing with one job. :meth:`verify` waits for a started design's result;
        :meth:`close` stops what is left.
        """
        global _JOB, _ITEMS
        todo: dict[str, Any] = {}
        for d in designs:
            h = self.key(d)
            if h not in self._results and h not in self._pending:
                todo.setdefault(h, d)
        if self.jobs < 2 or not todo:
            return
        _JOB, _ITEMS = self.compute, list(todo.values())
        try:  # the workers are forked here and inherit _JOB and _ITEMS
            pool = multiprocessing.get_context("fork").Pool(
                min(self.jobs, len(todo)), initializer=_child_signals)
        except OSError:     # no process to be had (limits): verify in-process when asked
            return
        finally:
            _JOB, _ITEMS = None, []
        self._pools.append(pool)
        for i, h in enumerate(todo):
            self._pending[h] = pool.apply_async(_run_job, (i,))

    def verify(self, design):
        """The verification of ``design`` (computed on first use, or taken from a worker)."""
        h = self.key(design)
        if h not in self._results:
            pending = self._pending.pop(h, None)
            self._results[h] = pending.get() if pending is not None else self.compute(design)
        self.used.add(h)
        res = self._results[h]
        if res.design_name != design.name:
            res = replace(res, design_name=design.name, input_hash=design.hash())
        return res

    def close(self) -> None:
        """Stop the worker processes (work not asked for is dropped)."""
        while self._pools:
            pool = self._pools.pop()
            pool.terminate()
            pool.join()
        self._pending.clear()

    def __enter__(self) -> VerifyCache:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __len__(self) -> int:
        return len(self.used)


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


def finalist_pool(run: TuneRun, count: int = FINALISTS) -> list[Candidate]:
    """The candidates that may be verified as finalists: up to ``count`` best of ``run``
    (by the campaign rank) with the same campaign outcome as the best (levels 1-2 of
    :func:`tuning.objective.rank_key`), the only ones a certificate can reorder; best
    first."""
    ranked = run.ranked()
    if not ranked:
        return []
    top = rank_key(ranked[0].score)[:OUTCOME_LEVELS]
    return [c for c in ranked if rank_key(c.score)[:OUTCOME_LEVELS] == top][:count]


def judge_finalists(design, run: TuneRun, cache: VerifyCache, count: int = FINALISTS
                    ) -> list[Candidate]:
    """Verify the finalists (:func:`finalist_pool`) in rank order, up to and including the
    first certified one (module docstring: no later one can outrank it).

    Returns
    -------
    list of Candidate
        The finalists verified, best first by the campaign rank before verification.
    """
    finals: list[Candidate] = []
    pool = finalist_pool(run, count)
    for j, c in enumerate(pool):
        # the next finalists start (in parallel) only once one was not certified: while
        # the best is checked no core is spent on a finalist that may not be needed
        cache.start([candidate_design(design, x) for x in pool[j:j + (1 if j == 0 else
                                                                       cache.jobs)]])
        judge(design, c, cache, "finalist")
        finals.append(c)
        if c.verified["certificate"] is True:
            break
    return finals
