"""The checkable hypotheses of Theorem 1 for one candidate, with the verification checks.

Theorem 1 of the paper assumes: the plant is in class (1) (``structure``),
Assumptions 1-2 on Omega (``assumption_1``, ``assumption_2``), a Schur-stable
sliding polynomial with c_j > 0 (``sliding_polynomial``), the stable reference
model (2) (``reference_polynomial``), Lemma 2 (``lemma2``) and the gain
conditions (16) (``gain_16``). Its third condition of (16), eps_h > |eps|
(Lemma 1), involves the unknown minimum approximation error and is only
*estimated* by the toolkit: it is recorded nowhere here and is not counted.

The discrete-time reaching condition (``reaching_condition``, issue 9) is
not a hypothesis of Theorem 1 but a condition the toolkit adds; tuning
requires it, the claim audit reports it separately.

Checks that depend only on C, a and the plant (polynomials, Lemma 2, structure)
are computed once per tune (:func:`static_checks`); the others per candidate
(:func:`candidate_checks`), with the same functions and the same exact values
of the design's numbers (:meth:`fsmc_sym.Design.exact_value`) as
:func:`verification.verify`.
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
    """Checks that no tuned parameter changes: polynomials, Lemma 2, structure."""
    from verification.lmi import check_lemma2
    from verification.polynomials import check_reference_polynomial, check_sliding_polynomial
    from verification.structure import check_structure

    out: list[CheckResult] = []
    eps = design.verification.lemma2_eps
    for i in range(1, design.m + 1):
        q = _exact(design, i)
        out += _guard("sliding_polynomial", i,
                      lambda q=q, i=i: check_sliding_polynomial(q["C"], subsystem=i))
        out += _guard("reference_polynomial", i,
                      lambda q=q, i=i: check_reference_polynomial(q["a"], subsystem=i))
        out += _guard("lemma2", i, lambda q=q, i=i: check_lemma2(q["C"], subsystem=i, eps=eps))
    out += _guard("structure", None, lambda: check_structure(design.plant))
    return out


def candidate_checks(design, sim_result) -> list[CheckResult]:
    """Checks that depend on the tuned parameters: (16), reaching, Assumptions 1-2.

    Parameters
    ----------
    design : fsmc_sym.Design
        The candidate.
    sim_result : fsmc_sym.SimulationResult
        Its nominal run (for the default box Omega of Assumptions 1-2).
    """
    from verification import check_reaching_condition
    from verification.assumptions import check_assumptions
    from verification.gains import check_gains

    out: list[CheckResult] = []
    for i in range(1, design.m + 1):
        q = _exact(design, i)
        out += _guard("gain_16", i, lambda q=q, i=i: check_gains(
            q["alpha"], q["beta"], q["G"], q["k1"], q["k2"], subsystem=i))
    out += _guard("reaching_condition", None, lambda: check_reaching_condition(design))
    out += _guard("assumption_1", None, lambda: check_assumptions(design, sim_result))
    return out


def summarize(checks: Sequence[CheckResult]) -> dict[str, Any]:
    """Per check name: ``"PASS"`` when every instance passed, else the worst verdict.

    Returns
    -------
    dict
        ``verdicts`` (name -> PASS / FAIL / UNDECIDED), ``gain_16`` (bool: every
        subsystem PASS), ``reaching`` (bool), ``theorem1`` (bool: every name in
        :data:`THEOREM1_HYPOTHESES` PASS), ``all`` (bool: every name in
        :data:`TUNE_HYPOTHESES` PASS), ``failed`` (names not PASS),
        ``failed_count`` (check instances not PASS, one per subsystem where a
        check is per subsystem: the objective's level 1), ``violation`` (sum of
        ``max(0, -margin)`` over those instances, 1 for one without a margin:
        the tie-breaker within level 1) and ``margins`` (name -> smallest
        margin or None).
    """
    order = {Verdict.PASS: 0, Verdict.UNDECIDED: 1, Verdict.FAIL: 2}
    verdicts: dict[str, Verdict] = {}
    margins: dict[str, float | None] = {}
    for c in checks:
        prev = verdicts.get(c.name, Verdict.PASS)
        verdicts[c.name] = max(prev, c.verdict, key=order.__getitem__)
        if c.margin is not None:
            m = margins.get(c.name)
            margins[c.name] = c.margin if m is None else min(m, c.margin)
        else:
            margins.setdefault(c.name, None)

    def ok(names: Sequence[str]) -> bool:
        return all(verdicts.get(n) is Verdict.PASS for n in names)

    bad = [c for c in checks if c.name in TUNE_HYPOTHESES and c.verdict is not Verdict.PASS]
    n_bad = len(bad)
    violation = sum(1.0 if c.margin is None or not math.isfinite(c.margin)
                    else max(0.0, -c.margin) for c in bad)
    return {"verdicts": {k: v.value for k, v in verdicts.items()}, "failed_count": n_bad,
            "violation": violation,
            "gain_16": ok(["gain_16"]), "reaching": ok(["reaching_condition"]),
            "theorem1": ok(THEOREM1_HYPOTHESES), "all": ok(TUNE_HYPOTHESES),
            "failed": [n for n in TUNE_HYPOTHESES if verdicts.get(n) is not Verdict.PASS],
            "margins": margins}
