"""fsmc tune's output files and its finalists' execution (issue 21, item 4 and the tune
defects).

* every file of a tune goes through the output-folder rule (OutputDir, dir_fd writes,
  O_NOFOLLOW): a symbolic link planted *during* a run is refused or replaced, and no
  byte is written outside the folder;
* the finalists' and suspects' verifications in forked workers give what the tune
  would compute in-process, and only the ones the tune used are counted.
"""

from __future__ import annotations

import importlib
import json
import os
from pathlib import Path

import pytest
from conftest import make_small_design, make_small_design_dict, to_toml

import fsmc_sym
from fsmc_cli.cli import main
from fsmc_sym.base._files import OutputDir
from fsmc_sym.base.errors import PathError
from tuning.finalists import VerifyCache, default_jobs
from tuning.search import CANDIDATES_FILE, _CandidatesFile
from verification.result import CheckResult, Verdict, VerificationResult

# the modules (tuning re-exports a function named search)
_search_mod = importlib.import_module("tuning.search")
_command_mod = importlib.import_module("tuning.command")


def _design_file(tmp_path: Path, **tune) -> Path:
    raw = make_small_design_dict(steps=30)
    raw["tune"] = {"k1": [0.05, 0.6], "k2": [0.05, 0.6], "switching": ["sat"], "samples": 2,
                   "x0_spread": 0.05} | tune
    p = tmp_path / "small.toml"
    p.write_text(to_toml(raw))
    return p


def _outside(tmp_path: Path, name: str) -> Path:
    victim = tmp_path / "outside" / name
    victim.parent.mkdir(exist_ok=True)
    victim.write_text("not fsmc's\n")
    return victim


def test_a_link_swapped_in_for_candidates_jsonl_between_batches_is_refused(
        tmp_path, monkeypatch, capsys):
    """candidates.jsonl is appended after every batch: a symbolic link put in its place
    after the first batch is refused (exit 2 naming it); the file it points to is not
    touched."""
    p = _design_file(tmp_path)
    out = tmp_path / "o"
    victim = _outside(tmp_path, "victim.jsonl")
    real = _search_mod.evaluate_batch
    calls = []

    def swap_after_first(*a, **kw):
        res = real(*a, **kw)
        calls.append(len(res))
        if len(calls) == 2:      # the first batch was appended: swap the file for a link
            (out / CANDIDATES_FILE).unlink()
            os.symlink(victim, out / CANDIDATES_FILE)
        return res

    monkeypatch.setattr(_search_mod, "evaluate_batch", swap_after_first)
    rc = main(["tune", str(p), "--out", str(out), "--budget", "20", "--seed", "0"])
    err = capsys.readouterr().err
    assert len(calls) >= 2
    assert rc == 2, err
    assert "candidates.jsonl" in err and "symbolic link" in err and "Traceback" not in err
    assert victim.read_text() == "not fsmc's\n"


def test_links_planted_before_the_results_are_written_are_replaced_not_followed(
        tmp_path, monkeypatch, capsys):
    """best.toml, best.verification.json, claim_audit.*, tune.json: links planted after
    the search (so past the check at the start) are replaced by the files; nothing is
    written where they pointed."""
    p = _design_file(tmp_path, finalists=1)
    out = tmp_path / "o"
    names = ("best.toml", "best.verification.json", "claim_audit.json", "claim_audit.png",
             "claim_audit.svg", "tune.json")
    victims = {n: _outside(tmp_path, n) for n in names}
    real = _command_mod._checks

    def plant(*a, **kw):
        for n, v in victims.items():
            os.symlink(v, out / n)
        return real(*a, **kw)

    monkeypatch.setattr(_command_mod, "_checks", plant)
    rc = main(["tune", str(p), "--out", str(out), "--budget", "4", "--seed", "0"])
    err = capsys.readouterr().err
    assert rc in (0, 1), err
    for n, v in victims.items():
        assert v.read_text() == "not fsmc's\n", n
        assert (out / n).is_file() and not (out / n).is_symlink(), n
    best = fsmc_sym.load_design(out / "best.toml")
    assert json.loads((out / "best.verification.json").read_text())["design"] == best.name
    assert json.loads((out / "tune.json").read_text())["candidates"] == 4
    # everything written is in the marker (the rule of every subcommand)
    marker = json.loads((out / ".fsmc-written.json").read_text())
    assert set(names) | {CANDIDATES_FILE} <= set(marker["entries"])


def test_candidates_file_refuses_a_pipe_and_a_link(tmp_path):
    """Read on --resume and appended through the folder's descriptor: a named pipe is not
    waited on, a link is not followed."""
    d = tmp_path / "o"
    d.mkdir()
    os.mkfifo(d / CANDIDATES_FILE)
    with OutputDir.claim(d, "tune", force=True) as od:
        store = _CandidatesFile(od)
        with pytest.raises(PathError, match="a folder, pipe or device"):
            store.load()
    os.unlink(d / CANDIDATES_FILE)
    victim = _outside(tmp_path, "v.jsonl")
    os.symlink(victim, d / CANDIDATES_FILE)
    store = _CandidatesFile(d)
    try:
        with pytest.raises(PathError, match="symbolic link"):
            store.load()
    finally:
        store.close()
    assert victim.read_text() == "not fsmc's\n"


class _PidCache(VerifyCache):
    """A cache whose 'verification' records the process that ran it (no real checks)."""

    def compute(self, design):
        return VerificationResult(design.name, design.hash(), [CheckResult(
            "closed_loop_certificate", "certificate",
            Verdict.PASS if design.subsystems[0].k1 > 0.25 else Verdict.FAIL,
            evidence={"pid": os.getpid(), "k1": design.subsystems[0].k1})])


@pytest.mark.skipif(default_jobs() < 2, reason="needs fork and 2 CPUs")
def test_started_verifications_run_in_forked_workers_and_match_in_process():
    base = make_small_design(steps=30)
    from dataclasses import replace

    designs = [replace(base, subsystems=tuple(replace(s, k1=k) for s in base.subsystems))
               for k in (0.1, 0.2, 0.3)]
    with _PidCache(jobs=2) as cache:
        cache.start(designs)
        got = cache.verify(designs[1])
        assert got.checks[0].evidence["pid"] != os.getpid()    # a worker ran it
        want = _PidCache(jobs=1).verify(designs[1])
        assert want.checks[0].evidence["pid"] == os.getpid()   # in-process
        assert got.checks[0].verdict is want.checks[0].verdict
        assert got.checks[0].evidence["k1"] == want.checks[0].evidence["k1"] == 0.2
        assert len(cache) == 1              # only what the tune asked for is counted
        # the same design under another name: the stored checks under its own name
        renamed = cache.verify(replace(designs[1], name="other"))
        assert renamed.design_name == "other" and len(cache) == 1
    # closed: work never asked for is dropped; a later request runs in-process
    assert cache.verify(designs[2]).checks[0].evidence["pid"] == os.getpid()


def test_one_job_verifies_in_process_lazily():
    base = make_small_design(steps=30)
    cache = _PidCache(jobs=1)
    cache.start([base])                      # nothing started: no worker with one job
    assert cache.verify(base).checks[0].evidence["pid"] == os.getpid()
    assert len(cache) == 1


def test_no_worker_to_be_had_falls_back_to_in_process(monkeypatch):
    """A fork refused by the system (process limits) is no error: the checks run
    in-process when the tune asks for them, with the same result."""
    import multiprocessing

    ctx = multiprocessing.get_context("fork")

    def refuse(*a, **kw):
        raise OSError(11, "Resource temporarily unavailable")

    monkeypatch.setattr(type(ctx), "Pool", refuse)
    base = make_small_design(steps=30)
    with _PidCache(jobs=2) as cache:
        cache.start([base])
        assert cache.verify(base).checks[0].evidence["pid"] == os.getpid()
        assert len(cache) == 1
