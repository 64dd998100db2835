"""Grid search for the tuned designs of issue 17 item 3 (examples/tuned_*.toml).

For each candidate (a paper example with some law constants changed) it runs, in compiled C
(:func:`fsmc_sym.campaign.runner.run_batch`), the paper's x0 and a fixed set of initial states
uniform in the box x0 +- 10 % of each component (+- 0.05 where a component is 0), and prints
the fraction of converged runs (the criteria of ``fsmc verify`` / ``fsmc campaign``). The
committed designs were then confirmed with ``fsmc campaign DESIGN --samples 500``
(docs/law_variants.md).

Usage::

    python bench/find_tuned_law.py arm_step  [--samples 100] [--steps N]
    python bench/find_tuned_law.py arm_sine
    python bench/find_tuned_law.py numerical_cbrt
    python bench/find_tuned_law.py numerical_cube

A search, so its results are evidence, not proof: a scenario where no candidate converges
shows that none of *these* candidates does.
"""

from __future__ import annotations

import argparse
import itertools
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from fsmc_sym.campaign.runner import run_batch
from fsmc_sym.design.schema import Design, design_from_dict

ROOT = Path(__file__).resolve().parents[1]
#: Ts M(0)^-1 of the two-link arm (p = (2.91, 0.12, 0.18), Ts = 0.01): the input map of the
#: paper's discretization (23) at q2 = 0, rounded to 6 significant digits.
ARM_INPUT_GAIN = [[0.00396825, -0.00992063], [-0.00992063, 0.108135]]


#: Nominal input gains of (21): df_1/du_1 = 1.1 + 0.3 cos(2 y_2) at its mean, df_2/du_2 = 1.3.
NUMERICAL_INPUT_GAIN = [[1.1, 0.0], [0.0, 1.3]]


def box_samples(x0: np.ndarray, samples: int, seed: int = 1) -> np.ndarray:
    """The paper's x0 and ``samples - 1`` states uniform in x0 +- 10 % (+- 0.05 at 0)."""
    half = np.where(x0 == 0, 0.05, 0.1 * np.abs(x0))
    rng = np.random.default_rng(seed)
    U = rng.uniform(-1.0, 1.0, size=(samples - 1, x0.size))
    return np.vstack([x0, x0 + U * half])


def _arm_candidates(example: str) -> Iterator[tuple[dict[str, Any], dict[str, Any]]]:
    for q, g, delta in itertools.product((0.0, 0.3, 0.5, 0.8), (10.0, 30.0, 100.0),
                                         (0.005, 0.01, 0.02, 0.03, 0.05)):
        sub = {"contraction": q, "G_scale": g, "max_increment": delta, "alpha": 0.01,
               "beta": 0.1, "switching": "sat", "boundary_layer": 0.1, "nominal": [0.0, 1.0]}
        yield {"law": "gao", "input_gain": ARM_INPUT_GAIN}, sub


def _numerical_candidates(root: str) -> Iterator[tuple[dict[str, Any], dict[str, Any]]]:
    for q, g, beta, sw in itertools.product((0.0, 0.2, 0.5), (1.0, 3.0, 10.0, 100.0),
                                            (0.05, 0.1, 0.3, 0.5), ("sign", "sat")):
        sub = {"contraction": q, "G_scale": g, "alpha": 0.01, "beta": beta, "switching": sw,
               "boundary_layer": 0.1}
        yield {"law": "gao", "plant_root": root, "input_gain": NUMERICAL_INPUT_GAIN}, sub


SCENARIOS = {
    "arm_step": ("paper_arm_step", lambda: _arm_candidates("paper_arm_step")),
    "arm_sine": ("paper_arm_sine", lambda: _arm_candidates("paper_arm_sine")),
    "numerical_cbrt": ("paper_numerical", lambda: _numerical_candidates("cbrt")),
    "numerical_cube": ("paper_numerical", lambda: _numerical_candidates("cube")),
}


def candidate_design(example: str, top: dict[str, Any], sub: dict[str, Any]) -> Design:
    """The example with the candidate's top-level and per-subsystem changes."""
    with open(ROOT / "examples" / f"{example}.toml", "rb") as fh:
        raw = tomllib.load(fh)
    top = dict(top)
    if "plant_root" in top:
        raw["plant"]["options"]["root"] = top.pop("plant_root")
    raw.update(top)
    for i, s in enumerate(raw["subsystems"]):
        s.update({k: v for k, v in sub.items() if k != "G_scale"})
        s["G"] = sub.get("G_scale", 1.0) * s["G"]
        if example == "paper_numerical":   # nominal free response: the known y_{2,k} of (21)
            s["nominal"] = [[0.0, 0.0], [1.0, 0.0]][i]
    return design_from_dict(raw)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", choices=sorted(SCENARIOS))
    ap.add_argument("--samples", type=int, default=100)
    ap.add_argument("--steps", type=int, default=None)
    args = ap.parse_args()
    example, cands = SCENARIOS[args.scenario]
    best = (-1.0, None)
    for top, sub in cands():
        d = candidate_design(example, top, sub)
        X0 = box_samples(np.asarray(d.simulation.x0), args.samples)
        b = run_batch(d, x0=X0, steps=args.steps)
        frac = float(np.mean(b.outcome == "converged"))
        paper_x0 = str(b.outcome[0])
        print(f"{frac:6.3f}  x0: {paper_x0:9s}  {sub}", flush=True)
        if frac > best[0]:
            best = (frac, sub)
    print(f"best {best[0]:.3f}: {best[1]}")


if __name__ == "__main__":
    main()
