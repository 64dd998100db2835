"""Lemma 1 and the switching gain: an estimate of the approximation error of (11).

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

The estimate
------------
Samples of g_{i,k} are computed along a simulated trajectory at the steps k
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
is UNDECIDED.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np

from fsmc_sym.fuzzy import fuzzy_basis

from .result import CheckResult, Verdict

__all__ = ["check_lemma1", "g_samples"]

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


def check_lemma1(design, sim_result=None, lam: Sequence | None = None) -> list[CheckResult]:
    """Estimate the approximation error of g_i (11) and compare with eps_{i,h} (16).

    Parameters
    ----------
    design : fsmc_sym.Design
    sim_result : fsmc_sym.SimulationResult, optional
        Trajectory the samples are taken on (simulated when not given).
    lam : list, optional
        Per subsystem ``[lambda_0, ..., lambda_r]`` from Lemma 2 (entries may
        be None, or objects with a ``lam`` attribute). Missing entries fall
        back to lambda = ones, and the evidence says so.

    Returns
    -------
    list of CheckResult
        One ``"lemma1_eps_h"`` per subsystem, ``kind="estimate"``: PASS when
        eps_{i,h} > the sample estimate of |eps|, FAIL otherwise (margin =
        eps_{i,h} - estimate), UNDECIDED when there are no more samples
        than rules M = 3^n (the fit interpolates them) or no usable sample.

    Notes
    -----
    Evidence keys: ``reading`` (the formula used), ``lambda``,
    ``lambda_source``, ``samples``, ``n_rules``, ``rank``, ``steps_used``,
    ``g_samples`` (first 200), ``excluded``, ``fd_consistency``,
    ``estimate`` (the value compared), ``estimate_method``,
    ``chebyshev_error``, ``chebyshev_status``, ``ls_max_residual``,
    ``ls_rms_residual``, ``eps_h``, ``s_threshold``.
    """
    if sim_result is None:
        from fsmc_sym.loop import simulate

        sim_result = simulate(design)
    out: list[CheckResult] = []
    for i, s in enumerate(design.subsystems):
        sub = i + 1
        title = f"Lemma 1: eps_{sub},h > |eps| (estimate)"
        lam_i, lam_src = _lambda_for(i, s.r, lam)
        smp = g_samples(design, sim_result, i, lam_i)
        g = smp["g"]
        M = s.fuzzy.n_rules
        ev: dict[str, Any] = {
            "reading": READING, "lambda": lam_i.tolist(), "lambda_source": lam_src,
            "samples": len(g), "n_rules": M, "steps_used": smp["k"],
            "g_samples": g[:MAX_STORED].tolist(), "excluded": smp["excluded"],
            "fd_consistency": smp["fd_consistency"], "eps_h": s.eps_h,
            "s_threshold": S_THRESHOLD, "trajectory_steps": int(sim_result.n_steps),
            "trajectory_diverged": bool(sim_result.diverged),
        }
        if len(g) == 0:
            out.append(CheckResult("lemma1_eps_h", title, Verdict.UNDECIDED, sub, None, None,
                                   "estimate", "estimate: no usable sample of g_i (11) on the "
                                   "trajectory", ev))
            continue
        P = _basis_matrix(design, i, smp["x"])
        okp = np.all(np.isfinite(P), axis=1)
        if not okp.all():
            # all memberships of some input underflow to 0 far from the centers: p = 0/0
            ev["excluded"]["basis_non_finite"] = int((~okp).sum())
            P, g = P[okp], g[okp]
            ev["steps_used"] = [k for k, ok in zip(smp["k"], okp) if ok]
            ev["samples"] = len(g)
            ev["g_samples"] = g[:MAX_STORED].tolist()
        if len(g) == 0:
            out.append(CheckResult("lemma1_eps_h", title, Verdict.UNDECIDED, sub, None, None,
                                   "estimate", "estimate: no usable sample of g_i (11) on the "
                                   "trajectory (the fuzzy basis is not finite at its states)",
                                   ev))
            continue
        rank = int(np.linalg.matrix_rank(P))
        ev["rank"] = rank
        theta_ls, *_ = np.linalg.lstsq(P, g, rcond=None)
        res_ls = P @ theta_ls - g
        ev["ls_max_residual"] = float(np.max(np.abs(res_ls)))
        ev["ls_rms_residual"] = float(np.sqrt(np.mean(res_ls ** 2)))
        if len(g) <= M:
            ev["estimate"] = None
            out.append(CheckResult(
                "lemma1_eps_h", title, Verdict.UNDECIDED, sub, None, None, "estimate",
                f"estimate: only {len(g)} samples of g_{sub} (11) for M = {M} rules "
                f"(numerical rank {rank}): underdetermined, a fit can match the samples and "
                f"its residual says nothing about eps", ev))
            continue
        cheb, status = _chebyshev(P, g)
        ev["chebyshev_error"], ev["chebyshev_status"] = cheb, status
        if cheb is not None:
            est, method = cheb, "chebyshev (minimax) fit on the samples"
        else:
            est, method = ev["ls_max_residual"], "least-squares max residual (LP failed)"
        ev["estimate"], ev["estimate_method"] = est, method
        margin = s.eps_h - est
        verdict = Verdict.PASS if margin > 0 else Verdict.FAIL
        rel = ">" if margin > 0 else "<="
        out.append(CheckResult(
            "lemma1_eps_h", title, verdict, sub, margin, 0.0, "estimate",
            f"estimate: eps_{sub},h = {s.eps_h:g} {rel} {est:.4g} = best sup error of "
            f"Theta'p on {len(g)} samples of g_{sub} (11) (M = {M} rules)", ev))
    return out
