"""The point certificate of :mod:`verification.certificate`: pilot run, finite horizon
(both readings, arb balls), the local theorem at candidate steps N (docs/certificate.md).
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from fsmc_sym.blocks.fuzzy import fuzzy_basis
from fsmc_sym.design.schema import Design
from fsmc_sym.model.controller import adaptive_layout
from fsmc_sym.model.loop import initial_state, simulate

from ._cert_arb import (
    ArbProgram,
    EnclosureLost,
    const_ball,
    const_reading,
    flint_module,
    norm2_up,
)
from ._cert_local import Coordinates, local_certificate, phi_eval
from ._cert_norm import make_block_norm
from ._graphs import closed_loop_step

__all__ = ["CertificateOutcome", "point_certificate", "certificate_budgets", "NOT_COVERED"]

#: What the certificate says about the floating-point C build.
NOT_COVERED = ("the floating-point C build is not covered: the certificate is about the real "
               "arithmetic of the closed loop (no bound on the difference is proved)")

_PREC = 200          # bits of the arb balls
_MAX_RULES = 729     # larger rule bases: UNDECIDED (cost)


@dataclass
class CertificateOutcome:
    """Result of a point or box certificate.

    Attributes
    ----------
    status : {"proved", "violated", "undecided"}
    reason : str
        Why (for undecided/violated), or the statement proved.
    hint : str
        What would help (undecided).
    evidence : dict
        N*, q, r, bounds, boxes, seconds (JSON-serializable).
    """

    status: str
    reason: str
    hint: str = ""
    evidence: dict[str, Any] = field(default_factory=dict)


def certificate_budgets(design: Design) -> dict[str, Any]:
    """Budgets and X0 from the design's ``[certificate]`` table (defaults when absent)."""
    c = getattr(design, "certificate", None)
    default_steps = max(400, 4 * design.steps)
    if c is None:
        return {"x0_lower": None, "x0_upper": None, "steps": default_steps,
                "seconds": 60.0, "max_boxes": 64}
    return {"x0_lower": c.x0_lower, "x0_upper": c.x0_upper,
            "steps": c.steps if c.steps is not None else default_steps,
            "seconds": c.seconds if c.seconds is not None else 60.0,
            "max_boxes": c.max_boxes if c.max_boxes is not None else 64}


def _f(a) -> float:
    """A float that is >= the arb's upper end (rounded up by one ulp)."""
    return float(np.nextafter(float(a.upper()), np.inf))


def _up(x: float, digits: int = 6) -> str:
    """``x`` (>= 0) printed with ``digits`` significant digits, rounded UP: a bound stays a
    bound in the text (``.6g`` rounds to nearest and may print less than what is proven)."""
    import decimal

    if not math.isfinite(x) or x == 0:
        return repr(x)
    d = decimal.Decimal(x)
    q = decimal.Decimal(1).scaleb(d.adjusted() - digits + 1)
    up = d.quantize(q, rounding=decimal.ROUND_CEILING).normalize()
    return format(up, "f" if -5 < d.adjusted() < 15 else "e")


# ---------------------------------------------------------------------------
# preconditions and the float pilot run
# ---------------------------------------------------------------------------

def _preconditions(design: Design) -> str | None:
    for i, s in enumerate(design.subsystems, start=1):
        if s.reference.kind not in ("constant", "step") or \
                (s.reference.kind == "step" and s.reference.start > 0):
            return (f"time-varying reference: not covered (subsystem {i}: "
                    f"{s.reference.describe()})")
        if s.fuzzy.n_rules > _MAX_RULES:
            return f"subsystem {i} has {s.fuzzy.n_rules} rules (> {_MAX_RULES}): too costly"
    return None


def _nonsmooth_law(design: Design) -> str | None:
    for i, s in enumerate(design.subsystems, start=1):
        if s.switching == "sign":
            return (f"sign switching (subsystem {i}): law (15) jumps at S = 0 (sign(0) = 0), "
                    f"so the closed loop is not differentiable at the target and the local "
                    f"theorem does not apply")
    return None


def _float_coords(design: Design, states: np.ndarray, phat, v) -> np.ndarray:
    """zeta = (x, xr, ghat, mu) of each row of stacked states (floats)."""
    n, z0 = design.n, 2 * design.n
    cols = [states[:, :2 * n]]
    gh, mu = [], []
    for (off, M), p, vi in zip(adaptive_layout(design), phat, v, strict=True):
        gh.append(states[:, z0 + off])
        mu.append(states[:, z0 + off + 1:z0 + off + 1 + M] @ p / float(p @ vi))
    return np.column_stack(cols + gh + mu)


def _basis_functions(design: Design) -> list[ca.Function]:
    x = ca.SX.sym("x", design.n)
    return [ca.Function(f"p{i}", [x], [fuzzy_basis(x, s.fuzzy.phi, s.fuzzy.sigma,
                                                   s.fuzzy.membership)])
            for i, s in enumerate(design.subsystems)]


def _pilot(design: Design, w0: np.ndarray, steps: int) -> dict:
    """Float simulation: target, coordinates and the first step N0 near the target."""
    sim = simulate(design, steps, w0=w0)
    if sim.diverged:
        return {"diverged": True, "reason": sim.reason, "sim": sim,
                "hint": "other gains: the float run diverges"}
    last = sim.states[-1]
    basis = _basis_functions(design)
    phat = [np.asarray(b(last[:design.n])).ravel() for b in basis]
    v = [p / float(p @ p) for p in phat]
    zeta = _float_coords(design, sim.states, phat, v)
    zhat = zeta[-1]
    err = np.max(np.abs(np.hstack([sim.e, sim.S])), axis=1)
    scale = max(1e-300, float(np.max(np.abs(zhat))) + 1.0)
    if err[-1] > 1e-8 * scale:
        return {"diverged": False, "converged": False, "sim": sim,
                "hint": "a larger [certificate] steps budget",
                "reason": f"the float trajectory has not converged after {steps} steps "
                          f"(final max(|e|, |S|) = {err[-1]:.3g})"}
    dist = np.max(np.abs(zeta - zhat), axis=1)
    tol = 1e-6 * scale
    far = np.flatnonzero(dist > tol)
    n0 = int(far[-1]) + 1 if far.size else 0
    return {"diverged": False, "converged": True, "sim": sim, "phat": phat, "v": v,
            "zhat": zhat, "N0": max(n0, 1), "dist": dist}


def _float_jacobian(prog: ArbProgram, co: Coordinates, zhat, thetat) -> np.ndarray:
    fl = flint_module()
    d = co.d
    seeds = [[fl.arb(1.0 if i == j else 0.0) for j in range(d)] for i in range(d)]
    zh = [fl.arb(float(a)) for a in zhat]
    th = [[fl.arb(float(a)) for a in t] for t in thetat]
    r = phi_eval(prog, co, zh, th, fl.arb(0), zeta_seeds=seeds)
    return np.array([[float(t[j].mid()) if t is not None else 0.0 for j in range(d)]
                     for t in r["dzeta"]])


# ---------------------------------------------------------------------------
# the point certificate
# ---------------------------------------------------------------------------

@dataclass
class _Track:
    """Running maxima of |u|, ||Theta||, |ghat| over the enclosed steps."""

    u: list
    theta: list
    ghat: list

    def add(self, design: Design, w: list, rec: list) -> None:
        m, z0 = design.m, 2 * design.n
        for i, (off, M) in enumerate(adaptive_layout(design)):
            self.u[i] = max(self.u[i], _f(abs(rec[4 * m + i])))
            self.ghat[i] = max(self.ghat[i], _f(abs(w[z0 + off])))
            self.theta[i] = max(self.theta[i], _f(norm2_up(w[z0 + off + 1:z0 + off + 1 + M])))


def _exceeds(vals: list, thr: float) -> int | None:
    """Index of an entry whose |value| is proven > thr, or None."""
    for j, a in enumerate(vals):
        if abs(a).lower() > thr:
            return j
    return None


def _horizon_step(prog: ArbProgram, design: Design, w: list, k: int):
    fl = flint_module()
    vals, _ = prog.run([*w, fl.arb(k)])
    nw = len(w)
    return vals[:nw], vals[nw:]


def _k_ball(N: int):
    """The ball of step indices [N, N + 2^80] (every k >= N the proof needs)."""
    fl = flint_module()
    half = fl.arb(2) ** 79
    return fl.arb(N) + half + fl.arb(0, 1) * half


def _nonzero(a) -> bool:
    """Whether the ball a is proven != 0 (arb: ``a != 0`` is true only when certain)."""
    return bool(a > 0 or a < 0)


def _basis_check(design: Design, co: Coordinates):
    """``boxZ -> None | reason``: p_i(x)' G_i^-1 phat_i > 0 and sum(C_i) != 0 (S* = 0)."""
    fl = flint_module()
    progs = [ArbProgram(b) for b in _basis_functions(design)]
    ginv = []
    for s in design.subsystems:
        g = s.ginv
        ginv.append(np.asarray(g, dtype=float))

    def check(boxZ: list) -> str | None:
        x = boxZ[:design.n]
        for i, s in enumerate(design.subsystems):
            if not _nonzero(sum((const_ball(c) for c in s.C), fl.arb(0))):
                return f"sum of C_{i + 1} is not proven nonzero"
            p, _ = progs[i].run(x)
            g = ginv[i]
            ph = co.phat_b[i]
            if g.ndim == 0:
                gp = [const_ball(float(g)) * a for a in ph]
            elif g.ndim == 1:
                gp = [const_ball(float(gj)) * a for gj, a in zip(g, ph, strict=True)]
            else:
                gp = [sum((const_ball(float(g[r, c])) * ph[c] for c in range(len(ph))),
                          fl.arb(0)) for r in range(len(ph))]
            if not sum((a * b for a, b in zip(p, gp, strict=True)), fl.arb(0)) > 0:
                return (f"p_{i + 1}(x)' G^-1 phat_{i + 1} is not proven > 0 on Z: a fixed "
                        f"point of Phi might have S != 0")
        return None

    return check


def _setup(design: Design, pilot: dict, prog: ArbProgram):
    """Coordinates, the norm |.|_W, and the first step N0 whose float zeta is within
    1e-9 of the target in |.|_W (stored in ``pilot["N0"]``)."""
    co = Coordinates(design.n, design.m, adaptive_layout(design), pilot["phat"], pilot["v"])
    states = pilot["sim"].states
    _, tht = co.split([flint_module().arb(float(a)) for a in states[-1]])
    thm = [[float(t.mid()) for t in ti] for ti in tht]
    A = _float_jacobian(prog, co, pilot["zhat"], thm)
    norm = make_block_norm(A)
    zeta = _float_coords(design, states, pilot["phat"], pilot["v"])
    y = np.linalg.solve(norm.W, (zeta - pilot["zhat"]).T).T
    dist = np.max([np.linalg.norm(y[:, list(b)], axis=1) for b in norm.blocks], axis=0)
    floor = float(np.min(dist[-50:]))      # the float noise of the pilot, in |.|_W
    far = np.flatnonzero(dist > max(1e-9, 100 * floor))
    if os.environ.get("FSMC_CERT_DEBUG"):
        print(f"certificate: float noise in |.|_W {floor:.3g}, cond(W) "
              f"{np.linalg.cond(norm.W):.3g}, q_float {norm.q_float:.4g}")
    pilot["N0"] = max(1, int(far[-1]) + 1 if far.size else 1)
    return co, norm


def _candidates(N0: int, budget: int) -> list[int]:
    out, N = [], N0
    while len(out) < 12 and N - budget <= 0:
        out.append(N)
        N = N + max(5, N // 2)
    return out


def _propagate(prog: ArbProgram, design: Design, w: list, k0: int, k1: int, track: _Track,
               deadline: float) -> tuple[list, dict | None]:
    """Enclose steps k0 .. k1 - 1; returns (w_k1, None) or (w_k, the event that stopped it)."""
    thr = design.simulation.divergence_threshold
    for k in range(k0, k1):
        if time.perf_counter() > deadline:
            return w, {"kind": "timeout", "step": k}
        try:
            w_next, rec = _horizon_step(prog, design, w, k)
        except (EnclosureLost, ZeroDivisionError) as exc:
            return w, {"kind": "lost", "step": k, "detail": str(exc)}
        j = _exceeds(rec, thr)
        jw = _exceeds(w_next, thr)
        if j is not None or jw is not None:
            what = (f"record entry {j} of step {k}" if j is not None
                    else f"state entry {jw} after step {k}")
            return w, {"kind": "violated", "step": k, "detail": what}
        track.add(design, w, rec)
        w = w_next
    return w, None


def _event_outcome(ev: dict, design: Design, extra: str = "") -> CertificateOutcome:
    thr = design.simulation.divergence_threshold
    if ev["kind"] == "violated":
        return CertificateOutcome(
            "violated", f"the arb enclosure of the trajectory from x0{extra} proves "
            f"|{ev['detail']}| > simulation.divergence_threshold = {thr:g} (the design's "
            f"definition of divergence): a rigorous witness", evidence={"witness_step": ev["step"]})
    if ev["kind"] == "timeout":
        return CertificateOutcome("undecided", f"time budget exhausted at step {ev['step']}"
                                  + extra, "a larger [certificate] seconds budget")
    return CertificateOutcome("undecided", f"the enclosure was lost at step {ev['step']} "
                              f"({ev.get('detail', '')})" + extra,
                              "a higher precision or a shorter horizon")


def _no_local(design: Design, prog, w, pilot: dict, why: str, steps: int,
              deadline: float) -> CertificateOutcome:
    """No local argument: when the float run diverged, enclose up to its divergence step
    (plus one) looking for a FAIL witness; UNDECIDED with ``why`` otherwise."""
    sim = pilot["sim"]
    if not sim.diverged:
        return CertificateOutcome("undecided", why, pilot.get("hint", ""))
    track = _Track([0.0] * design.m, [0.0] * design.m, [0.0] * design.m)
    k1 = min(steps, sim.n_steps + 2)
    _, ev = _propagate(prog, design, w, 0, k1, track, deadline)
    if ev is not None and ev["kind"] == "violated":
        return _event_outcome(ev, design, " (double reading)")
    return CertificateOutcome("undecided", why, pilot.get("hint", ""))


def point_certificate(design: Design, x0: np.ndarray | None = None, *,
                      steps: int | None = None, seconds: float | None = None
                      ) -> CertificateOutcome:
    """The certificate from one initial state (the design's x0 by default).

    Parameters
    ----------
    design : Design
    x0 : numpy.ndarray, optional
        Initial plant state (default ``simulation.x0``; the exact decimals of the
        design are covered: each double is taken together with its shortest decimal).
    steps, seconds : int, float, optional
        Horizon and time budgets (default from :func:`certificate_budgets`).
    """
    b = certificate_budgets(design)
    steps = int(steps or b["steps"])
    seconds = float(seconds or b["seconds"])
    t0 = time.perf_counter()
    fl = flint_module()
    prev = fl.ctx.prec
    try:
        out = _point(design, x0, steps, t0 + seconds, t0)
    finally:
        fl.ctx.prec = prev
    out.evidence.setdefault("seconds", round(time.perf_counter() - t0, 3))
    out.evidence.setdefault("boxes", 1)
    return out


def _point(design: Design, x0, steps: int, deadline: float, t0: float) -> CertificateOutcome:
    why = _preconditions(design)
    if why is not None:
        return CertificateOutcome("undecided", why, "a constant reference")
    w0 = initial_state(design)
    if x0 is not None:
        w0[:design.n] = np.asarray(x0, dtype=float)
    step = closed_loop_step(design, ca.SX)
    pilot = _pilot(design, w0, steps)
    fl = flint_module()
    why = _nonsmooth_law(design)
    if why is not None:
        pilot["hint"] = "sat switching (a law differentiable at the target)"
    elif pilot["diverged"] or not pilot["converged"]:
        why = f"no convergence to certify: {pilot['reason']}"
    norm = co = ball = None
    if why is None:
        fl.ctx.prec = _PREC
        ball = ArbProgram(step, "ball")
        co, norm = _setup(design, pilot, ball)
        if norm.q_float >= 1:
            why = (f"the linearization at the target is not a contraction in |.|_W (float "
                   f"estimate {norm.q_float:.6g})")
            pilot["hint"] = "gains whose linearization at the target is Schur"
    if why is not None:
        fl.ctx.prec = _horizon_prec(steps)
        prog = ArbProgram(step, "double")
        w = [const_reading(float(a), "double") for a in w0]
        return _no_local(design, prog, w, pilot, why, steps, deadline)
    return _point_local(design, step, w0, ball, co, norm, pilot, steps, deadline)


#: The two readings of a number (equations.md section 10): the finite horizon is
#: enclosed for each (exact inputs: no wrapping of a constant's uncertainty).
_READINGS = ("double", "decimal")


def _horizon_prec(steps: int, N0: int | None = None) -> int:
    """Bits for the finite horizon: rounding radii may grow ~8x per step by wrapping.

    Enough for ``min(steps, 3 N0 + 100)`` steps (N0: the pilot's first step near the
    target); a longer horizon may lose the enclosure (UNDECIDED, never wrong).
    """
    horizon = steps if N0 is None else min(steps, 3 * N0 + 100)
    return int(min(8192, 128 + 3 * horizon))


def _point_local(design, step, w0, ball, co, norm, pilot, steps, deadline) -> CertificateOutcome:
    """Finite horizon (both readings) then the local theorem at the candidate steps.

    An enclosure lost by wrapping is retried from step 0 at a precision scaled by the
    observed loss (up to 8192 bits).
    """
    fl = flint_module()
    prec = _horizon_prec(steps, pilot["N0"])
    while True:
        fl.ctx.prec = prec
        readings = {r: (ArbProgram(step, r), [const_reading(float(a), r) for a in w0])
                    for r in _READINGS}
        out, lost_at = _point_attempt(design, readings, ball, co, norm, pilot, steps, deadline)
        if lost_at is None or prec >= 8192 or time.perf_counter() > deadline:
            return out
        target = min(steps, _candidates(pilot["N0"], steps)[-1])
        prec = int(min(8192, max(2 * prec, prec * 1.3 * target / max(lost_at, 1) + 128)))


def _point_attempt(design, readings, ball, co, norm, pilot, steps, deadline):
    """One attempt at the current precision: (outcome, step of a lost enclosure or None)."""
    fl = flint_module()
    track = _Track([0.0] * design.m, [0.0] * design.m, [0.0] * design.m)
    basis_ok = _basis_check(design, co)
    ws = {r: w for r, (_, w) in readings.items()}
    k, last = 0, None
    prec = fl.ctx.prec
    for N in _candidates(pilot["N0"], steps):
        fl.ctx.prec = prec
        for r, (prog, _) in readings.items():
            ws[r], ev = _propagate(prog, design, ws[r], k, N, track, deadline)
            if ev is not None:
                lost = ev["step"] if ev["kind"] == "lost" else None
                return _event_outcome(ev, design, f" ({r} reading, {prec} bits)"), lost
        k = N
        if time.perf_counter() > deadline:
            return _event_outcome({"kind": "timeout", "step": N}, design), None
        wN = [a.union(b) for a, b in zip(ws["double"], ws["decimal"], strict=True)]
        fl.ctx.prec = _PREC
        loc = local_certificate(ball, co, norm, wN, _k_ball(N), basis_ok)
        if loc.ok:
            out = _proved(design, co, norm, N, loc.numbers, track)
            out.evidence["precision_bits"] = prec
            return out, None
        if os.environ.get("FSMC_CERT_DEBUG"):
            print(f"certificate: N = {N}: {loc.reason}")
        last = loc
    return CertificateOutcome("undecided", f"local theorem not established up to step {k} "
                              f"of {steps}: {last.reason if last else 'no candidate step'}",
                              (last.hint if last else "") or "a larger steps budget"), None


def _proved(design, co, norm, N, num, track) -> CertificateOutcome:
    n = design.n
    fl = flint_module()
    sig, eps = [], []
    offs = design.plant.offsets
    for i, s in enumerate(design.subsystems):
        aS = [fl.arb(0)] * co.d
        aE = [fl.arb(0)] * co.d
        for j, c in enumerate(s.C):
            aS[offs[i] + j] = const_ball(c)
            aS[n + offs[i] + j] = -const_ball(c)
        aE[offs[i]], aE[n + offs[i]] = fl.arb(1), fl.arb(-1)
        sig.append(norm.dual(aS))
        eps.append(norm.dual(aE))
    qp, DN = num["q_prime"], num["D_N"]
    ev = {
        "N_star": N, "q": _f(num["q"]), "q_prime": _f(qp), "r": _f(num["R"]),
        "D_N": _f(DN), "rho": _f(num["rho"]), "gamma": _f(num["gamma"]),
        "bound_abs_u": [max(a, _f(b)) for a, b in zip(track.u, num["u_abs"], strict=True)],
        "bound_theta_norm": [max(a, _f(b)) for a, b in zip(track.theta, num["theta_norm"],
                                                              strict=True)],
        "bound_abs_ghat": [max(a, _f(b)) for a, b in zip(track.ghat, num["ghat_abs"],
                                                          strict=True)],
        "S_rate": [f"|S_{i + 1},k| <= {_up(_f(s * DN))} * {_up(_f(qp))}^(k - {N})"
                   for i, s in enumerate(sig)],
        "e_rate": [f"|e_{i + 1},k| <= {_up(_f(e * DN))} * {_up(_f(qp))}^(k - {N})"
                   for i, e in enumerate(eps)],
        "norm_blocks": [len(b) for b in norm.blocks], "q_float_target": norm.q_float,
        "c_build": NOT_COVERED,
    }
    msg = (f"proved: every trajectory from X0 stays finite and |e|, |S| -> 0 geometrically "
           f"(rate {_up(_f(qp), 4)}) from step N* = {N}")
    return CertificateOutcome("proved", msg, evidence=ev)
