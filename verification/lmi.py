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

The SDPs are solved with Clarabel on ``C / s`` (``s`` a power of two, so
the scaling is exact; ``D(s lambda_hat, C) = s D(lambda_hat, C / s)``), by default
formulated directly in Clarabel's standard form (``modeller="clarabel"``, no cvxpy
import: :func:`_direct_data`, the PSD cone in Clarabel's scaled svec form) and, as a
named alternative and independent cross-check, modelled with cvxpy
(``modeller="cvxpy"``, which hands the same problem to the same solver with the same
settings). Either way the status is reported in cvxpy's status names
(:data:`CLARABEL_STATUS_MAP`, as cvxpy's own Clarabel interface maps them). The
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
    "STATUS",
    "CLARABEL_STATUS_MAP",
    "MODELLERS",
    "clarabel_status",
]

_CERT_METHOD = "exact rational Gaussian elimination"

#: cvxpy's status strings (``cvxpy.settings``; a test checks they are cvxpy's values), so
#: that the direct path reports what the cvxpy path reports without importing cvxpy.
STATUS = {
    "OPTIMAL": "optimal",
    "OPTIMAL_INACCURATE": "optimal_inaccurate",
    "INFEASIBLE": "infeasible",
    "INFEASIBLE_INACCURATE": "infeasible_inaccurate",
    "UNBOUNDED": "unbounded",
    "UNBOUNDED_INACCURATE": "unbounded_inaccurate",
    "USER_LIMIT": "user_limit",
    "SOLVER_ERROR": "solver_error",
    "INFEASIBLE_OR_UNBOUNDED": "infeasible_or_unbounded",
}

#: Clarabel's statuses (``clarabel.SolverStatus`` names) in cvxpy's status names, as
#: cvxpy's Clarabel interface (``clarabel_conif.py``, ``CLARABEL.STATUS_MAP``) maps them;
#: a name it does not list (``CallbackTerminated``, or a future one) is ``solver_error``
#: there too (its default), see :func:`clarabel_status`.
CLARABEL_STATUS_MAP = {
    "Solved": STATUS["OPTIMAL"],
    "AlmostSolved": STATUS["OPTIMAL_INACCURATE"],
    "PrimalInfeasible": STATUS["INFEASIBLE"],
    "AlmostPrimalInfeasible": STATUS["INFEASIBLE_INACCURATE"],
    "DualInfeasible": STATUS["UNBOUNDED"],
    "AlmostDualInfeasible": STATUS["UNBOUNDED_INACCURATE"],
    "MaxIterations": STATUS["USER_LIMIT"],
    "MaxTime": STATUS["USER_LIMIT"],
    "NumericalError": STATUS["SOLVER_ERROR"],
    "InsufficientProgress": STATUS["SOLVER_ERROR"],
    "Unsolved": STATUS["SOLVER_ERROR"],
    "CallbackTerminated": STATUS["SOLVER_ERROR"],
}

#: The statuses with which cvxpy returns the solver's point (``cvxpy.settings.SOLUTION_PRESENT``).
_SOLUTION_PRESENT = (STATUS["OPTIMAL"], STATUS["OPTIMAL_INACCURATE"], STATUS["USER_LIMIT"])

#: The modellers of :func:`solve_lemma2` and how the evidence names them.
MODELLERS = {"clarabel": "clarabel (direct)", "cvxpy": "cvxpy"}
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
        Wall-clock seconds of the solve (including the modelling).
    scale : float
        Power of two ``s`` the SDP was solved with (``lambda = s lambda_hat``).
    error : str or None
        Error text when the solver raised.
    criterion : str
        Which criterion chose lambda.
    modeller : str
        How the SDP was modelled: ``"clarabel (direct)"`` or ``"cvxpy"``.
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
    modeller: str = MODELLERS["clarabel"]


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
    modeller: str = "clarabel",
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
        cvxpy solver name (default ``"CLARABEL"``); the direct modeller solves
        with Clarabel only.
    g_affine : tuple of (array (N, r+1), array (N,)), optional
        Samples of g_i (11) as affine functions of lambda.
    modeller : {"clarabel", "cvxpy"}, optional
        ``"clarabel"`` (default): the problem written directly in Clarabel's
        standard form (no cvxpy import); ``"cvxpy"``: modelled with cvxpy (the
        independent cross-check). Both solve with Clarabel's default settings.

    Returns
    -------
    Lemma2Solution
        The point, status (cvxpy's status names), solver information and
        recomputed residuals. A solver failure (cvxpy's
        :class:`cvxpy.error.SolverError`, or Clarabel raising or ending with an
        error status) is reported as status ``"solver_error"`` with the message
        in ``error``.

    Raises
    ------
    ValueError
        If ``C`` is not a finite non-empty 1-D sequence, ``eps``/``bound``
        are not finite with ``0 <= eps < bound``, ``modeller`` is unknown, or the
        direct modeller is asked for a solver other than Clarabel.
    """
    c = real_vector(C, "C")
    r = c.size
    bound = float(1 + r) if bound is None else bound
    _check_eps_bound(eps, bound)
    if modeller not in MODELLERS:
        raise ValueError(f"modeller must be one of {sorted(MODELLERS)}, got {modeller!r}")
    if modeller == "clarabel" and solver.upper() != "CLARABEL":
        raise ValueError(f"the direct modeller solves with CLARABEL only, got solver={solver!r}")
    solve = _solve_direct if modeller == "clarabel" else _solve_cvxpy
    version = _solver_version(solver)
    t0 = time.perf_counter()
    scaling, status, x, iters, error = solve(c, eps, bound, g_affine, solver)
    elapsed = time.perf_counter() - t0
    point = (_PointCheck(None, None, {}) if x is None
             else _lemma2_point(scaling, eps, x[:r + 1], x[r + 1]))
    if iters is not None:
        point.residuals["num_iters"] = int(iters)
    return Lemma2Solution(
        lam=point.lam,
        status=status,
        t_min_eig=point.t,
        solver=solver,
        solver_version=version,
        residuals=point.residuals,
        solve_time=elapsed,
        scale=scaling.scale,
        error=error,
        criterion=_G_CRITERION if g_affine is not None else _ROBUST_CRITERION,
        modeller=MODELLERS[modeller],
    )


#: What a modeller returns: the scaling, the status (cvxpy's names), the point
#: ``[lambda_hat, t_hat]`` or None, the iteration count or None, the error text or None.
_Solved = tuple[Any, str, "np.ndarray | None", "int | None", "str | None"]


def _solve_cvxpy(c: np.ndarray, eps: float, bound: float, g_affine: tuple[Any, Any] | None,
                 solver: str) -> _Solved:
    """The cvxpy modeller of :func:`solve_lemma2` (the SDP through :func:`_solve_problem`)."""
    import cvxpy as cp

    sdp = _lemma2_problem(c, eps, bound, g_affine)
    try:
        status = _solve_problem(sdp.problem, solver)
        error = None
    except cp.error.SolverError as exc:
        status = STATUS["SOLVER_ERROR"]
        error = str(exc) or type(exc).__name__
    x = None
    if error is None and sdp.lam.value is not None:
        t_val = np.nan if sdp.t.value is None else float(sdp.t.value)
        x = np.append(np.asarray(sdp.lam.value, dtype=float).reshape(c.size + 1), t_val)
    stats = getattr(sdp.problem, "solver_stats", None)
    iters = getattr(stats, "num_iters", None) if stats is not None else None
    return sdp.scaling, status, x, iters, error


def clarabel_status(name: str) -> str:
    """cvxpy's status name for the Clarabel status ``name`` (``str(clarabel.SolverStatus.X)``),
    as cvxpy's Clarabel interface maps it: an unlisted name is ``"solver_error"``."""
    return CLARABEL_STATUS_MAP.get(name, STATUS["SOLVER_ERROR"])


def _solve_direct(c: np.ndarray, eps: float, bound: float, g_affine: tuple[Any, Any] | None,
                  solver: str) -> _Solved:
    """The direct modeller of :func:`solve_lemma2`: Clarabel's standard form, no cvxpy."""
    scaling, data = _direct_data(c, eps, bound, g_affine)
    try:
        name, x, iters = _clarabel_solve(*data)
    except Exception as exc:        # Clarabel raised (bad data, a panic): a solver failure
        return scaling, STATUS["SOLVER_ERROR"], None, None, f"{type(exc).__name__}: {exc}"
    status = clarabel_status(name)
    error = (f"Clarabel ended with status {name}" if status == STATUS["SOLVER_ERROR"]
             else None)
    if status not in _SOLUTION_PRESENT or x is None:    # as cvxpy: no point then
        return scaling, status, None, iters, error
    r1 = c.size + 1
    return scaling, status, np.append(x[1:r1 + 1], x[0]), iters, error     # [lambda, t]


def _clarabel_solve(P: Any, q: np.ndarray, A: Any, b: np.ndarray, cones: list[Any]
                    ) -> tuple[str, np.ndarray | None, int | None]:
    """Solve ``min q'x s.t. A x + s = b, s in cones`` with Clarabel, with the settings cvxpy
    passes by default (``clarabel.DefaultSettings()`` with ``verbose = False``).

    Returns the status name (``str(solution.status)``), ``x`` and the iteration count.
    Kept as a module-level function so tests can replace it (monkeypatch) to exercise
    every Clarabel status.
    """
    import clarabel

    settings = clarabel.DefaultSettings()
    settings.verbose = False
    sol = clarabel.DefaultSolver(P, q, A, b, cones, settings).solve()
    x = None if sol.x is None else np.asarray(sol.x, dtype=float)
    return str(sol.status), x, int(sol.iterations)


def _svec_index(i: int, j: int) -> int:
    """Row of entry ``(i, j)``, ``i <= j``, in Clarabel's svec of a symmetric matrix: the upper
    triangle stacked column by column, ``(0,0), (0,1), (1,1), (0,2), ...``."""
    return j * (j + 1) // 2 + i


def _psd_rows(c_hat: np.ndarray, shift: float, t_coef: float
              ) -> tuple[np.ndarray, np.ndarray]:
    """``(A, b)`` of ``svec(K + diag(lambda) - shift I - t_coef t I) = b - A x`` over
    ``x = [t_hat, lambda_hat]``: the PSD cone rows in Clarabel's scaled svec form
    (off-diagonal entries times sqrt(2))."""
    r1 = c_hat.size + 1
    A = np.zeros((r1 * (r1 + 1) // 2, r1 + 1))
    b = np.zeros(A.shape[0])
    for j in range(r1):
        k = _svec_index(j, j)
        A[k, 1 + j] = -1.0
        A[k, 0] = t_coef
        b[k] = -shift
    for i in range(r1 - 1):
        b[_svec_index(i, r1 - 1)] = math.sqrt(2.0) * c_hat[i]
    return A, b


def _direct_data(c: np.ndarray, eps: float, bound: float, g_affine: tuple[Any, Any] | None
                 ) -> tuple[_Scaling, tuple[Any, ...]]:
    """Clarabel's ``(P, q, A, b, cones)`` of the SDP of :func:`solve_lemma2` for
    ``C_hat = C / s`` (``A x + s = b``, ``s`` in the cones: non-negative rows, then the PSD
    triangle of ``D``): the problem of :func:`_lemma2_problem` laid out as cvxpy lays it
    out for Clarabel (its variable and row order), so that both modellers hand Clarabel
    the same data.

    Robust criterion, ``x = [t_hat, lambda_hat_0..r]``: rows ``lambda_hat >= eps``,
    ``lambda_hat <= bound``, PSD ``D - t I``. sup |g| criterion, ``x = [t_hat,
    lambda_hat_0..r, y_1..N]`` (``y`` bounds ``|g|`` as cvxpy's ``abs`` does): rows
    ``lambda_hat <= 1e6``, ``y - g >= 0``, ``y + g >= 0``, ``t - y >= 0``, PSD
    ``D - 2 eps / s I``.
    """
    import clarabel
    import scipy.sparse as sp

    r1 = c.size + 1
    scaling, G, h = _pose(c, bound, g_affine)
    c_hat, s = scaling.c_hat, scaling.scale
    eye = np.hstack([np.zeros((r1, 1)), np.eye(r1)])        # picks lambda_hat out of x
    if G is None:               # max t: D - t I >> 0, eps <= lambda_hat <= bound
        A_psd, b_psd = _psd_rows(c_hat, 0.0, 1.0)
        A = sp.csc_matrix(np.vstack([-eye, eye, A_psd]))
        b_nn = np.concatenate([np.full(r1, -eps), np.full(r1, bound)])
        q = -np.eye(1, r1 + 1).ravel()
    else:                       # min t: |A lambda + b| <= t, D >> 2 eps I, lambda_hat <= 1e6
        A_psd, b_psd = _psd_rows(c_hat, 2 * eps / s, 0.0)
        A = _g_matrix(eye, G, A_psd)
        n = h.size
        b_nn = np.concatenate([np.full(r1, 1e6), -h, h, np.zeros(n)])
        q = np.eye(1, r1 + 1 + n).ravel()
    A.eliminate_zeros()
    A.sort_indices()
    P = sp.csc_matrix((q.size, q.size))
    cones = [clarabel.NonnegativeConeT(b_nn.size), clarabel.PSDTriangleConeT(r1)]
    return scaling, (P, q, A, np.concatenate([b_nn, b_psd]), cones)


def _g_matrix(eye: np.ndarray, G: np.ndarray, A_psd: np.ndarray) -> Any:
    """The sparse ``A`` of the sup |g| criterion over ``x = [t, lambda, y_1..N]`` (rows:
    ``lambda <= 1e6``, ``y - g >= 0``, ``y + g >= 0``, ``t - y >= 0``, the PSD rows);
    sparse, as the ``N x N`` blocks are identities."""
    import scipy.sparse as sp

    n, r1 = G.shape
    eye_n = sp.identity(n, format="csc")
    t_col = sp.csc_matrix(np.concatenate([np.zeros(r1 + 2 * n), -np.ones(n),
                                          np.zeros(A_psd.shape[0])])[:, None])
    lam = sp.vstack([sp.csc_matrix(eye[:, 1:]), sp.csc_matrix(G), sp.csc_matrix(-G),
                     sp.csc_matrix((n, r1)), sp.csc_matrix(A_psd[:, 1:])], format="csc")
    y = sp.vstack([sp.csc_matrix((r1, n)), -eye_n, -eye_n, eye_n,
                   sp.csc_matrix((A_psd.shape[0], n))], format="csc")
    return sp.hstack([t_col + sp.csc_matrix(np.concatenate(
        [np.zeros(r1 + 3 * n), A_psd[:, 0]])[:, None]), lam, y], format="csc")


@dataclass
class _Scaling:
    """How the SDP of :func:`solve_lemma2` was posed, to read its point back.

    ``scale`` is the power of two ``s`` (``C_hat = C / s``), ``sigma`` the
    normalization of the g samples (g criterion only), ``bound`` the box bound
    on ``lambda_hat`` actually imposed.
    """

    c_hat: np.ndarray
    scale: float
    bound: float
    g_criterion: bool
    sigma: float = 1.0


@dataclass
class _Lemma2Problem:
    """The cvxpy problem of :func:`solve_lemma2` (``modeller="cvxpy"``), its variables and
    its :class:`_Scaling`."""

    problem: Any
    lam: Any
    t: Any
    scaling: _Scaling


@dataclass
class _PointCheck:
    """The solver's point in the units of ``C`` and its recomputed residuals."""

    lam: np.ndarray | None
    t: float | None
    residuals: dict[str, Any]


def _lemma2_problem(c: np.ndarray, eps: float, bound: float,
                    g_affine: tuple[Any, Any] | None) -> _Lemma2Problem:
    """Build the cvxpy SDP of :func:`solve_lemma2` for ``C_hat = C / s`` (robust or sup |g|
    criterion)."""
    import cvxpy as cp

    r = c.size
    scaling, G, h = _pose(c, bound, g_affine)
    c_hat, s = scaling.c_hat, scaling.scale
    lam = cp.Variable(r + 1, name="lam")
    t = cp.Variable(name="t")
    K = np.zeros((r + 1, r + 1))
    K[r, :r] = c_hat
    K[:r, r] = c_hat
    D_expr = K + cp.diag(lam)
    if G is None:
        constraints = [D_expr - t * np.eye(r + 1) >> 0, lam >= eps, lam <= bound]
        problem = cp.Problem(cp.Maximize(t), constraints)
        return _Lemma2Problem(problem, lam, t, scaling)
    constraints = [D_expr - (2 * eps / s) * np.eye(r + 1) >> 0, lam <= scaling.bound,
                   cp.abs(G @ lam + h) <= t]
    problem = cp.Problem(cp.Minimize(t), constraints)
    return _Lemma2Problem(problem, lam, t, scaling)


def _pose(c: np.ndarray, bound: float, g_affine: tuple[Any, Any] | None
          ) -> tuple[_Scaling, np.ndarray | None, np.ndarray | None]:
    """How both modellers pose the SDP of :func:`solve_lemma2`: ``C_hat = C / s`` (``s`` a
    power of two) and, for the sup |g| criterion, the samples ``(G, h)`` in the units of
    ``lambda_hat`` divided by their largest entry ``sigma`` (the box bound is then 1e6);
    ``(scaling, None, None)`` for the robust criterion."""
    s = _power_of_two_scale(c)
    c_hat = c / s
    if g_affine is None:
        return _Scaling(c_hat, s, bound, g_criterion=False), None, None
    G = np.asarray(g_affine[0], dtype=float).reshape(-1, c.size + 1) * s
    h = np.asarray(g_affine[1], dtype=float).reshape(-1)
    sigma = float(max(np.max(np.abs(G), initial=0.0), np.max(np.abs(h), initial=0.0), 1e-300))
    return _Scaling(c_hat, s, 1e6, g_criterion=True, sigma=sigma), G / sigma, h / sigma


def _lemma2_point(sdp: _Scaling, eps: float, lam_val: Any, t_val: Any) -> _PointCheck:
    """Read the solver's point back in the units of ``C``; residuals recomputed with numpy
    (``t_val`` NaN or None: no ``t``)."""
    r1 = sdp.c_hat.size + 1
    s = sdp.scale
    if lam_val is None or not np.all(np.isfinite(np.asarray(lam_val, dtype=float))):
        return _PointCheck(None, None, {})
    lh = np.asarray(lam_val, dtype=float).reshape(r1)
    Dh = lemma2_matrix(lh, sdp.c_hat)
    eig_min = float(np.linalg.eigvalsh(Dh)[0])
    th = float(t_val) if t_val is not None and math.isfinite(float(t_val)) else None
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
    """cvxpy's status names by constant name (:data:`STATUS`; no cvxpy import)."""
    return dict(STATUS)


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
    modeller: str = "clarabel",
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
    modeller : {"clarabel", "cvxpy"}, optional
        How the SDP is modelled (:func:`solve_lemma2`); default the direct
        Clarabel formulation, which does not import cvxpy.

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
        ``solver``, ``solver_version``, ``modeller`` (``"clarabel (direct)"`` or
        ``"cvxpy"``), ``cvxpy_version`` (None unless cvxpy modelled the SDP), ``min_eigenvalue``,
        ``solver_t``, ``certificate``, ``analytic_certificate``,
        ``solve_time_s``, ``residuals``, ``scale``, ``eps``, ``bound``,
        ``reason``, ``finding`` and, on a solver error, ``error``.

    Raises
    ------
    ValueError
        If ``C`` is empty, not 1-D or not finite, or ``eps``/``bound`` invalid.
    """
    return finish_lemma2(solve_lemma2_stage(C, subsystem, eps, bound, g_affine, modeller))


@dataclass
class Lemma2Stage:
    """The SDP stage of :func:`check_lemma2` (Clarabel), before the exact
    certificate: what :func:`finish_lemma2` needs (plain data: it pickles, so that
    ``fsmc verify`` can run this stage in its helper process)."""

    c: np.ndarray
    cq: list[Fraction]
    eps: float
    subsystem: int | None
    evidence: dict[str, Any]
    sol: Lemma2Solution
    #: cvxpy's status names (:func:`_status_names`)
    statuses: dict[str, str]


def solve_lemma2_stage(C: Sequence[Any] | np.ndarray, subsystem: int | None = None,
                       eps: float = 1e-6, bound: float | None = None,
                       g_affine: tuple[Any, Any] | None = None,
                       modeller: str = "clarabel") -> Lemma2Stage:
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
    if modeller not in MODELLERS:
        raise ValueError(f"modeller must be one of {sorted(MODELLERS)}, got {modeller!r}")
    evidence: dict[str, Any] = {
        "C": c.tolist(), "C_exact": [str(q) for q in cq], "lambda": None, "status": None,
        "solver": "CLARABEL", "solver_version": _solver_version("CLARABEL"),
        "modeller": MODELLERS[modeller],
        "cvxpy_version": _cvxpy_version() if modeller == "cvxpy" else None,
        "min_eigenvalue": None, "solver_t": None,
        "certificate": None, "solve_time_s": None, "residuals": {}, "eps": eps,
        "bound": bound, "analytic_certificate": None, "finding": FINDING,
    }
    sol = _solve_with_fallback(c, eps, bound, g_affine, evidence, modeller)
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
                         g_affine: tuple[Any, Any] | None, evidence: dict[str, Any],
                         modeller: str = "clarabel") -> Lemma2Solution:
    """Solve the Lemma 2 SDP, the sup |g| criterion first when given, else or on failure the
    robust one; record the solver's outcome in ``evidence``.
    """
    sol = solve_lemma2(c, eps=eps, bound=bound, solver="CLARABEL", g_affine=g_affine,
                       modeller=modeller)
    if g_affine is not None and sol.status != _status_names()["OPTIMAL"]:
        evidence["criterion_fallback"] = (f"the sup |g| SDP ended with status {sol.status!r}; "
                                          "lambda from the robust criterion instead")
        g_affine = None
        sol = solve_lemma2(c, eps=eps, bound=bound, solver="CLARABEL", modeller=modeller)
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
