#!/usr/bin/env python
"""Benchmark of campaigns (a script, not a timed test).

Measures in one run:

* runs/s of chain_n4 (200 steps) and of the paper's numerical controller structure
  (bench/designs/numerical_bounded.toml, 1000 steps): ``run_batch`` in-process (one
  call of the compiled ``<prefix>_run_batch``) versus a Python loop over
  ``simulate_c`` (the default build, reused) and a loop over ``simulate`` with the
  compiled rollout and a per-run initial state;
* 1 versus 2 local Dask workers (``LocalCluster(n_workers=W, threads_per_worker=1)``,
  as ``fsmc campaign --workers W``) on the same chain_n4 runs with the default chunking
  (from the cost of a run measured on the workers), interleaved rounds with the same
  runs in-process; cluster start-up, build and calibration excluded (and timed), the
  workers' idle time from Dask's task stream;
* Dask's per-task overhead (many one-step tasks on one worker, minus the in-process
  time of the same calls), against the length of a default task;
* chain_n8 (4 x 6561 rules) runs/s in-process and on 2 workers.

Medians over repeats; the targets table (PASS / FAIL) comes first and is printed. Writes
its own section ``campaign`` of bench/results.md (bench/_sections.py; the other
benchmarks keep it) and the sidecar bench/results_campaign.json (bench/_results.py) of
the README's performance table.

Usage::

    python bench/bench_campaign.py [--repeats R] [--quick]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import fsmc_sym as fs
from fsmc_sym.campaign.runner import TARGET_TASK_S, evaluate_runs, run_batch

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


def _cluster(stack: contextlib.ExitStack, W: int, design: fs.Design, runs: dict) -> dict:
    """A LocalCluster of W single-threaded workers (as ``fsmc campaign --workers W``
    starts it) with the campaign build compiled and the cost of a run measured on every
    worker: what happens before the first chunk, excluded from the timings (and timed)."""
    from distributed import Client, LocalCluster

    from fsmc_sym.campaign.runner import measure_run_cost, prepare_workers

    cl = stack.enter_context(LocalCluster(n_workers=W, threads_per_worker=1, processes=True,
                                          dashboard_address=None))
    c = stack.enter_context(Client(cl))
    t = time.perf_counter()
    prepare_workers(c, design)
    t_build = time.perf_counter() - t
    t = time.perf_counter()
    cost = measure_run_cost(c, design, runs)
    t_cal = time.perf_counter() - t
    info = c.scheduler_info()["workers"]
    env = c.run(lambda: os.environ.get("OMP_NUM_THREADS"))
    return {"client": c, "cost": cost, "build_s": t_build, "calibration_s": t_cal,
            "nthreads": sorted(w["nthreads"] for w in info.values()),
            "omp": sorted(set(map(str, env.values())))}


def _worker_cpu(c) -> float:
    """CPU seconds used so far by the worker processes of client ``c``, summed."""
    return sum(c.run(time.process_time).values())


def _timed_run(c, design: fs.Design, runs: dict) -> tuple[float, float, int, float]:
    """Wall seconds of evaluate_runs on client ``c`` (default chunking), the seconds the
    workers spent computing (Dask's task stream), the number of tasks and the CPU seconds
    of the worker processes (load-robust: waiting for a core is not counted)."""
    from distributed import get_task_stream

    cpu0 = _worker_cpu(c)
    with get_task_stream(c) as ts:
        t0 = time.perf_counter()
        evaluate_runs(design, runs, client=c)
        wall = time.perf_counter() - t0
    cpu = _worker_cpu(c) - cpu0
    recs = [r for r in ts.data if str(r.get("key", "")).startswith("_eval_chunk")]
    compute = sum(ss["stop"] - ss["start"] for r in recs for ss in r["startstops"]
                  if ss["action"] == "compute")
    return wall, compute, len(recs), cpu


def _serialization(runs: int, repeats: int = 20) -> float:
    """Seconds to serialize and deserialize (Dask's protocol) the metrics of one chunk of
    ``runs`` runs: the (runs, 11) float64 array a task returns."""
    from distributed.protocol import deserialize, serialize

    from fsmc_sym.codegen._cbatch import METRICS

    M = np.random.default_rng(0).standard_normal((max(1, runs), len(METRICS)))
    t0 = time.perf_counter()
    for _ in range(repeats):
        deserialize(*serialize(M))
    return (time.perf_counter() - t0) / repeats


def workers(design: fs.Design, K: int, counts: tuple[int, ...], repeats: int) -> dict:
    """runs/s on local clusters of each size, interleaved repeats (start-up excluded),
    with the same runs in-process (one C call) in the same rounds."""
    from fsmc_sym.campaign.runner import _chunk_size

    x0 = _x0(design, K, seed=1)
    runs = {f"x0[{j}]": x0[:, j] for j in range(design.n)}
    out: dict = {"load_start": os.getloadavg()}
    with contextlib.ExitStack() as stack:
        cls = {W: _cluster(stack, W, design, runs) for W in counts}
        times: dict = {W: [] for W in counts}
        times["local"] = []
        busy: dict = {W: [] for W in counts}
        busy["local"] = []
        for _ in range(repeats):
            for W in counts:
                wall, compute, tasks, cpu = _timed_run(cls[W]["client"], design, runs)
                times[W].append(wall)
                busy[W].append((compute, tasks, cpu))
            t0, c0 = time.perf_counter(), time.process_time()
            run_batch(design, x0=x0)
            times["local"].append(time.perf_counter() - t0)
            busy["local"].append(time.process_time() - c0)
        for W in counts:
            med = statistics.median(times[W])
            k = times[W].index(sorted(times[W])[len(times[W]) // 2])
            compute, tasks, cpu = busy[W][k]
            cs = _chunk_size(K, W, None, cls[W]["cost"])
            out[W] = K / med
            out[f"best{W}"] = K / min(times[W])
            out[f"info{W}"] = {**{k2: v for k2, v in cls[W].items() if k2 != "client"},
                               "chunk": cs, "tasks": tasks, "task_s": cs * cls[W]["cost"],
                               "idle": 1 - compute / (W * times[W][k]),
                               "cpu_per_run": cpu / K, "cores": cpu / times[W][k],
                               "overhead_per_task": (W * times[W][k] - compute) / tasks}
        out["local"] = K / statistics.median(times["local"])
        out["local_cpu_per_run"] = statistics.median(busy["local"]) / K
        out["result_serialization"] = _serialization(K // max(1, out[f"info{counts[-1]}"]
                                                            ["tasks"]))
    out["load_end"] = os.getloadavg()
    return out


def task_overhead(design: fs.Design, tasks: int, repeats: int) -> dict:
    """Per-task overhead of Dask: one-run one-step tasks on one worker."""
    from distributed import Client, LocalCluster

    from fsmc_sym.campaign.runner import prepare_workers

    x = np.linspace(-0.1, 0.1, tasks)
    X0 = np.tile(np.asarray(design.simulation.x0, dtype=float), (tasks, 1))
    X0[:, 0] = x
    run_batch(design, x0=X0[:1], steps=1)
    local = _median(lambda: [run_batch(design, x0=X0[i:i + 1], steps=1)
                             for i in range(tasks)], repeats)
    c_local = time.process_time()
    for i in range(tasks):
        run_batch(design, x0=X0[i:i + 1], steps=1)
    c_local = time.process_time() - c_local
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cl, Client(cl) as c:
        prepare_workers(c, design)
        dask = _median(lambda: evaluate_runs(design, {"x0[0]": x}, steps=1, client=c,
                                             chunk_size=1), repeats)
        # CPU time (load-robust): of this process (client and scheduler) and of the worker
        w0, c0 = _worker_cpu(c), time.process_time()
        evaluate_runs(design, {"x0[0]": x}, steps=1, client=c, chunk_size=1)
        c1, w1 = time.process_time(), _worker_cpu(c)
    return {"tasks": tasks, "dask_per_task": dask / tasks, "local_per_call": local / tasks,
            "overhead": (dask - local) / tasks, "cpu_client": (c1 - c0) / tasks,
            "cpu_worker": (w1 - w0 - c_local) / tasks}


def _rate(sec_per_run: float) -> str:
    r = 1.0 / sec_per_run
    return f"{r:,.0f}" if r >= 100 else f"{r:.3g}"


def _load(t: tuple) -> str:
    return " / ".join(f"{x:.1f}" for x in t)


def _targets(res: dict) -> list[list[str]]:
    """The targets rows (target, measured, verdict): batch vs loop, 2 vs 1 workers, Dask
    overhead per task."""
    r = res["in_process"]["chain_n4"]
    ratio = r["simulate_c"] / r["batch"]
    w, o = res["workers"], res["overhead"]
    sp, spb = w[2] / w[1], w["best2"] / w["best1"]
    i2 = w["info2"]
    frac = o["overhead"] / i2["task_s"]
    return [
        ["chain_n4 `run_batch` >= 10x a loop over `simulate_c` (runs/s)",
         f"{ratio:.0f}x ({_rate(r['batch'])} vs {_rate(r['simulate_c'])} runs/s)",
         "PASS" if ratio >= 10 else "FAIL"],
        [f"`--workers 2` >= 1.7x `--workers 1` (chain_n4, {res['worker_runs']} runs of 200 "
         "steps, LocalCluster, start-up excluded; median)",
         f"{sp:.2f}x ({w[1]:,.0f} vs {w[2]:,.0f} runs/s; best repeats {spb:.2f}x), load "
         f"average {_load(w['load_start'])} at the start",
         "PASS" if sp >= 1.7 else "FAIL"],
        ["Dask overhead per task < 2 % of a task (default chunking on 2 workers)",
         f"{o['overhead'] * 1e3:.2f} ms per task (one-step tasks) = {100 * frac:.2f} % of a "
         f"task of {i2['chunk']} runs ({i2['task_s']:.2f} s of CPU); workers idle "
         f"{100 * i2['idle']:.1f} % of the 2-worker run",
         "PASS" if frac < 0.02 else "FAIL"]]


def _table(head: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head),
            *("| " + " | ".join(r) + " |" for r in rows)]


def _workers_lines(res: dict) -> list[str]:
    w = res["workers"]
    sp, spb = w[2] / w[1], w["best2"] / w["best1"]
    i1, i2 = w["info1"], w["info2"]
    L = ["", f"## Local Dask workers (chain_n4, 200 steps, {res['worker_runs']} runs; cluster "
         "start-up excluded)", "",
         f"Default chunking, as `fsmc campaign --workers W`: the cost of a run measured on the "
         f"workers ({i2['cost'] * 1e6:.1f} µs of CPU per run; calibration "
         f"{i2['calibration_s'] * 1e3:.0f} ms, build {i2['build_s']:.2f} s, both before the "
         f"timings) gives chunks of about {TARGET_TASK_S:g} s, the same number per worker. "
         f"Worker threads: {i2['nthreads']} (OMP_NUM_THREADS={','.join(i2['omp'])}). 1 and 2 "
         f"workers and the in-process batch run in interleaved rounds; load average "
         f"{_load(w['load_start'])} at the start, {_load(w['load_end'])} at the end "
         f"(1, 5, 15 min, {os.cpu_count()} cores, shared).", "",
         *_table(["execution", "runs/s, median", "runs/s, best repeat",
                  "speed-up over 1 worker (median / best)", "chunk (runs) x tasks",
                  "workers idle (not computing)", "worker CPU µs per run",
                  "cores the workers got (CPU s / wall s)", "target >= 1.7x"],
                 [["in-process `run_batch` (one C call)", f"{w['local']:,.0f}", "", "", "", "",
                   "", "", ""],
                  ["1 worker", f"{w[1]:,.0f}", f"{w['best1']:,.0f}", "1.0x",
                   f"{i1['chunk']} x {i1['tasks']}", f"{100 * i1['idle']:.1f} %",
                   f"{i1['cpu_per_run'] * 1e6:.1f}", f"{i1['cores']:.2f}", ""],
                  ["2 workers", f"{w[2]:,.0f}", f"{w['best2']:,.0f}", f"{sp:.2f}x / {spb:.2f}x",
                   f"{i2['chunk']} x {i2['tasks']}", f"{100 * i2['idle']:.1f} %",
                   f"{i2['cpu_per_run'] * 1e6:.1f}", f"{i2['cores']:.2f}",
                   "PASS" if sp >= 1.7 else "FAIL"]]), "",
         "The speed-up is the ratio of the cores the workers got times the ratio of their CPU "
         "time per run: on a quiet machine 2 workers get 2 cores; on a loaded one they share "
         "what the other jobs leave (the last two columns are measured in the same repeat "
         "as the median). In-process the same runs take "
         f"{w['local_cpu_per_run'] * 1e6:.1f} µs of CPU per run (median); serializing and "
         f"deserializing the metrics a task returns (a (runs, 11) float64 array, Dask's "
         f"protocol) takes {w['result_serialization'] * 1e3:.2f} ms for a chunk of the "
         "2-worker run."]
    o = res["overhead"]
    L += ["", "## Dask per-task overhead", "",
          f"{o['tasks']} tasks of one run of one step on one local worker: "
          f"{o['dask_per_task'] * 1e3:.2f} ms per task, against {o['local_per_call'] * 1e3:.3f} "
          f"ms for the same call in-process: overhead {o['overhead'] * 1e3:.2f} ms per task, "
          f"{100 * o['overhead'] / i2['task_s']:.2f} % of a default task on 2 workers "
          f"({i2['chunk']} runs). CPU time per task (load-robust): "
          f"{o['cpu_client'] * 1e3:.2f} ms in this process (client and scheduler), "
          f"{o['cpu_worker'] * 1e3:.2f} ms in the worker beyond the call itself. In the "
          f"2-worker run itself: {i2['overhead_per_task'] * 1e3:.1f}"
          f" ms per task of worker time not spent computing (wall x workers - compute, over "
          f"the tasks). To keep the overhead below 2 % a task should hold at least "
          f"{o['overhead'] * 50 * 1e3:.0f} ms of work.", ""]
    return L


def _section(res: dict, elapsed: float) -> str:
    cpu = platform.processor() or platform.machine()
    L = ["# Campaign benchmark (bench/bench_campaign.py)", "",
         f"Machine: {cpu}, {os.cpu_count()} cores, shared with other jobs while measured; "
         f"Python {platform.python_version()}, numpy {np.__version__}. Run time {elapsed:.0f} "
         f"s. Medians of {res['repeats']} repeats ({res['worker_repeats']} for the workers).",
         "", *_table(["target", "measured", "verdict"], _targets(res)), "",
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
    L += _workers_lines(res)
    o = res["overhead"]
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
    res["worker_repeats"] = max(rep, 5)
    res["workers"] = workers(n4, res["worker_runs"], (1, 2), res["worker_repeats"])
    print("[3] task overhead", file=sys.stderr)
    res["overhead"] = task_overhead(n4, 100 if q else 300, rep)
    print("[4] chain_n8", file=sys.stderr)
    n8 = fs.load_design(REPO / "examples/chain_n8.toml").with_steps(100)
    tb = time.perf_counter()
    run_batch(n8, x0=_x0(n8, 1), steps=1)
    build_s = time.perf_counter() - tb
    K8 = 6 if q else 20
    t8 = _median(lambda: run_batch(n8, x0=_x0(n8, K8)), rep) / K8
    w8 = workers(n8, 4 * K8, (2,), rep)[2]
    res["chain_n8"] = {"batch": t8, "K": K8, "w2": w8, "build_s": build_s}
    text = _section(res, time.perf_counter() - t0)
    print(text)
    from _sections import write_section

    write_section(Path(args.out), "campaign", text)
    print(f"wrote {args.out}", file=sys.stderr)
    from _results import write_results

    w = res["workers"]
    write_results("campaign", _targets(res), beside=args.out,
                  notes=f"2 workers got {w['info2']['cores']:.2f} cores (1 worker "
                        f"{w['info1']['cores']:.2f}): the worker scaling needs a quiet "
                        "machine.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
