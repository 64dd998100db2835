"""Closed-loop checks beyond the paper's argument: simulation, chattering, linearization.

The paper claims (Theorem 1 and Figs. 3-18) that the outputs and the sliding
variables converge and that the control is free of chattering. These checks
look at what the implemented closed loop -- plant (1), reference model (2),
control law (15), adaptive law (17) (equations.md sections 1-7) -- actually
does:

``closed_loop_simulation`` (kind ``"simulation"``)
    The run must not diverge, and over the last 10 % of its steps
    ``max |e| < convergence_tol`` and ``max |S| < convergence_tol``
    (``design.verification.convergence_tol``). margin = tol - max(|e|, |S|).

``chattering`` (kind ``"simulation"``, per subsystem)
    Over the last half of the run, with ``du = diff(u_i)``: the sign-change
    rate ``rho`` = (number of j with ``du_j du_{j+1} < 0``) / (len(du) - 1)
    and the mean increment ``a = mean |du|`` (= total variation / len(du)).
    The control *chatters* when the increments alternate in more than half
    of the steps **and** are not negligible::

        rho > 0.5   and   a > convergence_tol

    (an alternating increment below ``convergence_tol`` is rounding-level
    jitter of a converged loop). margin = max((0.5 - rho)/0.5, (tol - a)/tol),
    positive exactly when the control does not chatter. Fewer than 20 steps
    in the last half (a run that diverged early): UNDECIDED.

The convergence and chattering criteria live in :mod:`fsmc_sym.model.outcome`, shared with
campaigns (:mod:`fsmc_sym.campaign.runner`).

``closed_loop_linearization`` (kind ``"numerical"``)
    Local stability of an equilibrium at the target, from the CasADi
    Jacobian of :func:`fsmc_sym.model.loop.closed_loop_step`
    (:func:`check_linearization`).

    *Target.* For constant references r_i (a step counts from its start
    on) the reference model (2) has the fixed point
    ``ybar*_i = r_i / (1 + sum_j a_ij)``; x* = xr* = ybar* in every entry of
    block i (e = 0, S = 0). u* solves ``f(x*, u*) + d(x*) = ybar*`` (Newton).
    With S = 0 the law (15) gives ``u_i = ybar*_i / bbar_i - ghat_i``, so
    ``ghat*_i = ybar*_i / bbar_i - u*_i``, and (17) leaves ghat at rest iff
    ``Theta_i' p(x*) = ghat*_i``. Every Theta on that hyperplane is an
    equilibrium (a continuum); the target takes the one closest to the
    reference Theta (``theta``). The residual |step(w*) - w*| of the faithful
    step is checked (UNDECIDED when not ~0) and the residual of the "naive"
    target (Theta = Theta_ref, ghat = Theta_ref' p(x*)) is reported: that
    one is generally *not* an equilibrium.

    *The sgn term.* ``eps_h sgn(S)`` is discontinuous at S = 0: the closed
    loop has no linearization there; it is left out (its effect near the
    target is a bounded switching term, not a linear one). The term
    ``(k1 + k2 bbar) |S| sgn(S)`` equals ``(k1 + k2 bbar) S`` exactly, which
    is smooth; CasADi's derivative of ``|S| sgn(S)`` at S = 0 is 0 (it
    differentiates ``sign`` as 0), so the term is removed from the graph and
    its exact derivative ``-(k1 + k2 bbar) dS/dw`` is added through
    ``d w_next / d u``. With ``switching = "sat"`` the graph is kept as is
    (``eps_h sat(S / phi_b)`` is smooth near 0; ``|S| sat`` is second order).

    *Continuum of equilibria.* Directions ``(0, 0, 0, v)`` with
    ``p(x*)' v_i = 0`` (Theta changes that keep Theta'p) are mapped to
    themselves: eigenvalue exactly 1, ``M_i - 1`` per subsystem. The verdict
    uses the quotient map on the complement: with Pi the rows selecting x,
    xr, ghat_i and ``p_i(x*)' / |p_i|`` on Theta_i, ``J_q = Pi J Pi'``
    (2n + 2m square; its eigenvalues are those of J without the continuum's
    unit eigenvalues). J_q is computed directly as the Jacobian of
    ``Pi step(w* + Pi' q)`` w.r.t. q at q = 0 (cheap for any 3^n). For up to
    ``FULL_JACOBIAN_LIMIT`` (600) states the full J is formed as well, for the
    evidence: its spectral radius (>= 1 whenever M > 1), that of the (x, xr,
    ghat) sub-block alone, ``invariance_residual`` = max|Pi J - J_q Pi| (0
    when ker Pi is invariant) and ``quotient_consistency`` = max|Pi J Pi' -
    J_q|.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import casadi as ca
import numpy as np

from fsmc_sym.blocks.fuzzy import fuzzy_basis
from fsmc_sym.model.controller import adaptive_layout, graph_type, initial_adaptive_state
from fsmc_sym.model.outcome import RATE_LIMIT, chattering_metrics, chatters, classify, tail_steps

from ._graphs import closed_loop_step
from .result import CheckResult, Verdict
from .structure import _state_labels

__all__ = [
    "check_closed_loop",
    "check_closed_loop_simulation",
    "check_chattering",
    "check_linearization",
    "closed_loop_target",
    "chattering_metrics",
]

#: Minimum number of steps in the last half of the run for the chattering verdict.
MIN_HALF_STEPS = 20
#: The full closed-loop Jacobian (evidence only) is formed up to this many states.
FULL_JACOBIAN_LIMIT = 600


def _simulate_if_needed(design, sim_result):
    if sim_result is None:
        from fsmc_sym.model.loop import simulate

        sim_result = simulate(design)
    return sim_result


def _fmax(a: np.ndarray) -> float | None:
    return float(np.max(np.abs(a))) if a.size else None


# ---------------------------------------------------------------------------
# (a) simulation verdict and chattering
# ---------------------------------------------------------------------------

def check_closed_loop_simulation(design, sim_result=None) -> CheckResult:
    """Convergence and boundedness of the simulated closed loop (see module docstring)."""
    res = _simulate_if_needed(design, sim_result)
    tol = design.verification.convergence_tol
    N = res.n_steps
    title = "Closed loop: convergence of e and S (simulation)"
    ev: dict[str, Any] = {
        "steps_requested": int(res.steps_requested), "steps_kept": int(N),
        "diverged": bool(res.diverged), "diverged_at": res.diverged_at, "reason": res.reason,
        "divergence_threshold": design.simulation.divergence_threshold,
        "convergence_tol": tol, "backend": res.backend,
        "max_abs_y": _fmax(res.y), "max_abs_u": _fmax(res.u),
    }
    half = N // 2
    ev["chattering"] = [chattering_metrics(res.u[N - half:, i]) for i in range(res.m)] \
        if half >= 2 else None
    if res.diverged:
        last = {f: getattr(res, f)[-1].tolist() if N else None for f in ("y", "e", "S", "u")}
        ev["last_kept"] = last
        return CheckResult("closed_loop_simulation", title, Verdict.FAIL, None, None, tol,
                           "simulation", f"diverged at step {res.diverged_at} of "
                           f"{res.steps_requested}: {res.reason}", ev)
    tail = tail_steps(N)
    e_tail = np.abs(res.e[N - tail:])
    S_tail = np.abs(res.S[N - tail:])
    ev["tail_steps"] = tail
    ev["tail_max_abs_e"] = e_tail.max(axis=0).tolist()
    ev["tail_max_abs_S"] = S_tail.max(axis=0).tolist()
    worst = float(max(e_tail.max(), S_tail.max()))
    margin = tol - worst
    small = design.verification.small_tol
    ev["outcome"] = outcome = classify(False, worst, tol, small)    # issue 20: the class
    if outcome == "converged":
        return CheckResult("closed_loop_simulation", title, Verdict.PASS, None, margin, tol,
                           "simulation", f"converged over {N} steps; max |e|, |S| over the last "
                           f"{tail} steps = {worst:.3g} < {tol:g}", ev)
    side = "<" if outcome == "small" else ">="
    return CheckResult("closed_loop_simulation", title, Verdict.FAIL, None, margin, tol,
                       "simulation", f"not converged over {N} steps, outcome {outcome}: max "
                       f"|e|, |S| over the last {tail} steps = {worst:.3g} >= {tol:g} (and "
                       f"{side} small_tol = {small:g})", ev)


def check_chattering(design, sim_result=None) -> list[CheckResult]:
    """Chattering of each control signal over the last half of the run (module docstring)."""
    res = _simulate_if_needed(design, sim_result)
    tol = design.verification.convergence_tol
    N = res.n_steps
    half = N // 2
    out = []
    for i in range(design.m):
        sub = i + 1
        title = f"Chattering of u_{sub} (simulation)"
        ev: dict[str, Any] = {"steps_kept": int(N), "last_half_steps": int(half),
                              "rate_limit": RATE_LIMIT, "amplitude_floor": tol,
                              "diverged": bool(res.diverged), "diverged_at": res.diverged_at,
                              "criterion": "chatters iff sign_change_rate > 0.5 and "
                                           "mean_abs_increment > convergence_tol "
                                           "(last half of the run)"}
        if half < MIN_HALF_STEPS:
            why = f" (diverged at step {res.diverged_at})" if res.diverged else ""
            out.append(CheckResult("chattering", title, Verdict.UNDECIDED, sub, None, tol,
                                   "simulation", f"not enough finite steps: {N} kept{why}, "
                                   f"need {2 * MIN_HALF_STEPS}", ev))
            continue
        met = chattering_metrics(res.u[N - half:, i])
        ev.update(met)
        rate, amp = met["sign_change_rate"], met["mean_abs_increment"]
        margin = max((RATE_LIMIT - rate) / RATE_LIMIT, (tol - amp) / tol)
        chat = chatters(rate, amp, tol)
        note = f"; the run diverged at step {res.diverged_at}" if res.diverged else ""
        text = (f"increments of u_{sub} change sign in {100 * rate:.0f}% of the last {half} "
                f"steps, mean |du| = {amp:.3g} (floor {tol:g}){note}")
        out.append(CheckResult("chattering", title, Verdict.FAIL if chat else Verdict.PASS, sub,
                               margin, tol, "simulation",
                               ("chattering: " if chat else "no chattering: ") + text, ev))
    return out


# ---------------------------------------------------------------------------
# (b) linearization at the target
# ---------------------------------------------------------------------------

def _w_labels(design) -> list[str]:
    xl = _state_labels(design.plant)
    out = list(xl) + [lab.replace("y", "ybar", 1) for lab in xl]
    for i, s in enumerate(design.subsystems, start=1):
        out.append(f"ghat{i}")
        out += [f"Theta{i}[{l}]" for l in range(s.fuzzy.n_rules)]
    return out


def _constant_reference(design) -> tuple[list[float] | None, float, str]:
    """Per-subsystem constant value of r_i, the step k* from which it holds, or a reason."""
    vals, kstar = [], 0.0
    for i, s in enumerate(design.subsystems, start=1):
        ref = s.reference
        if ref.kind == "constant":
            vals.append(ref.value)
        elif ref.kind == "step":
            vals.append(ref.offset + ref.amplitude)
            kstar = max(kstar, math.ceil(ref.start / design.Ts) + 1.0)
        elif ref.kind in ("sine", "cosine") and (ref.amplitude == 0 or ref.omega == 0):
            phase = ref.phase
            wave = math.sin(phase) if ref.kind == "sine" else math.cos(phase)
            vals.append(ref.offset + ref.amplitude * wave)
        else:
            return None, 0.0, (f"no fixed target for a time-varying reference "
                               f"(subsystem {i}: {ref.describe()})")
    return vals, kstar, ""


def _newton_u(plant, xs: np.ndarray, target: np.ndarray) -> tuple[np.ndarray | None, dict]:
    """Solve f(x*, u) + d(x*) = target for u (Newton from u = 0)."""
    x = ca.SX.sym("x", plant.n)
    u = ca.SX.sym("u", plant.m)
    try:
        fx = plant.f(x, u) + plant.d(x)
    except (RuntimeError, NotImplementedError, TypeError):
        x, u = ca.MX.sym("x", plant.n), ca.MX.sym("u", plant.m)
        fx = plant.f(x, u) + plant.d(x)
    F = ca.Function("Fu", [x, u], [fx - target, ca.jacobian(fx, u)])
    uk = np.zeros(plant.m)
    info: dict[str, Any] = {"method": "Newton on f(x*, u) + d(x*) = ybar*", "iterations": 0}
    for it in range(60):
        r, J = (np.asarray(v, dtype=float) for v in F(xs, uk))
        r = r.ravel()
        info["iterations"], info["residual"] = it, float(np.max(np.abs(r)))
        if not np.all(np.isfinite(r)) or not np.all(np.isfinite(J)):
            info["status"] = "non-finite residual or Jacobian"
            return None, info
        if info["residual"] <= 1e-13 * (1.0 + float(np.max(np.abs(target)))):
            info["status"] = "converged"
            return uk, info
        try:
            uk = uk - np.linalg.solve(J, r)
        except np.linalg.LinAlgError:
            info["status"] = "singular df/du"
            return None, info
    info["status"] = "no convergence in 60 iterations"
    return None, info


def closed_loop_target(design, sim_result=None, theta: Any = "auto") -> dict[str, Any]:
    """The target state w* = [x*; xr*; z*] of a constant reference (see check_linearization).

    Returns
    -------
    dict
        ``ok`` (bool), ``reason`` when not ok, else ``w`` (numpy array),
        ``k`` (step index), ``ybar`` (per subsystem), ``u`` (holding input),
        ``theta_reference`` (which Theta the target was built from),
        ``naive_w`` (Theta = Theta_ref, ghat = Theta_ref'p), ``newton``.
    """
    vals, kstar, why = _constant_reference(design)
    if vals is None:
        return {"ok": False, "reason": why}
    plant = design.plant
    ybar = []
    for i, (s, r) in enumerate(zip(design.subsystems, vals, strict=True), start=1):
        den = 1.0 + float(sum(s.a))
        if abs(den) < 1e-12:
            return {"ok": False, "reason": f"the reference model of subsystem {i} has no fixed "
                                           f"point (1 + sum a_j = {den:g})"}
        ybar.append(r / den)
    xs = np.concatenate([[y] * s.r for y, s in zip(ybar, design.subsystems, strict=True)])
    z_ref, theta_src = _theta_reference(design, sim_result, theta)
    u_star, newton = _newton_u(plant, xs, np.array(ybar))
    out: dict[str, Any] = {"ok": True, "k": kstar, "ybar": ybar, "x": xs.tolist(),
                           "theta_reference": theta_src, "newton": newton}
    if u_star is None:
        return {"ok": False, "reason": f"no input holds the plant at the target: "
                                       f"{newton['status']}", "newton": newton, "ybar": ybar}
    out["u"] = u_star.tolist()
    z = z_ref.copy()
    z_naive = z_ref.copy()
    for (off, M), s, y, ui in zip(adaptive_layout(design), design.subsystems, ybar, u_star,
                                  strict=True):
        p = _basis_at(xs, s.fuzzy)
        if not np.all(np.isfinite(p)):
            return {"ok": False, "reason": "the fuzzy basis is not finite at the target"}
        th = z_ref[off + 1:off + 1 + M]
        g_need = y / s.bbar - ui                    # (15) with S = 0 gives u = ybar/bbar - ghat
        th_star = th + (g_need - th @ p) * p / (p @ p)   # closest Theta with Theta'p = g_need
        z[off] = g_need
        z[off + 1:off + 1 + M] = th_star
        z_naive[off] = th @ p
    out["w"] = np.concatenate([xs, xs, z])
    out["naive_w"] = np.concatenate([xs, xs, z_naive])
    return out


def _theta_reference(design, sim_result, theta: Any) -> tuple[np.ndarray, str]:
    z0 = initial_adaptive_state(design)
    if isinstance(theta, str):
        if theta == "initial":
            return z0, "Theta(0)"
        if theta != "auto":
            raise ValueError(f"theta must be 'auto', 'initial' or an adaptive state vector, "
                             f"got {theta!r}")
        if sim_result is not None and not sim_result.diverged and sim_result.n_steps:
            zf = np.asarray(sim_result.states[-1, 2 * design.n:], dtype=float)
            if np.all(np.isfinite(zf)):
                return zf, "final Theta of the simulation"
        return z0, "Theta(0) (the simulation diverged or was not given)"
    arr = np.asarray(theta, dtype=float).ravel()
    if arr.shape != z0.shape:
        raise ValueError(f"theta must be an adaptive state of length {z0.size}, got "
                         f"{arr.size} entries")
    return arr.copy(), "given"


def _linearization_design(design):
    """The design with the sgn-switched term removed (handled analytically), and K per sign sub."""
    subs, K = [], []
    for s in design.subsystems:
        if s.switching == "sign":
            K.append(s.k1 + s.k2 * s.bbar)
            subs.append(replace(s, eps_h=0.0, k1=0.0, k2=0.0))
        else:
            K.append(0.0)
            subs.append(s)
    return replace(design, subsystems=tuple(subs)), np.array(K)


def check_linearization(design, sim_result=None, *, theta: Any = "auto") -> CheckResult:
    """Spectral radius of the closed-loop Jacobian at the target equilibrium.

    Parameters
    ----------
    design : fsmc_sym.Design
    sim_result : fsmc_sym.SimulationResult, optional
        Supplies the final Theta for ``theta="auto"``.
    theta : {"auto", "initial"} or array
        Reference adaptive state: ``"auto"`` = the final z of the simulation
        if it completed with finite values, else z(0); ``"initial"`` = z(0);
        or a full adaptive state vector.

    Returns
    -------
    CheckResult
        Name ``"closed_loop_linearization"``, kind ``"numerical"``.

    Notes
    -----
    The target, the treatment of the sgn term and the continuum of equilibria
    are described in the module docstring ("closed_loop_linearization"). The
    stages: :func:`closed_loop_target`, :func:`_fixed_point_stage`,
    :func:`_quotient_jacobian`, :func:`_full_jacobian`,
    :func:`_non_finite_stage`, :func:`_spectral_evidence` and
    :func:`_linearization_verdict`.

    Evidence keys: ``target`` (ybar, x, u, k, theta_reference, newton),
    ``fixed_point_residual``, ``naive_target_residual``, ``sgn_treatment``,
    ``spectral_radius`` (the verdict's), ``quotient_coordinates``,
    ``quotient_eigenvalues`` ([re, im] pairs), ``leading_eigenvalue``,
    ``continuum_dimension``, ``jacobian_size``, and the full-J keys
    (``invariance_residual``, ``quotient_consistency``,
    ``spectral_radius_full``, ``spectral_radius_x_xr_ghat``; or
    ``full_jacobian`` saying why it was not formed); ``non_finite_entries``
    when UNDECIDED for that reason.

    PASS when ``rho(J_q) < 1 - 1e-9``, FAIL when ``> 1 + 1e-9`` (with the
    eigenvalue), else UNDECIDED. Non-finite Jacobian entries (the plant is
    not differentiable at the target, e.g. the cube root at y_2 = 0):
    UNDECIDED naming the entry. Time-varying references: UNDECIDED. A subsystem on a law
    other than the paper's (15) (``law = "gao"``): UNDECIDED, because the target's ghat*
    and u* are those of law (15) (the closed-loop certificate covers every law).
    """
    other = sorted({s.law for s in design.subsystems if getattr(s, "law", "paper") != "paper"})
    if other:
        return _linearization_result(
            Verdict.UNDECIDED, None, None,
            f"not covered for law {', '.join(other)}: the target equilibrium of this check is "
            f"that of law (15); see the closed-loop certificate", {"laws": other})
    tgt = closed_loop_target(design, sim_result, theta)
    if not tgt["ok"]:
        ev = {k: v for k, v in tgt.items() if k != "ok"}
        return _linearization_result(Verdict.UNDECIDED, None, None, tgt["reason"], ev)
    ev: dict[str, Any] = {"target": {"ybar": tgt["ybar"], "x": tgt["x"], "u": tgt["u"],
                                     "k": tgt["k"], "theta_reference": tgt["theta_reference"],
                                     "newton": tgt["newton"]}}
    not_fixed = _fixed_point_stage(design, tgt, ev)
    if not_fixed is not None:
        return not_fixed
    lin_design, K = _linearization_design(design)
    sym = graph_type(design)
    lstep = closed_loop_step(lin_design, sym)
    quo = _quotient_jacobian(design, tgt, lstep, sym, K)
    ev["sgn_treatment"] = ("eps_h sgn(S) left out (discontinuous at S = 0); "
                           "(k1 + k2 bbar)|S|sgn(S) = (k1 + k2 bbar) S differentiated exactly"
                           if np.any(K) else "switching = 'sat' for every subsystem: graph used "
                                             "as is")
    J = _full_jacobian(design, tgt, lstep, sym, K, quo)
    not_smooth = _non_finite_stage(_w_labels(design), J, quo, ev)
    if not_smooth is not None:
        return not_smooth
    eig_q = _spectral_evidence(J, quo, ev)
    return _linearization_verdict(eig_q, ev)


_LIN_TITLE = "Closed loop: linearization at the target"


def _linearization_result(verdict: Verdict, margin: float | None, tol: float | None,
                          message: str, ev: dict[str, Any]) -> CheckResult:
    """The ``closed_loop_linearization`` result (kind ``"numerical"``)."""
    return CheckResult("closed_loop_linearization", _LIN_TITLE, verdict, None, margin, tol,
                       "numerical", message, ev)


def _fixed_point_stage(design, tgt: dict[str, Any], ev: dict[str, Any]) -> CheckResult | None:
    """Fixed-point residuals of the faithful step at the target (and at the naive target).

    Returns the UNDECIDED result when the target is not a fixed point
    (``|step(w*) - w*| > 1e-9 (1 + max|w*|)``), else None.
    """
    w_star, kstar = tgt["w"], tgt["k"]
    step = closed_loop_step(design)
    with np.errstate(all="ignore"):
        wn = np.asarray(step(w_star, kstar)[0]).ravel()
        wn_naive = np.asarray(step(tgt["naive_w"], kstar)[0]).ravel()
    resid = float(np.max(np.abs(wn - w_star)))
    ev["fixed_point_residual"] = resid
    ev["naive_target_residual"] = float(np.max(np.abs(wn_naive - tgt["naive_w"])))
    scale = 1.0 + float(np.max(np.abs(w_star)))
    ev["fixed_point_tolerance"] = 1e-9 * scale
    if not math.isfinite(resid) or resid > 1e-9 * scale:
        return _linearization_result(
            Verdict.UNDECIDED, None, None,
            f"the target is not a fixed point of the closed-loop step "
            f"(|step(w*) - w*| = {resid:.3g}): the linearization would be about "
            f"a non-equilibrium", ev)
    return None


@dataclass
class _Quotient:
    """The quotient Jacobian ``J_q`` in the coordinates q = (x, xr, ghat_i, s_i).

    ``phat`` holds per subsystem ``(base, M, p_i(x*) / |p_i(x*)|)`` (``base`` the
    offset of ghat_i in w), ``keep_idx`` the w indices of x, xr and ghat_i,
    ``Bu`` the input Jacobian of the plant at the target (rows of x; zero
    without a sign-switched subsystem), ``labels`` the names of the q
    coordinates, ``nw`` the size of w.
    """

    Jq: np.ndarray
    Bu: np.ndarray
    phat: list[tuple[int, int, np.ndarray]]
    keep_idx: list[int]
    labels: list[str]
    nw: int


def _basis_at(x: np.ndarray, fz) -> np.ndarray:
    """The fuzzy basis p(x) of the rule base ``fz`` at a point, as a flat array."""
    xsym = ca.SX.sym("x", x.size)
    return np.asarray(ca.Function("p", [xsym], [fuzzy_basis(xsym, fz.phi, fz.sigma,
                                                            fz.membership)])(x)).ravel()


def _quotient_jacobian(design, tgt: dict[str, Any], lstep: ca.Function, sym,
                       K: np.ndarray) -> _Quotient:
    """``J_q``: the Jacobian of ``Pi step(w* + Pi' q)`` w.r.t. q at q = 0, with ``s_i`` the
    coordinate of Theta_i along ``p_i(x*) / |p_i(x*)|``; the exact derivative
    ``-(k1 + k2 bbar) dS/dq`` of the sign-switched term is added through ``d w_next / d u``.
    """
    n, m = design.n, design.m
    w_star, kstar = tgt["w"], tgt["k"]
    nq = 2 * n + 2 * m
    q = sym.sym("q", nq)
    phat, keep_idx, pieces, proj_rows = [], list(range(2 * n)), [w_star[:2 * n] + q[:2 * n]], []
    for i, ((off, M), s) in enumerate(zip(adaptive_layout(design), design.subsystems,
                                          strict=True)):
        base = 2 * n + off
        keep_idx.append(base)
        p = _basis_at(w_star[:n], s.fuzzy)
        ph = p / np.linalg.norm(p)
        phat.append((base, M, ph))
        qi = 2 * n + 2 * i
        pieces.append(w_star[base] + q[qi])
        pieces.append(ca.DM(w_star[base + 1:base + 1 + M]) + ca.DM(ph) * q[qi + 1])
    wn_q, rec_q = lstep(ca.vertcat(*pieces), kstar)
    proj_rows.append(wn_q[:2 * n])
    for base, M, ph in phat:
        proj_rows.append(wn_q[base])
        proj_rows.append(ca.dot(ca.DM(ph), wn_q[base + 1:base + 1 + M]))
    Fq = ca.Function("Jq", [q], [ca.jacobian(ca.vertcat(*proj_rows), q),
                                 ca.jacobian(rec_q[3 * m:4 * m], q)])
    with np.errstate(all="ignore"):
        Jq, dSq = (np.asarray(v, dtype=float) for v in Fq(np.zeros(nq)))
    Bu = np.zeros((nq, m))
    if np.any(K):
        xp, up = ca.SX.sym("x", n), ca.SX.sym("u", m)
        pstep = design.plant.step_function()
        Bu_f = ca.Function("Bu", [xp, up], [ca.jacobian(pstep(xp, up), up)])
        Bu[:n] = np.asarray(Bu_f(w_star[:n], np.array(tgt["u"])), dtype=float)
        Jq = Jq + Bu @ (-K[:, None] * dSq)
    labels = _w_labels(design)[:2 * n]
    for i in range(1, m + 1):
        labels += [f"ghat{i}", f"Theta{i} along p{i}(x*)"]
    return _Quotient(Jq, Bu, phat, keep_idx, labels, lstep.size1_in(0))


def _full_jacobian(design, tgt: dict[str, Any], lstep: ca.Function, sym, K: np.ndarray,
                   quo: _Quotient) -> np.ndarray | None:
    """The full Jacobian J of the smooth step at w* (evidence, and to name non-finite entries),
    with the sign-switched term as in :func:`_quotient_jacobian`; None above
    ``FULL_JACOBIAN_LIMIT`` states.
    """
    nw, n, m = quo.nw, design.n, design.m
    if nw > FULL_JACOBIAN_LIMIT:
        return None
    w = sym.sym("w", nw)
    wn_s, rec = lstep(w, tgt["k"])
    Jf = ca.Function("J", [w], [ca.jacobian(wn_s, w), ca.jacobian(rec[3 * m:4 * m], w)])
    with np.errstate(all="ignore"):
        J, dS = (np.asarray(v, dtype=float) for v in Jf(tgt["w"]))
    if np.any(K):
        Bw = np.zeros((nw, m))
        Bw[:n] = quo.Bu[:n]
        J = J + Bw @ (-K[:, None] * dS)
    return J


def _non_finite_stage(labels: list[str], J: np.ndarray | None, quo: _Quotient,
                      ev: dict[str, Any]) -> CheckResult | None:
    """UNDECIDED naming the first non-finite Jacobian entries (of J when formed, else of
    J_q), or None when every entry is finite."""
    Jq = quo.Jq
    if J is not None:
        bad, lab_r, lab_c, bad_mat = np.argwhere(~np.isfinite(J)), labels, labels, J
    else:
        bad, lab_r, lab_c, bad_mat = np.argwhere(~np.isfinite(Jq)), quo.labels, quo.labels, Jq
    if bad.size == 0 and not np.all(np.isfinite(Jq)):  # pragma: no cover - defensive
        bad, lab_r, lab_c, bad_mat = np.argwhere(~np.isfinite(Jq)), quo.labels, quo.labels, Jq
    if not bad.size:
        return None
    entries = [f"d w_next[{r}] ({lab_r[r]}) / d w[{c}] ({lab_c[c]}) = {bad_mat[r, c]}"
               for r, c in bad[:5]]
    ev["non_finite_entries"] = entries
    ev["n_non_finite"] = int(bad.shape[0])
    return _linearization_result(
        Verdict.UNDECIDED, None, None,
        f"the closed loop is not differentiable at the target: "
        f"{entries[0]}" + (f" (+{bad.shape[0] - 1} more)" if bad.shape[0] > 1 else ""), ev)


def _spectral_evidence(J: np.ndarray | None, quo: _Quotient, ev: dict[str, Any]) -> np.ndarray:
    """Eigenvalues of J_q into ``ev``; with the full J also the invariance of ker Pi, the
    consistency ``max|Pi J Pi' - J_q|`` and the spectral radii of J and of its (x, xr, ghat)
    block. Returns the eigenvalues of J_q.
    """
    Jq, nw, nq = quo.Jq, quo.nw, quo.Jq.shape[0]
    eig_q = np.linalg.eigvals(Jq)
    ev.update({
        "spectral_radius": float(np.max(np.abs(eig_q))),
        "spectral_radius_used": "quotient by the Theta directions with p(x*)'v = 0 "
                                "(continuum of equilibria, eigenvalue 1)",
        "quotient_coordinates": quo.labels,
        "quotient_eigenvalues": [[float(z.real), float(z.imag)] for z in eig_q],
        "continuum_dimension": int(nw - nq),
        "jacobian_size": int(nw),
    })
    if J is None:
        ev["full_jacobian"] = (f"not formed: {nw} states > {FULL_JACOBIAN_LIMIT} "
                               f"(only the quotient Jacobian was computed)")
        return eig_q
    # Pi: the rows selecting x, xr, ghat_i and p_i(x*)'/|p_i| on Theta_i (orthonormal)
    n2 = nq - 2 * len(quo.phat)
    Pi = np.zeros((nq, nw))
    Pi[np.arange(n2), np.arange(n2)] = 1.0
    for i, (base, M, ph) in enumerate(quo.phat):
        Pi[n2 + 2 * i, base] = 1.0
        Pi[n2 + 2 * i + 1, base + 1:base + 1 + M] = ph
    # J maps ker(Pi) (the continuum directions) into itself iff Pi J = Jq Pi
    ev["invariance_residual"] = float(np.max(np.abs(Pi @ J - Jq @ Pi)))
    ev["quotient_consistency"] = float(np.max(np.abs(Pi @ J @ Pi.T - Jq)))
    ev["spectral_radius_full"] = float(np.max(np.abs(np.linalg.eigvals(J))))
    keep = quo.keep_idx
    ev["spectral_radius_x_xr_ghat"] = float(np.max(np.abs(
        np.linalg.eigvals(J[np.ix_(keep, keep)]))))
    return eig_q


def _linearization_verdict(eig_q: np.ndarray, ev: dict[str, Any]) -> CheckResult:
    """PASS when ``rho(J_q) < 1 - 1e-9``, FAIL when ``> 1 + 1e-9``, else UNDECIDED."""
    rho_q = float(np.max(np.abs(eig_q)))
    tol = 1e-9
    margin = 1.0 - rho_q
    lead = eig_q[int(np.argmax(np.abs(eig_q)))]
    lead_s = f"{lead.real:.6g}{lead.imag:+.6g}j" if abs(lead.imag) > 0 else f"{lead.real:.6g}"
    ev["leading_eigenvalue"] = [float(lead.real), float(lead.imag)]
    if margin > tol:
        verdict, text = Verdict.PASS, "locally stable"
    elif margin < -tol:
        verdict, text = Verdict.FAIL, "unstable"
    else:
        verdict, text = Verdict.UNDECIDED, "marginal (|eigenvalue| = 1 within tolerance)"
    return _linearization_result(verdict, margin, tol,
                                 f"target equilibrium {text}: spectral radius {rho_q:.6g} of the "
                                 f"linearized closed loop (leading eigenvalue {lead_s})", ev)


def check_closed_loop(design, sim_result=None) -> list[CheckResult]:
    """All closed-loop checks: simulation, chattering (per subsystem), linearization.

    Parameters
    ----------
    design : fsmc_sym.Design
    sim_result : fsmc_sym.SimulationResult, optional
        The VM simulation of the design (simulated here when not given).

    Returns
    -------
    list of CheckResult
        ``closed_loop_simulation``, then ``chattering`` for each subsystem,
        then ``closed_loop_linearization``.
    """
    res = _simulate_if_needed(design, sim_result)
    return [check_closed_loop_simulation(design, res), *check_chattering(design, res),
            check_linearization(design, res)]
