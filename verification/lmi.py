"""Lemma 2 of the paper: the arrow-matrix LMI, solved by SDP and certified exactly.

Lemma 2 (``design/equations.md`` section 5): for ``C_i = [c_{i,1}, ..., c_{i,r_i}]``
with ``c_{i,j} > 0`` find ``lambda_{i,0..r_i} > 0`` such that the
``(r_i+1) x (r_i+1)`` arrow matrix

.. code-block:: text

    D_i = [ diag(lambda_0, ..., lambda_{r_i-1})   C_i'         ]
          [ C_i                                   lambda_{r_i} ]

is symmetric positive definite. The lambdas certify the Lyapunov function
(19); they do not enter the control law (15).

The SDP ``maximize t s.t. D(lambda) - t I >> 0, eps <= lambda_hat <= bound`` is
solved with cvxpy/Clarabel on ``C / s`` (``s`` a power of two, so the scaling is
exact; ``D(s lambda_hat, C) = s D(lambda_hat, C / s)``). The solver is never
trusted: the returned ``lambda`` is re-checked by :func:`certify_pd_exact`, an
exact rational Gaussian elimination of ``D`` that does not depend on the solver.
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
    "Lemma2Solution",
    "lemma2_matrix",
    "solve_lemma2",
    "certify_pd_exact",
    "check_lemma2",
]

_CERT_METHOD = "exact rational Gaussian elimination"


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
        The solver's optimal ``t`` (a claimed lower bound on the minimum
        eigenvalue of ``D``), in the units of the given ``C``.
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
    (they are the ratios of consecutive leading principal minors).
    """
    n = len(F)
    A = [row[:] for row in F]
    pivots: list[Fraction] = []
    for k in range(n):
        p = A[k][k]
        pivots.append(p)
        if p <= 0:
            return False, pivots
        for i in range(k + 1, n):
            if A[i][k] == 0:
                continue
            f = A[i][k] / p
            row_k = A[k]
            row_i = A[i]
            for j in range(k + 1, n):
                if row_k[j] != 0:
                    row_i[j] -= f * row_k[j]
            row_i[k] = Fraction(0)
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
    F = _to_fractions(D, "D")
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
    bound: float = 1e3,
    solver: str = "CLARABEL",
) -> Lemma2Solution:
    """Solve the Lemma 2 SDP ``max t s.t. D(lambda) - t I >> 0``.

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
        Upper bound on the normalized ``lambda_hat_j`` (default ``1e3``).
    solver : str, optional
        cvxpy solver name (default ``"CLARABEL"``).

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
    _check_eps_bound(eps, bound)
    r = c.size
    s = _power_of_two_scale(c)
    c_hat = c / s
    lam = cp.Variable(r + 1, name="lam")
    t = cp.Variable(name="t")
    K = np.zeros((r + 1, r + 1))
    K[r, :r] = c_hat
    K[:r, r] = c_hat
    D_expr = K + cp.diag(lam)
    constraints = [D_expr - t * np.eye(r + 1) >> 0, lam >= eps, lam <= bound]
    problem = cp.Problem(cp.Maximize(t), constraints)
    version = _solver_version(solver)
    t0 = time.perf_counter()
    try:
        status = _solve_problem(problem, solver)
        error = None
    except cp.error.SolverError as exc:
        status = "solver_error"
        error = str(exc) or type(exc).__name__
    elapsed = time.perf_counter() - t0
    lam_val = None if error is not None else lam.value
    t_val = None if error is not None else t.value
    residuals: dict[str, Any] = {}
    lam_out: np.ndarray | None = None
    t_out: float | None = None
    if lam_val is not None and np.all(np.isfinite(np.asarray(lam_val, dtype=float))):
        lh = np.asarray(lam_val, dtype=float).reshape(r + 1)
        lam_out = lh * s
        Dh = lemma2_matrix(lh, c_hat)
        eig_min = float(np.linalg.eigvalsh(Dh)[0])
        th = float(t_val) if t_val is not None else None
        residuals = {
            "psd": None if th is None else max(0.0, th - eig_min),
            "lower": max(0.0, float(eps - np.min(lh))),
            "upper": max(0.0, float(np.max(lh) - bound)),
        }
        t_out = None if th is None else th * s
    stats = getattr(problem, "solver_stats", None)
    iters = getattr(stats, "num_iters", None) if stats is not None else None
    if iters is not None:
        residuals["num_iters"] = int(iters)
    return Lemma2Solution(
        lam=lam_out,
        status=status,
        t_min_eig=t_out,
        solver=solver,
        solver_version=version,
        residuals=residuals,
        solve_time=elapsed,
        scale=s,
        error=error,
    )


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


def check_lemma2(
    C: Sequence[float] | np.ndarray,
    subsystem: int | None = None,
    eps: float = 1e-6,
    bound: float = 1e3,
) -> CheckResult:
    """Check Lemma 2 for one subsystem: an SDP solve plus an exact certificate.

    Parameters
    ----------
    C : sequence of float
        ``[c_1, ..., c_r]`` of the sliding variable.
    subsystem : int or None, optional
        1-based subsystem index reported in the result.
    eps : float, optional
        Required minimum eigenvalue of the certified ``D`` for a PASS (also
        the lower bound of the normalized lambdas in the SDP). Default 1e-6.
    bound : float, optional
        Upper bound of the normalized lambdas in the SDP. Default 1e3.

    Returns
    -------
    CheckResult
        Name ``"lemma2"``. Verdicts by cvxpy status:

        * any ``c_j <= 0``: FAIL (Lemma 2 presumes ``c_j > 0``), no solve;
        * ``optimal``: PASS (kind ``"proof"``) iff the exact certificate of
          ``D(lambda)`` holds and ``lambda_min(D) > eps``; a failed certificate
          gives UNDECIDED ("solver optimal but certificate failed"), a
          certified ``D`` with ``lambda_min(D) <= eps`` gives UNDECIDED;
        * ``optimal_inaccurate``: certified, but UNDECIDED in every case
          (an inaccurate solve is never a PASS; the certificate is evidence);
        * ``infeasible``, ``infeasible_inaccurate``, ``unbounded``,
          ``unbounded_inaccurate``, ``infeasible_or_unbounded``,
          ``user_limit``, ``solver_error`` and any unknown status: UNDECIDED.
          (The SDP is feasible by construction -- ``t`` is free -- and Lemma 2
          holds for every ``C`` with ``lambda_r`` large, so a solver
          "infeasible" is a solver failure, never a counterexample.)

        ``margin`` is ``lambda_min`` of the rebuilt ``D`` (numpy ``eigvalsh``),
        not the solver's ``t``; None when there is no point. Evidence keys:
        ``C``, ``lambda``, ``status``, ``solver``, ``solver_version``,
        ``cvxpy_version``, ``min_eigenvalue``, ``solver_t``, ``certificate``
        (from :func:`certify_pd_exact`, or None), ``solve_time_s``,
        ``residuals``, ``scale``, ``eps``, ``bound``, ``reason`` and, on a solver
        error, ``error``; on the positivity pre-check ``nonpositive_indices``.

    Raises
    ------
    ValueError
        If ``C`` is empty, not 1-D or not finite, or ``eps``/``bound`` invalid.
    """
    c = real_vector(C, "C")
    _check_eps_bound(eps, bound)
    title = "Lemma 2: D positive definite"
    evidence: dict[str, Any] = {
        "C": c.tolist(),
        "lambda": None,
        "status": None,
        "solver": "CLARABEL",
        "solver_version": _solver_version("CLARABEL"),
        "cvxpy_version": _cvxpy_version(),
        "min_eigenvalue": None,
        "solver_t": None,
        "certificate": None,
        "solve_time_s": None,
        "residuals": {},
        "eps": eps,
        "bound": bound,
    }
    bad = [int(j) + 1 for j in np.flatnonzero(c <= 0)]
    if bad:
        evidence["nonpositive_indices"] = bad
        evidence["reason"] = "precondition c_j > 0 violated"
        return CheckResult(
            name="lemma2",
            title=title,
            verdict=Verdict.FAIL,
            subsystem=subsystem,
            margin=float(np.min(c)),
            tolerance=eps,
            kind="proof",
            message=f"Lemma 2 presumes c_j > 0; c_j <= 0 at j = {bad}",
            evidence=evidence,
        )

    sol = solve_lemma2(c, eps=eps, bound=bound, solver="CLARABEL")
    st = _status_names()
    evidence.update(
        {
            "status": sol.status,
            "solver": sol.solver,
            "solver_version": sol.solver_version,
            "solver_t": sol.t_min_eig,
            "solve_time_s": sol.solve_time,
            "residuals": sol.residuals,
            "scale": sol.scale,
        }
    )
    if sol.error is not None:
        evidence["error"] = sol.error

    certified = False
    min_eig: float | None = None
    if sol.lam is not None:
        evidence["lambda"] = [float(x) for x in sol.lam]
        D = lemma2_matrix(sol.lam, c)
        min_eig = float(np.linalg.eigvalsh(D)[0])
        certified, cert = certify_pd_exact(D)
        evidence["certificate"] = cert
        evidence["min_eigenvalue"] = min_eig

    def _result(verdict: Verdict, kind: str, reason: str, message: str) -> CheckResult:
        evidence["reason"] = reason
        return CheckResult(
            name="lemma2",
            title=title,
            verdict=verdict,
            subsystem=subsystem,
            margin=min_eig,
            tolerance=eps,
            kind=kind,
            message=message,
            evidence=evidence,
        )

    status = sol.status
    if status == st["OPTIMAL"]:
        if sol.lam is None:
            return _result(
                Verdict.UNDECIDED,
                "numerical",
                "solver optimal but returned no point",
                "solver reported optimal without a solution vector",
            )
        if not certified:
            return _result(
                Verdict.UNDECIDED,
                "numerical",
                "solver optimal but certificate failed",
                f"solver optimal but the exact certificate of D(lambda) failed "
                f"(lambda_min(D) = {min_eig:.6g})",
            )
        if not min_eig > eps:
            return _result(
                Verdict.UNDECIDED,
                "proof",
                "certified PD but min eigenvalue <= eps",
                f"D(lambda) is exactly PD but lambda_min(D) = {min_eig:.6g} <= eps = {eps:g}",
            )
        return _result(
            Verdict.PASS,
            "proof",
            "solver optimal, certificate exact",
            f"D(lambda) PD, certified exactly; lambda_min(D) = {min_eig:.6g}",
        )
    if status == st["OPTIMAL_INACCURATE"]:
        cert_txt = "holds" if certified else ("fails" if sol.lam is not None else "unavailable")
        return _result(
            Verdict.UNDECIDED,
            "numerical",
            f"solver inaccurate, certificate {cert_txt}",
            f"solver status optimal_inaccurate (never a PASS); exact certificate {cert_txt}",
        )
    if status in (st["INFEASIBLE"], st["INFEASIBLE_INACCURATE"], st["INFEASIBLE_OR_UNBOUNDED"]):
        return _result(
            Verdict.UNDECIDED,
            "numerical",
            f"solver reported {status}",
            f"solver reported {status}, but the SDP is feasible by construction "
            "(t is free): a solver failure, not a counterexample",
        )
    if status in (st["UNBOUNDED"], st["UNBOUNDED_INACCURATE"]):
        return _result(
            Verdict.UNDECIDED,
            "numerical",
            f"solver reported {status}",
            f"solver reported {status}, impossible with the box bound on lambda",
        )
    if status == st["USER_LIMIT"]:
        return _result(
            Verdict.UNDECIDED,
            "numerical",
            "solver stopped at a user limit",
            "solver stopped at an iteration/time limit (user_limit)",
        )
    if status == st["SOLVER_ERROR"]:
        return _result(
            Verdict.UNDECIDED,
            "numerical",
            "solver error",
            f"solver error: {sol.error or 'no message'}",
        )
    return _result(
        Verdict.UNDECIDED,
        "numerical",
        f"unknown solver status {status!r}",
        f"unknown solver status {status!r}",
    )
