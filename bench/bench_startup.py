#!/usr/bin/env python
"""Start-up time of the ``fsmc`` command line (issue 21 item 3; a script, not a test).

Measures, each as a fresh process run ``--runs`` times (median, and the fastest run):

* ``fsmc --help`` (target: at most 0.3 s wall), and
* ``fsmc verify examples/paper_numerical.toml`` (target: at most 1.0 s wall),

with the wall time and the CPU time (user + system, from ``os.wait4``) of each run, and
then, once, ``python -X importtime`` of the same command: the import time by top-level
package (the sum of the packages' own import times, so nothing is counted twice) and the
share of the wall time the imports take. On a shared machine the wall time includes
waiting for a core: the load average at the start and the CPU times are printed beside
it. Prints Markdown and writes it to bench/results_startup.md (atomically).

Usage::

    python bench/bench_startup.py [--runs 5] [--out bench/results_startup.md] [--compare DIR]

``--compare DIR`` times the same commands with the code of another checkout (e.g. the
main branch before issue 21) side by side, runs interleaved.
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import shutil
import statistics
import subprocess
import sys
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

BENCH = Path(__file__).resolve().parent
REPO = BENCH.parent
sys.path.insert(0, str(REPO))

from fsmc_sym.base._io import atomic_write_text  # noqa: E402  (after the path set-up)

#: The commands timed, their targets (s, wall) and the exit codes they may end with
#: (verify exits 1 for NOT VERIFIED: the paper's design is not verified).
COMMANDS = (("fsmc --help", ["--help"], 0.3, (0,)),
            ("fsmc verify examples/paper_numerical.toml",
             ["verify", "examples/paper_numerical.toml"], 1.0, (0, 1)))


@dataclass(frozen=True)
class Timing:
    """Wall and CPU seconds of the runs of one command."""

    wall: tuple[float, ...]
    cpu: tuple[float, ...]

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


def _env(root: Path) -> dict[str, str]:
    """The environment of the runs: the checkout ``root`` first on the path."""
    old = os.environ.get("PYTHONPATH")
    return dict(os.environ, PYTHONPATH=os.pathsep.join([str(root), *filter(None, [old])]))


def _run_once(cmd: list[str], ok: tuple[int, ...], root: Path) -> tuple[float, float]:
    """(wall s, CPU s) of one run of ``cmd`` with the code of ``root`` (output discarded)."""
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=REPO, env=_env(root), stdout=subprocess.DEVNULL,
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


#: Reference runs: the interpreter alone and the import of what ``fsmc verify`` needs
#: (cvxpy for the Lemma 2 SDP, with the scipy and solver imports it makes itself).
REFERENCES = ("pass", "import numpy, casadi", "import cvxpy")


def time_python(code: str, runs: int) -> Timing:
    """``runs`` fresh runs of ``python -c code`` after one warm-up run."""
    cmd = [sys.executable, "-c", code]
    _run_once(cmd, (0,), REPO)
    res = [_run_once(cmd, (0,), REPO) for _ in range(runs)]
    return Timing(tuple(w for w, _ in res), tuple(c for _, c in res))


def time_command(args: list[str], ok: tuple[int, ...], runs: int,
                 roots: tuple[Path, ...] = (REPO,)) -> dict[Path, Timing]:
    """``runs`` fresh runs of ``fsmc <args>`` per checkout in ``roots``, interleaved (one
    run of each in turn), after one warm-up run each (file cache)."""
    for root in roots:
        _run_once([*_fsmc(), *args], ok, root)
    res: dict[Path, list[tuple[float, float]]] = {r: [] for r in roots}
    for _ in range(runs):
        for root in roots:
            res[root].append(_run_once([*_fsmc(), *args], ok, root))
    return {r: Timing(tuple(w for w, _ in v), tuple(c for _, c in v)) for r, v in res.items()}


_IMPORT_RE = re.compile(r"^import time:\s+(\d+) \|\s+(\d+) \|( *)(\S+)")


def import_times(args: list[str], ok: tuple[int, ...]) -> tuple[dict[str, float], float]:
    """Own import time (s) summed by top-level package, and the wall time of that run."""
    cmd = [sys.executable, "-X", "importtime", "-c",
           "import sys; from fsmc_cli.cli import main; sys.exit(main(sys.argv[1:]))", *args]
    t = time.perf_counter()
    out = subprocess.run(cmd, cwd=REPO, env=_env(REPO), capture_output=True, text=True,
                         timeout=600)
    wall = time.perf_counter() - t
    if out.returncode not in ok:
        raise SystemExit(f"importtime run exited {out.returncode}: {out.stderr[-500:]}")
    per: dict[str, float] = defaultdict(float)
    for ln in out.stderr.splitlines():
        m = _IMPORT_RE.match(ln)
        if m:
            per[m.group(4).split(".")[0]] += int(m.group(1)) / 1e6
    return dict(per), wall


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


def _table(head: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head),
            *("| " + " | ".join(r) + " |" for r in rows)]


def _measured(t: Timing) -> str:
    return (f"wall median {t.wall_median:.3f} s (fastest {min(t.wall):.3f} s), CPU median "
            f"{t.cpu_median:.3f} s (fastest {min(t.cpu):.3f} s), {len(t.wall)} runs")


def _section(label: str, t: Timing, target: float, imports: dict[str, float], wall_imp: float
             ) -> tuple[list[str], list[str]]:
    """The targets row and the import table of one command."""
    verdict = "PASS" if t.wall_median <= target else (
        "FAIL (wall; CPU within the target)" if t.cpu_median <= target else "FAIL")
    row = [f"`{label}` <= {target:g} s wall", _measured(t), verdict]
    total = sum(imports.values())
    top = sorted(imports.items(), key=lambda kv: -kv[1])[:10]
    lines = [f"`{label}` under `python -X importtime` (one run, wall {wall_imp:.2f} s): imports "
             f"take {total:.2f} s = {100 * total / wall_imp:.0f} % of it.", "",
             *_table(["top-level package", "own import time s", "share of the imports"],
                     [[f"`{k}`", f"{v:.3f}", f"{100 * v / total:.0f} %"] for k, v in top])]
    return row, lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=5, help="runs per command (median)")
    ap.add_argument("--out", default=str(BENCH / "results_startup.md"), help="markdown file")
    ap.add_argument("--compare", metavar="DIR",
                    help="another checkout (e.g. the main branch) timed side by side")
    args = ap.parse_args(argv)
    other = Path(args.compare).resolve() if args.compare else None
    roots = (REPO,) if other is None else (REPO, other)
    runs = max(1, min(args.runs, 50))
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    rows, parts, cmp_rows = [], [], []
    for label, cmd, target, ok in COMMANDS:
        print(f"[startup] {label}", file=sys.stderr)
        times = time_command(cmd, ok, runs, roots)
        imports, wall_imp = import_times(cmd, ok)
        row, lines = _section(label, times[REPO], target, imports, wall_imp)
        rows.append(row)
        parts += [*lines, ""]
        if other is not None:
            cmp_rows.append([f"`{label}`", _measured(times[REPO]), _measured(times[other])])
    ref = [[f"`python -c {code!r}`", _measured(time_python(code, runs))]
           for code in REFERENCES]
    cmp = [] if other is None else [
        f"Side by side (interleaved runs) with `{other}`:", "",
        *_table(["command", "this checkout", str(other)], cmp_rows), ""]
    load1 = os.getloadavg()
    md = ["# fsmc start-up time (bench/bench_startup.py)", "",
          f"Machine: {_machine()}; `{' '.join(_fsmc())}`. Run time {time.perf_counter() - t0:.0f}"
          f" s. Load average {load0[0]:.1f} at the start and {load1[0]:.1f} at the end on "
          f"{os.cpu_count()} cores: on a shared, loaded machine the wall time includes waiting "
          "for a core, so the CPU time (user + system of the process) is given beside it.", "",
          *_table(["target", "measured", "verdict"], rows), "",
          "For reference, the bare interpreter and the packages verify needs (fresh processes):",
          "", *_table(["command", "measured"], ref), "", *cmp, *parts]
    text = "\n".join(md)
    print(text)
    atomic_write_text(args.out, text)
    print(f"wrote {args.out}", file=sys.stderr)
    from _results import write_results  # the sidecar of bench/readme_tables.py

    write_results("startup", rows, beside=args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
