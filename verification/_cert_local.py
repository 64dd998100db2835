"""The local theorem of the closed-loop certificate (docs/certificate.md, sections 3-4).

Coordinates zeta = (x, xr, ghat, mu) with, per subsystem i,
``mu_i = phat_i' Theta_i / kappa_i`` and ``Theta_i = Thetat_i + v_i mu_i``
(``phat_i`` ~ p_i(x*) and ``v_i`` ~ phat_i / ||phat_i||^2 exact floats,
``kappa_i = phat_i' v_i``), so ``phat_i' Thetat_i = 0``. ``Phi(zeta; Thetat)``
is the closed-loop step (the SX graph of :func:`fsmc_sym.model.loop.closed_loop_step`)
in these coordinates. :func:`local_certificate` checks the hypotheses of the
theorem on a W-ball Z around the float target and a box T of Thetat.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from ._cert_arb import ArbProgram, EnclosureLost, NonSmoothError, flint_module, norm2_up
from ._cert_norm import BlockNorm

__all__ = ["Coordinates", "LocalOutcome", "local_certificate", "phi_eval"]


@dataclass
class Coordinates:
    """The (zeta, Thetat) coordinates of the stacked state w = [x; xr; z]."""

    n: int
    m: int
    layout: list[tuple[int, int]]
    phat: list[np.ndarray]
    v: list[np.ndarray]

    def __post_init__(self) -> None:
        fl = flint_module()
        self.phat_b = [[fl.arb(float(a)) for a in p] for p in self.phat]
        self.v_b = [[fl.arb(float(a)) for a in v] for v in self.v]
        self.kappa = [sum((a * b for a, b in zip(p, v, strict=True)), fl.arb(0))
                      for p, v in zip(self.phat_b, self.v_b, strict=True)]

    @property
    def d(self) -> int:
        """Dimension of zeta."""
        return 2 * self.n + 2 * self.m

    def split(self, w: list) -> tuple[list, list[list]]:
        """(zeta, Thetat per subsystem) enclosures from an enclosure of w."""
        n, z0 = self.n, 2 * self.n
        zeta = list(w[:2 * n])
        ghat, mu, tht = [], [], []
        for i, (off, M) in enumerate(self.layout):
            th = w[z0 + off + 1:z0 + off + 1 + M]
            mui = self._mu(i, th)
            ghat.append(w[z0 + off])
            mu.append(mui)
            tht.append([t - vj * mui for t, vj in zip(th, self.v_b[i], strict=True)])
        return zeta + ghat + mu, tht

    def _mu(self, i: int, theta: list):
        fl = flint_module()
        return sum((a * t for a, t in zip(self.phat_b[i], theta, strict=True)),
                   fl.arb(0)) / self.kappa[i]

    def _mu_tan(self, i: int, dtheta: list):
        fl = flint_module()
        nd = next((len(t) for t in dtheta if t is not None), 0)
        if nd == 0:
            return None
        acc = [fl.arb(0)] * nd
        for a, t in zip(self.phat_b[i], dtheta, strict=True):
            if t is not None:
                acc = [x + a * y for x, y in zip(acc, t, strict=True)]
        return [x / self.kappa[i] for x in acc]


def phi_eval(prog: ArbProgram, co: Coordinates, zeta: list, tht: list[list], k,
             zeta_seeds: list | None = None, theta_seeds: list[list] | None = None) -> dict:
    """Phi(zeta; Thetat) and its forward tangents.

    Returns a dict with ``zeta`` (next zeta), ``dzeta`` (tangents or None),
    ``ddelta`` (per subsystem: tangents of Theta+ - Theta), ``rec`` (the step record).
    """
    n, z0 = co.n, 2 * co.n
    fwd = zeta_seeds is not None or theta_seeds is not None
    nw = prog.offsets[1]
    w = [None] * nw
    dw = [None] * nw if fwd else None
    for j in range(2 * n):
        w[j] = zeta[j]
        if fwd and zeta_seeds is not None:
            dw[j] = zeta_seeds[j]
    theta_in_tan = []
    for i, (off, M) in enumerate(co.layout):
        gi, mi = 2 * n + i, 2 * n + co.m + i
        w[z0 + off] = zeta[gi]
        dmu = zeta_seeds[mi] if zeta_seeds is not None else None
        dg = zeta_seeds[gi] if zeta_seeds is not None else None
        if fwd:
            dw[z0 + off] = dg
        tans = []
        for j in range(M):
            w[z0 + off + 1 + j] = tht[i][j] + co.v_b[i][j] * zeta[mi]
            t = None
            if dmu is not None:
                t = [co.v_b[i][j] * a for a in dmu]
            if theta_seeds is not None and theta_seeds[i][j] is not None:
                s = theta_seeds[i][j]
                t = list(s) if t is None else [a + b for a, b in zip(t, s, strict=True)]
            tans.append(t)
            if fwd:
                dw[z0 + off + 1 + j] = t
        theta_in_tan.append(tans)
    vals, dvals = prog.run([*w, k], [*dw, None] if fwd else None)
    out = {"rec": vals[nw:], "zeta": None, "dzeta": None, "ddelta": None}
    znext = list(vals[:2 * n])
    dz = list(dvals[:2 * n]) if fwd else None
    gh, mu, gdh, dmu_l, ddelta = [], [], [], [], []
    for i, (off, M) in enumerate(co.layout):
        th = vals[z0 + off + 1:z0 + off + 1 + M]
        gh.append(vals[z0 + off])
        mu.append(co._mu(i, th))
        if fwd:
            dth = dvals[z0 + off + 1:z0 + off + 1 + M]
            gdh.append(dvals[z0 + off])
            dmu_l.append(co._mu_tan(i, dth))
            ddelta.append([_sub_tan(a, b) for a, b in zip(dth, theta_in_tan[i], strict=True)])
    out["zeta"] = znext + gh + mu
    if fwd:
        out["dzeta"] = dz + gdh + dmu_l
        out["ddelta"] = ddelta
    return out


def _sub_tan(a, b):
    if b is None:
        return a
    if a is None:
        return [-x for x in b]
    return [x - y for x, y in zip(a, b, strict=True)]


def _tan_matrix(tans: list, nd: int):
    """arb_mat (rows: entries, columns: directions) from tangent lists (None = 0)."""
    fl = flint_module()
    rows = [[fl.arb(0)] * nd if t is None else list(t) for t in tans]
    return fl.arb_mat(rows)


@dataclass
class LocalOutcome:
    """Outcome of :func:`local_certificate`: ``ok`` with the numbers, or the reason."""

    ok: bool
    reason: str = ""
    hint: str = ""
    numbers: dict = field(default_factory=dict)


def _ball(mid, rad):
    fl = flint_module()
    return fl.arb(mid) + fl.arb(0, rad) if rad != 0 else fl.arb(mid)


def _inflate(tht: list[list], infl: list[list]) -> list[list]:
    return [[t + _ball(0, r) for t, r in zip(ti, ri, strict=True)]
            for ti, ri in zip(tht, infl, strict=True)]


def _row_bounds(Mx, norm: BlockNorm) -> list:
    """Per row j: sum_B ||row_j,B||_2 (upper): |(Mx y)_j| <= that * |y| for |y|_W-coords."""
    fl = flint_module()
    out = []
    for j in range(Mx.nrows()):
        s = fl.arb(0)
        for b in norm.blocks:
            s += norm2_up([Mx[j, c] for c in b])
        out.append(s.upper())
    return out


def _pass_jacobian(prog, co, norm, boxZ, T, k) -> dict:
    """Pass 1 and 2: q = ||W^-1 J_zeta W||, drift rows b_i and gamma (fixed-point drift)."""
    fl = flint_module()
    d = co.d
    seeds = [[fl.arb(float(norm.W[j, c])) for c in range(d)] for j in range(d)]
    r1 = phi_eval(prog, co, boxZ, T, k, zeta_seeds=seeds)
    JW = _tan_matrix(r1["dzeta"], d)
    q = norm.mat_norm(norm.Winv * JW)
    pjd, b = [], []
    for i in range(co.m):
        JdW = _tan_matrix(r1["ddelta"][i], d)
        prow = fl.arb_mat([co.phat_b[i]])
        corr = fl.arb_mat([[x] for x in co.v_b[i]]) * (prow * JdW)
        P = JdW - corr * (1 / co.kappa[i])
        pjd.append(P)
        b.append(_row_bounds(P, norm))
    tseeds = [[[pjd[i][j, c] for c in range(d)] for j in range(pjd[i].nrows())]
              for i in range(co.m)]
    r2 = phi_eval(prog, co, boxZ, T, k, theta_seeds=tseeds)
    gamma = norm.mat_norm(norm.Winv * _tan_matrix(r2["dzeta"], d))
    return {"q": q, "b": b, "gamma": gamma, "rec": r1["rec"]}


def local_certificate(prog: ArbProgram, co: Coordinates, norm: BlockNorm, wN: list, k,
                      basis_ok) -> LocalOutcome:
    """Check the local theorem at step N from the enclosure ``wN`` of w_N.

    Parameters
    ----------
    prog : ArbProgram
        The closed-loop step.
    co, norm : Coordinates, BlockNorm
    wN : list of arb
        Enclosure of w_N (every trajectory from X0 or from one box of it).
    k : arb
        Ball of the step indices k >= N.
    basis_ok : callable
        ``basis_ok(boxZ) -> str | None``: None when p_i(x)' G_i^-1 phat_i > 0 on
        the box (so that S = 0 at a fixed point), else the reason.
    """
    fl = flint_module()
    zN, thN = co.split(wN)
    zh = [a.mid() for a in zN]      # centre of Z: exact numbers (need not be a fixed point)
    d0 = norm.dist([a - b for a, b in zip(zN, zh, strict=True)])
    R = (2 * d0 + fl.arb(1e-40)).upper()
    infl = [[0.0] * len(t) for t in thN]
    last = ""
    for _ in range(8):
        rad = norm.box_radius(R)
        boxZ = [z + _ball(0, float(r.upper()) * (1 + 1e-15) if r > 0 else 0.0)
                for z, r in zip(zh, rad, strict=True)]
        T = _inflate(thN, infl)
        try:
            jp = _pass_jacobian(prog, co, norm, boxZ, T, k)
            r3 = phi_eval(prog, co, zh, T, k)
        except NonSmoothError as exc:
            return LocalOutcome(False, f"the closed loop is not Lipschitz-differentiable on "
                                f"the local set Z around the target: {exc}",
                                "a later step N (a smaller Z) or a differentiable law "
                                "(sat switching, S strictly inside the boundary layer)")
        except (EnclosureLost, ZeroDivisionError) as exc:
            return LocalOutcome(False, f"enclosure on Z lost: {exc}", "a later step N")
        q = jp["q"]
        if os.environ.get("FSMC_CERT_DEBUG"):
            print(f"  local: R = {float(R.mid()):.3g} d0 = {float(d0.mid()):.3g} "
                  f"q = {float(q.mid()):.4g} gamma = {float(jp['gamma'].mid()):.3g}")
        if not q < 1:
            return LocalOutcome(False, f"the interval Jacobian of Phi on Z has |.|_W norm "
                                f"<= {float(q.upper()):.6g}, not < 1 (float estimate at the "
                                f"target {norm.q_float:.6g})",
                                "a later step N (smaller Z)" if norm.q_float < 1 else
                                "the linearization at the target is not a contraction in "
                                "this norm: no local certificate")
        qp = q + jp["gamma"] / (1 - q)
        if not qp < 1:
            return LocalOutcome(False, f"q + gamma / (1 - q) = {float(qp.upper()):.6g} "
                                f"is not < 1 (fixed-point drift)", "a later step N")
        rho = norm.dist([a - b for a, b in zip(r3["zeta"], zh, strict=True)])
        rstar = rho / (1 - q)
        DN = d0 + rstar
        needR = DN + rstar
        need_infl = [[(bj * DN / (1 - qp)).upper() for bj in bi] for bi in jp["b"]]
        ok_T = all(nr <= fl.arb(fr) for ni, fi in zip(need_infl, infl, strict=True)
                   for nr, fr in zip(ni, fi, strict=True))
        if needR <= R and ok_T:
            why = basis_ok(boxZ)
            if why is not None:
                return LocalOutcome(False, why, "")
            return LocalOutcome(True, numbers=_numbers(co, norm, q, qp, jp, rho, rstar, d0, DN,
                                                       R, boxZ, T))
        last = (f"Z radius needed {float(needR.upper()):.3g} > {float(R.upper()):.3g} or "
                f"the Thetat box too small")
        R = (needR * fl.arb(1.25)).upper()
        infl = [[float(x.upper()) * 1.25 + 1e-300 for x in ni] for ni in need_infl]
    return LocalOutcome(False, f"the local sets did not close after 8 enlargements ({last})",
                        "a later step N")


def _numbers(co, norm, q, qp, jp, rho, rstar, d0, DN, R, boxZ, T) -> dict:
    """Bounds valid for every k >= N (docs/certificate.md, theorem 1 (iii)-(v))."""
    n, m = co.n, co.m
    rec = jp["rec"]
    u = [abs(rec[4 * m + i]).upper() for i in range(m)]
    gh = [abs(boxZ[2 * n + i]).upper() for i in range(m)]
    th = []
    for i in range(m):
        mu = boxZ[2 * n + m + i]
        th.append(norm2_up([t + v * mu for t, v in zip(T[i], co.v_b[i], strict=True)]))
    return {"q": q, "q_prime": qp, "gamma": jp["gamma"], "rho": rho, "rstar": rstar,
            "d0": d0, "D_N": DN, "R": R, "u_abs": u, "ghat_abs": gh, "theta_norm": th}
