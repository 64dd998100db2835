"""Gain conditions (16) of the paper and synthesis hints for them.

Conditions (16) (``design/equations.md`` section 6), for one subsystem with
``G = G' > 0`` (``M x M``), ``alpha > 0`` and ``0 < beta < 1``:

.. code-block:: text

    k_1 > 0
    k_2 > alpha / (2 beta) + (beta / 2) ||G^{-1}||_2

``||G^{-1}||_2 = 1 / lambda_min(G)`` for symmetric positive definite ``G``. The
third condition of (16), ``eps_h > |eps|``, involves the unknown minimum
approximation error of Lemma 1 and is not checked here.

Every comparison is done exactly in rational arithmetic on the exact
decimals of the inputs (equations.md section 10: a float ``x`` means
``Fraction(repr(x))``, a :class:`~fractions.Fraction` itself), kind
``"proof"``: directly for a diagonal ``G`` (a scalar, a 1-D array of the
diagonal, or a 2-D array with zero off-diagonal entries); for a full ``G`` with
``M <= exact_max_dim`` by exact Gaussian elimination of ``G`` and ``G - mu I``
(``k_2 > alpha/(2 beta) + beta/(2 lambda_min)`` is ``lambda_min(G) > mu``). A
larger full ``G`` is decided numerically (``numpy.linalg.eigvalsh`` with an
error bound, kind ``"numerical"``): within the bound or with ``cond(G) >
cond_limit`` it is UNDECIDED.
"""

from __future__ import annotations

import math
import numbers
import time
from fractions import Fraction
from typing import Any

import numpy as np

from fsmc_sym.base.exact import to_exact
from verification.lmi import _exact_pivots, _solver_version
from verification.result import CheckResult, Verdict

__all__ = ["check_gains", "synthesize_gains"]

#: Relative asymmetry of ``G`` accepted as symmetric (then ``(G + G') / 2`` is used).
_SYM_RTOL = 1e-12
#: Relative rounding allowance of the ``k_2`` comparison for a full ``G``.
_K2_RTOL = 1e-12
#: Largest ``beta`` suggested when the unconstrained optimum is ``>= 1``.
_BETA_CLIP_HI = 0.999
_EPS_MACH = float(np.finfo(float).eps)


def _as_scalar(value: Any, name: str) -> float:
    """Return ``value`` as a finite float or raise ValueError naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, (numbers.Real, np.ndarray)):
        raise ValueError(f"{name} must be a finite real number, got {value!r}")
    arr = np.asarray(value, dtype=float)
    if arr.ndim != 0 and arr.size != 1:
        raise ValueError(f"{name} must be a scalar, got an array of shape {arr.shape}")
    v = float(arr.reshape(()))
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v!r}")
    return v


def _parse_G(G: Any) -> tuple[str, np.ndarray]:
    """Classify ``G`` as ``"scalar"``, ``"diagonal"`` or ``"full"``.

    Returns ``(form, data)``: the scalar as a length-1 array, the diagonal
    entries (1-D input or a 2-D input with all off-diagonal entries zero) or
    the full 2-D array.
    """
    if isinstance(G, bool):
        raise ValueError(f"G must be a scalar, a 1-D diagonal or a square 2-D array, got {G!r}")
    try:
        arr = np.asarray(G, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(
            f"G must be a scalar, a 1-D diagonal or a square 2-D array of reals, got {G!r}"
        ) from exc
    if arr.size == 0:
        raise ValueError(f"G must not be empty, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("G must be finite, got NaN or inf entries")
    if arr.ndim == 0:
        return "scalar", arr.reshape(1)
    if arr.ndim == 1:
        return "diagonal", arr
    if arr.ndim == 2:
        if arr.shape[0] != arr.shape[1]:
            raise ValueError(f"G must be square, got shape {arr.shape}")
        if np.count_nonzero(arr) == np.count_nonzero(np.diag(arr)):
            return "diagonal", np.diag(arr)
        return "full", arr
    raise ValueError(f"G must be a scalar, 1-D or 2-D, got an array with {arr.ndim} dimensions")


def _fmt(x: float | None, digits: int = 12) -> str:
    """Format a float for a message (``"n/a"`` for None)."""
    return "n/a" if x is None else f"{x:.{digits}g}"


def _consistent(value: float | None, holds: bool | None) -> float | None:
    """A float margin whose sign agrees with an exact decision (0.0 if not)."""
    if value is None or holds is None:
        return None
    return value if (value > 0) == holds else 0.0


def _frac_bound(alpha: Any, beta: Any, lmin: Fraction) -> Fraction:
    """Exact ``alpha / (2 beta) + beta / (2 lmin)``."""
    a, b = to_exact(alpha), to_exact(beta)
    return a / (2 * b) + b / (2 * lmin)


def _exact_array(G: Any) -> np.ndarray:
    """``G`` as an object array of exact Fractions (floats by their repr)."""
    arr = np.asarray(G, dtype=object)
    flat = [to_exact(v) for v in arr.reshape(-1).tolist()]
    out = np.empty(len(flat), dtype=object)
    out[:] = flat
    return out.reshape(arr.shape)


def _exact_diag(G: Any, form: str) -> list[Fraction]:
    """Exact diagonal entries of a scalar/diagonal ``G``."""
    q = _exact_array(G)
    if q.ndim == 2:
        return list(np.diag(q))
    return list(q.reshape(-1))


def _sym_fractions(G: Any) -> list[list[Fraction]]:
    """Exact ``(G + G') / 2`` of a matrix, as Fractions."""
    q = _exact_array(G)
    n = q.shape[0]
    return [[(q[i, j] + q[j, i]) / 2 for j in range(n)] for i in range(n)]


def _exact_full_decision(
    G: Any, alpha: Any, beta: Any, k2: Any
) -> tuple[bool, bool | None, dict[str, Any]]:
    """Decide ``G > 0`` and the ``k_2`` bound exactly for a full symmetric ``G``.

    Uses ``(G + G') / 2`` in rationals. ``k_2 > alpha/(2 beta) + beta/(2
    lambda_min)`` with ``K = k_2 - alpha/(2 beta) > 0`` is equivalent to
    ``lambda_min(G) > mu = beta / (2 K)``, i.e. ``G - mu I > 0``.

    Returns ``(g_pd, k2_holds, info)``; ``k2_holds`` is None when ``G`` is not PD.
    """
    F = _sym_fractions(G)
    n = len(F)
    g_pd, piv = _exact_pivots(F)
    info: dict[str, Any] = {
        "method": "exact rational Gaussian elimination of (G + G')/2 and G - mu I",
        "G_min_pivot": float(min(piv)),
    }
    if not g_pd:
        return False, None, info
    K = to_exact(k2) - to_exact(alpha) / (2 * to_exact(beta))
    if K <= 0:
        info["mu"] = None
        info["reason"] = "k2 <= alpha/(2 beta): the bound cannot hold"
        return True, False, info
    mu = to_exact(beta) / (2 * K)
    Fm = [[F[i][j] - (mu if i == j else 0) for j in range(n)] for i in range(n)]
    holds, piv2 = _exact_pivots(Fm)
    info["mu"] = float(mu)
    info["G_minus_mu_I_min_pivot"] = float(min(piv2))
    return True, holds, info


def check_gains(
    alpha: float,
    beta: float,
    G: Any,
    k1: float,
    k2: float,
    subsystem: int | None = None,
    cond_limit: float = 1e12,
    exact_max_dim: int = 128,
) -> CheckResult:
    """Check the gain conditions (16) for one subsystem.

    Parameters
    ----------
    alpha : float
        Adaptation gain ``alpha_i`` (needs ``> 0``).
    beta : float
        Adaptation gain ``beta_i`` (needs ``0 < beta < 1``).
    G : float or array_like
        ``G_i``: a scalar ``g`` (``G = g I``), a 1-D array (the diagonal) or a
        square 2-D array; must be symmetric (exactly, or to ``1e-12``
        relative) and positive definite.
    k1, k2 : float
        Switching gains ``k_{i,1}`` and ``k_{i,2}``.
    subsystem : int or None, optional
        1-based subsystem index reported in the result.
    cond_limit : float, optional
        For a full ``G``: above this condition number the verdict is
        UNDECIDED (``||G^{-1}||`` cannot be trusted). Default ``1e12``.
    exact_max_dim : int, optional
        Largest full ``G`` decided exactly (rational elimination); above, the
        decision is numerical. Default 128.

    Returns
    -------
    CheckResult
        Name ``"gain_16"``. PASS iff ``alpha > 0``, ``0 < beta < 1``, ``G``
        symmetric positive definite, ``k1 > 0`` and ``k2 > alpha/(2 beta) +
        (beta/2) ||G^{-1}||_2`` (strict: equality is FAIL). FAIL as soon as
        one sub-condition fails; UNDECIDED when ``G`` is ill conditioned or a
        full-``G`` comparison cannot be resolved. ``margin`` is the minimum of
        the sub-condition margins (``alpha``, ``min(beta, 1 - beta)``,
        ``lambda_min(G)``, ``k1``, ``k2 - bound``); kind ``"proof"`` when every
        comparison was exact. Evidence: ``alpha``, ``beta``, ``k1``, ``k2``,
        ``G_form`` (``"scalar"``, ``"diagonal"``, ``"full"``), ``G_size``,
        ``asymmetry``, ``asymmetry_rel``, ``lambda_min_G``, ``lambda_max_G``,
        ``cond_G``, ``norm_G_inv``, ``k2_bound``, ``k2_margin``, ``method``,
        ``exact`` (dict or None), ``cond_limit``, ``sub_conditions`` (list of
        dicts with ``name``, ``holds``, ``margin``, ``value``, ``bound``) and
        ``not_checked``.

    Raises
    ------
    ValueError
        If a scalar argument is not a finite real, ``G`` contains NaN/inf, is
        empty, not square or has more than 2 dimensions, or ``cond_limit`` is
        not a finite number ``> 1``.
    """
    a = _as_scalar(alpha, "alpha")
    b = _as_scalar(beta, "beta")
    g1 = _as_scalar(k1, "k1")
    g2 = _as_scalar(k2, "k2")
    cl = _as_scalar(cond_limit, "cond_limit")
    if cl <= 1.0:
        raise ValueError(f"cond_limit must be > 1, got {cond_limit!r}")
    form, data = _parse_G(G)
    aq, bq, k1q, k2q = (to_exact(v) for v in (alpha, beta, k1, k2))

    subs: list[dict[str, Any]] = []
    subs.append({"name": "alpha > 0", "holds": aq > 0, "margin": a, "value": a, "bound": 0.0})
    subs.append(
        {
            "name": "0 < beta < 1",
            "holds": 0 < bq < 1,
            "margin": min(b, 1.0 - b),
            "value": b,
            "bound": [0.0, 1.0],
        }
    )
    subs.append({"name": "k1 > 0", "holds": k1q > 0, "margin": g1, "value": g1, "bound": 0.0})

    evidence: dict[str, Any] = {
        "alpha": a,
        "beta": b,
        "k1": g1,
        "k2": g2,
        "G_form": form,
        "G_size": None if form == "scalar" else int(data.shape[0]),
        "asymmetry": 0.0,
        "asymmetry_rel": 0.0,
        "lambda_min_G": None,
        "lambda_max_G": None,
        "cond_G": None,
        "norm_G_inv": None,
        "k2_bound": None,
        "k2_margin": None,
        "exact": None,
        "cond_limit": cl,
        "not_checked": "eps_h > |eps| (eps of Lemma 1 is unknown)",
    }
    beta_ok = 0 < bq < 1
    exact_all = True
    undecided_reason: str | None = None
    g_sym = True
    g_pd: bool | None
    k2_holds: bool | None = None
    lmin_f: float | None = None
    tol_used = 0.0

    if form in ("scalar", "diagonal"):
        evidence["method"] = "exact rational arithmetic on the exact decimals (diagonal G)"
        diag_q = _exact_diag(G, form)
        lmin_fr = min(diag_q)
        lmin_f = float(lmin_fr)
        lmax_f = float(max(diag_q))
        g_pd = lmin_fr > 0
        evidence["lambda_min_G"] = lmin_f
        evidence["lambda_max_G"] = lmax_f
        if g_pd:
            evidence["cond_G"] = lmax_f / lmin_f
            evidence["norm_G_inv"] = float(1 / lmin_fr)
            if beta_ok:
                bound = _frac_bound(aq, bq, lmin_fr)
                diff = k2q - bound
                k2_holds = diff > 0
                evidence["k2_bound"] = float(bound)
                evidence["k2_margin"] = float(diff)
    else:
        size = int(data.shape[0])
        asym = float(np.max(np.abs(data - data.T)))
        scale_g = float(np.max(np.abs(data)))
        asym_rel = asym / scale_g if scale_g > 0 else 0.0
        evidence["asymmetry"] = asym
        evidence["asymmetry_rel"] = asym_rel
        g_sym = asym == 0.0 or asym_rel <= _SYM_RTOL
        g_pd = None
        if g_sym:
            Gs = 0.5 * (data + data.T)
            w = np.linalg.eigvalsh(Gs)
            lmin_f, lmax_f = float(w[0]), float(w[-1])
            eig_tol = 8.0 * size * _EPS_MACH * float(np.max(np.abs(w)))
            evidence["lambda_min_G"] = lmin_f
            evidence["lambda_max_G"] = lmax_f
            evidence["eig_error_bound"] = eig_tol
            evidence["method"] = "numpy.linalg.eigvalsh"
            exact_all = False
            need_exact = size <= exact_max_dim
            if need_exact:
                if lmin_f > 0:  # float figures for the evidence; the decision is exact
                    evidence["cond_G"] = lmax_f / lmin_f
                    evidence["norm_G_inv"] = 1.0 / lmin_f
                    if beta_ok:
                        evidence["k2_bound"] = a / (2 * b) + b / (2 * lmin_f)
                        evidence["k2_margin"] = g2 - evidence["k2_bound"]
            elif lmin_f < -eig_tol:
                g_pd = False
            elif lmin_f <= eig_tol:
                need_exact = True
            else:
                g_pd = True
                cond = lmax_f / lmin_f
                evidence["cond_G"] = cond
                evidence["norm_G_inv"] = 1.0 / lmin_f
                if cond > cl:
                    undecided_reason = (
                        f"cond(G) = {cond:.3g} > cond_limit = {cl:.3g}: ||G^-1|| cannot be trusted"
                    )
                elif beta_ok:
                    bound_f = a / (2 * b) + b / (2 * lmin_f)
                    margin_f = g2 - bound_f
                    scale = max(1.0, abs(g2), abs(bound_f))
                    tol_used = _K2_RTOL * scale + (b / 2) * eig_tol / (lmin_f * (lmin_f - eig_tol))
                    evidence["k2_bound"] = bound_f
                    evidence["k2_margin"] = margin_f
                    if abs(margin_f) <= tol_used:
                        need_exact = True
                    else:
                        k2_holds = margin_f > 0
            if need_exact and (beta_ok or g_pd is None):
                small = size <= exact_max_dim
                if small and beta_ok:
                    pd_x, k2_x, info = _exact_full_decision(G, aq, bq, k2q)
                    evidence["exact"] = info
                    evidence["method"] = info["method"]
                    exact_all = True
                    g_pd = pd_x
                    k2_holds = k2_x
                    # keep the float margin's sign consistent with the exact decision
                    evidence["k2_margin"] = _consistent(evidence["k2_margin"], k2_holds)
                elif small:
                    g_pd, _ = _exact_pivots(_sym_fractions(G))
                    evidence["exact"] = {
                        "method": "exact rational Gaussian elimination of (G + G')/2"
                    }
                    evidence["method"] = evidence["exact"]["method"]
                    exact_all = True
                else:
                    what = (
                        "lambda_min(G) is within its error bound of 0"
                        if g_pd is None
                        else "k2 - bound is within its error bound of 0"
                    )
                    undecided_reason = (
                        f"{what} and M = {size} > exact_max_dim = {exact_max_dim}: "
                        "no exact re-check"
                    )
        else:
            evidence["method"] = "symmetry check"

    subs.insert(
        2,
        {
            "name": "G symmetric",
            "holds": g_sym,
            "margin": None,
            "value": evidence["asymmetry_rel"],
            "bound": _SYM_RTOL,
        },
    )
    subs.insert(
        3,
        {
            "name": "G positive definite",
            "holds": g_pd,
            "margin": _consistent(lmin_f, g_pd),
            "value": lmin_f,
            "bound": 0.0,
        },
    )
    subs.append(
        {
            "name": "k2 > alpha/(2 beta) + (beta/2) ||G^-1||",
            "holds": k2_holds,
            "margin": evidence["k2_margin"] if k2_holds is not None else None,
            "value": g2,
            "bound": evidence["k2_bound"],
        }
    )
    evidence["sub_conditions"] = subs
    margins = [s["margin"] for s in subs if s["margin"] is not None]
    margin = float(min(margins)) if margins else None
    failed = [s["name"] for s in subs if s["holds"] is False]

    if failed:
        verdict = Verdict.FAIL
        parts = []
        for s in subs:
            if s["holds"] is False:
                if s["name"].startswith("k2"):
                    if evidence["k2_bound"] is not None:
                        parts.append(f"k2 = {g2:.12g} <= bound {_fmt(evidence['k2_bound'])}")
                    else:
                        parts.append(
                            f"k2 = {g2:.12g} too small: lambda_min(G) <= beta / (2 (k2 - "
                            "alpha/(2 beta))) (exact)"
                        )
                elif s["name"] == "G symmetric":
                    parts.append(
                        f"G not symmetric (relative asymmetry {evidence['asymmetry_rel']:.3g})"
                    )
                else:
                    parts.append(f"{s['name']} violated (value {s['value']!r})")
        message = "; ".join(parts)
    elif undecided_reason is not None or k2_holds is None or g_pd is None:
        verdict = Verdict.UNDECIDED
        message = undecided_reason or "a sub-condition could not be decided"
    else:
        verdict = Verdict.PASS
        message = (
            f"(16) holds: k2 = {g2:.12g} > {_fmt(evidence['k2_bound'])} "
            f"(margin {_fmt(evidence['k2_margin'], 6)}), k1 > 0, G > 0, 0 < beta < 1, alpha > 0"
        )
    if undecided_reason is not None:
        evidence["reason"] = undecided_reason
    return CheckResult(
        name="gain_16",
        title="Gain condition (16): k1 > 0, k2 > alpha/(2 beta) + beta ||G^-1|| / 2",
        verdict=verdict,
        subsystem=subsystem,
        margin=margin,
        tolerance=tol_used,
        kind="proof" if exact_all else "numerical",
        message=message,
        evidence=evidence,
    )


def _norm2(form: str, data: np.ndarray) -> float:
    """Spectral norm of a parsed ``G``."""
    if form in ("scalar", "diagonal"):
        return float(np.max(np.abs(data)))
    return float(np.linalg.norm(0.5 * (data + data.T), 2))


def _lambda_min(form: str, data: np.ndarray) -> float:
    """Smallest eigenvalue of a parsed (symmetrized) ``G``."""
    if form in ("scalar", "diagonal"):
        return float(np.min(data))
    return float(np.linalg.eigvalsh(0.5 * (data + data.T))[0])


def _solve_problem(problem: Any, solver: str) -> str:
    """Solve a cvxpy problem and return its status (replaceable in tests)."""
    problem.solve(solver=solver)
    return str(problem.status)


def synthesize_gains(
    alpha: float,
    beta: float,
    M: int,
    G: Any = None,
    g_max: float | None = None,
    k1: float | None = None,
    rel_margin: float = 1e-3,
    sdp_max_dim: int = 64,
    solver: str = "CLARABEL",
    bbar: float | None = None,
    c_r: float = 1.0,
    eps_h: float = 0.0,
    switching: str = "sign",
    boundary_layer: float | None = None,
) -> dict[str, Any]:
    """Synthesis hints for (16) and the reaching condition: ``G``, ``k1``, ``k2``.

    The lower bound of ``k2`` comes from (16); with ``bbar`` given, the upper
    bound from the discrete-time reaching condition
    (:func:`verification.reaching.reaching_bound`) is respected too: the
    suggested ``k1`` and ``k2`` satisfy both, and when no ``k2`` can for the
    given alpha, beta, G the hint says so and suggests alpha, beta, G that
    make the two bounds compatible (``reaching`` entry).

    ``||G^{-1}|| = 1/lambda_min(G)`` can be made arbitrarily small by scaling
    ``G`` up, so ``G`` is normalized by ``G << g_max I``; the problem
    ``maximize t s.t. t I << G << g_max I`` has the solution ``G = g_max I``,
    ``t = g_max``. For ``M <= sdp_max_dim`` this is confirmed by an SDP
    (cvxpy/Clarabel); above, the analytic solution is used (no ``M x M`` SDP is
    built). These are hints, not verdicts.

    Parameters
    ----------
    alpha : float
        ``alpha_i > 0``.
    beta : float
        ``beta_i`` in (0, 1).
    M : int
        Number of fuzzy rules (size of ``G``), ``>= 1``.
    G : float or array_like, optional
        The user's ``G``; its spectral norm is the default ``g_max`` and its
        own ``k_2`` bound is reported as ``k2_min_user_G``.
    g_max : float, optional
        Normalization ``G << g_max I``; default ``||G||_2`` of the given ``G``,
        else 1.0.
    k1 : float, optional
        The user's ``k_1``; the suggestion is ``1e-3 max(1, |k1|)``.
    rel_margin : float, optional
        Relative margin above the strict ``k_2`` lower bound (default 1e-3).
    sdp_max_dim : int, optional
        Largest ``M`` solved as an SDP (default 64).
    solver : str, optional
        cvxpy solver (default ``"CLARABEL"``).
    bbar, c_r, eps_h, switching, boundary_layer : optional
        The reaching condition's data (bbar None: the upper bound is not used).

    Returns
    -------
    dict
        ``reaching`` (None without bbar, else ``compatible``, ``k2_max``,
        ``K_max``, ``message`` and, when incompatible, ``suggest`` with
        ``alpha``, ``beta``, ``G_scale``, ``k1``, ``k2``), ``available`` (bool),
        ``status`` (cvxpy status or ``"analytic"``),
        ``method`` (``"sdp"`` or ``"analytic"``), ``reason``, ``M``, ``g_max``,
        ``G_suggested`` (``{"form": "scaled_identity", "scale", "size"}``),
        ``norm_G_inv``, ``k1_suggested``, ``k2_min`` (strict lower bound for
        the given ``beta``), ``k2_suggested``, ``beta_opt`` (minimizer of
        ``alpha/(2 b) + b ||G^-1|| / 2`` over (0, 1): ``sqrt(alpha g_max)``,
        clipped to 0.999), ``beta_opt_clipped``, ``k2_min_at_beta_opt``,
        ``k2_suggested_at_beta_opt``, ``k2_min_user_G`` (None without ``G``),
        and for the SDP ``sdp_t``, ``sdp_lambda_min``,
        ``sdp_deviation_from_analytic``, ``solver``, ``solver_version``,
        ``solve_time_s``. When the SDP status is not ``optimal`` (or the SDP
        disagrees with the analytic optimum) ``available`` is False and the
        gain fields are None.

    Raises
    ------
    ValueError
        If ``alpha <= 0``, ``beta`` not in (0, 1), ``M`` not a positive
        integer, ``g_max <= 0``, ``G`` malformed or ``rel_margin <= 0``.
    """
    a = _as_scalar(alpha, "alpha")
    b = _as_scalar(beta, "beta")
    if not a > 0:
        raise ValueError(f"alpha must be > 0, got {alpha!r}")
    if not 0 < b < 1:
        raise ValueError(f"beta must be in (0, 1), got {beta!r}")
    if isinstance(M, bool) or not isinstance(M, numbers.Integral) or M < 1:
        raise ValueError(f"M must be a positive integer, got {M!r}")
    n_rules = int(M)
    rm = _as_scalar(rel_margin, "rel_margin")
    if not rm > 0:
        raise ValueError(f"rel_margin must be > 0, got {rel_margin!r}")
    user_lmin: float | None = None
    if G is not None:
        form, data = _parse_G(G)
        if form != "scalar" and data.shape[0] != M:
            raise ValueError(f"G must be {M} x {M} (M = {M}), got size {data.shape[0]}")
        user_lmin = _lambda_min(form, data)
        default_gmax = _norm2(form, data)
    else:
        default_gmax = 1.0
    gm = default_gmax if g_max is None else _as_scalar(g_max, "g_max")
    if not gm > 0:
        raise ValueError(f"g_max must be > 0, got {gm!r}")
    k1_s = 1e-3 * max(1.0, abs(_as_scalar(k1, "k1"))) if k1 is not None else 1e-3

    out: dict[str, Any] = {
        "available": False,
        "status": None,
        "method": None,
        "reason": "",
        "M": M,
        "g_max": gm,
        "G_suggested": None,
        "norm_G_inv": None,
        "k1_suggested": None,
        "k2_min": None,
        "k2_suggested": None,
        "beta_opt": None,
        "beta_opt_clipped": None,
        "k2_min_at_beta_opt": None,
        "k2_suggested_at_beta_opt": None,
        "k2_min_user_G": (
            a / (2 * b) + b / (2 * user_lmin) if user_lmin is not None and user_lmin > 0 else None
        ),
    }

    if n_rules <= sdp_max_dim:
        import cvxpy as cp

        out["method"] = "sdp"
        out["solver"] = solver
        out["solver_version"] = _solver_version(solver)
        Gv = cp.Variable((M, M), symmetric=True, name="G")
        t = cp.Variable(name="t")
        eye = np.eye(M)
        prob = cp.Problem(cp.Maximize(t), [Gv - t * eye >> 0, gm * eye - Gv >> 0])
        t0 = time.perf_counter()
        try:
            status = _solve_problem(prob, solver)
        except cp.error.SolverError as exc:
            status = "solver_error"
            out["error"] = str(exc) or type(exc).__name__
        out["solve_time_s"] = time.perf_counter() - t0
        out["status"] = status
        if status != cp.OPTIMAL:
            out["reason"] = f"SDP status {status!r} is not optimal; hint unavailable"
            return out
        if Gv.value is None or t.value is None:
            out["reason"] = "SDP optimal but returned no point; hint unavailable"
            return out
        Gval = np.asarray(Gv.value, dtype=float)
        lmin_sdp = float(np.linalg.eigvalsh(0.5 * (Gval + Gval.T))[0])
        out["sdp_t"] = float(t.value)
        out["sdp_lambda_min"] = lmin_sdp
        out["sdp_deviation_from_analytic"] = float(np.max(np.abs(Gval - gm * eye)))
        if not abs(lmin_sdp - gm) <= 1e-6 * gm:
            out["reason"] = (
                f"SDP optimal but lambda_min = {lmin_sdp!r} differs from the analytic "
                f"g_max = {gm!r}"
            )
            return out
        out["reason"] = "SDP confirms the analytic optimum G = g_max I"
    else:
        out["method"] = "analytic"
        out["status"] = "analytic"
        out["reason"] = (
            f"M = {M} > sdp_max_dim = {sdp_max_dim}: analytic optimum G = g_max I (no SDP built)"
        )

    g_inv = 1.0 / gm
    k2_min = a / (2 * b) + b * g_inv / 2
    b_star = math.sqrt(a / g_inv)
    clipped = b_star >= _BETA_CLIP_HI
    b_opt = _BETA_CLIP_HI if clipped else b_star
    k2_opt = a / (2 * b_opt) + b_opt * g_inv / 2
    out.update(
        {
            "available": True,
            "G_suggested": {"form": "scaled_identity", "scale": gm, "size": M},
            "norm_G_inv": g_inv,
            "k1_suggested": k1_s,
            "k2_min": k2_min,
            "k2_suggested": k2_min * (1.0 + rm),
            "beta_opt": b_opt,
            "beta_opt_clipped": clipped,
            "k2_min_at_beta_opt": k2_opt,
            "k2_suggested_at_beta_opt": k2_opt * (1.0 + rm),
        }
    )
    out["reaching"] = None
    if bbar is not None:
        _respect_reaching(out, a, b, gm, rm, bbar, c_r, eps_h, switching, boundary_layer)
    return out


def _between(lo: float, hi: float, rm: float) -> float:
    """A value strictly inside (lo, hi): lo (1 + rm) when that fits, else the midpoint."""
    cand = lo * (1.0 + rm) if lo > 0 else lo + rm
    return cand if lo < cand < hi else 0.5 * (lo + hi)


def _respect_reaching(out: dict[str, Any], a: float, b: float, gm: float, rm: float,
                      bbar: float, c_r: float, eps_h: float, switching: str,
                      boundary_layer: float | None) -> None:
    """Make the hint respect the reaching condition's upper bound (see synthesize_gains)."""
    from verification.reaching import reaching_bound

    rb = reaching_bound(bbar, c_r=c_r, eps_h=eps_h, switching=switching,
                        boundary_layer=boundary_layer)
    info: dict[str, Any] = {"K_max": None if rb.K_max is None else float(rb.K_max)}
    out["reaching"] = info
    if rb.K_max is None or rb.K_max <= 0:
        info.update(compatible=False, message=(
            "no gains satisfy the reaching condition: "
            + ("c_r <= 0" if rb.K_max is None else
               "eps_h / phi >= 1 / (c_r bbar): lower eps_h or widen the boundary layer")))
        out["k2_suggested"] = out["k2_suggested_at_beta_opt"] = None
        return
    kmax = float(rb.K_max)
    k1_s = min(out["k1_suggested"], kmax / 4)
    out["k1_suggested"] = k1_s
    k2_max = float(rb.k2_max(k1_s))
    info["k2_max"] = k2_max
    lo = out["k2_min"]
    if lo < k2_max:
        out["k2_suggested"] = _between(lo, k2_max, rm)
        info.update(compatible=True, message=(
            f"(16) and the reaching condition hold together for {lo:.6g} < k2 < {k2_max:.6g} "
            f"(k1 = {k1_s:.3g})"))
    else:
        out["k2_suggested"] = None
        u0 = kmax / bbar
        beta_s = 0.9
        alpha_s = min(a, beta_s * u0 / 2)
        g_s = max(gm, 2 * beta_s / u0)
        low_s = alpha_s / (2 * beta_s) + beta_s / (2 * g_s)
        k2_s = _between(low_s, k2_max, rm)
        info.update(compatible=False, message=(
            f"incompatible: (16) needs k2 > {lo:.6g} but the reaching condition needs k2 < "
            f"{k2_max:.6g} (k1 = {k1_s:.3g}); with alpha = {alpha_s:.4g}, beta = {beta_s:g}, "
            f"G = {g_s:.4g} I the bounds become {low_s:.4g} < k2 < {k2_max:.4g}, e.g. k2 = "
            f"{k2_s:.4g}"),
            suggest={"alpha": alpha_s, "beta": beta_s, "G_scale": g_s, "k1": k1_s, "k2": k2_s,
                     "k2_min": low_s, "k2_max": k2_max})
    lo_b = out["k2_min_at_beta_opt"]
    out["k2_suggested_at_beta_opt"] = _between(lo_b, k2_max, rm) if lo_b < k2_max else None
