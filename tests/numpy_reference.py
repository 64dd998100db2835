"""Plain-numpy implementation of the method, written from equations.md alone.

This module is the independent oracle of the test suite: it re-implements the
equations of ``/work/shared/design/equations.md`` without importing any code of
``fsmc_sym`` (it only reads the *numbers* of a validated Design: gains, plant
name and options, initial states). Everything is deliberately naive:

* memberships of section 4 (Gaussian, triangular Fig. 1), evaluated directly;
* the fuzzy basis (10) by the direct formula, a loop over the full rule grid
  ``itertools.product(range(3), repeat=n)`` (input 1 slowest), product over
  inputs divided by the sum over all rules -- and, separately, a plain
  ``np.kron`` of the normalised memberships (Gaussian products are formed in
  the log domain, so p(x) is finite wherever (10) is: far outside [-phi, phi]
  every grade of an input underflows, but their quotient does not);
* the reference model (2), the error and sliding variable (3)-(7);
* the control law (15) with ``sign`` or ``sat(S / phi_b)`` switching;
* the adaptive law (17), repeated ``substeps`` times in a plain loop with
  p and S held (section 7);
* the plants of section 9: the numerical example (21) (cube-root and cube
  readings), the two-link arm (22) with the paper's discretization (23), the
  consistent Euler one and RK4, and the ``chain`` test plant of
  ``fsmc_sym.blocks.plant.chain``'s docstring;
* the closed loop, step by step, with the divergence rule "stop at the first
  step whose state or record is non-finite or exceeds the threshold".
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "memberships",
    "basis_direct",
    "basis_kron",
    "reference_signal",
    "paper_numerical_next",
    "arm_accel",
    "arm_next",
    "chain_next",
    "plant_next_outputs",
    "plant_step",
    "adaptive_update",
    "controller_step",
    "NumpyRollout",
    "rollout",
]


# ---------------------------------------------------------------------------
# Section 4: memberships and fuzzy basis (10)
# ---------------------------------------------------------------------------

def memberships(xj: float, phi: float, sigma: float, kind: str = "gaussian") -> np.ndarray:
    """Grades ``[mu_N, mu_Z, mu_P]`` of one scalar input (equations.md section 4)."""
    xj = float(xj)
    if kind == "gaussian":
        return np.exp(_log_memberships(xj, phi, sigma))
    if kind == "triangular":
        if math.isnan(xj):
            return np.full(3, np.nan)
        # N: 1 for x <= -phi, linear down to 0 at x = 0, then 0.
        if xj <= -phi:
            n = 1.0
        elif xj < 0.0:
            n = -xj / phi
        else:
            n = 0.0
        # Z: triangle with feet -phi, +phi and peak 1 at 0.
        z = max(0.0, 1.0 - abs(xj) / phi)
        # P mirrors N.
        if xj >= phi:
            p = 1.0
        elif xj > 0.0:
            p = xj / phi
        else:
            p = 0.0
        return np.array([n, z, p])
    raise ValueError(f"unknown membership kind {kind!r}")


def _log_memberships(xj: float, phi: float, sigma: float) -> np.ndarray:
    """Logarithms of the three Gaussian grades, ``-0.5 ((x - c) / sigma)^2``."""
    d = (np.float64(xj) - np.array([-phi, 0.0, phi])) / sigma
    with np.errstate(over="ignore"):
        return -0.5 * d * d


def basis_direct(x, phi, sigma, kind: str = "gaussian") -> np.ndarray:
    """Fuzzy basis (10) by the direct formula over the full rule grid.

    ``p_l = prod_j mu_{l_j}(x_j) / sum_{l'} prod_j mu_{l'_j}(x_j)``, rules in the
    order of ``itertools.product(range(3), repeat=n)`` (input 1 slowest).

    For Gaussian sets the products are formed as sums of log-grades, each
    input's log-grades shifted by their largest; numerator and denominator are
    thus both scaled by the same positive constant: the same quotient (10), but
    finite wherever (10) is, also far outside [-phi, phi] where every grade of
    an input underflows to 0 in floating point.
    """
    x = np.asarray(x, dtype=float)
    n = x.size
    rules = list(itertools.product(range(3), repeat=n))
    if kind == "gaussian":
        # Scale numerator and denominator of (10) by prod_j exp(-max_c log mu_{j,c}):
        # each input's log-grades are shifted by their largest before summing over a rule.
        with np.errstate(invalid="ignore"):
            logs = [lg - np.max(lg) for lg in
                    (_log_memberships(x[j], phi[j], sigma[j]) for j in range(n))]
            lp = np.array([sum(logs[j][s] for j, s in enumerate(rule)) for rule in rules])
            num = np.exp(lp)
    else:
        mus = [memberships(x[j], phi[j], sigma[j], kind) for j in range(n)]
        num = []
        for rule in rules:
            prod = 1.0
            for j, s in enumerate(rule):
                prod *= mus[j][s]
            num.append(prod)
        num = np.array(num)
    return num / np.sum(num)


def basis_kron(x, phi, sigma, kind: str = "gaussian") -> np.ndarray:
    """Fuzzy basis (10) as ``kron_j(mu_j / sum(mu_j))`` (numpy's kron, input 1 first)."""
    x = np.asarray(x, dtype=float)
    p = np.ones(1)
    for j in range(x.size):
        if kind == "gaussian":
            lg = _log_memberships(x[j], phi[j], sigma[j])
            with np.errstate(invalid="ignore"):
                mu = np.exp(lg - np.max(lg))
        else:
            mu = memberships(x[j], phi[j], sigma[j], kind)
        p = np.kron(p, mu / np.sum(mu))
    return p


# ---------------------------------------------------------------------------
# Section 2: reference signals and reference model
# ---------------------------------------------------------------------------

def reference_signal(ref, k: float, Ts: float) -> float:
    """r_i(k) of a ReferenceSignal-like object (kind, value, amplitude, ...), t = k Ts."""
    t = k * Ts
    if ref.kind == "constant":
        return float(ref.value)
    if ref.kind == "step":
        return ref.offset + (ref.amplitude if t >= ref.start else 0.0)
    if ref.kind == "sine":
        return ref.amplitude * math.sin(ref.omega * t + ref.phase) + ref.offset
    if ref.kind == "cosine":
        return ref.amplitude * math.cos(ref.omega * t + ref.phase) + ref.offset
    raise ValueError(f"numpy reference has no reference kind {ref.kind!r}")


def _blocks(v: np.ndarray, r) -> list[np.ndarray]:
    out, o = [], 0
    for ri in r:
        out.append(v[o:o + ri])
        o += ri
    return out


def _shift(v: np.ndarray, r, new) -> np.ndarray:
    """Drop the oldest entry of each block and append ``new[i]`` (section 1 layout)."""
    parts = []
    for i, b in enumerate(_blocks(np.asarray(v, dtype=float), r)):
        parts.append(np.append(b[1:], new[i]))
    return np.concatenate(parts)


def reference_next_output(ybar_block, a, r_k: float) -> float:
    """(2): ybar_{k+r} = - sum_j a_j ybar_{k+j} + r(k)."""
    return -sum(aj * yb for aj, yb in zip(a, ybar_block, strict=True)) + r_k


# ---------------------------------------------------------------------------
# Section 9: plants
# ---------------------------------------------------------------------------

def paper_numerical_next(x, u, root: str = "cbrt") -> np.ndarray:
    """(21): the two new outputs [y_{1,k+2}, y_{2,k+2}] of the numerical example."""
    y1k, y1k1, y2k, y2k1 = (float(v) for v in x)
    u1, u2 = (float(v) for v in u)
    rterm = float(np.cbrt(y2k1)) if root == "cbrt" else y2k1 ** 3
    y1 = y1k1 ** 2 + (1.1 + 0.3 * math.cos(2 * y2k)) * u1
    y2 = y2k + y1k1 + rterm + 1.3 * u2 + 0.3 * math.cos(4 * math.pi * y1k)
    return np.array([y1, y2])


def arm_accel(q, v, T, p=(2.91, 0.12, 0.18)) -> np.ndarray:
    """q'' of (22): M(q)^-1 (T - C(q, q')), solved with numpy.linalg.solve."""
    p1, p2, p3 = p
    q = np.asarray(q, dtype=float)
    v = np.asarray(v, dtype=float)
    c2, s2 = math.cos(q[1]), math.sin(q[1])
    M = np.array([[p1 + 2 * p3 * c2, p2 + p3 * c2], [p2 + p3 * c2, p2]])
    C = np.array([-2 * p3 * v[0] * v[1] * s2 - p3 * v[1] ** 2 * s2, p3 * v[0] ** 2 * s2])
    return np.linalg.solve(M, np.asarray(T, dtype=float) - C)


def arm_next(x, T, Ts: float, discretization: str = "paper", p=(2.91, 0.12, 0.18),
             rk4_substeps: int = 1) -> np.ndarray:
    """New joint angles q_{k+2} of the arm, state x = [q1_k, q1_{k+1}, q2_k, q2_{k+1}]."""
    qk = np.array([x[0], x[2]], dtype=float)
    qk1 = np.array([x[1], x[3]], dtype=float)
    if discretization == "paper":
        # (23): C(q_k, q_{k+1}) = p3 sin(q2k) [-2 dq1 dq2 - dq2^2, dq1^2] / Ts^2.
        p1, p2, p3 = p
        dq = qk1 - qk
        s2, c2 = math.sin(qk[1]), math.cos(qk[1])
        C = p3 * s2 * np.array([-2 * dq[0] * dq[1] - dq[1] ** 2, dq[0] ** 2]) / Ts ** 2
        M = np.array([[p1 + 2 * p3 * c2, p2 + p3 * c2], [p2 + p3 * c2, p2]])
        return qk1 + Ts * np.linalg.solve(M, np.asarray(T, dtype=float) - C)
    if discretization == "euler":
        return 2 * qk1 - qk + Ts ** 2 * arm_accel(qk, (qk1 - qk) / Ts, T, p)
    if discretization == "rk4":
        h = Ts / rk4_substeps
        y = np.concatenate([qk1, (qk1 - qk) / Ts])

        def rhs(s):
            return np.concatenate([s[2:], arm_accel(s[:2], s[2:], T, p)])

        for _ in range(rk4_substeps):
            k1 = rhs(y)
            k2 = rhs(y + h / 2 * k1)
            k3 = rhs(y + h / 2 * k2)
            k4 = rhs(y + h * k3)
            y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return y[:2]
    raise ValueError(f"unknown discretization {discretization!r}")


def chain_next(x, u, subsystems: int = 2, order: int = 2, coupling: float = 0.2) -> np.ndarray:
    """New outputs of the ``chain`` plant (formula of ``fsmc_sym.blocks.plant.chain``'s docstring).

    ``y_{i,k+r} = 0.5 tanh(y_{i,k+r-1}) + coupling sin(y_{i-1,k})
    + (1 + 0.25 / (1 + y_{i,k}^2)) u_i + 0.05 cos(y_{i,k})``, y_0 = y_m.
    """
    x = np.asarray(x, dtype=float)
    out = []
    for i in range(subsystems):
        o = i * order
        prev = ((i - 1) % subsystems) * order
        out.append(0.5 * math.tanh(x[o + order - 1]) + coupling * math.sin(x[prev])
                   + (1 + 0.25 / (1 + x[o] ** 2)) * u[i] + 0.05 * math.cos(x[o]))
    return np.array(out)


def plant_next_outputs(name: str, options: dict, Ts: float, x, u) -> np.ndarray:
    """y_{i,k+r_i} for a built-in plant given by name and options (defaults of section 9)."""
    if name == "paper_numerical":
        return paper_numerical_next(x, u, options.get("root", "cbrt"))
    if name == "two_link_arm":
        p = (options.get("p1", 2.91), options.get("p2", 0.12), options.get("p3", 0.18))
        return arm_next(x, u, Ts, options.get("discretization", "paper"), p,
                        options.get("rk4_substeps", 1))
    if name == "chain":
        return chain_next(x, u, options.get("subsystems", 2), options.get("order", 2),
                          options.get("coupling", 0.2))
    raise ValueError(f"numpy reference has no plant {name!r}")


def plant_step(name: str, options: dict, Ts: float, r, x, u) -> np.ndarray:
    """x_{k+1}: the new outputs appended to their shifted blocks."""
    return _shift(x, r, plant_next_outputs(name, options, Ts, x, u))


# ---------------------------------------------------------------------------
# Sections 6-7: control law (15) and adaptive law (17)
# ---------------------------------------------------------------------------

def adaptive_update(theta, ghat: float, p, S: float, *, alpha: float, beta: float,
                    bbar: float, Ginv: np.ndarray, substeps: int = 1):
    """(17) repeated ``substeps`` times with p and S held, in a plain loop.

    Each repetition uses the Theta of before the repetition in the ghat line.
    """
    theta = np.array(theta, dtype=float)
    p = np.asarray(p, dtype=float)
    g = float(ghat)
    for _ in range(substeps):
        theta_old = theta.copy()
        theta = theta_old + beta * (Ginv @ p) * S * bbar
        g = g - (1 - beta) * (g - theta_old @ p) + (alpha + beta * (p @ Ginv @ p)) * S * bbar
    return theta, g


def _switch(S: float, switching: str, boundary_layer: float) -> float:
    if switching == "sign":
        return float(np.sign(S))
    v = S / boundary_layer
    return float(min(1.0, max(-1.0, v))) if not math.isnan(v) else math.nan


def controller_step(design, x, xr, z, k: float) -> dict:
    """Control law (15) + adaptive law (17) of every subsystem at step k.

    Parameters are read from ``design`` (numbers only); returns a dict with
    ``u``, ``S``, ``z_next``, ``ghat``, ``theta_norm``, ``e`` (first error of each
    block), ``ybar_next`` (m new reference outputs) and ``p`` (list of bases).
    """
    r = design.plant.r
    x = np.asarray(x, dtype=float)
    xr = np.asarray(xr, dtype=float)
    z = np.asarray(z, dtype=float)
    e_blocks = _blocks(x - xr, r)
    xr_blocks = _blocks(xr, r)
    out = {k_: [] for k_ in ("u", "S", "z_next", "ghat", "theta_norm", "e", "ybar_next", "p")}
    off = 0
    for i, s in enumerate(design.subsystems):
        fz = s.fuzzy
        M = 3 ** design.n
        ghat = z[off]
        theta = z[off + 1:off + 1 + M]
        off += 1 + M
        p = basis_direct(x, fz.phi, fz.sigma, fz.membership)
        S = float(np.dot(s.C, e_blocks[i]))
        r_k = reference_signal(s.reference, k, design.Ts)
        yb_next = reference_next_output(xr_blocks[i], s.a, r_k)
        sw = _switch(S, s.switching, s.boundary_layer)
        u = yb_next / s.bbar - ghat - (s.eps_h + (s.k1 + s.k2 * s.bbar) * abs(S)) * sw
        Ginv = np.linalg.inv(np.asarray(s.G_matrix, dtype=float))
        th_n, g_n = adaptive_update(theta, ghat, p, S, alpha=s.alpha, beta=s.beta,
                                    bbar=s.bbar, Ginv=Ginv, substeps=fz.substeps)
        out["u"].append(u)
        out["S"].append(S)
        out["z_next"].append(np.concatenate([[g_n], th_n]))
        out["ghat"].append(ghat)
        out["theta_norm"].append(float(np.sqrt(np.sum(theta ** 2))))
        out["e"].append(e_blocks[i][0])
        out["ybar_next"].append(yb_next)
        out["p"].append(p)
    res = {key: np.array(out[key], dtype=float)
           for key in ("u", "S", "ghat", "theta_norm", "e", "ybar_next")}
    res["z_next"] = np.concatenate(out["z_next"])
    res["p"] = out["p"]
    return res


# ---------------------------------------------------------------------------
# The closed loop
# ---------------------------------------------------------------------------

@dataclass
class NumpyRollout:
    """Trajectory of the numpy closed loop (rows are kept steps)."""

    y: np.ndarray
    ybar: np.ndarray
    e: np.ndarray
    S: np.ndarray
    u: np.ndarray
    ghat: np.ndarray
    theta_norm: np.ndarray
    states: np.ndarray          # w_0 .. w_{kept} (kept + 1 rows)
    diverged_at: int | None


def _bad(v: np.ndarray, threshold: float) -> bool:
    return not bool(np.all(np.isfinite(v) & (np.abs(v) <= threshold)))


def rollout(design, steps: int | None = None) -> NumpyRollout:
    """Closed loop [plant (1); reference (2); controller (15), (17)] step by step.

    Stops at the first step k whose state w_k or record rec_k is non-finite or
    exceeds ``design.simulation.divergence_threshold``; records 0..k-1 are kept.
    """
    N = design.steps if steps is None else int(steps)
    r = design.plant.r
    thr = design.simulation.divergence_threshold
    spec = design.plant_spec
    opts = dict(spec.options)
    x = np.array(design.simulation.x0, dtype=float)
    xr = np.array(design.simulation.xr0, dtype=float)
    z = np.concatenate([np.concatenate([[s.fuzzy.ghat0], s.fuzzy.theta0])
                        for s in design.subsystems])
    offsets = np.cumsum([0, *r[:-1]])
    recs, states = [], [np.concatenate([x, xr, z])]
    diverged_at = None
    with np.errstate(all="ignore"):
        for k in range(N):
            w = np.concatenate([x, xr, z])
            if k > 0 and _bad(w, thr):
                diverged_at = k
                break
            c = controller_step(design, x, xr, z, float(k))
            rec = {"y": x[offsets], "ybar": xr[offsets], "e": c["e"], "S": c["S"],
                   "u": c["u"], "ghat": c["ghat"], "theta_norm": c["theta_norm"]}
            if _bad(np.concatenate(list(rec.values())), thr):
                diverged_at = k
                break
            recs.append(rec)
            x = plant_step(spec.name, opts, design.Ts, r, x, c["u"])
            xr = _shift(xr, r, c["ybar_next"])
            z = c["z_next"]
            states.append(np.concatenate([x, xr, z]))
        else:
            if _bad(states[-1], thr):
                diverged_at = N
    m = design.m
    fields = {f: (np.array([rc[f] for rc in recs]) if recs else np.zeros((0, m)))
              for f in ("y", "ybar", "e", "S", "u", "ghat", "theta_norm")}
    return NumpyRollout(states=np.array(states[:len(recs) + 1]), diverged_at=diverged_at,
                        **fields)
