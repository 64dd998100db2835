"""Print the verdict table of the committed paper reports as Markdown (for the README).

Usage: ``python reports/verdict_table.py [--root DIR]`` (after ``bash reports/regenerate.sh``).
Reads ``<root>/<name>/verification.json`` (root: this folder); nothing is typed by hand.

The rows are grouped by section (``verification.result.SECTIONS``): the closed-loop
certificate, which decides VERIFIED, the hypotheses of Theorem 1 (paper) and the
diagnostics. A JSON without the certificate (written before issue 16) shows it as
"not run", and its verdict is NOT VERIFIED.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's verification/

from verification.result import SECTIONS, VerificationResult, section_of

NAMES = ("paper_numerical", "paper_arm_step", "paper_arm_sine")

#: The certificate's cell when a JSON has no such check.
NOT_RUN = "not run"


def _cell(checks: list[dict[str, Any]]) -> str:
    if not checks:
        return "-"
    c = checks[0]
    m = c["margin"]
    return c["verdict"] + ("" if not isinstance(m, float | int) else f" ({m:.3g})")


def _rows(data: dict[str, dict[str, Any]]) -> dict[str, list[tuple[str, int | None, str]]]:
    """Per section key, the (name, subsystem, title) of every check, first seen first."""
    out: dict[str, list[tuple[str, int | None, str]]] = {s.key: [] for s in SECTIONS}
    for js in data.values():
        for c in js["checks"]:
            keys = out[section_of(c["name"])]
            if (c["name"], c["subsystem"]) not in [k[:2] for k in keys]:
                keys.append((c["name"], c["subsystem"], c["title"]))
    return out


def render(data: dict[str, dict[str, Any]]) -> str:
    """The Markdown table and the per-design verdict lines of ``{name: verification JSON}``."""
    names = list(data)
    lines = ["| check | i | " + " | ".join(names) + " |", "|---|---|" + "---|" * len(names)]
    rows = _rows(data)
    for sec in SECTIONS:
        lines.append(f"| **{sec.title}** | |" + " |" * len(names))
        if sec.key == "certificate" and not rows["certificate"]:
            lines.append("| Closed-loop certificate | | " + " | ".join([NOT_RUN] * len(names))
                         + " |")
        for name, sub, title in rows[sec.key]:
            cells = []
            for n in names:
                found = [c for c in data[n]["checks"] if (c["name"], c["subsystem"]) == (name, sub)]
                cells.append(NOT_RUN if not found and sec.key == "certificate" else _cell(found))
            cell_title = title.replace("|", "\\|")
            lines.append(f"| {cell_title} | {sub or ''} | " + " | ".join(cells) + " |")
    lines.append("")
    for n in names:
        res = VerificationResult.from_dict(data[n])
        ov, pp = res.overall(), res.overall(paper=True)
        cert = ov.certificate.value if ov.certificate_run else NOT_RUN
        lines.append(f"- `{n}`: {ov.label} (closed-loop certificate: {cert}; exit code "
                     f"{ov.exit_code}, with `--paper` {pp.exit_code}); {res.counts_text()}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    """Print the table of the committed reports (or of ``--root DIR``)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, default=Path(__file__).resolve().parent,
                    help="folder holding <name>/verification.json (default: reports/)")
    args = ap.parse_args(argv)
    data = {n: json.loads((args.root / n / "verification.json").read_text()) for n in NAMES}
    print(render(data))


if __name__ == "__main__":
    main()
