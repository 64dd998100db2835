"""Start-up of ``fsmc verify`` (issue 21 item 3): what it imports, and how it stops.

These tests check, in fresh processes (never timed):

* verify of a paper example imports no cvxpy (nor matplotlib, Dask, pandas, jinja2):
  Lemma 2's SDPs are formulated directly for Clarabel (:mod:`verification.lmi`), and
  the evidence and the tool versions say so;
* Ctrl-C / SIGTERM during start-up end it with one line and leave no process behind;
* a Lemma 2 stage pickles and finishes as :func:`verification.lmi.check_lemma2`.

(The helper process that imported cvxpy beside the command is gone: without cvxpy,
verify measured faster in one process on two shared cores.)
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

#: What verify of a paper example must not import (Lemma 2's SDPs need only Clarabel and
#: scipy.sparse).
UNUSED = {"cvxpy", "matplotlib", "dask", "distributed", "pandas", "pyarrow", "jinja2",
          "highspy", "osqp", "scs", "ecos"}


def _env(**extra: str) -> dict[str, str]:
    old = os.environ.get("PYTHONPATH")
    return dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), *filter(None, [old])]),
                **extra)


#: Runs ``fsmc <args>`` like the console script and prints, at the exit of the command's
#: process, its top-level modules.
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


def test_verify_paper_example_imports_no_cvxpy():
    # FSMC_HELPER=0 as the issue states it (the helper process is gone: the variable does
    # nothing now, and the command runs in one process either way)
    rc, out, mods = _run_verify(PAPER, "--format", "json", FSMC_HELPER="0")
    assert rc == 1                       # NOT VERIFIED: the certificate's witness
    assert {"casadi", "numpy", "flint", "verification", "clarabel", "scipy"} <= mods
    assert not UNUSED & mods, sorted(UNUSED & mods)
    doc = json.loads(out)
    l2 = [c for c in doc["checks"] if c["name"] == "lemma2"]
    assert [c["verdict"] for c in l2] == ["PASS", "PASS"]
    # solved by Clarabel, formulated directly: cvxpy neither used nor reported
    assert all(c["evidence"]["solver"] == "CLARABEL" and c["evidence"]["modeller"] ==
               "clarabel (direct)" and c["evidence"]["cvxpy_version"] is None for c in l2)
    assert "cvxpy" not in doc["versions"] and doc["versions"]["clarabel"][0].isdigit()


def test_verify_brief_table_has_lemma2_and_no_stderr():
    p = subprocess.run([sys.executable, "-m", "fsmc_cli", "verify", PAPER], cwd=REPO,
                       capture_output=True, text=True, timeout=600, env=_env())
    assert p.returncode == 1
    assert "Lemma 2: D positive definite" in p.stdout and p.stderr == ""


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
def test_stopped_verify_leaves_no_process_behind(signum, group, delay):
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
    """A Lemma 2 stage pickles, and the finished check is check_lemma2, evidence and key
    order included (apart from the solver's wall time)."""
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
