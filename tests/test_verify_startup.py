"""Start-up of ``fsmc verify`` (issue 21 item 3): what it imports, and its helper process.

``fsmc verify`` forks a helper process at its start that imports Clarabel and
scipy.sparse and runs the Lemma 2 SDPs (:mod:`fsmc_cli._helper`) while the command loads
the design and runs the other checks. These tests check, in fresh processes (never timed):

* no process imports cvxpy for a paper example (the SDPs are formulated directly for
  Clarabel, :mod:`verification.lmi`), without the helper (``FSMC_HELPER=0``) either;
* the command itself imports neither Clarabel nor scipy (nor matplotlib, Dask, pandas,
  jinja2) for a paper example, and still reports Lemma 2 solved by Clarabel;
* its JSON and exit code are those of the run without the helper (``FSMC_HELPER=0``),
  apart from wall times;
* the helper: the job runs in the child; a killed child, a failing job and an
  unpicklable job fall back to the parent, with the same result; it is not started
  where it would not be safe or not pay; Ctrl-C / SIGTERM leave no process behind.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import EXAMPLES_DIR

from verification.result import is_wall_time_key

REPO = Path(__file__).resolve().parent.parent
PAPER = str(EXAMPLES_DIR / "paper_numerical.toml")

#: What verify of a paper example must not import in the command's own process.
UNUSED = {"cvxpy", "scipy", "matplotlib", "dask", "distributed", "pandas", "pyarrow",
          "jinja2", "clarabel", "highspy"}


def _env(**extra: str) -> dict[str, str]:
    old = os.environ.get("PYTHONPATH")
    return dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), *filter(None, [old])]),
                **extra)


#: Runs ``fsmc <args>`` like the console script and prints, at the exit of the command's
#: own process (not of its helper, which ends with os._exit), its top-level modules.
_MODULES = r'''
import atexit, os, sys
pid = os.getpid()
def _report():
    if os.getpid() == pid:
        mods = sorted({m.split(".")[0] for m in sys.modules})
        print("MODULES " + " ".join(mods), file=sys.stderr)
atexit.register(_report)
sys.argv = ["fsmc", *sys.argv[1:]]
from fsmc_cli._entry import run
run(drop_working_folder=True)
'''


def _run_verify(*args: str, **env: str) -> tuple[int, str, set[str]]:
    p = subprocess.run([sys.executable, "-c", _MODULES, "verify", *args], cwd=REPO,
                       capture_output=True, text=True, timeout=600, env=_env(**env))
    lines = p.stderr.splitlines()
    mods = [ln for ln in lines if ln.startswith("MODULES ")]
    assert len(mods) == 1, p.stderr[-2000:]
    return p.returncode, p.stdout, set(mods[0].split()[1:])


def _untimed(obj):
    if isinstance(obj, dict):
        return {k: None if is_wall_time_key(str(k)) else _untimed(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_untimed(v) for v in obj]
    return obj


def test_verify_paper_example_imports_no_sdp_stack_in_the_command():
    rc, out, mods = _run_verify(PAPER, "--format", "json")
    assert rc == 1                       # NOT VERIFIED: the certificate's witness
    assert {"casadi", "numpy", "flint", "verification"} <= mods
    assert not UNUSED & mods, sorted(UNUSED & mods)
    doc = json.loads(out)
    l2 = [c for c in doc["checks"] if c["name"] == "lemma2"]
    assert [c["verdict"] for c in l2] == ["PASS", "PASS"]
    # solved by Clarabel all the same, in the helper process, formulated directly
    assert all(c["evidence"]["solver"] == "CLARABEL" and c["evidence"]["modeller"] ==
               "clarabel (direct)" and c["evidence"]["cvxpy_version"] is None for c in l2)
    assert "cvxpy" not in doc["versions"] and doc["versions"]["clarabel"][0].isdigit()


def test_verify_without_helper_imports_no_cvxpy():
    # the check: FSMC_HELPER=0, everything in the command's process
    rc, out, mods = _run_verify(PAPER, "--format", "json", FSMC_HELPER="0")
    assert rc == 1
    assert {"clarabel", "scipy"} <= mods and "cvxpy" not in mods, sorted(mods)
    assert "cvxpy" not in json.loads(out)["versions"]


def test_verify_with_and_without_helper_agree():
    rc1, out1, mods1 = _run_verify(PAPER, "--format", "json")
    rc0, out0, mods0 = _run_verify(PAPER, "--format", "json", FSMC_HELPER="0")
    assert rc1 == rc0 == 1
    assert "clarabel" in mods0 and "clarabel" not in mods1  # FSMC_HELPER=0: in-process SDPs
    assert not (UNUSED - {"scipy", "clarabel"}) & mods0
    assert _untimed(json.loads(out1)) == _untimed(json.loads(out0))


def test_verify_brief_table_with_and_without_helper_is_the_same():
    runs = [subprocess.run([sys.executable, "-m", "fsmc_cli", "verify", PAPER], cwd=REPO,
                           capture_output=True, text=True, timeout=600, env=_env(**e))
            for e in ({}, {"FSMC_HELPER": "0"})]
    assert [p.returncode for p in runs] == [1, 1]
    assert runs[0].stdout == runs[1].stdout and "Lemma 2: D positive definite" in runs[0].stdout
    assert runs[0].stderr == runs[1].stderr == ""


_HELPER = r'''
import os, signal, sys, threading, time
from fsmc_cli._helper import Helper
PARENT = os.getpid()

def pid_job(tag):
    return (tag, os.getpid())

def slow_in_child():
    if os.getpid() != PARENT:
        time.sleep(60)
    return os.getpid()

def failing(x):
    raise ValueError(f"bad {x}")

case = sys.argv[1]
if case == "child":
    h = Helper.start(())
    h.submit(pid_job, "a")
    tag, pid = h.result()
    h.close()
    print(tag, pid != PARENT)
elif case == "killed":
    h = Helper.start(())
    h.submit(slow_in_child)
    os.kill(h._pid, signal.SIGKILL)
    print(h.result() == PARENT)
    h.close()
elif case == "failing":
    h = Helper.start(())
    h.submit(failing, 3)
    try:
        h.result()
    except ValueError as exc:
        print("raised", exc)
    h.close()
elif case == "unpicklable":
    h = Helper.start(())
    h.submit(lambda: os.getpid())          # a lambda does not pickle: run in the parent
    print(h.result() == PARENT)
    h.close()
elif case == "close":
    h = Helper.start(("this_module_does_not_exist_xyz",))
    pid = h._pid
    h.close()
    h.close()                              # idempotent
    try:
        os.waitpid(pid, os.WNOHANG)
        print("zombie or alive")
    except ChildProcessError:
        print("reaped")
elif case == "refused":
    os.environ["FSMC_HELPER"] = "0"
    off = Helper.start(())
    del os.environ["FSMC_HELPER"]
    loaded = Helper.start(("os",))         # already imported: nothing to gain
    ev = threading.Event()
    t = threading.Thread(target=ev.wait)
    t.start()
    threaded = Helper.start(())            # another thread runs: no fork
    ev.set()
    t.join()
    one_core = None
    if hasattr(os, "sched_setaffinity"):   # one core for this process: nothing to overlap
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
        one_core = Helper.start(())
    print(off, loaded, threaded, one_core)
'''


@pytest.mark.parametrize("case, expected", [
    ("child", "a True"),             # the job ran in the child
    ("killed", "True"),              # child killed: the parent computes it
    ("failing", "raised bad 3"),     # the job fails in the child, then in the parent
    ("unpicklable", "True"),
    ("close", "reaped"),
    ("refused", "None None None None"),
])
def test_helper_process(case, expected):
    p = subprocess.run([sys.executable, "-c", _HELPER, case], cwd=REPO, capture_output=True,
                       text=True, timeout=120, env=_env())
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.strip() == expected
    assert "Traceback" not in p.stderr


def _group_gone(pgid: int) -> bool:
    """Whether no process of the process group ``pgid`` is left (within 5 s)."""
    for _ in range(50):
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.1)
    return False


@pytest.mark.parametrize("signum, group, delay", [
    (signal.SIGINT, True, 0.4),      # Ctrl-C in a terminal: the whole group gets it
    (signal.SIGINT, True, 1.2),
    (signal.SIGINT, False, 0.8),     # kill -INT of the command alone
    (signal.SIGTERM, False, 0.8),
])
def test_stopped_verify_leaves_no_helper_behind(signum, group, delay):
    p = subprocess.Popen([sys.executable, "-m", "fsmc_cli", "verify", PAPER], cwd=REPO,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env=_env(), start_new_session=True)
    time.sleep(delay)
    if group:
        os.killpg(p.pid, signum)
    else:
        p.send_signal(signum)
    out, err = p.communicate(timeout=120)
    if p.returncode == 1:            # finished before the signal (a fast machine)
        assert "Lemma 2" in out
    else:
        code = 128 + signum
        assert p.returncode in (code, -signum), (p.returncode, err[-1500:])
        assert "Traceback" not in err
        assert len(err.strip().splitlines()) == 1, err
    assert _group_gone(p.pid)


def test_lemma2_stage_pickles_and_finishes_as_check_lemma2(paper_designs):
    """The helper's job result goes through pickle: the finished check is the in-process
    check_lemma2, evidence and key order included (apart from the solver's wall time)."""
    import pickle

    from fsmc_sym.model.loop import simulate
    from verification import _omega_samples
    from verification._exact import subsystem_exact
    from verification.approximation import g_affine_for_lemma2
    from verification.lmi import check_lemma2, finish_lemma2, solve_lemma2_stage

    design = paper_designs["paper_numerical"]
    smp = _omega_samples(design, simulate(design))
    for i in range(1, design.m + 1):
        C = subsystem_exact(design, i)["C"]
        g = g_affine_for_lemma2(smp[i - 1])
        stage = pickle.loads(pickle.dumps(solve_lemma2_stage(C, subsystem=i, g_affine=g)))
        a, b = finish_lemma2(stage), check_lemma2(C, subsystem=i, g_affine=g)
        da, db = _untimed(a.to_dict()), _untimed(b.to_dict())
        assert json.dumps(da) == json.dumps(db)
        assert a.verdict.value == "PASS" and a.kind == "proof"
