"""Adapter to the campaign engine (issue 10).

``evaluate_runs`` calls :func:`fsmc_sym.campaign.evaluate_runs` when it is
installed. Until then it has a TEMPORARY fallback, marked below, to be deleted
once the campaign engine is on ``main``: runs are simulated one by one with
:func:`fsmc_sym.loop.simulate` (the CasADi VM) on the candidate design
(:func:`tuning.params.apply_params`), classified with the criteria of
``verification/closed_loop.py``.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np

__all__ = ["campaign_available", "evaluate_runs", "vm_rollout", "open_client", "METRICS"]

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


def evaluate_runs(design, runs: Mapping[str, np.ndarray], *, client: Any = None,
                  quiet: bool = True) -> dict[str, np.ndarray]:
    """Per-run metrics of K closed loops (initial states and parameters per run).

    Parameters
    ----------
    design : fsmc_sym.Design
        The structural design (its switching function).
    runs : mapping of str to array (K,)
        ``"x0[0]"`` .. ``"x0[n-1]"`` and parameter names (``"k2[1]"``, ...).
    client : distributed.Client, optional
        The Dask client of the tune (:func:`open_client`); None runs in-process.
    quiet : bool
        No progress output from the campaign engine.

    Returns
    -------
    dict of str to numpy.ndarray
        The arrays of :data:`METRICS`, each (K,).
    """
    if campaign_available():
        from fsmc_sym.campaign import evaluate_runs as _campaign_runs

        res = _campaign_runs(design, dict(runs), client=client, quiet=quiet)
        return {k: np.asarray(getattr(res, k)) for k in METRICS}
    return _fallback_evaluate_runs(design, runs)


@contextlib.contextmanager
def open_client(workers: int | None, scheduler: str | None) -> Iterator[Any]:
    """One Dask client for a whole tune: a LocalCluster of ``workers``, or ``scheduler``.

    Yields None (in-process) when neither is given or when the campaign engine
    is not installed (the fallback runs in-process).

    Raises
    ------
    DesignError
        When the scheduler cannot be reached within 10 s.
    """
    if (workers is None and scheduler is None) or not campaign_available():
        yield None
        return
    from distributed import Client, LocalCluster

    from fsmc_sym.errors import DesignError

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=10)
        except (OSError, TimeoutError, ValueError) as exc:
            raise DesignError(f"--scheduler {scheduler!r}: cannot connect within 10 s "
                              f"({type(exc).__name__}: {exc})") from exc
        with client:
            yield client
        return
    with LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        yield client


#: Steps per VM rollout chunk of :func:`vm_rollout`.
VM_CHUNK = 100


def vm_rollout(design):
    """A VM rollout ``(w0, k0) -> (W, REC)`` over ``design.steps`` in chunks of VM_CHUNK steps.

    Building a CasADi ``mapaccum`` costs time proportional to its length (0.12 s
    for 1000 arm steps), more than running it; short chunks cost little to
    build, and a run stops after the chunk in which it diverged. The VM
    evaluates the same step graph in the same order, so the numbers are those
    of :func:`fsmc_sym.loop.simulate` (which chunks by 2000 steps).
    """
    from fsmc_sym.loop import closed_loop_rollout, closed_loop_step

    N = design.steps
    step = closed_loop_step(design)
    cache: dict[int, Any] = {}
    thr = design.simulation.divergence_threshold

    def rollout(w, k0):
        Ws, Rs, done = [], [], 0
        while done < N:
            size = min(VM_CHUNK, N - done)
            if size not in cache:
                cache[size] = closed_loop_rollout(design, size, step=step)
            W, R = (np.asarray(v) for v in cache[size](w, k0 + done))
            Ws.append(W)
            Rs.append(R)
            done += size
            w = W[:, -1]
            if not (np.all(np.isfinite(W)) and np.all(np.abs(W) <= thr)):
                break
        return np.hstack(Ws), np.hstack(Rs)

    return rollout


# ---------------------------------------------------------------------------
# TEMPORARY FALLBACK (until issue 10's fsmc_sym.campaign is on main): delete then.
# ---------------------------------------------------------------------------

def _fallback_evaluate_runs(design, runs: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    from fsmc_sym.loop import initial_state, simulate

    from .params import apply_params

    n = design.n
    K = len(np.asarray(runs[f"x0[{0}]"]))
    pnames = [k for k in runs if not k.startswith(("x0[", "xr0["))]
    out = {k: np.empty(K, dtype=object if k == "outcome" else float) for k in METRICS}
    groups: dict[tuple[float, ...], list[int]] = {}
    for j in range(K):
        key = tuple(float(np.asarray(runs[p])[j]) for p in pnames)
        groups.setdefault(key, []).append(j)
    for key, idx in groups.items():
        cand = apply_params(design, dict(zip(pnames, key, strict=True)))
        rollout = vm_rollout(cand)
        w_base = initial_state(cand)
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
            chat = max(chat, chattering_metrics(res.u[N - half:, i])["sign_change_rate"])
    if res.diverged:
        chat = math.nan
        return {"outcome": "diverged", "diverged_step": int(res.diverged_at),
                "final_e": math.inf, "final_S": math.inf, "max_u": max_u, "ise": math.inf,
                "chattering": chat, "max_theta": max_theta}
    tail = max(1, math.ceil(0.1 * N))
    worst = float(max(np.abs(res.e[N - tail:]).max(), np.abs(res.S[N - tail:]).max()))
    return {"outcome": "converged" if worst < tol else "bounded", "diverged_step": -1,
            "final_e": final_e, "final_S": final_S, "max_u": max_u, "ise": ise,
            "chattering": chat, "max_theta": max_theta}
