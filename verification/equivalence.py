"""C against VM: the step-by-step comparison of two runs of the same design.

The generated C and the CasADi VM evaluate the same expression graph (the closed-loop
step of equations.md sections 1-7); :func:`compare_runs` measures how far two runs
of it differ, and says whether they are bitwise identical.

May import: :mod:`fsmc_sym`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fsmc_sym.base.errors import PathError
from fsmc_sym.model.loop import RECORD_FIELDS

__all__ = ["EQUIVALENCE_RTOL", "ReportError", "compare_runs"]

#: Largest normwise relative difference |C - VM| / |VM| (per step, infinity norm over
#: the record and the next state) accepted as "equivalent". The C code and the VM
#: evaluate the same expression graph in IEEE double precision without fast-math;
#: differences come only from the order of operations and libm, i.e. a few ulps
#: per step, amplified by the closed loop's own sensitivity.
EQUIVALENCE_RTOL = 1e-9


class ReportError(PathError):
    """A bad argument of :func:`write_report` (e.g. an output folder that is not a report)."""



def compare_runs(vm, c, rtol: float = EQUIVALENCE_RTOL) -> dict[str, Any]:
    """Compare a C-backend run with the VM run of the same design, step by step.

    For each step k kept by both runs, the difference is the infinity norm of
    ``C - VM`` over the record of step k (y, ybar, e, S, u, ghat) and
    the state after it, divided by the infinity norm of the VM values.

    Parameters
    ----------
    vm, c : fsmc_sym.SimulationResult
        The two runs (same design, same horizon).
    rtol : float
        Largest relative difference accepted.

    Returns
    -------
    dict
        ``passed``, ``bitwise_identical``, ``max_rel_diff``, ``max_abs_diff``,
        ``argmax_step``, ``steps_compared``, the divergence steps of both runs,
        ``statement`` (one sentence) and ``per_step`` (the relative differences).
    """
    if not (isinstance(rtol, (int, float)) and rtol >= 0):
        raise ReportError(f"rtol must be a non-negative number, got {rtol!r}")
    n = min(vm.n_steps, c.n_steps)
    vm_rows = np.hstack([getattr(vm, f)[:n] for f in RECORD_FIELDS] + [vm.states[1:n + 1]])
    c_rows = np.hstack([getattr(c, f)[:n] for f in RECORD_FIELDS] + [c.states[1:n + 1]])
    if vm_rows.shape != c_rows.shape:
        raise ReportError(f"the C and VM runs have different shapes: {c_rows.shape} vs "
                          f"{vm_rows.shape} (not the same design?)")
    init_equal = bool(np.array_equal(vm.states[:1], c.states[:1], equal_nan=True))
    with np.errstate(all="ignore"):
        # The state after the last kept step of a diverged run may be non-finite: equal
        # non-finite values (nan and nan, inf and inf) count as equal, a non-finite
        # value against anything else as an infinite difference.
        same = (c_rows == vm_rows) | (np.isnan(c_rows) & np.isnan(vm_rows))
        diff = np.where(same, 0.0, np.abs(c_rows - vm_rows))
        diff = np.where(np.isnan(diff), np.inf, diff)
        abs_k = diff.max(axis=1) if n else np.zeros(0)
        fin = np.where(np.isfinite(vm_rows), np.abs(vm_rows), 0.0)
        scale = fin.max(axis=1) if n else np.zeros(0)
        rel_k = np.where(abs_k == 0, 0.0, abs_k / np.maximum(scale, np.finfo(float).tiny))
    bitwise = bool(init_equal and n and bool(np.all(same)))
    same_len = vm.n_steps == c.n_steps and vm.diverged_at == c.diverged_at
    max_rel = float(rel_k.max()) if n else 0.0
    max_abs = float(abs_k.max()) if n else 0.0
    arg = int(vm.k[int(np.argmax(rel_k))]) if n and max_rel > 0 else None
    passed = bool(n and same_len and init_equal and max_rel <= rtol)
    if not n:
        statement = "no step to compare (one of the runs kept no finite step)"
    elif bitwise and same_len:
        statement = (f"bitwise identical: C and VM agree exactly on all {n} steps "
                     f"(|C - VM| = 0)")
    elif not same_len:
        statement = (f"MISMATCH: the C run kept {c.n_steps} steps (diverged at "
                     f"{c.diverged_at}), the VM run {vm.n_steps} (diverged at {vm.diverged_at})"
                     f"; max relative difference over the common steps {max_rel:.3g}")
    elif passed:
        statement = (f"equivalent: max relative difference {max_rel:.3g} (step {arg}) "
                     f"<= {rtol:g} over {n} steps; not bitwise identical")
    else:
        statement = (f"MISMATCH: max relative difference {max_rel:.3g} (step {arg}) "
                     f"> {rtol:g}")
    return {
        "available": True,
        "passed": passed,
        "bitwise_identical": bitwise and same_len,
        "rtol": rtol,
        "max_rel_diff": max_rel,
        "max_abs_diff": max_abs,
        "argmax_step": arg,
        "steps_compared": int(n),
        "vm_steps_kept": int(vm.n_steps),
        "c_steps_kept": int(c.n_steps),
        "vm_diverged_at": vm.diverged_at,
        "c_diverged_at": c.diverged_at,
        "initial_state_equal": init_equal,
        "statement": statement,
        "per_step": {"k": [int(v) for v in vm.k[:n]], "rel_diff": rel_k.tolist(),
                     "abs_diff": abs_k.tolist()},
    }
