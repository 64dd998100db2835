#!/usr/bin/env python
"""Benchmark of ``fsmc tune`` (a script, not a timed test).

Target (issues 11 and 17): ``fsmc tune examples/paper_numerical.toml --budget 200``
finishes in <= 10 minutes on this 2-core machine. Runs, each ``--repeats`` times
in a fresh output folder, with the default space:

* the paper's reading (root = "cbrt", the example file as it is);
* the cube reading, given as ``--space`` file ``[tune] plant_options = { root = "cube" }``
  (issue 17's "done when": it must find a converging design and exit 0).

Measures the wall time of the whole process, the search time (with the C
compilation of the campaign builds: each run gets an empty ``$FSMC_CACHE`` unless
``--warm``), candidates per second of the search, the time of ``fsmc verify``
of the finalists and counterexample suspects, the exit code and status, and
writes them to ``bench/results_tune.md`` (atomically).

Usage::

    python bench/bench_tune.py [--repeats R] [--budget N] [--warm]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TARGET_S = 600.0
CUBE_SPACE = '[tune]\nplant_options = { root = "cube" }\n'


def _fsmc() -> list[str]:
    exe = Path(sys.executable).with_name("fsmc")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "fsmc_cli"]


def _one(args: argparse.Namespace, space: str | None
         ) -> tuple[list[float], list[int], list[dict]]:
    times, codes, summaries = [], [], []
    for _ in range(args.repeats):
        with tempfile.TemporaryDirectory(prefix="bench_tune_") as tmp:
            out = Path(tmp) / "tune"
            cmd = [*_fsmc(), "tune", str(ROOT / "examples" / "paper_numerical.toml"),
                   "--out", str(out), "--budget", str(args.budget), "--seed", "0"]
            if space is not None:
                sp = Path(tmp) / "space.toml"
                sp.write_text(space, encoding="utf-8")
                cmd += ["--space", str(sp)]
            env = dict(os.environ)
            if not args.warm:
                env["FSMC_CACHE"] = str(Path(tmp) / "cache")
            t0 = time.perf_counter()
            rc = subprocess.run(cmd, capture_output=True, text=True, env=env).returncode
            times.append(time.perf_counter() - t0)
            codes.append(rc)
            if rc > 1:
                raise SystemExit(f"fsmc tune failed with exit {rc}: {' '.join(cmd)}")
            summaries.append(json.loads((out / "tune.json").read_text()))
    return times, codes, summaries


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--budget", type=int, default=200)
    ap.add_argument("--warm", action="store_true",
                    help="reuse the campaign build cache (default: compile in every run)")
    args = ap.parse_args()
    lines = [
        "# fsmc tune benchmark (bench/bench_tune.py)",
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} CPUs (shared), Python "
        f"{platform.python_version()}; repeats: {args.repeats}; default space; "
        f"{'warm build cache' if args.warm else 'cold build cache (C compiled in every run)'}"
        f"; command `python bench/bench_tune.py --repeats {args.repeats} --budget "
        f"{args.budget}{' --warm' if args.warm else ''}`.",
        "",
        "| command | candidates (runs x steps) | wall time | search | candidates/s "
        "(search) | fsmc verify (designs) | exit | status | target | verdict |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for label, space in (("", None), (" --space cube.toml", CUBE_SPACE)):
        times, codes, runs = _one(args, space)
        med = statistics.median(times)
        s = dict(runs[-1])
        for k in ("elapsed_search_s", "candidates_per_s", "elapsed_verify_s"):
            s[k] = statistics.median(r[k] for r in runs)
        verdict = "PASS" if med <= TARGET_S else "FAIL"
        lines.append(
            f"| `fsmc tune examples/paper_numerical.toml --budget {args.budget} --seed 0"
            f"{label}` | {s['candidates']} ({s['runs']} x {s['steps']}) | {med:.1f} s | "
            f"{s['elapsed_search_s']:.1f} s | {s['candidates_per_s']:.1f} | "
            f"{s['elapsed_verify_s']:.1f} s ({s['verified']}) | "
            f"{'/'.join(map(str, sorted(set(codes))))} | {s['status']} | "
            f"<= {TARGET_S:.0f} s | {verdict} |")
        print(lines[-1], flush=True)
    flat = CUBE_SPACE.strip().replace("\n", " ")
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    lines += ["", "Times are medians over the repeats; the search time includes compiling the "
              "two campaign builds (sign, sat). Load average (1, 5, 15 min) at the end: "
              f"{load} (the machine is shared).",
              f"cube.toml: `{flat}` (the cube reading of Sec. 5.1).",
              f"Evaluator: {s['evaluator']}.", ""]
    text = "\n".join(lines)
    print(text)
    path = ROOT / "bench" / "results_tune.md"
    tmp = path.with_suffix(".md.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)
    from _results import table_rows, write_results  # the sidecar of bench/readme_tables.py

    write_results("tune", [[f"{r['command']} {r['target']}", f"{r['wall time']} (search "
                            f"{r['search']}, exit {r['exit']}, {r['status']})", r["verdict"]]
                           for r in table_rows(text, ("command", "target", "verdict"))],
                  beside=path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
