"""The box certificate of :mod:`verification.certificate` (docs/certificate.md, section 2).

For a sub-box of X0 the centre trajectory is enclosed by arb balls (both readings) and the
deviation of every trajectory from it by a zonotope (:mod:`verification._cert_zono`),
stepped with the interval Jacobian of the closed-loop step over the tube (Clarke mean-value
theorem; undecided fmax/fmin ties by their smooth selections). At candidate steps N the
local theorem (:mod:`verification._cert_local`) is checked on the step-N set (or pieces of
it); a sub-box that fails is bisected up to ``max_boxes``.
"""

from __future__ import annotations

import os
import time

import casadi as ca
import numpy as np

from fsmc_sym.design.schema import Design
from fsmc_sym.model.loop import initial_state

from ._cert_arb import (
    ArbProgram,
    EnclosureLost,
    NonSmoothError,
    const_ball,
    const_reading,
    flint_module,
)
from ._cert_local import local_certificate
from ._cert_point import (
    _PREC,
    _READINGS,
    CertificateOutcome,
    _basis_check,
    _candidates,
    _event_outcome,
    _exceeds,
    _horizon_prec,
    _k_ball,
    _nonsmooth_law,
    _pilot,
    _point,
    _preconditions,
    _proved,
    _setup,
    _Track,
    _up,
    certificate_budgets,
)
from ._cert_zono import (
    deviation_init,
    deviation_step,
    jacobian_midrad,
    piece_balls,
    tube_balls,
)
from ._graphs import closed_loop_step

__all__ = ["box_certificate"]


def _box_step(design, progs, ball, state, k: int):
    """One step: the centre (both readings, arb) and the deviation zonotope.

    ``state`` = (centres: dict reading -> list of arb, dev: :class:`Deviation`). The
    tangents of the step over the tube ``T_k`` (identity seeds) give the interval
    Jacobian; returns (next state, record enclosure over the tube, centre records, tube).
    """
    fl = flint_module()
    centres, dev = state
    kk = fl.arb(k)
    nw = dev.A.shape[0]
    nxt = {}
    for r, prog in progs.items():
        vals, _ = prog.run([*centres[r], kk])
        nxt[r] = vals
    hull = [a.union(b) for a, b in zip(centres["double"], centres["decimal"], strict=True)]
    tube = tube_balls(hull, dev)
    prec = fl.ctx.prec
    fl.ctx.prec = _PREC
    try:
        vals, tans = ball.run([*tube, kk], [*_identity(nw), None])
        if 0 < ball.last_ties <= _MAX_TIES:
            tans = _selection_hull(ball, [*tube, kk], nw, ball.last_ties)
    finally:
        fl.ctx.prec = prec
    Jm, Jr = jacobian_midrad(tans, nw)
    if not (np.isfinite(Jm).all() and np.isfinite(Jr).all()):
        raise EnclosureLost("the interval Jacobian over the tube is not finite")
    dev1 = deviation_step(dev, Jm, Jr)
    new_state = ({r: v[:nw] for r, v in nxt.items()}, dev1)
    return new_state, vals[nw:], {r: v[nw:] for r, v in nxt.items()}, tube


_MAX_TIES = 4        # undecided fmax/fmin ties resolved by their 2^t smooth selections


def _selection_hull(ball, inputs, nw: int, t: int) -> list:
    """Tangents: the hull over the 2^t selections of the t undecided fmax/fmin ties.

    A tie of fmax(a, b) on the tube makes the step piecewise smooth with the selections
    a or b; the Clarke Jacobian is in the convex hull of the selection Jacobians
    (docs/certificate.md, sections 2 and 5), which is thinner than the node-wise hull of
    the tangents when the selections agree downstream (the shifted Gaussian memberships).
    """
    out = None
    for c in range(2 ** t):
        _, tans = ball.run(inputs, [*_identity(nw), None], ties=[(c >> i) & 1 for i in range(t)])
        if out is None:
            out = [None if tr is None else list(tr) for tr in tans]
            continue
        for i, tr in enumerate(tans):
            if tr is None and out[i] is None:
                continue
            zero = flint_module().arb(0)
            a = out[i] or [zero] * len(tr)
            b = tr or [zero] * len(a)
            out[i] = [x.union(y) for x, y in zip(a, b, strict=True)]
    return out


_ID_CACHE: dict = {}


def _identity(nw: int) -> list:
    key = (nw, flint_module().ctx.prec)
    if key not in _ID_CACHE:
        fl = flint_module()
        _ID_CACHE[key] = [[fl.arb(1 if i == j else 0) for j in range(nw)] for i in range(nw)]
    return _ID_CACHE[key]


def _box_init(design, lo, hi, w0):
    """Centre trajectories (both readings) and the deviation set of the box [lo, hi].

    The box ends are taken with both readings (the hull); ``c`` is the float midpoint, in
    each reading, and the half-widths ``h >= |x0 - c|`` for every x0 in the box and both
    readings of c (rounded up).
    """
    n = design.n
    lo_b = [const_ball(float(a)).lower() for a in lo]
    hi_b = [const_ball(float(a)).upper() for a in hi]
    c = [float(a) for a in w0[:n]]
    h = np.array([max(0.0, *(float((cb - const_reading(ci, r)).upper()) for r in _READINGS),
                      *(float((const_reading(ci, r) - lb).upper()) for r in _READINGS))
                  for ci, lb, cb in zip(c, lo_b, hi_b, strict=True)])
    h = np.nextafter(h, np.inf) * (h > 0)
    centres = {r: [const_reading(float(a), r) for a in w0] for r in _READINGS}
    return (centres, deviation_init(len(w0), h))


def _box_horizon(design, progs, ball, state, k0, k1, track, deadline):
    """Enclose steps k0 .. k1 - 1 of a sub-box; (state, None) or (state, event)."""
    thr = design.simulation.divergence_threshold
    for k in range(k0, k1):
        if time.perf_counter() > deadline:
            return state, {"kind": "timeout", "step": k}
        try:
            nxt, rec, crec, tube = _box_step(design, progs, ball, state, k)
        except NonSmoothError as exc:
            return state, {"kind": "split", "step": k, "detail": str(exc)}
        except (EnclosureLost, ZeroDivisionError) as exc:
            return state, {"kind": "split", "step": k, "detail": f"enclosure lost: {exc}"}
        for r in progs:
            j = _exceeds(crec[r], thr)
            if j is not None:
                return state, {"kind": "violated", "step": k,
                               "detail": f"record entry {j} of step {k} (box centre)"}
        if not np.all(nxt[1].bound() < 1e6):
            return state, {"kind": "split", "step": k, "detail": "enclosure too wide"}
        track.add(design, tube, rec)
        if os.environ.get("FSMC_CERT_DEBUG"):
            dv = nxt[1]
            print(f"box step {k}: |A| {np.abs(dv.A).max():.3g} G {np.abs(dv.G).sum(1).max():.3g} "
                  f"|e| {dv.bound().max():.3g} rec {[float(a.mid()) for a in crec['double'][:4]]}")
        state = nxt
    return state, None


def _box_wN(state) -> list:
    """The enclosure of w_N for every x0 of the sub-box (hull of readings + deviation)."""
    centres, dev = state
    hull = [a.union(b) for a, b in zip(centres["double"], centres["decimal"], strict=True)]
    return tube_balls(hull, dev)


def _one_box(design, step_progs, ball, lo, hi, steps, deadline) -> CertificateOutcome:
    """The certificate for one sub-box: ``proved``, ``violated``, ``split`` or ``undecided``."""
    fl = flint_module()
    w0 = initial_state(design)
    w0[:design.n] = (np.asarray(lo) + np.asarray(hi)) / 2
    pilot = _pilot(design, w0, steps)
    if pilot["diverged"] or not pilot["converged"]:
        return CertificateOutcome("undecided", f"from the centre of a sub-box: {pilot['reason']}",
                                  "a smaller box")
    fl.ctx.prec = _PREC
    co, norm = _setup(design, pilot, ball)
    if norm.q_float >= 1:
        return CertificateOutcome("undecided", "the linearization at the target is not a "
                                  f"contraction in |.|_W ({norm.q_float:.6g})", "")
    basis_ok = _basis_check(design, co)
    track = _Track([0.0] * design.m, [0.0] * design.m, [0.0] * design.m)
    hprec = _horizon_prec(steps, pilot["N0"])
    fl.ctx.prec = hprec
    state = _box_init(design, lo, hi, w0)
    k, last = 0, "no candidate step"
    for N in _candidates(pilot["N0"], steps):
        fl.ctx.prec = hprec
        state, ev = _box_horizon(design, step_progs, ball, state, k, N, track, deadline)
        if ev is not None:
            if ev["kind"] == "split":
                return CertificateOutcome("split", f"step {ev['step']}: {ev['detail']}")
            return _event_outcome(ev, design)
        k = N
        fl.ctx.prec = _PREC
        out, last = _local_pieces(design, ball, co, norm, state, N, basis_ok, track, deadline)
        if out is not None:
            out.evidence["deviation_bound_N"] = float(np.max(state[1].bound()))
            return out
    return CertificateOutcome("split", f"local theorem not established: {last}")


_MAX_PIECES = 64     # pieces of the zonotope at step N tried by the local theorem


def _local_pieces(design, ball, co, norm, state, N, basis_ok, track, deadline):
    """The local theorem at step N on pieces of the deviation zonotope.

    The parameter box delta in [-1, 1]^n of the zonotope ``A delta + G gamma`` is bisected
    (along the direction j of the largest ``||A_j|| width_j``) until the local theorem
    holds on the enclosure of every piece (every x0 of the sub-box has its delta in a
    piece, so its w_N is in that piece's enclosure), at most ``_MAX_PIECES`` pieces.
    Returns (outcome or None, last reason).
    """
    fl = flint_module()
    centres, dev = state
    hull = [a.union(b) for a, b in zip(centres["double"], centres["decimal"], strict=True)]
    n = dev.A.shape[1]
    weight = np.linalg.norm(dev.A, axis=0)
    queue, done, tried, last = [(-np.ones(n), np.ones(n))], [], 0, ""
    while queue:
        if tried >= _MAX_PIECES or time.perf_counter() > deadline:
            return None, f"{last} ({len(done)} of {tried} pieces of the step-{N} set proved)"
        plo, phi = queue.pop(0)
        tried += 1
        fl.ctx.prec = _PREC
        loc = local_certificate(ball, co, norm, piece_balls(hull, dev, plo, phi), _k_ball(N),
                                basis_ok)
        if loc.ok:
            done.append(_proved(design, co, norm, N, loc.numbers, track))
            continue
        last = loc.reason
        j = int(np.argmax(weight * (phi - plo)))
        if weight[j] == 0:
            return None, last
        mid = 0.5 * (plo[j] + phi[j])
        a_hi, b_lo = phi.copy(), plo.copy()
        a_hi[j], b_lo[j] = mid, mid
        queue += [(plo, a_hi), (b_lo, phi)]
    out = _combine(done, 1)
    out.evidence["local_pieces"] = len(done)
    return out, ""


def _bisect(lo, hi, widths):
    rel = [(h - lo_) / w if w > 0 else 0.0 for lo_, h, w in zip(lo, hi, widths, strict=True)]
    j = int(np.argmax(rel))
    mid = (lo[j] + hi[j]) / 2
    a_hi, b_lo = list(hi), list(lo)
    a_hi[j], b_lo[j] = mid, mid
    return (list(lo), a_hi), (b_lo, list(hi))


def box_certificate(design: Design, lo, hi, *, steps: int | None = None,
                    seconds: float | None = None, max_boxes: int | None = None
                    ) -> CertificateOutcome:
    """The certificate for every x0 in the box [lo, hi] (split up to ``max_boxes``)."""
    b = certificate_budgets(design)
    steps, seconds = int(steps or b["steps"]), float(seconds or b["seconds"])
    max_boxes = int(max_boxes or b["max_boxes"])
    t0 = time.perf_counter()
    fl = flint_module()
    prev = fl.ctx.prec
    try:
        out = _box_driver(design, list(lo), list(hi), steps, t0 + seconds, max_boxes)
    finally:
        fl.ctx.prec = prev
    out.evidence["seconds"] = round(time.perf_counter() - t0, 3)
    return out


def _box_driver(design, lo, hi, steps, deadline, max_boxes) -> CertificateOutcome:
    fl = flint_module()
    why = _preconditions(design) or _nonsmooth_law(design)
    if why is not None:
        c = (np.asarray(lo) + np.asarray(hi)) / 2
        out = _point(design, c, steps, deadline, 0.0)
        if out.status == "violated":
            out.reason += " (from the centre of X0)"
            return out
        return CertificateOutcome("undecided", why, "a sat law and a constant reference")
    step = closed_loop_step(design, ca.SX)
    fl.ctx.prec = _horizon_prec(steps)
    progs = {r: ArbProgram(step, r) for r in _READINGS}
    fl.ctx.prec = _PREC
    ball = ArbProgram(step, "ball")
    widths = [h - a for a, h in zip(lo, hi, strict=True)]
    queue, done, boxes, last = [(lo, hi)], [], 0, ""
    while queue:
        if boxes >= max_boxes or time.perf_counter() > deadline:
            return CertificateOutcome(
                "undecided", f"budget exhausted: {boxes} boxes of {max_boxes}, {len(done)} "
                f"proved, {len(queue)} open (last: {last})",
                "a smaller box, a larger max_boxes or seconds budget",
                evidence={"boxes": boxes, "proved_boxes": len(done)})
        blo, bhi = queue.pop(0)
        boxes += 1
        res = _one_box(design, progs, ball, blo, bhi, steps, deadline)
        if res.status == "proved":
            done.append(res)
        elif res.status == "split":
            last = res.reason
            queue.extend(_bisect(blo, bhi, widths))
        elif res.status == "violated":
            return res
        else:
            return CertificateOutcome("undecided", res.reason, res.hint,
                                      evidence={"boxes": boxes})
    return _combine(done, boxes)


def _combine(done: list[CertificateOutcome], boxes: int) -> CertificateOutcome:
    ev = dict(done[0].evidence)
    for key in ("N_star", "q", "q_prime", "r", "D_N", "rho", "gamma"):
        ev[key] = max(d.evidence[key] for d in done)
    for key in ("bound_abs_u", "bound_theta_norm", "bound_abs_ghat"):
        ev[key] = [max(v) for v in zip(*(d.evidence[key] for d in done), strict=True)]
    N, qp = ev["N_star"], ev["q_prime"]
    for key, sym in (("S_rate", "S"), ("e_rate", "e")):
        # box b: |S_i,k| <= c_b q_b^(k - N_b) <= c_b q'^(k - N*) for k >= N* >= N_b, q_b <= q'
        coefs = [max(_rate_coef(d.evidence[key][i]) for d in done)
                 for i in range(len(done[0].evidence[key]))]
        ev[key] = [f"|{sym}_{i + 1},k| <= {c!r} * {qp!r}^(k - {N})"
                   for i, c in enumerate(coefs)]
    ev["boxes"] = boxes
    ev["proved_boxes"] = len(done)
    msg = (f"proved on {len(done)} sub-boxes of X0: every trajectory stays finite and |e|, "
           f"|S| -> 0 geometrically (rate <= {_up(ev['q_prime'], 4)}) from step N* = "
           f"{ev['N_star']}")
    return CertificateOutcome("proved", msg, evidence=ev)


def _rate_coef(rate: str) -> float:
    """The coefficient c of a rate string ``|S_i,k| <= c * q^(k - N)``, rounded up.

    The strings print 6 significant digits (rounded to nearest): 1e-5 relative covers it.
    """
    return float(rate.split("<=")[1].split("*")[0]) * (1.0 + 1e-5)
