"""The machine description in the benchmarks' results: CPU model and compiler.

Shared by ``bench_codegen.py`` and ``bench_embedded.py`` (both put it in the header of
their section of ``bench/results.md``).
"""

from __future__ import annotations

import subprocess
from pathlib import Path

__all__ = ["cpu_model", "gcc_version"]


def cpu_model(fallback: str) -> str:
    """The ``model name`` of the first CPU in ``/proc/cpuinfo``, else ``fallback``."""
    try:
        for ln in Path("/proc/cpuinfo").read_text().splitlines():
            if ln.startswith("model name"):
                return ln.split(":", 1)[1].strip()
    except OSError:
        pass
    return fallback


def gcc_version() -> str:
    """The first line of ``gcc --version`` (``"gcc ?"`` when it prints nothing)."""
    gcc = subprocess.run(["gcc", "--version"], capture_output=True, text=True).stdout
    return gcc.splitlines()[0] if gcc else "gcc ?"
