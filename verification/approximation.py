"""Lemma 1 and the switching gain: the approximation error of (11) on Omega.

The paper (Sec. 4.1) approximates, per subsystem i, the function (11)::

    g_{i,k}(x) = (S_{i,k} bbar_i)^{-1} ( S_{i,a}(k) + 0.5 lambda_{i,r_i} e_{i,k+r_i}^2 )
                 + bbar_i^{-1} ( f_i(x_k, u_{i,k}) + d_i(x_k) ) - u_{i,k}

    S_{i,a}(k) = 0.5 sum_{j=0}^{r_i-1} lambda_{i,j} ( e_{i,k+j}^2 - e_{i,k+j-1}^2 )
                 - 0.5 lambda_{i,r_i} e_{i,k+r_i-1}^2 - S_{i,k-1} e_{i,k+r_i-1}

by the fuzzy basis (10), ``g* = Theta*' p(x)``, with (Lemma 1) a minimum
approximation error eps, and requires (16) ``eps_{i,h} > |eps|``.

Reading of the extracted text (around eqs. (11)-(14) of the seed text): the
``-1`` superscripts apply to ``S_{i,k} bbar_i(x_k)`` (first term) and to
``bbar_i(x_k)`` (second term); the sum in S_{i,a} runs over j = 0..r_i-1 and
multiplies the difference of consecutive squared errors; the lambdas are the
Lemma 2 lambdas (equations.md section 5). Here e_{i,k+j} is the j-th entry of
the error block of subsystem i at step k (``x_k - xr_k``, equations.md
layout), e_{i,k+r_i} the last entry of the block at step k+1, e_{i,k-1} the
first entry at step k-1, S_{i,k} = C_i e_{i,k}.

The estimate on Omega
---------------------
g_{i,k} depends on x_k, u_k, e_{i,k-1} and the reference (ybar block at k,
ybar_{i,k+r_i}). :func:`omega_g_samples` draws x_k uniformly from the box
Omega, u_k from the input box U (:func:`verification.assumptions.omega_box`),
y_{i,k-1} from Omega's range of y_{i,k} and the reference quantities from a
random step of the simulated reference trajectory; ``max(samples, 4 M)``
samples, so the fit is overdetermined for M = 3^n rules. g is affine in the
Lemma 2 lambdas, ``g = A lambda + b``; Lemma 2 chooses lambda by minimizing
``max |g|`` over these samples (see :mod:`verification.lmi`). The estimate
of |eps| is the minimax (Chebyshev) error ``min_Theta max_k |p(x_k)' Theta -
g_k|`` on the samples, a linear program solved with cvxpy.

Unboundedness: g has S_{i,k} in a denominator. The samples are projected onto
S_{i,k} = 0 (moving y_{i,k+r_i-1}); where the projection lies in Omega and
the numerator ``S_{i,a}(k) + 0.5 lambda_r e_{i,k+r_i}^2`` does not vanish, g
is unbounded on Omega (it behaves like numerator / S as S -> 0), so no finite
eps exists and eps_h > |eps| fails: the verdict is FAIL with that point as the
reason. This is what happens for every box Omega that contains the sliding
surface the controller is meant to reach.

The trajectory estimate
-----------------------
Samples of g_{i,k} are also computed along the simulated trajectory at the steps k
where every ingredient exists (k >= 1; x and xr at steps k-1, k, k+1 kept,
finite and within ``simulation.divergence_threshold``) and
``|S_{i,k}| > 1e-12`` (g has S_{i,k} in a denominator). With the rows
``p(x_k)'`` stacked in P, the best sup-norm approximation on the samples is
the Chebyshev problem ``min_Theta max_k |p(x_k)' Theta - g_k|`` -- Lemma 1's
``Theta* = argmin sup |g - Theta' p|`` restricted to the samples -- solved as a
linear program (SciPy HiGHS). That value is the estimate of |eps| used for the
verdict; the least-squares Theta and its residuals are reported alongside
(the LS max residual is an upper bound of the Chebyshev value). When the LP
is unavailable the LS max residual is used and the evidence says so.

It is an *estimate*: the sample set is a subset of Omega (so the true sup is
at least the sample value: FAIL is informative, PASS is weak), and g_{i,k}
depends on more than x_k (on e_{i,k-1..k+r_i}, S_{i,k-1} and u_{i,k}), so it
is not a function of x alone -- the paper treats it as one.

If there are no more samples than rules M = 3^n (always so for the diverging
paper runs: 4 to 6 usable steps against M = 81 rules) the fit can in general
interpolate them, the residual is (numerically) trivially 0, and the verdict
is UNDECIDED. This estimate is kept in the evidence (``trajectory``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np

from fsmc_sym.blocks.fuzzy import fuzzy_basis

from .result import CheckResult, Verdict

__all__ = ["check_lemma1", "g_samples", "omega_g_samples", "g_affine_for_lemma2"]

#: Steps with |S_{i,k}| at or below this are not sampled (g has S in a denominator).
S_THRESHOLD = 1e-12
#: At most this many g samples are stored in the evidence.
MAX_STORED = 200

READING = ("g_{i,k} = (S_{i,k} bbar_i)^-1 (S_{i,a}(k) + 0.5 lambda_{i,r} e_{i,k+r}^2) "
           "+ bbar_i^-1 (f_i(x_k, u_{i,k}) + d_i(x_k)) - u_{i,k};  "
           "S_{i,a}(k) = 0.5 sum_{j=0}^{r-1} lambda_{i,j} (e_{i,k+j}^2 - e_{i,k+j-1}^2) "
           "- 0.5 lambda_{i,r} e_{i,k+r-1}^2 - S_{i,k-1} e_{i,k+r-1}")


def _lambda_for(i: int, r: int, lam: Sequence | None) -> tuple[np.ndarray, str]:
    """The lambda vector of subsystem i (0-based) and where it came from."""
    entry = None
    if lam is not None:
        if isinstance(lam, (str, bytes)) or not isinstance(lam, Sequence):
            raise ValueError(f"check_lemma1: lam must be a list with one entry per subsystem "
                             f"(or None), got {type(lam).__name__}")
        if len(lam) <= i:
            raise ValueError(f"check_lemma1: lam must have one entry per subsystem, got "
                             f"{len(lam)} entries for subsystem {i + 1}")
        entry = lam[i]
        if entry is not None and hasattr(entry, "lam"):  # a Lemma2Solution
            entry = entry.lam
    if entry is None:
        return np.ones(r + 1), ("fallback: lambda = ones (no Lemma 2 lambda given); "
                                "not necessarily a Lemma 2 certificate")
    arr = np.asarray(entry, dtype=float).ravel()
    if arr.shape[0] != r + 1 or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ValueError(f"check_lemma1: lam[{i}] must be r_{i + 1} + 1 = {r + 1} finite "
                         f"positive numbers [lambda_0, ..., lambda_r], got {arr.tolist()}")
    return arr, "lemma2"


def g_samples(design, sim_result, i: int, lam_i: np.ndarray) -> dict[str, Any]:
    """Samples of g_{i,k} (11) along a trajectory, for subsystem ``i`` (0-based).

    Parameters
    ----------
    design : fsmc_sym.Design
    sim_result : fsmc_sym.SimulationResult
    i : int
        0-based subsystem index.
    lam_i : numpy.ndarray
        ``[lambda_0, ..., lambda_r]``.

    Returns
    -------
    dict
        ``k`` (steps used), ``g`` (values), ``x`` (rows x_k), the exclusion
        counts and ``fd_consistency`` (max |f_i + d_i - y_{i,k+r_i}|).
    """
    plant = design.plant
    s = design.subsystems[i]
    n, r, o = plant.n, s.r, plant.offsets[i]
    W = np.asarray(sim_result.states, dtype=float)
    U = np.asarray(sim_result.u, dtype=float)
    N = U.shape[0]
    X, XR = W[:, :n], W[:, n:2 * n]
    E = X[:, o:o + r] - XR[:, o:o + r]           # error block at each kept state
    thr = design.simulation.divergence_threshold
    XX = W[:, :2 * n]
    ok_state = np.all(np.isfinite(XX) & (np.abs(XX) <= thr), axis=1)
    C = np.asarray(s.C, dtype=float)
    lam_i = np.asarray(lam_i, dtype=float)
    ks, gs, xs, fds = [], [], [], []
    excluded = {"first_step": 1 if N else 0, "no_next_state": 0, "small_S": 0,
                "non_finite_or_exploding": 0}
    with np.errstate(all="ignore"):
        for k in range(1, N):
            if k + 1 >= W.shape[0]:
                excluded["no_next_state"] += 1
                continue
            if not (ok_state[k - 1] and ok_state[k] and ok_state[k + 1]):
                excluded["non_finite_or_exploding"] += 1
                continue
            Ek, Ekm1, Ekp1 = E[k], E[k - 1], E[k + 1]
            # e_{k-1}, e_k, ..., e_{k+r}
            e = np.concatenate([[Ekm1[0]], Ek, [Ekp1[r - 1]]])
            if not (np.all(np.isfinite(e)) and np.all(np.isfinite(U[k]))
                    and np.all(np.isfinite(X[k]))):
                excluded["non_finite_or_exploding"] += 1
                continue
            Sk, Skm1 = float(C @ Ek), float(C @ Ekm1)
            if abs(Sk) <= S_THRESHOLD:
                excluded["small_S"] += 1
                continue
            # e[j + 1] = e_{k+j}, e[j] = e_{k+j-1}
            Sa = (0.5 * sum(lam_i[j] * (e[j + 1] ** 2 - e[j] ** 2) for j in range(r))
                  - 0.5 * lam_i[r] * e[r] ** 2 - Skm1 * e[r])
            fd = float(np.asarray(plant.f(X[k], U[k]))[i, 0]
                       + np.asarray(plant.d(X[k]))[i, 0])
            g = (Sa + 0.5 * lam_i[r] * e[r + 1] ** 2) / (Sk * s.bbar) + fd / s.bbar - U[k, i]
            if not np.isfinite(g):
                excluded["non_finite_or_exploding"] += 1
                continue
            ks.append(k)
            gs.append(float(g))
            xs.append(X[k].copy())
            fds.append(abs(fd - X[k + 1, o + r - 1]))
    return {"k": ks, "g": np.array(gs), "x": np.array(xs).reshape(-1, n),
            "excluded": excluded, "fd_consistency": float(max(fds)) if fds else None}


def _basis_matrix(design, i: int, xs: np.ndarray) -> np.ndarray:
    fz = design.subsystems[i].fuzzy
    x = ca.SX.sym("x", design.n)
    F = ca.Function("p", [x], [fuzzy_basis(x, fz.phi, fz.sigma, fz.membership)])
    if xs.shape[0] == 0:
        return np.zeros((0, fz.n_rules))
    return np.asarray(F.map(xs.shape[0])(xs.T)).T


def _chebyshev(P: np.ndarray, g: np.ndarray) -> tuple[float | None, str]:
    """min_theta max |P theta - g| as an LP; (value, status)."""
    try:
        from scipy.optimize import linprog
    except ImportError:  # pragma: no cover - scipy is a dependency of cvxpy
        return None, "scipy unavailable"
    N, M = P.shape
    c = np.zeros(M + 1)
    c[-1] = 1.0
    ones = np.ones((N, 1))
    A = np.vstack([np.hstack([P, -ones]), np.hstack([-P, -ones])])
    b = np.concatenate([g, -g])
    bounds = [(None, None)] * M + [(0, None)]
    res = linprog(c, A_ub=A, b_ub=b, bounds=bounds, method="highs")
    if res.status != 0:
        return None, f"linprog status {res.status}: {res.message}"
    theta = res.x[:M]
    return float(np.max(np.abs(P @ theta - g))), "optimal"


#: Largest M x N basis matrix of the Omega LP (beyond: UNDECIDED, too large).
MAX_LP_ENTRIES = 2_000_000
#: At most this many projected points S = 0 are examined for unboundedness.
N_PROJECT = 400


def _reference_rows(design, sim_result, i: int) -> np.ndarray:
    """Rows (ybar_{k-1}, ybar block at k (r), ybar_{k+r}) of the simulated reference."""
    n, r, o = design.n, design.subsystems[i].r, design.plant.offsets[i]
    XR = np.asarray(sim_result.states, dtype=float)[:, n:2 * n]
    rows = []
    for k in range(1, XR.shape[0] - 1):
        blk = XR[k - 1:k + 2]
        if np.all(np.isfinite(blk)):
            rows.append(np.concatenate([[XR[k - 1, o]], XR[k, o:o + r], [XR[k + 1, o + r - 1]]]))
    return np.array(rows).reshape(-1, r + 2)


def _g_parts(design, i: int, X: np.ndarray, U: np.ndarray, ym1: np.ndarray,
             R: np.ndarray) -> dict[str, np.ndarray]:
    """The pieces of (11) at sample points: S, A, b (g = A lam + b), numerator parts."""
    plant, s = design.plant, design.subsystems[i]
    r, o = s.r, plant.offsets[i]
    C = np.asarray(s.C, dtype=float)
    yb = R[:, 1:1 + r]
    ek = X[:, o:o + r] - yb                                   # e_k .. e_{k+r-1}
    ekm1 = (ym1 - R[:, 0])[:, None]
    eprev = np.hstack([ekm1, ek[:, :-1]])                     # e_{k-1} .. e_{k+r-2}
    fd = (np.asarray(plant.f.map(X.shape[0])(X.T, U.T))[i]
          + np.asarray(plant.d.map(X.shape[0])(X.T))[i])
    ekr = fd - R[:, 1 + r]                                    # e_{k+r}
    S, Sm1 = ek @ C, eprev @ C
    An = np.zeros((X.shape[0], r + 1))
    An[:, :r] = 0.5 * (ek ** 2 - eprev ** 2)
    An[:, r] = 0.5 * (ekr ** 2 - ek[:, r - 1] ** 2)
    bn = -Sm1 * ek[:, r - 1]
    with np.errstate(all="ignore"):
        A = An / (S * s.bbar)[:, None]
        b = bn / (S * s.bbar) + fd / s.bbar - U[:, i]
    return {"S": S, "A": A, "b": b, "An": An, "bn": bn}


def omega_g_samples(design, sim_result, i: int, box: dict[str, Any] | None = None
                    ) -> dict[str, Any]:
    """Samples of g_i (11) on Omega as affine functions of lambda (see the module docstring).

    Parameters
    ----------
    design : fsmc_sym.Design
    sim_result : fsmc_sym.SimulationResult
        For the reference trajectory and (by default) the box.
    i : int
        0-based subsystem index.
    box : dict, optional
        :func:`verification.assumptions.omega_box` output.

    Returns
    -------
    dict
        ``A`` (N, r+1), ``b`` (N,), ``x`` (N, n), ``u`` (N, m), ``y_prev``
        (y_{i,k-1}), ``ref`` (rows ybar_{k-1}, ybar block at k, ybar_{k+r}) for
        the usable samples (finite, ``|S| > S_THRESHOLD``), ``S``, ``n_drawn``, ``excluded``,
        ``s0`` (projected points on S = 0 inside Omega: ``An``, ``bn``, ``x``,
        ``u``) and ``box``.
    """
    from .assumptions import omega_box

    box = omega_box(design, sim_result) if box is None else box
    n, m = design.n, design.m
    s = design.subsystems[i]
    o, r = design.plant.offsets[i], s.r
    M = s.fuzzy.n_rules
    ver = design.verification
    rng = np.random.default_rng(ver.seed + 7919 * (i + 1))
    N = max(ver.samples, 4 * M)
    xlo, xhi = np.array(box["x_lower"]), np.array(box["x_upper"])
    ulo, uhi = np.array(box["u_lower"]), np.array(box["u_upper"])
    refs = _reference_rows(design, sim_result, i)
    out: dict[str, Any] = {"box": box, "n_drawn": N, "reference_steps": int(refs.shape[0])}
    if refs.shape[0] == 0:
        out.update(A=np.zeros((0, r + 1)), b=np.zeros(0), x=np.zeros((0, n)), S=np.zeros(0),
                   excluded={}, s0=None)
        return out
    X = xlo + rng.random((N, n)) * (xhi - xlo)
    U = ulo + rng.random((N, m)) * (uhi - ulo)
    ym1 = xlo[o] + rng.random(N) * (xhi[o] - xlo[o])
    R = refs[rng.integers(0, refs.shape[0], N)]
    parts = _g_parts(design, i, X, U, ym1, R)
    ok = (np.abs(parts["S"]) > S_THRESHOLD) & np.all(np.isfinite(parts["A"]), axis=1) \
        & np.isfinite(parts["b"])
    out.update(A=parts["A"][ok], b=parts["b"][ok], x=X[ok], S=parts["S"][ok], u=U[ok],
               y_prev=ym1[ok], ref=R[ok], excluded={"small_S_or_not_finite": int((~ok).sum())})
    # projection onto S = 0 by moving y_{i,k+r-1}
    C = np.asarray(s.C, dtype=float)
    out["s0"] = None
    if C[-1] != 0:
        k = min(N, N_PROJECT)
        Xp = X[:k].copy()
        ek = Xp[:, o:o + r] - R[:k, 1:1 + r]
        e_last = -(ek[:, :r - 1] @ C[:r - 1]) / C[-1] if r > 1 else np.zeros(k)
        Xp[:, o + r - 1] = R[:k, r] + e_last
        inside = (Xp[:, o + r - 1] >= xlo[o + r - 1]) & (Xp[:, o + r - 1] <= xhi[o + r - 1])
        if inside.any():
            pp = _g_parts(design, i, Xp[inside], U[:k][inside], ym1[:k][inside], R[:k][inside])
            out["s0"] = {"An": pp["An"], "bn": pp["bn"], "x": Xp[inside], "u": U[:k][inside],
                         "S": pp["S"]}
    return out


def g_affine_for_lemma2(samples: dict[str, Any]) -> tuple[np.ndarray, np.ndarray] | None:
    """``(A, b)`` of the Omega samples for :func:`verification.lmi.check_lemma2` (or None)."""
    if samples is None or samples["b"].size == 0:
        return None
    return samples["A"], samples["b"]


def _unbounded(samples: dict[str, Any], lam: np.ndarray, n: int) -> dict[str, Any] | None:
    """A point of Omega with S = 0 where the numerator of (11) does not vanish."""
    s0 = samples.get("s0")
    if not s0:
        return None
    num = s0["An"] @ lam + s0["bn"]
    scale = np.abs(s0["An"]) @ np.abs(lam) + np.abs(s0["bn"])
    rel = np.where(scale > 0, np.abs(num) / np.maximum(scale, 1e-300), 0.0)
    j = int(np.argmax(np.abs(num)))
    if not np.isfinite(num[j]) or rel[j] <= 1e-6:
        return None
    return {"x": s0["x"][j].tolist(), "u": s0["u"][j].tolist(), "S": float(s0["S"][j]),
            "numerator": float(num[j]), "points_examined": int(num.size),
            "points_nonvanishing": int(np.sum(rel > 1e-6))}


def _minimax(P: np.ndarray, g: np.ndarray) -> tuple[float | None, str]:
    """min_Theta max_k |P Theta - g| with cvxpy (status by name)."""
    import cvxpy as cp

    th = cp.Variable(P.shape[1])
    prob = cp.Problem(cp.Minimize(cp.norm_inf(P @ th - g)))
    try:
        prob.solve(solver=cp.CLARABEL)
    except cp.error.SolverError as exc:
        return None, f"solver error: {exc}"
    if prob.status != cp.OPTIMAL or th.value is None:
        return None, str(prob.status)
    return float(np.max(np.abs(P @ th.value - g))), str(prob.status)


def _trajectory_estimate(design, sim_result, i: int, lam_i: np.ndarray) -> dict[str, Any]:
    """The older estimate on the trajectory samples (evidence only)."""
    smp = g_samples(design, sim_result, i, lam_i)
    g = smp["g"]
    M = design.subsystems[i].fuzzy.n_rules
    out: dict[str, Any] = {"samples": len(g), "steps_used": smp["k"],
                           "g_samples": g[:MAX_STORED].tolist(), "excluded": smp["excluded"],
                           "fd_consistency": smp["fd_consistency"], "estimate": None}
    if len(g) == 0:
        return out
    P = _basis_matrix(design, i, smp["x"])
    okp = np.all(np.isfinite(P), axis=1)
    P, g = P[okp], g[okp]
    if len(g) > M:
        out["estimate"], out["status"] = _chebyshev(P, g)
    else:
        out["status"] = f"underdetermined: {len(g)} samples for M = {M} rules"
    return out


def check_lemma1(design, sim_result=None, lam: Sequence | None = None,
                 samples: Sequence[dict[str, Any]] | None = None) -> list[CheckResult]:
    """Estimate the approximation error of g_i (11) on Omega and compare with eps_{i,h} (16).

    Parameters
    ----------
    design : fsmc_sym.Design
    sim_result : fsmc_sym.SimulationResult, optional
        Reference trajectory and default box (simulated when not given).
    lam : list, optional
        Per subsystem ``[lambda_0, ..., lambda_r]`` from Lemma 2 (entries may
        be None, or objects with a ``lam`` attribute). Missing entries fall
        back to lambda = ones, and the evidence says so.
    samples : list of dict, optional
        Per subsystem :func:`omega_g_samples` (drawn here when not given).

    Returns
    -------
    list of CheckResult
        One ``"lemma1_eps_h"`` per subsystem, ``kind="estimate"``: FAIL when g_i
        is unbounded on Omega (the reason, with the point), else PASS when
        eps_{i,h} > the minimax estimate of |eps| on the Omega samples and FAIL
        otherwise (margin = eps_{i,h} - estimate); UNDECIDED without usable
        samples, with no more samples than rules, or when the LP is too large
        or fails.

    Notes
    -----
    Evidence keys: ``reading``, ``lambda``, ``lambda_source``, ``samples``,
    ``n_rules``, ``omega_box``, ``excluded``, ``unbounded`` (the point with
    S = 0 and a non-vanishing numerator, or None), ``estimate``,
    ``estimate_method``, ``lp_status``, ``g_range``, ``eps_h``,
    ``s_threshold`` and ``trajectory`` (the estimate on the trajectory steps).
    """
    if sim_result is None:
        from fsmc_sym.model.loop import simulate

        sim_result = simulate(design)
    out: list[CheckResult] = []
    for i, s in enumerate(design.subsystems):
        lam_i, lam_src = _lambda_for(i, s.r, lam)
        smp = samples[i] if samples is not None else omega_g_samples(design, sim_result, i)
        out.append(_lemma1_one(design, sim_result, i, lam_i, lam_src, smp))
    return out


def _lemma1_one(design, sim_result, i: int, lam_i: np.ndarray, lam_src: str,
                smp: dict[str, Any]) -> CheckResult:
    s = design.subsystems[i]
    sub = i + 1
    M = s.fuzzy.n_rules
    title = f"Lemma 1: eps_{sub},h > |eps| (estimate)"
    g = smp["A"] @ lam_i + smp["b"] if smp["b"].size else np.zeros(0)
    ev: dict[str, Any] = {
        "reading": READING, "lambda": lam_i.tolist(), "lambda_source": lam_src,
        "samples": int(g.size), "n_rules": M, "omega_box": smp["box"],
        "excluded": smp.get("excluded", {}), "eps_h": s.eps_h, "s_threshold": S_THRESHOLD,
        "g_range": [float(g.min()), float(g.max())] if g.size else None,
        "trajectory": _trajectory_estimate(design, sim_result, i, lam_i),
        "estimate": None,
    }
    unb = _unbounded(smp, lam_i, design.n)
    ev["unbounded"] = unb
    if unb is not None:
        return CheckResult(
            "lemma1_eps_h", title, Verdict.FAIL, sub, None, None, "estimate",
            f"g_{sub} (11) is unbounded on Omega: at x = {_short(unb['x'])}, u = "
            f"{_short(unb['u'])} S_{sub},k = {unb['S']:.2g} while the numerator S_a + 0.5 "
            f"lambda_r e^2 = {unb['numerator']:.4g} != 0 ({unb['points_nonvanishing']} of "
            f"{unb['points_examined']} points on S = 0 in Omega), so no finite eps exists and "
            f"eps_h > |eps| cannot hold", ev)
    if g.size <= M:
        return CheckResult("lemma1_eps_h", title, Verdict.UNDECIDED, sub, None, None, "estimate",
                           f"estimate: only {g.size} usable samples of g_{sub} (11) on Omega "
                           f"for M = {M} rules", ev)
    if g.size * M > MAX_LP_ENTRIES:
        return CheckResult("lemma1_eps_h", title, Verdict.UNDECIDED, sub, None, None, "estimate",
                           f"estimate: the minimax LP ({g.size} samples x {M} rules) exceeds "
                           f"{MAX_LP_ENTRIES} entries", ev)
    P = _basis_matrix(design, i, smp["x"])
    okp = np.all(np.isfinite(P), axis=1)
    est, status = _minimax(P[okp], g[okp])
    ev["lp_status"] = status
    if est is None:
        return CheckResult("lemma1_eps_h", title, Verdict.UNDECIDED, sub, None, None, "estimate",
                           f"estimate: the minimax LP did not solve ({status})", ev)
    ev["estimate"], ev["estimate_method"] = est, "minimax LP (cvxpy/Clarabel) on Omega samples"
    margin = s.eps_h - est
    verdict = Verdict.PASS if margin > 0 else Verdict.FAIL
    rel = ">" if margin > 0 else "<="
    return CheckResult(
        "lemma1_eps_h", title, verdict, sub, margin, 0.0, "estimate",
        f"estimate: eps_{sub},h = {s.eps_h:g} {rel} {est:.4g} = best sup error of Theta'p on "
        f"{int(okp.sum())} samples of g_{sub} (11) on Omega (M = {M} rules)", ev)


def _short(v: Sequence[float]) -> str:
    return "[" + ", ".join(f"{x:.3g}" for x in v) + "]"
