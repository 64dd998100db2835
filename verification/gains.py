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
decimals of the inputs (equations.md section 10: a design-file number is the
decimal written there, a float ``x`` means ``Fraction(repr(x))``, a
:class:`~fractions.Fraction` itself), kind ``"proof"``. The classification is
exact too: a 2-D ``G`` is diagonal only when every off-diagonal decimal is
exactly zero (``1e-400`` is not), and a full ``G`` must be symmetric exactly
(``0.3`` against ``0.30000000000000000001`` is not). A diagonal ``G`` (a
scalar, a 1-D array of the diagonal, or a 2-D array with zero off-diagonal
entries) is decided directly; a full ``G`` with ``M <= exact_max_dim`` by
LDL^T (Gaussian elimination) of the exact ``G`` and ``G - mu I`` (``k_2 >
alpha/(2 beta) + beta/(2 lambda_min)`` is ``lambda_min(G) > mu``): in rigorous
arb balls (128, then 1024 bits), and in exact rationals where a pivot ball
contains 0 (an exactly singular ``G - mu I`` at the boundary), within a time
budget (past it: UNDECIDED).
A larger full ``G`` goes the float path (``numpy.linalg.eigvalsh`` with an
error bound, kind ``"numerical"``), which may only choose PASS or UNDECIDED
(within the bound, or with ``cond(G) > cond_limit``), never FAIL. Float
figures in the evidence that are beyond the doubles are infinities; they never
change a verdict.

Synthesis hints
---------------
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
built).

:func:`synthesize_gains` returns a dict with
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
``solve_time_s``.
"""

from __future__ import annotations

import decimal
import math
import numbers
import time
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np

from fsmc_sym.base.exact import to_exact
from verification.lmi import _solver_version
from verification.result import CheckResult, Verdict

__all__ = ["check_gains", "synthesize_gains"]

#: Evidence bound of "G symmetric" for a scalar or diagonal ``G`` (symmetric by form). A full
#: ``G`` must be symmetric exactly, on its exact decimals (bound 0).
_SYM_RTOL = 1e-12
#: Relative rounding allowance of the float ``k_2`` comparison for a full ``G`` above
#: ``exact_max_dim`` (a float path may only choose PASS or UNDECIDED).
_K2_RTOL = 1e-12
#: Largest ``beta`` suggested when the unconstrained optimum is ``>= 1``.
_BETA_CLIP_HI = 0.999
_EPS_MACH = float(np.finfo(float).eps)


def _safe_float(q: Any) -> float:
    """``float(q)``, or a signed infinity when ``q`` is beyond the doubles (evidence only)."""
    try:
        return float(q)
    except OverflowError:
        return math.inf if q > 0 else -math.inf


def _safe_div(a: float, b: float) -> float:
    """``a / b`` for evidence: ``inf`` on division by zero or overflow."""
    try:
        return a / b
    except (ZeroDivisionError, OverflowError):
        return math.inf


def _as_scalar(value: Any, name: str) -> float:
    """The float (evidence) of a scalar input; raise ValueError naming ``name`` if invalid.

    An exact number (Fraction, int, Decimal) is always accepted; its float is a
    signed infinity when it is beyond the doubles (the decision uses the exact value).
    """
    if isinstance(value, bool) or not isinstance(value, (numbers.Real, np.ndarray,
                                                          decimal.Decimal)):
        raise ValueError(f"{name} must be a finite real number, got {value!r}")
    if isinstance(value, (numbers.Rational, decimal.Decimal)):
        return _safe_float(to_exact(value))
    arr = np.asarray(value, dtype=float)
    if arr.ndim != 0 and arr.size != 1:
        raise ValueError(f"{name} must be a scalar, got an array of shape {arr.shape}")
    v = float(arr.reshape(()))
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v!r}")
    return v


@dataclass(frozen=True)
class _ParsedG:
    """``G`` classified exactly: ``form`` (scalar/diagonal/full), floats and exact entries."""

    form: str
    data: np.ndarray
    exact: np.ndarray


def _exact_array(G: Any) -> np.ndarray:
    """``G`` as an object array of exact Fractions (floats by their repr)."""
    arr = np.asarray(G, dtype=object)
    flat = arr.reshape(-1).tolist()
    if any(isinstance(v, (float, np.floating)) and not math.isfinite(v) for v in flat):
        raise ValueError("G must be finite, got NaN or inf entries")
    try:
        flat = [to_exact(v) for v in flat]
    except ValueError as exc:
        raise TypeError(str(exc)) from exc
    out = np.empty(len(flat), dtype=object)
    out[:] = flat
    return out.reshape(arr.shape)


def _parse_G(G: Any) -> _ParsedG:
    """Classify ``G`` exactly as ``"scalar"``, ``"diagonal"`` or ``"full"``.

    ``data`` holds the scalar (length 1), the diagonal entries (1-D input, or a
    2-D input whose off-diagonal entries are exactly zero) or the full matrix,
    as floats; ``exact`` the same entries as Fractions (decimals as written).
    """
    if isinstance(G, bool):
        raise ValueError(f"G must be a scalar, a 1-D diagonal or a square 2-D array, got {G!r}")
    try:
        shape = np.asarray(G, dtype=object).shape
        q = _exact_array(G)
    except (TypeError, ValueError) as exc:
        if isinstance(exc, ValueError) and str(exc).startswith("G must be finite"):
            raise
        raise ValueError(
            f"G must be a scalar, a 1-D diagonal or a square 2-D array of reals, got {G!r}"
        ) from exc
    if q.size == 0:
        raise ValueError(f"G must not be empty, got shape {shape}")
    if q.ndim > 2:
        raise ValueError(f"G must be a scalar, 1-D or 2-D, got an array with {q.ndim} dimensions")
    if q.ndim == 2 and q.shape[0] != q.shape[1]:
        raise ValueError(f"G must be square, got shape {q.shape}")
    if q.ndim == 0:
        form, q = "scalar", q.reshape(1)
    elif q.ndim == 1:
        form = "diagonal"
    elif all(q[i, j] == 0 for i in range(q.shape[0]) for j in range(q.shape[0]) if i != j):
        form, q = "diagonal", np.array([q[i, i] for i in range(q.shape[0])], dtype=object)
    else:
        form = "full"
    data = np.array([_safe_float(v) for v in q.reshape(-1)], dtype=float).reshape(q.shape)
    return _ParsedG(form, data, q)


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


@dataclass
class _GDecision:
    """What the stages of :func:`check_gains` decided about ``G`` and the ``k_2`` bound."""

    g_sym: bool = True
    g_pd: bool | None = None
    k2_holds: bool | None = None
    lmin_f: float | None = None
    exact_all: bool = True
    undecided_reason: str | None = None
    tol_used: float = 0.0


@dataclass(frozen=True)
class _Gains:
    """The scalar inputs of (16): floats for the evidence, exact Fractions for the decision."""

    a: float
    b: float
    g1: float
    g2: float
    aq: Fraction
    bq: Fraction
    k1q: Fraction
    k2q: Fraction

    @property
    def beta_ok(self) -> bool:
        return 0 < self.bq < 1


def _decide_diagonal(diag_q: list[Fraction], g: _Gains, ev: dict[str, Any]) -> _GDecision:
    """Stage: a scalar or diagonal ``G``, decided on its exact entries (lambda = the diagonal)."""
    ev["method"] = "exact rational arithmetic on the exact decimals (diagonal G)"
    lmin_fr = min(diag_q)
    dec = _GDecision(g_pd=lmin_fr > 0, lmin_f=_safe_float(lmin_fr))
    lmax_f = _safe_float(max(diag_q))
    ev["lambda_min_G"] = dec.lmin_f
    ev["lambda_max_G"] = lmax_f
    if dec.g_pd:
        ev["cond_G"] = _safe_div(lmax_f, dec.lmin_f)
        ev["norm_G_inv"] = _safe_float(1 / lmin_fr)
        if g.beta_ok:
            bound = _frac_bound(g.aq, g.bq, lmin_fr)
            diff = g.k2q - bound
            dec.k2_holds = diff > 0
            ev["k2_bound"] = _safe_float(bound)
            ev["k2_margin"] = _safe_float(diff)
    return dec


def _float_eigen(data: np.ndarray, ev: dict[str, Any]) -> tuple[float, float, float] | None:
    """Float evidence of a full ``G``: ``(lambda_min, lambda_max, error bound)`` or None."""
    try:
        with np.errstate(all="ignore"):
            w = np.linalg.eigvalsh(0.5 * (data + data.T))
    except (np.linalg.LinAlgError, ValueError):
        return None
    if not np.all(np.isfinite(w)):
        return None
    lmin_f, lmax_f = float(w[0]), float(w[-1])
    eig_tol = 8.0 * data.shape[0] * _EPS_MACH * float(np.max(np.abs(w)))
    ev["lambda_min_G"] = lmin_f
    ev["lambda_max_G"] = lmax_f
    ev["eig_error_bound"] = eig_tol
    return lmin_f, lmax_f, eig_tol


#: Time budget of the exact LDL^T fallback of one positive definiteness test (seconds).
_EXACT_SECONDS = 20.0


def _ball_pivots(F: list[list[Fraction]], prec: int) -> bool | None:
    """Positive definiteness from rigorous arb-ball LDL^T at ``prec`` bits: True when every
    pivot ball is > 0, False when one is < 0 with all earlier ones > 0, None otherwise."""
    import flint

    old = flint.ctx.prec
    flint.ctx.prec = prec
    try:
        n = len(F)
        A = [[flint.arb(flint.fmpq(v.numerator, v.denominator)) for v in row] for row in F]
        for k in range(n):
            p = A[k][k]
            if p < 0:
                return False
            if not p > 0:
                return None
            for i in range(k + 1, n):
                f = A[i][k] / p
                for j in range(k + 1, n):
                    A[i][j] -= f * A[k][j]
        return True
    finally:
        flint.ctx.prec = old


def _pd(F: list[list[Fraction]]) -> tuple[bool | None, Fraction | None, str]:
    """Stage: is the exactly symmetric ``F`` positive definite? ``(pd, min pivot, how)``.

    Rigorous arb-ball LDL^T (128 and 1024 bits) first; where a pivot ball contains 0 (an
    exactly singular matrix, or one within rounding of it) the exact rational LDL^T
    decides, within ``_EXACT_SECONDS`` (else None: UNDECIDED, never a guess).
    """
    for prec in (128, 1024):
        got = _ball_pivots(F, prec)
        if got is not None:
            return got, None, f"arb-ball LDL^T at {prec} bits"
    deadline = time.perf_counter() + _EXACT_SECONDS
    got, piv = _timed_exact_pivots(F, deadline)
    return got, (min(piv) if piv else None), "exact rational LDL^T"


def _timed_exact_pivots(F: list[list[Fraction]], deadline: float
                        ) -> tuple[bool | None, list[Fraction]]:
    """Exact LDL^T (python-flint fmpq) stopping at the first pivot <= 0; None past deadline."""
    import flint

    n = len(F)
    A = [[flint.fmpq(v.numerator, v.denominator) for v in row] for row in F]
    pivots: list[Fraction] = []
    for k in range(n):
        if time.perf_counter() > deadline:
            return None, pivots
        p = A[k][k]
        pivots.append(Fraction(int(p.p), int(p.q)))
        if p <= 0:
            return False, pivots
        for i in range(k + 1, n):
            if A[i][k] != 0:
                f = A[i][k] / p
                for j in range(k + 1, n):
                    if A[k][j] != 0:
                        A[i][j] -= f * A[k][j]
    return True, pivots


def _exact_full_decision(Q: np.ndarray, g: _Gains) -> tuple[bool, bool | None, dict[str, Any]]:
    """Decide ``G > 0`` and the ``k_2`` bound exactly for a full, exactly symmetric ``G``.

    ``k_2 > alpha/(2 beta) + beta/(2 lambda_min)`` with ``K = k_2 - alpha/(2 beta) > 0``
    is equivalent to ``lambda_min(G) > mu = beta / (2 K)``, i.e. ``G - mu I > 0``; both
    positive definiteness tests are LDL^T (Gaussian elimination) of the exact rationals, in
    rigorous arb balls first and in exact rationals where a pivot ball contains 0.

    Returns ``(g_pd, k2_holds, info)``; ``k2_holds`` is None when ``G`` is not PD or
    ``beta`` is outside (0, 1).
    """
    n = Q.shape[0]
    F = [[Q[i, j] for j in range(n)] for i in range(n)]
    g_pd, piv, how = _pd(F)
    info: dict[str, Any] = {
        "method": "exact rational decision by LDL^T of G and G - mu I (rigorous arb balls; "
                  "exact rationals where a pivot is within rounding of 0)",
        "G_min_pivot": None if piv is None else _safe_float(piv), "G_test": how,
    }
    if not g_pd or not g.beta_ok:
        return g_pd, None, info
    K = g.k2q - g.aq / (2 * g.bq)
    if K <= 0:
        info["mu"] = None
        info["reason"] = "k2 <= alpha/(2 beta): the bound cannot hold"
        return True, False, info
    mu = g.bq / (2 * K)
    Fm = [[F[i][j] - (mu if i == j else 0) for j in range(n)] for i in range(n)]
    holds, piv2, how2 = _pd(Fm)
    info["mu"] = _safe_float(mu)
    info["G_minus_mu_I_min_pivot"] = None if piv2 is None else _safe_float(piv2)
    info["G_minus_mu_I_test"] = how2
    return True, holds, info


def _asymmetry(Q: np.ndarray, ev: dict[str, Any]) -> bool:
    """Stage: exact symmetry of a full ``G`` (evidence ``asymmetry``, ``asymmetry_rel``)."""
    n = Q.shape[0]
    asym = max(abs(Q[i, j] - Q[j, i]) for i in range(n) for j in range(n))
    scale = max(abs(v) for v in Q.reshape(-1))
    ev["asymmetry"] = _safe_float(asym)
    ev["asymmetry_rel"] = _safe_float(asym / scale) if scale > 0 else 0.0
    return asym == 0


def _float_k2_evidence(lmin_f: float, lmax_f: float, g: _Gains, ev: dict[str, Any]) -> None:
    """Float figures of ``cond``, ``||G^-1||`` and the bound (evidence, not a decision)."""
    if lmin_f > 0:
        ev["cond_G"] = _safe_div(lmax_f, lmin_f)
        ev["norm_G_inv"] = _safe_div(1.0, lmin_f)
        if g.beta_ok:
            ev["k2_bound"] = _safe_div(g.a, 2 * g.b) + _safe_div(g.b, 2 * lmin_f)
            ev["k2_margin"] = g.g2 - ev["k2_bound"]


def _decide_full_float(eig: tuple[float, float, float] | None, g: _Gains, cl: float,
                       size: int, exact_max_dim: int, ev: dict[str, Any]) -> _GDecision:
    """Stage: a full ``G`` above ``exact_max_dim``: the float path, PASS or UNDECIDED only."""
    ev["method"] = "numpy.linalg.eigvalsh"
    dec = _GDecision(exact_all=False)
    no_exact = f"M = {size} > exact_max_dim = {exact_max_dim}: no exact re-check"
    if eig is None:
        dec.undecided_reason = f"the float eigenvalues of G are not finite and {no_exact}"
        return dec
    lmin_f, lmax_f, eig_tol = eig
    dec.lmin_f = lmin_f
    if lmin_f <= eig_tol:
        dec.undecided_reason = f"lambda_min(G) is within its error bound of 0 and {no_exact}"
        return dec
    dec.g_pd = True
    cond = _safe_div(lmax_f, lmin_f)
    ev["cond_G"] = cond
    ev["norm_G_inv"] = _safe_div(1.0, lmin_f)
    if cond > cl:
        dec.undecided_reason = (
            f"cond(G) = {cond:.3g} > cond_limit = {cl:.3g}: ||G^-1|| cannot be trusted")
        return dec
    if not g.beta_ok:
        return dec
    bound_f = _safe_div(g.a, 2 * g.b) + _safe_div(g.b, 2 * lmin_f)
    margin_f = g.g2 - bound_f
    scale = max(1.0, abs(g.g2), abs(bound_f))
    dec.tol_used = _K2_RTOL * scale + _safe_div((g.b / 2) * eig_tol,
                                                lmin_f * (lmin_f - eig_tol))
    ev["k2_bound"] = bound_f
    ev["k2_margin"] = margin_f
    if margin_f > dec.tol_used:
        dec.k2_holds = True
    else:
        dec.undecided_reason = f"k2 - bound is not above its error bound and {no_exact}"
    return dec


def _decide_full(pg: _ParsedG, g: _Gains, cl: float, exact_max_dim: int,
                 ev: dict[str, Any]) -> _GDecision:
    """Stage: a full ``G``: exact symmetry, then rigorous LDL^T (or the float path if large)."""
    if not _asymmetry(pg.exact, ev):
        ev["method"] = "symmetry check (exact, on the decimals as written)"
        return _GDecision(g_sym=False)
    size = int(pg.exact.shape[0])
    eig = _float_eigen(pg.data, ev)
    if size > exact_max_dim:
        return _decide_full_float(eig, g, cl, size, exact_max_dim, ev)
    if eig is not None:
        _float_k2_evidence(eig[0], eig[1], g, ev)
    pd_x, k2_x, info = _exact_full_decision(pg.exact, g)
    ev["exact"] = info
    ev["method"] = info["method"]
    dec = _GDecision(g_pd=pd_x, k2_holds=k2_x, lmin_f=None if eig is None else eig[0])
    if pd_x is None or (pd_x and g.beta_ok and k2_x is None):
        dec.undecided_reason = (f"the exact LDL^T of G{' - mu I' if pd_x else ''} ran over its "
                                f"budget ({_EXACT_SECONDS:g} s): not decided")
    if pd_x and (eig is None or eig[0] <= 0) and size <= _BRACKET_MAX_DIM:
        _bracket_evidence(pg.exact, g, ev, dec)
    # keep the float figures' signs consistent with the exact decisions
    ev["k2_margin"] = _consistent(ev["k2_margin"], k2_x)
    if eig is not None and (eig[0] > 0) != pd_x:
        ev["lambda_min_G_float_disagrees"] = True
    return dec


class _NoBracket(Exception):
    """A bisection step could not be decided rigorously (evidence only: no bracket)."""


def _bracket_search(above: Any, top: Fraction) -> tuple[Fraction, Fraction]:
    """``[lo, hi]`` with ``lo < lambda_min <= hi`` from a rigorous test ``above(t)``."""
    lo_k, hi_k = 1, 4096  # binary search of the exponent: above(top 2^-k) is monotone in k
    if not above(top / 2 ** hi_k):
        return Fraction(0), top / 2 ** hi_k
    while hi_k - lo_k > 1:
        k = (lo_k + hi_k) // 2
        lo_k, hi_k = (lo_k, k) if above(top / 2 ** k) else (k, hi_k)
    lo = top / 2 ** hi_k
    hi = top / 2 ** lo_k if lo_k > 1 or not above(top / 2) else top
    for _ in range(24):  # relative bisection of the bracket
        t = (lo + hi) / 2
        lo, hi = (t, hi) if above(t) else (lo, t)
    return lo, hi


#: Largest full G whose lambda_min is bracketed exactly for the evidence when the float
#: eigenvalues disagree with the exact decision (bisection with arb-ball LDL^T of G - t I).
_BRACKET_MAX_DIM = 32


def _bracket_evidence(Q: np.ndarray, g: _Gains, ev: dict[str, Any], dec: _GDecision) -> None:
    """Evidence only: a certified bracket of lambda_min(G) of a PD ``G`` (40 bisections)."""
    n = Q.shape[0]
    F = [[Q[i, j] for j in range(n)] for i in range(n)]

    def above(t: Fraction) -> bool:  # lambda_min(G) > t, rigorously (arb balls)
        got = _ball_pivots([[F[i][j] - (t if i == j else 0) for j in range(n)]
                            for i in range(n)], 1024)
        if got is None:
            raise _NoBracket
        return got

    try:
        lo, hi = _bracket_search(above, min(F[i][i] for i in range(n)))
    except _NoBracket:
        return
    ev["lambda_min_G_bracket"] = [_safe_float(lo), _safe_float(hi)]
    ev["lambda_min_G"] = dec.lmin_f = _safe_float(hi)
    if lo > 0:
        ev["norm_G_inv"] = _safe_float(1 / lo)
        if g.beta_ok:
            ev["k2_bound"] = _safe_float(g.aq / (2 * g.bq) + g.bq / (2 * lo))
            ev["k2_margin"] = g.g2 - ev["k2_bound"]


def _base_subs(g: _Gains) -> list[dict[str, Any]]:
    """Sub-conditions alpha > 0, 0 < beta < 1 and k1 > 0 (exact)."""
    return [
        {"name": "alpha > 0", "holds": g.aq > 0, "margin": g.a, "value": g.a, "bound": 0.0},
        {"name": "0 < beta < 1", "holds": g.beta_ok, "margin": min(g.b, 1.0 - g.b),
         "value": g.b, "bound": [0.0, 1.0]},
        {"name": "k1 > 0", "holds": g.k1q > 0, "margin": g.g1, "value": g.g1, "bound": 0.0},
    ]


def _base_evidence(g: _Gains, pg: _ParsedG, cl: float) -> dict[str, Any]:
    """The evidence keys every gain check carries (filled in by the stages)."""
    return {
        "alpha": g.a, "beta": g.b, "k1": g.g1, "k2": g.g2, "G_form": pg.form,
        "G_size": None if pg.form == "scalar" else int(pg.data.shape[0]),
        "asymmetry": 0.0, "asymmetry_rel": 0.0, "lambda_min_G": None, "lambda_max_G": None,
        "cond_G": None, "norm_G_inv": None, "k2_bound": None, "k2_margin": None,
        "exact": None, "cond_limit": cl,
        "not_checked": "eps_h > |eps| (eps of Lemma 1 is unknown)",
    }


def _all_subs(subs: list[dict[str, Any]], dec: _GDecision, pg: _ParsedG, g: _Gains,
              ev: dict[str, Any]) -> list[dict[str, Any]]:
    """Insert the G and k2 sub-conditions (the order of the evidence list)."""
    subs = list(subs)
    subs.insert(2, {"name": "G symmetric", "holds": dec.g_sym, "margin": None,
                    "value": ev["asymmetry_rel"],
                    "bound": 0.0 if pg.form == "full" else _SYM_RTOL})
    subs.insert(3, {"name": "G positive definite", "holds": dec.g_pd,
                    "margin": _consistent(dec.lmin_f, dec.g_pd), "value": dec.lmin_f,
                    "bound": 0.0})
    subs.append({"name": "k2 > alpha/(2 beta) + (beta/2) ||G^-1||", "holds": dec.k2_holds,
                 "margin": ev["k2_margin"] if dec.k2_holds is not None else None,
                 "value": g.g2, "bound": ev["k2_bound"]})
    return subs


def _fail_message(subs: list[dict[str, Any]], g: _Gains, ev: dict[str, Any]) -> str:
    """The FAIL message: one part per violated sub-condition."""
    parts = []
    for s in subs:
        if s["holds"] is not False:
            continue
        if s["name"].startswith("k2"):
            if ev["k2_bound"] is not None:
                parts.append(f"k2 = {g.g2:.12g} <= bound {_fmt(ev['k2_bound'])}")
            else:
                parts.append(f"k2 = {g.g2:.12g} too small: lambda_min(G) <= beta / (2 (k2 - "
                             "alpha/(2 beta))) (exact)")
        elif s["name"] == "G symmetric":
            parts.append(f"G not symmetric (relative asymmetry {ev['asymmetry_rel']:.3g})")
        else:
            parts.append(f"{s['name']} violated (value {s['value']!r})")
    return "; ".join(parts)


def _verdict(subs: list[dict[str, Any]], dec: _GDecision, g: _Gains,
             ev: dict[str, Any]) -> tuple[Verdict, str]:
    """Stage: the verdict and message from the sub-conditions."""
    if any(s["holds"] is False for s in subs):
        return Verdict.FAIL, _fail_message(subs, g, ev)
    if dec.undecided_reason is not None or dec.k2_holds is None or dec.g_pd is None:
        return Verdict.UNDECIDED, dec.undecided_reason or "a sub-condition could not be decided"
    return Verdict.PASS, (
        f"(16) holds: k2 = {g.g2:.12g} > {_fmt(ev['k2_bound'])} "
        f"(margin {_fmt(ev['k2_margin'], 6)}), k1 > 0, G > 0, 0 < beta < 1, alpha > 0")


def _gain_inputs(alpha: Any, beta: Any, k1: Any, k2: Any) -> _Gains:
    """Stage: the scalar inputs as floats (evidence) and exact rationals (decision)."""
    floats = [_as_scalar(v, name) for v, name in ((alpha, "alpha"), (beta, "beta"),
                                                  (k1, "k1"), (k2, "k2"))]
    exact = [to_exact(v if not isinstance(v, np.ndarray) else v.reshape(-1)[0].item())
             for v in (alpha, beta, k1, k2)]
    return _Gains(*floats, *exact)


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
        square 2-D array; must be symmetric exactly (on the exact decimals:
        a float by its repr, a Fraction as is) and positive definite.
    k1, k2 : float
        Switching gains ``k_{i,1}`` and ``k_{i,2}``.
    subsystem : int or None, optional
        1-based subsystem index reported in the result.
    cond_limit : float, optional
        For a full ``G`` above ``exact_max_dim``: above this condition number
        the verdict is UNDECIDED (``||G^{-1}||`` cannot be trusted). Default ``1e12``.
    exact_max_dim : int, optional
        Largest full ``G`` decided exactly (rational LDL^T); above, the float
        path may only give PASS (kind ``"numerical"``) or UNDECIDED. Default 128.

    Returns
    -------
    CheckResult
        Name ``"gain_16"``. PASS iff ``alpha > 0``, ``0 < beta < 1``, ``G``
        symmetric positive definite, ``k1 > 0`` and ``k2 > alpha/(2 beta) +
        (beta/2) ||G^{-1}||_2`` (strict: equality is FAIL). The diagonal/full
        classification, the symmetry, positive definiteness and the bound are
        decided exactly on the decimals as written (``lambda_min(G) > mu`` iff
        ``G - mu I > 0``, exact LDL^T); kind ``"proof"``. ``margin`` is the
        minimum of the sub-condition margins (floats; their signs agree with
        the exact decisions). Evidence: ``alpha``, ``beta``, ``k1``, ``k2``,
        ``G_form``, ``G_size``, ``asymmetry``, ``asymmetry_rel``,
        ``lambda_min_G``, ``lambda_max_G``, ``cond_G``, ``norm_G_inv``,
        ``k2_bound``, ``k2_margin``, ``method``, ``exact`` (dict or None),
        ``cond_limit``, ``sub_conditions`` and ``not_checked``. Float figures
        beyond the doubles are given as infinities (evidence only).

    Raises
    ------
    ValueError
        If a scalar argument is not a finite real, ``G`` contains NaN/inf, is
        empty, not square or has more than 2 dimensions, or ``cond_limit`` is
        not a finite number ``> 1``.
    """
    g = _gain_inputs(alpha, beta, k1, k2)
    cl = _as_scalar(cond_limit, "cond_limit")
    if cl <= 1.0:
        raise ValueError(f"cond_limit must be > 1, got {cond_limit!r}")
    pg = _parse_G(G)
    ev = _base_evidence(g, pg, cl)
    if pg.form in ("scalar", "diagonal"):
        dec = _decide_diagonal(list(pg.exact.reshape(-1)), g, ev)
    else:
        dec = _decide_full(pg, g, cl, exact_max_dim, ev)
    subs = _all_subs(_base_subs(g), dec, pg, g, ev)
    ev["sub_conditions"] = subs
    margins = [s["margin"] for s in subs if s["margin"] is not None]
    verdict, message = _verdict(subs, dec, g, ev)
    if dec.undecided_reason is not None:
        ev["reason"] = dec.undecided_reason
    return CheckResult(
        name="gain_16",
        title="Gain condition (16): k1 > 0, k2 > alpha/(2 beta) + beta ||G^-1|| / 2",
        verdict=verdict, subsystem=subsystem,
        margin=float(min(margins)) if margins else None, tolerance=dec.tol_used,
        kind="proof" if dec.exact_all else "numerical", message=message, evidence=ev)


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

    How the hint is made (the SDP ``maximize t s.t. t I << G << g_max I``, the
    reaching condition's upper bound of ``k2``) is in the module docstring,
    section "Synthesis hints". These are hints, not verdicts.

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
        The hint (keys: module docstring, "Synthesis hints"); ``available`` is False
        and the gain fields None when the SDP is not ``optimal`` or off the optimum.

    Raises
    ------
    ValueError
        If ``alpha <= 0``, ``beta`` not in (0, 1), ``M`` not a positive
        integer, ``g_max <= 0``, ``G`` malformed or ``rel_margin <= 0``.
    """
    a, b, rm = _synth_checks(alpha, beta, M, rel_margin)
    user_lmin, default_gmax = _user_G(G, M)
    gm = default_gmax if g_max is None else _as_scalar(g_max, "g_max")
    if not gm > 0:
        raise ValueError(f"g_max must be > 0, got {gm!r}")
    k1_s = 1e-3 * max(1.0, abs(_as_scalar(k1, "k1"))) if k1 is not None else 1e-3
    out = _empty_hint(M, gm, a, b, user_lmin)
    if int(M) <= sdp_max_dim:
        if not _sdp_stage(out, M, gm, solver):
            return out
    else:
        out["method"] = "analytic"
        out["status"] = "analytic"
        out["reason"] = (
            f"M = {M} > sdp_max_dim = {sdp_max_dim}: analytic optimum G = g_max I (no SDP built)"
        )
    _analytic_hint(out, a, b, gm, rm, k1_s, M)
    out["reaching"] = None
    if bbar is not None:
        _respect_reaching(out, a, b, gm, rm, bbar, c_r, eps_h, switching, boundary_layer)
    return out


def _synth_checks(alpha: Any, beta: Any, M: Any, rel_margin: Any) -> tuple[float, float, float]:
    """Stage of :func:`synthesize_gains`: validate alpha, beta, M and rel_margin."""
    a = _as_scalar(alpha, "alpha")
    b = _as_scalar(beta, "beta")
    if not a > 0:
        raise ValueError(f"alpha must be > 0, got {alpha!r}")
    if not 0 < b < 1:
        raise ValueError(f"beta must be in (0, 1), got {beta!r}")
    if isinstance(M, bool) or not isinstance(M, numbers.Integral) or M < 1:
        raise ValueError(f"M must be a positive integer, got {M!r}")
    rm = _as_scalar(rel_margin, "rel_margin")
    if not rm > 0:
        raise ValueError(f"rel_margin must be > 0, got {rel_margin!r}")
    return a, b, rm


def _user_G(G: Any, M: int) -> tuple[float | None, float]:
    """Stage: ``(lambda_min, ||G||_2)`` of the user's ``G`` (floats), ``(None, 1.0)`` without."""
    if G is None:
        return None, 1.0
    pg = _parse_G(G)
    if pg.form != "scalar" and pg.data.shape[0] != M:
        raise ValueError(f"G must be {M} x {M} (M = {M}), got size {pg.data.shape[0]}")
    return _lambda_min(pg.form, pg.data), _norm2(pg.form, pg.data)


def _empty_hint(M: int, gm: float, a: float, b: float, user_lmin: float | None
                ) -> dict[str, Any]:
    """The hint dictionary before any solve (every gain field None)."""
    return {
        "available": False, "status": None, "method": None, "reason": "", "M": M,
        "g_max": gm, "G_suggested": None, "norm_G_inv": None, "k1_suggested": None,
        "k2_min": None, "k2_suggested": None, "beta_opt": None, "beta_opt_clipped": None,
        "k2_min_at_beta_opt": None, "k2_suggested_at_beta_opt": None,
        "k2_min_user_G": (
            a / (2 * b) + b / (2 * user_lmin) if user_lmin is not None and user_lmin > 0 else None
        ),
    }


def _sdp_stage(out: dict[str, Any], M: int, gm: float, solver: str) -> bool:
    """Stage: confirm ``G = g_max I`` by the SDP; False (with the reason) when it does not."""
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
        return False
    if Gv.value is None or t.value is None:
        out["reason"] = "SDP optimal but returned no point; hint unavailable"
        return False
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
        return False
    out["reason"] = "SDP confirms the analytic optimum G = g_max I"
    return True


def _analytic_hint(out: dict[str, Any], a: float, b: float, gm: float, rm: float,
                   k1_s: float, M: int) -> None:
    """Stage: the gains of the optimum ``G = g_max I`` (and at the optimal beta)."""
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
