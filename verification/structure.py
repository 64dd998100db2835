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

from dataclasses import dataclass
from fractions import Fraction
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


@dataclass
class ExactPlant:
    """The plant's ``f(x, u)`` with the design-file numbers that reach it exact.

    ``fn`` is the SX Function ``(x, u, p) -> f`` where ``p`` holds the numeric
    ``plant.options`` (and ``Ts`` when the plant accepts it as a symbol) whose exact
    decimals are ``p_values``; ``p_names`` names them (``plant.options.b``,
    ``simulation.Ts``). ``blocker`` says why a proof on this graph would not be on
    the decimals as written (a number that is not the shortest decimal of its double
    and could not be made a symbol), else None.
    """

    fn: ca.Function
    n: int
    m: int
    p_names: list[str]
    p_values: list[Fraction]
    blocker: str | None


def _numeric_options(design: Any) -> dict[str, Any]:
    """The float-valued plant options (an integer is exact as it is, and often a size)."""
    return {k: v for k, v in design.plant_spec.options if isinstance(v, float)}


def _rebuild(design: Any, nums: dict[str, Any], ts_symbolic: bool
             ) -> tuple[Any, dict[str, Any]] | None:
    """The built-in plant rebuilt with ``nums`` (and Ts) as SX symbols, or None."""
    from fsmc_sym.blocks.plant import make_plant

    spec = design.plant_spec
    syms: dict[str, Any] = {f"plant.options.{k}": ca.SX.sym(f"plant_{k}") for k in nums}
    if ts_symbolic:
        syms["simulation.Ts"] = ca.SX.sym("Ts")
    opts = {**dict(spec.options), **{k: syms[f"plant.options.{k}"] for k in nums}}
    try:
        plant = make_plant(name=spec.name, Ts=syms.get("simulation.Ts", design.Ts),
                           options=opts)
        x, u = ca.SX.sym("x", plant.n), ca.SX.sym("u", plant.m)
        fx = plant.f(x, u)
        if not isinstance(fx, ca.SX):
            return None
    except Exception:
        return None
    return (x, u, fx), syms


def _not_double_decimals(design: Any, names: list[str]) -> list[str]:
    """The fields among ``names`` whose decimal is not the shortest decimal of its double."""
    out = []
    for name in names:
        v = design.Ts if name == "simulation.Ts" else dict(design.plant_spec.options)[
            name.split(".", 2)[2]]
        q = design.exact_value(name, v)
        if q != Fraction(repr(float(v))):
            out.append(f"{name} = {q}")
    return out


def exact_plant(design: Any) -> ExactPlant:
    """:class:`ExactPlant` of a design (a bare Plant: its graph as is)."""
    if isinstance(design, Plant):
        x, u, fx, _ = _symbolic_f(design)
        return ExactPlant(ca.Function("f_exact", [x, u, ca.SX(0, 1)], [fx]), design.n,
                          design.m, [], [], None)
    nums = _numeric_options(design)
    names = [f"plant.options.{k}" for k in nums] + ["simulation.Ts"]
    built = None
    if design.plant_spec.module is None:
        built = _rebuild(design, nums, True) or _rebuild(design, nums, False)
    if built is None:
        x, u, fx, _ = _symbolic_f(design.plant)
        bad = _not_double_decimals(design, names)
        why = (None if not bad else
               f"{', '.join(bad)} is not the shortest decimal of a double and the plant "
               f"cannot take it as a symbol: a proof would be on its nearest double")
        return ExactPlant(ca.Function("f_exact", [x, u, ca.SX(0, 1)], [fx]), design.n,
                          design.m, [], [], why)
    (x, u, fx), syms = built
    keys = list(syms)
    vals = [design.exact_value(k, design.Ts if k == "simulation.Ts" else nums[k.split(".", 2)[2]])
            for k in keys]
    bad = [] if "simulation.Ts" in syms else _not_double_decimals(design, ["simulation.Ts"])
    why = (f"{bad[0]} is not the shortest decimal of a double and the plant cannot take Ts "
           f"as a symbol" if bad else None)
    p = ca.vertcat(*syms.values()) if syms else ca.SX(0, 1)
    return ExactPlant(ca.Function("f_exact", [x, u, p], [fx]), design.n, design.m, keys,
                      vals, why)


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
