"""VM (CasADi virtual machine) time of the controller step: the blocked MX formulation of
(10)/(17) against the former one (p formed, one dot of 3^n), interleaved in one process.

    python bench/vm_graph_formulation.py [--rounds 7]

Prints, for chain_n6, chain_n8 and bench/designs/chain_n10, the median CPU time per call of
each and their ratio, and the work-vector length of the generated C of each controller.
"""

from __future__ import annotations

import argparse
import re
import statistics
import sys
import time
from pathlib import Path

import casadi as ca
import numpy as np

BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH.parent))

import fsmc_sym  # noqa: E402
from fsmc_sym.codegen import generator as cg  # noqa: E402
from fsmc_sym.model import controller as ctl  # noqa: E402

DESIGNS = ("examples/chain_n6.toml", "examples/chain_n8.toml", "bench/designs/chain_n10.toml")


def _former(design: fsmc_sym.Design) -> ca.Function:
    """The controller with the former formulation (``dfls_update``, p formed)."""
    use, ctl._use_blocked = ctl._use_blocked, (lambda x, s: False)
    try:
        return ctl.controller_function(design, ca.MX)
    finally:
        ctl._use_blocked = use


def _c_work(f: ca.Function) -> int:
    gen = ca.CodeGenerator("w", {"with_header": False})
    gen.add(cg._cse(cg._densify(f)))
    return int(re.search(r"\*sz_w = (\d+);", gen.dump()).group(1))


def _cpu(f, args, reps: int) -> float:
    t0 = time.process_time()
    for _ in range(reps):
        f(*args)
    return (time.process_time() - t0) / reps


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=7)
    args = ap.parse_args(argv)
    print("| design | former VM µs | blocked VM µs | blocked / former | C work former | "
          "C work blocked |")
    print("|---|---|---|---|---|---|")
    for rel in DESIGNS:
        d = fsmc_sym.load_design(BENCH.parent / rel)
        new, old = ctl.controller_function(d), _former(d)
        w0 = fsmc_sym.initial_state(d)
        z = w0[2 * d.n:].copy()
        z[:] = np.random.default_rng(0).normal(0, 0.1, z.size)
        a = (w0[:d.n], w0[d.n:2 * d.n], z, 0.0)
        reps = max(1, int(0.2 / max(_cpu(new, a, 1), 1e-6)))
        tn, to = [], []
        for _ in range(args.rounds):
            tn.append(_cpu(new, a, reps))
            to.append(_cpu(old, a, reps))
        mn, mo = statistics.median(tn), statistics.median(to)
        print(f"| {d.name} | {mo * 1e6:.1f} | {mn * 1e6:.1f} | {mn / mo:.2f} | {_c_work(old)} | "
              f"{_c_work(new)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
