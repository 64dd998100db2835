#!/usr/bin/env python
"""Cost of designs at and beyond the size limits of fsmc_sym.base.limits (a script, not a test).

For chain designs of growing size (m subsystems x relative degree r, n = m r states,
m 3^n rules in all) it measures, each in a fresh process, the time to validate the
design, to simulate 20 steps on the CasADi VM, and the peak memory (max RSS). Sizes
beyond the limits are built with the limits switched off (``--beyond``), to show why
they are there. Prints a Markdown table.

``--maxima`` runs the command line at each documented maximum of the work a design
file or a flag can ask for (the stored trajectory of ``simulate``, the samples of
``verify``, budget x samples of ``tune``, the campaign work) in a fresh process and
prints its wall time and peak memory: each must stay within 60 s and 2 GB.

Usage::

    python bench/bench_limits.py [--beyond]
    python bench/bench_limits.py --maxima
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

CHILD = r"""
import json, resource, sys, time
sys.path.insert(0, "tests")
from fsmc_sym.base import limits
if sys.argv[3] == "1":      # --beyond: measure what the limits refuse
    limits.check_plant = lambda n, m: None
    limits.check_raw = lambda raw: None
import fsmc_sym
from conftest import make_small_design_dict
m, r = int(sys.argv[1]), int(sys.argv[2])
raw = make_small_design_dict(order=r, steps=20)
raw["plant"]["options"] = {"subsystems": m, "order": r, "coupling": 0.2}
raw["simulation"]["x0"] = [0.2] * (m * r)
raw["subsystems"] = [dict(raw["subsystems"][0], C=[0.5] * (r - 1) + [1.0], a=[0.01] * r)
                     for _ in range(m)]
t = time.perf_counter(); d = fsmc_sym.design_from_dict(raw); t_design = time.perf_counter() - t
t = time.perf_counter(); fsmc_sym.simulate(d); t_sim = time.perf_counter() - t
print(json.dumps({"design_s": t_design, "simulate_s": t_sim,
                  "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""

SIZES = [(2, 2), (4, 2), (8, 1), (3, 3), (9, 1), (5, 2)]


def bench_one(what: str) -> None:
    """``file``: parse time of a design file with a full G at MAX_FULL_G_RULES;
    ``codegen`` / ``codegen_beyond``: C code of a rollout of MAX_CODEGEN_STEPS (5x) steps."""
    import resource
    import tempfile
    import time
    import tomllib

    sys.path.insert(0, "tests")
    from fsmc_sym.base import limits

    def rss() -> float:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    if what == "file":
        M = limits.MAX_FULL_G_RULES
        row = "[" + ", ".join(["0.123456789012345"] * M) + "]"
        text = "G = [\n" + ",\n".join([row] * M) + "]\n"
        t = time.perf_counter()
        tomllib.loads(text)
        print(f"- a full {M} x {M} G (17 digits): {len(text) / 2 ** 20:.1f} MiB of TOML, parsed "
              f"in {time.perf_counter() - t:.2f} s, max RSS {rss():.0f} MB (MAX_FILE_BYTES = "
              f"{limits.MAX_FILE_BYTES / 2 ** 20:.0f} MiB)")
        return
    from conftest import make_small_design

    import fsmc_sym

    if what == "codegen_beyond":
        limits.MAX_CODEGEN_STEPS *= 5
    N = limits.MAX_CODEGEN_STEPS
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        b = fsmc_sym.generate(make_small_design(steps=N), d, compile=True)
        print(f"- codegen of a {N}-step rollout (small design): {b.code_bytes / 1e6:.2f} MB "
              f"of C, generated and compiled in {time.perf_counter() - t:.1f} s, max RSS "
              f"{rss():.0f} MB{' (beyond the limit)' if what == 'codegen_beyond' else ''}")


def _maxima_cases(tmp: str) -> list[tuple[str, list[str]]]:
    """(what, fsmc arguments) at each documented maximum."""
    from pathlib import Path

    import fsmc_sym
    from fsmc_sym.base import limits

    valid = Path("tests/hostile/valid.toml").read_text(encoding="utf-8")
    d = fsmc_sym.load_design("tests/hostile/valid.toml")
    nw = 2 * d.n + sum(1 + s.fuzzy.n_rules for s in d.subsystems)
    top = limits.MAX_TRAJECTORY_VALUES // nw
    ver = Path(tmp, "samples.toml")
    ver.write_text(valid.replace("[fuzzy]", f"[verification]\nsamples = {limits.MAX_SAMPLES}"
                                            f"\n\n[fuzzy]"), encoding="utf-8")
    budget = 25
    p = fsmc_sym.load_design("examples/paper_numerical.toml")
    per_run = p.steps * (sum(s.fuzzy.n_rules for s in p.subsystems) + p.n)
    tsamples = min(limits.MAX_TUNE_RUNS, limits.MAX_CAMPAIGN_WORK // per_run) // budget
    budget = min(limits.MAX_TUNE_RUNS, limits.MAX_CAMPAIGN_WORK // per_run) // \
        limits.MAX_TUNE_SAMPLES if tsamples > limits.MAX_TUNE_SAMPLES else budget
    tsamples = min(tsamples, limits.MAX_TUNE_SAMPLES)
    tune = Path(tmp, "tune.toml")
    tune.write_text(Path("examples/paper_numerical.toml").read_text(encoding="utf-8")
                    + f"\n[tune]\nsamples = {tsamples}\nk1 = [0.1, 2.0]\n",
                    encoding="utf-8")
    c = fsmc_sym.load_design("examples/campaign_chain_n4.toml")
    steps = 200
    runs = limits.MAX_CAMPAIGN_WORK // (steps * (sum(s.fuzzy.n_rules for s in c.subsystems)
                                                 + c.n))
    return [
        (f"simulate --steps {top} (MAX_TRAJECTORY_VALUES / {nw})",
         ["simulate", "tests/hostile/valid.toml", "--steps", str(top), "--out",
          f"{tmp}/sim"]),
        (f"verify, samples = MAX_SAMPLES = {limits.MAX_SAMPLES}",
         ["verify", str(ver)]),
        (f"tune --budget {budget}, samples {tsamples} (MAX_TUNE_RUNS, MAX_CAMPAIGN_WORK)",
         ["tune", str(tune), "--budget", str(budget), "--out", f"{tmp}/tune"]),
        (f"campaign chain_n4, {runs} runs x {steps} steps (MAX_CAMPAIGN_WORK)",
         ["campaign", "examples/campaign_chain_n4.toml", "--samples", str(runs), "--steps",
          str(steps), "--out", f"{tmp}/camp", "--quiet"]),
    ]


def maxima() -> None:
    """Wall time and peak memory of the command line at each documented maximum."""
    import os
    import tempfile
    import time

    print("| case | exit | wall [s] | max RSS [MB] |")
    print("|---|---|---|---|")
    with tempfile.TemporaryDirectory(prefix="fsmc-maxima-") as tmp:
        for what, argv in _maxima_cases(tmp):
            t0 = time.perf_counter()
            proc = subprocess.Popen([sys.executable, "-m", "fsmc_cli", *argv],
                                    stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
            _pid, status, ru = os.wait4(proc.pid, 0)
            wall = time.perf_counter() - t0
            err = proc.stderr.read().decode(errors="replace").strip().splitlines()
            proc.stderr.close()
            code = os.waitstatus_to_exitcode(status)
            note = f" ({err[-1][:80]})" if code not in (0, 1) and err else ""
            print(f"| {what} | {code}{note} | {wall:.1f} | {ru.ru_maxrss / 1024:.0f} |",
                  flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--beyond", action="store_true", help="also sizes beyond the limits")
    ap.add_argument("--maxima", action="store_true",
                    help="time and memory of the command line at the documented maxima")
    ap.add_argument("--only", choices=("file", "codegen", "codegen_beyond"),
                    help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.maxima:
        maxima()
        return
    if args.only:
        bench_one(args.only)
        return
    from fsmc_sym.base import limits


    print("| m x r | n | rules (m 3^n) | within limits | validate [s] | simulate 20 steps [s] "
          "| max RSS [MB] |")
    print("|---|---|---|---|---|---|---|")
    for m, r in SIZES:
        n = m * r
        total = m * 3 ** n
        ok = n <= limits.MAX_STATES and total <= limits.MAX_TOTAL_RULES
        if not ok and not args.beyond:
            print(f"| {m} x {r} | {n} | {total} | no | (refused) | | |")
            continue
        proc = subprocess.run([sys.executable, "-c", CHILD, str(m), str(r),
                               "0" if ok else "1"], capture_output=True, text=True,
                              timeout=1800)
        if proc.returncode != 0:
            print(f"| {m} x {r} | {n} | {total} | {'yes' if ok else 'no'} | failed: "
                  f"{proc.stderr.strip().splitlines()[-1]} | | |")
            continue
        res = json.loads(proc.stdout.strip().splitlines()[-1])
        print(f"| {m} x {r} | {n} | {total} | {'yes' if ok else 'no'} | "
              f"{res['design_s']:.3f} | {res['simulate_s']:.2f} | {res['rss_mb']:.0f} |",
              flush=True)
    print()
    for what in ("file", "codegen", "codegen_beyond"):   # each in a fresh process (max RSS)
        proc = subprocess.run([sys.executable, __file__, "--only", what], capture_output=True,
                              text=True, timeout=1800)
        print(proc.stdout.strip() or proc.stderr.strip().splitlines()[-1])


if __name__ == "__main__":
    main()
