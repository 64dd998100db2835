"""``fsmc tune DESIGN --out DIR``: search, rank by the closed loop, audit Theorem 1.

The tune's design is the given one with the space's plant options, horizon
(``[tune].steps``, default 4x the design's) and tolerance (``[tune].tol``)
applied (:func:`tune_design`); every candidate is ranked by its campaign over
that horizon (:mod:`tuning.objective`), the ``[tune].finalists`` (default 5)
best are verified (:mod:`tuning.finalists`) and the best of all by the rank
is written. Writes into DIR:

* ``candidates.jsonl`` -- every evaluated candidate (appended per batch; what
  ``--resume`` reuses);
* ``best.toml`` -- a complete design file of the best candidate, with the
  tune's horizon and tolerance (so ``fsmc verify best.toml`` judges the run
  the tune judged), and ``best.verification.json``: ``fsmc verify`` of it;
* ``claim_audit.json`` and ``claim_audit.png`` / ``.svg`` -- the tables and
  outcome maps of :mod:`tuning.audit`;
* ``counterexamples/cex_<k>.toml`` with ``cex_<k>.verification.json`` -- up to
  :data:`MAX_COUNTEREXAMPLES` candidates meeting every checkable hypothesis of
  Theorem 1 that diverge, each kept only when ``fsmc verify`` confirms it;
* ``tune.json`` -- what was searched, how, the status and the timings.

Exit code: 0 when the best candidate converges in every one of its campaign
runs (status ``"tuned"``) and, with ``require_certificate``
(``--require-certificate``), its ``fsmc verify`` holds a passing
``closed_loop_certificate``; 1 otherwise, with the reason in the status text;
2 for bad input.
"""

from __future__ import annotations

import time
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from fsmc_sym.base import limits
from fsmc_sym.base._escape import mathtext
from fsmc_sym.base._files import OutputDir
from fsmc_sym.base._io import to_json
from fsmc_sym.base.errors import DesignError

from .audit import claim_audit, counterexample_suspects, plot_outcome_maps
from .finalists import VerifyCache, finalist_pool, judge, judge_finalists
from .hypotheses import THEOREM1_HYPOTHESES
from .objective import OUTCOMES
from .params import candidate_design
from .search import CANDIDATES_FILE, EVALUATOR, Candidate, TuneRun, search
from .space import TuneSpace, default_space, load_space, space_from_table
from .writer import design_to_toml

__all__ = ["TuneResult", "resolve_space", "run_tune", "candidate_design", "tune_design",
           "MAX_COUNTEREXAMPLES", "DEFAULT_BUDGET"]

#: Counterexamples written (the suspects meeting (16) with the largest margin).
MAX_COUNTEREXAMPLES = 3
#: Budget when neither ``--budget`` nor ``[tune].budget`` is given.
DEFAULT_BUDGET = 200


@dataclass
class TuneResult:
    """What ``fsmc tune`` found.

    Attributes
    ----------
    status : str
        ``"tuned"`` (the best candidate converges in every campaign run),
        ``"uncertified"`` (it does, but ``require_certificate`` and it is not
        certified), ``"partly_converged"`` (some run of some candidate converges, no
        candidate in all) or ``"none_converged"``.
    best : Candidate or None
        The best candidate by the rank.
    audit : dict
        :func:`tuning.audit.claim_audit` plus the counterexample files.
    summary : dict
        The content of ``tune.json``.
    exit_code : int
    """

    status: str
    best: Candidate | None
    audit: dict[str, Any]
    summary: dict[str, Any]
    exit_code: int

    def summary_text(self) -> str:
        """Human-readable lines for the terminal."""
        s = self.summary
        lines = [f"fsmc tune {s['design']}: {s['candidates']} candidates, {s['runs']} runs of "
                 f"{s['steps']} steps in {s['elapsed_s']:.1f} s (search "
                 f"{s['elapsed_search_s']:.1f} s, {s['candidates_per_s']:.1f} candidates/s; "
                 f"checks {s['elapsed_verify_s']:.1f} s, {s['verified']} designs verified; "
                 f"figures {s['elapsed_figures_s']:.1f} s)",
                 f"status: {s['status_text']}"]
        if self.best is not None:
            b = self.best
            lines.append(f"best: {b.switching}, " + ", ".join(
                f"{k} = {v:g}" for k, v in b.params.items()))
            lines.append(f"      runs {b.counts}, hypotheses checked and not met: "
                         f"{', '.join(b.hypotheses['failed']) or 'none'}")
        a = self.audit
        lines.append("claim audit (nominal run):")
        for row, cnt in a["gain16_x_outcome"].items():
            lines.append(f"  {row:12s} " + "  ".join(f"{k} {v}" for k, v in cnt.items()))
        lines.append(f"counterexamples to Theorem 1: {a['counterexample_suspects']} suspects, "
                     f"{a['counterexamples_found']} confirmed by fsmc verify, "
                     f"{len(a['counterexample_files'])} written")
        lines.append(f"wrote {s['out']}/best.toml, claim_audit.json, claim_audit.png/svg, "
                     f"tune.json")
        return "\n".join(lines)


def resolve_space(design, space_path: str | Path | None) -> TuneSpace:
    """``--space FILE`` if given, else the design file's ``[tune]`` table, else the default.

    Ranges and switching functions a table does not give come from
    :func:`tuning.space.default_space`.
    """
    dflt = default_space(design)
    defaults = {"ranges": dflt.ranges, "switching": dflt.switching}
    if space_path is not None:
        return load_space(space_path, design.m, defaults=defaults, n=design.n)
    if design.source is not None:
        from fsmc_sym.base._files import read_design_text

        try:
            raw = tomllib.loads(read_design_text(design.source))
        except tomllib.TOMLDecodeError as exc:
            raise DesignError(f"cannot re-read {design.source!r} for its [tune] table: "
                              f"{exc}") from exc
        if "tune" in raw:
            return space_from_table(raw["tune"], design.m, defaults=defaults, n=design.n)
    return dflt


def _with_plant_options(design, options: tuple[tuple[str, Any], ...]):
    """``design`` with its plant rebuilt with ``options`` replaced (``tune.plant_options``)."""
    if not options:
        return design
    from fsmc_sym.base import limits
    from fsmc_sym.blocks.plant import make_plant

    spec = design.plant_spec
    merged = dict(spec.options) | dict(options)
    try:
        plant = make_plant(name=spec.name, module=spec.module, Ts=design.Ts, options=merged)
    except ValueError as exc:
        raise DesignError(f"tune.plant_options: {exc}") from exc
    if (plant.n, plant.m, tuple(plant.r)) != (design.n, design.m, tuple(design.plant.r)):
        raise DesignError(f"tune.plant_options {dict(options)!r} change the plant's structure "
                          f"(n, m, r) from {(design.n, design.m, tuple(design.plant.r))} to "
                          f"{(plant.n, plant.m, tuple(plant.r))}")
    new = replace(design, plant_spec=replace(spec, options=tuple(sorted(merged.items()))),
                  plant=plant)
    limits.check_design(new)
    return new


def tune_design(design, space: TuneSpace):
    """The design a tune searches: plant options, horizon and tolerance of ``space`` applied."""
    d = _with_plant_options(design, space.plant_options)
    steps = space.horizon(design.steps)
    if steps != d.steps:
        d = d.with_steps(steps)
    if space.tol is not None:
        d = replace(d, verification=replace(d.verification, convergence_tol=space.tol))
    return d


#: Every entry ``fsmc tune`` writes into --out (recorded in its marker before any work).
TUNE_ENTRIES = (CANDIDATES_FILE, "best.toml", "best.verification.json", "claim_audit.json",
                "claim_audit.png", "claim_audit.svg", "counterexamples", "tune.json")


def _write_counterexamples(design, run: TuneRun, out: Path, od: OutputDir,
                           cache: VerifyCache) -> list[dict[str, Any]]:
    od.remove("counterexamples")      # only what an earlier tune recorded is deleted
    if not _paper_law(design):        # Theorem 1 is about law (15): no counterexample to it
        return []
    with od.subdir("counterexamples") as sub:     # a real folder, never a link
        return _counterexample_files(design, run, out, sub, cache)


def _paper_law(design) -> bool:
    """Every subsystem runs the paper's law (15), (17) (``law = "paper"``, the default)."""
    return all(getattr(s, "law", "paper") == "paper" for s in design.subsystems)


def _suspects_to_check(design, run: TuneRun) -> list[Candidate]:
    """The counterexample suspects ``fsmc verify`` checks: those meeting (16) with the
    largest margin, at most :data:`MAX_COUNTEREXAMPLES` (none for a variant law)."""
    if not _paper_law(design):
        return []
    sus = counterexample_suspects(run.candidates)
    sus.sort(key=lambda c: (-(c.hypotheses["margins"].get("gain_16") or 0.0), c.index))
    return sus[:MAX_COUNTEREXAMPLES]


def _counterexample_files(design, run: TuneRun, out: Path, sub: OutputDir,
                          cache: VerifyCache) -> list[dict[str, Any]]:
    files = []
    for c in _suspects_to_check(design, run):
        judge(design, c, cache, "counterexample suspect")
        confirmed = bool(c.hypotheses["theorem1"]) and c.verified["diverged"]
        entry = {"candidate": c.index, "file": None, "hypotheses_pass": {
            n: c.hypotheses["verdicts"].get(n) == "PASS" for n in THEOREM1_HYPOTHESES},
            "diverged": c.verified["diverged"], "confirmed": confirmed,
            "closed_loop": c.verified["closed_loop"]}
        if confirmed:
            k = sum(1 for f in files if f["confirmed"]) + 1
            name = f"cex_{k}.toml"
            d = candidate_design(design, c, name=f"{design.name}_counterexample_{k}")
            # through the sub-folder's descriptor: a link planted there is replaced
            sub.write_text(name, design_to_toml(d, comment=(
                f"A counterexample to Theorem 1 found by fsmc tune: it meets every checkable"
                f"\nhypothesis ({', '.join(THEOREM1_HYPOTHESES)}) and diverges.")))
            sub.write_text(f"cex_{k}.verification.json", cache.verify(d).to_json() + "\n")
            entry["file"] = str((sub.path / name).relative_to(out))
        files.append(entry)
    return files


def _check_out(out: Path, meta: dict[str, Any], resume: bool) -> None:
    tj = out / "tune.json"
    held = out / CANDIDATES_FILE
    if not (tj.exists() or held.exists()):
        return
    if not resume:
        raise DesignError(f"--out {str(out)!r} already holds a tune ({held.name}); use "
                          f"--resume to continue it or choose another folder")
    import json

    try:
        old = json.loads(tj.read_text(encoding="utf-8")).get("key", {}) if tj.exists() else {}
    except (OSError, ValueError) as exc:
        raise DesignError(f"cannot read {str(tj)!r} to resume: {exc}") from exc
    for k in ("design_hash", "space", "seed", "evaluator"):
        if k in old and old[k] != meta[k]:
            raise DesignError(f"--resume: {str(out)!r} holds a tune with another {k} "
                              f"(expected {meta[k]!r}, found {old[k]!r}); choose another "
                              f"--out")


def _settings(space: TuneSpace, budget: int | None, seed: int | None) -> tuple[int, int]:
    budget = budget if budget is not None else (space.budget or DEFAULT_BUDGET)
    seed = seed if seed is not None else (space.seed or 0)
    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 1:
        raise DesignError(f"--budget must be an integer >= 1, got {budget!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise DesignError(f"--seed must be an integer >= 0, got {seed!r}")
    return budget, seed


def run_tune(design, *, out: str | Path, budget: int | None = None, seed: int | None = None,
             space: TuneSpace | None = None, workers: int | None = None,
             scheduler: str | None = None, resume: bool = False,
             progress: bool | None = None, require_certificate: bool = False,
             force: bool = False, verify_jobs: int | None = None) -> TuneResult:
    """Tune a design and audit Theorem 1 (module docstring); write everything into ``out``.

    ``verify_jobs``: worker processes for the finalists' and suspects' ``fsmc verify``
    (default :func:`tuning.finalists.default_jobs`: up to 2, forked; 1 runs them
    in-process). Every other argument is that of ``fsmc tune``.

    Raises
    ------
    DesignError
        Bad budget, seed, space or output folder.
    """
    t0 = time.perf_counter()
    _CPU0[0] = _cpu_s()
    space = space or resolve_space(design, None)
    budget, seed = _settings(space, budget, seed)
    limits.check_tune(budget, space.samples, space.horizon(design.steps),   # bounded first
                      sum(s.fuzzy.n_rules for s in design.subsystems), design.n,
                      workers or 1)
    tdesign = tune_design(design, space)
    out = Path(out)
    key = {"design_hash": design.hash(), "space": space.to_dict(), "seed": seed,
           "evaluator": EVALUATOR}
    with OutputDir.claim(out, "tune", force=force, legacy=set(TUNE_ENTRIES)) as od:
        od.refuse_links(TUNE_ENTRIES)
        _check_out(out, to_json_roundtrip(key), resume)
        od.record(*TUNE_ENTRIES)
        return _run_tune_into(design, tdesign, od, key, space, budget, seed, workers,
                              scheduler, resume, progress, require_certificate, t0,
                              verify_jobs)


def _run_tune_into(design, tdesign, od: OutputDir, key: dict[str, Any], space: TuneSpace,
                   budget: int, seed: int, workers: int | None, scheduler: str | None,
                   resume: bool, progress: bool | None, require_certificate: bool,
                   t0: float, verify_jobs: int | None = None) -> TuneResult:
    """:func:`run_tune` after its output folder is claimed: search, best, audit, files."""
    run = search(tdesign, space, budget=budget, seed=seed, out_dir=od, resume=resume,
                 workers=workers, scheduler=scheduler, progress=progress)
    times = {"search": time.perf_counter() - t0, "cpu_search": _cpu_s() - _CPU0[0]}
    with VerifyCache(jobs=verify_jobs) as cache:
        finals, cex, best, outputs = _checks(tdesign, run, od, cache, space, times,
                                             require_certificate)
    times["checks"] = time.perf_counter() - t0 - times["search"]
    times["cpu_checks"] = _cpu_s() - _CPU0[0] - times["cpu_search"]
    audit = claim_audit(run.candidates)
    audit["counterexample_files"] = [e for e in cex if e["confirmed"]]
    audit["counterexamples_checked"] = cex
    audit["counterexamples_found"] = len(audit["counterexample_files"])
    audit["theorem1_hypotheses"] = list(THEOREM1_HYPOTHESES)
    audit["note"] = ("counts over every candidate the search evaluated (the search favours "
                     "candidates that converge, so the rows are not a uniform sample of the "
                     "space); outcome of the nominal run from the design's x0 over the tune's "
                     "horizon unless the table says all_runs; (16), the reaching condition, "
                     "the polynomials and the structure are checked for every candidate, "
                     "Assumptions 1-2 and Lemma 2 only for the finalists and the "
                     "counterexample suspects (fsmc verify)")
    od.write_text("claim_audit.json", to_json(audit) + "\n")      # dir_fd-relative
    if _figure_inputs(run) != times.pop("_drawn"):   # a check changed a marker: draw again
        _timed_maps(run, space, tdesign, od, times)
    status, status_text, exit_code, best_ver = outputs
    summary = {"design": design.name, "source": design.source, "out": str(od.path),
               "key": key, "budget": budget, "seed": seed, "searched": space.to_dict(),
               "steps": tdesign.steps, "tol": tdesign.verification.convergence_tol,
               "plant_options": dict(tdesign.plant_spec.options),
               "candidates": len(run.candidates),
               "runs": sum(len(c.outcomes) for c in run.candidates),
               "evaluator": EVALUATOR,
               "execution": ("in-process" if workers is None and scheduler is None
                             else f"Dask scheduler {scheduler}" if scheduler
                             else f"Dask LocalCluster, {workers} workers"),
               "reaching_condition": "verification.check_reaching_condition",
               "ranking": "tuning.objective.rank_key: fraction not converged, fraction "
                          "diverged, fraction large (outcome classes best first: "
                          "converged, small, large, diverged), survival, not certified, "
                          "ISE, settling, chattering, max |u|, hypotheses not met "
                          "(tie-breaker)",
               "outcome_classes": list(OUTCOMES),
               "small_tol": tdesign.verification.small_tol,
               "finalists": [c.index for c in finals], "verified": len(cache),
               "verify_jobs": cache.jobs,
               "status": status, "status_text": status_text,
               "best": None if best is None else best.to_dict(),
               "best_verification": best_ver, **_timing_fields(times, run, t0)}
    od.write_text("tune.json", to_json(summary) + "\n")
    return TuneResult(status, best, audit, summary, exit_code)


#: CPU seconds at the start of :func:`run_tune` (a list: set per call).
_CPU0 = [0.0]


def _cpu_s() -> float:
    """CPU seconds of this process and of its finished worker processes (user + system):
    load-independent, unlike the wall times."""
    import resource

    me = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def _timing_fields(times: dict[str, float], run: TuneRun, t0: float) -> dict[str, float]:
    """The timings of tune.json: search, checks (with the figures drawn meanwhile), the
    figures alone, the rest (audit, summary) and the whole, in seconds of wall time; the
    CPU seconds of the search and of the checks (with their worker processes)."""
    elapsed = time.perf_counter() - t0
    return {"cpu_search_s": times["cpu_search"], "cpu_verify_s": times["cpu_checks"],
            "elapsed_search_s": times["search"], "elapsed_verify_s": times["checks"],
            "elapsed_figures_s": times["figures"],
            "elapsed_other_s": max(0.0, elapsed - times["search"] - times["checks"]),
            "candidates_per_s": (len(run.candidates) / times["search"]
                                 if times["search"] > 0 else 0.0),
            "elapsed_s": elapsed}


def _checks(design, run: TuneRun, od: OutputDir, cache: VerifyCache, space: TuneSpace,
            times: dict[str, Any], require_certificate: bool):
    """Verify the finalists and the counterexample suspects; write best.toml and the
    counterexamples. Returns ``(finalists, counterexample entries, best, outputs)``.

    The best finalist and the suspects start first in worker processes
    (:meth:`VerifyCache.start`); meanwhile this process draws the outcome maps, whose
    inputs (parameters, nominal outcome, (16)) no check changes (the caller draws them
    again if one did: ``times["_drawn"]``).
    """
    pool = finalist_pool(run, space.finalists)
    cache.start([candidate_design(design, c)
                 for c in pool[:1] + _suspects_to_check(design, run)])
    times["_drawn"] = _figure_inputs(run)
    _timed_maps(run, space, design, od, times)
    finals = judge_finalists(design, run, cache, count=space.finalists)
    cex = _write_counterexamples(design, run, od.path, od, cache)
    best = run.best()
    return finals, cex, best, _best_outputs(design, run, best, od, cache, require_certificate)


def _figure_inputs(run: TuneRun) -> list[tuple[Any, ...]]:
    """What the outcome maps show of each candidate (to tell whether to draw them again)."""
    return [(c.index, tuple(c.params.items()), c.nominal["outcome"],
             bool(c.hypotheses["gain_16"])) for c in run.candidates]


def _timed_maps(run: TuneRun, space: TuneSpace, design, od: OutputDir,
                times: dict[str, Any]) -> None:
    t = time.perf_counter()
    _save_maps(run, space, design, od)
    times["figures"] = times.get("figures", 0.0) + time.perf_counter() - t


def _save_maps(run: TuneRun, space: TuneSpace, design, od: OutputDir) -> None:
    from fsmc_sym.base._plotting import figure_bytes

    fig = plot_outcome_maps(run.candidates, space, design.m,
                            title=f"{mathtext(design.name)}: k1 x k2 outcome maps (nominal run, "
                                  f"{design.steps} steps); o: (16) holds, x: (16) fails",
                            bbar={i: (s.bbar, s.C[-1])
                                  for i, s in enumerate(design.subsystems, 1)})
    for fmt in ("png", "svg"):
        od.write_bytes(f"claim_audit.{fmt}", figure_bytes(fig, fmt))


def to_json_roundtrip(obj: Any) -> Any:
    """``obj`` as it reads back from JSON (for comparing with a stored tune.json)."""
    import json

    return json.loads(to_json(obj))


def _cert_text(best: Candidate) -> str:
    cert = (best.verified or {}).get("certificate")
    if cert is None:
        return "no closed_loop_certificate check in fsmc verify"
    return "closed_loop_certificate PASS" if cert else "closed_loop_certificate not PASS"


def _best_outputs(design, run: TuneRun, best: Candidate | None, od: OutputDir,
                  cache: VerifyCache, require_certificate: bool = False
                  ) -> tuple[str, str, int, dict[str, Any] | None]:
    if best is None:
        return "none_converged", "no candidate was evaluated", 1, None
    d = candidate_design(design, best, name=f"{design.name}_tuned")
    # written through the folder's descriptor (OutputDir): a link planted during the run
    # is replaced, never followed
    od.write_text("best.toml", design_to_toml(d, comment=(
        f"fsmc tune of {design.name}: the best candidate ({best.index}) by the closed loop, "
        f"over {design.steps} steps; see tune.json")))
    if best.verified is None:
        judge(design, best, cache, "best")
    res = cache.verify(d)
    od.write_text("best.verification.json", res.to_json() + "\n")
    v = best.verified
    ver = {"file": "best.toml", "verification": "best.verification.json",
           "gain_16": bool(best.hypotheses["gain_16"]),
           "reaching_condition": bool(best.hypotheses["reaching"]),
           "closed_loop_converged": v["closed_loop_passed"], "certificate": v["certificate"],
           "exit_code": res.exit_code, "counts": res.counts()}
    R, nc = len(best.outcomes), best.counts["converged"]
    runs = (f"{nc} of {R} campaign runs over {design.steps} steps ("
            + ", ".join(f"{k} {v}" for k, v in best.counts.items() if k != "converged") + ")")
    hyp = (f"hypotheses not met: {', '.join(best.hypotheses['failed']) or 'none'}; "
           f"{_cert_text(best)}; fsmc verify of best.toml: closed loop "
           f"{'converged' if v['closed_loop_passed'] else 'not converged'}")
    if nc == R and require_certificate and v["certificate"] is not True:
        return ("uncertified", f"--require-certificate: candidate {best.index} converges in "
                f"{runs} but is not certified; {hyp}", 1, ver)
    if nc == R:
        return "tuned", f"tuned: candidate {best.index} converges in {runs}; {hyp}", 0, ver
    if any(c.counts["converged"] for c in run.candidates):
        return ("partly_converged", f"no candidate converges in every campaign run; the best, "
                f"candidate {best.index}, converges in {runs}; {hyp}", 1, ver)
    return ("none_converged", f"no candidate converged in any campaign run; the best, "
            f"candidate {best.index}, converges in {runs}; {hyp}", 1, ver)
