#!/usr/bin/env python
"""Benchmark of campaigns (a script, not a timed test).

Measures in one run:

* runs/s of chain_n4 (200 steps) and of the paper's numerical controller structure
  (bench/designs/numerical_bounded.toml, 1000 steps): ``run_batch`` in-process (one
  call of the compiled ``<prefix>_run_batch``) versus a Python loop over
  ``simulate_c`` (the default build, reused) and a loop over ``simulate`` with the
  compiled rollout and a per-run initial state;
* 1 versus 2 local Dask workers (``LocalCluster(n_workers=W, threads_per_worker=1)``)
  on the same chain_n4 runs (cluster start-up excluded, library already compiled);
* Dask's per-task overhead (many one-step tasks on one worker, minus the in-process
  time of the same calls);
* chain_n8 (4 x 6561 rules) runs/s in-process and on 2 workers.

Medians over repeats. Writes its own section ``campaign`` of bench/results.md
(bench/_sections.py; the other benchmarks keep it).

Usage::

    python bench/bench_campaign.py [--repeats R] [--quick]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import fsmc_sym as fs
from fsmc_sym.campaign.runner import MAX_CHUNK, evaluate_runs, run_batch

BENCH = Path(__file__).resolve().parent
REPO = BENCH.parent


def _times(fn, repeats: int) -> list[float]:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return times


def _median(fn, repeats: int) -> float:
    return statistics.median(_times(fn, repeats))


def _x0(design: fs.Design, K: int, seed: int = 0, spread: float = 0.3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.asarray(design.simulation.x0) + rng.uniform(-spread, spread, (K, design.n))


def in_process(design: fs.Design, K: int, loop_runs: int, repeats: int) -> dict:
    """Batch vs loops over simulate_c / simulate(rollout=C) (seconds per run)."""
    x0 = _x0(design, K)
    run_batch(design, x0=x0[:2])                                 # compile once
    t_batch = _median(lambda: run_batch(design, x0=x0), repeats) / K
    fs.simulate_c(design)                                        # build once
    t_simc = _median(lambda: [fs.simulate_c(design) for _ in range(loop_runs)],
                     repeats) / loop_runs
    lib = fs.load_library(fs.generate(design, fs.codegen.default_build_dir(design)))
    w0 = fs.initial_state(design)

    def loop_rollout():
        for r in range(loop_runs):
            w = w0.copy()
            w[:design.n] = x0[r]
            fs.simulate(design, rollout=lib.rollout, w0=w, backend="c")

    t_roll = _median(loop_rollout, repeats) / loop_runs
    return {"batch": t_batch, "simulate_c": t_simc, "rollout_loop": t_roll, "K": K,
            "steps": design.steps}


def _warm(client, design: fs.Design) -> None:
    """Compile and load the campaign build on every worker (excluded from the timings)."""
    from fsmc_sym.campaign.runner import prepare_workers

    prepare_workers(client, design)


def workers(design: fs.Design, K: int, counts: tuple[int, ...], repeats: int,
            chunk: int) -> dict:
    """runs/s on local clusters of each size (start-up excluded)."""
    from distributed import Client, LocalCluster

    x0 = _x0(design, K, seed=1)
    runs = {f"x0[{j}]": x0[:, j] for j in range(design.n)}
    out = {}
    for W in counts:
        with LocalCluster(n_workers=W, threads_per_worker=1, processes=True,
                          dashboard_address=None) as cl, Client(cl) as c:
            _warm(c, design)
            ts = _times(lambda c=c: evaluate_runs(design, runs, client=c, chunk_size=chunk),
                        repeats)
            out[W] = K / statistics.median(ts)
            out[f"best{W}"] = K / min(ts)
    return out


def task_overhead(design: fs.Design, tasks: int, repeats: int) -> dict:
    """Per-task overhead of Dask: one-run one-step tasks on one worker."""
    from distributed import Client, LocalCluster

    x = np.linspace(-0.1, 0.1, tasks)
    X0 = np.tile(np.asarray(design.simulation.x0, dtype=float), (tasks, 1))
    X0[:, 0] = x
    run_batch(design, x0=X0[:1], steps=1)
    local = _median(lambda: [run_batch(design, x0=X0[i:i + 1], steps=1)
                             for i in range(tasks)], repeats)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cl, Client(cl) as c:
        _warm(c, design)
        dask = _median(lambda: evaluate_runs(design, {"x0[0]": x}, steps=1, client=c,
                                             chunk_size=1), repeats)
    return {"tasks": tasks, "dask_per_task": dask / tasks, "local_per_call": local / tasks,
            "overhead": (dask - local) / tasks}


def _rate(sec_per_run: float) -> str:
    r = 1.0 / sec_per_run
    return f"{r:,.0f}" if r >= 100 else f"{r:.3g}"


def _section(res: dict, elapsed: float) -> str:
    cpu = platform.processor() or platform.machine()
    L = ["# Campaign benchmark (bench/bench_campaign.py)", "",
         f"Machine: {cpu}, {os.cpu_count()} cores, shared with other jobs while measured; "
         f"Python {platform.python_version()}, numpy {np.__version__}. Run time {elapsed:.0f} "
         f"s. Medians of {res['repeats']} repeats.", "",
         "## In-process: batch versus Python loops (runs per second)", "",
         "| design | steps/run | `run_batch` (K runs, one C call) | loop over `simulate_c` | "
         "loop over `simulate(rollout=C, w0)` | batch / simulate_c loop | target >= 10x |",
         "|---|---|---|---|---|---|---|"]
    for name, r in res["in_process"].items():
        ratio = r["simulate_c"] / r["batch"]
        L.append(f"| {name} | {r['steps']} | {_rate(r['batch'])} (K={r['K']}) | "
                 f"{_rate(r['simulate_c'])} | {_rate(r['rollout_loop'])} | {ratio:.0f}x "
                 f"(vs rollout loop {r['rollout_loop'] / r['batch']:.1f}x) | "
                 f"{'PASS' if ratio >= 10 else 'FAIL'} |")
    w = res["workers"]
    sp, spb = w[2] / w[1], w["best2"] / w["best1"]
    L += ["", f"## Local Dask workers (chain_n4, 200 steps, {res['worker_runs']} runs; cluster "
          "start-up excluded)", "",
          "| workers | runs/s, median | runs/s, best repeat | speed-up (median / best) | "
          "target >= 1.7x |", "|---|---|---|---|---|",
          f"| 1 | {w[1]:,.0f} | {w['best1']:,.0f} | 1.0x | |",
          f"| 2 | {w[2]:,.0f} | {w['best2']:,.0f} | {sp:.2f}x / {spb:.2f}x | "
          f"{'PASS' if sp >= 1.7 else 'FAIL'} (median) |"]
    o = res["overhead"]
    L += ["", "## Dask per-task overhead", "",
          f"{o['tasks']} tasks of one run of one step on one local worker: "
          f"{o['dask_per_task'] * 1e3:.2f} ms per task, against {o['local_per_call'] * 1e3:.3f} "
          f"ms for the same call in-process: overhead {o['overhead'] * 1e3:.2f} ms per task. To "
          f"keep it below 2 % a chunk should hold at least {o['overhead'] * 50 * 1e3:.0f} ms "
          f"of work (default chunking: 8 chunks per worker, at most {MAX_CHUNK} runs each).",
          ""]
    n8 = res["chain_n8"]
    chunk_s = 100 * n8["batch"]
    L += ["## chain_n8 (4 x 6561 rules, MX)", "",
          "| execution | runs/s (100 steps) | s per run | speed-up |", "|---|---|---|---|",
          f"| in-process batch (K={n8['K']}) | {1 / n8['batch']:.3g} | {n8['batch']:.3g} | "
          "1.0x |",
          f"| 2 local workers ({4 * n8['K']} runs) | {n8['w2']:.3g} | {1 / n8['w2']:.3g} | "
          f"{n8['w2'] * n8['batch']:.2f}x |", "",
          f"Campaign build of chain_n8 (fresh cache): generated and compiled in "
          f"{n8['build_s']:.1f} s. At {n8['batch'] * 1e3:.1f} ms per run a 10^5-run study "
          f"takes {1e5 * n8['batch'] / 3600:.2f} h on one core; a chunk of 100 runs is "
          f"{chunk_s:.2f} s of work against {o['overhead'] * 1e3:.1f} ms of task overhead "
          f"({100 * o['overhead'] / chunk_s:.1f} %): this is where more cores "
          "(`--scheduler`) pay.", "",
          "Notes: the `simulate_c` loop repeats the build check (design hash, manifest, file "
          "hashes) and the Python post-processing of each run, as a user's loop would; the "
          "rollout loop calls the compiled rollout directly with a per-run w0. The batch "
          "also computes the metrics in C and checks divergence at every step."]
    return "\n".join(L)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="fewer runs")
    ap.add_argument("--out", default=str(BENCH / "results.md"))
    args = ap.parse_args(argv)
    import tempfile

    # a fresh build cache: compile times are measured, and workers compile from source
    cache = tempfile.mkdtemp(prefix="fsmc_bench_cache_")
    os.environ["FSMC_CACHE"] = cache
    try:
        return _run(args)
    finally:
        import shutil

        shutil.rmtree(cache, ignore_errors=True)


def _run(args: argparse.Namespace) -> int:
    rep = max(1, args.repeats)
    q = args.quick
    t0 = time.perf_counter()
    n4 = fs.load_design(REPO / "examples/chain_n4.toml")
    nb = fs.load_design(BENCH / "designs/numerical_bounded.toml")
    res: dict = {"repeats": rep, "in_process": {}}
    print("[1] in-process", file=sys.stderr)
    res["in_process"]["chain_n4"] = in_process(n4, 2000 if q else 10000, 50 if q else 200, rep)
    res["in_process"]["numerical_bounded"] = in_process(nb, 500 if q else 2000,
                                                        20 if q else 50, rep)
    print("[2] workers", file=sys.stderr)
    res["worker_runs"] = 20000 if q else 60000
    res["workers"] = workers(n4, res["worker_runs"], (1, 2), max(rep, 5), 2500)
    print("[3] task overhead", file=sys.stderr)
    res["overhead"] = task_overhead(n4, 100 if q else 300, rep)
    print("[4] chain_n8", file=sys.stderr)
    n8 = fs.load_design(REPO / "examples/chain_n8.toml").with_steps(100)
    tb = time.perf_counter()
    run_batch(n8, x0=_x0(n8, 1), steps=1)
    build_s = time.perf_counter() - tb
    K8 = 6 if q else 20
    t8 = _median(lambda: run_batch(n8, x0=_x0(n8, K8)), rep) / K8
    w8 = workers(n8, 4 * K8, (2,), rep, max(1, K8 // 2))[2]
    res["chain_n8"] = {"batch": t8, "K": K8, "w2": w8, "build_s": build_s}
    text = _section(res, time.perf_counter() - t0)
    print(text)
    from _sections import write_section

    write_section(Path(args.out), "campaign", text)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
