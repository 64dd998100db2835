"""The ``fsmc`` command line: simulate, codegen, verify, report, campaign, tune.

Exit codes: 0 success (for ``verify`` and ``report``: VERIFIED, i.e. the
closed-loop certificate PASS -- with ``--paper``: every check but the
certificate PASS, the rule before issue 16);
1 NOT VERIFIED (or ``simulate --fail-on-divergence`` and
the run diverged, or code generation failed); 2 a bad design file, bad
arguments or an output path that cannot be used (always with a message, never
a traceback); 130 after Ctrl-C (SIGINT) and 143 after SIGTERM; 141 (quietly)
when stdout is a pipe closed early (``fsmc verify | head -1``).

Outputs are checked before any work (:mod:`fsmc_sym.base._files`): simulate, campaign,
tune and report write only into a folder that is new, empty or holds only what the same
subcommand recorded there (``--force`` to write into another one; only recorded entries
are ever deleted; ``/``, ``$HOME`` and system folders never); a command that fails or is
stopped leaves no half-written output folder.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import signal
import sys
import textwrap
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from fsmc_cli._path import drop_working_folder_from_path
from fsmc_sym.base import limits
from fsmc_sym.base._escape import path_component
from fsmc_sym.base._files import (
    OutputDir,
    check_not_protected,
    check_output_dir,
    check_output_file,
    remove_created,
)
from fsmc_sym.base._signals import EXIT_SIGINT, EXIT_SIGTERM, Terminated, handle_signals
from fsmc_sym.base.errors import CampaignError, CodegenError, DesignError, PathError, TargetError

if TYPE_CHECKING:
    from fsmc_sym.design.schema import Design


def load_design(path: str | os.PathLike[str], **kwargs: object) -> Design:
    """:func:`fsmc_sym.design.schema.load_design`, imported on first use: ``fsmc --help``
    and a bad argument then need no CasADi or numpy (start-up time, issue 21)."""
    from fsmc_sym.design.schema import load_design as _load_design

    return _load_design(path, **kwargs)

if TYPE_CHECKING:
    from verification.result import VerificationResult

__all__ = ["main"]

_EXIT_OK, _EXIT_FAIL, _EXIT_USAGE = 0, 1, 2


def _load(args: argparse.Namespace, *, codegen: bool = False) -> Design:
    design = load_design(args.design, allow_plant_module=args.allow_plant_module)
    if getattr(args, "steps", None) is not None:
        nw = 2 * design.n + sum(1 + s.fuzzy.n_rules for s in design.subsystems)
        limits.check_steps(args.steps, nw, field="--steps", codegen=codegen)
        design = design.with_steps(args.steps)
    return design


def _outputs(args: argparse.Namespace, dirs: dict[str, object] | None = None,
             files: dict[str, object] | None = None) -> None:
    """Check every output before any work; remember the folders created for them."""
    for what, path in (dirs or {}).items():
        if path is not None:
            args._created += check_output_dir(path, what)
    for what, path in (files or {}).items():
        if path is not None:
            args._created += check_output_file(path, what)


#: What ``fsmc simulate`` wrote before its folders had a marker (accepted as its own).
_SIMULATE_LEGACY = {"trajectory.csv", "trajectory.npz",
                    *(f"{f}.{x}" for f in ("outputs", "sliding", "inputs", "adaptive")
                      for x in ("png", "svg"))}


def _claim(args: argparse.Namespace, path: object, command: str, *, what: str = "--out",
           legacy: set[str] | None = None, can_force: bool = True) -> OutputDir:
    """The output folder of ``command`` (:meth:`OutputDir.claim`, before any work); the
    folders created for it are removed again if the command fails."""
    od = OutputDir.claim(path, command, force=getattr(args, "force", False), what=what,
                         legacy=legacy, can_force=can_force)
    args._created += od.created
    args._claimed.append(od)
    return od


def _cmd_simulate(args: argparse.Namespace) -> int:
    from fsmc_sym.base._files import staged_dir

    design = _load(args, codegen=args.backend == "c")
    out = Path(args.out) if args.out else Path("out") / path_component(design.name)
    if args.backend == "c" and args.build_dir is not None:
        check_not_protected(args.build_dir, "--build-dir")
    _outputs(args, {"--build-dir": args.build_dir if args.backend == "c" else None})
    od = _claim(args, out, "simulate", legacy=_SIMULATE_LEGACY)
    if args.backend == "c":
        from fsmc_sym.codegen.generator import simulate_c

        res = simulate_c(design, build_dir=args.build_dir)
    else:
        from fsmc_sym.model.loop import simulate

        res = simulate(design)
    with staged_dir(od) as stage:     # the files appear together, or not at all
        res.to_csv(stage / "trajectory.csv")
        res.to_npz(stage / "trajectory.npz")
        if not args.no_figures:
            res.save_figures(stage)
    print(res.summary_text())
    print(f"  wrote {out / 'trajectory.csv'}, trajectory.npz"
          + ("" if args.no_figures else ", outputs/sliding/inputs/adaptive .png/.svg"))
    return _EXIT_FAIL if (args.fail_on_divergence and res.diverged) else _EXIT_OK


def _cmd_codegen(args: argparse.Namespace) -> int:
    from fsmc_sym.codegen.generator import generate

    design = _load(args, codegen=True)
    check_not_protected(args.out, "--out")
    _outputs(args, {"--out": args.out})
    build = generate(design, args.out, compile=not args.no_compile, force=args.force,
                     blocked_dot=args.blocked_dot, target=args.target, real=args.real,
                     mode=args.mode)
    print(build.summary_text())
    return _EXIT_OK


def _cmd_verify(args: argparse.Namespace) -> int:
    """``fsmc verify``, with the helper process that :func:`fsmc_cli._entry.run` started
    (and closes) before anything was imported, or None (then the SDPs run here)."""
    from verification import verify

    design = _load(args)
    limits.check_verification(design)
    _outputs(args, files={"--json": args.json})
    result = verify(design, helper=args._helper)
    # --format json: stdout is the JSON alone; every other line goes to stderr
    info = sys.stderr if args.format == "json" else sys.stdout
    if args.format == "json":
        print(result.to_json())
    else:
        width = None if args.format == "wide" else shutil.get_terminal_size((100, 24)).columns
        print(result.table(paper=args.paper, width=width))
        hints = result.suggestions_text()
        if hints:
            print()
            print(hints if width is None else _wrap_lines(hints, width))
    if args.json:
        result.to_json(args.json)
        print(f"wrote {args.json}", file=info)
    if args.require_proof:
        return _require_proof(result, info)
    return result.overall(paper=args.paper).exit_code


def _wrap_lines(text: str, width: int) -> str:
    """Each line of ``text`` wrapped to ``width`` (continuations indented under it)."""
    out = []
    for line in text.splitlines():
        lead = " " * (len(line) - len(line.lstrip()))
        out += textwrap.wrap(line, max(width, 60), subsequent_indent=lead + "  ",
                             break_on_hyphens=False) or [""]
    return "\n".join(out)


#: Hypothesis checks that are estimates by nature (no proof exists): the minimum
#: approximation error eps of Lemma 1 is unknown, so eps_h > |eps| can only be estimated.
_ESTIMATES_BY_NATURE = {"lemma1_eps_h": "Lemma 1: eps_h > |eps| (eps is unknown)"}


def _require_proof(result: VerificationResult, info=None) -> int:
    """``--require-proof``: 0 when every hypothesis that can be proven is PASS of kind proof
    (closed-loop checks excluded); the estimates by nature are listed, never required.
    The lines go to ``info`` (stdout by default; stderr under ``--format json``)."""
    info = info or sys.stdout
    open_ = [c for c in result.unproved_hypotheses() if c.name not in _ESTIMATES_BY_NATURE]
    est = [c for c in result.checks if c.name in _ESTIMATES_BY_NATURE]
    if est:
        print("--require-proof: estimates by nature, not required: " + "; ".join(
            f"{_ESTIMATES_BY_NATURE[c.name]}"
            + (f" subsystem {c.subsystem}" if c.subsystem else "")
            + f" {c.verdict.value} ({c.kind})" for c in est), file=info)
    if open_:
        names = sorted({c.name for c in open_})
        print(f"--require-proof: not every hypothesis check is proved ({', '.join(names)})",
              file=info)
        return _EXIT_FAIL
    print("--require-proof: every hypothesis that can be proven is proved", file=info)
    return 0


def _report_entries(out: Path) -> set[str]:
    """The entries a report folder without a marker holds as its own: those its
    ``report.json`` lists (a report of this version or an older one)."""
    import json

    try:
        if not out.is_dir() or (out / "report.json").is_symlink():
            return set()
        doc = json.loads((out / "report.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return set()
    files = doc.get("files") if isinstance(doc, dict) else None
    if not isinstance(files, list):
        return set()
    return {"report.json"} | {f.split("/")[0] for f in files if isinstance(f, str) and f}


def _cmd_report(args: argparse.Namespace) -> int:
    from verification.report import write_report

    design = _load(args, codegen=True)
    limits.check_verification(design)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise PathError(f"--out must be a folder, got the existing file {str(out)!r}")
    build = Path(args.build_dir) if args.build_dir else None
    if build is not None and (build.resolve() == out.resolve()
                              or out.resolve() in build.resolve().parents):
        build = None                   # write_report says what it does with it
    if build is not None:
        check_not_protected(build, "--build-dir")
    _outputs(args, {"--out (its parent folder)": out.parent, "--build-dir": build})
    existed = out.exists()
    # the report replaces the whole folder: refuse one holding anything it did not write
    od = _claim(args, out, "report", legacy=_report_entries(out), can_force=False)
    od.close()
    if not existed:
        with contextlib.suppress(OSError):
            out.rmdir()                # write_report makes it (atomically)
    rep = write_report(design, args.out, build_dir=args.build_dir,
                       campaign_dir=args.campaign, paper=args.paper,
                       timings=not args.no_timings)
    with OutputDir.claim(out, "report", legacy=_report_entries(out)) as new:
        new.record(*new.names())       # the marker of the new report
    print(rep.summary_text())
    return rep.exit_code


def _cmd_campaign(args: argparse.Namespace) -> int:
    from fsmc_sym.campaign.runner import run_campaign

    # --steps goes to the campaign (the per-run horizon), not into the design and its hash
    design = load_design(args.design, allow_plant_module=args.allow_plant_module)
    if args.steps is not None:       # no trajectory is stored: only MAX_STEPS applies
        limits.check_steps(args.steps, 1, field="--steps")
    from fsmc_sym.campaign.runner import LEGACY_ENTRIES

    _claim(args, args.out, "campaign", legacy=LEGACY_ENTRIES)
    res = run_campaign(design, args.out, samples=args.samples, steps=args.steps,
                       seed=args.seed, workers=args.workers, scheduler=args.scheduler,
                       resume=args.resume, force=args.force, quiet=args.quiet)
    s = res.summary
    figs = res.save_figures() if args.figures else []
    # the classes of fsmc_sym.model.outcome; "bounded" (= small + large) is for old readers
    counts = ", ".join(f"{k} {v}" for k, v in s["counts"].items() if k != "bounded")
    print(f"campaign {s['design']}: {s['runs']} runs of {s['steps']} steps ({counts}); "
          f"{s['runs_this_session']} run by this call in {s['runs_elapsed_s']:.2f} s "
          f"({s['runs_per_s'] or 0:.0f} runs/s; {s['elapsed_s']:.1f} s in all, {s['execution']}"
          + (f", {s['workers']} workers" if s["workers"] else "") + ")"
          + (f"; {s['resumed_chunks']} chunks kept from before" if s["resumed_chunks"] else ""))
    n_figs = len({f.stem for f in figs})       # each figure as PNG and SVG
    print(f"  wrote {Path(args.out) / 'runs.parquet'}, summary.json"
          + (f", {n_figs} figures (PNG and SVG) in {Path(args.out) / 'figures'}"
             if args.figures else " (no figures: --no-figures)"))
    return _EXIT_OK


def _cmd_tune(args: argparse.Namespace) -> int:
    from tuning.command import resolve_space, run_tune

    for flag, v in (("--budget", args.budget), ("--workers", args.workers)):
        if v is not None and v <= 0:
            print(f"fsmc: error: {flag} must be an integer >= 1, got {v}", file=sys.stderr)
            return _EXIT_USAGE
    if args.seed is not None and args.seed < 0:
        print(f"fsmc: error: --seed must be an integer >= 0, got {args.seed}", file=sys.stderr)
        return _EXIT_USAGE
    design = _load(args)
    space = resolve_space(design, args.space)
    from tuning.command import TUNE_ENTRIES

    _claim(args, args.out, "tune", legacy=set(TUNE_ENTRIES))
    try:
        res = run_tune(design, out=args.out, budget=args.budget, seed=args.seed, space=space,
                       workers=args.workers, scheduler=args.scheduler, resume=args.resume,
                       require_certificate=args.require_certificate, force=args.force)
    except (KeyboardInterrupt, Terminated):
        kept = Path(args.out) / "candidates.jsonl"
        if kept.is_file() and not kept.is_symlink() and kept.stat().st_size:
            args._hint = f"; the candidates evaluated so far are kept in {kept} (continue " \
                         f"with --resume)"
        raise
    print(res.summary_text())
    return res.exit_code


def _design_args(sp: argparse.ArgumentParser) -> None:
    """Add the arguments every subcommand shares: the design file, ``--steps`` and
    ``--allow-plant-module``."""
    sp.add_argument("design", metavar="DESIGN.toml", help="design file")
    sp.add_argument("--steps", type=_steps, metavar="N",
                    help=f"override the design's number of closed-loop steps (1 to "
                         f"{limits.MAX_STEPS}; at most {limits.MAX_CODEGEN_STEPS} where C "
                         "code is generated: codegen, report, simulate --backend c)")
    sp.add_argument("--allow-plant-module", action="store_true",
                    help="allow the design's plant.module (a user plant "
                         "'package.module:function', found via PYTHONPATH): this imports "
                         "and RUNS that Python code; without this flag such a design is "
                         "refused")


_DesignArg = Callable[[argparse.ArgumentParser], None]


def _add_simulate(sub: argparse._SubParsersAction, design_arg: _DesignArg) -> None:
    """The ``simulate`` subcommand."""
    s = sub.add_parser("simulate", help="simulate the closed loop; write CSV, NPZ and figures",
                       description="Simulate the closed loop of a design and write "
                                   "trajectory.csv (k,t,y..,ybar..,e..,S..,u..,ghat..), "
                                   "trajectory.npz and figures (PNG, SVG) into --out. A "
                                   "diverging run is a result: it stops at the first "
                                   "non-finite or exploding step and says which.")
    design_arg(s)
    s.add_argument("--out", metavar="DIR", help="output folder (default out/<design name>)")
    s.add_argument("--backend", choices=("vm", "c"), default="vm",
                   help="CasADi virtual machine (default) or compiled C rollout")
    s.add_argument("--build-dir", metavar="DIR", default=None,
                   help="where the C backend builds (default: the private build cache, "
                        "~/.cache/fsmc_sym/build/<name>-<design hash>)")
    s.add_argument("--no-figures", action="store_true", help="skip the figures")
    s.add_argument("--force", action="store_true",
                   help="write into a folder holding files fsmc simulate did not write "
                        "(overwriting files of the same names; nothing else is deleted)")
    s.add_argument("--fail-on-divergence", action="store_true",
                   help="exit with 1 when the run diverges")
    s.set_defaults(func=_cmd_simulate)


def _add_codegen(sub: argparse._SubParsersAction, design_arg: _DesignArg) -> None:
    """The ``codegen`` subcommand."""
    c = sub.add_parser("codegen", help="generate (and compile) C code of the controller and loop",
                       description="Generate C code into DIR: the controller step (what runs "
                                   "on the target), the plant step and the N-step closed-loop "
                                   "rollout, a documented header, a standalone main.c with a "
                                   "Makefile, and manifest.json. An unchanged design reuses "
                                   "the existing build.")
    design_arg(c)
    c.add_argument("--out", metavar="DIR", required=True, help="output folder for the C code")
    c.add_argument("--no-compile", action="store_true", help="generate only, do not compile")
    c.add_argument("--force", action="store_true",
                   help="regenerate even if the hash matches, and write into a folder that "
                        "holds files fsmc did not write (overwriting them)")
    c.add_argument("--blocked-dot", action="store_true",
                   help="use 4 partial sums in dot products (faster for large rule bases; "
                        "results then differ from the VM by rounding, no longer bitwise); "
                        "an alias of --mode fast")
    c.add_argument("--target", default="host", metavar="TARGET",
                   help="host (default) or cortex-m4f (arm-none-eabi-gcc + picolibc; demo ELF "
                        "for QEMU mps2-an386: make -C DIR qemu)")
    c.add_argument("--real", default=None, metavar="TYPE",
                   help="double or float (default: the design's codegen.real)")
    c.add_argument("--mode", default=None, metavar="MODE",
                   help="bitwise or fast (default: the design's codegen.mode)")
    c.set_defaults(func=_cmd_codegen)


_PAPER_HELP = ("decide the exit code by the paper's rule, the rule before issue 16: every "
               "check but the closed-loop certificate PASS (Theorem 1's hypotheses and the "
               "diagnostics), instead of the certificate")


def _add_verify(sub: argparse._SubParsersAction, design_arg: _DesignArg) -> None:
    """The ``verify`` subcommand."""
    v = sub.add_parser("verify", help="check Lemma 2, the gain inequality (16), assumptions, "
                                      "structure and the closed loop",
                       description="Run every verification check; print a table of verdicts "
                                   "(PASS / FAIL / UNDECIDED with margins) by section: the "
                                   "closed-loop certificate, Theorem 1 hypotheses (paper), "
                                   "diagnostics. Exit 0 only when VERIFIED: the closed-loop "
                                   "certificate PASS.")
    design_arg(v)
    v.add_argument("--json", metavar="FILE", help="write every check with its evidence as JSON")
    v.add_argument("--require-proof", action="store_true",
                   help="decide on the proofs of Theorem 1's hypotheses instead of the "
                        "certificate: exit 0 when every hypothesis check that can be proven is "
                        "PASS of kind proof, else 1 (the certificate and the diagnostics are "
                        "excluded; Lemma 1's eps_h > |eps| is an estimate by nature: listed, "
                        "not required)")
    v.add_argument("--paper", action="store_true", help=_PAPER_HELP)
    v.add_argument("--format", choices=("brief", "wide", "json"), default="brief",
                   help="brief (default): the table wrapped to the terminal width (100 when "
                        "not a terminal); wide: one line per check, however long; json: the "
                        "JSON of --json on stdout (other lines on stderr)")
    v.set_defaults(func=_cmd_verify)


def _add_report(sub: argparse._SubParsersAction, design_arg: _DesignArg) -> None:
    """The ``report`` subcommand."""
    r = sub.add_parser("report", help="simulate, code-generate and verify; write an HTML/Markdown "
                                      "report",
                       description="Write a self-contained verification report (index.html, "
                                   "report.md, verification.json, figures, generated C) into "
                                   "DIR, atomically. Exit code as 'fsmc verify'.")
    design_arg(r)
    r.add_argument("--out", metavar="DIR", required=True, help="report folder")
    r.add_argument("--build-dir", metavar="DIR", default=None,
                   help="where to build the C code (default DIR/c)")
    r.add_argument("--campaign", metavar="DIR", default=None,
                   help="add the figures, counts and settings of a finished campaign folder")
    r.add_argument("--paper", action="store_true", help=_PAPER_HELP)
    r.add_argument("--no-timings", action="store_true",
                   help="leave out every wall time and the date (a reproducible report: "
                        "what reports/regenerate.sh writes)")
    r.set_defaults(func=_cmd_report)


def _add_campaign(sub: argparse._SubParsersAction, design_arg: _DesignArg) -> None:
    """The ``campaign`` subcommand."""
    g = sub.add_parser("campaign", help="run thousands of closed loops over initial states and "
                                        "parameters (compiled C, optionally on Dask)",
                       description="Sample the design's [campaign] table (x0/xr0 boxes, "
                                   "parameter ranges) and run every sample as a closed loop in "
                                   "compiled C; write one Parquet file per chunk, runs.parquet, "
                                   "summary.json and figures into DIR. Run i depends only on "
                                   "(seed, i).")
    design_arg(g)
    g.add_argument("--out", metavar="DIR", required=True, help="campaign folder")
    g.add_argument("--samples", type=_int_flag(10 ** 12), metavar="N",
                   help="number of runs (overrides the table)")
    g.add_argument("--seed", type=_int_flag(_MAX_SEED), metavar="S",
                   help="sampling seed (overrides the table)")
    ex = g.add_mutually_exclusive_group()
    ex.add_argument("--workers", type=_int_flag(_MAX_WORKERS), metavar="W",
                    help="start a local Dask cluster of W worker processes")
    ex.add_argument("--scheduler", metavar="ADDRESS",
                    help="use an existing Dask scheduler, e.g. tcp://127.0.0.1:8786")
    g.add_argument("--resume", action="store_true",
                   help="continue an interrupted campaign in DIR (finished chunks are kept)")
    g.add_argument("--force", action="store_true",
                   help="replace a campaign (of any design) in DIR")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.add_argument("--figures", action=argparse.BooleanOptionalAction, default=True,
                   help="write the campaign figures (default: yes; --no-figures skips them, "
                        "which saves most of the wall time of a short campaign)")
    g.set_defaults(func=_cmd_campaign)


def _add_tune(sub: argparse._SubParsersAction, design_arg: _DesignArg) -> None:
    """The ``tune`` subcommand."""
    t = sub.add_parser("tune", help="search gains whose closed loop converges; audit "
                                    "Theorem 1",
                       description="Search the controller parameters (the design's [tune] "
                                   "table, --space FILE, or a default space) with seeded "
                                   "differential evolution; rank every candidate by its "
                                   "campaign of initial states around x0 (the fraction "
                                   "converged, then the outcome classes of fsmc campaign: "
                                   "small before large before diverged; then ISE, "
                                   "settling, chattering, max |u|), "
                                   "record the paper's hypotheses beside, and fsmc verify "
                                   "the finalists (in rank order until one is certified, in "
                                   "up to 2 forked processes). Writes best.toml, "
                                   "claim_audit.json + "
                                   "figure, counterexamples/ and tune.json into --out. Exit "
                                   "0 only when the best candidate converges in every one of "
                                   "its campaign runs.")
    design_arg(t)
    t.add_argument("--out", metavar="DIR", required=True, help="output folder")
    t.add_argument("--budget", type=_int_flag(10 ** 12), metavar="N", default=None,
                   help="candidate evaluations (default [tune].budget or 200)")
    t.add_argument("--seed", type=_int_flag(_MAX_SEED), metavar="S", default=None,
                   help="seed (default 0)")
    ex = t.add_mutually_exclusive_group()
    ex.add_argument("--workers", type=_int_flag(_MAX_WORKERS), metavar="W", default=None,
                    help="local Dask workers for the campaigns")
    ex.add_argument("--scheduler", metavar="ADDRESS", default=None,
                    help="an existing Dask scheduler, e.g. tcp://host:8786")
    t.add_argument("--resume", action="store_true",
                   help="continue the tune in DIR (reuse its candidates.jsonl)")
    t.add_argument("--force", action="store_true",
                   help="write into a folder holding files fsmc tune did not write "
                        "(overwriting files of the same names; nothing else is deleted)")
    t.add_argument("--space", metavar="FILE.toml", default=None,
                   help="search space file (a [tune] table) instead of the design's")
    t.add_argument("--require-certificate", action="store_true",
                   help="exit 0 only when the best design also holds a passing "
                        "closed_loop_certificate check of fsmc verify")
    t.set_defaults(func=_cmd_tune)


def _parser() -> argparse.ArgumentParser:
    """The ``fsmc`` argument parser: the top level, then one builder per subcommand."""
    p = argparse.ArgumentParser(
        prog="fsmc",
        description="Design, simulate, code-generate and verify discrete-time adaptive fuzzy "
                    "sliding-mode controllers (FSMC) from TOML design files.",
        epilog="Exit codes: 0 ok / all checks PASS; 1 a check FAILED or is UNDECIDED; "
               "2 bad design file, arguments or output path; 130 Ctrl-C; 143 SIGTERM. A design "
               "file never runs code (see --allow-plant-module). See README.md for the "
               "design-file format and 'Security and limits'.",
    )
    from fsmc_sym import __version__

    p.add_argument("--version", action="version", version=f"fsmc (fsmc_sym) {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for add in (_add_simulate, _add_codegen, _add_verify, _add_report, _add_campaign,
                _add_tune):
        add(sub, _design_args)
    return p


def _steps(text: str) -> int:
    """``--steps``: a whole number written with digits (``1000``, not ``1e3``)."""
    t = text.strip().replace("_", "")
    if not t.isdigit() or not t.isascii():
        raise argparse.ArgumentTypeError(f"expected a whole number of steps such as 1000, got "
                                         f"{text!r}")
    if len(t) > 12:
        raise argparse.ArgumentTypeError(f"must be <= {limits.MAX_STEPS}, got {text!r}")
    if int(t) < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text!r}")
    return int(t)


def _int_flag(hi: int) -> Callable[[str], int]:
    """An argparse type: a whole number of magnitude at most ``hi`` (a huge number such as
    18446744073709551616 is refused by argparse with exit 2, not a traceback; the lower
    bound is the subcommand's check, which says what it expects)."""
    def parse(text: str) -> int:
        t = text.strip().replace("_", "")
        digits = t[1:] if t[:1] in "+-" else t
        if not digits.isdigit() or not digits.isascii():
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}")
        if len(digits) > 30 or abs(int(t)) > hi:
            raise argparse.ArgumentTypeError(f"must be at most {hi}, got {text[:40]!r}")
        return int(t)
    return parse


#: Range of --seed (a 64-bit unsigned seed would overflow a C long downstream).
_MAX_SEED = 2 ** 63 - 1
#: Most Dask worker processes of --workers.
_MAX_WORKERS = 256


def _fail(message: str, code: int) -> int:
    if message.startswith("bad design: --"):     # a flag's limit (--steps ...), not the design's
        message = "bad argument: " + message[len("bad design: "):]
    print(f"fsmc: error: {message}", file=sys.stderr)
    return code


def main(argv: list[str] | None = None, *, helper=None) -> int:
    """Entry point of the ``fsmc`` console script; returns the exit code.

    ``helper``: the helper process :func:`fsmc_cli._entry.run` started for ``fsmc verify``
    (:mod:`fsmc_cli._helper`; the caller closes it), else None.
    """
    parser = _parser()
    args = parser.parse_args(argv)
    args._helper = helper
    args._created = []
    args._claimed = []
    try:
        with handle_signals():
            try:
                return int(args.func(args))
            except BaseException:
                for od in args._claimed:
                    od.discard_if_unused()
                    od.close()
                remove_created(args._created)     # no empty output folder is left behind
                raise
            finally:
                for od in args._claimed:
                    od.close()
    except DesignError as exc:
        return _fail(f"bad design: {exc}", _EXIT_USAGE)
    except (CampaignError, TargetError) as exc:
        return _fail(str(exc), _EXIT_USAGE)
    except CodegenError as exc:
        return _fail(f"code generation failed: {exc}", _EXIT_FAIL)
    except PathError as exc:                  # also verification.report.ReportError
        return _fail(str(exc), _EXIT_USAGE)
    except KeyboardInterrupt:
        hint = ("; the finished chunks are kept: continue with --resume"
                if args.command == "campaign" else getattr(args, "_hint", ""))
        return _fail(f"interrupted (Ctrl-C / SIGINT); temporary files removed{hint}",
                     EXIT_SIGINT)
    except Terminated:
        return _fail("terminated (SIGTERM); temporary files removed"
                     + getattr(args, "_hint", ""), EXIT_SIGTERM)
    except MemoryError:
        return _fail("out of memory: the design is too large for this machine (see 'Security "
                     "and limits' in the README)", _EXIT_USAGE)
    except RecursionError:
        return _fail("the design is nested too deeply", _EXIT_USAGE)
    except BrokenPipeError:                  # fsmc verify | head -1: quiet, SIGPIPE status
        _silence_stdout()
        return 128 + signal.SIGPIPE
    except OSError as exc:
        where = f" {exc.filename!r}" if exc.filename else ""
        return _fail(f"cannot read or write{where}: {exc.strerror or exc}", _EXIT_USAGE)


def _silence_stdout() -> None:
    """Point stdout at /dev/null after a broken pipe, so that the flush at exit is quiet."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):          # stdout without a file descriptor (captured)
        pass


if __name__ == "__main__":  # pragma: no cover
    drop_working_folder_from_path()
    sys.exit(main())
