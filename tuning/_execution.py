"""How a tune runs its candidates' campaigns and nominal runs.

* :func:`evaluate_runs` -- one batch of (candidate, initial state) runs on the
  compiled C of :func:`fsmc_sym.campaign.runner.evaluate_runs` (one build per design
  and switching function serves every candidate: the tuned parameters are run-time
  arguments), in-process or on the tune's Dask client (:func:`open_client`), the
  same execution as ``fsmc campaign``;
* :func:`evaluate_ladder` -- the same batch over the horizons of :func:`ladder`,
  for the settling horizon of each run (the compiled batch reports the outcome
  of a horizon, not the step at which a run settled);
* :func:`vm_rollout` -- a chunked rollout on the CasADi VM (the nominal run of
  ``fsmc verify``, which the finalists get).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np

__all__ = ["evaluate_runs", "evaluate_ladder", "ladder", "vm_rollout", "open_client", "METRICS",
           "LADDER"]

#: Per-run metric arrays of a batch (the campaign's BatchResult fields).
METRICS = ("outcome", "diverged_step", "final_e", "final_S", "max_u", "ise", "chattering",
           "max_theta")


def evaluate_runs(design, runs: Mapping[str, np.ndarray], *, client: Any = None,
                  quiet: bool = True, steps: int | None = None) -> dict[str, np.ndarray]:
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
    steps : int, optional
        Horizon (default ``design.steps``).

    Returns
    -------
    dict of str to numpy.ndarray
        The arrays of :data:`METRICS`, each (K,); ``outcome`` holds the classes of
        :data:`fsmc_sym.model.outcome.OUTCOMES`.
    """
    from fsmc_sym.campaign.runner import evaluate_runs as _campaign_runs

    res = _campaign_runs(design, dict(runs), client=client, quiet=quiet, steps=steps)
    # the four classes of fsmc_sym.model.outcome (converged / small / large / diverged,
    # with verification.small_tol), exactly as fsmc campaign reports them
    return {k: np.asarray(getattr(res, k)) for k in METRICS}


#: Rungs of the horizon ladder of :func:`ladder`.
LADDER = 8


def ladder(steps: int) -> list[int]:
    """The horizons ``ceil(j N / LADDER)``, j = 1..LADDER (distinct, ascending, last = N)."""
    return sorted({max(1, math.ceil(int(steps) * j / LADDER)) for j in range(1, LADDER + 1)})


def evaluate_ladder(design, runs: Mapping[str, np.ndarray], *, client: Any = None
                    ) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Metrics over ``design.steps`` and the settling horizon of every run.

    The settling horizon of a run is the shortest horizon h of
    :func:`ladder` such that the run is classified converged
    (:func:`fsmc_sym.model.outcome.classify`: max |e|, |S| < tol over the last
    10 % of the steps) at h and at every longer horizon of the ladder; inf when
    it does not converge over the full horizon. Only the runs still converged
    are run again at the next shorter horizon.

    Returns
    -------
    (dict, numpy.ndarray)
        The metric arrays of the full horizon (as :func:`evaluate_runs`) and
        the settling horizons (K,).
    """
    hs = ladder(design.steps)
    full = evaluate_runs(design, runs, client=client)
    conv = np.asarray(full["outcome"]).astype(str) == "converged"
    settle = np.where(conv, float(hs[-1]), np.inf)
    cols = {k: np.asarray(v).reshape(-1) for k, v in runs.items()}
    for h in reversed(hs[:-1]):
        idx = np.flatnonzero(conv)
        if idx.size == 0:
            break
        out = evaluate_runs(design, {k: v[idx] for k, v in cols.items()}, client=client,
                            steps=h)
        conv[idx] = np.asarray(out["outcome"]).astype(str) == "converged"
        settle[conv] = float(h)
    return full, settle


@contextlib.contextmanager
def open_client(workers: int | None, scheduler: str | None) -> Iterator[Any]:
    """One Dask client for a whole tune: a LocalCluster of ``workers``, or ``scheduler``.

    Yields None (in-process) when neither is given; the cluster is the one of
    ``fsmc campaign`` (:func:`fsmc_sym.campaign.runner.executor`).

    Raises
    ------
    fsmc_sym.base.errors.CampaignError
        When the scheduler cannot be reached within
        ``fsmc_sym.campaign.runner.SCHEDULER_TIMEOUT`` seconds, or a bad address.
    """
    from fsmc_sym.campaign.runner import executor

    with executor(workers, scheduler, None) as (client, _workers):
        yield client


#: Steps per VM rollout chunk of :func:`vm_rollout`.
VM_CHUNK = 100


def vm_rollout(design):
    """A VM rollout ``(w0, k0) -> (W, REC)`` over ``design.steps`` in chunks of VM_CHUNK steps.

    Building a CasADi ``mapaccum`` costs time proportional to its length (0.12 s
    for 1000 arm steps), more than running it; short chunks cost little to
    build, and a run stops after the chunk in which it diverged. The numbers are
    those of :func:`fsmc_sym.model.loop.simulate` (the same rollout, chunked by 2000).
    """
    from fsmc_sym.model.loop import vm_rollout as _rollout

    return _rollout(design, design.steps, chunk=VM_CHUNK)
