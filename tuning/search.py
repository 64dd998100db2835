"""The search of ``fsmc tune``: seeded differential evolution over a :class:`TuneSpace`.

Why differential evolution (``scipy.optimize.differential_evolution``): the
objective (:mod:`tuning.objective`) is a step function of the parameters
(counts of converged runs, pass/fail of hypotheses) with large flat regions,
so gradient and trust-region methods have nothing to follow; DE is
derivative-free, global, handles box bounds natively, evaluates a whole
population per generation (one batch of campaign runs per generation:
``vectorized=True``), and is deterministic for a given seed. It ships with
scipy, already a dependency (Optuna would add a dependency and a database for
the same job).

Budget: a Latin hypercube initial population of ``P = min(max(5, budget // 5),
15 D)`` candidates (D dimensions), then ``budget // P - 1`` generations of P
trial candidates: ``P * (budget // P) <= budget`` evaluations. A budget below
10 evaluates a Latin hypercube sample of that size only. Every candidate's parameters are
rounded to 6 significant digits before it is evaluated, so the design written
to a file is exactly the design evaluated.

Each candidate is ranked (:func:`evaluate_batch`, :mod:`tuning.objective`) by a
campaign from ``space.samples`` initial states (run 0 is the design's x0; the
others uniform in the box ``x0 +- x0_spread`` or ``[x0_lower, x0_upper]``, the
same states for every candidate, drawn from the seed) on the compiled C batch
of the campaign engine: one build per switching function, with the tuned
parameters as run-time inputs of the step graph (:mod:`fsmc_sym.model.parametric`,
:mod:`fsmc_sym.codegen._cbatch`), so no candidate builds or compiles anything.
The cheap exact hypotheses ((16), reaching, once per tune the polynomials and
the structure) are recorded beside; the expensive ones wait for the finalists
(:mod:`tuning.finalists`). The design searched is the tune's (its horizon and
tolerance, :func:`tuning.command.tune_design`). Results are appended to
``DIR/candidates.jsonl`` after every batch, through the folder's descriptor with
``O_NOFOLLOW`` (:class:`_CandidatesFile`: a link planted there mid-run is refused);
``resume`` reuses them (DE proposes
the same candidates again for the same seed and the same answers).
"""

from __future__ import annotations

import errno
import json
import math
import os
import stat
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fsmc_sym.base.errors import DesignError

from . import _execution
from .hypotheses import candidate_checks, static_checks, summarize
from .objective import OUTCOMES, rank_key, score
from .params import apply_params, with_switching
from .space import TuneSpace

__all__ = ["Candidate", "TuneRun", "initial_states", "decode", "evaluate_batch", "search",
           "population_size"]

CANDIDATES_FILE = "candidates.jsonl"
#: How candidates are evaluated (recorded in tune.json).
EVALUATOR = ("fsmc_sym.campaign.runner.evaluate_runs (compiled C batch, tuned parameters as "
             "run-time inputs) over a ladder of horizons for every candidate, four outcome "
             "classes (converged, small, large, diverged); fsmc verify (CasADi VM, interval "
             "proofs, IPOPT, SDP) for the finalists only")


@dataclass
class Candidate:
    """One evaluated candidate (a JSON line of ``candidates.jsonl``)."""

    index: int
    key: str
    switching: str
    params: dict[str, float]
    hypotheses: dict[str, Any]
    nominal: dict[str, Any]
    outcomes: list[str]
    score: dict[str, Any]
    objective: float
    #: ``fsmc verify`` of the candidate (finalists and counterexample suspects), else None.
    verified: dict[str, Any] | None = None

    @property
    def counts(self) -> dict[str, int]:
        """Runs per outcome class (:data:`tuning.objective.OUTCOMES`, best first)."""
        return {k: self.outcomes.count(k) for k in OUTCOMES}

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serializable dict."""
        return dict(vars(self))


@dataclass
class TuneRun:
    """State of a search: every evaluated candidate, in evaluation order."""

    candidates: list[Candidate] = field(default_factory=list)
    by_key: dict[str, Candidate] = field(default_factory=dict)
    evaluator: str = ""
    static: list[Any] = field(default_factory=list)

    def best(self, pred: Callable[[Candidate], bool] | None = None) -> Candidate | None:
        """The best by :func:`tuning.objective.rank_key` (first evaluated on ties) among
        ``pred``."""
        ranked = self.ranked(pred)
        return ranked[0] if ranked else None

    def ranked(self, pred: Callable[[Candidate], bool] | None = None) -> list[Candidate]:
        """Candidates (among ``pred``) best first, by :func:`tuning.objective.rank_key`."""
        pool = [c for c in self.candidates if pred is None or pred(c)]
        return sorted(pool, key=lambda c: (rank_key(c.score), c.index))


class _Abort(BaseException):
    """Carries an objective's exception through scipy's optimizer unchanged."""


def population_size(budget: int, dim: int) -> tuple[int, int]:
    """``(P, generations)`` for a budget (see the module docstring)."""
    if budget < 10:
        return budget, 1
    P = min(max(5, budget // 5), 15 * dim)
    return P, budget // P


def initial_states(design, space: TuneSpace, seed: int) -> np.ndarray:
    """``(samples, n)`` initial states: x0, then uniform in ``x0 +- x0_spread`` or the box.

    Raises
    ------
    DesignError
        When the box ``x0_lower`` / ``x0_upper`` does not have n entries.
    """
    x0 = np.asarray(design.simulation.x0, dtype=float)
    rng = np.random.default_rng([int(seed), 0x7E11])
    u = rng.uniform(-1.0, 1.0, size=(space.samples - 1, x0.size))
    if space.x0_lower is None or space.x0_upper is None:
        return np.vstack([x0[None, :], x0[None, :] + u * space.x0_spread])
    lo, hi = np.asarray(space.x0_lower, dtype=float), np.asarray(space.x0_upper, dtype=float)
    if lo.size != x0.size or hi.size != x0.size:
        raise DesignError(f"tune.x0_lower and tune.x0_upper must have {x0.size} entries (one "
                          f"per state), got {lo.size} and {hi.size}")
    return np.vstack([x0[None, :], 0.5 * (lo + hi) + u * 0.5 * (hi - lo)])


def _dims(space: TuneSpace) -> list[tuple[float, float]]:
    b = space.bounds()
    if len(space.switching) > 1:
        b.append((0.0, float(len(space.switching))))
    return b


def decode(space: TuneSpace, x: Sequence[float]) -> tuple[str, dict[str, float]]:
    """``(switching, params)`` of a point of the search box (values to 6 digits).

    A ``sign`` candidate has no boundary layer: its ``boundary_layer`` coordinates
    are dropped, so sign candidates differing only there are one candidate.
    """
    sw = space.switching[0]
    if len(space.switching) > 1:
        j = min(math.floor(float(x[len(space.ranges)])), len(space.switching) - 1)
        sw = space.switching[max(j, 0)]
    params = {}
    for r, v in zip(space.ranges, x, strict=False):
        if sw == "sign" and r.name == "boundary_layer":
            continue
        params[r.key] = min(max(float(f"{r.value(float(v)):.6g}"), r.lo), r.hi)
    return sw, params


def _key(switching: str, params: dict[str, float]) -> str:
    return switching + ";" + ";".join(f"{k}={v!r}" for k, v in params.items())


def evaluate_batch(design, space: TuneSpace, points: Sequence[tuple[str, dict[str, float]]],
                   x0s: np.ndarray, run: TuneRun, *, client=None) -> list[Candidate]:
    """Rank candidates by their campaign, record the cheap hypotheses; append them to ``run``.

    One ladder of campaign calls per switching function covers every
    (candidate, initial state) pair of the batch.
    """
    new: list[Candidate] = []
    todo: dict[str, list[dict[str, float]]] = {}
    seen: set[str] = set()
    for sw, params in points:
        k = _key(sw, params)
        if k not in run.by_key and k not in seen:
            seen.add(k)
            todo.setdefault(sw, []).append(params)
    S = x0s.shape[0]
    for sw, items in todo.items():
        base = with_switching(design, sw)
        runs: dict[str, np.ndarray] = {f"x0[{c}]": np.tile(x0s[:, c], len(items))
                                       for c in range(design.n)}
        for name in items[0]:
            runs[name] = np.repeat([p[name] for p in items], S)
        metrics, settle = _execution.evaluate_ladder(base, runs, client=client)
        for j, params in enumerate(items):
            sl = slice(j * S, (j + 1) * S)
            mets = {k: np.asarray(v)[sl] for k, v in metrics.items()}
            summ = summarize(list(run.static) + candidate_checks(apply_params(base, params)))
            sc = score(mets, settle[sl], design.steps, hypotheses_failed=summ["failed_count"])
            nominal = {k: (v[0].item() if hasattr(v[0], "item") else v[0])
                       for k, v in mets.items()}
            nominal["settling"] = float(settle[sl][0])
            c = Candidate(index=len(run.candidates), key=_key(sw, params), switching=sw,
                          params=dict(params), hypotheses=summ, nominal=nominal,
                          outcomes=[str(o) for o in mets["outcome"]], score=sc.to_dict(),
                          objective=sc.value)
            run.candidates.append(c)
            run.by_key[c.key] = c
            new.append(c)
    return new


class _CandidatesFile:
    """``candidates.jsonl`` in an output folder, written through its descriptor.

    Every open is relative to the folder's descriptor (an
    :class:`~fsmc_sym.base._files.OutputDir`, or a folder opened here) with
    ``O_NOFOLLOW``: a symbolic link planted there during a run is refused
    (:class:`~fsmc_sym.base.errors.PathError`), never followed; so is anything
    but a regular file (a named pipe is not waited on).
    """

    def __init__(self, folder) -> None:
        from fsmc_sym.base._files import OutputDir

        self._own = not isinstance(folder, OutputDir)
        self.path = Path(folder) if self._own else folder.path
        self.fd = (os.open(self.path, os.O_RDONLY | os.O_DIRECTORY | _CLOEXEC)
                   if self._own else folder.fd)
        if not self._own:
            folder.record(CANDIDATES_FILE)       # in the marker before it is written

    def _open(self, flags: int) -> int:
        from fsmc_sym.base._files import file_mode
        from fsmc_sym.base.errors import PathError

        shown = str(self.path / CANDIDATES_FILE)
        try:
            fd = os.open(CANDIDATES_FILE, flags | _NOFOLLOW | _CLOEXEC | _NONBLOCK,
                         file_mode(), dir_fd=self.fd)
        except FileNotFoundError:
            raise
        except OSError as exc:
            found = ("a symbolic link" if exc.errno == errno.ELOOP
                     else "an entry that cannot be opened")
            raise PathError(f"cannot open {shown!r}: expected a regular file written by fsmc "
                            f"tune, found {found} ({exc.strerror}); fsmc never writes "
                            f"through a link") from exc
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            os.close(fd)
            raise PathError(f"cannot open {shown!r}: expected a regular file written by fsmc "
                            f"tune, found something else (a folder, pipe or device)")
        return fd

    def load(self) -> dict[str, dict[str, Any]]:
        """The candidates stored before (by key); lines cut short by a kill are skipped."""
        out: dict[str, dict[str, Any]] = {}
        try:
            fd = self._open(os.O_RDONLY)
        except FileNotFoundError:
            return out
        with os.fdopen(fd, "rb") as fh:
            text = fh.read().decode("utf-8", errors="replace")
        for line in text.splitlines():
            try:
                d = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut short by an interrupted write
            if isinstance(d, dict) and "key" in d:
                out[d["key"]] = d
        return out

    def append(self, cands: Sequence[Candidate]) -> None:
        """Append one JSON line per candidate (flushed and synced: a kill keeps them)."""
        from fsmc_sym.base._io import to_json

        if not cands:
            return
        data = "".join(to_json(c.to_dict(), indent=None) + "\n" for c in cands)
        fd = self._open(os.O_WRONLY | os.O_APPEND | os.O_CREAT)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data.encode("utf-8"))
            fh.flush()
            os.fsync(fh.fileno())

    def close(self) -> None:
        """Close the folder opened here (an OutputDir's stays open)."""
        if self._own and self.fd >= 0:
            os.close(self.fd)
            self.fd = -1


_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
_CLOEXEC = getattr(os, "O_CLOEXEC", 0)
_NONBLOCK = getattr(os, "O_NONBLOCK", 0)


def _from_dict(d: dict[str, Any], index: int) -> Candidate:
    def num(v: Any) -> Any:
        return float(v) if isinstance(v, str) and v in ("inf", "-inf", "nan") else v

    d = dict(d)
    d["index"] = index
    d["nominal"] = {k: num(v) for k, v in d["nominal"].items()}
    d["score"] = {k: num(v) for k, v in d["score"].items()}
    return Candidate(**d)


def search(design, space: TuneSpace, *, budget: int, seed: int, out_dir=None,
           resume: bool = False, workers: int | None = None, scheduler: str | None = None,
           progress: bool | None = None) -> TuneRun:
    """Run the seeded differential-evolution search (module docstring).

    Parameters
    ----------
    design : fsmc_sym.Design
    space : TuneSpace
    budget : int
        Maximum number of candidate evaluations (>= 1).
    seed : int
    out_dir : Path or fsmc_sym.base._files.OutputDir, optional
        Where ``candidates.jsonl`` is appended (none: in memory only), through the
        folder's descriptor, never through a symbolic link (:class:`_CandidatesFile`).
    resume : bool
        Reuse the candidates already in ``out_dir``.
    workers, scheduler : optional
        Execution of the campaigns (the campaign engine's options).
    progress : bool, optional
        Show a tqdm bar (default: when stderr is a terminal).

    Returns
    -------
    TuneRun
    """
    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 1:
        raise DesignError(f"budget must be an integer >= 1, got {budget!r}")
    x0s = initial_states(design, space, seed)
    store = None if out_dir is None else _CandidatesFile(out_dir)
    try:
        return _search(design, space, budget, seed, store, resume, workers, scheduler,
                       progress, x0s)
    finally:
        if store is not None:
            store.close()


def _search(design, space: TuneSpace, budget: int, seed: int, store: _CandidatesFile | None,
            resume: bool, workers: int | None, scheduler: str | None, progress: bool | None,
            x0s: np.ndarray) -> TuneRun:
    """:func:`search` with its candidates file open."""
    from scipy.optimize import differential_evolution
    from scipy.stats import qmc
    from tqdm import tqdm

    run = TuneRun(evaluator=EVALUATOR, static=static_checks(design))
    previous = store.load() if (store is not None and resume) else {}
    bounds = _dims(space)
    D = len(bounds)
    P, gens = population_size(budget, D)
    lo, hi = np.array([b[0] for b in bounds]), np.array([b[1] for b in bounds])
    init = qmc.scale(qmc.LatinHypercube(d=D, seed=np.random.default_rng(seed)).random(P),
                     lo, hi)
    bar = tqdm(total=P * gens, desc="fsmc tune", unit="cand",
               disable=not (sys.stderr.isatty() if progress is None else progress))

    def energies(X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, dtype=float).reshape(D, -1)  # vectorized DE: (D, S)
        pts = [decode(space, X[:, j]) for j in range(X.shape[1])]
        fresh = []
        for sw, p in pts:
            k = _key(sw, p)
            if k in previous and k not in run.by_key:
                c = _from_dict(previous[k], len(run.candidates))
                run.candidates.append(c)
                run.by_key[k] = c
            elif k not in run.by_key:
                fresh.append((sw, p))
        new = evaluate_batch(design, space, fresh, x0s, run, client=client)
        if store is not None:
            store.append(new)
        bar.update(len(pts))
        return np.array([run.by_key[_key(sw, p)].objective for sw, p in pts])

    client = None
    failure: list[BaseException] = []

    def guarded(X: np.ndarray) -> np.ndarray:
        # scipy turns a ValueError or TypeError of the objective into a RuntimeError about
        # its map-like callable: keep the original and re-raise it after the optimizer
        try:
            return energies(X)
        except Exception as exc:
            failure.append(exc)
            raise _Abort from exc

    try:
        with _execution.open_client(workers, scheduler) as client:
            if gens == 1 or P < 5:
                energies(init.T)
            else:
                differential_evolution(
                    guarded, bounds, init=init, maxiter=gens - 1, seed=seed,
                    polish=False, tol=0.0, atol=0.0, vectorized=True, updating="deferred",
                    mutation=(0.5, 1.0), recombination=0.7)
    except _Abort:
        raise failure[0] from None
    finally:
        bar.close()
    return run
