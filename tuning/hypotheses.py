"""The checkable hypotheses of Theorem 1 for one candidate, with the verification checks.

Theorem 1 of the paper assumes: the plant is in class (1) (``structure``),
Assumptions 1-2 on Omega (``assumption_1``, ``assumption_2``), a Schur-stable
sliding polynomial with c_j > 0 (``sliding_polynomial``), the stable reference
model (2) (``reference_polynomial``), Lemma 2 (``lemma2``) and the gain
conditions (16) (``gain_16``). Its third condition of (16), eps_h > |eps|
(Lemma 1), involves the unknown minimum approximation error and is only
*estimated* by the toolkit: it is recorded nowhere here and is not counted.

The discrete-time reaching condition (``reaching_condition``, issue 9) is
not a hypothesis of Theorem 1 but a condition the toolkit adds; the claim
audit reports it separately.

None of them decides a candidate's rank (:mod:`tuning.objective`: the closed
loop does); they are recorded for the claim audit and break ties. Checked for
every candidate: the cheap exact ones, once per tune where no tuned parameter
enters (polynomials, structure: :func:`static_checks`), per candidate (16) and
the reaching condition (:func:`candidate_checks`). The expensive ones
(Assumptions 1-2 with interval proofs and IPOPT, Lemma 2's SDP) run only in
``fsmc verify`` of the finalists (:mod:`tuning.finalists`). All use the same
functions and the same exact values of the design's numbers
(:meth:`fsmc_sym.Design.exact_value`) as :func:`verification.verify`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from verification.result import CheckResult, Verdict

__all__ = ["THEOREM1_HYPOTHESES", "TUNE_HYPOTHESES", "static_checks", "candidate_checks",
           "summarize"]

#: Names of the checks that make up Theorem 1's checkable hypotheses.
THEOREM1_HYPOTHESES = ("sliding_polynomial", "reference_polynomial", "lemma2", "gain_16",
                       "assumption_1", "assumption_2", "structure")
#: What a tuned design must meet: Theorem 1's hypotheses and the reaching condition.
TUNE_HYPOTHESES = (*THEOREM1_HYPOTHESES, "reaching_condition")


def _guard(name: str, subsystem: int | None, fn: Callable[[], Any]) -> list[CheckResult]:
    try:
        res = fn()
    except Exception as exc:  # recorded, like verification.verify does
        return [CheckResult(name, name, Verdict.UNDECIDED, subsystem, kind="numerical",
                            message=f"check raised {type(exc).__name__}: {exc}")]
    return [res] if isinstance(res, CheckResult) else list(res)


def _exact(design, i: int) -> dict[str, Any]:
    """Exact values of subsystem i's numbers (the file's decimals; equations.md section 10)."""
    s = design.subsystems[i - 1]
    p = f"subsystems[{i}]"
    ev = design.exact_value
    out: dict[str, Any] = {"C": [ev(f"{p}.C[{j}]", c) for j, c in enumerate(s.C)],
                           "a": [ev(f"{p}.a[{j}]", c) for j, c in enumerate(s.a)]}
    for name in ("alpha", "beta", "k1", "k2"):
        out[name] = ev(f"{p}.{name}", getattr(s, name))
    G = np.asarray(s.G, dtype=float)
    if s.G_kind == "scalar":
        out["G"] = ev(f"{p}.G", float(G))
    elif s.G_kind == "diagonal":
        out["G"] = [ev(f"{p}.G[{j}]", g) for j, g in enumerate(G.tolist())]
    else:
        out["G"] = [[ev(f"{p}.G[{r}][{c}]", g) for c, g in enumerate(row)]
                    for r, row in enumerate(G.tolist())]
    return out


def static_checks(design) -> list[CheckResult]:
    """Checks that no tuned parameter changes and that cost little: polynomials, structure.

    Lemma 2 (an SDP) is left to the finalists' ``fsmc verify``.
    """
    from verification.polynomials import check_reference_polynomial, check_sliding_polynomial
    from verification.structure import check_structure

    out: list[CheckResult] = []
    for i in range(1, design.m + 1):
        q = _exact(design, i)
        out += _guard("sliding_polynomial", i,
                      lambda q=q, i=i: check_sliding_polynomial(q["C"], subsystem=i))
        out += _guard("reference_polynomial", i,
                      lambda q=q, i=i: check_reference_polynomial(q["a"], subsystem=i))
    out += _guard("structure", None, lambda: check_structure(design))
    return out


def candidate_checks(design) -> list[CheckResult]:
    """The cheap exact checks that depend on the tuned parameters: (16), reaching.

    Parameters
    ----------
    design : fsmc_sym.Design
        The candidate.
    """
    from verification import check_reaching_condition
    from verification.gains import check_gains

    out: list[CheckResult] = []
    for i in range(1, design.m + 1):
        q = _exact(design, i)
        out += _guard("gain_16", i, lambda q=q, i=i: check_gains(
            q["alpha"], q["beta"], q["G"], q["k1"], q["k2"], subsystem=i))
    out += _guard("reaching_condition", None, lambda: check_reaching_condition(design))
    return out


def _tri(verdicts: dict[str, Verdict], names: Sequence[str]) -> bool | None:
    """True: every name checked and PASS; False: one checked and not PASS; None: else."""
    if any(n in verdicts and verdicts[n] is not Verdict.PASS for n in names):
        return False
    return True if all(n in verdicts for n in names) else None


def summarize(checks: Sequence[CheckResult]) -> dict[str, Any]:
    """Per check name: ``"PASS"`` when every instance passed, else the worst verdict.

    Returns
    -------
    dict
        ``verdicts`` (name -> PASS / FAIL / UNDECIDED, for the names checked),
        ``gain_16`` (bool: every subsystem PASS), ``reaching`` (bool),
        ``theorem1`` (True: every name in :data:`THEOREM1_HYPOTHESES` checked
        and PASS; False: one of them not PASS; None: not all checked, none
        failed), ``all`` (the same over :data:`TUNE_HYPOTHESES`), ``checked``
        (the names checked), ``failed`` (names checked and not PASS),
        ``failed_count`` (check instances not PASS, one per subsystem where a
        check is per subsystem: the rank's tie-breaker), ``violation`` (sum
        of ``max(0, -margin)`` over those instances, 1 for one without a
        margin) and ``margins`` (name -> smallest margin or None).
    """
    order = {Verdict.PASS: 0, Verdict.UNDECIDED: 1, Verdict.FAIL: 2}
    verdicts: dict[str, Verdict] = {}
    margins: dict[str, float | None] = {}
    for c in checks:
        if c.name not in TUNE_HYPOTHESES:
            continue
        prev = verdicts.get(c.name, Verdict.PASS)
        verdicts[c.name] = max(prev, c.verdict, key=order.__getitem__)
        if c.margin is not None:
            m = margins.get(c.name)
            margins[c.name] = c.margin if m is None else min(m, c.margin)
        else:
            margins.setdefault(c.name, None)
    bad = [c for c in checks if c.name in TUNE_HYPOTHESES and c.verdict is not Verdict.PASS]
    violation = sum(1.0 if c.margin is None or not math.isfinite(c.margin)
                    else max(0.0, -c.margin) for c in bad)
    return {"verdicts": {k: v.value for k, v in verdicts.items()}, "failed_count": len(bad),
            "violation": violation,
            "gain_16": verdicts.get("gain_16") is Verdict.PASS,
            "reaching": verdicts.get("reaching_condition") is Verdict.PASS,
            "theorem1": _tri(verdicts, THEOREM1_HYPOTHESES),
            "all": _tri(verdicts, TUNE_HYPOTHESES),
            "checked": [n for n in TUNE_HYPOTHESES if n in verdicts],
            "failed": [n for n in TUNE_HYPOTHESES
                       if n in verdicts and verdicts[n] is not Verdict.PASS],
            "margins": margins}
