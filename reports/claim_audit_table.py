"""Print the Theorem 1 claim-audit tables of the committed tunes as Markdown (for the README).

Usage: ``python reports/claim_audit_table.py`` (after ``bash reports/claim_audit.sh``).
Reads ``reports/claim_audit/<scenario>/claim_audit.json`` and ``tune.json``; nothing is
typed by hand.
"""

from __future__ import annotations

import json
from pathlib import Path

ROOT = Path(__file__).resolve().parent / "claim_audit"


def _cbd(d: dict[str, int]) -> str:
    """converged / small / large / diverged, or converged / bounded / diverged for the
    tunes written before the four outcome classes (issue 20 item 5)."""
    if "small" in d:
        return f"{d['converged']} / {d['small']} / {d['large']} / {d['diverged']}"
    return f"{d['converged']} / {d['bounded']} / {d['diverged']}"


def _classes(rows) -> str:
    first = rows[0][1]["gain16_x_outcome"]["(16) holds"]
    return ("converged / small / large / diverged" if "small" in first
            else "converged / bounded / diverged")


def main() -> None:
    rows = []
    for p in sorted(ROOT.glob("*/claim_audit.json")):
        tune = json.loads((p.parent / "tune.json").read_text())
        rows.append((p.parent.name, json.loads(p.read_text()), tune))
    if not rows:
        print("no claim audit found: run bash reports/claim_audit.sh first")
        return
    print(f"Nominal run from the design's x0, counts {_classes(rows)} over every "
          "evaluated candidate:")
    print()
    print("| scenario | candidates (runs) | (16) holds | (16) fails | every Theorem-1 hypothesis "
          "holds | counterexamples found (written) | tune status | search time |")
    print("|---|---|---|---|---|---|---|---|")
    for name, a, t in rows:
        g = a["gain16_x_outcome"]
        th = a["theorem1_x_outcome"]["every Theorem-1 hypothesis holds"]
        print(f"| {name} | {a['candidates']} ({a['runs']}) | {_cbd(g['(16) holds'])} | "
              f"{_cbd(g['(16) fails'])} | {_cbd(th)} | {a['counterexamples_found']} "
              f"({len(a['counterexample_files'])}) | {t['status']} | "
              f"{t['elapsed_search_s']:.0f} s |")
    print()
    print("The same candidates split by the discrete-time reaching condition (a diagnostic, "
          "neither necessary nor sufficient; issue 16) "
          f"({_classes(rows)}):")
    print()
    keys = list(rows[0][1]["gain16_reaching_x_outcome"])
    print("| scenario | " + " | ".join(keys) + " |")
    print("|---|" + "---|" * len(keys))
    for name, a, _ in rows:
        m = a["gain16_reaching_x_outcome"]
        print(f"| {name} | " + " | ".join(_cbd(m[k]) for k in keys) + " |")
    print()
    print("Every campaign run (8 initial states per candidate), (16) holds / fails:")
    print()
    print("| scenario | (16) holds | (16) fails |")
    print("|---|---|---|")
    for name, a, _ in rows:
        g = a["gain16_x_outcome_all_runs"]
        print(f"| {name} | {_cbd(g['(16) holds'])} | {_cbd(g['(16) fails'])} |")
    print()
    ev = sorted({t["evaluator"] for _, _, t in rows} | {t["reaching_condition"]
                                                          for _, _, t in rows})
    print("Evaluated with: " + "; ".join(ev) + ".")


if __name__ == "__main__":
    main()
