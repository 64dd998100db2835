"""The tuned law-"gao" designs in every build: VM, C bitwise, C fast mode, C float.

    python bench/law_builds.py

Prints, per design (paper's x0 and horizon): whether the bitwise C trajectory equals the VM bit
for bit, the largest deviation of fast mode relative to the largest state, and the final |e| of
the float build against the VM's (docs/law_variants.md section 6).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from fsmc_sym.codegen.generator import simulate_c
from fsmc_sym.design.schema import load_design
from fsmc_sym.model.loop import simulate

ROOT = Path(__file__).resolve().parents[1]
for name in ["tuned_paper_arm_step", "tuned_paper_arm_sine", "tuned_paper_numerical_cube_gao"]:
    d = load_design(ROOT / "examples" / f"{name}.toml")
    vm = simulate(d)
    with tempfile.TemporaryDirectory() as t:
        c = simulate_c(d, Path(t) / "b")
        fa = simulate_c(d, Path(t) / "f", mode="fast")
        fl = simulate_c(d, Path(t) / "fl", real="float")
    def rel(a, vm=vm):
        return float(np.max(np.abs(a.states - vm.states)) / np.max(np.abs(vm.states)))

    print(f"{name}: C == VM bitwise {np.array_equal(c.states, vm.states)}; fast: max rel "
          f"dev {rel(fa):.2e}; float: diverged {fl.diverged}, final |e| "
          f"{np.max(np.abs(fl.e[-1])):.2e} (VM {np.max(np.abs(vm.e[-1])):.2e})")
