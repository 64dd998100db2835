"""The ``fsmc`` command line: simulate, codegen, verify, report, campaign.

Exit codes: 0 success (for ``verify`` and ``report``: every check PASS);
1 a check failed or was undecided (or ``simulate --fail-on-divergence`` and
the run diverged, or code generation failed); 2 a bad design file or bad
arguments.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .design import Design, load_design
from .errors import CampaignError, CodegenError, DesignError, TargetError

__all__ = ["main"]

_EXIT_OK, _EXIT_FAIL, _EXIT_USAGE = 0, 1, 2


def _load(args: argparse.Namespace) -> Design:
    design = load_design(args.design)
    if getattr(args, "steps", None) is not None:
        design = design.with_steps(args.steps)
    return design


def _cmd_simulate(args: argparse.Namespace) -> int:
    design = _load(args)
    out = Path(args.out or Path("out") / design.name)
    if args.backend == "c":
        from .codegen import simulate_c

        res = simulate_c(design, build_dir=args.build_dir)
    else:
        from .loop import simulate

        res = simulate(design)
    out.mkdir(parents=True, exist_ok=True)
    res.to_csv(out / "trajectory.csv")
    res.to_npz(out / "trajectory.npz")
    if not args.no_figures:
        res.save_figures(out)
    print(res.summary_text())
    print(f"  wrote {out / 'trajectory.csv'}, trajectory.npz"
          + ("" if args.no_figures else ", outputs/sliding/inputs/adaptive .png/.svg"))
    return _EXIT_FAIL if (args.fail_on_divergence and res.diverged) else _EXIT_OK


def _cmd_codegen(args: argparse.Namespace) -> int:
    from .codegen import generate

    design = _load(args)
    build = generate(design, args.out, compile=not args.no_compile, force=args.force,
                     blocked_dot=args.blocked_dot, target=args.target, real=args.real,
                     mode=args.mode)
    print(build.summary_text())
    return _EXIT_OK


def _cmd_verify(args: argparse.Namespace) -> int:
    from verification import verify

    design = _load(args)
    result = verify(design)
    print(result.table())
    hints = result.suggestions_text()
    if hints:
        print()
        print(hints)
    if args.json:
        result.to_json(args.json)
        print(f"wrote {args.json}")
    if args.require_proof and not result.proof_complete:
        names = sorted({c.name for c in result.unproved_hypotheses()})
        print(f"--require-proof: not every hypothesis check is proved ({', '.join(names)})")
        return _EXIT_FAIL
    return result.exit_code


def _cmd_report(args: argparse.Namespace) -> int:
    from verification.report import ReportError, write_report

    design = _load(args)
    try:
        rep = write_report(design, args.out, build_dir=args.build_dir,
                           campaign_dir=args.campaign)
    except ReportError as exc:
        print(f"fsmc: error: {exc}", file=sys.stderr)
        return _EXIT_USAGE
    print(rep.summary_text())
    return rep.exit_code


def _cmd_campaign(args: argparse.Namespace) -> int:
    from .campaign import run_campaign

    design = load_design(args.design)      # --steps goes to the campaign, not the design hash
    res = run_campaign(design, args.out, samples=args.samples, steps=args.steps,
                       seed=args.seed, workers=args.workers, scheduler=args.scheduler,
                       resume=args.resume, force=args.force, quiet=args.quiet)
    s = res.summary
    figs = res.save_figures()
    counts = ", ".join(f"{k} {v}" for k, v in s["counts"].items())
    print(f"campaign {s['design']}: {s['runs']} runs of {s['steps']} steps ({counts}); "
          f"{s['runs_this_session']} run now in {s['runs_elapsed_s']:.2f} s "
          f"({s['runs_per_s'] or 0:.0f} runs/s; {s['elapsed_s']:.1f} s in all, {s['execution']}"
          + (f", {s['workers']} workers" if s["workers"] else "") + ")"
          + (f"; {s['resumed_chunks']} chunks kept from before" if s["resumed_chunks"] else ""))
    print(f"  wrote {Path(args.out) / 'runs.parquet'}, summary.json, {len(figs)} figures in "
          f"{Path(args.out) / 'figures'}")
    return _EXIT_OK


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="fsmc",
        description="Design, simulate, code-generate and verify discrete-time adaptive fuzzy "
                    "sliding-mode controllers (FSMC) from TOML design files.",
        epilog="Exit codes: 0 ok / all checks PASS; 1 a check FAILED or is UNDECIDED; "
               "2 bad design file or arguments. See README.md for the design-file format.",
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)

    def design_arg(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("design", metavar="DESIGN.toml", help="design file")
        sp.add_argument("--steps", type=int, metavar="N",
                        help="override the design's number of closed-loop steps")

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
                   help="where the C backend builds (default fsmc_build/<design name>)")
    s.add_argument("--no-figures", action="store_true", help="skip the figures")
    s.add_argument("--fail-on-divergence", action="store_true",
                   help="exit with 1 when the run diverges")
    s.set_defaults(func=_cmd_simulate)

    c = sub.add_parser("codegen", help="generate (and compile) C code of the controller and loop",
                       description="Generate C code into DIR: the controller step (what runs "
                                   "on the target), the plant step and the N-step closed-loop "
                                   "rollout, a documented header, a standalone main.c with a "
                                   "Makefile, and manifest.json. An unchanged design reuses "
                                   "the existing build.")
    design_arg(c)
    c.add_argument("--out", metavar="DIR", required=True, help="output folder for the C code")
    c.add_argument("--no-compile", action="store_true", help="generate only, do not compile")
    c.add_argument("--force", action="store_true", help="regenerate even if the hash matches")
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

    v = sub.add_parser("verify", help="check Lemma 2, the gain inequality (16), assumptions, "
                                      "structure and the closed loop",
                       description="Run every verification check; print a table of verdicts "
                                   "(PASS / FAIL / UNDECIDED with margins). Exit 0 only when "
                                   "every check passes.")
    design_arg(v)
    v.add_argument("--json", metavar="FILE", help="write every check with its evidence as JSON")
    v.add_argument("--require-proof", action="store_true",
                   help="exit 1 unless every hypothesis check is PASS of kind proof (the "
                        "closed-loop simulation, chattering and linearization checks are "
                        "excluded)")
    v.set_defaults(func=_cmd_verify)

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
    r.set_defaults(func=_cmd_report)

    g = sub.add_parser("campaign", help="run thousands of closed loops over initial states and "
                                        "parameters (compiled C, optionally on Dask)",
                       description="Sample the design's [campaign] table (x0/xr0 boxes, "
                                   "parameter ranges) and run every sample as a closed loop in "
                                   "compiled C; write one Parquet file per chunk, runs.parquet, "
                                   "summary.json and figures into DIR. Run i depends only on "
                                   "(seed, i).")
    design_arg(g)
    g.add_argument("--out", metavar="DIR", required=True, help="campaign folder")
    g.add_argument("--samples", type=int, metavar="N", help="number of runs (overrides the "
                                                            "table)")
    g.add_argument("--seed", type=int, metavar="S", help="sampling seed (overrides the table)")
    ex = g.add_mutually_exclusive_group()
    ex.add_argument("--workers", type=int, metavar="W",
                    help="start a local Dask cluster of W worker processes")
    ex.add_argument("--scheduler", metavar="ADDRESS",
                    help="use an existing Dask scheduler, e.g. tcp://127.0.0.1:8786")
    g.add_argument("--resume", action="store_true",
                   help="continue an interrupted campaign in DIR (finished chunks are kept)")
    g.add_argument("--force", action="store_true",
                   help="replace a campaign (of any design) in DIR")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.set_defaults(func=_cmd_campaign)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``fsmc`` console script; returns the exit code."""
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except DesignError as exc:
        print(f"fsmc: error: bad design: {exc}", file=sys.stderr)
        return _EXIT_USAGE
    except (CampaignError, TargetError) as exc:
        print(f"fsmc: error: {exc}", file=sys.stderr)
        return _EXIT_USAGE
    except CodegenError as exc:
        print(f"fsmc: error: code generation failed: {exc}", file=sys.stderr)
        return _EXIT_FAIL
    except KeyboardInterrupt:
        print("fsmc: interrupted (finished chunks are kept; continue a campaign with "
              "--resume)", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
