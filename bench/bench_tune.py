#!/usr/bin/env python
"""Benchmark of ``fsmc tune`` (a script, not a timed test).

Target (issue 11): ``fsmc tune examples/paper_numerical.toml --budget 200`` finishes in
<= 10 minutes on this 2-core machine. Runs the command (a fresh output folder each
time) ``--repeats`` times, measures the wall time of the whole process, and writes the
median, the evaluator used (the campaign engine or the fallback) and the verdict to
``bench/results_tune.md`` (atomically).

Usage::

    python bench/bench_tune.py [--repeats R] [--budget N]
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


def _fsmc() -> list[str]:
    exe = Path(sys.executable).with_name("fsmc")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "fsmc_cli.cli"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--budget", type=int, default=200)
    args = ap.parse_args()
    times, summary = [], {}
    for _ in range(args.repeats):
        with tempfile.TemporaryDirectory(prefix="bench_tune_") as tmp:
            out = Path(tmp) / "tune"
            cmd = [*_fsmc(), "tune", str(ROOT / "examples" / "paper_numerical.toml"),
                   "--out", str(out), "--budget", str(args.budget), "--seed", "0"]
            t0 = time.perf_counter()
            rc = subprocess.run(cmd, capture_output=True, text=True, env=os.environ).returncode
            times.append(time.perf_counter() - t0)
            if rc > 1:
                print(f"fsmc tune failed with exit {rc}", file=sys.stderr)
                return 1
            summary = json.loads((out / "tune.json").read_text())
    med = statistics.median(times)
    verdict = "PASS" if med <= TARGET_S else "FAIL"
    lines = [
        "# fsmc tune benchmark (bench/bench_tune.py)",
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} CPUs, Python "
        f"{platform.python_version()}; repeats: {args.repeats}.",
        "",
        "| command | candidates (runs) | evaluator | wall time, median | target | verdict |",
        "|---|---|---|---|---|---|",
        f"| `fsmc tune examples/paper_numerical.toml --budget {args.budget} --seed 0` | "
        f"{summary['candidates']} ({summary['runs']}) | {summary['evaluator']} | "
        f"{med:.1f} s (search {summary['elapsed_search_s']:.1f} s) | <= {TARGET_S:.0f} s | "
        f"{verdict} |",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    path = ROOT / "bench" / "results_tune.md"
    tmp = path.with_suffix(".md.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
