"""Simulate the paper's examples under each alternative reading the toolkit offers.

Usage: ``python examples/alternative_readings.py`` (prints a Markdown table).

The faithful defaults are the paper's readings (real cube root; the arm's
discretization (23)). The alternatives are named plant options: ``root = "cube"``
for the numerical example, ``discretization = "euler" | "rk4"`` (consistent
discretizations of (22)) for the arm. Everything else is the paper's design.
"""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import fsmc_sym as fs

HERE = Path(__file__).resolve().parent
CASES = [
    ("paper_numerical", {"root": "cbrt"}), ("paper_numerical", {"root": "cube"}),
    ("paper_arm_step", {"discretization": "paper"}),
    ("paper_arm_step", {"discretization": "euler"}),
    ("paper_arm_step", {"discretization": "rk4"}),
    ("paper_arm_sine", {"discretization": "paper"}),
    ("paper_arm_sine", {"discretization": "euler"}),
    ("paper_arm_sine", {"discretization": "rk4"}),
]


def main() -> None:
    print("| design | plant option | steps kept / requested | diverged at | reason |")
    print("|---|---|---|---|---|")
    for name, opts in CASES:
        with open(HERE / f"{name}.toml", "rb") as fh:
            raw = tomllib.load(fh)
        raw = copy.deepcopy(raw)
        raw["plant"]["options"] = opts
        res = fs.simulate(fs.design_from_dict(raw, name=name))
        opt = ", ".join(f"{k} = {v!r}" for k, v in opts.items())
        at = "-" if res.diverged_at is None else str(res.diverged_at)
        reason = res.reason.replace("|", "\\|")
        print(f"| {name} | {opt} | {res.n_steps} / {res.steps_requested} | {at} | {reason} |")


if __name__ == "__main__":
    main()
