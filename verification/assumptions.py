"""Assumptions 1 and 2 of the paper on a compact box: proved by intervals, falsified by sampling.

equations.md section 8::

    Assumption 1: df_i/du_i has a constant sign (taken > 0) on Omega
    Assumption 2: 0 < df_i/du_i <= bbar_i              on Omega

The derivative df_i/du_i is taken from the CasADi graph of the plant
(``casadi.jacobian`` of f_i w.r.t. u_i), so it is the model's exact
derivative. Two steps per subsystem:

1. a fast *falsifier*: its extrema over the box ``Omega x U`` are searched on
   a grid containing the box corners, random points, then with a local
   optimizer (IPOPT) started from the best points;
2. a *proof* (:mod:`verification.intervals`): rigorous interval evaluation of
   the derivative's SX graph with branch-and-bound over the box, deciding on
   exact rationals (bbar_i the design file's decimal, graph constants
   ``Fraction(repr(c))``). PASS (kind ``"proof"``) when every box is enclosed
   in (0, bbar_i]; FAIL (kind ``"proof"``) with a witness point whose exact
   enclosure violates the bound; UNDECIDED with the unresolved boxes when the
   budget (``verification.interval_max_boxes`` / ``interval_max_seconds``)
   runs out. With ``interval_max_boxes = 0``, or a graph the interval
   evaluator cannot read (an MX-only plant, an unsupported operation), the
   sampled verdict stands and says so (kind ``"sampled"``).

Only the variables the derivative actually depends on (structurally) are
sampled, so e.g. ``df_1/du_1 = 1.1 + 0.3 cos(2 y_{2,k})`` of the paper's
example is searched on a fine 1-D grid over y_{2,k}.

The box
-------
``design.verification.omega_lower/upper`` (x) and ``u_lower/upper`` (u) when
given. Otherwise the box of the simulated trajectory: the rows of
``sim_result.states[:, :n]`` and ``sim_result.u`` that are finite and within
``simulation.divergence_threshold`` (the last state of a diverged run may be
the exploding one), each side widened by::

    omega_margin * max(width, 1e-3 * max(1, |center|))

so a coordinate that never moved still gets a box of positive width.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import casadi as ca
import numpy as np

from fsmc_sym.base._signals import deferred_signals
from fsmc_sym.base.exact import to_exact

from .intervals import BoundProof, EnclosureError, Expr, Interval, prove_bounds, sfloat
from .result import CheckResult, Verdict
from .structure import ExactPlant, _input_labels, _state_labels, _symbolic_f, exact_plant

__all__ = ["check_assumptions", "omega_box"]

#: Upper bound on the number of grid points (corners included) per derivative.
MAX_GRID = 5000
#: IPOPT starts per extremum (best sampled points; plus the box center).
N_STARTS = 3
#: IPOPT iteration limit per start.
MAX_ITER = 60


def _trajectory_box(design, sim_result) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                 np.ndarray, dict[str, Any]]:
    n = design.n
    thr = design.simulation.divergence_threshold
    X = np.asarray(sim_result.states, dtype=float)[:, :n]
    U = np.asarray(sim_result.u, dtype=float)
    okx = np.all(np.isfinite(X) & (np.abs(X) <= thr), axis=1)
    oku = np.all(np.isfinite(U) & (np.abs(U) <= thr), axis=1) if U.size else np.zeros(0, bool)
    X, U = X[okx], U[oku]
    if X.shape[0] == 0 or U.shape[0] == 0:
        raise ValueError("check_assumptions: the simulated trajectory has no finite state or "
                         "input row to build the box Omega from; give "
                         "verification.omega_lower/upper and u_lower/upper")
    info = {"state_rows_used": int(X.shape[0]), "input_rows_used": int(U.shape[0]),
            "state_rows_dropped": int((~okx).sum()), "input_rows_dropped": int((~oku).sum())}
    return X.min(0), X.max(0), U.min(0), U.max(0), info


def _widen(lo: np.ndarray, hi: np.ndarray, margin: float) -> tuple[np.ndarray, np.ndarray]:
    width = hi - lo
    center = 0.5 * (hi + lo)
    pad = margin * np.maximum(width, 1e-3 * np.maximum(1.0, np.abs(center)))
    return lo - pad, hi + pad


def omega_box(design, sim_result=None) -> dict[str, Any]:
    """The compact box Omega x U of Assumptions 1-2 (see the module docstring).

    Parameters
    ----------
    design : fsmc_sym.Design
    sim_result : fsmc_sym.SimulationResult, optional
        Used only for the parts of the box the design does not give;
        simulated with :func:`fsmc_sym.simulate` when needed and not given.

    Returns
    -------
    dict
        ``x_lower``, ``x_upper`` (n), ``u_lower``, ``u_upper`` (m) as lists,
        ``x_source`` / ``u_source`` (``"design"`` or ``"trajectory"``),
        ``omega_margin`` and, for a trajectory box, the rows used.
    """
    ver = design.verification
    out: dict[str, Any] = {"omega_margin": ver.omega_margin}
    need_traj = ver.omega_lower is None or ver.u_lower is None
    if need_traj:
        if sim_result is None:
            from fsmc_sym.model.loop import simulate

            sim_result = simulate(design)
        xlo, xhi, ulo, uhi, info = _trajectory_box(design, sim_result)
        out["trajectory"] = info | {"diverged": bool(sim_result.diverged),
                                    "steps_kept": int(sim_result.n_steps)}
    if ver.omega_lower is not None:
        out["x_lower"], out["x_upper"] = list(ver.omega_lower), list(ver.omega_upper)
        out["x_source"] = "design"
    else:
        lo, hi = _widen(xlo, xhi, ver.omega_margin)
        out["x_lower"], out["x_upper"] = lo.tolist(), hi.tolist()
        out["x_source"] = "trajectory"
    if ver.u_lower is not None:
        out["u_lower"], out["u_upper"] = list(ver.u_lower), list(ver.u_upper)
        out["u_source"] = "design"
    else:
        lo, hi = _widen(ulo, uhi, ver.omega_margin)
        out["u_lower"], out["u_upper"] = lo.tolist(), hi.tolist()
        out["u_source"] = "trajectory"
    return out


def _grid(lo: np.ndarray, hi: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, dict]:
    """Corners + a regular grid with at most MAX_GRID points (columns = points)."""
    D = lo.shape[0]
    g = max(2, math.floor(MAX_GRID ** (1.0 / D) + 1e-9))
    if g ** D <= MAX_GRID:  # the regular grid with endpoints contains every corner
        axes = [np.linspace(lo[j], hi[j], g) for j in range(D)]
        mesh = np.meshgrid(*axes, indexing="ij")
        pts = np.vstack([a.ravel() for a in mesh])
        return pts, {"grid_per_axis": g, "grid_points": int(pts.shape[1]),
                     "corners": 2 ** D, "all_corners": True}
    # 2^D > MAX_GRID: a random subset of the corners
    bits = rng.integers(0, 2, size=(D, MAX_GRID))
    pts = lo[:, None] + bits * (hi - lo)[:, None]
    return pts, {"grid_per_axis": 2, "grid_points": int(pts.shape[1]),
                 "corners": 2 ** D, "all_corners": False}


def _point(full_center: np.ndarray, deps: list[int], v: np.ndarray, n: int) -> dict[str, Any]:
    p = full_center.copy()
    p[deps] = v
    return {"x": p[:n].tolist(), "u": p[n:].tolist()}


class _Search:
    """Extrema of one derivative over the box (grid + random + IPOPT)."""

    def __init__(self, dfun: ca.Function, n: int, deps: list[int], lo: np.ndarray,
                 hi: np.ndarray, samples: int, rng: np.random.Generator) -> None:
        self.deps = deps
        self.lo, self.hi = lo[deps], hi[deps]
        center = 0.5 * (lo + hi)
        if deps:
            # the derivative as an expression of the variables it depends on only
            sym = ca.SX if dfun.is_a("SXFunction") else ca.MX
            self.vs = sym.sym("v", len(deps))
            parts = [self.vs[deps.index(j)] if j in deps else float(center[j])
                     for j in range(lo.shape[0])]
            self.expr = dfun(ca.vertcat(*parts[:n]), ca.vertcat(*parts[n:]))
            self.fun = ca.Function("dfdu", [self.vs], [self.expr])
            self.const = None
        else:
            self.vs = self.expr = self.fun = None
            self.const = float(np.asarray(dfun(center[:n], center[n:])).ravel()[0])
        self.samples = samples
        self.rng = rng

    def evaluate(self, pts: np.ndarray) -> np.ndarray:
        if self.fun is None:
            return np.full(pts.shape[1], self.const)
        F = self.fun.map(pts.shape[1])
        return np.asarray(F(pts)).ravel()

    def run(self) -> dict[str, Any]:
        if not self.deps:
            val = self.const
            return {"exact": True, "values_finite": math.isfinite(val), "bad_point": None,
                    "min": val, "max": val, "argmin": np.zeros(0), "argmax": np.zeros(0),
                    "grid": {"grid_points": 1, "corners": 1, "all_corners": True},
                    "random_points": 0, "refinement": []}
        grid_pts, ginfo = _grid(self.lo, self.hi, self.rng)
        rnd = (self.lo[:, None] + self.rng.random((len(self.deps), self.samples))
               * (self.hi - self.lo)[:, None]) if self.samples else np.zeros((len(self.deps), 0))
        pts = np.hstack([grid_pts, rnd])
        with np.errstate(all="ignore"):
            vals = self.evaluate(pts)
        bad = ~np.isfinite(vals)
        out: dict[str, Any] = {"exact": False, "grid": ginfo, "random_points": int(rnd.shape[1]),
                               "sampled_points": int(pts.shape[1])}
        if bad.any():
            j = int(np.flatnonzero(bad)[0])
            out.update(values_finite=False, bad_point=pts[:, j], bad_value=float(vals[j]),
                       n_nonfinite=int(bad.sum()))
            return out
        out["values_finite"] = True
        out["sampled_min"], out["sampled_max"] = float(vals.min()), float(vals.max())
        best = {"min": (float(vals.min()), pts[:, int(np.argmin(vals))]),
                "max": (float(vals.max()), pts[:, int(np.argmax(vals))])}
        refinement = []
        for sense, sgn in (("min", 1.0), ("max", -1.0)):
            order = np.argsort(sgn * vals)
            starts, seen = [], set()
            for j in order:
                key = tuple(np.round(pts[:, j], 12))
                if key not in seen:
                    seen.add(key)
                    starts.append(pts[:, j])
                if len(starts) == N_STARTS:
                    break
            starts.append(0.5 * (self.lo + self.hi))
            solver = ca.nlpsol(f"search_{sense}", "ipopt", {"x": self.vs, "f": sgn * self.expr},
                               {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False,
                                "ipopt.max_iter": MAX_ITER, "ipopt.tol": 1e-10,
                                "error_on_fail": False})
            for x0 in starts:
                try:
                    # CasADi's IPOPT would swallow a Ctrl-C (a warning, a normal return)
                    with deferred_signals():
                        sol = solver(x0=x0, lbx=self.lo, ubx=self.hi)
                    xs = np.clip(np.asarray(sol["x"]).ravel(), self.lo, self.hi)
                    status = solver.stats().get("return_status", "?")
                except RuntimeError as exc:  # pragma: no cover - solver crash
                    refinement.append({"sense": sense, "status": f"error: {exc}"})
                    continue
                with np.errstate(all="ignore"):
                    val = float(self.evaluate(xs[:, None])[0])
                refinement.append({"sense": sense, "start": x0.tolist(), "status": status,
                                   "point": xs.tolist(), "value": val})
                if not math.isfinite(val):
                    out.update(values_finite=False, bad_point=xs, bad_value=val, n_nonfinite=1)
                    out["refinement"] = refinement
                    return out
                if (val < best["min"][0]) if sense == "min" else (val > best["max"][0]):
                    best[sense] = (val, xs)
        out.update(min=best["min"][0], max=best["max"][0], argmin=best["min"][1],
                   argmax=best["max"][1], refinement=refinement)
        return out


def _sampled_pair(sub: int, bbar: float, found: dict[str, Any], ev: dict[str, Any],
                  center: np.ndarray, deps: list[int], n: int) -> tuple[CheckResult, CheckResult]:
    """The sampled verdicts of Assumptions 1 and 2 (the falsifier)."""
    title1 = f"Assumption 1: df_{sub}/du_{sub} > 0"
    title2 = f"Assumption 2: 0 < df_{sub}/du_{sub} <= bbar_{sub}"
    if not found["values_finite"]:
        wit = _point(center, deps, found["bad_point"], n) | {"value": found["bad_value"]}
        ev["witness"] = wit
        msg = (f"sampled: df_{sub}/du_{sub} is not finite ({found['bad_value']}) at "
               f"x = {wit['x']}, u = {wit['u']}: cannot decide")
        return (CheckResult("assumption_1", title1, Verdict.UNDECIDED, sub, None, 0.0,
                            "sampled", msg, dict(ev)),
                CheckResult("assumption_2", title2, Verdict.UNDECIDED, sub, None, None,
                            "sampled", msg, dict(ev) | {"bbar": bbar}))
    vmin, vmax = found["min"], found["max"]
    pmin = _point(center, deps, found["argmin"], n) | {"value": vmin}
    pmax = _point(center, deps, found["argmax"], n) | {"value": vmax}
    ev.update(sampled_min=found.get("sampled_min", vmin),
              sampled_max=found.get("sampled_max", vmax),
              min=vmin, max=vmax, argmin=pmin, argmax=pmax)
    how = "sampled (exact here: the derivative is constant)" if found["exact"] else "sampled"
    if vmin > 0.0:
        r1 = CheckResult("assumption_1", title1, Verdict.PASS, sub, vmin, 0.0, "sampled",
                         f"{how}: min df_{sub}/du_{sub} = {vmin:.6g} > 0 on the box", dict(ev))
    else:
        r1 = CheckResult("assumption_1", title1, Verdict.FAIL, sub, vmin, 0.0, "sampled",
                         f"{how}: df_{sub}/du_{sub} = {vmin:.6g} <= 0 at x = {pmin['x']}, "
                         f"u = {pmin['u']}", dict(ev) | {"witness": pmin})
    tol = 8.0 * np.finfo(float).eps * max(1.0, abs(bbar))
    upper = bbar - vmax
    margin = min(vmin, upper)
    ev2 = dict(ev) | {"bbar": bbar, "upper_margin": upper, "lower_margin": vmin}
    if vmin <= 0.0:
        r2 = CheckResult("assumption_2", title2, Verdict.FAIL, sub, margin, tol, "sampled",
                         f"{how}: df_{sub}/du_{sub} = {vmin:.6g} <= 0 at x = {pmin['x']}, "
                         f"u = {pmin['u']}", ev2 | {"witness": pmin})
    elif upper < -tol:
        r2 = CheckResult("assumption_2", title2, Verdict.FAIL, sub, margin, tol, "sampled",
                         f"{how}: df_{sub}/du_{sub} = {vmax:.6g} > bbar_{sub} = {bbar:g} at "
                         f"x = {pmax['x']}, u = {pmax['u']}", ev2 | {"witness": pmax})
    else:
        edge = (f" (at the boundary: bbar_{sub} - max = {upper:.3g}, within the rounding "
                f"tolerance {tol:.2g}; not a proof)") if upper <= tol else ""
        r2 = CheckResult("assumption_2", title2, Verdict.PASS, sub, margin, tol, "sampled",
                         f"{how}: {vmin:.6g} <= df_{sub}/du_{sub} <= {vmax:.6g} <= "
                         f"bbar_{sub} = {bbar:g} on the box{edge}", ev2)
    return r1, r2


def _exact_box(design, box: dict[str, Any]) -> list[Interval]:
    """The box Omega x U as exact intervals (design decimals, or the trajectory floats)."""
    out = []
    for side_lo, side_hi, key in (("x_lower", "x_upper", "omega"), ("u_lower", "u_upper", "u")):
        src = box["x_source" if key == "omega" else "u_source"]
        for j, (a, b) in enumerate(zip(box[side_lo], box[side_hi], strict=True)):
            if src == "design":
                lo = design.exact_value(f"verification.{key}_lower[{j}]", a)
                hi = design.exact_value(f"verification.{key}_upper[{j}]", b)
            else:
                lo, hi = to_exact(a), to_exact(b)
            out.append(Interval(lo, hi))
    return out


def _box_text(box: dict[str, Any], labels: list[str], deps: list[int]) -> str:
    lo = box["x_lower"] + box["u_lower"]
    hi = box["x_upper"] + box["u_upper"]
    idx = deps if deps else []
    parts = [f"{labels[j]} in [{lo[j]:.6g}, {hi[j]:.6g}]" for j in idx]
    where = "; ".join(parts) if parts else "the derivative is constant"
    return (f"box Omega x U ({box['x_source']} x, {box['u_source']} u): {where}"
            + ("" if not idx or len(idx) == len(lo) else " (other coordinates do not enter)"))


def _proof_verdicts(sub: int, which: int, proof: BoundProof, sampled: CheckResult,
                    bbar_q, box_txt: str, n: int, m: int) -> CheckResult:
    """Turn one branch-and-bound outcome into the verdict of Assumption ``which``."""
    name = f"assumption_{which}"
    cond = (f"df_{sub}/du_{sub} > 0" if which == 1
            else f"0 < df_{sub}/du_{sub} <= bbar_{sub} = {sfloat(bbar_q):g}")
    pe = {"status": proof.status, "boxes": proof.boxes, "seconds": round(proof.seconds, 3),
          "reason": proof.reason, "unresolved": proof.unresolved,
          "n_unresolved": proof.n_unresolved,
          "method": "interval branch-and-bound (exact rationals + arb enclosures)"}
    if proof.enclosure is not None:
        pe["enclosure"] = [sfloat(proof.enclosure[0]), sfloat(proof.enclosure[1])]
        pe["enclosure_exact"] = [str(proof.enclosure[0]), str(proof.enclosure[1])]
    evid = dict(sampled.evidence) | {"interval_proof": pe, "box_text": box_txt}
    if proof.status == "proved":
        lo, hi = proof.enclosure
        proved_margin = sfloat(lo) if which == 1 else sfloat(min(lo, bbar_q - hi))
        # the sampled margin is an upper estimate of the true one, the proved one a lower
        # bound: report the sampled value, never below what is proved
        margin = max(proved_margin, sampled.margin if sampled.margin is not None
                     else proved_margin)
        evid["proved_margin"] = proved_margin
        rel = ("lower end > 0" if which == 1 else
               ("upper end = bbar exactly: the bound is attained and <= holds" if hi == bbar_q
                else "inside (0, bbar]"))
        msg = (f"proved: {cond} on the whole box, df_{sub}/du_{sub} enclosed in "
               f"[{sfloat(lo):.6g}, {sfloat(hi):.6g}] ({rel}; {proof.boxes} boxes); "
               f"{box_txt}")
        return CheckResult(name, sampled.title, Verdict.PASS, sub, margin, 0.0, "proof", msg,
                           evid)
    if proof.status == "violated":
        w = proof.witness
        vals = list(w["point"].values())
        evid["witness"] = {"x": vals[:n], "u": vals[n:n + m], "value": w["enclosure"][0]} | w
        val = w["enclosure"][0]
        margin = val if w["violates"] == "lower" else sfloat(bbar_q) - val
        msg = (f"disproved: df_{sub}/du_{sub} = {val:.17g} (exact enclosure "
               f"[{w['enclosure'][0]:.17g}, {w['enclosure'][1]:.17g}]) violates {cond} at "
               f"{w['point']}; {box_txt}")
        return CheckResult(name, sampled.title, Verdict.FAIL, sub, margin, 0.0, "proof", msg,
                           evid)
    msg = (f"undecided by the interval proof: {proof.reason}; sampling says "
           f"{sampled.verdict.value} ({sampled.message}); {box_txt}")
    return CheckResult(name, sampled.title, Verdict.UNDECIDED, sub, sampled.margin,
                       sampled.tolerance, "proof", msg, evid)


def _candidates(found: dict[str, Any], center: np.ndarray, deps: list[int]) -> list[list]:
    out = []
    for key in ("argmax", "argmin"):
        if key in found and found.get("values_finite"):
            p = center.copy()
            p[deps] = found[key]
            out.append([to_exact(float(v)) for v in p])
    return out


def check_assumptions(design, sim_result=None) -> list[CheckResult]:
    """Assumptions 1 and 2 for every subsystem on the box Omega x U (proof, falsifier).

    Parameters
    ----------
    design : fsmc_sym.Design
    sim_result : fsmc_sym.SimulationResult, optional
        Trajectory for the default box (simulated when needed and not given).

    Returns
    -------
    list of CheckResult
        Per subsystem i (in order): ``"assumption_1"`` (df_i/du_i > 0 on the
        box) and ``"assumption_2"`` (0 < df_i/du_i <= bbar_i), of kind
        ``"proof"`` when the interval branch-and-bound decided (see the module
        docstring), else the sampled verdict (kind ``"sampled"``). The message
        prints the box. FAIL carries the witness point.

    Notes
    -----
    Sampling (per derivative, over the variables it depends on): a regular
    grid with endpoints containing all 2^D corners (at most 5000 points; for
    2^D > 5000 a random subset of 5000 corners), ``verification.samples``
    uniform random points (seed ``verification.seed``), then IPOPT
    (``max_iter`` 60) from the 3 best sampled points and the box center. The
    sampled upper bound is compared with a rounding tolerance of
    ``8 eps max(1, bbar_i)``; only the proof decides at the boundary (the
    paper's ``1.1 + 0.3 cos(2 y)`` reaches bbar_1 = 1.4 exactly: PASS with
    bbar_1 = 1.4, FAIL with 1.399999999999999).

    Evidence keys: ``box``, ``box_text``, ``derivative``, ``depends_on``,
    ``grid``, ``random_points``, ``sampled_min`` / ``sampled_max``, ``min`` /
    ``max`` with ``argmin`` / ``argmax``, ``refinement``, ``interval_proof``
    (status, boxes, seconds, enclosure, unresolved boxes, reason), ``witness``
    on FAIL, ``bbar`` (Assumption 2), ``note``.
    """
    box = omega_box(design, sim_result)
    plant = design.plant
    m = plant.m
    lo = np.array(box["x_lower"] + box["u_lower"], dtype=float)
    hi = np.array(box["x_upper"] + box["u_upper"], dtype=float)
    center = 0.5 * (lo + hi)
    labels = _state_labels(plant) + _input_labels(plant)
    x, u, fx, _ = _symbolic_f(plant)
    ver = design.verification
    rng = np.random.default_rng(ver.seed)
    note = ("falsifier: grid with corners, random points, IPOPT refinement; "
            "proof: interval branch-and-bound on exact rationals")
    max_boxes = getattr(ver, "interval_max_boxes", 20000)
    max_seconds = getattr(ver, "interval_max_seconds", 10.0)
    exact_box = _exact_box(design, box)
    ctx = _Ctx(design, box, lo, hi, center, labels, x, u, fx, rng, note, max_boxes,
               max_seconds, exact_box, exact_plant(design))
    results: list[CheckResult] = []
    for i in range(m):
        results += _one_subsystem(ctx, i)
    return results


@dataclass
class _Ctx:
    """What every subsystem of :func:`check_assumptions` shares."""

    design: Any
    box: dict[str, Any]
    lo: np.ndarray
    hi: np.ndarray
    center: np.ndarray
    labels: list[str]
    x: Any
    u: Any
    fx: Any
    rng: np.random.Generator
    note: str
    max_boxes: int
    max_seconds: float
    exact_box: list[Interval]
    ex: ExactPlant


def _one_subsystem(c: _Ctx, i: int) -> list[CheckResult]:
    """Stage: the falsifier, then the interval proofs, of subsystem i (0-based)."""
    sub, n, m = i + 1, c.design.n, c.design.m
    s = c.design.subsystems[i]
    expr = ca.jacobian(c.fx[i], c.u[i])
    spx, spu = ca.jacobian(expr, c.x).sparsity(), ca.jacobian(expr, c.u).sparsity()
    deps = ([j for j in range(n) if spx.has_nz(0, j)]
            + [n + j for j in range(m) if spu.has_nz(0, j)])
    dfun = ca.Function(f"df{i + 1}du{i + 1}", [c.x, c.u], [expr])
    found = _Search(dfun, n, deps, c.lo, c.hi, c.design.verification.samples, c.rng).run()
    ev: dict[str, Any] = {
        "box": c.box, "derivative": f"df_{sub}/du_{sub}",
        "depends_on": [c.labels[j] for j in deps], "exact": found["exact"],
        "grid": found.get("grid"), "random_points": found.get("random_points", 0),
        "refinement": found.get("refinement", []), "note": c.note,
    }
    r1, r2 = _sampled_pair(sub, s.bbar, found, ev, c.center, deps, n)
    bbar_q = c.design.exact_value(f"subsystems[{sub}].bbar", s.bbar)
    box_txt = _box_text(c.box, c.labels, deps)
    if c.max_boxes <= 0:
        return [_note(r1, "interval proof disabled (interval_max_boxes = 0)"),
                _note(r2, "interval proof disabled (interval_max_boxes = 0)")]
    p1, p2, why = _interval_proofs(c.ex, i, c.exact_box, bbar_q, c.labels, found, c.center,
                                   deps, c.max_boxes, c.max_seconds)
    if why is not None:
        return [_note(r1, why), _note(r2, why)]
    return [_proof_verdicts(sub, 1, p1, r1, bbar_q, box_txt, n, m),
            _proof_verdicts(sub, 2, p2, r2, bbar_q, box_txt, n, m)]


def _exact_derivative(ex: ExactPlant, i: int) -> Expr:
    """df_i/du_i of the graph as written: exact constants, guarded non-smooth primitives."""
    f = ex.fn
    ins = f.sx_in()
    fi = ca.Function(f"f{i + 1}", ins, [f.call(ins)[0][i]])
    expr = Expr.from_function(fi)
    d = expr.derivative(ex.n + i)
    return d if d is not None else Expr(expr.graph, expr.graph.const(0), expr.n_vars)


def _kink_candidates(box: list[Interval], active: list[int], center: list[Fraction]
                     ) -> list[list[Fraction]]:
    """Points where a sign/fabs (0) or floor (an integer) of one coordinate may switch."""
    out = []
    for j in active:
        for q in (Fraction(0), Fraction(math.floor(center[j])), Fraction(math.ceil(center[j]))):
            if box[j].lo <= q <= box[j].hi:
                p = list(center)
                p[j] = q
                if p not in out:
                    out.append(p)
    return out


def _interval_proofs(ex: ExactPlant, i: int, exact_box: list[Interval], bbar_q: Fraction,
                     labels: list[str], found: dict[str, Any], center: np.ndarray,
                     deps: list[int], max_boxes: int, max_seconds: float
                     ) -> tuple[BoundProof | None, BoundProof | None, str | None]:
    """The branch-and-bound proofs of Assumptions 1 and 2 for subsystem i (0-based)."""
    if ex.blocker is not None:
        return None, None, f"interval proof not run: {ex.blocker}"
    try:
        dexpr = _exact_derivative(ex, i)
    except (ValueError, EnclosureError, RuntimeError) as exc:
        return None, None, f"interval proof unavailable ({type(exc).__name__}: {exc})"
    pts = [Interval.point(q) for q in ex.p_values]
    box = exact_box + pts
    labs = labels + ex.p_names
    active = sorted(j for j in dexpr.graph.inputs_of(dexpr.node) if j < len(exact_box))
    mid = [(b.lo + b.hi) / 2 for b in box]
    cands = [c + list(ex.p_values) for c in _candidates(found, center, deps)]
    cands += _kink_candidates(box, active, mid)
    kw = dict(active=active, labels=labs, max_boxes=max_boxes, max_seconds=max_seconds,
              candidates=cands)
    try:
        p1 = prove_bounds(dexpr, box, lower=Fraction(0), **kw)
        p2 = prove_bounds(dexpr, box, lower=Fraction(0), upper=bbar_q, **kw)
    except (ValueError, EnclosureError, RuntimeError) as exc:
        return None, None, f"interval proof unavailable ({type(exc).__name__}: {exc})"
    return p1, p2, None


def _note(res: CheckResult, why: str) -> CheckResult:
    """A sampled verdict with the reason why no proof was made."""
    from dataclasses import replace

    return replace(res, message=f"{res.message}; {why}",
                   evidence=res.evidence | {"interval_proof": {"status": "not run",
                                                               "reason": why}})
