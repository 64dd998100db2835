"""Verification of FSMC designs: every condition of the paper, checked by a machine.

:func:`verify` runs, per subsystem where they apply:

1. the sliding and reference polynomials (Schur stability, exact; equations.md §3, §2);
2. Lemma 2 -- D_i > 0 only (it holds for every C): an SDP in lambda (Clarabel,
   formulated directly, without cvxpy; lambda minimizes sup |g_i| of (11) on samples
   of Omega) with an exact rational certificate (§5);
3. the gain inequality (16) (§6), the discrete-time reaching condition (an
   upper bound of the switching gain the paper does not state; see
   :mod:`verification.reaching`), and synthesis hints respecting both;
4. Assumptions 1-2 on a compact box: proved by interval branch-and-bound on
   exact rationals, with the sampled + IPOPT search as a fast falsifier (§8);
5. the structure of the plant class (1) (f_i depends on u_i only; §1);
6. Lemma 1 and eps_h (minimax estimate of the approximation error of (11) on
   samples of Omega; FAIL where g_i is unbounded on Omega);
7. the closed loop: simulation verdict, chattering, linearization at the target;
8. the closed-loop certificate (:mod:`verification.certificate`, kind proof): finite
   horizon enclosed in arb balls, then a local contraction theorem
   (docs/certificate.md); the synthesis hints are kept only when it passes the
   hinted design.

Checks of kind proof decide on exact rationals (equations.md §10,
:mod:`fsmc_sym.base.exact`).

``fsmc verify`` hands the SDP stage of Lemma 2 (Clarabel) to a helper process that
imported Clarabel and scipy.sparse meanwhile (:mod:`fsmc_cli._helper`, the ``helper``
argument of :func:`verify`); the results are the same without it.

Every check is PASS, FAIL or UNDECIDED with its margin and evidence;
UNDECIDED never rolls up into PASS. A check that raises unexpectedly is
recorded as UNDECIDED with the error, never lost.
"""

from __future__ import annotations

import platform
import time
from collections.abc import Callable
from typing import Any

from .result import CheckResult, Verdict, VerificationResult

__all__ = ["verify", "NO_HINTS", "Verdict", "CheckResult", "VerificationResult", "tool_versions",
           "check_reaching_condition", "reaching_bound", "ReachingBound"]


def __getattr__(name: str):
    """Lazy re-exports (keeps ``import verification`` light)."""
    if name in ("check_reaching_condition", "reaching_bound", "ReachingBound"):
        from . import reaching

        return getattr(reaching, name)
    raise AttributeError(f"module 'verification' has no attribute {name!r}")


def _solver_versions() -> dict[str, str]:
    """Versions of Clarabel (imported for it) and of cvxpy only when it was imported (by a
    check that used it: Lemma 2's SDPs do not, :mod:`verification.lmi`)."""
    import sys

    out = {}
    for mod in ("cvxpy", "clarabel"):
        if mod == "cvxpy" and mod not in sys.modules:
            continue
        try:
            out[mod] = __import__(mod).__version__
        except Exception as exc:
            out[mod] = f"unavailable ({type(exc).__name__})"
    return out


def tool_versions(solvers: dict[str, str] | None = None) -> dict[str, str]:
    """Versions of the tools the checks depend on.

    ``solvers``: those of Clarabel (and of cvxpy, when it was imported) when already known
    (from the process that ran the SDPs, see :func:`verify`); by default they are read
    here (cvxpy's only when it is imported: it is never imported for its version).
    """
    import casadi
    import numpy

    out = {"python": platform.python_version(), "casadi": casadi.__version__,
           "numpy": numpy.__version__}
    out.update(_solver_versions() if solvers is None else solvers)
    try:
        import fsmc_sym

        out["fsmc_sym"] = fsmc_sym.__version__
    except Exception as exc:
        out["fsmc_sym"] = f"unavailable ({type(exc).__name__})"
    return out


def _raised(name: str, title: str, subsystem: int | None, exc: Exception
            ) -> list[CheckResult]:
    """The UNDECIDED result of a check that raised ``exc`` unexpectedly."""
    return [CheckResult(name=name, title=title, verdict=Verdict.UNDECIDED,
                        subsystem=subsystem, kind="numerical",
                        message=f"check raised {type(exc).__name__}: {exc}",
                        evidence={"error": f"{type(exc).__name__}: {exc}"})]


def _guard(name: str, title: str, subsystem: int | None, fn: Callable[[], Any]
           ) -> list[CheckResult]:
    """Run one check; an unexpected exception becomes an UNDECIDED result."""
    try:
        res = fn()
    except Exception as exc:
        return _raised(name, title, subsystem, exc)
    if isinstance(res, CheckResult):
        return [res]
    return list(res)


def _proved_sup(assum: list[CheckResult], m: int) -> list:
    """The proved upper ends of df_i/du_i (Assumption 2 interval proofs), None if unproved."""
    from fractions import Fraction

    out: list = [None] * m
    for c in assum:
        ip = c.evidence.get("interval_proof") or {}
        if c.name == "assumption_2" and c.subsystem and ip.get("enclosure_exact") and \
                c.kind == "proof" and c.verdict is Verdict.PASS:
            out[c.subsystem - 1] = Fraction(ip["enclosure_exact"][1])
    return out


def _omega_samples(design, sim_result) -> list | None:
    """Samples of g_i (11) on Omega per subsystem (None when they cannot be drawn)."""
    from .approximation import omega_g_samples
    from .assumptions import omega_box

    try:
        box = omega_box(design, sim_result)
        return [omega_g_samples(design, sim_result, i, box) for i in range(design.m)]
    except (ValueError, RuntimeError):
        return None


def _lemma2_stages(calls: list[tuple[int, Any, float, Any]]) -> tuple[list[Any], dict[str, str]]:
    """The SDP stage of Lemma 2 (:func:`verification.lmi.solve_lemma2_stage`) of each
    subsystem, one ``(i, C, eps, g_affine)`` each -- a stage, or the UNDECIDED result
    when it raised -- and the solver versions: the job :func:`verify`
    hands to its helper process (a module-level function pickles by reference). The
    exact certificates (python-flint) are left to :func:`_lemma2_results`."""
    from .lmi import solve_lemma2_stage

    out: list[Any] = []
    for i, C, eps, g in calls:
        try:
            out.append(solve_lemma2_stage(C, subsystem=i, eps=eps, g_affine=g))
        except Exception as exc:
            out.append(_raised("lemma2", f"Lemma 2: D_{i} > 0", i, exc))
    return out, _solver_versions()


def _lemma2_results(stages: list[Any]) -> list[list[CheckResult]]:
    """Lemma 2 of each subsystem from its SDP stage: as :func:`verification.lmi.check_lemma2`
    (guarded as every check)."""
    from .lmi import finish_lemma2

    return [st if isinstance(st, list) else
            _guard("lemma2", f"Lemma 2: D_{i} > 0", i, lambda st=st: finish_lemma2(st))
            for i, st in enumerate(stages, start=1)]


def _subsystem_checks(design, exact: list[dict[str, Any]], hints: bool = True
                      ) -> tuple[list[tuple[list[CheckResult], ...]], dict[str, Any]]:
    """Per subsystem: the sliding and reference polynomials and the gain inequality (16)
    (in this order; Lemma 2 goes between the polynomials and (16)), and the gain-synthesis
    hints."""
    from .gains import check_gains, synthesize_gains
    from .polynomials import check_reference_polynomial, check_sliding_polynomial

    blocks: list[tuple[list[CheckResult], ...]] = []
    suggestions: dict[str, Any] = {}
    for i, (s, q) in enumerate(zip(design.subsystems, exact, strict=True), start=1):
        blocks.append((
            _guard("sliding_polynomial", f"Sliding polynomial C_{i} Schur", i,
                   lambda q=q, i=i: check_sliding_polynomial(q["C"], subsystem=i)),
            _guard("reference_polynomial", f"Reference polynomial a_{i} Schur", i,
                   lambda q=q, i=i: check_reference_polynomial(q["a"], subsystem=i)),
            _guard("gain_16", f"Gain inequality (16), subsystem {i}", i,
                   lambda q=q, i=i: check_gains(q["alpha"], q["beta"], q["G"], q["k1"],
                                                q["k2"], subsystem=i))))
        if not hints:
            suggestions[f"subsystem_{i}"] = dict(NO_HINTS)
            continue
        try:
            suggestions[f"subsystem_{i}"] = synthesize_gains(
                s.alpha, s.beta, s.fuzzy.n_rules, G=s.G, k1=s.k1, bbar=s.bbar, c_r=s.C[-1],
                eps_h=s.eps_h, switching=s.switching,
                boundary_layer=s.boundary_layer if s.switching == "sat" else None)
        except Exception as exc:
            suggestions[f"subsystem_{i}"] = {"available": False,
                                             "error": f"{type(exc).__name__}: {exc}"}
    return blocks, suggestions


def _closed_loop_checks(design, sim_result, suggestions: dict[str, Any], hints: bool = True
                        ) -> tuple[list[CheckResult], dict[str, Any]]:
    """The closed-loop simulation checks and the certificate; the hints kept only for a
    design the point certificate passes (issue 16, item 5)."""
    from .certificate import certify_hints, check_closed_loop_certificate
    from .closed_loop import check_closed_loop

    checks = _guard("closed_loop_simulation", "Closed loop", None,
                    lambda: check_closed_loop(design, sim_result))
    checks += _guard("closed_loop_certificate", "Closed-loop certificate", None,
                     lambda: check_closed_loop_certificate(design))
    if not hints:
        return checks, suggestions
    try:
        suggestions = certify_hints(design, suggestions)
    except Exception as exc:
        for h in suggestions.values():
            h.update(available=False, reason=f"hint certification raised "
                                             f"{type(exc).__name__}: {exc}")
    return checks, suggestions


#: The hint entry of a subsystem when :func:`verify` was asked for no hints.
NO_HINTS = {"available": False,
            "reason": "not computed (verify(hints=False), as fsmc tune does for its "
                      "finalists: run fsmc verify on the design for the hints)"}


def verify(design, *, sim_result=None, helper=None, hints: bool = True
           ) -> VerificationResult:
    """Run every verification check on a validated design.

    Parameters
    ----------
    design : fsmc_sym.Design
        The validated design.
    sim_result : fsmc_sym.SimulationResult, optional
        A VM simulation of the design to reuse (default: simulated here).
    helper : object, optional
        A helper process that imports the SDP's modules meanwhile, with ``submit(fn, *args)`` and
        ``result()`` (``fsmc verify`` starts one, :class:`fsmc_cli._helper.Helper`): the
        Lemma 2 SDPs run there while the other checks run here. The results are the
        same with or without it (without, or when it fails, they are computed here).
    hints : bool
        Compute the gain-synthesis hints and certify them (default). ``False`` leaves
        every check as it is and gives each subsystem the hint :data:`NO_HINTS`
        (``fsmc tune`` verifies its finalists so: a hint does not change which
        candidate is best).

    Returns
    -------
    VerificationResult
        ``.exit_code`` is 0 only when VERIFIED (``closed_loop_certificate`` PASS;
        :meth:`VerificationResult.overall`, ``paper=True`` for the rule before issue 16).
    """
    from fsmc_sym.model.loop import simulate

    from ._exact import subsystem_exact
    from .approximation import check_lemma1, g_affine_for_lemma2
    from .assumptions import check_assumptions
    from .reaching import check_reaching_condition
    from .structure import check_structure

    t0 = time.perf_counter()
    if sim_result is None:
        sim_result = simulate(design)
    g_smp = _omega_samples(design, sim_result)
    exact = [subsystem_exact(design, i) for i in range(1, design.m + 1)]
    calls = [(i, q["C"], design.verification.lemma2_eps,
              g_affine_for_lemma2(g_smp[i - 1]) if g_smp is not None else None)
             for i, q in enumerate(exact, start=1)]
    if helper is not None:      # the SDPs run in the helper meanwhile
        helper.submit(_lemma2_stages, calls)
    blocks, suggestions = _subsystem_checks(design, exact, hints)
    design_checks = _guard("structure", "Structure of class (1)", None,
                           lambda: check_structure(design))
    assum = _guard("assumption_1", "Assumptions 1-2", None,
                   lambda: check_assumptions(design, sim_result))
    design_checks += assum + _guard(
        "reaching_condition", "Reaching condition", None,
        lambda: check_reaching_condition(design, _proved_sup(assum, design.m)))
    loop_checks, suggestions = _closed_loop_checks(design, sim_result, suggestions, hints)
    stages, solvers = helper.result() if helper is not None else _lemma2_stages(calls)
    lemma2 = _lemma2_results(stages)
    lambdas = [l2[0].evidence.get("lambda") if l2[0].verdict is Verdict.PASS else None
               for l2 in lemma2]
    checks: list[CheckResult] = []
    for (sliding, reference, gain), l2 in zip(blocks, lemma2, strict=True):
        checks += sliding + reference + l2 + gain
    checks += design_checks + _guard(
        "lemma1_eps_h", "Lemma 1: eps_h > |eps| (estimate)", None,
        lambda: check_lemma1(design, sim_result, lam=lambdas, samples=g_smp)) + loop_checks
    return VerificationResult(design_name=design.name, input_hash=design.hash(),
                              checks=checks, versions=tool_versions(solvers),
                              suggestions=suggestions,
                              elapsed_s=time.perf_counter() - t0)
