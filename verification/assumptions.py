"""Assumptions 1 and 2 of the paper on a compact box (sampled, not a proof).

equations.md section 8::

    Assumption 1: df_i/du_i has a constant sign (taken > 0) on Omega
    Assumption 2: 0 < df_i/du_i <= bbar_i              on Omega

The derivative df_i/du_i is taken from the CasADi graph of the plant
(``casadi.jacobian`` of f_i w.r.t. u_i), so it is the model's exact
derivative. Its extrema over the box ``Omega x U`` are *searched*, not
bounded: a grid containing the box corners, random points, then a local
optimizer (IPOPT) started from the best points. A PASS therefore means "no
violation found" -- the checks are labelled ``kind="sampled"``.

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
from typing import Any

import casadi as ca
import numpy as np

from .result import CheckResult, Verdict
from .structure import _input_labels, _state_labels, _symbolic_f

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
            from fsmc_sym.loop import simulate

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


def check_assumptions(design, sim_result=None) -> list[CheckResult]:
    """Assumptions 1 and 2 for every subsystem, sampled on the box Omega x U.

    Parameters
    ----------
    design : fsmc_sym.Design
    sim_result : fsmc_sym.SimulationResult, optional
        Trajectory for the default box (simulated when needed and not given).

    Returns
    -------
    list of CheckResult
        Per subsystem i (in order): ``"assumption_1"`` (df_i/du_i > 0 on the
        box; margin = the minimum found) and ``"assumption_2"`` (0 <
        df_i/du_i <= bbar_i; margin = min(minimum, bbar_i - maximum)), both
        ``kind="sampled"``. FAIL carries the witness point (x, u, value);
        a non-finite derivative at some point gives UNDECIDED with the point.

    Notes
    -----
    Sampling (per derivative, over the variables it depends on): a regular
    grid with endpoints containing all 2^D corners (at most 5000 points; for
    2^D > 5000 a random subset of 5000 corners), ``verification.samples``
    uniform random points (seed ``verification.seed``), then IPOPT
    (``max_iter`` 60) from the 3 best sampled points and the box center, for
    the minimum and for the maximum. IPOPT's points are clipped to the box
    and re-evaluated.

    Tolerances: Assumption 1 is strict (min > 0, tolerance 0). Assumption 2's
    upper bound is decided with a rounding tolerance of
    ``8 * eps_machine * max(1, bbar_i)``: the paper's ``1.1 + 0.3 cos(2 y)``
    reaches 1.4 = bbar_1 exactly in exact arithmetic, but ``1.1 + 0.3``
    evaluates to one ulp above ``1.4``. Such a case is PASS "at the
    boundary" with the computed (possibly -1e-16) margin reported as is.

    Evidence keys: ``box`` (see :func:`omega_box`), ``derivative``,
    ``depends_on`` (variable names), ``grid``, ``random_points``,
    ``sampled_min`` / ``sampled_max``, ``min`` / ``max`` with ``argmin`` /
    ``argmax`` points, ``refinement`` (IPOPT runs), ``witness`` on FAIL or
    UNDECIDED, ``bbar`` (Assumption 2), ``note``.
    """
    box = omega_box(design, sim_result)
    plant = design.plant
    n, m = plant.n, plant.m
    lo = np.array(box["x_lower"] + box["u_lower"], dtype=float)
    hi = np.array(box["x_upper"] + box["u_upper"], dtype=float)
    center = 0.5 * (lo + hi)
    labels = _state_labels(plant) + _input_labels(plant)
    x, u, fx, _ = _symbolic_f(plant)
    ver = design.verification
    rng = np.random.default_rng(ver.seed)
    note = ("sampled on the box (grid with corners, random points, IPOPT refinement): "
            "no violation found is not a proof")
    results: list[CheckResult] = []
    for i, s in enumerate(design.subsystems):
        sub = i + 1
        expr = ca.jacobian(fx[i], u[i])
        # structural dependencies of df_i/du_i (Jacobian sparsity: works for SX and MX)
        spx, spu = ca.jacobian(expr, x).sparsity(), ca.jacobian(expr, u).sparsity()
        deps = ([j for j in range(n) if spx.has_nz(0, j)]
                + [n + j for j in range(m) if spu.has_nz(0, j)])
        dfun = ca.Function(f"df{i + 1}du{i + 1}", [x, u], [expr])
        search = _Search(dfun, n, deps, lo, hi, ver.samples, rng)
        found = search.run()
        ev: dict[str, Any] = {
            "box": box, "derivative": f"df_{sub}/du_{sub}",
            "depends_on": [labels[j] for j in deps], "exact": found["exact"],
            "grid": found.get("grid"), "random_points": found.get("random_points", 0),
            "refinement": found.get("refinement", []), "note": note,
        }
        title1 = f"Assumption 1: df_{sub}/du_{sub} > 0 (sampled)"
        title2 = f"Assumption 2: 0 < df_{sub}/du_{sub} <= bbar_{sub} (sampled)"
        if not found["values_finite"]:
            wit = _point(center, deps, found["bad_point"], n) | {"value": found["bad_value"]}
            ev["witness"] = wit
            msg = (f"sampled: df_{sub}/du_{sub} is not finite ({found['bad_value']}) at "
                   f"x = {wit['x']}, u = {wit['u']}: cannot decide")
            results.append(CheckResult("assumption_1", title1, Verdict.UNDECIDED, sub, None, 0.0,
                                       "sampled", msg, dict(ev)))
            results.append(CheckResult("assumption_2", title2, Verdict.UNDECIDED, sub, None, None,
                                       "sampled", msg, dict(ev) | {"bbar": s.bbar}))
            continue
        vmin, vmax = found["min"], found["max"]
        pmin = _point(center, deps, found["argmin"], n) | {"value": vmin}
        pmax = _point(center, deps, found["argmax"], n) | {"value": vmax}
        ev.update(sampled_min=found.get("sampled_min", vmin),
                  sampled_max=found.get("sampled_max", vmax),
                  min=vmin, max=vmax, argmin=pmin, argmax=pmax)
        how = "sampled (exact here: the derivative is constant)" if found["exact"] else "sampled"
        # Assumption 1
        if vmin > 0.0:
            r1 = CheckResult("assumption_1", title1, Verdict.PASS, sub, vmin, 0.0, "sampled",
                             f"{how}: min df_{sub}/du_{sub} = {vmin:.6g} > 0 on the box",
                             dict(ev))
        else:
            r1 = CheckResult("assumption_1", title1, Verdict.FAIL, sub, vmin, 0.0, "sampled",
                             f"{how}: df_{sub}/du_{sub} = {vmin:.6g} <= 0 at x = {pmin['x']}, "
                             f"u = {pmin['u']}", dict(ev) | {"witness": pmin})
        results.append(r1)
        # Assumption 2
        tol = 8.0 * np.finfo(float).eps * max(1.0, abs(s.bbar))
        upper = s.bbar - vmax
        margin = min(vmin, upper)
        ev2 = dict(ev) | {"bbar": s.bbar, "upper_margin": upper, "lower_margin": vmin}
        if vmin <= 0.0:
            r2 = CheckResult("assumption_2", title2, Verdict.FAIL, sub, margin, tol, "sampled",
                             f"{how}: df_{sub}/du_{sub} = {vmin:.6g} <= 0 at x = {pmin['x']}, "
                             f"u = {pmin['u']}", ev2 | {"witness": pmin})
        elif upper < -tol:
            r2 = CheckResult("assumption_2", title2, Verdict.FAIL, sub, margin, tol, "sampled",
                             f"{how}: df_{sub}/du_{sub} = {vmax:.6g} > bbar_{sub} = {s.bbar:g} at "
                             f"x = {pmax['x']}, u = {pmax['u']}", ev2 | {"witness": pmax})
        else:
            edge = (f" (at the boundary: bbar_{sub} - max = {upper:.3g}, within the rounding "
                    f"tolerance {tol:.2g})") if upper <= tol else ""
            r2 = CheckResult("assumption_2", title2, Verdict.PASS, sub, margin, tol, "sampled",
                             f"{how}: {vmin:.6g} <= df_{sub}/du_{sub} <= {vmax:.6g} <= "
                             f"bbar_{sub} = {s.bbar:g} on the box{edge}", ev2)
        results.append(r2)
    return results
