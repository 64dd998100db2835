"""Contingency tables of the numerical example: does a check predict convergence? (issue 17)

Usage (from the repository root)::

    python reports/contingency.py [--count 400] [--seed 0] [--steps 200] [--jobs 1]

It samples ``--count`` designs of the numerical example (21) of Sec. 5.1 in the cube
reading (``examples/paper_numerical.toml`` with ``root = "cube"``), at random with a
fixed seed: switching sat with boundary layer 0.05, 0.1 or 0.5, or sign (each a quarter
of the designs); k1, k2, alpha and g (G = g I) log-uniform and beta uniform in the
ranges of :data:`RANGES` (those of issues 16 and 17), one draw for both subsystems, each
rounded to 4 significant digits so that the decimals the proofs read are the ones
written. Everything else is the paper's file. For each design it records

* the outcome of the closed loop from the paper's x0 over ``--steps`` steps (VM,
  :func:`fsmc_sym.model.loop.simulate`), classified as ``fsmc verify`` does
  (:func:`verification.closed_loop.check_closed_loop_simulation`: converged when
  max |e|, |S| over the last 10 % of the steps is below the design's convergence_tol,
  0.01; diverged when the run left the divergence threshold; bounded otherwise);
* the gain inequality (16) (:func:`verification.gains.check_gains`, exact, per
  subsystem as ``fsmc verify`` calls it), the reaching condition
  (:func:`verification.check_reaching_condition`, exact, with the design's bbar) and
  the closed-loop certificate from the point x0
  (:func:`verification.certificate.check_closed_loop_certificate`, default budgets),
  each as PASS (every subsystem PASS), FAIL (some subsystem FAIL) or UNDECIDED;

and writes ``reports/contingency.md`` and ``reports/contingency.json``: per check the
table verdict x outcome, its precision as a predictor P(converged | PASS) and its recall
P(PASS | converged), and the soundness count: certified designs that do not converge.
A certified design that is not converged after ``--steps`` steps is run again over
``max(5 N*, 5 --steps)`` steps (the certificate proves convergence after N*, possibly
later than ``--steps``); one that diverges, or is still not converged then, is a
soundness violation and is reported loudly (exit code 1). Likewise a design whose
certificate FAILs (a rigorous witness that the run exceeds the divergence threshold,
possibly after ``--steps``) but that has not diverged is run again over
``max(5 --steps, certificate horizon + 1)`` steps; not diverged then is a violation.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

#: Sampling ranges (lo, hi, "log" | "lin"), as in issues 16 and 17.
RANGES: dict[str, tuple[float, float, str]] = {
    "k1": (0.01, 2.0, "log"), "k2": (0.01, 2.0, "log"), "alpha": (0.001, 0.6, "log"),
    "beta": (0.05, 0.99, "lin"), "g": (0.5, 100.0, "log"),
}
#: Switching variants: (switching, boundary layer or None), sampled uniformly.
SWITCHINGS: tuple[tuple[str, float | None], ...] = (
    ("sat", 0.05), ("sat", 0.1), ("sat", 0.5), ("sign", None))
OUTCOMES = ("converged", "bounded", "diverged")
VERDICTS = ("PASS", "FAIL", "UNDECIDED")
CHECKS = ("gain_16", "reaching_condition", "closed_loop_certificate")


@dataclass
class Row:
    """One sampled design and what each check and the simulation said about it."""

    index: int
    params: dict[str, Any]
    outcome: str
    tail_max: float | None
    verdicts: dict[str, str]
    certificate: dict[str, Any] = field(default_factory=dict)
    long_run: dict[str, Any] | None = None
    seconds: float = 0.0


def _round4(x: float) -> float:
    """``x`` rounded to 4 significant digits (the decimal written in the design)."""
    return float(f"{x:.4g}")


def sample_params(count: int, seed: int) -> list[dict[str, Any]]:
    """The ``count`` parameter draws of the module docstring (fixed ``seed``)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        p: dict[str, Any] = {}
        for name, (lo, hi, scale) in RANGES.items():
            u = rng.uniform()
            v = lo * (hi / lo) ** u if scale == "log" else lo + (hi - lo) * u
            p[name] = _round4(v)
        sw, bl = SWITCHINGS[int(rng.integers(len(SWITCHINGS)))]
        p["switching"], p["boundary_layer"] = sw, bl
        out.append(p)
    return out


def design_raw(params: dict[str, Any], steps: int, index: int) -> dict[str, Any]:
    """The raw design table: examples/paper_numerical.toml, cube reading, ``params``."""
    raw = tomllib.loads((ROOT / "examples" / "paper_numerical.toml").read_text())
    raw["name"] = f"contingency_{index}"
    raw["description"] = "reports/contingency.py sample"
    raw["plant"]["options"] = {"root": "cube"}
    raw["simulation"]["steps"] = int(steps)
    for s in raw["subsystems"]:
        s.update(k1=params["k1"], k2=params["k2"], alpha=params["alpha"],
                 beta=params["beta"], G=params["g"], switching=params["switching"])
        if params["boundary_layer"] is not None:
            s["boundary_layer"] = params["boundary_layer"]
    return raw


def _combine(results: list[Any]) -> str:
    """One verdict over subsystems: FAIL if any FAIL, PASS if every PASS, else UNDECIDED."""
    vs = [str(r.verdict) for r in results]
    if "FAIL" in vs:
        return "FAIL"
    return "PASS" if vs and all(v == "PASS" for v in vs) else "UNDECIDED"


def _outcome(design: Any, steps: int) -> tuple[str, float | None]:
    """(outcome, max |e|, |S| over the tail) of a VM run of ``steps`` steps from x0."""
    from fsmc_sym.model.loop import simulate
    from verification.closed_loop import check_closed_loop_simulation

    res = check_closed_loop_simulation(design, simulate(design, steps))
    if res.evidence["diverged"]:
        return "diverged", None
    tail = res.evidence["tail_max_abs_e"] + res.evidence["tail_max_abs_S"]
    return ("converged" if str(res.verdict) == "PASS" else "bounded"), float(max(tail))


def evaluate(job: tuple[int, dict[str, Any], int]) -> Row:
    """Simulate and check one sampled design (``job`` = (index, params, steps))."""
    import fsmc_sym
    from verification._exact import subsystem_exact
    from verification.certificate import check_closed_loop_certificate
    from verification.gains import check_gains
    from verification.reaching import check_reaching_condition

    index, params, steps = job
    t0 = time.perf_counter()
    design = fsmc_sym.design_from_dict(design_raw(params, steps, index), source="contingency")
    outcome, tail = _outcome(design, steps)
    gains = []
    for i in range(1, design.m + 1):
        q = subsystem_exact(design, i)
        gains.append(check_gains(q["alpha"], q["beta"], q["G"], q["k1"], q["k2"], subsystem=i))
    cert = check_closed_loop_certificate(design)
    verdicts = {"gain_16": _combine(gains),
                "reaching_condition": _combine(check_reaching_condition(design)),
                "closed_loop_certificate": str(cert.verdict)}
    ev = cert.evidence
    row = Row(index, params, outcome, tail, verdicts,
              certificate={"status": ev.get("status"), "N_star": ev.get("N_star"),
                           "q_prime": ev.get("q_prime"), "reason": cert.message[:300]})
    long_steps = None
    if verdicts["closed_loop_certificate"] == "PASS" and outcome != "converged":
        long_steps = max(5 * int(ev.get("N_star") or 0), 5 * steps)
    elif verdicts["closed_loop_certificate"] == "FAIL" and outcome != "diverged":
        long_steps = max(5 * steps, int(ev.get("budgets", {}).get("steps") or 0) + 1)
    if long_steps is not None:
        lo, lt = _outcome(design, long_steps)
        row.long_run = {"steps": long_steps, "outcome": lo, "tail_max": lt}
    row.seconds = time.perf_counter() - t0
    return row


def _table(rows: list[Row], check: str) -> dict[str, dict[str, int]]:
    out = {v: dict.fromkeys(OUTCOMES, 0) for v in VERDICTS}
    for r in rows:
        out[r.verdicts[check]][r.outcome] += 1
    return out


def _ratio(a: int, b: int) -> float | None:
    return a / b if b else None


def summarize(rows: list[Row]) -> dict[str, Any]:
    """Every table, precision, recall and the soundness count as a JSON-able dict."""
    n_conv = sum(r.outcome == "converged" for r in rows)
    checks = {}
    for c in CHECKS:
        t = _table(rows, c)
        n_pass = sum(t["PASS"].values())
        checks[c] = {"table": t, "pass": n_pass, "converged_and_pass": t["PASS"]["converged"],
                     "precision": _ratio(t["PASS"]["converged"], n_pass),
                     "recall": _ratio(t["PASS"]["converged"], n_conv)}
    cert_bad = [r.index for r in rows if r.verdicts["closed_loop_certificate"] == "PASS"
                and r.outcome != "converged"
                and (r.long_run is None or r.long_run["outcome"] != "converged")]
    cert_late = [r.index for r in rows if r.verdicts["closed_loop_certificate"] == "PASS"
                 and r.outcome != "converged" and r.long_run is not None
                 and r.long_run["outcome"] == "converged"]
    fail_bad = [r.index for r in rows if r.verdicts["closed_loop_certificate"] == "FAIL"
                and r.outcome != "diverged"
                and (r.long_run is None or r.long_run["outcome"] != "diverged")]
    fail_late = [r.index for r in rows if r.verdicts["closed_loop_certificate"] == "FAIL"
                 and r.outcome != "diverged" and r.long_run is not None
                 and r.long_run["outcome"] == "diverged"]
    smooth = [r for r in rows if r.params["switching"] == "sat"]
    sm_conv = [r for r in smooth if r.outcome == "converged"]
    return {
        "designs": len(rows), "outcomes": {o: sum(r.outcome == o for r in rows)
                                           for o in OUTCOMES},
        "checks": checks,
        "by_switching": _by_switching(rows),
        "certified_not_converged": cert_bad,
        "certified_converged_only_after_steps": cert_late,
        "refuted_not_diverged": fail_bad,
        "refuted_diverged_only_after_steps": fail_late,
        "sat_converged": len(sm_conv),
        "sat_converged_certified": sum(r.verdicts["closed_loop_certificate"] == "PASS"
                                       for r in sm_conv),
    }


def _by_switching(rows: list[Row]) -> dict[str, dict[str, int]]:
    out: dict[str, dict[str, int]] = {}
    for sw, bl in SWITCHINGS:
        key = sw if bl is None else f"sat {bl:g}"
        sel = [r for r in rows if r.params["switching"] == sw and r.params["boundary_layer"] == bl]
        out[key] = {"designs": len(sel), **{o: sum(r.outcome == o for r in sel)
                                            for o in OUTCOMES},
                    "certified": sum(r.verdicts["closed_loop_certificate"] == "PASS"
                                     for r in sel)}
    return out


def _pct(x: float | None) -> str:
    return "n/a (empty denominator)" if x is None else f"{100 * x:.1f} %"


def markdown(summary: dict[str, Any], command: str, elapsed: float) -> str:
    """The Markdown report (tables generated from ``summary``; nothing typed by hand)."""
    names = {"gain_16": "(16)", "reaching_condition": "reaching condition",
             "closed_loop_certificate": "closed-loop certificate"}
    o = summary["outcomes"]
    lines = [f"Generated by `{command}` in {elapsed:.0f} s; do not edit by hand.", "",
             f"{summary['designs']} random designs of the numerical example (21), cube "
             f"reading (sampling: reports/contingency.py docstring); outcome from the paper's "
             f"x0: {o['converged']} converged, {o['bounded']} bounded, {o['diverged']} "
             f"diverged.", ""]
    for c in CHECKS:
        s = summary["checks"][c]
        lines += [f"**{names[c]}** x outcome:", "",
                  "| verdict | converged | bounded | diverged |", "|---|---|---|---|"]
        lines += [f"| {v} | " + " | ".join(str(s["table"][v][x]) for x in OUTCOMES) + " |"
                  for v in VERDICTS]
        lines += ["", f"Precision P(converged | PASS) = {s['converged_and_pass']} / {s['pass']}"
                  f" = {_pct(s['precision'])}; recall P(PASS | converged) = "
                  f"{s['converged_and_pass']} / {o['converged']} = {_pct(s['recall'])}.", ""]
    lines += ["By switching:", "", "| switching | designs | converged | bounded | diverged | "
              "certified |", "|---|---|---|---|---|---|"]
    for k, d in summary["by_switching"].items():
        lines.append(f"| {k} | {d['designs']} | {d['converged']} | {d['bounded']} | "
                     f"{d['diverged']} | {d['certified']} |")
    bad, late = summary["certified_not_converged"], summary["certified_converged_only_after_steps"]
    lines += ["", f"Certified designs that do not converge: **{len(bad)}**"
              + (f" -- SOUNDNESS BUG, designs {bad}" if bad else "") + ".",
              f"Certified designs converged only after the horizon (N* later; converged over "
              f"the longer run): {len(late)}" + (f" ({late})" if late else "") + ".",
              f"Certificate FAIL (a rigorous divergence witness) but not diverged: "
              f"**{len(summary['refuted_not_diverged'])}**"
              + (f" -- SOUNDNESS BUG, designs {summary['refuted_not_diverged']}"
                 if summary["refuted_not_diverged"] else "") + "; FAIL designs that "
              f"diverge only after the horizon (witness later; diverged over the longer run): "
              f"{len(summary['refuted_diverged_only_after_steps'])}.",
              f"Converging sat designs (differentiable at the target) with a point "
              f"certificate: {summary['sat_converged_certified']} of "
              f"{summary['sat_converged']}."]
    return "\n".join(lines) + "\n"


def _args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="reports/contingency.py", description=__doc__.split(
        "\n")[0])
    ap.add_argument("--count", type=int, default=400, help="designs sampled (default 400)")
    ap.add_argument("--seed", type=int, default=0, help="sampling seed (default 0)")
    ap.add_argument("--steps", type=int, default=200, help="outcome horizon (default 200)")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    ap.add_argument("--out", type=Path, default=ROOT / "reports" / "contingency",
                    help="output stem: writes STEM.md and STEM.json")
    a = ap.parse_args(argv)
    for name, lo in (("count", 1), ("steps", 10), ("jobs", 1)):
        if getattr(a, name) < lo:
            ap.error(f"--{name} must be an integer >= {lo}, got {getattr(a, name)}")
    if a.count > 100000:
        ap.error(f"--count must be <= 100000, got {a.count}")
    return a


def main(argv: list[str] | None = None) -> int:
    """Run the sampling, write STEM.md and STEM.json; 1 on a soundness violation."""
    from fsmc_sym.base._io import atomic_write_text, to_json

    a = _args(argv)
    t0 = time.perf_counter()
    jobs = [(i, p, a.steps) for i, p in enumerate(sample_params(a.count, a.seed))]
    if a.jobs > 1:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(a.jobs) as pool:
            rows = pool.map(evaluate, jobs, chunksize=max(1, math.ceil(len(jobs) / 40)))
    else:
        rows = [evaluate(j) for j in jobs]
    elapsed = time.perf_counter() - t0
    summary = summarize(rows)
    cmd = (f"python reports/contingency.py --count {a.count} --seed {a.seed} --steps "
           f"{a.steps} --jobs {a.jobs}")
    md = markdown(summary, cmd, elapsed)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(a.out.with_suffix(".md"), md)
    atomic_write_text(a.out.with_suffix(".json"), to_json(
        {"command": cmd, "elapsed_s": elapsed, "ranges": RANGES,
         "switchings": SWITCHINGS, "summary": summary, "rows": [asdict(r) for r in rows]}))
    print(md, end="")
    bad = {"certified designs that do not converge": summary["certified_not_converged"],
           "refuted designs that do not diverge": summary["refuted_not_diverged"]}
    for what, idx in bad.items():
        if idx:
            print(f"contingency.py: SOUNDNESS BUG: {what}: {idx}", file=sys.stderr)
    return 1 if any(bad.values()) else 0


if __name__ == "__main__":
    sys.exit(main())
