"""Entry point of the ``fsmc`` console script and of ``python -m fsmc_cli``.

The command imports CasADi, matplotlib and the project (most of a second) before
:func:`fsmc_cli.cli.main` installs its signal handlers; a Ctrl-C (or SIGTERM) in that
window ended in a KeyboardInterrupt traceback. :func:`run` installs a start-up handler
first, which exits at once with the usual status (130, 143) and one line, and
:func:`fsmc_cli.cli.main`'s handlers take over once it runs.

For ``fsmc verify``, :func:`run` starts the helper process of :mod:`fsmc_cli._helper`
first of all (it imports Clarabel and scipy.sparse for the Lemma 2 SDPs while the
command goes on), before the argument parser and the project are imported; it is closed
(killed if still running) when the command ends, however it ends; the start-up handler
kills it too.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
from typing import Any

from fsmc_cli._path import drop_working_folder_from_path

__all__ = ["run"]

#: The pid of the helper process while it may run (killed by the start-up handler).
_helper_pid: list[int] = []


def _startup_stop(signum: int, frame: Any) -> None:
    name = "Ctrl-C / SIGINT" if signum == signal.SIGINT else signal.Signals(signum).name
    try:
        for pid in _helper_pid:
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)
        os.write(2, f"fsmc: error: interrupted ({name})\n".encode())
    finally:
        os._exit(128 + signum)      # nothing was written yet: no clean-up to run


def _wants_helper(argv: list[str]) -> bool:
    """Whether the command is ``fsmc verify`` with work to do (not ``--help``)."""
    return argv[:1] == ["verify"] and not {"-h", "--help"} & set(argv)


def run(*, drop_working_folder: bool = False) -> None:
    """Import and run the command line; exit with its status."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _startup_stop)
    if drop_working_folder:         # before the helper imports anything
        drop_working_folder_from_path()
    helper = None
    if _wants_helper(sys.argv[1:]):
        from fsmc_cli._helper import VERIFY_IMPORTS, Helper

        helper = Helper.start(VERIFY_IMPORTS)
        if helper is not None:
            _helper_pid.append(helper.pid)
    try:
        from fsmc_cli.cli import main

        code = main(helper=helper)
    finally:
        if helper is not None:
            _helper_pid.clear()
            helper.close()
    sys.exit(code)
