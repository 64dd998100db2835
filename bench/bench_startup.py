#!/usr/bin/env python
"""Start-up time of the ``fsmc`` command line (issue 21 item 3; a script, not a test).

Measures, each as a fresh process run ``--runs`` times, interleaved (median, and the
fastest run):

* ``fsmc --help`` (target: at most 0.3 s wall),
* ``fsmc verify examples/paper_numerical.toml`` (target: at most 1.0 s wall), as it runs
  (a helper process imports Clarabel and scipy.sparse and solves the Lemma 2 SDPs
  meanwhile, :mod:`fsmc_cli._helper`), and the same with ``FSMC_HELPER=0`` (everything in one
  process, one thing after the other) for comparison,

with the wall time and the CPU time (user + system, from ``os.wait4``: the command and
its helper process together) of each run, and the 1-minute load average before each run.
On a shared machine the wall time includes waiting for a core, so the CPU times are
printed beside it.

Then the breakdown of ``fsmc verify``:

* CPU per process: the command's own process and its helper (``os.times`` at the
  command's exit); on two idle cores the wall time is at least the larger of the two;
* imports: ``python -X importtime`` of the command with ``FSMC_HELPER=0`` (one process,
  so one import tree), the import time by top-level package (the sum of the packages'
  own import times, so nothing is counted twice), and which of them the command's own
  process does not import when the helper runs;
* checks: in fresh processes that first import every module the command uses (that CPU
  time is the "imports" row), ``fsmc verify`` run in-process with ``FSMC_HELPER=0``, the
  CPU time of each check (``verification._guard`` by check name), of the simulation,
  the Omega samples, the gain synthesis and the hint certification, medians over the
  runs.

Every run keeps its bytecode in a private folder of the temporary directory
(``PYTHONPYCACHEPREFIX``, filled by the warm-up runs), as an installed package would in
its ``__pycache__`` (also when ``PYTHONDONTWRITEBYTECODE`` is set in the calling shell).

Prints Markdown and writes it to bench/results_startup.md (atomically).

Usage::

    python bench/bench_startup.py [--runs 5] [--out bench/results_startup.md] [--compare DIR]

``--compare DIR`` times the same commands with the code of another checkout (e.g. the
main branch before this change) side by side, runs interleaved.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

BENCH = Path(__file__).resolve().parent
REPO = BENCH.parent
sys.path.insert(0, str(REPO))

from fsmc_sym.base._io import atomic_write_text  # noqa: E402  (after the path set-up)

DESIGN = "examples/paper_numerical.toml"

#: The commands timed: label, arguments, extra environment, target (s, wall; None: no
#: target, for comparison) and the exit codes they may end with (verify exits 1 for NOT
#: VERIFIED: the paper's design is not verified).
COMMANDS = (("fsmc --help", ["--help"], {}, 0.3, (0,)),
            (f"fsmc verify {DESIGN}", ["verify", DESIGN], {}, 1.0, (0, 1)),
            (f"FSMC_HELPER=0 fsmc verify {DESIGN}", ["verify", DESIGN], {"FSMC_HELPER": "0"},
             None, (0, 1)),
            (f"fsmc simulate {DESIGN} --out DIR (CSV and the 8 figures of the quick start)",
             ["simulate", DESIGN, "--out",
              str(Path(tempfile.gettempdir()) / f"fsmc-bench-simulate-{os.getuid()}")],
             {}, None, (0,)))


@dataclass(frozen=True)
class Timing:
    """Wall and CPU seconds of the runs of one command, and the load before each."""

    wall: tuple[float, ...]
    cpu: tuple[float, ...]
    load: tuple[float, ...] = ()

    @property
    def wall_median(self) -> float:
        """Median wall time (s)."""
        return statistics.median(self.wall)

    @property
    def cpu_median(self) -> float:
        """Median CPU time, user + system (s)."""
        return statistics.median(self.cpu)


def _fsmc() -> list[str]:
    """The ``fsmc`` entry point of this environment, else ``python -m fsmc_cli``."""
    exe = shutil.which("fsmc")
    return [exe] if exe else [sys.executable, "-m", "fsmc_cli"]


#: Where the runs keep their bytecode (PYTHONPYCACHEPREFIX): out of the checkouts.
_PYCACHE = Path(tempfile.gettempdir()) / f"fsmc-bench-pycache-{os.getuid()}"


def _env(root: Path, extra: dict[str, str] | None = None) -> dict[str, str]:
    """The environment of the runs: the checkout ``root`` first on the path; bytecode
    caching on, as for an installed package (PYTHONDONTWRITEBYTECODE would make every run
    compile the project's modules again), in :data:`_PYCACHE` (the warm-up runs fill it)."""
    old = os.environ.get("PYTHONPATH")
    _PYCACHE.mkdir(mode=0o700, exist_ok=True)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(root), *filter(None, [old])]),
               PYTHONPYCACHEPREFIX=str(_PYCACHE), **(extra or {}))
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    return env


def _run_once(cmd: list[str], ok: tuple[int, ...], root: Path,
              extra: dict[str, str] | None = None) -> tuple[float, float]:
    """(wall s, CPU s) of one run of ``cmd`` with the code of ``root`` (output discarded);
    the CPU time includes the processes it waited for (its helper)."""
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=REPO, env=_env(root, extra), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    _, status, ru = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t
    proc.returncode = os.waitstatus_to_exitcode(status)
    err = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
    if proc.stderr:
        proc.stderr.close()
    if proc.returncode not in ok:
        raise SystemExit(f"{' '.join(cmd)} exited {proc.returncode}: {err.strip()[-500:]}")
    return wall, ru.ru_utime + ru.ru_stime


#: Reference runs: the interpreter alone, the imports of what ``fsmc verify`` needs
#: (Clarabel and scipy.sparse for the Lemma 2 SDPs), and cvxpy's, which they no longer need.
REFERENCES = ("pass", "import numpy, casadi", "import numpy, scipy.sparse, clarabel",
              "import cvxpy")


def time_python(code: str, runs: int) -> Timing:
    """``runs`` fresh runs of ``python -c code`` after one warm-up run."""
    cmd = [sys.executable, "-c", code]
    _run_once(cmd, (0,), REPO)
    res = [_run_once(cmd, (0,), REPO) for _ in range(runs)]
    return Timing(tuple(w for w, _ in res), tuple(c for _, c in res))


def time_commands(runs: int, roots: tuple[Path, ...]) -> dict[tuple[str, Path], Timing]:
    """``runs`` fresh runs of every command of :data:`COMMANDS` per checkout in ``roots``,
    interleaved (one run of each in turn), after one warm-up run each (file and bytecode
    caches)."""
    for _, args, extra, _, ok in COMMANDS:
        for root in roots:
            _run_once([*_fsmc(), *args], ok, root, extra)
    res: dict[tuple[str, Path], list[tuple[float, float, float]]] = defaultdict(list)
    for _ in range(runs):
        for label, args, extra, _, ok in COMMANDS:
            for root in roots:
                load = os.getloadavg()[0]
                res[label, root].append((*_run_once([*_fsmc(), *args], ok, root, extra), load))
    return {k: Timing(tuple(w for w, _, _ in v), tuple(c for _, c, _ in v),
                      tuple(x for _, _, x in v)) for k, v in res.items()}


_IMPORT_RE = re.compile(r"^import time:\s+(\d+) \|\s+(\d+) \|( *)(\S+)")

#: ``fsmc <args>`` as the console script runs it, printing at the exit of the command's
#: own process its CPU times (self, and the helper it waited for) and its top-level modules.
_SPLIT = r"""
import atexit, json, os, sys
pid = os.getpid()
def _report():
    if os.getpid() == pid:
        t = os.times()
        print("SPLIT " + json.dumps({"self": t.user + t.system,
                                     "helper": t.children_user + t.children_system,
                                     "modules": sorted({m.split(".")[0] for m in sys.modules})}),
              file=sys.stderr)
atexit.register(_report)
sys.argv = ["fsmc", *sys.argv[1:]]
from fsmc_cli._entry import run
run(drop_working_folder=True)
"""


def import_times(args: list[str], ok: tuple[int, ...]) -> tuple[dict[str, float], float]:
    """Own import time (s) summed by top-level package, and the wall time of that run
    (``FSMC_HELPER=0``: one process, one import tree)."""
    cmd = [sys.executable, "-X", "importtime", "-c",
           "import sys; from fsmc_cli.cli import main; sys.exit(main(sys.argv[1:]))", *args]
    t = time.perf_counter()
    out = subprocess.run(cmd, cwd=REPO, env=_env(REPO, {"FSMC_HELPER": "0"}),
                         capture_output=True, text=True, timeout=600)
    wall = time.perf_counter() - t
    if out.returncode not in ok:
        raise SystemExit(f"importtime run exited {out.returncode}: {out.stderr[-500:]}")
    per: dict[str, float] = defaultdict(float)
    for ln in out.stderr.splitlines():
        m = _IMPORT_RE.match(ln)
        if m:
            per[m.group(4).split(".")[0]] += int(m.group(1)) / 1e6
    return dict(per), wall


def process_split(args: list[str], runs: int) -> tuple[dict[str, float], set[str]]:
    """Median CPU (s) of the command's own process and of its helper over ``runs`` runs,
    and the top-level modules the command's own process imported."""
    rows, mods = [], set()
    for _ in range(runs):
        out = subprocess.run([sys.executable, "-c", _SPLIT, *args], cwd=REPO, env=_env(REPO),
                             capture_output=True, text=True, timeout=600)
        line = [ln for ln in out.stderr.splitlines() if ln.startswith("SPLIT ")]
        if not line:
            raise SystemExit(f"split run printed no SPLIT line: {out.stderr[-500:]}")
        doc = json.loads(line[-1][len("SPLIT "):])
        rows.append(doc)
        mods = set(doc["modules"])
    return ({k: statistics.median(r[k] for r in rows) for k in ("self", "helper")}, mods)


#: What ``fsmc verify`` imports, imported first by the breakdown worker (its "imports").
_VERIFY_MODULES = ("numpy", "casadi", "flint", "scipy.sparse", "clarabel", "verification",
                   "verification.lmi",
                   "verification.polynomials", "verification.certificate",
                   "verification.assumptions", "verification.gains",
                   "verification.approximation", "verification.closed_loop",
                   "verification.structure", "verification.reaching", "verification._exact",
                   "fsmc_sym.model.loop", "fsmc_sym.design.schema", "fsmc_cli.cli")


#: The part of verify that runs in the helper process (Clarabel, formulated directly).
_SDP_STAGE = "lemma2: the SDPs (Clarabel, direct)"
#: Names of the breakdown rows that are check names (of the JSON) with more to say.
_LABELS = {"lemma2": "lemma2: exact certificates and verdict"}


def _timed(times: dict[str, float], label: str, fn):
    """``fn`` adding its CPU time to ``times[label]``."""
    def wrapped(*a, **k):
        t = time.process_time()
        try:
            return fn(*a, **k)
        finally:
            times[label] = times.get(label, 0.0) + time.process_time() - t
    return wrapped


def _worker(design: str) -> int:
    """``--worker``: import what verify uses, then run it in-process (``FSMC_HELPER=0``)
    with every check timed; print the CPU times as JSON."""
    import contextlib
    import importlib
    import io

    os.environ["FSMC_HELPER"] = "0"
    t0 = time.process_time()
    for name in _VERIFY_MODULES:
        importlib.import_module(name)
    imports = time.process_time() - t0
    import fsmc_sym.design.schema as schema
    import fsmc_sym.model.loop as loop
    import verification
    import verification.certificate as cert
    import verification.gains as gains
    from fsmc_cli.cli import main

    times: dict[str, float] = {}
    guard = verification._guard
    verification._guard = lambda name, title, sub, fn: _timed(times, name, guard)(
        name, title, sub, fn)
    verification._omega_samples = _timed(times, "Omega samples (11)",
                                         verification._omega_samples)
    cert.certify_hints = _timed(times, "hint certification (point certificate of the "
                                       "hinted design)", cert.certify_hints)
    gains.synthesize_gains = _timed(times, "gain synthesis (hints)", gains.synthesize_gains)
    loop.simulate = _timed(times, "simulation (VM, the design's steps)", loop.simulate)
    schema.load_design = _timed(times, "load_design", schema.load_design)
    verification._lemma2_stages = _timed(times, _SDP_STAGE, verification._lemma2_stages)
    verification.verify = _timed(times, "verify (all)", verification.verify)
    t1 = time.process_time()
    with contextlib.redirect_stdout(io.StringIO()):
        rc = main(["verify", design])
    print(json.dumps({"imports": imports, "main": time.process_time() - t1, "rc": rc,
                      "times": times}))
    return 0


def check_breakdown(runs: int) -> dict[str, float]:
    """Median CPU (s) per row of the breakdown over ``runs`` fresh worker processes."""
    docs = []
    for _ in range(runs):
        out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--worker",
                              DESIGN], cwd=REPO, env=_env(REPO), capture_output=True,
                             text=True, timeout=600)
        if out.returncode != 0:
            raise SystemExit(f"breakdown worker exited {out.returncode}: {out.stderr[-500:]}")
        docs.append(json.loads(out.stdout.splitlines()[-1]))
    rows: dict[str, list[float]] = defaultdict(list)
    for d in docs:
        rows["imports (every module verify uses)"].append(d["imports"])
        for k, v in d["times"].items():
            rows[_LABELS.get(k, k)].append(v)
        named = sum(v for k, v in d["times"].items() if k not in ("verify (all)",
                                                                  "load_design"))
        rows["rest of verify (exact values, result)"].append(d["times"]["verify (all)"]
                                                             - named)
        rows["command around verify (arguments, table)"].append(
            d["main"] - d["times"]["verify (all)"] - d["times"].get("load_design", 0.0))
    return {k: statistics.median(v) for k, v in rows.items()}


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for ln in Path("/proc/cpuinfo").read_text().splitlines():
            if ln.startswith("model name"):
                cpu = ln.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores; Python {platform.python_version()}"


def _loaded(*loads: float) -> list[str]:
    """A warning line when the machine was loaded (load average >= 0.5 per core)."""
    cores = os.cpu_count() or 1
    if max(loads) < 0.5 * cores:
        return []
    return [f"**This run was on a loaded machine** (load average up to {max(loads):.1f} on "
            f"{cores} cores): its wall times are not those of a quiet machine, which the "
            "targets are about; rerun the script on a quiet machine to judge them.", ""]


def _commit(root: Path) -> str:
    """The short commit of the checkout ``root`` (``?`` when git cannot say)."""
    out = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"],
                         capture_output=True, text=True)
    return out.stdout.strip() or "?"


def _table(head: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head),
            *("| " + " | ".join(r) + " |" for r in rows)]


def _measured(t: Timing) -> str:
    load = (f"; load {min(t.load):.1f} to {max(t.load):.1f}" if t.load else "")
    return (f"wall median {t.wall_median:.3f} s (fastest {min(t.wall):.3f} s), CPU median "
            f"{t.cpu_median:.3f} s (fastest {min(t.cpu):.3f} s), {len(t.wall)} runs{load}")


def _target_row(label: str, t: Timing, target: float) -> list[str]:
    """The row of one command in the targets table."""
    verdict = "PASS" if t.wall_median <= target else (
        "FAIL (wall; CPU within the target)" if t.cpu_median <= target else "FAIL")
    return [f"`{label}` <= {target:g} s wall", _measured(t), verdict]


def _imports_section(imports: dict[str, float], wall_imp: float, own: set[str]) -> list[str]:
    """The import table of verify (FSMC_HELPER=0) and where each package is imported."""
    total = sum(imports.values())
    top = sorted(imports.items(), key=lambda kv: -kv[1])[:14]
    return [f"Imports of `fsmc verify {DESIGN}` with `FSMC_HELPER=0` (one process) under "
            f"`python -X importtime` (one run, wall {wall_imp:.2f} s): they take {total:.2f} s "
            f"= {100 * total / wall_imp:.0f} % of it. The last column says which process "
            "imports the package when the helper runs (the default).", "",
            *_table(["top-level package", "own import time s", "share of the imports",
                     "imported by (with the helper)"],
                    [[f"`{k}`", f"{v:.3f}", f"{100 * v / total:.0f} %",
                      "the command" if k in own else "the helper only"] for k, v in top])]


def _breakdown_section(split: dict[str, float], checks: dict[str, float], runs: int
                       ) -> list[str]:
    """The per-process CPU and the per-check CPU tables."""
    bound = max(split.values())
    rows = sorted(checks.items(), key=lambda kv: -kv[1])
    return [f"CPU per process of `fsmc verify {DESIGN}` (medians of {runs} runs): the "
            f"command's own process {split['self']:.3f} s, its helper (Clarabel import and the "
            f"Lemma 2 SDPs) {split['helper']:.3f} s. They run at the same time, so on two idle "
            f"cores the wall time is at least {bound:.3f} s (plus the waits of one for the "
            "other).", "",
            f"CPU of each part of the work, in fresh processes that first import every module "
            f"verify uses, then run it in-process with `FSMC_HELPER=0` (medians of {runs} "
            "runs; the check names are those of the JSON):", "",
            *_table(["part", "CPU s", "with the helper, runs in"],
                    [[k, f"{v:.3f}", _where(k)] for k, v in rows])]


def _where(row: str) -> str:
    """Which process runs a row of the breakdown when the helper runs."""
    if row == _SDP_STAGE:
        return "the helper"
    if row.startswith("imports"):
        return "both (scipy and clarabel: the helper only)"
    return "the command" if row != "verify (all)" else "both"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=5, help="runs per command (median)")
    ap.add_argument("--out", default=str(BENCH / "results_startup.md"), help="markdown file")
    ap.add_argument("--compare", metavar="DIR",
                    help="another checkout (e.g. the main branch) timed side by side")
    ap.add_argument("--worker", metavar="DESIGN", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        return _worker(args.worker)
    other = Path(args.compare).resolve() if args.compare else None
    roots = (REPO,) if other is None else (REPO, other)
    runs = max(1, min(args.runs, 50))
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    print("[startup] timing the commands", file=sys.stderr)
    times = time_commands(runs, roots)
    rows = [_target_row(label, times[label, REPO], target)
            for label, _, _, target, _ in COMMANDS if target is not None]
    every = [[f"`{label}`", _measured(times[label, REPO])] for label, *_ in COMMANDS]
    cmp_rows = [] if other is None else [
        [f"`{label}`", _measured(times[label, REPO]), _measured(times[label, other])]
        for label, *_ in COMMANDS]
    print("[startup] breakdown", file=sys.stderr)
    split, own = process_split(["verify", DESIGN], runs)
    imports, wall_imp = import_times(["verify", DESIGN], (0, 1))
    checks = check_breakdown(runs)
    ref = [[f"`python -c {code!r}`", _measured(time_python(code, runs))]
           for code in REFERENCES]
    cmp = [] if other is None else [
        f"Side by side (interleaved runs) with `{other}` (commit {_commit(other)}; this "
        f"checkout: commit {_commit(REPO)}):", "",
        *_table(["command", "this checkout", str(other)], cmp_rows), ""]
    load1 = os.getloadavg()
    md = ["# fsmc start-up time (bench/bench_startup.py)", "",
          f"Machine: {_machine()}; `{' '.join(_fsmc())}`. Run time {time.perf_counter() - t0:.0f}"
          f" s. Load average {load0[0]:.1f} at the start and {load1[0]:.1f} at the end on "
          f"{os.cpu_count()} cores (and before each run, in the rows): on a shared, loaded "
          "machine the wall time includes waiting for a core, so the CPU time (user + system "
          "of the command and its helper process) is given beside it.", "",
          *_loaded(load0[0], load1[0]),
          *_table(["target", "measured", "verdict"], rows), "",
          "Every command timed (fresh processes, interleaved; `FSMC_HELPER=0`: no helper "
          "process, the same work one thing after the other):", "",
          *_table(["command", "measured"], every), "",
          "For reference, the bare interpreter and the packages verify needs (fresh processes):",
          "", *_table(["command", "measured"], ref), "", *cmp,
          *_breakdown_section(split, checks, runs), "",
          *_imports_section(imports, wall_imp, own), ""]
    text = "\n".join(md)
    print(text)
    atomic_write_text(args.out, text)
    print(f"wrote {args.out}", file=sys.stderr)
    from _results import write_results  # the sidecar of bench/readme_tables.py

    write_results("startup", rows, beside=args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
