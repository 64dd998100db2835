"""The closed-loop certificate (issue 16): a check of kind proof, id ``closed_loop_certificate``.

It decides, for the discrete-time closed loop exactly as built (the SX graph of
:func:`fsmc_sym.model.loop.closed_loop_step`: plant (1), reference model (2),
law (15) with sign or sat, adaptive law (17) with its DFLS substeps), in real
arithmetic, from X0 (the design's x0, or the ``[certificate]`` box), that every
trajectory stays finite with proven bounds on |u|, ||Theta||, |ghat| and that
|e_k|, |S_k| -> 0 geometrically after a proven step N*. The theorem and its
proof are in docs/certificate.md.

1. Finite horizon: arb-ball enclosure of the trajectory for N steps
   (:mod:`verification._cert_arb`, :mod:`verification._cert_point`; a box X0 is
   split, and the deviation from its centre's trajectory enclosed by a zonotope,
   :mod:`verification._cert_box`, :mod:`verification._cert_zono`).
2. Local theorem at step N (:mod:`verification._cert_local`): a contraction of
   zeta = (x, xr, ghat, mu) in a weighted block norm on a set Z x T, with the
   drift of the neutral directions Thetat of Theta bounded and summable.

PASS only with the proof; FAIL only with a rigorous witness (an enclosure of a
trajectory from X0 proven to exceed ``simulation.divergence_threshold``);
UNDECIDED otherwise, with the reason and what would help.
"""

from typing import Any

import numpy as np

from fsmc_sym.design.schema import Design

from ._cert_box import box_certificate
from ._cert_point import NOT_COVERED, CertificateOutcome, certificate_budgets, point_certificate
from .result import CheckResult, Verdict

__all__ = ["CertificateOutcome", "check_closed_loop_certificate", "point_certificate",
           "box_certificate", "certificate_budgets", "certify_hints", "NOT_COVERED"]

_TITLE = "Closed-loop certificate (real arithmetic, from X0)"


def check_closed_loop_certificate(design: Design) -> CheckResult:
    """The check ``closed_loop_certificate`` (kind proof).

    PASS: the theorem of docs/certificate.md holds for X0 (the design's x0, or the
    ``[certificate]`` box), with N*, the rate q' and the bounds in the evidence.
    FAIL: an enclosure of a trajectory from X0 is proven to exceed
    ``simulation.divergence_threshold``. UNDECIDED otherwise (reason and hint).
    The margin is 1 - q' (PASS only).
    """
    b = certificate_budgets(design)
    if b["x0_lower"] is not None and any(a != c for a, c in zip(b["x0_lower"], b["x0_upper"],
                                                                 strict=True)):
        x0_set = {"kind": "box", "lower": list(b["x0_lower"]), "upper": list(b["x0_upper"])}
        out = box_certificate(design, b["x0_lower"], b["x0_upper"])
    else:
        x0 = b["x0_lower"] if b["x0_lower"] is not None else design.simulation.x0
        x0_set = {"kind": "point", "x0": list(x0)}
        out = point_certificate(design, np.asarray(x0, dtype=float))
    verdict = {"proved": Verdict.PASS, "violated": Verdict.FAIL}.get(out.status,
                                                                      Verdict.UNDECIDED)
    ev = {"X0": x0_set, "status": out.status, "reason": out.reason, "hint": out.hint,
          "budgets": {k: b[k] for k in ("steps", "seconds", "max_boxes")},
          "c_build": NOT_COVERED, **out.evidence}
    margin = 1.0 - out.evidence["q_prime"] if out.status == "proved" else None
    msg = out.reason if verdict is not Verdict.UNDECIDED else (
        f"{out.reason}; would help: {out.hint}" if out.hint else out.reason)
    return CheckResult(name="closed_loop_certificate", title=_TITLE, verdict=verdict,
                       margin=margin, kind="proof", message=msg, evidence=ev)


def _hinted_fields(h: dict[str, Any]) -> dict[str, Any]:
    """The subsystem fields a hint suggests: k1, k2 (+ G = g I), or the alternative
    (alpha, beta, G, k1, k2) of an incompatible reaching condition; {} if none."""
    if not h.get("available"):
        return {}
    if h.get("k2_suggested") is not None and h.get("k1_suggested") is not None:
        kw: dict[str, Any] = {"k1": float(h["k1_suggested"]), "k2": float(h["k2_suggested"])}
        g = h.get("G_suggested") or {}
        if g.get("form") == "scaled_identity":
            kw.update(G_kind="scalar", G=np.asarray(float(g["scale"])))
        return kw
    alt = (h.get("reaching") or {}).get("suggest")
    if alt:
        return {"alpha": float(alt["alpha"]), "beta": float(alt["beta"]),
                "k1": float(alt["k1"]), "k2": float(alt["k2"]), "G_kind": "scalar",
                "G": np.asarray(float(alt["G_scale"]))}
    return {}


def certify_hints(design: Design, suggestions: dict[str, Any], *,
                  seconds: float = 30.0) -> dict[str, Any]:
    """Keep the gain-synthesis hints only if the point certificate passes the hinted design.

    The hinted design takes every available hint at once (k1, k2 and the suggested
    G = g I, or the alternative alpha, beta, G, k1, k2 of an incompatible reaching
    condition); ``closed_loop_certificate`` from its x0 must PASS, otherwise each hint is
    marked unavailable with the reason ("no certified hint found").
    """
    from dataclasses import replace

    subs, hinted_keys = [], []
    for i, s in enumerate(design.subsystems, start=1):
        kw = _hinted_fields(suggestions.get(f"subsystem_{i}") or {})
        if kw:
            subs.append(replace(s, **kw))
            hinted_keys.append(f"subsystem_{i}")
        else:
            subs.append(s)
    if not hinted_keys:
        return suggestions
    out = point_certificate(replace(design, subsystems=tuple(subs)), seconds=seconds)
    for key in hinted_keys:
        h = dict(suggestions[key])
        h["certificate"] = {"status": out.status, "reason": out.reason}
        if out.status != "proved":
            h["available"] = False
            h["reason"] = (f"no certified hint found: the hinted design (every subsystem's hint "
                           f"together) is not certified by closed_loop_certificate "
                           f"({out.status}: {out.reason})")
        suggestions[key] = h
    return suggestions
