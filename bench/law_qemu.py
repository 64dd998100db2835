"""A tuned law-"gao" design on the Cortex-M4F under QEMU against the host build.

    python bench/law_qemu.py [DESIGN.toml] [--steps N]

Generates the host build and the cortex-m4f build (float32, the design's bitwise mode) of the
design, runs the host demo and ``make qemu``, and prints the largest row deviation of the QEMU
CSV from the host CSV (per row, relative to the row's largest value; docs/law_variants.md
section 6).
"""

from __future__ import annotations

import argparse
import io
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from fsmc_sym.codegen import generator as cg
from fsmc_sym.design.schema import load_design

ROOT = Path(__file__).resolve().parents[1]


def _csv(text: str) -> np.ndarray:
    return np.loadtxt(io.StringIO(text), delimiter=",", skiprows=1, ndmin=2)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("design", nargs="?", default=str(ROOT / "examples/tuned_paper_arm_sine.toml"))
    ap.add_argument("--steps", type=int, default=200)
    args = ap.parse_args()
    d = load_design(args.design).with_steps(args.steps)
    with tempfile.TemporaryDirectory() as t:
        host = cg.generate(d, Path(t) / "host", real="float")
        hp = subprocess.run([str(host.demo)], capture_output=True, text=True, timeout=120,
                            check=True)
        cg.generate(d, Path(t) / "m4", real="float", target="cortex-m4f")
        mk = subprocess.run(["make", "-s", "-C", str(Path(t) / "m4"), "qemu"],
                            capture_output=True, text=True, timeout=600, check=True)
    q, h = _csv(mk.stdout), _csv(hp.stdout)
    # per row: largest |difference| over the row's largest |value| (tests/test_embedded.py)
    scale = np.maximum(np.max(np.abs(h), axis=1), np.finfo(float).tiny)
    dev = float(np.max(np.max(np.abs(q - h), axis=1) / scale)) if q.shape == h.shape \
        else float("inf")
    print(f"{d.name}: {q.shape[0]} steps on QEMU (shape {q.shape}, host {h.shape}); "
          f"max relative deviation from the host float build {dev:.3g}; "
          f"bitwise equal {np.array_equal(q, h)}")


if __name__ == "__main__":
    main()
