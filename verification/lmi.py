"""Lemma 2 of the paper: the arrow-matrix LMI, solved by SDP and certified exactly.

Lemma 2 (``design/equations.md`` section 5): for ``C_i = [c_{i,1}, ..., c_{i,r_i}]``
find ``lambda_{i,0..r_i} > 0`` such that the
``(r_i+1) x (r_i+1)`` arrow matrix

.. code-block:: text

    D_i = [ diag(lambda_0, ..., lambda_{r_i-1})   C_i'         ]
          [ C_i                                   lambda_{r_i} ]

is symmetric positive definite. The lambdas certify the Lyapunov function
(19); they do not enter the control law (15).

What Lemma 2 is: D_i > 0 is feasible for *every* real C_i -- lambda_j = 1
(j < r) and lambda_r = 1 + sum_j c_j^2 make the Schur complement
``lambda_r - sum_j c_j^2 / lambda_j`` equal to 1 -- so the lemma's Hurwitz
premise is unnecessary and the check says nothing about the design's C
(the Hurwitz verdict belongs to the sliding-polynomial check).
:func:`check_lemma2` therefore decides only D > 0, and reports the analytic
certificate alongside. What does matter downstream is *which* lambda is used:
it enters g_i (11), which Lemma 1 approximates. The lambda is chosen by a
documented criterion:

* with samples of g_i on Omega (``g_affine = (A, b)``, g = A lambda + b, from
  :func:`verification.approximation.omega_g_samples`): the lambda minimizing
  ``max_k |g_i(sample_k)|`` subject to ``D(lambda) >= 2 eps I`` (an SDP);
* without samples: the most robust certificate under the normalization
  ``lambda_hat <= bound`` (default 1): ``maximize t s.t. D - t I >> 0``.

The SDPs are solved with cvxpy/Clarabel on ``C / s`` (``s`` a power of two, so
the scaling is exact; ``D(s lambda_hat, C) = s D(lambda_hat, C / s)``). The
solver is never trusted: the returned ``lambda`` is re-checked by an exact
rational Gaussian elimination of ``D`` with the exact decimals of C
(equations.md section 10) that does not depend on the solver.
"""

from __future__ import annotations

import math
import numbers
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

import numpy as np

from verification._inputs import real_vector
from verification.result import CheckResult, Verdict

__all__ = [
    "FINDING",
    "Lemma2Solution",
    "lemma2_matrix",
    "solve_lemma2",
    "certify_pd_exact",
    "check_lemma2",
    "Lemma2Stage",
    "solve_lemma2_stage",
    "finish_lemma2",
]

_CERT_METHOD = "exact rational Gaussian elimination"
_ROBUST_CRITERION = "max lambda_min(D), lambda_hat <= bound"
_G_CRITERION = "min sup |g| on Omega samples"


@dataclass
class Lemma2Solution:
    """Result of the Lemma 2 SDP (not a verdict).

    Attributes
    ----------
    lam : numpy.ndarray or None
        ``[lambda_0, ..., lambda_r]`` in the units of the given ``C`` (None when
        the solver returned no point).
    status : str
        cvxpy status string (``"optimal"``, ``"user_limit"``, ...), or
        ``"solver_error"`` when cvxpy raised :class:`cvxpy.error.SolverError`.
    t_min_eig : float or None
        The solver's optimal ``t``: a claimed lower bound on the minimum
        eigenvalue of ``D`` in the units of the given ``C`` (robust
        criterion), or ``max_k |g_k|`` (g criterion).
    solver : str
        Solver name.
    solver_version : str
        Solver package version.
    residuals : dict
        Constraint violations of the returned point, recomputed with numpy:
        ``psd`` (``max(0, t - lambda_min(D))``), ``lower`` and ``upper`` (box
        violations of ``lambda_hat``), and ``num_iters`` when known.
    solve_time : float
        Wall-clock seconds of the solve (including cvxpy compilation).
    scale : float
        Power of two ``s`` the SDP was solved with (``lambda = s lambda_hat``).
    error : str or None
        Error text when the solver raised.
    criterion : str
        Which criterion chose lambda.
    """

    lam: np.ndarray | None
    status: str
    t_min_eig: float | None
    solver: str
    solver_version: str
    residuals: dict[str, Any] = field(default_factory=dict)
    solve_time: float = 0.0
    scale: float = 1.0
    error: str | None = None
    criterion: str = _ROBUST_CRITERION


def lemma2_matrix(lam: Sequence[float] | np.ndarray, C: Sequence[float] | np.ndarray) -> np.ndarray:
    """Build the arrow matrix ``D`` of Lemma 2.

    Parameters
    ----------
    lam : sequence of float
        ``[lambda_0, ..., lambda_r]`` (length ``r + 1``).
    C : sequence of float
        ``[c_1, ..., c_r]`` (length ``r``).

    Returns
    -------
    numpy.ndarray
        The symmetric ``(r+1) x (r+1)`` matrix
        ``[[diag(lambda_0..lambda_{r-1}), C'], [C, lambda_r]]``.

    Raises
    ------
    ValueError
        If the lengths do not match or an entry is not finite.
    """
    c = real_vector(C, "C")
    lv = real_vector(lam, "lam")
    r = c.size
    if lv.size != r + 1:
        raise ValueError(f"lam must have len(C) + 1 = {r + 1} entries, got {lv.size}")
    D = np.zeros((r + 1, r + 1))
    D[np.arange(r + 1), np.arange(r + 1)] = lv
    D[r, :r] = c
    D[:r, r] = c
    return D


def _exact_pivots(F: list[list[Fraction]]) -> tuple[bool, list[Fraction]]:
    """Gaussian elimination without pivoting on an exact symmetric matrix.

    Returns ``(positive_definite, pivots)``; elimination stops at the first
    pivot ``<= 0`` (which is then the last entry of ``pivots``). For a
    symmetric matrix all ``n`` pivots are positive iff it is positive definite
    (they are the ratios of consecutive leading principal minors). The
    arithmetic is exact (python-flint ``fmpq`` rationals, converted back to
    :class:`~fractions.Fraction`).
    """
    import flint

    n = len(F)
    A = [[flint.fmpq(Fraction(v).numerator, Fraction(v).denominator) for v in row] for row in F]
    pivots: list[Fraction] = []
    for k in range(n):
        p = A[k][k]
        pivots.append(Fraction(int(p.p), int(p.q)))
        if p <= 0:
            return False, pivots
        row_k = A[k]
        for i in range(k + 1, n):
            row_i = A[i]
            if row_i[k] == 0:
                continue
            f = row_i[k] / p
            for j in range(k + 1, n):
                if row_k[j] != 0:
                    row_i[j] -= f * row_k[j]
            row_i[k] = flint.fmpq(0)
    return True, pivots


def _to_fractions(D: Any, name: str = "D") -> list[list[Fraction]]:
    """Exact Fraction copy of a finite square float matrix."""
    arr = np.asarray(D, dtype=float)
    if arr.ndim != 2 or arr.shape[0] != arr.shape[1] or arr.shape[0] == 0:
        raise ValueError(f"{name} must be a non-empty square 2-D array, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got non-finite entries")
    return [[Fraction(float(x)) for x in row] for row in arr.tolist()]


def _arrow_schur_complement(F: list[list[Fraction]]) -> Fraction | None:
    """``d_rr - sum_j d_rj^2 / d_jj`` when ``F`` is an arrow matrix with non-zero head."""
    n = len(F)
    r = n - 1
    for i in range(r):
        for j in range(r):
            if i != j and F[i][j] != 0:
                return None
        if F[i][i] == 0:
            return None
    return F[r][r] - sum((F[r][j] * F[r][j] / F[j][j] for j in range(r)), Fraction(0))


def certify_pd_exact(D: Any) -> tuple[bool, dict[str, Any]]:
    """Certify positive definiteness of a float matrix exactly.

    Every entry is converted to its exact binary value (``Fraction(float)``),
    symmetry is checked exactly and a Gaussian elimination without pivoting is
    run in rational arithmetic; the matrix is PD iff it is symmetric and every
    pivot is positive. No solver or floating-point rounding is involved.

    Parameters
    ----------
    D : array_like
        Square 2-D array of finite floats.

    Returns
    -------
    tuple of (bool, dict)
        ``(is_pd, info)``; ``info`` has ``method``
        (``"exact rational Gaussian elimination"``), ``symmetric`` (bool),
        ``pivots`` (floats, up to and including the first non-positive one),
        ``min_pivot`` (float or None), ``schur_complement`` (float or None:
        ``d_rr - sum_j d_rj^2 / d_jj`` computed exactly for an arrow matrix,
        positive together with the head diagonal iff PD) and ``size``.

    Raises
    ------
    ValueError
        If ``D`` is not a non-empty square 2-D array of finite numbers.
    """
    return _certify_fractions(_to_fractions(D, "D"))


def _certify_fractions(F: list[list[Fraction]]) -> tuple[bool, dict[str, Any]]:
    """:func:`certify_pd_exact` on an exact matrix."""
    n = len(F)
    symmetric = all(F[i][j] == F[j][i] for i in range(n) for j in range(i + 1, n))
    schur = _arrow_schur_complement(F) if symmetric else None
    info: dict[str, Any] = {
        "method": _CERT_METHOD,
        "size": n,
        "symmetric": symmetric,
        "pivots": [],
        "min_pivot": None,
        "schur_complement": None if schur is None else float(schur),
    }
    if not symmetric:
        return False, info
    ok, pivots = _exact_pivots(F)
    info["pivots"] = [float(p) for p in pivots]
    info["min_pivot"] = float(min(pivots))
    info["complete"] = len(pivots) == n
    return ok, info


def _solver_version(solver: str) -> str:
    """Version string of the solver package (``"unknown"`` if not importable)."""
    try:
        if solver.upper() == "CLARABEL":
            import clarabel

            return str(getattr(clarabel, "__version__", "unknown"))
        if solver.upper() == "SCS":
            import scs

            return str(getattr(scs, "__version__", "unknown"))
    except ImportError:  # pragma: no cover - depends on the environment
        return "not installed"
    return "unknown"


def _cvxpy_version() -> str:
    """Installed cvxpy version."""
    import cvxpy as cp

    return str(cp.__version__)


def _solve_problem(problem: Any, solver: str) -> str:
    """Solve a cvxpy problem and return its status string.

    Kept as a module-level function so tests can replace it (monkeypatch) to
    exercise every solver status; a replacement may set the variables'
    ``value`` attributes (``problem.variables()``, named ``"lam"`` and ``"t"``)
    and must return a status string or raise :class:`cvxpy.error.SolverError`.
    """
    problem.solve(solver=solver)
    return str(problem.status)


def _check_eps_bound(eps: Any, bound: Any) -> None:
    """Raise ValueError unless ``0 <= eps < bound`` are finite reals."""
    for nm, v in (("eps", eps), ("bound", bound)):
        if not isinstance(v, numbers.Real) or isinstance(v, bool) or not math.isfinite(v):
            raise ValueError(f"{nm} must be a finite real number, got {v!r}")
    if not 0 <= eps < bound:
        raise ValueError(
            f"eps and bound must satisfy 0 <= eps < bound, got eps={eps!r}, bound={bound!r}"
        )


def _power_of_two_scale(c: np.ndarray) -> float:
    """Power of two ``s`` with ``max|c| / s`` in (0.5, 1] (1.0 for ``c = 0``)."""
    m = float(np.max(np.abs(c)))
    if m == 0.0:
        return 1.0
    return float(2.0 ** math.ceil(math.log2(m)))


def solve_lemma2(
    C: Sequence[float] | np.ndarray,
    eps: float = 1e-6,
    bound: float | None = None,
    solver: str = "CLARABEL",
    g_affine: tuple[Any, Any] | None = None,
) -> Lemma2Solution:
    """Solve a Lemma 2 SDP: the robust certificate, or the one minimizing sup |g| (11).

    Without ``g_affine``: ``max t s.t. D(lambda) - t I >> 0, eps <= lambda_hat
    <= bound``. With ``g_affine = (A, b)`` (g_k = A_k lambda + b_k on samples
    of Omega): ``min t s.t. |A lambda + b| <= t, D(lambda) >> 2 eps I,
    lambda_hat <= 1e6``; ``t`` is then ``max_k |g_k|`` (``criterion_value``).

    The problem is solved for ``C_hat = C / s`` with ``s`` a power of two
    (exact), under the normalization ``eps <= lambda_hat_j <= bound``, and the
    solution is returned in the units of ``C``: ``lambda = s lambda_hat``,
    ``t = s t_hat``. With ``t`` free the problem is feasible by construction.

    Parameters
    ----------
    C : sequence of float
        ``[c_1, ..., c_r]``, finite.
    eps : float, optional
        Lower bound on the normalized ``lambda_hat_j`` (default ``1e-6``).
    bound : float, optional
        Upper bound on the normalized ``lambda_hat_j`` (default ``1 + r``, the
        smallest box containing the analytic certificate lambda_j = 1,
        lambda_r = 1 + sum c_hat_j^2 for every ``|c_hat| <= 1``).
    solver : str, optional
        cvxpy solver name (default ``"CLARABEL"``).
    g_affine : tuple of (array (N, r+1), array (N,)), optional
        Samples of g_i (11) as affine functions of lambda.

    Returns
    -------
    Lemma2Solution
        The point, status, solver information and recomputed residuals. A
        :class:`cvxpy.error.SolverError` is caught and reported as status
        ``"solver_error"`` with the message in ``error``.

    Raises
    ------
    ValueError
        If ``C`` is not a finite non-empty 1-D sequence, or ``eps``/``bound``
        are not finite with ``0 <= eps < bound``.
    """
    import cvxpy as cp

    c = real_vector(C, "C")
    r = c.size
    bound = float(1 + r) if bound is None else bound
    _check_eps_bound(eps, bound)
    sdp = _lemma2_problem(c, eps, bound, g_affine)
    version = _solver_version(solver)
    t0 = time.perf_counter()
    try:
        status = _solve_problem(sdp.problem, solver)
        error = None
    except cp.error.SolverError as exc:
        status = "solver_error"
        error = str(exc) or type(exc).__name__
    elapsed = time.perf_counter() - t0
    point = _PointCheck(None, None, {}) if error is not None else _lemma2_point(sdp, eps)
    _add_iterations(sdp.problem, point.residuals)
    return Lemma2Solution(
        lam=point.lam,
        status=status,
        t_min_eig=point.t,
        solver=solver,
        solver_version=version,
        residuals=point.residuals,
        solve_time=elapsed,
        scale=sdp.scale,
        error=error,
        criterion=_G_CRITERION if g_affine is not None else _ROBUST_CRITERION,
    )


def _add_iterations(problem: Any, residuals: dict[str, Any]) -> None:
    """Add the solver's iteration count (``num_iters``) to ``residuals`` when it is known."""
    stats = getattr(problem, "solver_stats", None)
    iters = getattr(stats, "num_iters", None) if stats is not None else None
    if iters is not None:
        residuals["num_iters"] = int(iters)


@dataclass
class _Lemma2Problem:
    """The cvxpy problem of :func:`solve_lemma2` with what is needed to read its point back.

    ``scale`` is the power of two ``s`` (``C_hat = C / s``), ``sigma`` the
    normalization of the g samples (g criterion only), ``bound`` the box bound
    on ``lambda_hat`` actually imposed.
    """

    problem: Any
    lam: Any
    t: Any
    c_hat: np.ndarray
    scale: float
    bound: float
    g_criterion: bool
    sigma: float = 1.0


@dataclass
class _PointCheck:
    """The solver's point in the units of ``C`` and its recomputed residuals."""

    lam: np.ndarray | None
    t: float | None
    residuals: dict[str, Any]


def _lemma2_problem(c: np.ndarray, eps: float, bound: float,
                    g_affine: tuple[Any, Any] | None) -> _Lemma2Problem:
    """Build the SDP of :func:`solve_lemma2` for ``C_hat = C / s`` (robust or sup |g| criterion)."""
    import cvxpy as cp

    r = c.size
    s = _power_of_two_scale(c)
    c_hat = c / s
    lam = cp.Variable(r + 1, name="lam")
    t = cp.Variable(name="t")
    K = np.zeros((r + 1, r + 1))
    K[r, :r] = c_hat
    K[:r, r] = c_hat
    D_expr = K + cp.diag(lam)
    if g_affine is None:
        constraints = [D_expr - t * np.eye(r + 1) >> 0, lam >= eps, lam <= bound]
        problem = cp.Problem(cp.Maximize(t), constraints)
        return _Lemma2Problem(problem, lam, t, c_hat, s, bound, g_criterion=False)
    A = np.asarray(g_affine[0], dtype=float).reshape(-1, r + 1) * s
    b = np.asarray(g_affine[1], dtype=float).reshape(-1)
    sigma = float(max(np.max(np.abs(A), initial=0.0), np.max(np.abs(b), initial=0.0), 1e-300))
    bound = 1e6
    constraints = [D_expr - (2 * eps / s) * np.eye(r + 1) >> 0, lam <= bound,
                   cp.abs((A / sigma) @ lam + b / sigma) <= t]
    problem = cp.Problem(cp.Minimize(t), constraints)
    return _Lemma2Problem(problem, lam, t, c_hat, s, bound, g_criterion=True, sigma=sigma)


def _lemma2_point(sdp: _Lemma2Problem, eps: float) -> _PointCheck:
    """Read the solver's point back in the units of ``C``; residuals recomputed with numpy."""
    lam_val, t_val = sdp.lam.value, sdp.t.value
    r1 = sdp.c_hat.size + 1
    s = sdp.scale
    if lam_val is None or not np.all(np.isfinite(np.asarray(lam_val, dtype=float))):
        return _PointCheck(None, None, {})
    lh = np.asarray(lam_val, dtype=float).reshape(r1)
    Dh = lemma2_matrix(lh, sdp.c_hat)
    eig_min = float(np.linalg.eigvalsh(Dh)[0])
    th = float(t_val) if t_val is not None else None
    if not sdp.g_criterion:
        residuals = {
            "psd": None if th is None else max(0.0, th - eig_min),
            "lower": max(0.0, float(eps - np.min(lh))),
            "upper": max(0.0, float(np.max(lh) - sdp.bound)),
        }
        return _PointCheck(lh * s, None if th is None else th * s, residuals)
    residuals = {"psd": max(0.0, 2 * eps / s - eig_min),
                 "upper": max(0.0, float(np.max(lh) - sdp.bound))}
    return _PointCheck(lh * s, None if th is None else th * sdp.sigma, residuals)


def _status_names() -> dict[str, str]:
    """cvxpy status constants by name (read from cvxpy, not hard-coded)."""
    import cvxpy.settings as s

    return {
        "OPTIMAL": s.OPTIMAL,
        "OPTIMAL_INACCURATE": s.OPTIMAL_INACCURATE,
        "INFEASIBLE": s.INFEASIBLE,
        "INFEASIBLE_INACCURATE": s.INFEASIBLE_INACCURATE,
        "UNBOUNDED": s.UNBOUNDED,
        "UNBOUNDED_INACCURATE": s.UNBOUNDED_INACCURATE,
        "USER_LIMIT": s.USER_LIMIT,
        "SOLVER_ERROR": s.SOLVER_ERROR,
        "INFEASIBLE_OR_UNBOUNDED": getattr(s, "INFEASIBLE_OR_UNBOUNDED", "infeasible_or_unbounded"),
    }


def _exact_arrow(lam: Sequence[float], cq: Sequence[Fraction]) -> list[list[Fraction]]:
    """The arrow matrix with the exact binary lambdas and the exact decimals of C."""
    r = len(cq)
    F = [[Fraction(0)] * (r + 1) for _ in range(r + 1)]
    for j in range(r + 1):
        F[j][j] = Fraction(float(lam[j]))
    for j in range(r):
        F[r][j] = F[j][r] = cq[j]
    return F


def _analytic_certificate(cq: Sequence[Fraction]) -> dict[str, Any]:
    """lambda_j = 1, lambda_r = 1 + sum c_j^2: Schur complement exactly 1, for every real C."""
    lam = [Fraction(1)] * len(cq) + [1 + sum(c * c for c in cq)]
    F = [row[:] for row in _exact_arrow([0.0] * (len(cq) + 1), cq)]
    for j, v in enumerate(lam):
        F[j][j] = v
    ok, _ = _exact_pivots(F)
    return {"lambda": [float(v) for v in lam], "schur_complement": float(
        _arrow_schur_complement(F)), "positive_definite": ok,
        "note": "D > 0 holds for every real C with this lambda: Lemma 2 does not constrain C"}


def check_lemma2(
    C: Sequence[Any] | np.ndarray,
    subsystem: int | None = None,
    eps: float = 1e-6,
    bound: float | None = None,
    g_affine: tuple[Any, Any] | None = None,
) -> CheckResult:
    """Check Lemma 2 for one subsystem: D > 0 only, by SDP plus an exact certificate.

    Parameters
    ----------
    C : sequence of float or Fraction
        ``[c_1, ..., c_r]`` of the sliding variable (floats read as their
        shortest decimal, equations.md section 10). Any real C: the Hurwitz
        premise is the sliding-polynomial check's business.
    subsystem : int or None, optional
        1-based subsystem index reported in the result.
    eps : float, optional
        Required minimum eigenvalue of the certified ``D`` for a PASS.
        Default 1e-6.
    bound : float, optional
        Normalization ``lambda_hat <= bound`` of the robust criterion (default
        ``1 + r``, see :func:`solve_lemma2`).
    g_affine : tuple (A, b), optional
        Samples of g_i (11) on Omega, ``g = A lambda + b``: lambda then
        minimizes ``max |g|`` over them (see the module docstring).

    Returns
    -------
    CheckResult
        Name ``"lemma2"``. Verdicts by cvxpy status:

        * ``optimal``: PASS (kind ``"proof"``) iff the exact certificate of
          ``D(lambda)`` holds and ``lambda_min(D) > eps``; a failed certificate
          gives UNDECIDED ("solver optimal but certificate failed"), a
          certified ``D`` with ``lambda_min(D) <= eps`` gives UNDECIDED;
        * ``optimal_inaccurate``: certified, but UNDECIDED in every case;
        * ``infeasible``, ``infeasible_inaccurate``, ``unbounded``,
          ``unbounded_inaccurate``, ``infeasible_or_unbounded``,
          ``user_limit``, ``solver_error`` and any unknown status: UNDECIDED
          (the SDP is feasible by construction: a solver failure, never a
          counterexample).

        ``margin`` is ``lambda_min`` of the rebuilt ``D`` (numpy ``eigvalsh``).
        Evidence keys: ``C``, ``C_exact``, ``lambda``, ``criterion``,
        ``criterion_value`` (sup |g| on the samples, g criterion), ``status``,
        ``solver``, ``solver_version``, ``cvxpy_version``, ``min_eigenvalue``,
        ``solver_t``, ``certificate``, ``analytic_certificate``,
        ``solve_time_s``, ``residuals``, ``scale``, ``eps``, ``bound``,
        ``reason``, ``finding`` and, on a solver error, ``error``.

    Raises
    ------
    ValueError
        If ``C`` is empty, not 1-D or not finite, or ``eps``/``bound`` invalid.
    """
    return finish_lemma2(solve_lemma2_stage(C, subsystem, eps, bound, g_affine))


@dataclass
class Lemma2Stage:
    """The SDP stage of :func:`check_lemma2` (cvxpy + Clarabel), before the exact
    certificate: what :func:`finish_lemma2` needs (plain data: it pickles, so that
    ``fsmc verify`` can run this stage in its helper process)."""

    c: np.ndarray
    cq: list[Fraction]
    eps: float
    subsystem: int | None
    evidence: dict[str, Any]
    sol: Lemma2Solution
    #: cvxpy's status names (:func:`_status_names`), read where cvxpy was imported
    statuses: dict[str, str]


def solve_lemma2_stage(C: Sequence[Any] | np.ndarray, subsystem: int | None = None,
                       eps: float = 1e-6, bound: float | None = None,
                       g_affine: tuple[Any, Any] | None = None) -> Lemma2Stage:
    """The first stage of :func:`check_lemma2`: inputs, solver versions and the SDP(s).

    The exact parts (the analytic certificate, the certificate of the solver's point,
    python-flint) are left to :func:`finish_lemma2`; the evidence keeps its key order
    (``analytic_certificate`` is filled in there).
    """
    from verification.polynomials import exact_coefficients

    c = real_vector(C, "C")
    cq = exact_coefficients(C, "C")
    bound = float(1 + c.size) if bound is None else bound
    _check_eps_bound(eps, bound)
    evidence: dict[str, Any] = {
        "C": c.tolist(), "C_exact": [str(q) for q in cq], "lambda": None, "status": None,
        "solver": "CLARABEL", "solver_version": _solver_version("CLARABEL"),
        "cvxpy_version": _cvxpy_version(), "min_eigenvalue": None, "solver_t": None,
        "certificate": None, "solve_time_s": None, "residuals": {}, "eps": eps,
        "bound": bound, "analytic_certificate": None, "finding": FINDING,
    }
    sol = _solve_with_fallback(c, eps, bound, g_affine, evidence)
    return Lemma2Stage(c, list(cq), eps, subsystem, evidence, sol, _status_names())


def finish_lemma2(stage: Lemma2Stage) -> CheckResult:
    """The second stage of :func:`check_lemma2`: the analytic certificate, the exact
    certificate of the solver's point and the verdict (no cvxpy import: the status names
    come with the stage)."""
    c, cq, eps, evidence = stage.c, stage.cq, stage.eps, stage.evidence
    evidence["analytic_certificate"] = _analytic_certificate(cq)
    cert = _certify_solution(stage.sol, c, cq, eps, evidence, stage.statuses)
    return _lemma2_verdict(stage.sol, cert.certified, cert.min_eig, eps, stage.subsystem,
                           evidence, stage.statuses)


def _solve_with_fallback(c: np.ndarray, eps: float, bound: float,
                         g_affine: tuple[Any, Any] | None, evidence: dict[str, Any]
                         ) -> Lemma2Solution:
    """Solve the Lemma 2 SDP, the sup |g| criterion first when given, else or on failure the
    robust one; record the solver's outcome in ``evidence``.
    """
    sol = solve_lemma2(c, eps=eps, bound=bound, solver="CLARABEL", g_affine=g_affine)
    if g_affine is not None and sol.status != _status_names()["OPTIMAL"]:
        evidence["criterion_fallback"] = (f"the sup |g| SDP ended with status {sol.status!r}; "
                                          "lambda from the robust criterion instead")
        g_affine = None
        sol = solve_lemma2(c, eps=eps, bound=bound, solver="CLARABEL")
    evidence.update({
        "status": sol.status, "solver": sol.solver, "solver_version": sol.solver_version,
        "solver_t": sol.t_min_eig, "solve_time_s": sol.solve_time,
        "residuals": sol.residuals, "scale": sol.scale, "criterion": sol.criterion,
    })
    if g_affine is not None:
        evidence["criterion_value"] = sol.t_min_eig
        evidence["criterion_samples"] = int(np.asarray(g_affine[1]).size)
    if sol.error is not None:
        evidence["error"] = sol.error
    return sol


@dataclass
class _Certified:
    """Outcome of the exact certificate of the solver's point.

    ``min_eig`` is ``lambda_min`` of the rebuilt ``D`` (None without a point).
    """

    certified: bool
    min_eig: float | None


def _certify_solution(sol: Lemma2Solution, c: np.ndarray, cq: Sequence[Fraction], eps: float,
                      evidence: dict[str, Any], st: dict[str, str]) -> _Certified:
    """Certify ``D(lambda)`` of the solver's point exactly (repairing lambda_r at the boundary
    for the sup |g| criterion); record it in ``evidence``.
    """
    if sol.lam is None:
        return _Certified(False, None)
    lam = [float(x) for x in sol.lam]
    certified, cert = _certify_fractions(_exact_arrow(lam, cq))
    g_used = sol.criterion == _G_CRITERION
    if not certified and g_used and sol.status == st["OPTIMAL"]:
        lam, certified, cert = _repair(lam, cq, eps)
    evidence["lambda"] = lam
    min_eig = float(np.linalg.eigvalsh(lemma2_matrix(lam, c))[0])
    evidence["certificate"] = cert
    evidence["min_eigenvalue"] = min_eig
    return _Certified(certified, min_eig)


#: The finding on Lemma 2, stated in the evidence and the paper-claims table.
FINDING = ("D_i > 0 is feasible for every real C_i (lambda_j = 1, lambda_r = 1 + sum c_j^2 give "
           "Schur complement 1): the Hurwitz premise of Lemma 2 is unnecessary and the lemma "
           "does not constrain the design; only the choice of lambda matters (it enters g_i "
           "(11) and so Lemma 1)")


def _repair(lam: list[float], cq: Sequence[Fraction], eps: float
            ) -> tuple[list[float], bool, dict[str, Any]]:
    """Raise lambda_r just enough for an exact certificate (solver tolerance at the boundary)."""
    r = len(cq)
    need = float(sum(Fraction(c) ** 2 / Fraction(lam[j]) for j, c in enumerate(cq))
                 if all(v > 0 for v in lam[:r]) else 0)
    lam = list(lam)
    lam[r] = max(lam[r], need * (1 + 1e-9) + 2 * eps)
    ok, cert = _certify_fractions(_exact_arrow(lam, cq))
    cert["repaired"] = "lambda_r raised to sum c_j^2 / lambda_j (1 + 1e-9) + 2 eps"
    return lam, ok, cert


def _lemma2_verdict(sol: Lemma2Solution, certified: bool, min_eig: float | None, eps: float,
                    subsystem: int | None, evidence: dict[str, Any], st: dict[str, str]
                    ) -> CheckResult:
    """The verdict of :func:`check_lemma2` from the solver status and the certificate
    (``st``: cvxpy's status names, :func:`_status_names`)."""
    title = "Lemma 2: D positive definite"

    def _result(verdict: Verdict, kind: str, reason: str, message: str) -> CheckResult:
        evidence["reason"] = reason
        return CheckResult(name="lemma2", title=title, verdict=verdict, subsystem=subsystem,
                           margin=min_eig, tolerance=eps, kind=kind, message=message,
                           evidence=evidence)

    status = sol.status
    if status == st["OPTIMAL"]:
        if sol.lam is None:
            return _result(Verdict.UNDECIDED, "numerical", "solver optimal but returned no point",
                           "solver reported optimal without a solution vector")
        if not certified:
            return _result(Verdict.UNDECIDED, "numerical",
                           "solver optimal but certificate failed",
                           f"solver optimal but the exact certificate of D(lambda) failed "
                           f"(lambda_min(D) = {min_eig:.6g})")
        if not min_eig > eps:
            return _result(Verdict.UNDECIDED, "proof", "certified PD but min eigenvalue <= eps",
                           f"D(lambda) is exactly PD but lambda_min(D) = {min_eig:.6g} <= "
                           f"eps = {eps:g}")
        how = (f"lambda minimizes sup |g| = {sol.t_min_eig:.4g} on the Omega samples"
               if evidence.get("criterion_value") is not None
               else f"lambda = most robust certificate with lambda_hat <= {evidence['bound']:g}")
        return _result(Verdict.PASS, "proof", "solver optimal, certificate exact",
                       f"D(lambda) PD, certified exactly; lambda_min(D) = {min_eig:.6g}; {how}; "
                       f"D > 0 holds for every real C (not a condition on the design)")
    if status == st["OPTIMAL_INACCURATE"]:
        cert_txt = "holds" if certified else ("fails" if sol.lam is not None else "unavailable")
        return _result(Verdict.UNDECIDED, "numerical", f"solver inaccurate, certificate {cert_txt}",
                       f"solver status optimal_inaccurate (never a PASS); exact certificate "
                       f"{cert_txt}")
    if status in (st["INFEASIBLE"], st["INFEASIBLE_INACCURATE"], st["INFEASIBLE_OR_UNBOUNDED"]):
        return _result(Verdict.UNDECIDED, "numerical", f"solver reported {status}",
                       f"solver reported {status}, but the SDP is feasible by construction: "
                       "a solver failure, not a counterexample")
    if status in (st["UNBOUNDED"], st["UNBOUNDED_INACCURATE"]):
        return _result(Verdict.UNDECIDED, "numerical", f"solver reported {status}",
                       f"solver reported {status}, impossible with the box bound on lambda")
    if status == st["USER_LIMIT"]:
        return _result(Verdict.UNDECIDED, "numerical", "solver stopped at a user limit",
                       "solver stopped at an iteration/time limit (user_limit)")
    if status == st["SOLVER_ERROR"]:
        return _result(Verdict.UNDECIDED, "numerical", "solver error",
                       f"solver error: {sol.error or 'no message'}")
    return _result(Verdict.UNDECIDED, "numerical", f"unknown solver status {status!r}",
                   f"unknown solver status {status!r}")
