"""Outcome classes converged / small / large / diverged (issue 20, item 5).

"bounded" covered runs ending with |e| = 5.8e7. The classes now say what they
mean, with the threshold ``verification.small_tol`` in the design; the compiled
batch keeps its codes 0/1/2 and returns tail max(|e|, |S|), from which small /
large is derived; summary.json keeps "bounded" = small + large for old readers.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import EXAMPLES_DIR, REPO_ROOT

import fsmc_sym as fs
from fsmc_sym.base.errors import DesignError
from fsmc_sym.campaign.runner import BatchResult, run_batch
from fsmc_sym.design.schema import VerificationSettings, load_design
from fsmc_sym.model.outcome import (
    OUTCOMES,
    SMALL_TOL,
    classes_of_codes,
    classify,
    tail_steps,
    with_bounded,
)

CHAIN = EXAMPLES_DIR / "campaign_chain_n4.toml"


def test_classify_at_and_around_each_threshold():
    tol, small = 0.01, 1.0
    assert OUTCOMES == ("converged", "small", "large", "diverged")
    assert classify(True, 0.0, tol, small) == "diverged"
    assert classify(False, np.nextafter(tol, 0), tol, small) == "converged"
    assert classify(False, tol, tol, small) == "small"            # < tol is strict
    assert classify(False, np.nextafter(small, 0), tol, small) == "small"
    assert classify(False, small, tol, small) == "large"          # < small_tol is strict
    assert classify(False, 5.8e7, tol, small) == "large"
    assert classify(False, float("nan"), tol, small) == "large"   # never converged or small
    assert classify(False, 0.5, tol) == "small" and SMALL_TOL == 1.0


def test_codes_split_by_tail_max_and_bounded_is_small_plus_large():
    codes = np.array([0, 1, 1, 1, 2])
    tail = np.array([0.001, 0.5, 1.0, 3.0, np.nan])
    got = classes_of_codes(codes, tail, 1.0)
    assert got.tolist() == ["converged", "small", "large", "large", "diverged"]
    assert classes_of_codes(codes, tail, 10.0).tolist()[1:4] == ["small"] * 3
    with pytest.raises(ValueError, match="0, 1 or 2, got 3"):
        classes_of_codes(np.array([0, 3]), np.zeros(2))
    c = {"converged": 2, "small": 3, "large": 4, "diverged": 1}
    assert with_bounded(c) == {**c, "bounded": 7}


def _design_with(verification: str):
    """The chain campaign design with a [verification] table added."""
    text = CHAIN.read_text()
    assert "[verification]" not in text
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "campaign_chain_n4.toml"
        p.write_text(text + "\n[verification]\n" + verification + "\n")
        return load_design(p)


def test_small_tol_in_the_design_validated():
    assert VerificationSettings().small_tol == SMALL_TOL
    d = load_design(CHAIN)
    assert d.verification.small_tol == 1.0
    assert _design_with("small_tol = 0.25").verification.small_tol == 0.25
    # a larger convergence_tol lifts the default (a converged run is small)
    assert _design_with("convergence_tol = 2.0").verification.small_tol == 2.0
    for text, words in (("small_tol = 0.001", ("verification.small_tol", ">=", "0.01",
                                               "got 0.001")),
                        ("small_tol = -1", ("verification.small_tol", "> 0", "got -1")),
                        ('small_tol = "big"', ("verification.small_tol", "number", "str")),
                        ("small_tol = nan", ("verification.small_tol", "finite"))):
        with pytest.raises(DesignError) as exc:
            _design_with(text)
        for w in words:
            assert w in str(exc.value), (text, str(exc.value))


def test_hash_unchanged_by_the_default_changed_by_another_small_tol():
    d = load_design(CHAIN)
    assert _design_with("small_tol = 1.0").hash() == d.hash()
    assert _design_with("small_tol = 0.5").hash() != d.hash()


def test_bad_small_tol_exits_2_naming_it(tmp_path):
    p = tmp_path / "d.toml"
    p.write_text(CHAIN.read_text() + "\n[verification]\nsmall_tol = 0.0\n")
    run = subprocess.run([sys.executable, "-m", "fsmc_cli", "verify", str(p)], cwd=REPO_ROOT,
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2
    assert "verification.small_tol must be > 0, got 0" in run.stderr
    assert "Traceback" not in run.stderr


def _runs(K: int = 40):
    rng = np.random.default_rng(7)
    return rng.uniform(-3.0, 3.0, (K, 4)), {"k1": rng.uniform(0.0, 2.4, K)}


def test_batch_tail_max_is_the_simulations_and_decides_the_class():
    d = load_design(CHAIN)
    steps = 60
    b = run_batch(d, steps=steps)                  # the design's x0: equal to fs.simulate
    res = fs.simulate(replace(d, simulation=replace(d.simulation, steps=steps)))
    tail = tail_steps(steps)
    want = max(np.max(np.abs(res.e[-tail:])), np.max(np.abs(res.S[-tail:])))
    assert b.tail_max[0] == want
    assert b.outcome[0] == classify(res.diverged, want, d.verification.convergence_tol)
    x0, params = _runs()
    b = run_batch(d, x0=x0, params=params, steps=steps)
    fin = b.outcome != "diverged"
    assert np.all(np.isfinite(b.tail_max[fin])) and np.all(np.isnan(b.tail_max[~fin]))
    again = [classify(not f, t, d.verification.convergence_tol, 1.0)
             for f, t in zip(fin, b.tail_max, strict=True)]
    assert b.outcome.tolist() == again
    assert set(b.counts()) == set(OUTCOMES) and sum(b.counts().values()) == len(b)
    assert {"small", "large"} <= set(b.outcome), b.counts()     # both occur in this sample


def test_small_tol_moves_runs_between_small_and_large_only():
    x0, params = _runs()
    base = load_design(CHAIN)
    lo = run_batch(_design_with("small_tol = 0.01"), x0=x0, params=params, steps=60).counts()
    mid = run_batch(base, x0=x0, params=params, steps=60).counts()
    hi = run_batch(_design_with("small_tol = 1e7"), x0=x0, params=params, steps=60).counts()
    for c in (lo, hi):
        assert (c["converged"], c["diverged"]) == (mid["converged"], mid["diverged"])
        assert c["small"] + c["large"] == mid["small"] + mid["large"]
    assert lo["small"] == 0 and hi["large"] == 0 and 0 < mid["small"] < hi["small"]


def test_table_of_an_older_campaign_still_reads():
    """A runs.parquet of before issue 20: no tail_max, outcome "bounded"; it loads and plots."""
    import pyarrow as pa

    from fsmc_sym.campaign._plots import plot_histograms

    x0, params = _runs(12)
    t = run_batch(load_design(CHAIN), x0=x0, params=params, steps=60).to_table()
    assert "tail_max" in t.column_names
    new = np.asarray(t.column("outcome").to_pylist())
    assert {"small", "large"} & set(new), new
    was = np.where(np.isin(new, ("small", "large")), "bounded", new)
    old = t.drop(["tail_max"])
    old = old.set_column(old.column_names.index("outcome"), "outcome", pa.array(was))
    b = BatchResult.from_table(old)
    assert np.all(np.isnan(b.tail_max)) and b.outcome.tolist() == was.tolist()
    fig = plot_histograms(SimpleNamespace(table=old, summary={"design": "old"}))
    labels = {x.get_text() for ax in fig.axes if ax.get_legend()
              for x in ax.get_legend().get_texts()}
    assert "bounded" in labels and labels <= {"converged", "bounded", "diverged"}


@pytest.mark.parametrize("small_tol", ["", "small_tol = 0.02", "small_tol = 1e7"])
def test_verify_names_the_same_class_as_the_campaign(small_tol):
    from verification.closed_loop import check_closed_loop_simulation

    d = _design_with(small_tol) if small_tol else load_design(CHAIN)
    c = check_closed_loop_simulation(d, fs.simulate(d))
    want = run_batch(d).outcome[0]                 # the design's x0 and horizon
    assert c.evidence["outcome"] == want
    assert want == {"": "small", "small_tol = 0.02": "large", "small_tol = 1e7": "small"}[
        small_tol]                                 # tail max 0.151 (measured)
    assert f"outcome {want}" in c.message and "bounded" not in c.message


def test_resume_reruns_chunks_written_before_the_classes(tmp_path):
    """A chunk without tail_max (written before issue 20) is run again on --resume."""
    import pyarrow.parquet as pq

    from fsmc_sym.campaign.runner import run_campaign

    d = load_design(CHAIN)
    first = run_campaign(d, tmp_path / "c", samples=60, steps=40, quiet=True, chunk_size=20)
    chunks = sorted((tmp_path / "c" / "chunks").glob("chunk-*.parquet"))
    assert len(chunks) == 3
    pq.write_table(pq.read_table(chunks[1]).drop(["tail_max"]), chunks[1])
    again = run_campaign(d, tmp_path / "c", samples=60, steps=40, quiet=True, resume=True)
    s = again.summary
    assert s["resumed_chunks"] == 2 and s["runs_this_session"] == 20
    assert s["counts"] == first.summary["counts"]
    assert s["counts"]["bounded"] == s["counts"]["small"] + s["counts"]["large"]
