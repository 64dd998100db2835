"""Draw the claim audit of each committed tune as a readable grid (issue 20 item 6).

Usage: ``python reports/claim_audit_figure.py`` (after ``bash reports/claim_audit.sh``,
which runs it). For every ``reports/claim_audit/<scenario>/`` with ``tune.json`` and
``candidates.jsonl.gz`` it writes ``claim_audit_grid.png``: the k1 x k2 outcome maps of
the nominal run (outcome by colour; o: the gain inequality (16) holds, x: it fails),
one block of panels per subsystem i, one panel per half of the searched alpha_i,
beta_i and G_scale_i ranges (cut at their midpoints, as the strip figure of
``fsmc tune``). The panels of a subsystem share their k1 and k2 scales (the searched
ranges), the figure has one legend, and the dashed line is the one-step reaching
boundary c_r bbar (k1 + k2 bbar) = 1 of the design (sign switching). Everything is
read from the committed files; nothing is typed by hand.
"""

from __future__ import annotations

import gzip
import itertools
import json
import sys
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

ROOT = Path(__file__).resolve().parent / "claim_audit"
#: Outcome classes: the four of ``fsmc campaign`` / ``fsmc tune`` and ``bounded`` (small or
#: large) of the tunes written before them; each candidate's own label is drawn.
OUTCOMES = ("converged", "small", "bounded", "large", "diverged")
COLORS = {"converged": "tab:green", "small": "tab:olive", "bounded": "tab:orange",
          "large": "tab:orange", "diverged": "tab:red"}
CUTS = ("alpha", "beta", "G_scale")


def _candidates(folder: Path) -> list[dict]:
    with gzip.open(folder / "candidates.jsonl.gz", "rt", encoding="utf-8") as f:
        return [json.loads(line) for line in f if line.strip()]


def _bbar_line(design_file: Path, i: int) -> tuple[float, float] | None:
    """(bbar_i, c_{i,r}) of subsystem i of the scenario's design, if it can be read."""
    sys.path.insert(0, str(ROOT.parent.parent))
    try:
        from fsmc_sym.design.schema import load_design

        s = load_design(design_file).subsystems[i - 1]
        return float(s.bbar), float(s.C[-1])
    except (OSError, ValueError, IndexError):
        return None


def _panel(ax, cands: list[dict], i: int, sel, ranges: dict, line) -> None:
    """One k1 x k2 panel of subsystem i for the candidates ``sel`` picks."""
    for o in OUTCOMES:
        for holds, marker in ((True, "o"), (False, "x")):
            pts = [c for c in cands if sel(c) and c["nominal"]["outcome"] == o
                   and bool(c["hypotheses"]["gain_16"]) == holds]
            if pts:
                ax.scatter([c["params"][f"k1[{i}]"] for c in pts],
                           [c["params"][f"k2[{i}]"] for c in pts], s=16, marker=marker,
                           color=COLORS[o], linewidths=1.0)
    if line is not None and line[0] > 0 and line[1] > 0:
        b, c_r = line
        k1s = np.linspace(0.0, 1.0 / (c_r * b), 20)
        ax.plot(k1s, (1.0 / (c_r * b) - k1s) / b, "k--", lw=0.8)
    ax.set_xlim(*ranges[f"k1[{i}]"])
    ax.set_ylim(*ranges[f"k2[{i}]"])
    ax.grid(True, alpha=0.3)
    ax.tick_params(labelsize=7)


def _slices(ranges: dict, i: int) -> list[tuple[str, object]]:
    """(label, predicate) for every combination of halves of alpha_i, beta_i, G_scale_i."""
    cuts = [(n, f"{n}[{i}]", 0.5 * sum(ranges[f"{n}[{i}]"])) for n in CUTS
            if f"{n}[{i}]" in ranges]
    out = []
    for sides in itertools.product(("<", ">="), repeat=len(cuts)):
        label = ", ".join(f"{n} {s} {mid:.3g}" for (n, _, mid), s in zip(cuts, sides))
        def pred(c, sides=sides):
            return all((c["params"][k] < mid) == (s == "<")
                       for (_, k, mid), s in zip(cuts, sides))
        out.append((label or "all", pred))
    return out


def grid_figure(folder: Path) -> Figure:
    """The grid figure of one scenario folder."""
    tune = json.loads((folder / "tune.json").read_text())
    ranges = tune["searched"]["ranges"]
    cands = _candidates(folder)
    subs = sorted({int(k[3:-1]) for k in ranges if k.startswith("k1[")})
    cols = 4
    per = [_slices(ranges, i) for i in subs]
    rows = sum(-(-len(s) // cols) for s in per)
    fig = Figure(figsize=(2.4 * cols + 0.6, 2.15 * rows + 1.1), layout="constrained")
    fig.suptitle(f"{tune['design']}: k1 x k2 outcome maps of the nominal run "
                 f"({len(cands)} candidates)", fontsize=11)
    design_file = ROOT / "designs" / f"{folder.name}.toml"
    r0 = 0
    for i, slices in zip(subs, per):
        line = _bbar_line(design_file, i) if design_file.is_file() else None
        for j, (label, pred) in enumerate(slices):
            ax = fig.add_subplot(rows, cols, (r0 + j // cols) * cols + j % cols + 1)
            _panel(ax, cands, i, pred, ranges, line)
            ax.set_title(f"subsystem {i}: {label.replace(', ', chr(10))}", fontsize=7)
            if j % cols == 0:
                ax.set_ylabel(f"k2[{i}]", fontsize=8)
            if j // cols == (len(slices) - 1) // cols:
                ax.set_xlabel(f"k1[{i}]", fontsize=8)
        r0 += -(-len(slices) // cols)
    seen = {c["nominal"]["outcome"] for c in cands}
    handles = [Line2D([], [], ls="", marker="s", color=COLORS[o], label=o)
               for o in OUTCOMES if o in seen]
    handles += [Line2D([], [], ls="", marker="o", color="0.3", label="(16) holds"),
                Line2D([], [], ls="", marker="x", color="0.3", label="(16) fails"),
                Line2D([], [], ls="--", color="k", label="c_r bbar (k1 + k2 bbar) = 1")]
    fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), fontsize=8)
    return fig


def main() -> int:
    folders = sorted(p.parent for p in ROOT.glob("*/tune.json")
                     if (p.parent / "candidates.jsonl.gz").is_file())
    if not folders:
        print("no claim audit found: run bash reports/claim_audit.sh first")
        return 1
    for folder in folders:
        out = folder / "claim_audit_grid.png"
        grid_figure(folder).savefig(out, dpi=100)
        print(f"wrote {out.relative_to(ROOT.parent.parent)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
