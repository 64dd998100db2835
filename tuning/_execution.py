"""How a tune runs its candidates' campaigns and nominal runs.

* :func:`evaluate_runs` -- one batch of (candidate, initial state) runs on the
  compiled C of :func:`fsmc_sym.campaign.runner.evaluate_runs` (one build per design
  and switching function serves every candidate: the tuned parameters are run-time
  arguments), in-process or on the tune's Dask client (:func:`open_client`), the
  same execution as ``fsmc campaign``;
* :func:`vm_rollout` -- the candidate's nominal run on the CasADi VM, whose
  trajectory gives the box Omega of Assumptions 1-2 (as for ``fsmc verify``).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np

__all__ = ["evaluate_runs", "vm_rollout", "open_client", "METRICS"]

#: Per-run metric arrays of a batch (the campaign's BatchResult fields).
METRICS = ("outcome", "diverged_step", "final_e", "final_S", "max_u", "ise", "chattering",
           "max_theta")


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
    from fsmc_sym.campaign.runner import evaluate_runs as _campaign_runs

    res = _campaign_runs(design, dict(runs), client=client, quiet=quiet)
    return {k: np.asarray(getattr(res, k)) for k in METRICS}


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
