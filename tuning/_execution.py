"""How a tune runs its candidates' campaigns and nominal runs.

* :func:`evaluate_runs` -- one batch of (candidate, initial state) runs on the
  compiled C of :func:`fsmc_sym.campaign.evaluate_runs` (one build per design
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
    from fsmc_sym.campaign import evaluate_runs as _campaign_runs

    res = _campaign_runs(design, dict(runs), client=client, quiet=quiet)
    return {k: np.asarray(getattr(res, k)) for k in METRICS}


@contextlib.contextmanager
def open_client(workers: int | None, scheduler: str | None) -> Iterator[Any]:
    """One Dask client for a whole tune: a LocalCluster of ``workers``, or ``scheduler``.

    Yields None (in-process) when neither is given.

    Raises
    ------
    fsmc_sym.errors.CampaignError
        When the scheduler cannot be reached within
        ``fsmc_sym.campaign.SCHEDULER_TIMEOUT`` seconds, or a bad address.
    """
    if workers is None and scheduler is None:
        yield None
        return
    import logging

    from distributed import Client, LocalCluster

    from fsmc_sym.campaign import SCHEDULER_TIMEOUT
    from fsmc_sym.errors import CampaignError

    if scheduler is not None:
        if not isinstance(scheduler, str) or "://" not in scheduler:
            raise CampaignError(f"--scheduler must be an address like tcp://host:port, got "
                                f"{scheduler!r}")
        logging.getLogger("distributed").setLevel(logging.ERROR)
        try:
            client = Client(scheduler, timeout=SCHEDULER_TIMEOUT)
        except (OSError, TimeoutError, ValueError) as exc:
            raise CampaignError(f"--scheduler {scheduler!r}: cannot connect within "
                                f"{SCHEDULER_TIMEOUT} s ({type(exc).__name__})") from None
        with client:
            yield client
        return
    with LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=True,
                      dashboard_address=None, silence_logs=logging.ERROR) as cluster, \
            Client(cluster) as client:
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
