"""Ctrl-C in ``fsmc verify`` (the IPOPT stage), ``simulate`` and ``fsmc tune`` (issue 20 item 3).

CasADi's IPOPT interface catches a KeyboardInterrupt raised in its callbacks,
prints a ``KeyboardInterruptException`` warning and returns normally, so the
verification went on and finished its table with exit 1. The solve now runs
under :func:`fsmc_sym.base._signals.deferred_signals`: the command exits 130
with its one-line message, over a sweep of interrupt times that land before,
inside and after the solves.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest
from conftest import EXAMPLES_DIR

from fsmc_sym.base._signals import cancelled, deferred_signals, handle_signals

_WRAPPER = r'''
import os, signal, sys, threading
import casadi as ca
delay = float(sys.argv[1])
_orig, _armed = ca.nlpsol, []
class _Solver:
    def __init__(self, s):
        self._s = s
    def __call__(self, *a, **k):
        if not _armed:       # SIGINT `delay` s after the first IPOPT solve starts
            _armed.append(1)
            threading.Timer(delay, os.kill, (os.getpid(), signal.SIGINT)).start()
        return self._s(*a, **k)
    def __getattr__(self, name):
        return getattr(self._s, name)
ca.nlpsol = lambda *a, **k: _Solver(_orig(*a, **k))
from fsmc_cli.cli import main
sys.exit(main(sys.argv[2:]))
'''


@pytest.mark.parametrize("delay", [0.0, 0.002, 0.02])
def test_verify_interrupted_in_ipopt_exits_130_without_casadi_warning(tmp_path, delay):
    script = tmp_path / "sigint_in_ipopt.py"
    script.write_text(_WRAPPER)
    p = subprocess.run([sys.executable, str(script), str(delay), "verify",
                        str(EXAMPLES_DIR / "paper_numerical.toml")], capture_output=True,
                       text=True, timeout=300, env=dict(os.environ, PYTHONUNBUFFERED="1"))
    assert p.returncode == 130, (p.returncode, p.stderr[-1500:])
    assert "KeyboardInterrupt" not in p.stderr and "Traceback" not in p.stderr
    assert p.stderr.strip().splitlines() == [
        "fsmc: error: interrupted (Ctrl-C / SIGINT); temporary files removed"]
    assert "PASS" not in p.stdout and "FAIL" not in p.stdout      # no table after Ctrl-C


def test_deferred_signals_raise_after_the_block():
    done = []
    with handle_signals(), pytest.raises(KeyboardInterrupt), deferred_signals():
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.05)              # the handler ran: flag set, nothing raised yet
        assert cancelled()
        done.append(True)
    assert done == [True]
    # without a signal the block is transparent
    with handle_signals(), deferred_signals():
        done.append(False)
    assert done == [True, False]


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_simulate_cut_short_by_a_stop_raises_not_indexerror(monkeypatch, signum):
    """fsmc tune's Ctrl-C traceback: a rollout stopped before its first chunk returned no
    step, and building the result raised IndexError in loop._first_bad."""
    import fsmc_sym
    from fsmc_sym.base import _signals
    from fsmc_sym.model import loop

    design = fsmc_sym.load_design(EXAMPLES_DIR / "chain_n4.toml")
    monkeypatch.setattr(loop, "cancelled", lambda: True)      # a stop was requested
    monkeypatch.setattr(_signals, "cancelled", lambda: True)
    monkeypatch.setattr(_signals, "_received", [signum])
    rollout = loop.vm_rollout(design)
    monkeypatch.setattr(loop, "vm_rollout", lambda *a, **k: rollout)
    expected = KeyboardInterrupt if signum == signal.SIGINT else _signals.Terminated
    with pytest.raises(expected):
        loop.simulate(design)


@pytest.mark.parametrize("with_file", [False, True])
def test_tune_interrupted_says_one_line_and_kept_only_when_true(tmp_path, monkeypatch,
                                                                capsys, with_file):
    import tuning.command
    from fsmc_cli.cli import main

    out = tmp_path / "ti"

    def interrupted(*a, **k):
        if with_file:
            (out / "candidates.jsonl").write_text("{}\n")
        raise KeyboardInterrupt

    monkeypatch.setattr(tuning.command, "run_tune", interrupted)
    assert main(["tune", str(EXAMPLES_DIR / "paper_numerical.toml"), "--out", str(out),
                 "--budget", "5"]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("fsmc: error: interrupted (Ctrl-C / SIGINT)")
    assert ("kept in" in err[0]) == with_file
    if with_file:
        assert f"kept in {out / 'candidates.jsonl'} (continue with --resume)" in err[0]
    else:
        assert not out.exists()          # the folder made for the run is gone again


@pytest.mark.parametrize("delay", [0.1, 0.25, 0.45])
def test_ctrl_c_while_starting_is_quiet(delay):
    """Ctrl-C while `python -m fsmc_cli` still imports CasADi & co. (the first ~0.5 s:
    the whole verify of this example takes ~0.9 s, bench/results_startup.md): exit 130 and
    one line, no KeyboardInterrupt traceback."""
    p = subprocess.Popen([sys.executable, "-m", "fsmc_cli", "verify",
                          str(EXAMPLES_DIR / "paper_numerical.toml")],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(delay)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=120)
    # 130, or killed by SIGINT itself (-2; the shell's $? is 130 as well): seen now and then
    # when the signal lands while the interpreter winds down after the message
    assert p.returncode in (130, -signal.SIGINT), (p.returncode, err[-1500:])
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("fsmc: error: interrupted (Ctrl-C / SIGINT)")
    assert "PASS" not in out


def test_console_script_is_the_quiet_entry_point():
    import tomllib

    meta = tomllib.loads((EXAMPLES_DIR.parent / "pyproject.toml").read_text())
    assert meta["project"]["scripts"]["fsmc"] == "fsmc_cli._entry:run"
