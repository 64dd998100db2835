"""Instruction counts (valgrind callgrind: independent of the machine's load) of the controller
step: hand-written C vs the default (bitwise, -O2) and the fast (-O3) build, n = 6 and 8.

    python bench/callgrind_side.py [--calls 20] [--n10]

Builds the objects of ``bench_embedded.build_side`` (the same flags), links a driver that
calls one step ``--calls`` times, runs it under callgrind once per step and prints the
instructions per call (the program's start, measured with 0 calls, subtracted) and the
ratios generated / hand-written. Needs valgrind (Debian package ``valgrind``).
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH))
sys.path.insert(0, str(BENCH.parent))

import bench_embedded as be  # noqa: E402

import fsmc_sym  # noqa: E402

DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
typedef int (*step_fn)(const double*, const double*, const double*, double, double*, double*,
                       double*);
int bit_controller_eval(const double*, const double*, const double*, double, double*, double*,
                        double*);
int fast_controller_eval(const double*, const double*, const double*, double, double*,
                         double*, double*);
void hand_o2(const double*, const double*, const double*, double, double*, double*, double*);
void hand_o3(const double*, const double*, const double*, double, double*, double*, double*);
static double x[N], xr[N], z[NZ], u[M], S[M], zn[NZ + 1024];
int main(int argc, char** argv) {
  FILE* f = fopen(argv[1], "rb");
  int w = atoi(argv[2]), calls = atoi(argv[3]), r;
  if (!f || fread(x, sizeof x, 1, f) != 1 || fread(xr, sizeof xr, 1, f) != 1 ||
      fread(z, sizeof z, 1, f) != 1) return 3;
  fclose(f);
  for (r = 0; r < calls; ++r) {
    if (w == 0) bit_controller_eval(x, xr, z, r, u, S, zn + 256);
    if (w == 1) fast_controller_eval(x, xr, z, r, u, S, zn + 256);
    if (w == 2) hand_o2(x, xr, z, r, u, S, zn + 256);
    if (w == 3) hand_o3(x, xr, z, r, u, S, zn + 256);
  }
  printf("%g\n", zn[300]);
  return 0;
}
"""

NAMES = ("default -O2", "fast -O3", "hand-written -O2", "hand-written -O3")


def _instructions(exe: Path, state: Path, which: int, calls: int, work: Path) -> int:
    out = work / f"cg_{which}_{calls}.out"
    res = subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}",
                          str(exe), str(state), str(which), str(calls)], capture_output=True,
                         text=True, check=True)
    return int(re.search(r"refs:\s+([\d,]+)", res.stderr).group(1).replace(",", ""))


def measure(design: fsmc_sym.Design, work: Path, calls: int) -> list[float]:
    """Instructions per call of the four steps (start-up subtracted)."""
    be.build_side(design, work)
    d = work / design.name
    (d / "cg.c").write_text(DRIVER)
    nz = len(fsmc_sym.initial_adaptive_state(design))
    exe = d / "cgx"
    subprocess.run(["gcc", "-O2", f"-DN={design.n}", f"-DM={design.m}", f"-DNZ={nz}", "-o",
                    str(exe), str(d / "cg.c"), *map(str, sorted(d.glob("bit_*.o"))),
                    *map(str, sorted(d.glob("fast_*.o"))), str(d / "hand_o2.o"),
                    str(d / "hand_o3.o"), "-lm"], check=True)
    x, xr, z = be._side_state(design)
    state = d / "state.bin"
    np.concatenate([x, xr, z]).astype("<f8").tofile(state)
    base = _instructions(exe, state, 0, 0, d)
    return [(_instructions(exe, state, w, calls, d) - base) / calls for w in range(4)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--calls", type=int, default=20)
    ap.add_argument("--n10", action="store_true", help="also n = 10 (slow under valgrind)")
    args = ap.parse_args(argv)
    if shutil.which("valgrind") is None:
        print("valgrind missing (Debian package valgrind)", file=sys.stderr)
        return 2
    designs = list(be.SIDE_DESIGNS if args.n10 else be.SIDE_DESIGNS[:2])
    work = Path(tempfile.mkdtemp(prefix="fsmc_cg_side_"))
    print("| design | " + " | ".join(f"{n} instr/call" for n in NAMES)
          + " | default / hand -O2 | fast / hand -O3 |")
    print("|---|---|---|---|---|---|---|")
    try:
        for rel, n in designs:
            design = fsmc_sym.load_design(be.ROOT / rel)
            c = measure(design, work, args.calls)
            print(f"| n = {n} ({design.m} x {design.subsystems[0].fuzzy.n_rules:,}) | "
                  + " | ".join(f"{v:,.0f}" for v in c)
                  + f" | {c[0] / c[2]:.2f} | {c[1] / c[3]:.2f} |")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
