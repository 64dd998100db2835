"""The exact rationals of a subsystem's design numbers (private; equations.md section 10)."""

from __future__ import annotations

from fractions import Fraction
from typing import Any

import numpy as np

from fsmc_sym.base.exact import exact_value

__all__: list[str] = []


def subsystem_exact(design: Any, i: int) -> dict[str, Any]:
    """Exact values of subsystem ``i`` (1-based): scalars as Fractions, vectors as lists.

    ``G`` is a Fraction (scalar form), a list (diagonal) or a list of lists (full), each
    entry the decimal as written in the design file (the design keeps G unsymmetrized,
    so every entry's double is the nearest double of its decimal).
    """
    s = design.subsystems[i - 1]
    p = f"subsystems[{i}]"

    def ev(name: str, value: Any) -> Fraction:
        return exact_value(design, f"{p}.{name}", value)

    out: dict[str, Any] = {
        "C": [ev(f"C[{j}]", c) for j, c in enumerate(s.C)],
        "a": [ev(f"a[{j}]", c) for j, c in enumerate(s.a)],
    }
    for name in ("bbar", "alpha", "beta", "eps_h", "k1", "k2", "boundary_layer"):
        out[name] = ev(name, getattr(s, name))
    G = np.asarray(s.G)
    if s.G_kind == "scalar":
        out["G"] = ev("G", float(G))
    elif s.G_kind == "diagonal":
        out["G"] = [ev(f"G[{j}]", float(g)) for j, g in enumerate(G.tolist())]
    else:
        out["G"] = [[ev(f"G[{r}][{c}]", float(g)) for c, g in enumerate(row)]
                    for r, row in enumerate(G.tolist())]
    return out
