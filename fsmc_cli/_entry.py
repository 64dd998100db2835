"""Entry point of the ``fsmc`` console script and of ``python -m fsmc_cli``.

The command imports CasADi, matplotlib and the project (about a second) before
:func:`fsmc_cli.cli.main` installs its signal handlers; a Ctrl-C (or SIGTERM) in that
window ended in a KeyboardInterrupt traceback. :func:`run` installs a start-up handler
first, which exits at once with the usual status (130, 143) and one line, and
:func:`fsmc_cli.cli.main`'s handlers take over once it runs.

(``fsmc verify`` ran Lemma 2's SDPs in a helper process forked here while cvxpy's import
was most of its time; the SDPs no longer import cvxpy, and verify measured faster
without the helper on two shared cores, so there is none.)
"""

from __future__ import annotations

import os
import signal
import sys
from typing import Any

from fsmc_cli._path import drop_working_folder_from_path

__all__ = ["run"]


def _startup_stop(signum: int, frame: Any) -> None:
    name = "Ctrl-C / SIGINT" if signum == signal.SIGINT else signal.Signals(signum).name
    try:
        os.write(2, f"fsmc: error: interrupted ({name})\n".encode())
    finally:
        os._exit(128 + signum)      # nothing was written yet: no clean-up to run


def run(*, drop_working_folder: bool = False) -> None:
    """Import and run the command line; exit with its status."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _startup_stop)
    if drop_working_folder:
        drop_working_folder_from_path()
    from fsmc_cli.cli import main

    sys.exit(main())
