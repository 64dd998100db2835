"""Print the verdict table of the committed paper reports as Markdown (for the README).

Usage: ``python reports/verdict_table.py`` (after ``bash reports/regenerate.sh``).
Reads ``reports/<name>/verification.json``; nothing is typed by hand.
"""

from __future__ import annotations

import json
from pathlib import Path

NAMES = ("paper_numerical", "paper_arm_step", "paper_arm_sine")


def main() -> None:
    root = Path(__file__).resolve().parent
    data = {n: json.loads((root / n / "verification.json").read_text()) for n in NAMES}
    keys: list[tuple[str, int | None, str]] = []
    for n in NAMES:
        for c in data[n]["checks"]:
            k = (c["name"], c["subsystem"], c["title"])
            if k[:2] not in [x[:2] for x in keys]:
                keys.append(k)
    print("| check | i | " + " | ".join(NAMES) + " |")
    print("|---|---|" + "---|" * len(NAMES))
    for name, sub, title in keys:
        cells = []
        for n in NAMES:
            found = [c for c in data[n]["checks"] if (c["name"], c["subsystem"]) == (name, sub)]
            if not found:
                cells.append("-")
                continue
            c = found[0]
            m = c["margin"]
            cells.append(c["verdict"] + ("" if not isinstance(m, float | int) else f" ({m:.3g})"))
        cell_title = title.replace("|", "\\|")
        print(f"| {cell_title} | {sub or ''} | " + " | ".join(cells) + " |")
    print()
    for n in NAMES:
        cnt = data[n]["counts"]
        kinds = data[n].get("pass_by_kind")
        by = (" (" + ", ".join(f"{v} {k}" for k, v in kinds.items() if v or k != "numerical")
              + ")") if kinds else ""
        print(f"- `{n}`: {cnt['PASS']} PASS{by}, {cnt['FAIL']} FAIL, {cnt['UNDECIDED']} "
              f"UNDECIDED (exit code {data[n]['exit_code']})")


if __name__ == "__main__":
    main()
