"""``fsmc tune DESIGN --out DIR``: search, write the best design, audit Theorem 1.

Writes into DIR:

* ``candidates.jsonl`` -- every evaluated candidate (appended per batch; what
  ``--resume`` reuses);
* ``best.toml`` -- a complete design file of the best candidate (objective of
  :mod:`tuning.objective`), and ``best.verification.json``: ``fsmc verify`` of it;
* ``claim_audit.json`` and ``claim_audit.png`` / ``.svg`` -- the tables and
  outcome maps of :mod:`tuning.audit`;
* ``counterexamples/cex_<k>.toml`` with ``cex_<k>.verification.json`` -- up to
  :data:`MAX_COUNTEREXAMPLES` candidates meeting every checkable hypothesis of
  Theorem 1 that diverge, each kept only when ``fsmc verify`` confirms it;
* ``tune.json`` -- what was searched, how, the status and the timings.

Exit code: 0 when the best candidate meets every checkable hypothesis (and
the reaching condition) and ``fsmc verify`` of ``best.toml`` finds its
closed loop converged with (16) met; 1 otherwise; 2 for bad input.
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

from .audit import claim_audit, counterexample_candidates, plot_outcome_maps
from .hypotheses import THEOREM1_HYPOTHESES
from .params import apply_params, with_switching
from .search import CANDIDATES_FILE, EVALUATOR, Candidate, TuneRun, search
from .space import TuneSpace, default_space, load_space, space_from_table
from .writer import write_design

__all__ = ["TuneResult", "resolve_space", "run_tune", "candidate_design", "MAX_COUNTEREXAMPLES",
           "DEFAULT_BUDGET"]

#: Counterexamples written (the ones meeting (16) with the largest margin).
MAX_COUNTEREXAMPLES = 3
#: Budget when neither ``--budget`` nor ``[tune].budget`` is given.
DEFAULT_BUDGET = 200


@dataclass
class TuneResult:
    """What ``fsmc tune`` found.

    Attributes
    ----------
    status : str
        ``"tuned"`` (a candidate meets every condition and verifies as
        converging), ``"no_verified_design"`` (some candidate converges but none
        meets every condition or verifies), ``"none_converged"``.
    best : Candidate or None
        The best candidate by the objective.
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
        lines = [f"fsmc tune {s['design']}: {s['candidates']} candidates, {s['runs']} runs in "
                 f"{s['elapsed_s']:.1f} s ({s['evaluator']})", f"status: {s['status_text']}"]
        if self.best is not None:
            b = self.best
            lines.append(f"best: {b.switching}, " + ", ".join(
                f"{k} = {v:g}" for k, v in b.params.items()))
            lines.append(f"      runs {b.counts}, failing hypotheses: "
                         f"{', '.join(b.hypotheses['failed']) or 'none'}")
        a = self.audit
        lines.append("claim audit (nominal run):")
        for row, cnt in a["gain16_x_outcome"].items():
            lines.append(f"  {row:12s} " + "  ".join(f"{k} {v}" for k, v in cnt.items()))
        lines.append(f"counterexamples to Theorem 1: {a['counterexamples_found']} found, "
                     f"{len(a['counterexample_files'])} written and confirmed by fsmc verify")
        lines.append(f"wrote {s['out']}/best.toml, claim_audit.json, claim_audit.png/svg, "
                     f"tune.json")
        return "\n".join(lines)


def resolve_space(design, space_path: str | Path | None) -> TuneSpace:
    """``--space FILE`` if given, else the design file's ``[tune]`` table, else the default."""
    if space_path is not None:
        return load_space(space_path, design.m)
    if design.source is not None:
        from fsmc_sym.base._files import read_design_text

        try:
            raw = tomllib.loads(read_design_text(design.source))
        except tomllib.TOMLDecodeError as exc:
            raise DesignError(f"cannot re-read {design.source!r} for its [tune] table: "
                              f"{exc}") from exc
        if "tune" in raw:
            sw = tuple(dict.fromkeys(s.switching for s in design.subsystems))
            return space_from_table(raw["tune"], design.m, defaults={"switching": sw})
    return default_space(design)


def candidate_design(design, cand: Candidate, name: str | None = None):
    """The design of a candidate (its switching and parameters applied)."""
    d = apply_params(with_switching(design, cand.switching), cand.params)
    return replace(d, name=name or d.name, description=(
        f"fsmc tune candidate {cand.index} of {design.name}: " + ", ".join(
            f"{k} = {v:g}" for k, v in cand.params.items()) + f", switching = {cand.switching}"))


def _verify_file(path: Path, design):
    """``fsmc verify`` of a written design file (a user plant module was allowed already)."""
    from fsmc_sym.design.schema import load_design
    from verification import verify

    res = verify(load_design(path, allow_plant_module=design.plant_spec.module is not None))
    res.to_json(path.with_suffix(".verification.json"))
    return res


def _verdicts(res, names) -> dict[str, bool]:
    return {n: bool(res.by_name(n)) and all(c.passed for c in res.by_name(n)) for n in names}


#: Every entry ``fsmc tune`` writes into --out (recorded in its marker before any work).
TUNE_ENTRIES = (CANDIDATES_FILE, "best.toml", "best.verification.json", "claim_audit.json",
                "claim_audit.png", "claim_audit.svg", "counterexamples", "tune.json")


def _write_counterexamples(design, run: TuneRun, out: Path, od: OutputDir
                           ) -> list[dict[str, Any]]:
    od.remove("counterexamples")      # only what an earlier tune recorded is deleted
    with od.subdir("counterexamples") as sub:     # a real folder, never a link
        return _counterexample_files(design, run, out, sub)


def _counterexample_files(design, run: TuneRun, out: Path, sub: OutputDir
                          ) -> list[dict[str, Any]]:
    cdir = sub.path
    cex = counterexample_candidates(run.candidates)
    cex.sort(key=lambda c: (-(c.hypotheses["margins"].get("gain_16") or 0.0), c.index))
    files = []
    for c in cex[:MAX_COUNTEREXAMPLES]:
        k = len(files) + 1
        path = cdir / f"cex_{k}.toml"
        sub.record(path.name, path.with_suffix(".verification.json").name)
        d = candidate_design(design, c, name=f"{design.name}_counterexample_{k}")
        write_design(d, path, comment=f"A counterexample to Theorem 1 found by fsmc tune: it "
                     f"meets every checkable\nhypothesis ({', '.join(THEOREM1_HYPOTHESES)}) "
                     f"and diverges.")
        res = _verify_file(path, design)
        hyp = _verdicts(res, THEOREM1_HYPOTHESES)
        cl = res.by_name("closed_loop_simulation")
        diverged = bool(cl) and bool(cl[0].evidence.get("diverged"))
        confirmed = all(hyp.values()) and diverged
        entry = {"candidate": c.index, "file": str(path.relative_to(out)),
                 "hypotheses_pass": hyp, "diverged": diverged, "confirmed": confirmed,
                 "closed_loop": cl[0].message if cl else None}
        if not confirmed:
            path.unlink()
            path.with_suffix(".verification.json").unlink()
            entry["file"] = None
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


def run_tune(design, *, out: str | Path, budget: int | None = None, seed: int | None = None,
             space: TuneSpace | None = None, workers: int | None = None,
             scheduler: str | None = None, resume: bool = False,
             progress: bool | None = None, force: bool = False) -> TuneResult:
    """Tune a design and audit Theorem 1 (module docstring); write everything into ``out``.

    Raises
    ------
    DesignError
        Bad budget, seed, space or output folder.
    """
    t0 = time.perf_counter()
    space = space or resolve_space(design, None)
    budget = budget if budget is not None else (space.budget or DEFAULT_BUDGET)
    seed = seed if seed is not None else (space.seed or 0)
    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 1:
        raise DesignError(f"--budget must be an integer >= 1, got {budget!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise DesignError(f"--seed must be an integer >= 0, got {seed!r}")
    limits.check_tune(budget, space.samples, design.steps,      # bounded before any work
                      sum(s.fuzzy.n_rules for s in design.subsystems), design.n,
                      workers or 1)
    out = Path(out)
    evaluator = EVALUATOR
    key = {"design_hash": design.hash(), "space": space.to_dict(), "seed": seed,
           "evaluator": evaluator}
    with OutputDir.claim(out, "tune", force=force, legacy=set(TUNE_ENTRIES)) as od:
        od.refuse_links(TUNE_ENTRIES)
        _check_out(out, to_json_roundtrip(key), resume)
        od.record(*TUNE_ENTRIES)
        return _run_tune_into(design, od, key, space, budget, seed, workers, scheduler,
                              resume, progress, t0)


def _run_tune_into(design, od: OutputDir, key: dict[str, Any], space: TuneSpace,
                   budget: int, seed: int, workers: int | None, scheduler: str | None,
                   resume: bool, progress: bool | None, t0: float) -> TuneResult:
    """:func:`run_tune` after its output folder is claimed: search, best, audit, files."""
    out, evaluator = od.path, key["evaluator"]
    run = search(design, space, budget=budget, seed=seed, out_dir=out, resume=resume,
                 workers=workers, scheduler=scheduler, progress=progress)
    t_search = time.perf_counter() - t0
    best = run.best()
    audit = claim_audit(run.candidates)
    status, status_text, exit_code, best_ver = _best_outputs(design, run, best, out)
    audit["counterexample_files"] = [e for e in _write_counterexamples(design, run, out, od)
                                     if e["confirmed"]]
    audit["theorem1_hypotheses"] = list(THEOREM1_HYPOTHESES)
    audit["note"] = ("counts over every candidate the search evaluated (the search favours "
                     "candidates meeting the hypotheses, so the rows are not a uniform "
                     "sample of the space); outcome of the nominal run from the design's x0 "
                     "unless the table says all_runs")
    od.write_text("claim_audit.json", to_json(audit) + "\n")      # dir_fd-relative
    fig = plot_outcome_maps(run.candidates, space, design.m,
                            title=f"{mathtext(design.name)}: k1 x k2 outcome maps (nominal run); "
                                  f"o: (16) holds, x: (16) fails",
                            bbar={i: (s.bbar, s.C[-1])
                                  for i, s in enumerate(design.subsystems, 1)})
    from fsmc_sym.base._plotting import figure_bytes

    for fmt in ("png", "svg"):
        od.write_bytes(f"claim_audit.{fmt}", figure_bytes(fig, fmt))
    summary = {"design": design.name, "source": design.source, "out": str(out),
               "key": key, "budget": budget, "seed": seed, "searched": space.to_dict(),
               "candidates": len(run.candidates),
               "runs": sum(len(c.outcomes) for c in run.candidates),
               "evaluator": evaluator,
               "execution": ("in-process" if workers is None and scheduler is None
                             else f"Dask scheduler {scheduler}" if scheduler
                             else f"Dask LocalCluster, {workers} workers"),
               "reaching_condition": "verification.check_reaching_condition",
               "status": status, "status_text": status_text,
               "best": None if best is None else best.to_dict(),
               "best_verification": best_ver,
               "elapsed_search_s": t_search, "elapsed_s": time.perf_counter() - t0}
    od.write_text("tune.json", to_json(summary) + "\n")
    return TuneResult(status, best, audit, summary, exit_code)


def to_json_roundtrip(obj: Any) -> Any:
    """``obj`` as it reads back from JSON (for comparing with a stored tune.json)."""
    import json

    return json.loads(to_json(obj))


def _best_outputs(design, run: TuneRun, best: Candidate | None, out: Path
                  ) -> tuple[str, str, int, dict[str, Any] | None]:
    if best is None:
        return "none_converged", "no candidate was evaluated", 1, None
    d = candidate_design(design, best, name=f"{design.name}_tuned")
    path = out / "best.toml"
    write_design(d, path, comment=f"fsmc tune of {design.name}: the best candidate "
                 f"({best.index}); see tune.json")
    res = _verify_file(path, design)
    g16 = _verdicts(res, ["gain_16"])["gain_16"]
    conv = _verdicts(res, ["closed_loop_simulation"])["closed_loop_simulation"]
    ver = {"file": "best.toml", "verification": "best.verification.json", "gain_16": g16,
           "closed_loop_converged": conv, "exit_code": res.exit_code,
           "counts": res.counts()}
    if best.hypotheses["all"] and best.nominal["outcome"] == "converged" and g16 and conv:
        text = (f"tuned: candidate {best.index} meets every checkable hypothesis and the "
                f"reaching condition, converges in {best.counts['converged']} of "
                f"{len(best.outcomes)} campaign runs, and fsmc verify finds it converged "
                f"with (16) met")
        return "tuned", text, 0, ver
    conv_any = run.best(lambda c: c.nominal["outcome"] == "converged")
    if conv_any is not None:
        text = (f"no candidate meets every condition and converges; best overall: candidate "
                f"{best.index} (failing {', '.join(best.hypotheses['failed']) or 'none'}; "
                f"nominal {best.nominal['outcome']}); a converging candidate exists "
                f"({conv_any.index}, failing "
                f"{', '.join(conv_any.hypotheses['failed']) or 'none'})")
        return "no_verified_design", text, 1, ver
    bounded = run.best(lambda c: c.nominal["outcome"] == "bounded")
    text = (f"no candidate converged among {len(run.candidates)}; "
            + (f"best bounded candidate: {bounded.index} (" + ", ".join(
                f"{k} = {v:g}" for k, v in bounded.params.items())
               + f"; failing {', '.join(bounded.hypotheses['failed']) or 'none'})"
               if bounded is not None else "no candidate stayed bounded either")
            + "; best.toml is the best by the objective")
    return "none_converged", text, 1, ver
