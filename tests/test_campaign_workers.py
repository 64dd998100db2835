"""Dask workers that pay off (issue 21, item 5): the chunk size comes from the measured
cost of a run, the number of chunks is a multiple of the workers, the campaign build is
loaded once per worker (not per task), the workers are single-threaded, and the results
do not depend on the number of workers or on the chunking."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import EXAMPLES_DIR
from test_campaign_batch import tables_equal

import fsmc_sym as fs
from fsmc_sym.campaign import runner as R
from fsmc_sym.campaign.runner import evaluate_runs, measure_run_cost, run_batch, run_campaign

STEPS = 60
K = 400


@pytest.fixture(scope="module")
def design():
    return fs.load_design(EXAMPLES_DIR / "chain_n4.toml")


@pytest.fixture(scope="module")
def runs(design):
    rng = np.random.default_rng(7)
    x0 = np.asarray(design.simulation.x0) + rng.uniform(-2.0, 2.0, (K, design.n))
    return {f"x0[{j}]": x0[:, j] for j in range(design.n)}


@pytest.fixture(scope="module")
def reference(design, runs):
    """The in-process batch: one C call for every run."""
    x0 = np.column_stack([runs[f"x0[{j}]"] for j in range(design.n)])
    return run_batch(design, x0=x0, steps=STEPS)


@pytest.fixture(scope="module")
def cluster2():
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cl, Client(cl) as c:
        yield c


def _same(a: R.BatchResult, b: R.BatchResult) -> None:
    assert np.array_equal(a.outcome, b.outcome)
    for k in R._METRIC_COLS[1:]:
        assert np.array_equal(getattr(a, k), getattr(b, k), equal_nan=True), k
    assert np.array_equal(a.run, b.run)


# ---------------------------------------------------------------------------
# Chunk sizes from the cost of a run
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("total, workers, cost", [
    (60_000, 2, 70e-6),        # the bench: 4.2 s of runs on 2 workers
    (60_000, 1, 70e-6), (60_000, 3, 70e-6), (10_001, 2, 1e-3), (80, 2, 25e-3),
    (5_000_000, 4, 70e-6)])
def test_calibrated_chunks_are_a_multiple_of_the_workers_near_the_target(total, workers,
                                                                         cost):
    cs = R._chunk_size(total, workers, None, cost)
    chunks = math.ceil(total / cs)
    assert chunks % workers == 0, (cs, chunks)
    task_s = cs * cost
    per_worker = total * cost / workers
    if per_worker >= R.TARGET_TASK_S:       # long enough to cut: tasks near the target
        assert R.TARGET_TASK_S / 1.5 <= task_s <= 1.5 * R.TARGET_TASK_S, task_s
    else:                                   # one chunk per worker
        assert chunks == workers


def test_calibrated_chunks_respect_the_limits():
    # very cheap runs: bounded by MAX_DASK_CHUNK; very many runs: at most MAX_CHUNKS chunks
    assert R._chunk_size(10**7, 1, None, 1e-3) >= 10**7 // R.MAX_CHUNKS
    assert math.ceil(10**7 / R._chunk_size(10**7, 1, None, 1.0)) <= R.MAX_CHUNKS
    assert R._chunk_size(10**7, 2, None, 1e-9) == R.MAX_DASK_CHUNK
    assert R._chunk_size(1000, 2, 7, 1e-3) == 7           # given: used as given
    assert R._chunk_size(1000, 2, None, None) == 63        # in-process: 8 per worker
    with pytest.raises(fs.CampaignError, match="chunk_size"):
        R._chunk_size(1000, 2, 0, 1e-3)


def test_calibration_measures_cpu_time_of_real_runs(design, runs):
    """_calibrate runs 1, 2, 4, ... runs until CALIBRATION_S of CPU time; its cost per run
    is that of the same runs in-process, within the noise of CPU time."""
    X0, XR0, _refs, P = R._runs_matrices(design, runs)
    payload = R._payload(design, [])
    st = R._settings(design, STEPS)
    cost, n = R._calibrate(payload, X0, XR0, P, st, seconds=0.01)
    assert 1 <= n <= K and (n == K or n & (n + 1) == 0)   # 1 + 2 + 4 + ... = 2^j - 1
    assert 0 < cost < 0.01
    lib = R.load_batch_library(payload)
    import time

    t = time.thread_time()
    lib.run_batch(X0[:n], XR0[:n], P[:n], **st)
    direct = (time.thread_time() - t) / n
    assert direct / 5 < cost < 5 * direct


# ---------------------------------------------------------------------------
# On Dask
# ---------------------------------------------------------------------------

def test_workers_are_single_threaded(cluster2):
    info = cluster2.scheduler_info()["workers"]
    assert len(info) == 2 and all(w["nthreads"] == 1 for w in info.values())
    env = cluster2.run(lambda: {k: __import__("os").environ.get(k) for k in
                                ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")})
    assert all(v == {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
                     "MKL_NUM_THREADS": "1"} for v in env.values()), env


def test_executor_starts_single_threaded_workers():
    with R.executor(2, None, None) as (c, nw):
        info = c.scheduler_info()["workers"]
        assert nw == 2 and [w["nthreads"] for w in info.values()] == [1, 1]


def _lib_ids(client, key: str) -> dict:
    def ident(key=key):
        from fsmc_sym.codegen import _cbatch

        lib = _cbatch._LIBS.get(key)
        return None if lib is None else id(lib)

    return client.run(ident)


def test_results_do_not_depend_on_workers_or_chunking(design, runs, reference, cluster2):
    """1 worker, 2 workers (calibrated chunks), and 2 workers with chunks of 1, 7 and 150
    runs: every metric of every run equal (bit for bit) to the in-process batch; the
    build is loaded once per worker (the same library object before and after)."""
    payload = R._payload(design, [])
    cost = measure_run_cost(cluster2, design, runs, steps=STEPS)
    assert cost > 0
    # measured once per cluster and build, scaled to other horizons (a tune's ladder)
    assert measure_run_cost(cluster2, design, runs, steps=2 * STEPS) == pytest.approx(2 * cost)
    ids = _lib_ids(cluster2, payload["key"])
    assert len(ids) == 2 and None not in ids.values()      # built on every worker
    for cs in (None, 1, 7, 150):
        _same(evaluate_runs(design, runs, steps=STEPS, client=cluster2, chunk_size=cs),
              reference)
    assert _lib_ids(cluster2, payload["key"]) == ids       # not rebuilt or reloaded per task
    _same(evaluate_runs(design, runs, steps=STEPS, workers=1), reference)


def test_campaign_table_same_for_one_and_two_workers(design, cluster2, tmp_path):
    spec = fs.load_design(EXAMPLES_DIR / "campaign_chain_n4.toml").campaign
    d = fs.load_design(EXAMPLES_DIR / "campaign_chain_n4.toml")
    ref = run_campaign(d, tmp_path / "ref", spec=spec, samples=300, steps=STEPS, quiet=True,
                       chunk_size=300)
    two = run_campaign(d, tmp_path / "two", spec=spec, samples=300, steps=STEPS, quiet=True,
                       client=cluster2)
    assert two.summary["chunks"] % 2 == 0
    assert tables_equal(ref.table, two.table)
    one = run_campaign(d, tmp_path / "one", spec=spec, samples=300, steps=STEPS, quiet=True,
                       workers=1, chunk_size=41)
    assert tables_equal(ref.table, one.table)
