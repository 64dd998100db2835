"""Campaigns: thousands of closed-loop runs over initial states and parameters.

Each run is the closed loop of :mod:`fsmc_sym.model.loop` -- plant (1), reference
model (2), law (15), adaptive law (17) -- evaluated in compiled C by
``<prefix>_run_batch`` of a *campaign build* (:mod:`fsmc_sym.codegen._cbatch`), where
the varied parameters are arguments instead of constants. Per run it returns
the outcome class (converged / small / large / diverged, criteria of
:mod:`fsmc_sym.model.outcome` with ``verification.small_tol``, as ``fsmc verify``), the
diverged step, final |e|, final |S|, max |u|, ISE, the chattering index, max |Theta| and
the tail max(|e|, |S|) that decides the class.

* :func:`run_batch` -- K runs in-process, one C call;
* :func:`evaluate_runs` -- the same in chunks, in-process or on Dask
  (``workers`` local processes, an existing ``scheduler``, or a ``client``);
* :func:`run_campaign` -- a sampled campaign (``[campaign]`` table,
  :class:`CampaignSpec`) written to a folder as one Parquet file per chunk,
  resumable, with ``summary.json`` and figures (:class:`CampaignResult`).

Run i's sample depends only on (seed, i) (a counter-based hash, :func:`uniforms`;
Latin hypercube permutations from ``(seed, dimension)``), so the table
is the same for any number of workers and any chunking. Dask workers compile
the generated C sent with each task (once per worker process, cached by its hash), so
they need only the installed package and a C compiler.

On Dask the chunk size comes from the measured cost of a run: one calibration task per
worker (:func:`measure_run_cost`, which also builds the library there before the first
chunk) times a few runs in CPU time, and the runs are cut into chunks of about
``TARGET_TASK_S`` s, the same number for every worker.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import sys
import time
import weakref
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from fsmc_sym.base import limits
from fsmc_sym.base._files import OutputDir
from fsmc_sym.base._io import sha256_text, to_json
from fsmc_sym.base.errors import CampaignError, DesignError, PathError
from fsmc_sym.codegen._cbatch import METRICS, batch_sources, load_batch_library
from fsmc_sym.design.campaign_spec import MAX_RUNS, CampaignSpec
from fsmc_sym.design.params import ParamRef, check_values, parse_param
from fsmc_sym.design.schema import Design
from fsmc_sym.model.outcome import (
    OUTCOMES,
    chattering_window,
    classes_of_codes,
    tail_steps,
    with_bounded,
)

__all__ = ["CampaignSpec", "BatchResult", "CampaignResult", "run_batch", "evaluate_runs",
           "run_campaign", "load_campaign", "sample_runs", "executor", "measure_run_cost"]

#: Runs at or below this are evaluated in-process by evaluate_runs without Dask.
IN_PROCESS_LIMIT = 20_000
#: Largest default chunk of an in-process campaign (runs; only the chunk files and the
#: progress bar depend on it: C calls are sliced by SIGNAL_SLICE_S anyway).
MAX_CHUNK = 5000
#: Seconds of work a Dask task aims at when the chunk size comes from the measured cost
#: of a run (:func:`measure_run_cost`): Dask's per-task overhead, a few ms on a quiet
#: machine and about 10 ms on a loaded one (bench/bench_campaign.py), stays below 2 %.
TARGET_TASK_S = 1.0
#: Largest chunk (runs) on Dask: bounds the memory of a task in flight (inputs and the
#: (runs, 11) metrics of float64: about 25 MB for n = 4).
MAX_DASK_CHUNK = 200_000
#: CPU seconds of runs that measure the cost of a run on each worker, and the runs sent.
CALIBRATION_S = 0.02
CALIBRATION_RUNS = 512
#: Chunks in flight per Dask worker.
INFLIGHT_PER_WORKER = 4
#: Most chunks of one campaign (files in chunks/, entries of its marker): refused before
#: any run when samples / chunk_size is larger.
MAX_CHUNKS = 100_000
#: Seconds to wait for an existing scheduler's TCP connection (Dask's own timeout).
SCHEDULER_TIMEOUT = 5
#: Seconds for connection, handshake and first reply together (the error comes within
#: 10 s of the command's start, interpreter start-up included).
SCHEDULER_DEADLINE = 7
_CHUNKS = "chunks"
_META = "campaign.json"
_SUMMARY = "summary.json"
_TABLE = "runs.parquet"
_METRIC_COLS = ("outcome", "diverged_step", "steps_kept", "final_e", "final_S", "max_u",
                "ise", "chattering", "chatters", "max_theta", "tail_max")


# ---------------------------------------------------------------------------
# Result of a batch
# ---------------------------------------------------------------------------

@dataclass
class BatchResult:
    """Per-run metrics of a batch (arrays of length K).

    Attributes
    ----------
    outcome : numpy.ndarray of str
        ``"converged"``, ``"small"``, ``"large"`` or ``"diverged"``
        (:data:`fsmc_sym.model.outcome.OUTCOMES`; a table written before issue 20 holds
        ``"bounded"`` = small or large).
    diverged_step : numpy.ndarray of int
        First bad step (-1 if none; N when only the state after the last step is bad).
    steps_kept : numpy.ndarray of int
    final_e, final_S : numpy.ndarray
        max_i |e_i|, |S_i| at the last kept step.
    max_u, ise, chattering, max_theta : numpy.ndarray
        max |u| over the kept steps; ISE = Ts sum_k sum_i e_i^2; max_i of the
        sign-change rate of du_i over the last N // 2 steps (NaN if diverged);
        max over steps and subsystems of |Theta_i|.
    chatters : numpy.ndarray of bool
        The chattering criterion of ``fsmc verify`` (rate > 0.5 and mean |du| > tol).
    tail_max : numpy.ndarray
        max(|e|, |S|) over the last 10 % of the steps, which decides the class (NaN for
        a diverged run, and in a table written before issue 20).
    run : numpy.ndarray of int
        Run indices.
    inputs : dict of numpy.ndarray
        Per-run initial states ``x0[j]``, ``xr0[j]`` and parameter values.
    """

    outcome: np.ndarray
    diverged_step: np.ndarray
    steps_kept: np.ndarray
    final_e: np.ndarray
    final_S: np.ndarray
    max_u: np.ndarray
    ise: np.ndarray
    chattering: np.ndarray
    chatters: np.ndarray
    max_theta: np.ndarray
    run: np.ndarray
    inputs: dict[str, np.ndarray] = field(default_factory=dict)
    tail_max: np.ndarray | None = None

    @classmethod
    def from_metrics(cls, M: np.ndarray, run: np.ndarray, inputs: Mapping[str, np.ndarray],
                     small_tol: float) -> BatchResult:
        """From the (K, len(METRICS)) matrix of ``<prefix>_run_batch``; code 1 (not
        converged) is "small" when tail_max < ``small_tol``, else "large"."""
        col = {name: M[:, j] for j, name in enumerate(METRICS)}
        return cls(outcome=classes_of_codes(col["outcome"].astype(int), col["tail_max"],
                                            small_tol),
                   tail_max=col["tail_max"],
                   diverged_step=col["diverged_step"].astype(np.int64),
                   steps_kept=col["steps_kept"].astype(np.int64),
                   final_e=col["final_e"], final_S=col["final_S"], max_u=col["max_u"],
                   ise=col["ise"], chattering=col["chattering"],
                   chatters=col["chatters"] != 0, max_theta=col["max_theta"],
                   run=np.asarray(run, dtype=np.int64),
                   inputs={k: np.asarray(v, dtype=float) for k, v in inputs.items()})

    def __len__(self) -> int:
        return int(self.outcome.shape[0])

    def counts(self) -> dict[str, int]:
        """Number of runs per outcome class (every class of OUTCOMES listed)."""
        return {o: int(np.count_nonzero(self.outcome == o)) for o in OUTCOMES}

    def to_table(self):
        """A :class:`pyarrow.Table`: run, the inputs, the metrics."""
        import pyarrow as pa

        cols: dict[str, Any] = {"run": pa.array(self.run, pa.int64())}
        for k, v in self.inputs.items():
            cols[k] = pa.array(v, pa.float64())
        for k in _METRIC_COLS:
            cols[k] = pa.array(getattr(self, k))
        return pa.table(cols)

    def to_pandas(self):
        """The table as a :class:`pandas.DataFrame` (needs pandas, not a dependency)."""
        try:
            import pandas  # noqa: F401
        except ImportError as exc:
            raise ImportError("BatchResult.to_pandas needs pandas (pip install pandas); "
                              "to_table() returns a pyarrow.Table without it") from exc
        return self.to_table().to_pandas()

    @classmethod
    def from_table(cls, table) -> BatchResult:
        """Inverse of :meth:`to_table`."""
        d = {k: table.column(k).to_numpy(zero_copy_only=False) for k in table.column_names}
        inputs = {k: d[k] for k in table.column_names if k not in (*_METRIC_COLS, "run")}
        if "tail_max" not in d:                  # a table written before issue 20
            d["tail_max"] = np.full(len(d["run"]), np.nan)
        return cls(**{k: d[k] for k in _METRIC_COLS}, run=d["run"], inputs=inputs)


# ---------------------------------------------------------------------------
# Inputs
# ---------------------------------------------------------------------------

def _matrix(name: str, v: Any, n: int) -> np.ndarray | None:
    if v is None:
        return None
    a = np.asarray(v, dtype=float)
    if a.ndim == 1 and a.size == n:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != n:
        raise DesignError(f"{name} must be an array of shape (K, {n}), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise DesignError(f"{name} must be finite")
    return a


def check_aliases(refs: list[ParamRef], where: str = "campaign.parameters") -> None:
    """Refuse two names of one table that set the same parameter (``k1``, ``"k1[1]"``,
    ``"k1[01]"``): the value used would depend on the key order while every column is
    recorded, so the table would claim a range that was not run.

    Raises
    ------
    DesignError
        Naming both keys and the parameter they share.
    """
    seen: dict[tuple[str, int | str], str] = {}
    for r in refs:
        targets = [(r.field, r.plant_option)] if r.plant_option is not None else \
            [(r.field, i) for i in r.subsystems]
        for t in targets:
            other = seen.get(t)
            if other is not None and other != r.name:
                what = f"plant option {t[1]}" if r.plant_option is not None else \
                    f"{t[0]} of subsystem {int(t[1]) + 1}"
                raise DesignError(f"{where}: {other!r} and {r.name!r} both set {what}; give "
                                  f"each parameter once (one key per subsystem, or one for "
                                  f"all)")
            seen[t] = r.name


def _prepare(design: Design, x0: Any, xr0: Any, params: Mapping[str, Any] | None
             ) -> tuple[np.ndarray, np.ndarray, list[ParamRef], np.ndarray]:
    n = design.n
    X0, XR0 = _matrix("x0", x0, n), _matrix("xr0", xr0, n)
    params = dict(params or {})
    refs = [parse_param(k, design) for k in params]
    check_aliases(refs, "params")
    sizes = {("x0", X0.shape[0]) if X0 is not None else None,
             ("xr0", XR0.shape[0]) if XR0 is not None else None} - {None}
    pv = {}
    for k, v in params.items():
        a = np.asarray(v, dtype=float).reshape(-1)
        pv[k] = a
        sizes.add((k, a.size))
    Ks = {s for _, s in sizes}
    if len(Ks) > 1:
        raise DesignError("the per-run inputs must have the same number of runs K, got "
                          + ", ".join(f"{k}: {s}" for k, s in sorted(sizes)))
    K = Ks.pop() if Ks else 1
    if K < 1:
        raise DesignError("a batch needs at least one run, got K = 0")
    check_values(refs, pv)
    if X0 is None:
        X0 = np.tile(np.asarray(design.simulation.x0, dtype=float), (K, 1))
    if XR0 is None:
        XR0 = np.tile(np.asarray(design.simulation.xr0, dtype=float), (K, 1))
    P = np.column_stack([pv[r.name] for r in refs]) if refs else np.zeros((K, 0))
    return X0, XR0, refs, P


_PAYLOADS: dict[tuple[str, tuple[str, ...]], dict[str, Any]] = {}
_HASHES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _design_hash(design: Design) -> str:
    """design.hash(), cached per (frozen) design object."""
    h = _HASHES.get(design)
    if h is None:
        h = _HASHES[design] = design.hash()
    return h


def _payload(design: Design, refs: list[ParamRef]) -> dict[str, Any]:
    key = (_design_hash(design), tuple(r.name for r in refs))
    if key not in _PAYLOADS:
        _PAYLOADS[key] = batch_sources(design, refs)
    return _PAYLOADS[key]


def _settings(design: Design, steps: int | None) -> dict[str, Any]:
    N = design.steps if steps is None else steps
    if isinstance(N, bool) or not isinstance(N, (int, np.integer)) or N < 1:
        raise DesignError(f"steps must be an integer >= 1, got {N!r}")
    N = int(N)
    return {"steps": N, "tail": tail_steps(N), "half": chattering_window(N),
            "tol": design.verification.convergence_tol,
            "thr": design.simulation.divergence_threshold, "Ts": design.Ts}


def _inputs(design: Design, X0: np.ndarray, XR0: np.ndarray, refs: list[ParamRef],
            P: np.ndarray) -> dict[str, np.ndarray]:
    cols = {f"x0[{j}]": X0[:, j] for j in range(design.n)}
    cols.update({f"xr0[{j}]": XR0[:, j] for j in range(design.n)})
    cols.update({r.name: P[:, j] for j, r in enumerate(refs)})
    return cols


def run_batch(design: Design, *, x0: Any = None, xr0: Any = None,
              params: Mapping[str, Any] | None = None, steps: int | None = None,
              build_dir: str | os.PathLike[str] | None = None) -> BatchResult:
    """K closed-loop runs in one call of the compiled ``<prefix>_run_batch``.

    Parameters
    ----------
    design : Design
    x0, xr0 : array (K, n), optional
        Initial plant / reference states (default: the design's, for every run).
    params : mapping of name -> array (K,), optional
        Per-run values of parameters (``"k1"``, ``"k2[1]"``, ``"plant.coupling"``, ...).
    steps : int, optional
        Horizon (default ``design.steps``).
    build_dir : path, optional
        Cache folder of the compiled campaign build (default
        :func:`fsmc_sym.codegen._cbatch.cache_root`).

    Returns
    -------
    BatchResult
        K is inferred from the inputs (1 when none is given).
    """
    X0, XR0, refs, P = _prepare(design, x0, xr0, params)
    st = _settings(design, steps)
    lib = load_batch_library(_payload(design, refs), build_dir)
    M = lib.run_batch(X0, XR0, P, **st)
    return BatchResult.from_metrics(M, np.arange(X0.shape[0]),
                                    _inputs(design, X0, XR0, refs, P),
                                    design.verification.small_tol)


def _eval_chunk(payload: dict[str, Any], X0: np.ndarray, XR0: np.ndarray, P: np.ndarray,
                settings: dict[str, Any], build_dir: str | None = None) -> np.ndarray:
    """A Dask task: metrics of one chunk (pure; compiles the build on first use)."""
    lib = load_batch_library(payload, build_dir)
    return lib.run_batch(X0, XR0, P, **settings)


#: Seconds of runs per C call in-process: SIGINT / SIGTERM are seen between calls.
SIGNAL_SLICE_S = 0.05


def _eval_in_process(payload: dict[str, Any], X0: np.ndarray, XR0: np.ndarray, P: np.ndarray,
                     settings: dict[str, Any], build_dir: str | None = None) -> np.ndarray:
    """:func:`_eval_chunk` in slices of about ``SIGNAL_SLICE_S`` s of runs (the first slice
    one run): a signal's handler runs between two C calls, so Ctrl-C stops an in-process
    campaign between runs, not after the whole chunk. Same metrics (each run is
    independent)."""
    lib = load_batch_library(payload, build_dir)
    K = X0.shape[0]
    out = np.empty((K, len(METRICS)))
    a, size = 0, 1
    while a < K:
        b = min(K, a + size)
        t = time.perf_counter()
        out[a:b] = lib.run_batch(X0[a:b], XR0[a:b], P[a:b], **settings)
        dt = time.perf_counter() - t
        size = max(1, min(4 * size, int((b - a) * SIGNAL_SLICE_S / dt))) if dt > 0 \
            else 4 * size
        a = b
    return out


def _build_here(payload: dict[str, Any]) -> str:
    load_batch_library(payload)
    return payload["key"]


def prepare_workers(client: Any, design: Design, params: tuple[str, ...] = ()) -> None:
    """Compile and load the campaign build on every worker of ``client`` now (tasks do it
    on first use anyway; this takes it out of a timing)."""
    refs = [parse_param(p, design) for p in params]
    client.run(_build_here, _payload(design, refs))


def _calibrate(payload: dict[str, Any], X0: np.ndarray, XR0: np.ndarray, P: np.ndarray,
               settings: dict[str, Any], seconds: float = CALIBRATION_S
               ) -> tuple[float, int]:
    """A Dask task, one per worker: load the campaign build there (compiled once per
    worker process and kept: :func:`load_batch_library` caches it by the sources' hash)
    and measure the cost of a run on the given runs, in slices of 1, 2, 4, ... runs until
    ``seconds`` of CPU time of this thread (load-robust: the time other processes take
    from the core is not counted).

    Returns
    -------
    seconds_per_run : float
    runs : int
        Runs timed.
    """
    lib = load_batch_library(payload)
    K = X0.shape[0]
    a, size, spent = 0, 1, 0.0
    while a < K and spent < seconds:
        b = min(K, a + size)
        t = time.thread_time()
        lib.run_batch(X0[a:b], XR0[a:b], P[a:b], **settings)
        spent += time.thread_time() - t
        a, size = b, 2 * size
    return spent / max(a, 1), a


#: Measured CPU seconds per run and step, per (scheduler address, build key).
_COSTS: dict[tuple[str, str], float] = {}


def _run_cost(client: Any, payload: dict[str, Any], X0: np.ndarray, XR0: np.ndarray,
              P: np.ndarray, settings: dict[str, Any]) -> float:
    """CPU seconds per run of ``settings["steps"]`` steps on the workers of ``client``:
    the median over the workers of :func:`_calibrate` on the first ``CALIBRATION_RUNS``
    runs, measured once per cluster and campaign build and then reused, scaled by the
    horizon (the work of a run is proportional to its steps; a tune's ladder of horizons
    calibrates once). One calibration task is sent to every worker, so that each has
    compiled and loaded the build before the first chunk."""
    addr = str(getattr(getattr(client, "scheduler", None), "address", id(client)))
    key = (addr, payload["key"])
    steps = int(settings["steps"])
    if key not in _COSTS:
        n = min(CALIBRATION_RUNS, X0.shape[0])
        addrs = list(client.scheduler_info().get("workers", {})) or [None]
        futs = [client.submit(_calibrate, payload, X0[:n], XR0[:n], P[:n], settings,
                              workers=None if w is None else [w], allow_other_workers=True,
                              pure=False, retries=2) for w in addrs]
        costs = [c for c, _ in client.gather(futs)]
        _COSTS[key] = float(np.median(costs)) / steps
    return _COSTS[key] * steps


def measure_run_cost(client: Any, design: Design, runs: Mapping[str, Any] | None = None,
                     steps: int | None = None) -> float:
    """CPU seconds per closed-loop run on the Dask workers of ``client``, from which
    :func:`evaluate_runs` and :func:`run_campaign` choose their chunk size.

    Builds the campaign build on every worker (once per worker process) and times a few
    runs there (``CALIBRATION_S`` of CPU time); the figure is cached per cluster and
    build (per step: scaled to other horizons), so calling it before a timing takes the
    calibration out of it.

    Parameters
    ----------
    client : distributed.Client
    design : Design
    runs : mapping of column -> array (K,), optional
        As for :func:`evaluate_runs` (default: the design's initial state).
    steps : int, optional
        Horizon (default ``design.steps``).
    """
    X0, XR0, refs, P = _runs_matrices(design, runs if runs is not None else {})
    if runs is None:                        # the design's run, repeated
        X0, XR0, P = (np.repeat(A, CALIBRATION_RUNS, axis=0) for A in (X0, XR0, P))
    return _run_cost(client, _payload(design, refs), X0, XR0, P, _settings(design, steps))


# ---------------------------------------------------------------------------
# Execution
# ---------------------------------------------------------------------------

@contextlib.contextmanager
def executor(workers: int | None, scheduler: str | None, client: Any
              ) -> Iterator[tuple[Any, int]]:
    """(Dask client or None, number of workers); closes what it started.

    None of the three: in-process (``(None, 1)``); ``workers``: a
    ``LocalCluster`` of that many single-threaded worker processes;
    ``scheduler``: an existing cluster by address (a
    :class:`~fsmc_sym.base.errors.CampaignError` within ``SCHEDULER_TIMEOUT`` s when
    unreachable); ``client``: used as given and not closed.
    """
    given = sum(x is not None for x in (workers, scheduler, client))
    if given > 1:
        raise CampaignError("give at most one of workers, scheduler and client")
    if client is not None:
        yield client, max(1, len(client.scheduler_info().get("workers", {})))
        return
    if workers is None and scheduler is None:
        yield None, 1
        return
    import logging

    from distributed import Client, LocalCluster

    if scheduler is not None:
        c, nw = _connect(scheduler)
        try:
            yield c, nw
        finally:
            with contextlib.suppress(Exception):
                c.close(timeout=SCHEDULER_TIMEOUT)
        return
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise CampaignError(f"workers must be an integer >= 1, got {workers!r}")
    with _scratch_dir() as scratch:
        import dask

        with dask.config.set({"temporary_directory": str(scratch)}):
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=None, silence_logs=logging.ERROR,
                                   local_directory=str(scratch))
            try:
                c = Client(cluster)
                try:
                    yield c, workers
                finally:
                    c.close()
            finally:
                cluster.close()


#: The schemes of --scheduler this toolkit supports (ucx:// needs UCX-Py, tls:// needs
#: certificates: neither is configured here, so they are refused by name).
SCHEDULER_SCHEMES = ("tcp",)


def _connect(scheduler: Any) -> tuple[Any, int]:
    """A Dask client of an existing scheduler and its number of workers, or a
    CampaignError within ``SCHEDULER_DEADLINE`` s: the deadline covers the TCP
    connection, Dask's handshake and the first reply (a server that accepts the
    connection and never answers does not hang the command)."""
    import logging
    import threading

    if not isinstance(scheduler, str) or "://" not in scheduler:
        raise CampaignError(f"--scheduler must be an address like tcp://host:port, got "
                            f"{scheduler!r}")
    scheme = scheduler.split("://", 1)[0].lower()
    if scheme not in SCHEDULER_SCHEMES:
        raise CampaignError(f"--scheduler: the scheme {scheme + '://'!r} is not supported "
                            f"(only {', '.join(x + '://' for x in SCHEDULER_SCHEMES)}), got "
                            f"{scheduler[:80]!r}")
    logging.getLogger("distributed").setLevel(logging.ERROR)
    box: dict[str, Any] = {}

    def run() -> None:
        from distributed import Client

        try:
            c = Client(scheduler, timeout=SCHEDULER_TIMEOUT)
            box["nw"] = max(1, len(c.scheduler_info().get("workers", {})))
            box["client"] = c
        except BaseException as exc:
            box["error"] = exc

    t = threading.Thread(target=run, name="fsmc-dask-connect", daemon=True)
    t.start()
    t.join(SCHEDULER_DEADLINE)
    if t.is_alive() or "error" in box:
        exc = box.get("error")
        why = (f"no answer within {SCHEDULER_DEADLINE} s (connection, handshake and "
               f"first reply)" if exc is None else f"{type(exc).__name__}: {str(exc)[:200]}")
        raise CampaignError(f"cannot reach the Dask scheduler at {scheduler[:80]}: {why}")
    return box["client"], box["nw"]


@contextlib.contextmanager
def _scratch_dir() -> Iterator[Path]:
    """Dask's scratch space (``local_directory``) in a private temporary folder of the
    build cache, removed on exit; those of killed runs are removed by the next run."""
    from fsmc_sym.base._files import make_temp_dir, private_dir, remove_stale
    from fsmc_sym.codegen.generator import cache_root

    root = private_dir(cache_root() / "tmp", "the build cache")
    remove_stale(root, "dask-")
    d = make_temp_dir(root, "dask-")
    try:
        yield d
    finally:
        shutil.rmtree(d, ignore_errors=True)


def _progress(total: int, quiet: bool):
    from tqdm import tqdm

    return tqdm(total=total, unit="run", disable=quiet or not sys.stderr.isatty(),
                dynamic_ncols=True, smoothing=0.1)


def _run_chunks(payload: dict[str, Any], chunks: list[tuple[int, Callable[[], tuple]]],
                settings: dict[str, Any], client: Any, on_done: Callable, quiet: bool,
                total: int, build_dir: str | None) -> None:
    """Evaluate chunks (index, make_inputs) and call on_done(index, inputs, metrics)."""
    bar = _progress(total, quiet)
    try:
        if client is None:
            for idx, make in chunks:
                X0, XR0, P = make()
                M = _eval_in_process(payload, X0, XR0, P, settings, build_dir)
                on_done(idx, M)
                bar.update(M.shape[0])
            return
        from distributed import as_completed

        nworkers = max(1, len(client.scheduler_info().get("workers", {})))
        pending = iter(chunks)
        futs: dict[Any, int] = {}

        def submit() -> Any:
            nxt = next(pending, None)
            if nxt is None:
                return None
            idx, make = nxt
            X0, XR0, P = make()
            f = client.submit(_eval_chunk, payload, X0, XR0, P, settings, None,
                              retries=2, pure=False)
            futs[f] = idx
            return f

        # a bounded number of chunks in flight: memory stays O(workers), not O(campaign)
        first = [f for f in (submit() for _ in range(INFLIGHT_PER_WORKER * nworkers)) if f]
        queue = as_completed(first)
        for fut in queue:
            M = fut.result()
            on_done(futs.pop(fut), M)
            bar.update(M.shape[0])
            nxt = submit()
            if nxt is not None:
                queue.add(nxt)
    finally:
        bar.close()


def _chunk_size(total: int, workers: int, given: int | None, cost: float | None = None
                ) -> int:
    """Runs per chunk: ``given`` (checked); else, with the measured ``cost`` of a run
    (seconds, :func:`_run_cost`), the chunks of about ``TARGET_TASK_S`` s each, as many
    per worker for every worker (so that no worker is left with one more chunk at the
    end); else (in-process) about 8 chunks per worker of at most ``MAX_CHUNK`` runs."""
    if given is not None:
        if isinstance(given, bool) or not isinstance(given, int) or given < 1:
            raise CampaignError(f"chunk_size must be an integer >= 1, got {given!r}")
        return given
    w = max(workers, 1)
    if cost is not None and math.isfinite(cost) and cost > 0:
        per_worker = max(1, round(total * cost / (w * TARGET_TASK_S)))
        cs = min(MAX_DASK_CHUNK, max(1, math.ceil(total / (per_worker * w))))
        return int(max(cs, math.ceil(total / MAX_CHUNKS)))
    return int(min(MAX_CHUNK, max(1, math.ceil(total / (8 * w)))))


def _runs_matrices(design: Design, runs: Mapping[str, Any]
                   ) -> tuple[np.ndarray, np.ndarray, list[ParamRef], np.ndarray]:
    """X0, XR0 (K, n), the parameter references and P (K, np) of the columns ``runs`` of
    :func:`evaluate_runs` (missing state coordinates: the design's; DesignError for
    columns of different lengths or a state index out of range)."""
    n = design.n
    cols = dict(runs)
    lens = {k: np.asarray(v).reshape(-1).size for k, v in cols.items()}
    if len(set(lens.values())) > 1:
        raise DesignError("every column of runs must have the same length, got "
                          + ", ".join(f"{k}: {v}" for k, v in lens.items()))
    K = next(iter(lens.values())) if lens else 1

    def state(key: str, default) -> np.ndarray:
        A = np.tile(np.asarray(default, dtype=float), (K, 1))
        for j in range(n):
            c = f"{key}[{j}]"
            if c in cols:
                A[:, j] = np.asarray(cols.pop(c), dtype=float).reshape(-1)
        return A

    X0 = state("x0", design.simulation.x0)
    XR0 = state("xr0", design.simulation.xr0)
    bad = [k for k in cols if k.startswith(("x0[", "xr0["))]
    if bad:
        raise DesignError(f"runs column {bad[0]!r}: state index out of range 0..{n - 1}")
    return _prepare(design, X0, XR0, cols)


def evaluate_runs(design: Design, runs: Mapping[str, Any], *, steps: int | None = None,
                  workers: int | None = None, scheduler: str | None = None, client: Any = None,
                  chunk_size: int | None = None,
                  build_dir: str | os.PathLike[str] | None = None,
                  quiet: bool = True) -> BatchResult:
    """Like :func:`run_batch`, in chunks, in-process or on Dask.

    Parameters
    ----------
    runs : mapping of column -> array (K,)
        ``"x0[0]"`` .. ``"x0[n-1]"`` (missing coordinates: the design's x0),
        optional ``"xr0[j]"``, and parameter names.
    workers : int, optional
        Start a local Dask cluster of this many processes (one thread each).
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://host:port``).
    client : distributed.Client, optional
        Use this client.
    chunk_size : int, optional
        Runs per task (default: in-process, the whole batch up to IN_PROCESS_LIMIT runs,
        else about 8 chunks of at most MAX_CHUNK runs; on Dask, chunks of about
        TARGET_TASK_S s of work from the cost of a run measured on the workers
        (:func:`measure_run_cost`), the same number for every worker).
    build_dir : path, optional
        Cache folder of the compiled campaign build in this process (Dask workers use
        their ``$FSMC_CACHE`` or the default of :func:`fsmc_sym.codegen._cbatch.cache_root`).
    quiet : bool
        No progress bar (default; it is shown only on a terminal anyway).

    Returns
    -------
    BatchResult
        Rows in the order of ``runs`` (run = 0 .. K-1).
    """
    if not dict(runs):
        raise DesignError("runs must give at least one column (x0[j], xr0[j] or a parameter)")
    X0, XR0, refs, P = _runs_matrices(design, runs)
    K = X0.shape[0]
    st = _settings(design, steps)
    payload = _payload(design, refs)
    bdir = None if build_dir is None else str(build_dir)
    M = np.empty((K, len(METRICS)))
    with executor(workers, scheduler, client) as (cl, nw):
        cost = None if cl is None or chunk_size is not None else \
            _run_cost(cl, payload, X0, XR0, P, st)
        cs = _chunk_size(K, nw, chunk_size, cost)
        if cl is None and chunk_size is None and K <= IN_PROCESS_LIMIT:
            cs = K
        chunks = [(i, (lambda a=a, b=b: (X0[a:b], XR0[a:b], P[a:b])))
                  for i, (a, b) in enumerate((a, min(a + cs, K)) for a in range(0, K, cs))]

        def done(idx: int, Mi: np.ndarray) -> None:
            M[idx * cs: idx * cs + Mi.shape[0]] = Mi

        _run_chunks(payload, chunks, st, cl, done, quiet, K, bdir)
    return BatchResult.from_metrics(M, np.arange(K), _inputs(design, X0, XR0, refs, P),
                                    design.verification.small_tol)


# ---------------------------------------------------------------------------
# Sampling
# ---------------------------------------------------------------------------

_PERMS: dict[tuple[int, int, int], np.ndarray] = {}


def _lhs_perm(seed: int, dim: int, total: int) -> np.ndarray:
    """The stratum of each run in dimension ``dim``: a permutation from (seed, dim)."""
    key = (seed, dim, total)
    if key not in _PERMS:
        if any(k[0] != seed or k[2] != total for k in _PERMS):
            _PERMS.clear()                 # keep one campaign's permutations only
        _PERMS[key] = np.random.default_rng([seed, 1 << 32, dim]).permutation(total)
    return _PERMS[key]


def _mix(x: np.ndarray) -> np.ndarray:
    """splitmix64 finalizer on uint64 arrays (wrapping arithmetic)."""
    x = x + np.uint64(0x9E3779B97F4A7C15)
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def uniforms(seed: int, idx: np.ndarray, d: int) -> np.ndarray:
    """U[0, 1) numbers (len(idx), d): entry (r, j) a hash of (seed, idx[r], j) only.

    Counter-based (splitmix64 of the seed, the run index and the coordinate), so run
    i's sample is the same whatever the chunking, and vectorized.
    """
    with np.errstate(over="ignore"):
        base = _mix(_mix(np.uint64(seed) ^ np.uint64(0x5EED)) ^ idx.astype(np.uint64))
        cols = [_mix(base ^ _mix(np.uint64(j + 1) * np.uint64(0xD1B54A32D192ED03)))
                for j in range(d)]
    if not cols:
        return np.zeros((idx.size, 0))
    bits = np.column_stack(cols) >> np.uint64(11)
    return bits.astype(np.float64) * (1.0 / (1 << 53))


def sample_runs(spec: CampaignSpec, design: Design, start: int, stop: int,
                total: int | None = None, seed: int | None = None) -> dict[str, np.ndarray]:
    """The samples of runs ``start .. stop-1``: columns ``x0[j]``, ``xr0[j]``, parameters.

    Run i depends only on (seed, i) (and, for ``"lhs"``, on the number of runs).
    """
    total = spec.samples if total is None else total
    seed = spec.seed if seed is None else seed
    dims = spec.dimensions(design)
    idx = np.arange(start, stop)
    K, d = idx.size, len(dims)
    if spec.sampling == "grid":
        shape = spec.grid_points or (1,) * d
        G = np.array(np.unravel_index(idx, shape)).T if d else np.zeros((K, 0))
        U = np.where(np.array(shape) > 1, G / np.maximum(np.array(shape) - 1, 1), 0.5)
    else:
        U = uniforms(seed, idx, d)
        if spec.sampling == "lhs":
            for j in range(d):
                U[:, j] = (_lhs_perm(seed, j, total)[idx] + U[:, j]) / total
    cols: dict[str, np.ndarray] = {}
    for key in ("x0", "xr0"):
        fixed = spec.fixed_state(design, key)
        for j, v in enumerate(fixed):
            cols[f"{key}[{j}]"] = np.full(K, float(v))
    for j, (name, lo, hi) in enumerate(dims):
        cols[name] = lo + (hi - lo) * U[:, j]
    return cols


# ---------------------------------------------------------------------------
# Campaign folder
# ---------------------------------------------------------------------------

def _parquet_bytes(table) -> bytes:
    import io

    import pyarrow.parquet as pq

    buf = io.BytesIO()
    pq.write_table(table, buf)
    return buf.getvalue()


def _read_chunk(path: Path, a: int, b: int):
    import pyarrow.parquet as pq

    try:
        t = pq.read_table(path)
    except (OSError, ValueError):
        return None
    if t.num_rows != b - a or "run" not in t.column_names or "tail_max" not in t.column_names:
        return None
    r = t.column("run").to_numpy()
    if r[0] != a or r[-1] != b - 1:
        return None
    return t


#: What a campaign wrote before its folders had a marker (accepted as its own).
LEGACY_ENTRIES = {_META, _CHUNKS, _SUMMARY, _TABLE, "figures"}


def _read_json_at(od: OutputDir, name: str) -> dict[str, Any] | None:
    """A JSON file of the campaign folder (no symbolic link followed); None if missing.

    Raises
    ------
    CampaignError
        A link, not a regular file, or not a JSON object: the folder was changed.
    """
    try:
        fd = os.open(name, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0), dir_fd=od.fd)
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise CampaignError(f"{str(od.path / name)!r} cannot be read ({exc.strerror}; a "
                            f"symbolic link is refused); remove it or use --force") from None
    with os.fdopen(fd, "rb") as fh:
        data = fh.read(1 << 22)
    try:
        doc = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        doc = None
    if not isinstance(doc, dict):
        raise CampaignError(f"{str(od.path / name)!r} was changed: expected the JSON object "
                            f"fsmc campaign wrote; use --force to start over")
    return doc


def _check_meta(path: Path, old: dict[str, Any]) -> None:
    """Refuse a tampered campaign.json (a traceback later otherwise), naming the field."""
    want = {"samples": int, "steps": int, "seed": int, "chunk_size": int, "design_hash": str,
            "spec_hash": str}
    for k, t in want.items():
        v = old.get(k)
        if isinstance(v, bool) or not isinstance(v, t) or (t is int and v < (1 if k != "seed"
                                                                              else 0)):
            raise CampaignError(f"{str(path)!r} was changed: {k} must be "
                                f"{'an integer >= 1' if t is int else 'a string'}, found "
                                f"{v!r}; use --force to start over")


def _prepare_dir(od: OutputDir, meta: dict[str, Any], resume: bool, force: bool) -> OutputDir:
    """Check the campaign folder against ``meta`` (another design, another spec, a
    tampered campaign.json) and prepare ``chunks/``; returns its OutputDir."""
    out = od.path
    old = None if force else _read_json_at(od, _META)
    if old is not None:
        _check_meta(out / _META, old)
        if old.get("design_hash") != meta["design_hash"]:
            raise CampaignError(f"{str(out)!r} holds a campaign of another design "
                                f"({old.get('design', '?')!r}, hash "
                                f"{str(old.get('design_hash'))[:16]}); use --force to replace "
                                f"it or choose another --out")
        if not resume:
            raise CampaignError(f"{str(out)!r} already holds a campaign of this design; use "
                                f"--resume to continue it or --force to start over")
        for k in ("samples", "steps", "seed", "chunk_size", "spec_hash"):
            if old.get(k) != meta[k]:
                raise CampaignError(f"cannot resume {str(out)!r}: its campaign has {k} = "
                                    f"{old.get(k)!r}, this one {meta[k]!r}; use --force to "
                                    f"start over")
    if force:                      # only what a campaign recorded is ever deleted
        for nm in (_CHUNKS, _SUMMARY, _TABLE):
            od.remove(nm)
    chunks = od.subdir(_CHUNKS)
    if old is None:
        od.write_text(_META, to_json(meta) + "\n")
    return chunks


def run_campaign(design: Design, out_dir: str | os.PathLike[str], *,
                 spec: CampaignSpec | None = None, samples: int | None = None,
                 steps: int | None = None, seed: int | None = None, workers: int | None = None,
                 scheduler: str | None = None, client: Any = None, resume: bool = False,
                 force: bool = False, quiet: bool = False, chunk_size: int | None = None,
                 on_chunk: Callable[[int, int], None] | None = None) -> CampaignResult:
    """Run a sampled campaign into ``out_dir`` (Parquet per chunk, resumable).

    Parameters
    ----------
    design : Design
    out_dir : path
        Campaign folder: ``campaign.json`` (settings, design hash), ``chunks/`` (one
        Parquet file per chunk, written atomically), ``runs.parquet`` (all runs) and
        ``summary.json`` (runs, counts per outcome, runs/s, workers, elapsed, hash).
    spec : CampaignSpec, optional
        Default: the design's ``[campaign]`` table.
    samples, steps, seed : int, optional
        Override the spec's.
    workers, scheduler, client
        Execution (see :func:`evaluate_runs`); default in-process.
    resume : bool
        Continue a campaign in ``out_dir``: finished chunks are kept, the rest run.
    force : bool
        Replace a campaign (of any design) in ``out_dir``.
    quiet : bool
        No progress bar (it is shown only on a terminal anyway).
    chunk_size : int, optional
        Runs per chunk (default from the spec, else from the size).
    on_chunk : callable, optional
        ``on_chunk(chunks_done, chunks_total)`` after each chunk is written.

    Raises
    ------
    DesignError
        No spec, bad overrides.
    CampaignError
        The folder holds another campaign, the scheduler is unreachable.
    """
    spec, st, refs = _resolve_campaign(design, spec, samples, steps, seed)
    from fsmc_sym.codegen.generator import cache_root

    cache_root()                     # a planted cache is refused before any work
    t0 = time.perf_counter()
    try:
        od = OutputDir.claim(out_dir, "campaign", force=force, legacy=LEGACY_ENTRIES)
    except PathError as exc:
        raise CampaignError(str(exc)) from None
    with od, executor(workers, scheduler, client) as (cl, nw):
        def cost() -> float | None:
            if cl is None:
                return None
            n = min(spec.samples, CALIBRATION_RUNS)
            X0, XR0, P = _sample_matrices(spec, design, refs, 0, n)
            return _run_cost(cl, _payload(design, refs), X0, XR0, P, st)

        plan = _plan_campaign(design, spec, st, od, nw, chunk_size, resume, force, cost)
        try:
            ran, t_run = _execute_campaign(plan, design, spec, refs, st, cl, quiet, on_chunk)
        finally:
            plan.chunks.close()
        execution = ("in-process" if cl is None else "scheduler" if scheduler else
                     "client" if client is not None else "local-cluster")
        workers_used = nw if cl is not None else 0
        return _write_campaign(plan, design, spec, st, ran, t_run, execution, workers_used,
                               t0)


@dataclass
class _CampaignPlan:
    """The chunks of a campaign folder: settings written to ``campaign.json``, chunk
    bounds and files, the chunk tables already finished and the chunks still to run."""

    out: Path
    meta: dict[str, Any]
    bounds: list[tuple[int, int]]
    paths: list[Path]
    tables: dict[int, Any]
    todo: list[int]
    od: OutputDir
    chunks: OutputDir


def _resolve_campaign(design: Design, spec: CampaignSpec | None, samples: int | None,
                      steps: int | None, seed: int | None
                      ) -> tuple[CampaignSpec, dict[str, Any], list[ParamRef]]:
    """Stage 1 of :func:`run_campaign`: the spec with the overrides applied, the loop
    settings and the varied parameters (DesignError for a missing spec, bad overrides or
    parameters), before any worker starts."""
    spec = spec if spec is not None else design.campaign
    if spec is None:
        raise DesignError("the design has no [campaign] table (and no spec was given); add "
                          "one, see the README section 'Campaigns'")
    spec = _override(spec, samples, seed)
    st = _settings(design, steps if steps is not None else spec.steps)
    refs = [parse_param(p[0], design) for p in spec.parameters]
    check_aliases(refs)
    return spec, st, refs


def _plan_campaign(design: Design, spec: CampaignSpec, st: dict[str, Any], od: OutputDir,
                   nw: int, chunk_size: int | None, resume: bool, force: bool,
                   cost: Callable[[], float | None]) -> _CampaignPlan:
    """Stage 2 of :func:`run_campaign`: the settings (chunk size from ``nw`` workers and
    the cost of a run measured by ``cost()`` -- called only when the size is not given
    and not the resumed campaign's), the output folder validated and prepared
    (:func:`_prepare_dir`, CampaignError), the chunk bounds and, when resuming, the
    chunks already finished (each checked against the spec and design hashes)."""
    N = spec.samples
    cs = chunk_size or spec.chunk_size
    out = od.path
    if cs is not None:
        _chunk_size(N, nw, cs)                  # a bad chunk_size is refused first
    limits.check_campaign(N, st["steps"], sum(s.fuzzy.n_rules for s in design.subsystems),
                          design.n, nw)
    old = _read_json_at(od, _META) if resume and cs is None and not force else None
    if old is not None:
        _check_meta(out / _META, old)
        chunk = old["chunk_size"]
    else:
        chunk = _chunk_size(N, nw, cs, None if cs is not None else cost())
    meta = {"generator": "fsmc_sym.campaign.runner", "design": design.name,
            "design_hash": _design_hash(design), "spec": spec.to_dict(),
            "spec_hash": sha256_text(to_json(spec.to_dict())), "samples": N,
            "steps": st["steps"], "seed": spec.seed, "chunk_size": chunk}
    if -(-N // meta["chunk_size"]) > MAX_CHUNKS:
        raise CampaignError(f"samples = {N} in chunks of chunk_size = {meta['chunk_size']} "
                            f"gives {-(-N // meta['chunk_size'])} chunk files, more than "
                            f"MAX_CHUNKS = {MAX_CHUNKS}; use chunk_size >= "
                            f"{-(-N // MAX_CHUNKS)}")
    chunks = _prepare_dir(od, meta, resume, force)
    cs = meta["chunk_size"]
    bounds = [(a, min(a + cs, N)) for a in range(0, N, cs)]
    paths = [out / _CHUNKS / f"chunk-{i:06d}.parquet" for i in range(len(bounds))]
    chunks.record(*(p.name for p in paths))     # one marker write for every chunk
    tables = _finished_chunks(paths, bounds, meta) if resume else {}
    todo = [i for i in range(len(bounds)) if i not in tables]
    return _CampaignPlan(out, meta, bounds, paths, tables, todo, od, chunks)


def _execute_campaign(plan: _CampaignPlan, design: Design, spec: CampaignSpec,
                      refs: list[ParamRef], st: dict[str, Any], cl: Any, quiet: bool,
                      on_chunk: Callable[[int, int], None] | None) -> tuple[int, float]:
    """Stage 3 of :func:`run_campaign`: sample and run the chunks still to do (in-process
    or on the Dask client ``cl``) with a progress bar, writing each chunk's Parquet file
    as it finishes (into ``plan.tables``) and calling ``on_chunk``.

    Returns
    -------
    ran : int
        Runs evaluated in this session.
    t_run : float
        Seconds spent running them.
    """
    N = spec.samples
    bounds, paths, tables = plan.bounds, plan.paths, plan.tables
    samples_of: dict[int, dict[str, np.ndarray]] = {}

    def make(i: int):
        a, b = bounds[i]
        cols = sample_runs(spec, design, a, b, N)
        samples_of[i] = cols
        return _columns_matrices(cols, design, refs, b - a)

    def done(i: int, M: np.ndarray) -> None:
        a, b = bounds[i]
        res = BatchResult.from_metrics(M, np.arange(a, b), samples_of.pop(i),
                                       design.verification.small_tol)
        t = _stamp(res.to_table(), plan.meta)
        plan.chunks.write_bytes(paths[i].name, _parquet_bytes(t))
        tables[i] = t
        if on_chunk is not None:
            on_chunk(len(tables), len(bounds))

    payload = _payload(design, refs)
    ran = sum(bounds[i][1] - bounds[i][0] for i in plan.todo)
    t_run = time.perf_counter()
    _run_chunks(payload, [(i, (lambda i=i: make(i))) for i in plan.todo], st, cl, done,
                quiet, ran, None)
    return ran, time.perf_counter() - t_run


def _columns_matrices(cols: Mapping[str, np.ndarray], design: Design, refs: list[ParamRef],
                      K: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """X0, XR0 (K, n) and P (K, np) of the sample columns of :func:`sample_runs`."""
    X0 = np.column_stack([cols[f"x0[{j}]"] for j in range(design.n)])
    XR0 = np.column_stack([cols[f"xr0[{j}]"] for j in range(design.n)])
    P = np.column_stack([cols[r.name] for r in refs]) if refs else np.zeros((K, 0))
    return X0, XR0, P


def _sample_matrices(spec: CampaignSpec, design: Design, refs: list[ParamRef], a: int,
                     b: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The inputs of runs ``a .. b-1`` of the campaign ``spec``."""
    return _columns_matrices(sample_runs(spec, design, a, b, spec.samples), design, refs,
                             b - a)


def _write_campaign(plan: _CampaignPlan, design: Design, spec: CampaignSpec,
                    st: dict[str, Any], ran: int, t_run: float, execution: str,
                    workers_used: int, t0: float) -> CampaignResult:
    """Stage 4 of :func:`run_campaign`: concatenate the chunk tables into
    ``runs.parquet`` and write ``summary.json`` (both atomically)."""
    import pyarrow as pa

    from fsmc_sym.campaign._plots import axis_labels

    out, bounds = plan.out, plan.bounds
    table = pa.concat_tables([plan.tables[i] for i in range(len(bounds))])
    plan.od.write_bytes(_TABLE, _parquet_bytes(table))
    summary = {"design": design.name, "design_hash": plan.meta["design_hash"],
               "runs": spec.samples, "runs_this_session": ran,
               "resumed_chunks": len(bounds) - len(plan.todo),
               "counts": with_bounded(BatchResult.from_table(table).counts()),
               "steps": st["steps"],
               "seed": spec.seed, "sampling": spec.sampling,
               "parameters": [list(p) for p in spec.parameters],
               "varied": [list(d) for d in spec.dimensions(design)],
               "axis_labels": axis_labels(design),
               "chunks": len(bounds), "chunk_size": plan.meta["chunk_size"],
               "workers": workers_used,
               "execution": execution, "elapsed_s": time.perf_counter() - t0,
               "runs_elapsed_s": t_run, "runs_per_s": ran / t_run if t_run > 0 else None,
               "convergence_tol": st["tol"], "small_tol": design.verification.small_tol,
               "divergence_threshold": st["thr"]}
    plan.od.write_text(_SUMMARY, to_json(summary) + "\n")
    return CampaignResult(out, table, summary, spec)


def _override(spec: CampaignSpec, samples: int | None, seed: int | None) -> CampaignSpec:
    """The spec with --samples / --seed applied (DesignError for bad values)."""
    if samples is not None:
        if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
            raise DesignError(f"--samples must be an integer >= 1, got {samples!r}")
        if samples > MAX_RUNS:
            raise DesignError(f"--samples must be <= {MAX_RUNS} (the table is held in "
                              f"memory), got {samples}")
        if spec.sampling == "grid" and samples != spec.samples:
            raise DesignError(f"--samples cannot be set for sampling = 'grid' (the grid has "
                              f"{spec.samples} points: the product of grid_points)")
        spec = replace(spec, samples=samples)
    if seed is not None:
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise DesignError(f"--seed must be an integer >= 0, got {seed!r}")
        spec = replace(spec, seed=seed)
    return spec


def _stamp(table, meta: dict[str, Any]):
    """The chunk table with the campaign's spec and design hashes in its schema metadata
    (what :func:`_finished_chunks` checks before a chunk is kept by ``--resume``)."""
    md = dict(table.schema.metadata or {})
    md[b"fsmc.spec_hash"] = meta["spec_hash"].encode()
    md[b"fsmc.design_hash"] = meta["design_hash"].encode()
    return table.replace_schema_metadata(md)


def _finished_chunks(paths: list[Path], bounds: list[tuple[int, int]],
                     meta: dict[str, Any]) -> dict[int, Any]:
    """The chunk files of an earlier session that are complete and of this campaign.

    Raises
    ------
    CampaignError
        A chunk of another spec or design (or without the hashes: written by hand or by
        another campaign), naming the file.
    """
    out = {}
    for i, (a, b) in enumerate(bounds):
        p = paths[i]
        if p.is_symlink():
            raise CampaignError(f"{str(p)!r} is a symbolic link; a campaign folder holds only "
                                f"files fsmc wrote: remove it or use --force")
        if not p.is_file():
            continue
        t = _read_chunk(p, a, b)
        if t is None:
            continue                      # incomplete: run again
        md = t.schema.metadata or {}
        found = (md.get(b"fsmc.spec_hash", b"").decode(errors="replace"),
                 md.get(b"fsmc.design_hash", b"").decode(errors="replace"))
        if found != (meta["spec_hash"], meta["design_hash"]):
            raise CampaignError(f"--resume: {str(p)!r} is not a chunk of this campaign (its "
                                f"spec hash {found[0][:16] or 'missing'}, design hash "
                                f"{found[1][:16] or 'missing'}; expected "
                                f"{meta['spec_hash'][:16]}, {meta['design_hash'][:16]}); "
                                f"remove it or use --force to start over")
        out[i] = t
    return out


# ---------------------------------------------------------------------------
# Result of a campaign
# ---------------------------------------------------------------------------

@dataclass
class CampaignResult:
    """A finished campaign: the per-run table, the summary, figures.

    Attributes
    ----------
    out_dir : pathlib.Path
    table : pyarrow.Table
        One row per run: ``run``, the sample (``x0[j]``, ``xr0[j]``, parameters) and
        the metrics of :class:`BatchResult`.
    summary : dict
        The content of ``summary.json``.
    spec : CampaignSpec or None
    """

    out_dir: Path
    table: Any
    summary: dict[str, Any]
    spec: CampaignSpec | None = None

    @property
    def runs(self) -> BatchResult:
        """The table as a :class:`BatchResult`."""
        return BatchResult.from_table(self.table)

    def counts(self) -> dict[str, int]:
        """Runs per outcome."""
        return self.runs.counts()

    def varied(self) -> list[str]:
        """Columns that vary, in the order of the spec."""
        return [d[0] for d in self.summary.get("varied", [])]

    def plot_region(self, ax=None, x: str | None = None, y: str | None = None):
        """Region of attraction: the runs over two state coordinates, coloured by outcome."""
        from fsmc_sym.campaign._plots import plot_scatter

        st = [c for c in self.varied() if c.startswith(("x0[", "xr0["))]
        ps = (self.spec.plot_state if self.spec is not None else None) or st
        return plot_scatter(self, ax, x or (ps[0] if ps else None),
                            y or (ps[1] if len(ps) > 1 else None), "Region of attraction")

    def plot_outcome_map(self, ax=None, x: str | None = None, y: str | None = None):
        """Outcome map over two parameters (or any two varied columns)."""
        from fsmc_sym.campaign._plots import plot_scatter

        pn = [p[0] for p in self.summary.get("parameters", [])]
        pp = (self.spec.plot_parameters if self.spec is not None else None) or pn or \
            self.varied()
        return plot_scatter(self, ax, x or (pp[0] if pp else None),
                            y or (pp[1] if len(pp) > 1 else None), "Outcome map")

    def plot_histograms(self, ax=None):
        """Histograms of final |e| and of the chattering index."""
        from fsmc_sym.campaign._plots import plot_histograms

        return plot_histograms(self, ax)

    def save_figures(self, out_dir: str | os.PathLike[str] | None = None,
                     formats: tuple[str, ...] = ("png", "svg")) -> list[Path]:
        """Save ``region``, ``outcome_map`` (when two parameters vary) and ``histograms``."""
        from fsmc_sym.base._plotting import figure_bytes, save_figure

        figs = {}
        st = [c for c in self.varied() if c.startswith(("x0[", "xr0["))]
        if len(st) >= 2 or (self.spec is not None and self.spec.plot_state):
            figs["region"] = self.plot_region()
        if len(self.summary.get("parameters", [])) >= 2:
            figs["outcome_map"] = self.plot_outcome_map()
        elif not figs and len(self.varied()) >= 2:
            figs["outcome_map"] = self.plot_outcome_map(x=self.varied()[0],
                                                        y=self.varied()[1])
        figs["histograms"] = self.plot_histograms()
        if out_dir is not None:
            return [save_figure(fig, Path(out_dir) / f"{name}.{fmt}")
                    for name, fig in figs.items() for fmt in formats]
        # the campaign's own figures/: recorded, written without following links
        with OutputDir.claim(self.out_dir, "campaign", legacy=LEGACY_ENTRIES,
                             force=True) as od, \
                od.subdir("figures") as sub:
            paths = []
            for name, fig in figs.items():
                for fmt in formats:
                    paths.append(sub.write_bytes(f"{name}.{fmt}", figure_bytes(fig, fmt)))
        return paths


def load_campaign(out_dir: str | os.PathLike[str]) -> CampaignResult:
    """Read a finished campaign folder (``runs.parquet`` and ``summary.json``)."""
    import pyarrow.parquet as pq

    out = Path(out_dir)
    try:
        summary = json.loads((out / _SUMMARY).read_text(encoding="utf-8"))
        meta = json.loads((out / _META).read_text(encoding="utf-8"))
        table = pq.read_table(out / _TABLE)
    except (OSError, ValueError) as exc:
        raise CampaignError(f"{str(out)!r} is not a finished campaign folder (needs "
                            f"{_META}, {_SUMMARY} and {_TABLE}): {exc}") from None
    where = str(out / _META)
    if not isinstance(summary, dict) or not isinstance(meta, dict):
        raise CampaignError(f"{str(out)!r} was changed: {_SUMMARY} and {_META} must hold JSON "
                            f"objects")
    sd = meta.get("spec")
    if not isinstance(sd, dict) or sha256_text(to_json(sd)) != meta.get("spec_hash"):
        raise CampaignError(f"{where!r} was changed: its spec does not match its spec_hash "
                            f"(rerun the campaign, or use --force to replace it)")
    missing = [c for c in ("run", *_METRIC_COLS) if c not in table.column_names]
    if missing:
        raise CampaignError(f"{str(out / _TABLE)!r} was changed: it lacks the columns "
                            f"{', '.join(missing[:5])}")
    try:
        spec = CampaignSpec(**{k: (tuple(tuple(p) for p in v) if k == "parameters" else
                                   tuple(v) if isinstance(v, list) else v)
                               for k, v in sd.items()})
    except (TypeError, ValueError) as exc:
        raise CampaignError(f"{where!r} was changed: its spec cannot be read ({exc})") from None
    return CampaignResult(out, table, summary, spec)
