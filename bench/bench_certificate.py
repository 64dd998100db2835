"""Benchmark and coverage of the closed-loop certificate (issue 16, items 6-7).

    python bench/bench_certificate.py               # timings -> bench/results_certificate.md
    python bench/bench_certificate.py --coverage 50 # + coverage on random converging designs

Timings: a point certificate of the paper examples and of the certified cube design
(target <= 30 s), and a box certificate around the numerical example's x0 (target
<= 120 s). Coverage: random sat designs of the numerical example in the cube reading
whose float run converges from x0 (200 steps, final max(|e|, |S|) < 1e-6); the
fraction that gets a point certificate (target >= 80 %).
"""

from __future__ import annotations

import argparse
import copy
import platform
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fsmc_sym import design_from_dict, load_design, simulate  # noqa: E402
from verification.certificate import (  # noqa: E402
    box_certificate,
    check_closed_loop_certificate,
)

OUT = ROOT / "bench" / "results_certificate.md"


def _cell(text: str) -> str:
    """A message as one Markdown table cell (| escaped)."""
    return text.replace("|", "\\|")


def _timed_point(path: Path) -> tuple[str, float, str]:
    d = load_design(path)
    t0 = time.perf_counter()
    c = check_closed_loop_certificate(d)
    return c.verdict.value, time.perf_counter() - t0, c.message


def _timed_box(path: Path, radius: float, max_boxes: int, seconds: float):
    d = load_design(path)
    x0 = np.asarray(d.simulation.x0)
    t0 = time.perf_counter()
    out = box_certificate(d, x0 - radius, x0 + radius, max_boxes=max_boxes, seconds=seconds)
    return out.status, time.perf_counter() - t0, out.reason


def _random_design(raw: dict, rng: np.random.Generator) -> dict:
    r = copy.deepcopy(raw)
    r["plant"]["options"] = {"root": "cube"}
    r["simulation"]["steps"] = 200
    bl = float(rng.choice([0.05, 0.1, 0.5]))
    for s in r["subsystems"]:
        s.update(switching="sat", boundary_layer=bl,
                 k1=float(rng.uniform(0.05, 1.0)), k2=float(rng.uniform(0.1, 1.5)),
                 alpha=float(rng.uniform(0.01, 0.5)), beta=float(rng.uniform(0.1, 0.95)),
                 G=float(rng.uniform(1.0, 20.0)))
    return r


def _converges(d) -> bool:
    sim = simulate(d)
    if sim.diverged:
        return False
    return float(np.max(np.abs(np.hstack([sim.e[-1], sim.S[-1]])))) < 1e-6


def _rates_hold(d, ev: dict) -> bool:
    """Soundness spot check: the float run obeys the proven |S| rates for 100 steps after N*."""
    N, qp = ev["N_star"], ev["q_prime"]
    sim = simulate(d, N + 100)
    if sim.diverged:
        return False
    k = np.arange(N, N + 100)
    for i, rate in enumerate(ev["S_rate"]):
        coef = float(rate.split("<=")[1].split("*")[0])
        if not np.all(np.abs(sim.S[N:, i]) <= coef * qp ** (k - N) + 1e-12):
            return False
    return True


def coverage(n_designs: int, seed: int = 0, max_draws: int = 5000) -> dict:
    """Point-certificate coverage on random converging cube/sat designs."""
    raw = tomllib.loads((ROOT / "examples" / "paper_numerical.toml").read_text())
    rng = np.random.default_rng(seed)
    rows, draws = [], 0
    while len(rows) < n_designs and draws < max_draws:
        draws += 1
        rd = _random_design(raw, rng)
        rd["name"] = f"random_{draws}"
        d = design_from_dict(rd)
        if not _converges(d):
            continue
        t0 = time.perf_counter()
        c = check_closed_loop_certificate(d)
        secs = time.perf_counter() - t0
        ok = _rates_hold(d, c.evidence) if c.verdict.value == "PASS" else None
        rows.append((d.name, c.verdict.value, secs, c.message[:160], ok))
        print(f"{len(rows):3d} {d.name}: {c.verdict.value} {rows[-1][2]:.1f} s  "
              f"{c.message[:100]}", flush=True)
    passed = sum(r[1] == "PASS" for r in rows)
    broken = sum(r[4] is False for r in rows)
    return {"draws": draws, "designs": len(rows), "passed": passed, "rows": rows,
            "rate_violations": broken}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--coverage", type=int, default=0, help="number of converging designs")
    ap.add_argument("--box-radius", type=float, default=1e-3)
    ap.add_argument("--max-boxes", type=int, default=64)
    ap.add_argument("--box-seconds", type=float, default=120.0)
    ap.add_argument("--box-only", action="store_true",
                    help="only the box case, printed (the results file is not written)")
    args = ap.parse_args()
    if args.box_only:
        st, t, msg = _timed_box(ROOT / "examples" / "certified_paper_numerical_cube.toml",
                                args.box_radius, args.max_boxes, args.box_seconds)
        print(f"box +-{args.box_radius:g} (max_boxes {args.max_boxes}): {st} {t:.2f} s {msg}")
        return
    lines = ["# Closed-loop certificate benchmark", "",
             f"`python bench/bench_certificate.py --coverage {args.coverage} --box-radius "
             f"{args.box_radius:g} --max-boxes {args.max_boxes}` on {platform.node()} "
             f"({platform.processor() or platform.machine()}), Python "
             f"{platform.python_version()}.", "",
             "| case | verdict | seconds | target | message |", "|---|---|---|---|---|"]
    for name in ("paper_numerical.toml", "certified_paper_numerical_cube.toml",
                 "paper_arm_step.toml"):
        v, t, msg = _timed_point(ROOT / "examples" / name)
        print(f"point {name}: {v} {t:.2f} s {msg[:100]}", flush=True)
        lines.append(f"| point, examples/{name} | {v} | {t:.2f} | <= 30 | {_cell(msg[:120])} |")
    st, t, msg = _timed_box(ROOT / "examples" / "certified_paper_numerical_cube.toml",
                            args.box_radius, args.max_boxes, args.box_seconds)
    print(f"box +-{args.box_radius:g}: {st} {t:.2f} s {msg[:100]}", flush=True)
    lines.append(f"| box x0 +- {args.box_radius:g}, examples/certified_paper_numerical_cube.toml"
                 f" | {st} | {t:.2f} | <= 120 | {_cell(msg[:160])} |")
    if args.coverage:
        cov = coverage(args.coverage)
        frac = cov["passed"] / max(1, cov["designs"])
        lines += ["", "## Coverage", "",
                  f"{cov['passed']} of {cov['designs']} random converging cube/sat designs "
                  f"({100 * frac:.0f} %) get a point certificate ({cov['draws']} designs "
                  f"drawn, seed 0; target >= 80 %). Soundness spot check: the float run of "
                  f"each certified design obeys its proven |S| rate for 100 steps after N* in "
                  f"{cov['passed'] - cov['rate_violations']} of {cov['passed']} designs.", "",
                  "| design | verdict | seconds | rates hold | message |", "|---|---|---|---|---|"]
        lines += [f"| {r[0]} | {r[1]} | {r[2]:.1f} | {'' if r[4] is None else r[4]} | "
                  f"{_cell(r[3])} |"
                  for r in cov["rows"]]
    OUT.write_text("\n".join(lines) + "\n")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
