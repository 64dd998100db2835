"""Structure of the plant class (1): f_i may depend on its own input u_i only.

The class (1) of the paper (equations.md section 1) is::

    y_{i,k+r_i} = f_i(x_k, u_{i,k}) + d_i(x_k),      i = 1..m

so the i-th new output is driven by u_i and by no other input, d_i depends on
the state only, and -- for the method to make sense at all (Assumption 1) --
f_i does depend on u_i. :func:`check_structure` decides this exactly on the
expression as written (constants exact, float ``plant.options`` and ``Ts`` as
the decimals written): the symbolic derivative df_i/du_j of
:mod:`verification._symdiff` is

* independent -- a structural zero (f_i does not reference u_j) or an exact
  normal form 0 (``(u2 + 0.1)^2 - u2^2 - 0.2 u2`` in u2, ``sin(u1)^2 +
  cos(u1)^2`` in u1), a proof that df_i/du_j = 0 wherever f_i is defined;
* dependent -- its exact interval enclosure at a probe point (exact rationals)
  excludes 0, a proof with a witness; never a float derivative (1.7e-16 of a
  derivative that is identically 0 is no witness);
* else undecided.

"f_i depends on u_i" needs df_i/du_i proved nonzero at some point.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import casadi as ca
import numpy as np

from fsmc_sym.blocks.plant import Plant, make_plant

from . import _symdiff as _sd
from .intervals import EnclosureBudget, EnclosureError, Expr, Interval, enclose, sfloat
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
    spec = design.plant_spec
    syms: dict[str, Any] = {f"plant.options.{k}": ca.SX.sym(f"plant_{k}") for k in nums}
    if ts_symbolic:
        syms["simulation.Ts"] = ca.SX.sym("Ts")
    opts = {**dict(spec.options), **{k: syms[f"plant.options.{k}"] for k in nums}}
    try:
        plant = make_plant(name=spec.name if spec.module is None else None,
                           module=spec.module, Ts=syms.get("simulation.Ts", design.Ts),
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
        return ExactPlant(_graph_fn(x, u, fx), design.n, design.m, [], [], None)
    nums = _numeric_options(design)
    names = [f"plant.options.{k}" for k in nums] + ["simulation.Ts"]
    # a user module was allowed when the design was loaded (its import is cached)
    built = _rebuild(design, nums, True) or _rebuild(design, nums, False)
    if built is None:
        x, u, fx, _ = _symbolic_f(design.plant)
        bad = _not_double_decimals(design, names)
        why = (None if not bad else
               f"{', '.join(bad)} is not the shortest decimal of a double and the plant "
               f"cannot take it as a symbol: a proof would be on its nearest double")
        return ExactPlant(_graph_fn(x, u, fx), design.n, design.m, [], [], why)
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


def _graph_fn(x: Any, u: Any, fx: Any) -> ca.Function:
    """``(x, u, p) -> f`` as an SX Function (an MX graph expanded), p empty."""
    if isinstance(fx, ca.SX):
        return ca.Function("f_exact", [x, u, ca.SX(0, 1)], [fx])
    return ca.Function("f_exact", [x, u, ca.MX(0, 1)], [fx]).expand()


@dataclass
class _Pair:
    """What is proven about df_i/du_j (0-based i, j)."""

    i: int
    j: int
    structural: bool
    status: str = "independent"  # "independent", "dependent" or "undecided"
    how: str = "structural: f_i does not reference u_j"
    witness: dict[str, Any] | None = None


def _probe_points(n: int, m: int, probes: int, seed: int) -> list[list[Fraction]]:
    """The origin and ``probes`` random points of [-1, 1]^(n+m), as exact rationals."""
    rng = np.random.default_rng(seed)
    pts = np.vstack([np.zeros((1, n + m)), rng.uniform(-1.0, 1.0, size=(probes, n + m))])
    return [[Fraction(float(v)) for v in row] for row in pts]


def _decide_pair(pair: _Pair, d: Expr, pts: list[list[Fraction]], params: list[Fraction],
                 n: int, deadline: float) -> None:
    """Stage: identically zero (normal form) -> independent; an exact point enclosure of the
    derivative that excludes 0 -> dependent (witness); else undecided."""
    if _sd.is_identically_zero(d.graph, d.node):
        pair.status, pair.how = "independent", ("proved: df_i/du_j is identically 0 (exact "
                                                "normal form of the expression as written)")
        return
    for p in pts:
        left = deadline - time.perf_counter()
        if left <= 0:
            break
        try:
            e = enclose(d, [Interval.point(q) for q in p + params], max_seconds=left)
        except (EnclosureError, EnclosureBudget):
            continue
        if e.lo > 0 or e.hi < 0:
            mid = (e.lo + e.hi) / 2
            pair.status, pair.how = "dependent", ("proved: the exact enclosure of df_i/du_j "
                                                  "at the witness excludes 0")
            pair.witness = {"x": [float(q) for q in p[:n]], "u": [float(q) for q in p[n:]],
                            "value": sfloat(mid), "enclosure": [sfloat(e.lo), sfloat(e.hi)]}
            return
    pair.status, pair.how = "undecided", ("df_i/du_j is neither proved identically 0 nor "
                                          "proved nonzero at a probe point")


def _pairs(plant: Any, ex: ExactPlant | None, probes: int, seed: int,
           max_seconds: float) -> tuple[list[list[_Pair]], str]:
    """Stage: every (f_i, u_j) decided; returns the m x m pairs and the graph kind."""
    n, m = ex.n if ex else plant.n, ex.m if ex else plant.m
    pts = _probe_points(n, m, probes, seed)
    deadline = time.perf_counter() + max_seconds
    if ex is None:  # no exact graph: structural independence only
        _x, u, fx, _ = _symbolic_f(plant)
        sp = ca.jacobian(fx, u).sparsity()
        return [[_Pair(i, j, bool(sp.has_nz(i, j)),
                       "undecided" if sp.has_nz(i, j) else "independent",
                       "no exact graph (MX-only plant): a structural dependency is not decided"
                       if sp.has_nz(i, j) else "structural: f_i does not reference u_j")
                 for j in range(m)] for i in range(m)], "MX"
    g, outs = _sd.from_casadi(ex.fn)
    nv = n + m + len(ex.p_values)
    out = []
    for i in range(m):
        row = []
        for j in range(m):
            dk = g.diff(outs[i], n + j)
            pair = _Pair(i, j, dk is not None)
            if dk is not None:
                _decide_pair(pair, Expr(g, dk, nv), pts, list(ex.p_values), n, deadline)
            row.append(pair)
        out.append(row)
    return out, "SX"


def _exact_or_none(plant: Any) -> tuple[ExactPlant | None, str | None]:
    try:
        ex = exact_plant(plant)
        _sd.from_casadi(ex.fn)
    except (ValueError, RuntimeError, NotImplementedError, TypeError) as exc:
        return None, f"{type(exc).__name__}: {exc}"
    return ex, None


def _coupling(p: _Pair) -> dict[str, Any]:
    w = p.witness or {}
    return {"f": p.i + 1, "u": p.j + 1,
            "max_abs_derivative": abs(w["value"]) if w else None,
            "value": w.get("value"), "witness": {"x": w.get("x"), "u": w.get("u")} if w else None,
            "derivative": f"df_{p.i + 1}/du_{p.j + 1}", "how": p.how}


def _structure_result(verdict: Verdict, message: str, evidence: dict[str, Any]) -> CheckResult:
    return CheckResult(name="structure", title="Structure of class (1)", verdict=verdict,
                       subsystem=None, margin=None, tolerance=None, kind="proof",
                       message=message, evidence=evidence)


def _structure_evidence(pairs: list[list[_Pair]], graph: str, plant: Plant, probes: int,
                        seed: int, blocker: str | None) -> dict[str, Any]:
    m = len(pairs)
    cross = [p for row in pairs for p in row if p.i != p.j]
    own = [pairs[i][i] for i in range(m)]
    ev: dict[str, Any] = {
        "dependency_matrix": [[p.structural for p in row] for row in pairs],
        "couplings": [_coupling(p) for p in cross if p.status == "dependent"],
        "structural_only_couplings": [_coupling(p) for p in cross if p.status == "undecided"],
        "own_input_missing": [p.i + 1 for p in own if p.status == "independent"],
        "own_input": [{"f": p.i + 1, "status": p.status, "how": p.how, "witness": p.witness}
                      for p in own],
        "d_depends_on_u": False,
        "d_note": "d(x) is a Function of x only: it cannot depend on u",
        "method": "exact symbolic df_i/du_j of the graph as written (constants exact): "
                  "structural zero or exact normal form 0 proves independence, an exact "
                  "enclosure excluding 0 at a probe point proves dependence",
        "graph": graph,
        "probes": probes + 1,
        "seed": int(seed),
        "state_labels": _state_labels(plant),
    }
    if blocker is not None:
        ev["exact_graph_unavailable"] = blocker
    return ev


def _blocked(ev: dict[str, Any], why: str) -> CheckResult:
    """UNDECIDED: the graph does not hold the design-file decimals (see ExactPlant.blocker)."""
    ev["exact_graph_blocker"] = why
    return _structure_result(Verdict.UNDECIDED, f"not decided on the decimals as written: "
                             f"{why}", ev)


def check_structure(plant: Plant, *, probes: int = 32, seed: int = 0,
                    max_seconds: float = 10.0) -> CheckResult:
    """Check that the plant belongs to the class (1): f_i depends on u_i and on no u_j.

    Parameters
    ----------
    plant : fsmc_sym.Plant
        The plant, or a :class:`~fsmc_sym.design.schema.Design` (then its float
        ``plant.options`` and ``Ts`` enter as the decimals written).
    probes : int
        Number of random probe points in ``[-1, 1]^(n+m)`` (plus the origin),
        exact rationals, at which a derivative is enclosed exactly.
    seed : int
        Seed of the probe points.
    max_seconds : float
        Time budget of all the probe enclosures.

    Returns
    -------
    CheckResult
        Name ``"structure"``, kind ``"proof"``. For each pair the exact
        symbolic df_i/du_j (:mod:`verification._symdiff`) is *independent*
        (a structural zero, or an exact normal form 0: ``(u2 + 0.1)^2 - u2^2 -
        0.2 u2`` has derivative 0 in u2), *dependent* (its exact enclosure at a
        probe point excludes 0) or undecided. FAIL when some f_i is proven to
        depend on u_j (j != i) -- ``"f_1 depends on u_2"`` -- or proven not to
        depend on u_i (``sin(u1)^2 + cos(u1)^2``). UNDECIDED when a cross or
        own dependency is neither proven nor disproven.

    Notes
    -----
    Evidence keys: ``dependency_matrix`` (structural references, m x m),
    ``couplings`` (proven, each with its witness), ``structural_only_couplings``
    (undecided), ``own_input_missing``, ``own_input`` (per i: status, how,
    witness), ``d_depends_on_u`` (always False), ``graph``, ``probes``, ``seed``.
    """
    if isinstance(probes, bool) or not isinstance(probes, int) or probes < 0:
        raise ValueError(f"check_structure: probes must be an integer >= 0, got {probes!r}")
    bare = _resolve_plant(plant)
    ex, blocker = _exact_or_none(plant if not isinstance(plant, Plant) else bare)
    pairs, graph = _pairs(bare, ex, probes, seed, max_seconds)
    ev = _structure_evidence(pairs, graph, bare, probes, seed, blocker)
    if ex is not None and ex.blocker is not None:
        return _blocked(ev, ex.blocker)
    return _structure_verdict(pairs, ev, bare.m)


def _structure_verdict(pairs: list[list[_Pair]], ev: dict[str, Any], m: int) -> CheckResult:
    """Stage: FAIL on a proven violation, UNDECIDED on an open pair, else PASS."""
    problems = [f"f_{c['f']} depends on u_{c['u']}" for c in ev["couplings"]]
    problems += [f"f_{i} does not depend on u_{i} (uncontrollable by its own input)"
                 for i in ev["own_input_missing"]]
    if problems:
        return _structure_result(Verdict.FAIL, "; ".join(problems) + ": plant is outside the "
                                 "class (1) (f_i may depend on u_i only)", ev)
    open_cross = ev["structural_only_couplings"]
    open_own = [p.i + 1 for i in range(m) for p in [pairs[i][i]] if p.status == "undecided"]
    if open_cross or open_own:
        parts = []
        if open_cross:
            names = ", ".join(f"f_{c['f']} on u_{c['u']}" for c in open_cross)
            parts.append(f"the expression graph references a cross input ({names}) but its "
                         f"derivative is neither proved identically 0 nor proved nonzero at "
                         f"any of the {ev['probes']} probe points")
        if open_own:
            parts.append("df_i/du_i != 0 is not proved at any probe point for i = "
                         + ", ".join(map(str, open_own)))
        return _structure_result(Verdict.UNDECIDED, "; ".join(parts) + ": cannot decide", ev)
    return _structure_result(
        Verdict.PASS, f"each f_i depends on its own input u_i and on no other input "
                      f"({m} subsystems; d depends on x only)", ev)
