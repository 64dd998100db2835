"""fsmc campaign: same table in-process, on 2 local workers and on an external Dask
scheduler; a worker killed mid-campaign; the client killed, then --resume; bad input."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import EXAMPLES_DIR
from test_campaign_batch import tables_equal

import fsmc_sym as fs
from fsmc_cli.cli import main
from fsmc_sym.campaign.runner import load_campaign, run_campaign

DESIGN = EXAMPLES_DIR / "campaign_chain_n4.toml"
SAMPLES = 600
STEPS = 100


@pytest.fixture(scope="module")
def design():
    return fs.load_design(DESIGN)


@pytest.fixture(scope="module")
def reference(design, tmp_path_factory):
    """The in-process campaign (one chunk size) that every other execution must equal."""
    out = tmp_path_factory.mktemp("ref")
    return run_campaign(design, out, samples=SAMPLES, steps=STEPS, quiet=True,
                        chunk_size=SAMPLES).table


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _fsmc(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "fsmc_cli.cli", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


@pytest.mark.slow
def test_two_local_workers_and_a_killed_worker_give_the_same_table(design, reference,
                                                                   tmp_path, monkeypatch):
    """2 local workers, small chunks; one worker process is SIGKILLed after the first chunk:
    Dask reruns its chunks; the table equals the in-process one (no run lost or doubled)."""
    from distributed import Client, LocalCluster

    monkeypatch.setenv("FSMC_CACHE", str(tmp_path / "cache"))   # workers compile from source
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                           dashboard_address=None)
    client = Client(cluster)
    killed = []

    def kill_one(done: int, total: int) -> None:
        if not killed:
            pids = client.run(os.getpid)
            pid = sorted(pids.values())[0]
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    try:
        res = run_campaign(design, tmp_path / "c", samples=SAMPLES, steps=STEPS, quiet=True,
                           client=client, chunk_size=25, on_chunk=kill_one)
    finally:
        client.close()
        cluster.close()
    assert killed, "no worker was killed"
    assert res.table.column("run").to_pylist() == list(range(SAMPLES))
    assert tables_equal(res.table, reference)
    assert (tmp_path / "cache").is_dir() and any((tmp_path / "cache").iterdir())
    # --workers 2 through the public path (its own LocalCluster), other chunking
    res2 = run_campaign(design, tmp_path / "c2", samples=SAMPLES, steps=STEPS, quiet=True,
                        workers=2, chunk_size=90)
    assert res2.summary["workers"] == 2 and res2.summary["execution"] == "local-cluster"
    assert tables_equal(res2.table, reference)


@pytest.mark.slow
def test_external_scheduler_and_worker(design, reference, tmp_path):
    """`dask scheduler` + `dask worker` on 127.0.0.1, started and stopped here."""
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    env = dict(os.environ, FSMC_CACHE=str(tmp_path / "wcache"))
    dask = [sys.executable, "-m", "dask"]
    sched = subprocess.Popen([*dask, "scheduler", "--host", "127.0.0.1", "--port", str(port),
                              "--no-dashboard"], stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL, env=env)
    worker = subprocess.Popen([*dask, "worker", addr, "--nthreads", "1", "--nworkers", "1",
                               "--no-dashboard"], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, env=env)
    try:
        from distributed import Client

        deadline = time.monotonic() + 60
        while True:
            try:
                with Client(addr, timeout=5) as c:
                    c.wait_for_workers(1, timeout=30)
                break
            except (OSError, TimeoutError):
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)
        out = tmp_path / "c"
        p = _fsmc("campaign", str(DESIGN), "--out", str(out), "--samples", str(SAMPLES),
                  "--steps", str(STEPS), "--scheduler", addr, "--quiet")
        _o, e = p.communicate(timeout=120)
        assert p.returncode == 0, e
        res = load_campaign(out)
        assert res.summary["execution"] == "scheduler" and res.summary["workers"] == 1
        assert tables_equal(res.table, reference)
        assert any((tmp_path / "wcache").iterdir()), "the worker did not build the library"
    finally:
        for proc in (worker, sched):
            proc.terminate()
        for proc in (worker, sched):
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()


@pytest.mark.slow
def test_client_killed_then_resume(design, tmp_path):
    """SIGKILL the `fsmc campaign` process after some chunks; --resume completes it with
    every run exactly once, equal to an uninterrupted campaign."""
    samples, steps = 2000, 1500       # within MAX_CAMPAIGN_WORK (fsmc_sym.base.limits)
    out = tmp_path / "c"
    p = _fsmc("campaign", str(DESIGN), "--out", str(out), "--samples", str(samples),
              "--steps", str(steps), "--quiet")
    chunks = out / "chunks"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and p.poll() is None:
        if chunks.is_dir() and len(list(chunks.glob("chunk-*.parquet"))) >= 2:
            break
        time.sleep(0.02)
    assert p.poll() is None, "the campaign finished before it could be killed"
    p.send_signal(signal.SIGKILL)
    p.wait()
    done_before = len(list(chunks.glob("chunk-*.parquet")))
    assert not (out / "runs.parquet").exists()
    assert 2 <= done_before < 8
    assert main(["campaign", str(DESIGN), "--out", str(out), "--samples", str(samples),
                 "--steps", str(steps), "--quiet"]) == 2      # refused without --resume
    assert main(["campaign", str(DESIGN), "--out", str(out), "--samples", str(samples),
                 "--steps", str(steps), "--resume", "--quiet"]) == 0
    res = load_campaign(out)
    assert res.summary["resumed_chunks"] >= done_before
    assert res.summary["runs_this_session"] < samples
    runs = res.table.column("run").to_numpy()
    assert np.array_equal(runs, np.arange(samples))
    full = run_campaign(design, tmp_path / "full", samples=samples, steps=steps, quiet=True)
    assert tables_equal(res.table, full.table)
    assert not [q for q in chunks.iterdir()
                if q.name.startswith(".") and q.name != ".fsmc-written.json"]   # its marker


def test_cli_campaign_no_figures(tmp_path, capsys):
    """--no-figures: the table and the summary, no figures folder (issue 21, item 6)."""
    out = tmp_path / "c"
    assert main(["campaign", str(DESIGN), "--out", str(out), "--samples", "40",
                 "--steps", "30", "--no-figures", "--quiet"]) == 0
    assert "(no figures: --no-figures)" in capsys.readouterr().out
    assert (out / "runs.parquet").is_file() and (out / "summary.json").is_file()
    assert not (out / "figures").exists()


def test_cli_campaign_writes_table_summary_and_figures(tmp_path, capsys):
    out = tmp_path / "c"
    assert main(["campaign", str(DESIGN), "--out", str(out), "--samples", "120",
                 "--steps", "60", "--seed", "3"]) == 0
    cap = capsys.readouterr()
    text = cap.out
    assert cap.err == ""            # no progress bar when stderr is not a terminal
    res = load_campaign(out)
    s = res.summary
    classes = {k: v for k, v in s["counts"].items() if k != "bounded"}
    assert list(classes) == ["converged", "small", "large", "diverged"]
    assert s["runs"] == 120 and sum(classes.values()) == 120 and s["seed"] == 3
    assert s["counts"]["bounded"] == classes["small"] + classes["large"]   # for old readers
    assert s["small_tol"] == 1.0 and s["convergence_tol"] == 0.01
    assert ", ".join(f"{k} {v}" for k, v in classes.items()) in text
    assert s["design_hash"] == fs.load_design(DESIGN).hash() and s["runs_per_s"] > 0
    assert f"{s['runs']} runs of 60 steps" in text
    assert "3 figures (PNG and SVG) in" in text     # region, outcome_map, histograms
    for name in ("region", "outcome_map", "histograms"):
        for fmt in ("png", "svg"):
            assert (out / "figures" / f"{name}.{fmt}").stat().st_size > 1000
    assert res.counts() == classes
    # the same again: refused without --resume / --force, replaced with --force
    assert main(["campaign", str(DESIGN), "--out", str(out), "--samples", "120", "--steps",
                 "60", "--seed", "3", "--quiet"]) == 2
    assert "--resume" in capsys.readouterr().err


def _cli_err(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err


def test_cli_campaign_bad_input_exits_2(tmp_path, capsys):
    out = str(tmp_path / "c")
    assert "--samples must be an integer >= 1, got 0" in _cli_err(
        capsys, ["campaign", str(DESIGN), "--out", out, "--samples", "0"])
    assert "--samples must be an integer >= 1, got -3" in _cli_err(
        capsys, ["campaign", str(DESIGN), "--out", out, "--samples", "-3"])
    assert "--samples must be <= 5000000" in _cli_err(
        capsys, ["campaign", str(DESIGN), "--out", out, "--samples", "6000000"])
    assert "workers must be an integer >= 1, got 0" in _cli_err(
        capsys, ["campaign", str(DESIGN), "--out", out, "--workers", "0"])
    assert "no [campaign] table" in _cli_err(
        capsys, ["campaign", str(EXAMPLES_DIR / "chain_n4.toml"), "--out", out])
    bad = tmp_path / "bad.toml"
    bad.write_text(DESIGN.read_text().replace('k1 = [0.0, 2.4]', 'k9 = [0.0, 2.4]'))
    assert "unknown campaign parameter 'k9'" in _cli_err(capsys, ["campaign", str(bad),
                                                                  "--out", out])
    bad.write_text(DESIGN.read_text().replace('k1 = [0.0, 2.4]', 'k1 = [2.4, 0.0]'))
    assert "inverted range" in _cli_err(capsys, ["campaign", str(bad), "--out", out])
    # a folder holding another design's campaign: refused (nothing lost), unless --force
    assert main(["campaign", str(DESIGN), "--out", out, "--samples", "20", "--steps", "20",
                 "--quiet"]) == 0
    before = sorted(p.name for p in (tmp_path / "c" / "chunks").iterdir())
    other = tmp_path / "other.toml"
    other.write_text(DESIGN.read_text().replace('name = "campaign_chain_n4"',
                                                'name = "other"'))
    err = _cli_err(capsys, ["campaign", str(other), "--out", out, "--samples", "20",
                            "--resume"])
    assert "another design" in err and "--force" in err
    assert sorted(p.name for p in (tmp_path / "c" / "chunks").iterdir()) == before
    assert main(["campaign", str(other), "--out", out, "--samples", "20", "--steps", "20",
                 "--force", "--quiet"]) == 0
    assert load_campaign(out).summary["design"] == "other"
    # resume with other settings is refused
    assert "samples = 20" in _cli_err(capsys, ["campaign", str(other), "--out", out,
                                               "--samples", "30", "--steps", "20",
                                               "--resume"])


def test_cli_unreachable_scheduler_exits_2_quickly(tmp_path, capsys):
    port = _free_port()
    t0 = time.monotonic()
    err = _cli_err(capsys, ["campaign", str(DESIGN), "--out", str(tmp_path / "c"),
                            "--samples", "10", "--scheduler", f"tcp://127.0.0.1:{port}"])
    assert time.monotonic() - t0 < 10
    assert f"cannot reach the Dask scheduler at tcp://127.0.0.1:{port}" in err
    assert "must be an address like tcp://host:port" in _cli_err(
        capsys, ["campaign", str(DESIGN), "--out", str(tmp_path / "c"), "--scheduler",
                 "localhost"])
    assert not (tmp_path / "c" / "runs.parquet").exists()


@pytest.mark.slow
def test_report_with_campaign(tmp_path, capsys):
    """fsmc report DESIGN --campaign DIR adds the counts, settings and figures."""
    from conftest import make_small_design_dict, to_toml

    raw = make_small_design_dict(steps=60)
    raw["campaign"] = {"samples": 50, "sampling": "lhs", "x0_lower": [-1, -1],
                       "x0_upper": [1, 1], "parameters": {"k1": [0.0, 0.5],
                                                          "plant.coupling": [0.0, 0.4]}}
    src = tmp_path / "small.toml"
    src.write_text(to_toml(raw))
    camp = tmp_path / "camp"
    assert main(["campaign", str(src), "--out", str(camp), "--quiet"]) == 0
    counts = load_campaign(camp).summary["counts"]
    rep = tmp_path / "rep"
    assert main(["report", str(src), "--out", str(rep), "--campaign", str(camp)]) in (0, 1)
    html = (rep / "index.html").read_text()
    md = (rep / "report.md").read_text()
    assert '<h2 id="campaign">Campaign</h2>' in html and "## Campaign" in md
    assert "--campaign " in md.split("Generated on")[-1]
    plain = md.replace("\\", "")                  # Markdown escapes of [ ] _ ...
    for k, v in counts.items():
        assert (f"| runs {k} | {v} |" in plain) is (k != "bounded")
    assert "| varied plant.coupling | [0, 0.4] |" in plain
    for name in ("campaign_region", "campaign_outcome_map", "campaign_histograms"):
        assert (rep / "figures" / f"{name}.svg").is_file()
        assert f"figures/{name}.png" in plain
    # a campaign of another design is refused with exit 2, the old report kept
    other = tmp_path / "other.toml"
    other.write_text(to_toml({**raw, "name": "other"}))
    assert main(["report", str(other), "--out", str(rep), "--campaign", str(camp)]) == 2
    assert "another design" in capsys.readouterr().err
    assert (rep / "index.html").read_text() == html
    assert main(["report", str(src), "--out", str(rep), "--campaign",
                 str(tmp_path / "nothing")]) == 2


@pytest.mark.slow
def test_ctrl_c_keeps_finished_chunks(tmp_path):
    """SIGINT mid-campaign: exit 130 with a message (no traceback), finished chunks kept,
    no temporary files left."""
    out = tmp_path / "c"
    p = _fsmc("campaign", str(DESIGN), "--out", str(out), "--samples", "2000", "--steps",
              "1500", "--quiet")                 # within MAX_CAMPAIGN_WORK
    chunks = out / "chunks"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and p.poll() is None:
        if chunks.is_dir() and list(chunks.glob("chunk-*.parquet")):
            break
        time.sleep(0.02)
    assert p.poll() is None, "the campaign finished before it could be interrupted"
    p.send_signal(signal.SIGINT)
    _o, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert "interrupted" in err and "--resume" in err and "Traceback" not in err
    assert list(chunks.glob("chunk-*.parquet"))
    assert not [q for q in chunks.iterdir()
                if q.name.startswith(".") and q.name != ".fsmc-written.json"]   # its marker
    assert not (out / "runs.parquet").exists()
