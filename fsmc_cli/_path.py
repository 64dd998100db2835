"""The working folder off ``sys.path`` (``python -m fsmc_cli``), before any lazy import."""

from __future__ import annotations

import os
import sys

__all__ = ["drop_working_folder_from_path"]


def drop_working_folder_from_path() -> None:
    """``python -m`` puts the working folder first on sys.path: take it out again, so
    that later imports (a user plant module, lazily imported packages) never come
    from the working folder implicitly; they come from PYTHONPATH and the installed
    packages, as with the ``fsmc`` console script."""
    if sys.flags.safe_path or not sys.path:
        return
    first = sys.path[0]
    if first in ("", ".") or os.path.abspath(first) == os.getcwd():
        sys.path.pop(0)
