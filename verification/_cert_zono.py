"""Zonotope enclosure of the deviation from the centre trajectory (box certificate).

docs/certificate.md, section 2 (box X0). For a sub-box B of X0 with centre c the state of
the closed loop (the SX graph of :func:`fsmc_sym.model.loop.closed_loop_step`) from x0 in B
is written ``w_k(x0) = w_k(c) + e_k`` with the deviation in the zonotope

    e_k in A_k delta + G_k gamma,    delta in [-1, 1]^n,  gamma in [-1, 1]^g,

``A_k`` a float matrix (the float sensitivity dw_k/dx0 times the half-widths) and ``G_k``
float generators of the remainder. One step uses an interval Jacobian ``[Jm +- Jr]`` of
F over the tube box ``T_k = U_k + hull(e_k)`` (U_k the arb enclosure of w_k(c), both
readings): by the Clarke mean-value theorem ``e_{k+1} = M e_k`` for some M in
``[Jm +- Jr]``, so

    e_{k+1} in fl(Jm A_k) delta + fl(Jm G_k) gamma + [-s, s],
    s = Jr |e_k|_bound + |fl(Jm A_k) - Jm A_k| 1 + |fl(Jm G_k) - Jm G_k| 1,

and ``[-s, s]`` is appended as the generators diag(s). The generators are propagated by the
point matrix Jm (no wrapping); the remainder s is second order (Jr is of the order of
the tube width) plus rounding. To bound their number, the smallest generators beyond
``max_gen`` are replaced by their interval hull (Girard's reduction: the box
``diag(sum |g|)`` contains the zonotope they span). The float matrix products carry
rigorous error bounds (``_mm_err``: ``|fl(AB) - AB| <= gamma_{n+2} |A||B| + n eta``,
doubled to cover the rounding of the bound itself; Higham, Accuracy and Stability of
Numerical Algorithms, 2nd ed., section 3.5).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._cert_arb import flint_module

__all__ = ["Deviation", "deviation_init", "deviation_step", "deviation_bound", "arb_midrad",
           "tube_balls", "piece_balls", "jacobian_midrad"]

_U = 2.0 ** -53          # unit roundoff of binary64
_ETA = 2.0 ** -1022      # underflow allowance per product (generous)


def _up(x: np.ndarray, terms: int = 4) -> np.ndarray:
    """An upper bound of a nonnegative float expression of ``terms`` roundings."""
    return x * (1.0 + 2 * (terms + 2) * _U) + _ETA


def _mm_err(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """A rigorous bound of |fl(a @ b) - a @ b| (a-priori bound, doubled)."""
    n = a.shape[1] if a.ndim == 2 else a.shape[0]
    g = 2.0 * (n + 2) * _U / (1.0 - (n + 2) * _U)
    return _up(g * (np.abs(a) @ np.abs(b)), n) + n * _ETA


def _mm_up(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """An upper bound of a @ b for nonnegative a, b."""
    return _up(a @ b, a.shape[-1]) + _mm_err(a, b)


@dataclass
class Deviation:
    """The deviation set ``A delta + G gamma`` (delta, gamma in unit boxes)."""

    A: np.ndarray
    G: np.ndarray

    def bound(self) -> np.ndarray:
        """Componentwise upper bound of |e| over the set."""
        return deviation_bound(self)


def deviation_init(nw: int, half_widths: np.ndarray) -> Deviation:
    """e_0 = x0 - c in [-h, h] (x entries), 0 elsewhere: A_0 = [diag(h); 0], G_0 empty."""
    n = len(half_widths)
    A = np.zeros((nw, n))
    A[np.arange(n), np.arange(n)] = half_widths
    return Deviation(A, np.zeros((nw, 0)))


def _rowsum_up(M: np.ndarray) -> np.ndarray:
    """Upper bound of |M| 1 (row sums of absolute values)."""
    if M.shape[1] == 0:
        return np.zeros(M.shape[0])
    return _mm_up(np.abs(M), np.ones(M.shape[1]))


def deviation_bound(dev: Deviation) -> np.ndarray:
    """Upper bound of |A delta + G gamma| componentwise."""
    return _up(_rowsum_up(dev.A) + _rowsum_up(dev.G), 1)


def arb_midrad(vals) -> tuple[np.ndarray, np.ndarray]:
    """Float mid-rad enclosure of arb balls (None = 0): every real in a ball is in m +- r.

    ``float(a.mid())`` is within u |mid| of the exact midpoint (round to nearest) and
    ``float(a.rad())`` within u rad of the radius, so ``r = rad (1 + 4u) + 2u |m| + eta``.
    """
    m = np.array([0.0 if a is None else float(a.mid()) for a in vals])
    rad = np.array([0.0 if a is None else float(a.rad()) for a in vals])
    if not (np.isfinite(m).all() and np.isfinite(rad).all()):
        return m, np.full(len(vals), np.inf)
    return m, rad * (1.0 + 4 * _U) + 2 * _U * np.abs(m) + _ETA


def tube_balls(centre, dev: Deviation) -> list:
    """arb balls of the tube ``U_k + [-|e|, |e|]`` (centre: the arb enclosure of w_k(c))."""
    fl = flint_module()
    b = dev.bound()
    return [c + fl.arb(0, float(bi)) if bi > 0 else c for c, bi in zip(centre, b, strict=True)]


def piece_balls(centre, dev: Deviation, plo: np.ndarray, phi: np.ndarray) -> list:
    """arb balls containing ``U + A delta + G gamma`` for delta in the box [plo, phi].

    ``A delta = A dc + A diag(hw) delta'`` (dc, hw the float midpoint and half-width of the
    piece, |delta'| <= 1; dc and hw are exact dyadic halves of the bisection).
    """
    fl = flint_module()
    dc = 0.5 * (plo + phi)
    hw = 0.5 * (phi - plo)
    v = dev.A @ dc
    rad = _up(_mm_up(np.abs(dev.A), hw) + _rowsum_up(dev.G) + _mm_err(dev.A, dc), 2)
    return [c + fl.arb(float(vi), float(ri)) for c, vi, ri in zip(centre, v, rad, strict=True)]


def jacobian_midrad(tans: list, nw: int) -> tuple[np.ndarray, np.ndarray]:
    """Float mid-rad interval Jacobian from the arb forward tangents (rows: outputs)."""
    Jm, Jr = np.zeros((nw, nw)), np.zeros((nw, nw))
    for i in range(nw):
        t = tans[i]
        if t is not None:
            Jm[i], Jr[i] = arb_midrad(t)
    return Jm, Jr


def _reduce(G: np.ndarray, max_gen: int) -> np.ndarray:
    """Girard's reduction: keep the ``max_gen - nw`` largest generators, box the rest."""
    nw, g = G.shape
    if g <= max_gen:
        return G
    keep = max_gen - nw
    size = np.sum(np.abs(G), axis=0) - np.max(np.abs(G), axis=0)   # far from axis-aligned
    order = np.argsort(-size, kind="stable")
    box = _rowsum_up(G[:, order[keep:]])
    return np.hstack([G[:, order[:keep]], np.diag(box)])


def deviation_step(dev: Deviation, Jm: np.ndarray, Jr: np.ndarray,
                   max_gen: int | None = None) -> Deviation:
    """One step of the deviation zonotope with the interval Jacobian [Jm +- Jr]."""
    nw = Jm.shape[0]
    max_gen = 2 * nw if max_gen is None else max(int(max_gen), nw + 1)
    eb = deviation_bound(dev)
    A1 = Jm @ dev.A
    G1 = Jm @ dev.G
    s = _mm_up(Jr, eb) + _rowsum_up(_mm_err(Jm, dev.A))
    if dev.G.shape[1]:
        s = s + _rowsum_up(_mm_err(Jm, dev.G))
    s = _up(s, 3)
    G1 = _reduce(np.hstack([G1, np.diag(s)]), max_gen)
    return Deviation(A1, G1)
