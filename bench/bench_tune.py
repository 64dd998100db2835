#!/usr/bin/env python
"""Benchmark of ``fsmc tune`` (a script, not a timed test).

Targets (issue 21, item 4): on the numerical example with the cube reading
(``--space cube.toml``, 8 campaign runs per candidate) ``fsmc tune`` evaluates at
least 100 candidates/s, and ``--budget 1000`` finishes in under 30 s of wall time,
the finalists' checks (``fsmc verify``) included; and (issues 11, 17) every run
finishes in <= 10 minutes and the cube reading exits 0 with a tuned design.

Runs, each as its own process in a fresh output folder:

* ``--budget 1000 --space cube.toml`` with an empty build cache (the two campaign
  builds, sign and sat, are compiled: "cold"), then again with that cache ("warm":
  the content-addressed cache must not compile again; the compile counter of
  tune.json's campaign builds is not exposed, so the search time tells);
* ``--budget 200 --space cube.toml`` (cold) and the paper's reading (root = "cbrt",
  the example file as it is) at ``--budget 200`` (cold).

For each: the wall time of the whole process, the CPU time of it and its worker
processes, the breakdown of tune.json (search, with the compilation when cold;
the finalists' and counterexample suspects' checks, which include the figures
drawn meanwhile; the figures alone; other = process start, imports, design
loading, claim audit, tune.json), candidates/s of the search, designs verified,
exit code and status; then the targets with PASS / FAIL. Writes the tables to
``bench/results_tune.md`` (atomically) and prints them.

Usage::

    python bench/bench_tune.py [--budgets 200 1000] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CUBE_SPACE = '[tune]\nplant_options = { root = "cube" }\n'
TARGET_WALL_1000_S = 30.0
TARGET_CAND_PER_S = 100.0
TARGET_ANY_S = 600.0


def _fsmc() -> list[str]:
    return [sys.executable, "-m", "fsmc_cli"]


def _cpu_children() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _cache_entries(cache: Path) -> set[str]:
    """The builds in a build cache (its top-level entries, temporaries left out)."""
    try:
        return {n for n in os.listdir(cache) if not n.startswith(".")}
    except FileNotFoundError:
        return set()


def _one(tmp: Path, label: str, budget: int, space: str | None, cache: Path) -> dict:
    """One ``fsmc tune`` process; its tune.json with the process's wall and CPU time."""
    out = tmp / f"tune_{label}"
    cmd = [*_fsmc(), "tune", str(ROOT / "examples" / "paper_numerical.toml"), "--out",
           str(out), "--budget", str(budget), "--seed", "0"]
    if space is not None:
        sp = tmp / "cube.toml"
        sp.write_text(space, encoding="utf-8")
        cmd += ["--space", str(sp)]
    env = dict(os.environ, FSMC_CACHE=str(cache))
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    before = _cache_entries(cache)
    cpu0, t0 = _cpu_children(), time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
    wall, cpu = time.perf_counter() - t0, _cpu_children() - cpu0
    new_builds = len(_cache_entries(cache) - before)
    if proc.returncode > 1:
        raise SystemExit(f"fsmc tune failed with exit {proc.returncode}: {' '.join(cmd)}\n"
                         f"{proc.stderr[-2000:]}")
    s = json.loads((out / "tune.json").read_text(encoding="utf-8"))
    s.update(wall=wall, cpu=cpu, exit=proc.returncode, label=label, new_builds=new_builds,
             other=max(0.0, wall - s["elapsed_search_s"] - s["elapsed_verify_s"]))
    return s


def _row(cmdline: str, cache: str, s: dict) -> str:
    return (f"| `{cmdline}` | {cache} ({s['new_builds']} new builds) | {s['candidates']} "
            f"({s['runs']} x {s['steps']}) | "
            f"{s['wall']:.1f} s | {s['cpu']:.1f} s | {s['elapsed_search_s']:.1f} s "
            f"(CPU {s['cpu_search_s']:.1f} s) | {s['candidates_per_s']:.1f} | "
            f"{s['elapsed_verify_s']:.1f} s (CPU {s['cpu_verify_s']:.1f} s; {s['verified']}) | "
            f"{s['elapsed_figures_s']:.1f} s | {s['other']:.1f} s | {s['exit']} | "
            f"{s['status']} |")


def _targets(runs: dict[str, dict]) -> list[list[str]]:
    """The rows (target, measured, verdict) of the targets table."""
    rows: list[list[str]] = []

    def add(what: str, ok: bool, measured: str) -> None:
        rows.append([what, measured, "PASS" if ok else "FAIL"])

    for key in ("cube_1000_cold", "cube_1000_warm"):
        if key in runs:
            s = runs[key]
            add(f"budget 1000 ({key.split('_')[-1]} cache): wall time < "
                f"{TARGET_WALL_1000_S:.0f} s, checks included",
                s["wall"] < TARGET_WALL_1000_S, f"{s['wall']:.1f} s")
            add(f"budget 1000 ({key.split('_')[-1]} cache): >= {TARGET_CAND_PER_S:.0f} "
                f"candidates/s in the search", s["candidates_per_s"] >= TARGET_CAND_PER_S,
                f"{s['candidates_per_s']:.1f} /s (by CPU time: "
                f"{s['candidates'] / s['cpu_search_s']:.1f} /s)")
    if "cube_1000_cold" in runs and "cube_1000_warm" in runs:
        c, w = runs["cube_1000_cold"], runs["cube_1000_warm"]
        add("a second run does not compile again (no new entry in the build cache)",
            c["new_builds"] > 0 and w["new_builds"] == 0,
            f"new builds: {c['new_builds']} cold, {w['new_builds']} warm; search CPU "
            f"{c['cpu_search_s']:.1f} s cold, {w['cpu_search_s']:.1f} s warm")
    for key, s in runs.items():
        add(f"{key}: <= {TARGET_ANY_S:.0f} s", s["wall"] <= TARGET_ANY_S, f"{s['wall']:.1f} s")
    for key in ("cube_1000_cold", "cube_200_cold"):
        if key in runs:
            s = runs[key]
            add(f"{key}: exit 0 with a tuned design", s["exit"] == 0 and s["status"] == "tuned",
                f"exit {s['exit']}, {s['status']}")
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budgets", type=int, nargs="+", default=[1000, 200])
    ap.add_argument("--out", default=str(ROOT / "bench" / "results_tune.md"))
    args = ap.parse_args()
    head = ("| command | build cache | candidates (runs x steps) | wall | CPU (with workers) | "
            "search | candidates/s | checks (CPU; designs verified) | figures (during checks) "
            "| other | exit | status |")
    lines = ["# fsmc tune benchmark (bench/bench_tune.py)", "",
             f"Machine: {platform.machine()}, {os.cpu_count()} CPUs (shared), Python "
             f"{platform.python_version()}; command `python bench/bench_tune.py --budgets "
             f"{' '.join(map(str, args.budgets))}`; one run each.", "", head,
             "|" + "---|" * (head.count("|") - 1)]
    runs: dict[str, dict] = {}
    with tempfile.TemporaryDirectory(prefix="bench_tune_") as tmp_s:
        tmp = Path(tmp_s)
        plan = []
        for b in args.budgets:
            plan.append((f"cube_{b}_cold", b, CUBE_SPACE, f"cache_cube_{b}", "cold"))
            if b == 1000:
                plan.append((f"cube_{b}_warm", b, CUBE_SPACE, f"cache_cube_{b}", "warm"))
        plan.append(("cbrt_200_cold", 200, None, "cache_cbrt", "cold"))
        for key, b, space, cache, kind in plan:
            s = _one(tmp, key, b, space, tmp / cache)
            runs[key] = s
            cmdline = (f"fsmc tune examples/paper_numerical.toml --budget {b} --seed 0"
                       + (" --space cube.toml" if space else ""))
            lines.append(_row(cmdline, kind, s))
            print(lines[-1], flush=True)
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    target_rows = _targets(runs)
    lines += ["", "## Targets", "", "| target | measured | verdict |", "|---|---|---|",
              *(f"| {what} | {measured} | {verdict} |" for what, measured, verdict
                in target_rows), "",
              "Columns: wall = the whole `fsmc tune` process; CPU = user + system time of it "
              "and its worker processes (the CPU of search and checks: tune.json's "
              "cpu_search_s, cpu_verify_s, less load-dependent than wall times); search = "
              "tune.json's elapsed_search_s (with the C compilation of the two campaign "
              "builds when the cache is cold); checks = "
              "elapsed_verify_s (fsmc verify of the finalists in rank order until one is "
              "certified, of the counterexample suspects and best.toml, in up to 2 forked "
              "workers, with the figures drawn meanwhile); figures = elapsed_figures_s (part "
              "of checks); other = wall - search - checks (start-up, imports, design loading, "
              "claim audit, tune.json).",
              f"Load average (1, 5, 15 min) at the end: {load} (the machine is shared: wall "
              "times under load are upper bounds).",
              f"cube.toml: `{CUBE_SPACE.strip().replace(chr(10), ' ')}` (the cube reading of "
              "Sec. 5.1).", ""]
    text = "\n".join(lines)
    print(text)
    path = Path(args.out)
    tmp_path = path.with_suffix(path.suffix + ".tmp")
    tmp_path.write_text(text, encoding="utf-8")
    os.replace(tmp_path, path)
    from _results import write_results  # the sidecar of bench/readme_tables.py

    write_results("tune", target_rows, beside=path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
