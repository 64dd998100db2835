"""Float32 versus double closed loop, and the embedded footprint, for the report.

A design with ``[codegen] real = "float"`` runs on the target in single precision.
Its report keeps the C-versus-VM check on the double build (the VM computes in
double) and adds, next to it, the deviation of the float build from the double
build over the same run (:func:`float_vs_double`) and, when the Cortex-M4F
toolchain is installed, the footprint of the float controller on that target.

Bound (measured on every example and chain design, ``tests/test_embedded.py``):
for a run that does not diverge, the float closed loop stays within
:data:`FLOAT_RTOL` = 1e-3 relative of the double one (per step, infinity norm of
the record and the state, over the infinity norm of the double values); for any
run, the converged / diverged verdict and the divergence step are the same.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from verification.equivalence import compare_runs

__all__ = ["FLOAT_RTOL", "float_vs_double", "float_report_section"]

#: Largest relative deviation of a float run from the double run (non-diverging runs).
FLOAT_RTOL = 1e-3


def float_vs_double(double_res, float_res, design=None) -> dict[str, Any]:
    """Compare a float C run with the double C run of the same design.

    Parameters
    ----------
    double_res, float_res : fsmc_sym.SimulationResult
    design : fsmc_sym.Design, optional
        If given, the closed-loop convergence check
        (:func:`verification.closed_loop.check_closed_loop_simulation`) is run on
        both, and its verdict must agree too.

    Returns
    -------
    dict
        ``max_rel_diff``, ``steps_compared``, ``same_verdict`` (both diverged at
        the same step or both completed, and with ``design`` the same
        convergence verdict), ``bounded`` (the double run did not diverge),
        ``passed`` (same verdict, and within :data:`FLOAT_RTOL` when bounded)
        and ``statement``.
    """
    cmp = compare_runs(double_res, float_res, rtol=FLOAT_RTOL)
    same = (double_res.diverged_at == float_res.diverged_at
            and double_res.n_steps == float_res.n_steps)
    conv = None
    if design is not None:
        from .closed_loop import check_closed_loop_simulation

        conv = [check_closed_loop_simulation(design, r).verdict.value
                for r in (double_res, float_res)]
        same = same and conv[0] == conv[1]
    bounded = double_res.diverged_at is None
    rel = float(cmp["max_rel_diff"])
    passed = bool(same and (rel <= FLOAT_RTOL or not bounded))
    verdict = ("both diverged at step " + str(double_res.diverged_at) if double_res.diverged_at
               is not None and same else "both completed" if same else
               f"DIFFERENT verdicts: double diverged at {double_res.diverged_at}, float at "
               f"{float_res.diverged_at}" + (f"; convergence {conv[0]} / {conv[1]}" if conv
                                             else ""))
    if conv and same:
        verdict += f"; convergence check {conv[0]} in both"
    bound = (f"<= {FLOAT_RTOL:g}" if rel <= FLOAT_RTOL else f"> {FLOAT_RTOL:g}") if bounded \
        else "(no bound for a diverging run)"
    return {"max_rel_diff": rel, "max_abs_diff": float(cmp["max_abs_diff"]),
            "steps_compared": cmp["steps_compared"], "same_verdict": same, "bounded": bounded,
            "rtol": FLOAT_RTOL, "passed": passed, "convergence_verdicts": conv,
            "statement": f"float32 versus double C: max relative difference {rel:.3g} {bound} "
                         f"over {cmp['steps_compared']} steps; {verdict}"}


def float_report_section(design, double_res, where: Path) -> dict[str, Any]:
    """Build and run the float C of ``design``; compare with ``double_res``; footprint.

    Returns the dict stored as ``equivalence["float_vs_double"]`` (with
    ``footprint`` when the Cortex-M4F toolchain is installed, else
    ``footprint_note`` saying why not).
    """
    from fsmc_sym.base.errors import CodegenError, TargetError
    from fsmc_sym.codegen.generator import generate, simulate_c

    try:
        f_res = simulate_c(design, build_dir=where / "float", real="float")
    except (CodegenError, OSError) as exc:
        return {"passed": False, "statement": f"float32 build NOT RUN: {exc}"}
    out = float_vs_double(double_res, f_res, design)
    try:
        b = generate(design, where / "cortex-m4f", real="float", target="cortex-m4f")
        out["footprint"] = b.footprint
    except TargetError as exc:
        out["footprint_note"] = f"Cortex-M4F footprint not measured: {exc}"
    except (CodegenError, OSError) as exc:
        out["footprint_note"] = f"Cortex-M4F build failed: {exc}"
    return out


def float_rows(eq: dict[str, Any]) -> list[list[str]]:
    """Rows of the report's C-versus-VM table for a float design (empty otherwise)."""
    fv = eq.get("float_vs_double")
    if not fv:
        return []
    rows = [["float32 versus double C", fv.get("statement", "")],
            ["float32 verdict", "PASS" if fv.get("passed") else "FAIL"]]
    if fv.get("footprint"):
        from fsmc_sym.codegen._xbuild import footprint_text

        rows.append(["float32 footprint", footprint_text(fv["footprint"])])
    elif fv.get("footprint_note"):
        rows.append(["float32 footprint", fv["footprint_note"]])
    return rows
