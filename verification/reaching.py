"""The discrete-time reaching condition of the law (15): a diagnostic, not a hypothesis.

(16) bounds the switching gain from *below*. This module computes the upper
bound under which the switching term of (15) *alone* contracts S: what the
condition proves is a contraction of the switching term over the whole
boundary layer under an exact equivalent control, at the worst slope
df_i/du_i = bbar_i that Assumption 2 admits. It is neither necessary nor
sufficient for the closed loop to converge: the equivalent control of (15) is
the adaptive DFLS estimate, never exact, and the slope along a trajectory may
be far below bbar_i. Measured by issue 16's campaign of 5,760 designs of the
numerical example: of the 2,040 designs that PASS it, 107 converged (5.2 %),
and 103 of the 210 converging designs FAIL it. The verdict of the closed loop
is the closed-loop certificate's. Derivation (one step, per subsystem i, with
K = k_{i,1} + k_{i,2} bbar_i and w_k the switching term of (15)):

.. code-block:: text

    S_{k+1} = c_1 e_{k+1} + ... + c_{r-1} e_{k+r-1} + c_r e_{k+r}
    e_{k+r} = f_i(x_k, u_k) + d_i(x_k) - ybar_{k+r}
    u_k     = u_eq,k - w_k,      w_k = (eps_h + K |S_k|) sgn(S_k)       (15)

    mean-value theorem in u (Assumption 2): f_i(x, u_eq - w) = f_i(x, u_eq) - b_k w,
    b_k = df_i/du_i at an intermediate point, 0 < b_k <= bbar_i

    =>  S_{k+1} = S*_{k+1} - c_r b_k (eps_h + K |S_k|) sgn(S_k)

where S*_{k+1} is the next sliding variable without the switching term. Even
with an equivalent control that lands exactly on the surface (S*_{k+1} = 0,
the best the other terms of (15) can do),

.. code-block:: text

    |S_{k+1}| = c_r b_k (eps_h + K |S_k|)

which is below |S_k| for large |S_k| only if c_r b_k K < 1; if c_r b_k K >= 1
then, in this idealized step, |S_{k+1}| >= |S_k| + c_r b_k eps_h for every S_k:
the switching term overshoots the surface by more than |S_k|. With b_k = bbar_i
(the worst slope Assumption 2 admits) the switching term contracts |S| for
large |S| iff (sign switching)

.. code-block:: text

    c_r bbar (k1 + k2 bbar) < 1      <=>   k2 < (1 / (c_r bbar) - k1) / bbar

With sat switching (boundary layer phi) the term inside the layer is
``(eps_h + K|S|) S / phi``: its slope ``(eps_h + 2 K |S|) / phi`` runs from
``eps_h / phi`` at S = 0 to ``eps_h / phi + 2K`` at the layer's edge, and
``|S_{k+1}| = c_r b (eps_h + K|S|) |S| / phi`` is below |S| for every
0 < |S| <= phi iff ``c_r b (eps_h / phi + K) < 1`` (worst at the edge);
outside the layer it is the sign case, which the same inequality implies; so
under it |S_{k+1}| <= factor |S_k| for every S_k (idealized step, b <= bbar):

.. code-block:: text

    c_r bbar (eps_h / phi + k1 + k2 bbar) < 1

A c_r <= 0 makes the switching term push S away from the surface. A FAIL says
that this idealized contraction does not hold at the worst admitted slope, not
that the closed loop diverges (S* is not 0 in the real loop, b_k is not bbar);
a PASS says nothing of the real loop's equivalent control. All comparisons are
exact on the design's decimals (equations.md section 10).
For the paper's Sec. 5.1 subsystem 1, c_r bbar K = 1 x 1.4 x (0.8 + 1.6 x 1.4)
= 4.256.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from typing import Any

from fsmc_sym.base.exact import to_exact

from ._exact import subsystem_exact
from .result import CheckResult, Verdict

__all__ = ["ReachingBound", "reaching_bound", "check_reaching_condition", "DERIVATION",
           "FINDING"]

#: The derivation in one paragraph (for reports).
DERIVATION = (
    "S_{k+1} = S*_{k+1} - c_r b_k (eps_h + K|S_k|) sgn(S_k) with K = k1 + k2 bbar and "
    "b_k = df_i/du_i at an intermediate point (mean-value theorem, 0 < b_k <= bbar by "
    "Assumption 2); with an equivalent control landing on the surface (S* = 0), "
    "|S_{k+1}| = c_r b_k (eps_h + K|S_k|), which exceeds |S_k| + c_r b_k eps_h whenever "
    "c_r b_k K >= 1. The switching term alone contracts |S| at the worst slope b = bbar iff "
    "c_r bbar K < 1 (sign); with sat(S/phi) the ratio |S_{k+1}|/|S_k| = "
    "c_r b (eps_h + K|S|)/phi inside the layer (slope of the term from eps_h/phi at S = 0 to "
    "eps_h/phi + 2K at the edge) stays below 1 over the whole layer iff "
    "c_r bbar (eps_h/phi + K) < 1. A diagnostic: the real equivalent control is not exact "
    "and b_k is not bbar, so the condition is neither necessary nor sufficient for "
    "convergence")

#: The finding for the paper-claims table.
FINDING = ("(16) bounds the switching gain only from below; the switching term alone contracts "
           "|S| over the whole boundary layer under an exact equivalent control at df/du = bbar "
           "iff c_r bbar (k1 + k2 bbar) < 1 (sat: c_r bbar (eps_h/phi + k1 + k2 bbar) < 1), an "
           "upper bound the paper does not state. It is a diagnostic, neither necessary nor "
           "sufficient for convergence (issue 16's campaign of 5,760 designs: of the 2,040 "
           "that pass it 107 converged, and 103 of the 210 converging designs fail it)")


@dataclass(frozen=True)
class ReachingBound:
    """The upper bound of the switching gain under which the switching term contracts S.

    Attributes
    ----------
    switching : {"sign", "sat"}
    c_r, bbar, eps_h : Fraction
        Last sliding coefficient, bound of df/du, switching constant.
    boundary_layer : Fraction or None
        phi (sat only).
    K_max : Fraction
        Strict upper bound of K = k1 + k2 bbar: ``1 / (c_r bbar)`` (sign),
        ``1 / (c_r bbar) - eps_h / phi`` (sat); None when c_r <= 0 (no gain works).
    """

    switching: str
    c_r: Fraction
    bbar: Fraction
    eps_h: Fraction
    boundary_layer: Fraction | None
    K_max: Fraction | None

    def k2_max(self, k1: Any) -> Fraction | None:
        """Strict upper bound of k2 for a given k1: ``(K_max - k1) / bbar``."""
        if self.K_max is None:
            return None
        return (self.K_max - to_exact(k1)) / self.bbar

    def ratio(self, k1: Any, k2: Any) -> Fraction:
        """The contraction factor that must be < 1: c_r bbar (K [+ eps_h/phi])."""
        K = to_exact(k1) + to_exact(k2) * self.bbar
        extra = self.eps_h / self.boundary_layer if self.switching == "sat" else Fraction(0)
        return self.c_r * self.bbar * (K + extra)


def reaching_bound(bbar: Any, *, c_r: Any = 1, eps_h: Any = 0, switching: str = "sign",
                   boundary_layer: Any = None) -> ReachingBound:
    """The gain bound under which the switching term alone contracts S (module docstring).

    Parameters
    ----------
    bbar : float or Fraction
        Upper bound of df_i/du_i (> 0).
    c_r : float or Fraction, optional
        Last sliding coefficient c_{i,r_i} (default 1).
    eps_h : float or Fraction, optional
        Switching constant (enters with sat only).
    switching : {"sign", "sat"}
    boundary_layer : float or Fraction, optional
        phi_b (required with sat).

    Returns
    -------
    ReachingBound
        ``K_max`` is the strict upper bound of ``k1 + k2 bbar``; ``k2_max(k1)``.

    Raises
    ------
    ValueError
        On bbar <= 0, an unknown switching, or sat without a positive layer.
    """
    b = to_exact(bbar)
    if b <= 0:
        raise ValueError(f"reaching_bound: bbar must be > 0, got {bbar!r}")
    if switching not in ("sign", "sat"):
        raise ValueError(f"reaching_bound: switching must be 'sign' or 'sat', got {switching!r}")
    cr, eh = to_exact(c_r), to_exact(eps_h)
    phi = None
    if switching == "sat":
        if boundary_layer is None or to_exact(boundary_layer) <= 0:
            raise ValueError(f"reaching_bound: sat switching needs boundary_layer > 0, got "
                             f"{boundary_layer!r}")
        phi = to_exact(boundary_layer)
    if cr <= 0:
        return ReachingBound(switching, cr, b, eh, phi, None)
    kmax = 1 / (cr * b) - (eh / phi if phi is not None else 0)
    return ReachingBound(switching, cr, b, eh, phi, kmax)


def check_reaching_condition(design, b_sup: Any = None) -> list[CheckResult]:
    """The reaching condition per subsystem, as checks named ``reaching_condition``.

    A diagnostic (section "Diagnostics" of the reports), not a hypothesis of
    Theorem 1 and not deciding the verdict: it proves (PASS) or refutes (FAIL)
    that the switching term of (15) alone contracts S over the whole boundary
    layer under an exact equivalent control at df_i/du_i = bbar_i; it is
    neither necessary nor sufficient for convergence (module docstring).

    Parameters
    ----------
    design : fsmc_sym.Design
    b_sup : sequence, optional
        Per subsystem a proved upper bound of df_i/du_i on Omega (e.g. the
        enclosure of the Assumption 2 proof) or None; reported alongside as the
        plant-specific factor (the verdict uses bbar, the bound Assumption 2
        admits).

    Returns
    -------
    list of CheckResult
        kind ``"proof"`` (exact rationals): PASS iff c_r > 0 and the factor
        ``c_r bbar (k1 + k2 bbar)`` (sign) or ``c_r bbar (eps_h/phi + k1 + k2
        bbar)`` (sat) is < 1; margin = 1 - factor. Evidence: ``factor``,
        ``K``, ``K_max``, ``k2_max`` (for the design's k1), ``k2_min_16``
        (the lower bound of (16) with the design's G, for comparison),
        ``compatible_with_16``, ``derivation``, ``finding``.
    """
    out = []
    for i, s in enumerate(design.subsystems, start=1):
        q = subsystem_exact(design, i)
        bl = q["boundary_layer"] if s.switching == "sat" else None
        rb = reaching_bound(q["bbar"], c_r=q["C"][-1], eps_h=q["eps_h"],
                            switching=s.switching, boundary_layer=bl)
        res = _verdict(i, s.switching, q, rb)
        bs = None if b_sup is None or len(b_sup) < i else b_sup[i - 1]
        if bs is not None and rb.K_max is not None:
            res = _with_plant_factor(res, rb, q, to_exact(bs))
        out.append(res)
    return out


def _with_plant_factor(res: CheckResult, rb: ReachingBound, q: dict[str, Any],
                       bs: Fraction) -> CheckResult:
    """Add the factor with the plant's proved sup of df/du instead of bbar."""
    from dataclasses import replace

    extra = rb.eps_h / rb.boundary_layer if rb.switching == "sat" else Fraction(0)
    f = rb.c_r * bs * (q["k1"] + q["k2"] * q["bbar"] + extra)
    ev = res.evidence | {"b_sup_proved": float(bs), "factor_at_b_sup": float(f)}
    note = (f"; with the plant's proved sup df/du = {float(bs):.4g} instead of bbar the factor "
            f"is {float(f):.4g} ({'< 1' if f < 1 else '>= 1'})")
    return replace(res, message=res.message + note, evidence=ev)


def _lower_16(q: dict[str, Any]) -> Fraction | None:
    G = q["G"]
    if isinstance(G, list):
        diag = [row[j] for j, row in enumerate(G)] if G and isinstance(G[0], list) else G
        if G and isinstance(G[0], list) and any(G[r][c] != 0 for r in range(len(G))
                                                for c in range(len(G)) if r != c):
            return None  # full G: see the gain_16 check
        g = min(diag)
    else:
        g = G
    if g <= 0 or not 0 < q["beta"] < 1:
        return None
    return q["alpha"] / (2 * q["beta"]) + q["beta"] / (2 * g)


def _verdict(i: int, switching: str, q: dict[str, Any], rb: ReachingBound) -> CheckResult:
    title = ("Reaching condition: c_r bbar (k1 + k2 bbar) < 1"
             if switching == "sign" else
             "Reaching condition: c_r bbar (eps_h/phi + k1 + k2 bbar) < 1")
    K = q["k1"] + q["k2"] * q["bbar"]
    lower = _lower_16(q)
    ev: dict[str, Any] = {
        "switching": switching, "c_r": float(rb.c_r), "bbar": float(rb.bbar),
        "k1": float(q["k1"]), "k2": float(q["k2"]), "eps_h": float(rb.eps_h),
        "boundary_layer": None if rb.boundary_layer is None else float(rb.boundary_layer),
        "K": float(K), "K_max": None if rb.K_max is None else float(rb.K_max),
        "k2_max": None if rb.K_max is None else float(rb.k2_max(q["k1"])),
        "k2_min_16": None if lower is None else float(lower),
        "derivation": DERIVATION, "finding": FINDING,
        "method": "exact rational arithmetic on the design's decimals",
    }
    if rb.K_max is None:
        return CheckResult("reaching_condition", title, Verdict.FAIL, i, float(rb.c_r), 0.0,
                           "proof", f"c_r = {float(rb.c_r):g} <= 0: the switching term of (15) "
                           f"pushes S_{i} away from the surface", ev)
    factor = rb.ratio(q["k1"], q["k2"])
    margin = 1 - factor
    ev["factor"] = float(factor)
    ev["factor_exact"] = str(factor)
    k2max = rb.k2_max(q["k1"])
    if lower is not None:
        ev["compatible_with_16"] = bool(lower < rb.K_max / rb.bbar)
    if factor < 1:
        msg = (f"c_r bbar {'(eps_h/phi + K)' if switching == 'sat' else 'K'} = "
               f"{float(factor):.6g} < 1: under an exact equivalent control the switching "
               f"term alone contracts |S_{i}| at df/du = bbar (K = k1 + k2 bbar = "
               f"{float(K):.6g}; k2 < {float(k2max):.6g} for k1 = {float(q['k1']):g}); a "
               f"diagnostic, not sufficient for convergence")
        return CheckResult("reaching_condition", title, Verdict.PASS, i, float(margin), 0.0,
                           "proof", msg, ev)
    msg = (f"c_r bbar {'(eps_h/phi + K)' if switching == 'sat' else 'K'} = {float(factor):.6g} "
           f">= 1: under an exact equivalent control the switching term alone does not "
           f"contract |S_{i}| at df/du = bbar (that needs k2 < {float(k2max):.6g} for k1 = "
           f"{float(q['k1']):g}, got k2 = {float(q['k2']):g}); a diagnostic, not necessary "
           f"for convergence")
    if lower is not None and not lower < rb.K_max / rb.bbar:
        msg += (f"; incompatible with (16) for these alpha, beta, G: (16) needs k2 > "
                f"{float(lower):.6g} >= {float(rb.K_max / rb.bbar):.6g} (the bound at k1 = 0)")
    return CheckResult("reaching_condition", title, Verdict.FAIL, i, float(margin), 0.0, "proof",
                       msg, ev)
