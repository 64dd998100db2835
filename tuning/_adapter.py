"""Adapter to the campaign engine (issue 10) and the reaching condition (issue 9).

``evaluate_runs`` and ``check_reaching_condition`` call the real functions
(:mod:`fsmc_sym.campaign`, :func:`verification.check_reaching_condition`) when
they are installed. Until then each has a TEMPORARY fallback, marked below,
to be deleted once both are on ``main``:

* runs are simulated one by one with :func:`fsmc_sym.loop.simulate` (the
  CasADi VM) on the candidate design (:func:`tuning.params.apply_params`),
  classified with the criteria of ``verification/closed_loop.py``;
* the reaching condition is the one-step argument of issue 9, section 4.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["campaign_available", "evaluate_runs", "check_reaching_condition",
           "reaching_available", "METRICS"]

#: Per-run metric arrays of a batch (the campaign's BatchResult fields).
METRICS = ("outcome", "diverged_step", "final_e", "final_S", "max_u", "ise", "chattering",
           "max_theta")


def campaign_available() -> bool:
    """Whether the campaign engine (issue 10) is installed."""
    try:
        from fsmc_sym import campaign  # noqa: F401
    except ImportError:
        return False
    return True


def reaching_available() -> bool:
    """Whether ``verification.check_reaching_condition`` (issue 9) is installed."""
    try:
        from verification import check_reaching_condition as _  # noqa: F401
    except ImportError:
        return False
    return True


def evaluate_runs(design, runs: Mapping[str, np.ndarray], *, workers: int | None = None,
                  scheduler: str | None = None, quiet: bool = True) -> dict[str, np.ndarray]:
    """Per-run metrics of K closed loops (initial states and parameters per run).

    Parameters
    ----------
    design : fsmc_sym.Design
        The structural design (its switching function).
    runs : mapping of str to array (K,)
        ``"x0[0]"`` .. ``"x0[n-1]"`` and parameter names (``"k2[1]"``, ...).
    workers, scheduler : optional
        Passed to the campaign engine (ignored by the fallback, which runs
        in-process).
    quiet : bool
        No progress output from the campaign engine.

    Returns
    -------
    dict of str to numpy.ndarray
        The arrays of :data:`METRICS`, each (K,).
    """
    if campaign_available():
        from fsmc_sym.campaign import evaluate_runs as _campaign_runs

        res = _campaign_runs(design, dict(runs), workers=workers, scheduler=scheduler,
                             quiet=quiet)
        return {k: np.asarray(getattr(res, k)) for k in METRICS}
    return _fallback_evaluate_runs(design, runs)


def check_reaching_condition(design) -> list:
    """The ``reaching_condition`` checks of a design (one per subsystem)."""
    if reaching_available():
        from verification import check_reaching_condition as _real

        return list(_real(design))
    return _fallback_reaching_condition(design)


# ---------------------------------------------------------------------------
# TEMPORARY FALLBACK (until issue 10's fsmc_sym.campaign is on main): delete then.
# ---------------------------------------------------------------------------

def _fallback_evaluate_runs(design, runs: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    from fsmc_sym.loop import closed_loop_rollout, initial_state, simulate

    from .params import apply_params

    n = design.n
    K = len(np.asarray(runs[f"x0[{0}]"]))
    pnames = [k for k in runs if not k.startswith(("x0[", "xr0["))]
    out = {k: np.empty(K, dtype=object if k == "outcome" else float) for k in METRICS}
    groups: dict[tuple[float, ...], list[int]] = {}
    for j in range(K):
        key = tuple(float(np.asarray(runs[p])[j]) for p in pnames)
        groups.setdefault(key, []).append(j)
    base_w0 = initial_state(design)
    for key, idx in groups.items():
        cand = apply_params(design, dict(zip(pnames, key, strict=True)))
        ro_fn = closed_loop_rollout(cand, cand.steps)

        def rollout(w, k0, ro_fn=ro_fn):
            return tuple(np.asarray(v) for v in ro_fn(w, k0))

        w_base = initial_state(cand) if cand is not design else base_w0
        for j in idx:
            w0 = np.array(w_base, dtype=float)
            w0[:n] = [float(np.asarray(runs[f"x0[{c}]"])[j]) for c in range(n)]
            for c in range(n):
                if f"xr0[{c}]" in runs:
                    w0[n + c] = float(np.asarray(runs[f"xr0[{c}]"])[j])
            res = simulate(cand, rollout=rollout, w0=w0)
            for k, v in _fallback_metrics(cand, res).items():
                out[k][j] = v
    out["outcome"] = out["outcome"].astype(str)
    out["diverged_step"] = out["diverged_step"].astype(int)
    return out


def _fallback_metrics(design, res) -> dict[str, Any]:
    """Metrics of one run with the criteria of ``verification/closed_loop.py``."""
    from verification.closed_loop import chattering_metrics

    tol = design.verification.convergence_tol
    N = res.n_steps
    fin = N > 0
    final_e = float(np.max(np.abs(res.e[-1]))) if fin else math.inf
    final_S = float(np.max(np.abs(res.S[-1]))) if fin else math.inf
    max_u = float(np.max(np.abs(res.u))) if fin else math.inf
    ise = float(np.sum(res.e ** 2) * design.Ts) if fin else math.inf
    max_theta = float(np.max(res.theta_norm)) if fin else math.inf
    half = N // 2
    chat = 0.0
    if half >= 2:
        for i in range(res.m):
            met = chattering_metrics(res.u[N - half:, i])
            chat = max(chat, met["sign_change_rate"] * met["mean_abs_increment"])
    if res.diverged:
        return {"outcome": "diverged", "diverged_step": int(res.diverged_at),
                "final_e": math.inf, "final_S": math.inf, "max_u": max_u, "ise": math.inf,
                "chattering": chat, "max_theta": max_theta}
    tail = max(1, math.ceil(0.1 * N))
    worst = float(max(np.abs(res.e[N - tail:]).max(), np.abs(res.S[N - tail:]).max()))
    return {"outcome": "converged" if worst < tol else "bounded", "diverged_step": -1,
            "final_e": final_e, "final_S": final_S, "max_u": max_u, "ise": ise,
            "chattering": chat, "max_theta": max_theta}


# ---------------------------------------------------------------------------
# TEMPORARY FALLBACK (until issue 9's verification.check_reaching_condition is on main).
# ---------------------------------------------------------------------------

def _fallback_reaching_condition(design) -> list:
    """One-step reaching argument of issue 9, section 4 (temporary, numerical).

    The switching term of (15) enters S_{k+1} as ``-b (eps_h + K |S|) sgn(S)``
    with ``K = k1 + k2 bbar`` and ``b = df/du in (0, bbar]``. The step does not
    overshoot the surface by more than ``|S|`` when ``bbar K <= 1`` (sign); for
    sat the slope inside the layer reaches ``bbar (eps_h / phi_b + 2 K)`` at its
    edge, and the condition is ``bbar (eps_h / phi_b + 2 K) <= 1`` there plus
    the sign condition outside. margin = 1 - (the larger of these numbers).
    """
    from verification.result import CheckResult, Verdict

    out = []
    for i, s in enumerate(design.subsystems, start=1):
        K = s.k1 + s.k2 * s.bbar
        vals = {"bbar_K": s.bbar * K}
        if s.switching == "sat":
            vals["layer_edge_slope"] = s.bbar * (s.eps_h / s.boundary_layer + 2 * K)
        worst = max(vals.values())
        margin = 1.0 - worst
        verdict = Verdict.PASS if margin >= 0 else Verdict.FAIL
        out.append(CheckResult(
            "reaching_condition", f"Discrete-time reaching condition, subsystem {i} "
            "(tuning fallback)", verdict, i, margin, 0.0, "numerical",
            f"bbar (k1 + k2 bbar) = {s.bbar * K:.6g} "
            + ("<=" if margin >= 0 else ">") + " 1 (one-step bound; tuning fallback)",
            {"K": K, "bbar": s.bbar, "switching": s.switching, **vals,
             "note": "temporary fallback of tuning._adapter until issue 9 lands"}))
    return out
