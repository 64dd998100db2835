"""Schur stability of the sliding and reference polynomials.

Two conditions of the paper (numbers as in ``design/equations.md``):

* Sliding manifold, Eqs. (3)-(7) (section 3): for
  ``S_{i,k} = c_{i,1} e_{i,k} + ... + c_{i,r_i} e_{i,k+r_i-1}`` the paper asks
  ``c_{i,j} > 0`` and that ``c_{i,r_i} z^{r_i-1} + ... + c_{i,1}`` be "discrete
  Hurwitz", i.e. Schur stable (every root strictly inside the unit circle).
* Reference model, Eq. (2) (section 2):
  ``ybar_{i,k+r_i} = -sum_j a_{i,j} ybar_{i,k+j} + r_i(k)`` is stable when
  ``z^{r_i} + a_{i,r_i-1} z^{r_i-1} + ... + a_{i,0}`` is Schur stable.

The verdict is decided by the Schur-Cohn recursion in exact rational arithmetic
on the exact decimals of the coefficients (equations.md section 10: a float
coefficient means ``Fraction(repr(c))``, a design file's number the decimal
written there, a :class:`fractions.Fraction` itself), so ``a = [-0.7, -0.3]``
(roots 1 and -0.7) is a FAIL and a root at modulus ``1 - 1e-9`` is a PASS,
whatever the rounding of ``numpy.roots``. ``numpy.roots`` only supplies the
reported margin ``1 - max |root|``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np

from fsmc_sym.base.exact import to_exact
from verification._inputs import real_vector
from verification.result import CheckResult, Verdict

__all__ = ["check_sliding_polynomial", "check_reference_polynomial"]

#: Relative closeness of a float root modulus to 1 below which the numerical
#: margin is flagged as unreliable in the evidence.
_NEAR_BOUNDARY = 1e-9


def _check_tol(tol: Any) -> float:
    """Validate the stability-radius tolerance."""
    try:
        val = float(tol)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"tol must be a real number in [0, 1), got {tol!r}") from exc
    if not math.isfinite(val) or not 0.0 <= val < 1.0:
        raise ValueError(f"tol must be a real number in [0, 1), got {tol!r}")
    return val


def _schur_stable_exact(coeffs: Sequence[float | int | Fraction]) -> bool:
    """Decide Schur stability exactly with the Schur-Cohn recursion.

    Parameters
    ----------
    coeffs : sequence of float, int or Fraction
        Coefficients in *ascending* powers: ``p(z) = coeffs[0] + coeffs[1] z +
        ... + coeffs[n] z^n``. The leading coefficient ``coeffs[-1]`` must be
        non-zero. Floats are read as ``Fraction(repr(c))`` (equations.md section 10).

    Returns
    -------
    bool
        True iff every root of ``p`` lies strictly inside the unit circle (a
        non-zero constant has no roots and is stable).

    Raises
    ------
    ValueError
        If ``coeffs`` is empty, contains a non-finite value or has a zero
        leading coefficient.

    Notes
    -----
    With ``a_0`` the constant and ``a_n`` the leading coefficient: if
    ``|a_0| >= |a_n|`` the product of the roots has modulus ``>= 1`` and ``p``
    is not Schur stable. Otherwise ``p`` is Schur stable iff the degree
    ``n - 1`` polynomial ``(a_n p(z) - a_0 p*(z)) / z`` is, where
    ``p*(z) = z^n p(1/z)`` (Rouche's theorem on the unit circle; a root on the
    circle of ``p`` is also one of ``p*`` and is inherited). Real coefficients
    are assumed. Every operation is exact.
    """
    if len(coeffs) == 0:
        raise ValueError("coeffs must contain at least one coefficient, got an empty sequence")
    poly: list[Fraction] = []
    for j, c in enumerate(coeffs):
        if isinstance(c, float) and not math.isfinite(c):
            raise ValueError(f"coeffs[{j}] must be finite, got {c!r}")
        poly.append(to_exact(c))
    if poly[-1] == 0:
        raise ValueError(f"coeffs[-1] (leading coefficient) must be non-zero, got {coeffs[-1]!r}")
    while len(poly) > 1:
        n = len(poly) - 1
        a0, an = poly[0], poly[n]
        if abs(a0) >= abs(an):
            return False
        # coefficient of z^(j-1) in (a_n p - a_0 p*) / z, j = 1..n
        poly = [an * poly[j] - a0 * poly[n - j] for j in range(1, n + 1)]
        # normalize to keep the rationals small (does not change the roots)
        lead = poly[-1]
        poly = [c / lead for c in poly]
    return True


def _scaled_coeffs(coeffs: Sequence[Any], rho: Fraction) -> list[Fraction]:
    """Exact ascending coefficients of ``p(rho z)``."""
    return [to_exact(c) * rho**j for j, c in enumerate(coeffs)]


def exact_coefficients(values: Any, name: str) -> list[Fraction]:
    """Exact rationals of a coefficient vector (Fractions kept, floats by their repr)."""
    seq = np.asarray(values, dtype=object).reshape(-1).tolist()
    try:
        return [to_exact(v) for v in seq]
    except ValueError as exc:
        raise ValueError(f"{name} must be finite real numbers, got {values!r}") from exc


def _roots_evidence(ascending: np.ndarray) -> tuple[list[list[float]], float | None]:
    """Roots (as ``[re, im]`` pairs) and the maximum modulus via numpy."""
    if ascending.size <= 1:
        return [], None
    roots = np.roots(ascending[::-1])
    pairs = [[float(z.real), float(z.imag)] for z in roots]
    max_mod = float(np.max(np.abs(roots))) if roots.size else None
    return pairs, max_mod


def _stability_decision(ascending: np.ndarray, tol: float, exact: Sequence[Fraction]
                        ) -> tuple[bool, float, dict[str, Any]]:
    """Exact Schur decision (radius ``1 - tol``) plus the numpy margin.

    Returns ``(stable, margin, evidence)`` where ``margin`` is
    ``1 - tol - max|root|`` (``1 - tol`` when there are no roots), set to 0.0
    when its sign disagrees with the exact decision (the float roots are then
    unresolved; the raw value stays in the evidence).
    """
    rho = Fraction(1) - Fraction(tol)
    stable = _schur_stable_exact(_scaled_coeffs(list(exact), rho))
    pairs, max_mod = _roots_evidence(ascending)
    raw_margin = (1.0 - tol) - (0.0 if max_mod is None else max_mod)
    agrees = (raw_margin > 0) == stable
    margin = raw_margin if agrees else 0.0
    near = max_mod is not None and abs(max_mod - (1.0 - tol)) <= _NEAR_BOUNDARY * (1.0 + max_mod)
    evidence: dict[str, Any] = {
        "roots": pairs,
        "max_modulus": max_mod,
        "numeric_margin": raw_margin,
        "numeric_agrees_with_exact": agrees,
        "near_boundary": near,
        "radius": 1.0 - tol,
        "method": (
            "exact Schur-Cohn recursion in rational arithmetic on the exact decimals "
            "(verdict); numpy.roots (margin)"
        ),
        "exact_coefficients": [str(q) for q in exact],
    }
    return stable, margin, evidence


def check_sliding_polynomial(
    C: Sequence[float] | np.ndarray,
    subsystem: int | None = None,
    tol: float = 0.0,
) -> CheckResult:
    """Check the sliding-manifold conditions of Eqs. (3)-(7).

    Parameters
    ----------
    C : sequence of float
        ``[c_1, ..., c_r]`` with ``S_k = c_1 e_k + ... + c_r e_{k+r-1}``.
    subsystem : int or None, optional
        1-based subsystem index reported in the result.
    tol : float, optional
        Required stability margin in modulus: PASS needs every root of
        ``c_r z^{r-1} + ... + c_1`` strictly inside the circle of radius
        ``1 - tol`` (decided exactly). Default 0.0 (the unit circle).

    Returns
    -------
    CheckResult
        Name ``"sliding_polynomial"``, kind ``"proof"``. PASS iff every
        ``c_j > 0`` and the polynomial is Schur stable (radius ``1 - tol``).
        ``margin`` is ``1 - tol - max|root|`` (``1 - tol`` for ``r = 1``); when
        some ``c_j <= 0`` it is ``min(that, min c_j)``, so it is never positive
        for a FAIL. Evidence: ``coefficients``, ``min_coefficient``,
        ``nonpositive_indices`` (1-based ``j`` of ``c_j <= 0``), ``roots``
        (``[re, im]`` pairs), ``max_modulus``, ``numeric_margin``,
        ``numeric_agrees_with_exact``, ``near_boundary``, ``schur_stable_exact``,
        ``radius``, ``method``.

    Raises
    ------
    ValueError
        If ``C`` is empty, not 1-D or not finite, or ``tol`` is not in [0, 1).
    """
    c = real_vector(C, "C")
    cq = exact_coefficients(C, "C")
    tol_v = _check_tol(tol)
    min_c = float(np.min(c))
    bad = [j + 1 for j, q in enumerate(cq) if q <= 0]
    evidence: dict[str, Any] = {
        "coefficients": c.tolist(),
        "min_coefficient": min_c,
        "nonpositive_indices": bad,
    }
    title = "Sliding polynomial: c_j > 0 and Schur stable"
    if cq[-1] == 0:
        # leading coefficient zero: the degree drops; positivity already fails
        evidence.update({"roots": None, "max_modulus": None, "schur_stable_exact": None})
        return CheckResult(
            name="sliding_polynomial",
            title=title,
            verdict=Verdict.FAIL,
            subsystem=subsystem,
            margin=min_c,
            tolerance=tol_v,
            kind="proof",
            message=f"c_{len(c)} = 0 (leading coefficient); the paper requires every c_j > 0",
            evidence=evidence,
        )
    stable, margin, ev = _stability_decision(c, tol_v, cq)
    evidence.update(ev)
    evidence["schur_stable_exact"] = stable
    decided = _sliding_verdict(stable, bad, min_c, tol_v, evidence)
    if bad:
        margin = min(margin, min_c)
    return CheckResult(
        name="sliding_polynomial",
        title=title,
        verdict=decided.verdict,
        subsystem=subsystem,
        margin=float(margin),
        tolerance=tol_v,
        kind="proof",
        message=decided.message,
        evidence=evidence,
    )


@dataclass(frozen=True)
class _Decided:
    """A verdict with its message."""

    verdict: Verdict
    message: str


def _sliding_verdict(stable: bool, bad: list[int], min_c: float, tol_v: float,
                     evidence: dict[str, Any]) -> _Decided:
    """Verdict and message of :func:`check_sliding_polynomial`: FAIL when some c_j <= 0 or the
    polynomial is not Schur stable (exact test), else PASS."""
    if bad:
        msg = f"c_j <= 0 at j = {bad} (min c_j = {min_c:.6g}); the paper requires every c_j > 0"
        if not stable:
            msg += "; the polynomial is also not Schur stable"
        return _Decided(Verdict.FAIL, msg)
    if not stable:
        return _Decided(Verdict.FAIL, (
            f"not Schur stable: max |root| = {evidence['max_modulus']:.12g} "
            f">= {1.0 - tol_v:.12g} (exact test)"
        ))
    if evidence["max_modulus"] is None:
        return _Decided(Verdict.PASS, "r = 1: no roots; c_1 > 0")
    return _Decided(Verdict.PASS, (
        f"every c_j > 0 and Schur stable: max |root| = "
        f"{evidence['max_modulus']:.12g} < {1.0 - tol_v:.12g} (exact test)"
    ))


def check_reference_polynomial(
    a: Sequence[float] | np.ndarray,
    subsystem: int | None = None,
    tol: float = 0.0,
) -> CheckResult:
    """Check Schur stability of the reference model, Eq. (2).

    Parameters
    ----------
    a : sequence of float
        ``[a_0, ..., a_{r-1}]`` of ``ybar_{k+r} = -sum_j a_j ybar_{k+j} + r(k)``;
        the characteristic polynomial is ``z^r + a_{r-1} z^{r-1} + ... + a_0``.
    subsystem : int or None, optional
        1-based subsystem index reported in the result.
    tol : float, optional
        Required stability margin in modulus (roots strictly inside radius
        ``1 - tol``). Default 0.0.

    Returns
    -------
    CheckResult
        Name ``"reference_polynomial"``, kind ``"proof"``. PASS iff the
        characteristic polynomial is Schur stable (exact test). ``margin`` is
        ``1 - tol - max|root|``. Evidence: ``coefficients`` (``a``),
        ``characteristic_polynomial`` (ascending, ``[a_0, ..., a_{r-1}, 1]``),
        ``roots``, ``max_modulus``, ``numeric_margin``,
        ``numeric_agrees_with_exact``, ``near_boundary``, ``schur_stable_exact``,
        ``radius``, ``method``.

    Raises
    ------
    ValueError
        If ``a`` is empty, not 1-D or not finite, or ``tol`` is not in [0, 1).
    """
    av = real_vector(a, "a")
    tol_v = _check_tol(tol)
    ascending = np.concatenate([av, [1.0]])
    aq = [*exact_coefficients(a, "a"), Fraction(1)]
    stable, margin, ev = _stability_decision(ascending, tol_v, aq)
    evidence: dict[str, Any] = {
        "coefficients": av.tolist(),
        "characteristic_polynomial": ascending.tolist(),
    }
    evidence.update(ev)
    evidence["schur_stable_exact"] = stable
    if stable:
        verdict = Verdict.PASS
        msg = (
            f"reference model Schur stable: max |root| = {ev['max_modulus']:.12g} "
            f"< {1.0 - tol_v:.12g} (exact test)"
        )
    else:
        verdict = Verdict.FAIL
        msg = (
            f"reference model not Schur stable: max |root| = {ev['max_modulus']:.12g} "
            f">= {1.0 - tol_v:.12g} (exact test)"
        )
    return CheckResult(
        name="reference_polynomial",
        title="Reference model (2): characteristic polynomial Schur stable",
        verdict=verdict,
        subsystem=subsystem,
        margin=float(margin),
        tolerance=tol_v,
        kind="proof",
        message=msg,
        evidence=evidence,
    )
