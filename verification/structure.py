"""Structure of the plant class (1): f_i may depend on its own input u_i only.

The class (1) of the paper (equations.md section 1) is::

    y_{i,k+r_i} = f_i(x_k, u_{i,k}) + d_i(x_k),      i = 1..m

so the i-th new output is driven by u_i and by no other input, d_i depends on
the state only, and -- for the method to make sense at all (Assumption 1) --
f_i does depend on u_i. :func:`check_structure` reads that off the CasADi
expression graph of the plant: ``casadi.depends_on(f_i(x, u), u_j)``.

A structural dependency of f_i on u_j (j != i) is confirmed numerically by
evaluating df_i/du_j at probe points (the witness with the largest magnitude
is reported). A dependency that is present in the graph but vanishes at every
probe point (e.g. ``0 * sin(u_2)`` written in a way CasADi does not simplify)
cannot be decided structurally and gives UNDECIDED. Structural
*independence* is a proof: an expression that does not reference u_j has
df_i/du_j = 0 everywhere.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from fsmc_sym.blocks.plant import Plant

from .result import CheckResult, Verdict

__all__ = ["check_structure"]


def _state_labels(plant: Plant) -> list[str]:
    """Names of the state entries in the equations.md layout, e.g. ``y1_k+1``."""
    out = []
    for i, ri in enumerate(plant.r, start=1):
        for j in range(ri):
            out.append(f"y{i}_k" if j == 0 else f"y{i}_k+{j}")
    return out


def _input_labels(plant: Plant) -> list[str]:
    """Names of the inputs, ``u1_k``, ``u2_k``, ..."""
    return [f"u{i}_k" for i in range(1, plant.m + 1)]


def _symbolic_f(plant: Plant) -> tuple[Any, Any, Any, Any]:
    """Symbols ``x, u`` and the expressions ``f(x, u)``, ``d(x)`` (SX if possible, else MX)."""
    for sym in (ca.SX, ca.MX):
        x = sym.sym("x", plant.n)
        u = sym.sym("u", plant.m)
        try:
            return x, u, plant.f(x, u), plant.d(x)
        except (RuntimeError, NotImplementedError, TypeError):  # MX-only Function
            continue
    raise ValueError(f"plant {plant.name!r}: f(x, u) cannot be evaluated symbolically")


def _resolve_plant(plant: Any) -> Plant:
    if isinstance(plant, Plant):
        return plant
    inner = getattr(plant, "plant", None)
    if isinstance(inner, Plant):
        return inner
    raise TypeError(f"check_structure(plant): expected a fsmc_sym.Plant (or a Design), "
                    f"got {type(plant).__name__}")


def check_structure(plant: Plant, *, probes: int = 32, seed: int = 0) -> CheckResult:
    """Check that the plant belongs to the class (1): f_i depends on u_i and on no u_j.

    Parameters
    ----------
    plant : fsmc_sym.Plant
        The plant (a :class:`~fsmc_sym.design.schema.Design` is accepted too; its
        ``plant`` is used).
    probes : int
        Number of random probe points in ``[-1, 1]^(n+m)`` (plus the origin)
        at which a structural cross-dependency is evaluated numerically.
    seed : int
        Seed of the probe points.

    Returns
    -------
    CheckResult
        Name ``"structure"``, kind ``"proof"``. FAIL when some f_i depends
        on u_j (j != i) -- the message names each coupling, e.g.
        ``"f_1 depends on u_2"`` -- or when some f_i does not depend on u_i
        (uncontrollable by its own input). UNDECIDED when a cross-dependency
        is present in the graph but vanished at every probe point.

    Notes
    -----
    Evidence keys: ``dependency_matrix`` (m x m booleans, row i = f_i,
    column j = u_j), ``couplings`` (each with ``f``, ``u``, the largest
    probed ``|df_i/du_j|`` and its witness point ``x``, ``u``),
    ``own_input_missing`` (1-based i with f_i independent of u_i),
    ``d_depends_on_u`` (always False: ``d(x)`` has no input u),
    ``graph`` (SX or MX), ``probes``, ``seed``.
    """
    plant = _resolve_plant(plant)
    if isinstance(probes, bool) or not isinstance(probes, int) or probes < 0:
        raise ValueError(f"check_structure: probes must be an integer >= 0, got {probes!r}")
    n, m = plant.n, plant.m
    x, u, fx, _ = _symbolic_f(plant)
    if isinstance(fx, ca.SX):
        dep = [[bool(ca.depends_on(fx[i], u[j])) for j in range(m)] for i in range(m)]
    else:  # MX: structural Jacobian sparsity
        sp = ca.jacobian(fx, u).sparsity()
        dep = [[bool(sp.has_nz(i, j)) for j in range(m)] for i in range(m)]
    # d(x) has no u argument (Plant checks its signature): it cannot depend on u.
    d_dep_u = False
    jac = ca.Function("jac_fu", [x, u], [ca.jacobian(fx, u)])
    rng = np.random.default_rng(seed)
    pts = np.vstack([np.zeros((1, n + m)), rng.uniform(-1.0, 1.0, size=(probes, n + m))])
    couplings: list[dict[str, Any]] = []
    undecided: list[dict[str, Any]] = []
    cross = [(i, j) for i in range(m) for j in range(m) if i != j and dep[i][j]]
    if cross:
        Js = [np.asarray(jac(p[:n], p[n:])) for p in pts]
        for i, j in cross:
            vals = np.array([J[i, j] for J in Js])
            mags = np.where(np.isfinite(vals), np.abs(vals), -1.0)
            best = int(np.argmax(mags))
            entry = {"f": i + 1, "u": j + 1, "max_abs_derivative": float(np.abs(vals[best])),
                     "value": float(vals[best]),
                     "witness": {"x": pts[best, :n].tolist(), "u": pts[best, n:].tolist()},
                     "derivative": f"df_{i + 1}/du_{j + 1}"}
            if mags[best] > 0.0:
                couplings.append(entry)
            else:
                undecided.append(entry)
    missing = [i + 1 for i in range(m) if not dep[i][i]]
    evidence: dict[str, Any] = {
        "dependency_matrix": dep,
        "couplings": couplings,
        "structural_only_couplings": undecided,
        "own_input_missing": missing,
        "d_depends_on_u": d_dep_u,
        "d_note": "d(x) is a Function of x only: it cannot depend on u",
        "method": "casadi.depends_on(f_i(x, u), u_j) on the expression graph; "
                  "cross-dependencies confirmed by evaluating df_i/du_j at probe points",
        "graph": "SX" if isinstance(fx, ca.SX) else "MX",
        "probes": int(pts.shape[0]),
        "seed": int(seed),
        "state_labels": _state_labels(plant),
    }
    problems = [f"f_{c['f']} depends on u_{c['u']}" for c in couplings]
    problems += [f"f_{i} does not depend on u_{i} (uncontrollable by its own input)"
                 for i in missing]
    if problems:
        return CheckResult(
            name="structure", title="Structure of class (1)", verdict=Verdict.FAIL,
            subsystem=None, margin=None, tolerance=None, kind="proof",
            message="; ".join(problems) + ": plant is outside the class (1) "
                    "(f_i may depend on u_i only)",
            evidence=evidence)
    if undecided:
        names = ", ".join(f"f_{c['f']} on u_{c['u']}" for c in undecided)
        return CheckResult(
            name="structure", title="Structure of class (1)", verdict=Verdict.UNDECIDED,
            subsystem=None, margin=None, tolerance=None, kind="proof",
            message=f"the expression graph references a cross input ({names}) but the "
                    f"derivative vanished at all {pts.shape[0]} probe points: cannot decide",
            evidence=evidence)
    return CheckResult(
        name="structure", title="Structure of class (1)", verdict=Verdict.PASS,
        subsystem=None, margin=None, tolerance=None, kind="proof",
        message=f"each f_i depends on its own input u_i and on no other input "
                f"({m} subsystems; d depends on x only)",
        evidence=evidence)
