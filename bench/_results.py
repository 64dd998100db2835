"""Machine-readable sidecars of the benchmarks: ``bench/results_<name>.json``.

Each benchmark writes, beside its Markdown (``bench/results.md`` or its own file), the
rows of its targets table -- target, measured, verdict -- with the command that measured
them, the date, the machine and its load average (:func:`write_results`).
``bench/readme_tables.py`` builds the README's performance table from these files only,
so no figure of that table is typed by hand.

:func:`table_rows` reads the rows of a Markdown table the benchmark has just rendered
(for the benchmarks that only build the table as text).
"""

from __future__ import annotations

import datetime
import json
import os
import platform
import re
import shlex
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

from fsmc_sym.base._io import atomic_write_text

__all__ = ["write_results", "read_results", "table_rows", "sidecar_path", "command_line",
           "FIELDS"]

BENCH = Path(__file__).resolve().parent
#: The fields of a row, in order.
FIELDS = ("target", "measured", "verdict")
#: Format version of the sidecar.
VERSION = 1


def sidecar_path(name: str, beside: str | os.PathLike[str] | None = None) -> Path:
    """``results_<name>.json`` in the folder of ``beside`` (a Markdown output), else in
    bench/."""
    folder = Path(beside).resolve().parent if beside is not None else BENCH
    return folder / f"results_{name}.json"


def command_line(argv: Sequence[str] | None = None) -> str:
    """The command that is running, as typed from the repository root
    (``python bench/bench_x.py --opt``)."""
    argv = list(sys.argv if argv is None else argv)
    script = Path(argv[0]).resolve() if argv else Path("?")
    try:
        shown = str(script.relative_to(BENCH.parent))
    except ValueError:
        shown = str(argv[0]) if argv else "?"
    return " ".join(shlex.quote(a) for a in ["python", shown, *argv[1:]])


def _row(r: Sequence[str] | Mapping[str, str]) -> dict[str, str]:
    if isinstance(r, Mapping):
        vals = [r[k] for k in FIELDS]
    else:
        if len(r) != len(FIELDS):
            raise ValueError(f"a result row has {len(FIELDS)} fields {FIELDS}, got {len(r)}: "
                             f"{list(r)!r}")
        vals = list(r)
    return {k: str(v) for k, v in zip(FIELDS, vals)}


def write_results(name: str, rows: Sequence[Sequence[str] | Mapping[str, str]], *,
                  beside: str | os.PathLike[str] | None = None, command: str | None = None,
                  notes: str = "") -> Path:
    """Write ``results_<name>.json`` (atomically) and return its path.

    Parameters
    ----------
    name : str
        The benchmark (``codegen``, ``embedded``, ``startup``, ``tune``, ``campaign``).
    rows : sequence of (target, measured, verdict)
        The benchmark's targets rows, as it printed them.
    beside : path, optional
        The Markdown file the benchmark wrote: the sidecar goes into its folder.
    command : str, optional
        Default: the running command line (:func:`command_line`).
    notes : str
        A short remark shown under the table (e.g. how the machine was loaded).
    """
    doc = {"version": VERSION, "bench": name, "command": command or command_line(),
           "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d"),
           "machine": f"{platform.machine()}, {os.cpu_count()} cores",
           "load_average": [round(x, 2) for x in os.getloadavg()],
           "notes": notes, "rows": [_row(r) for r in rows]}
    path = sidecar_path(name, beside)
    atomic_write_text(path, json.dumps(doc, indent=1, ensure_ascii=False) + "\n")
    print(f"wrote {path}", file=sys.stderr)
    return path


def read_results(path: str | os.PathLike[str]) -> dict:
    """A sidecar, checked (ValueError naming the file and what is wrong)."""
    p = Path(path)
    doc = json.loads(p.read_text(encoding="utf-8"))
    if not isinstance(doc, dict) or doc.get("version") != VERSION:
        raise ValueError(f"{p}: expected a sidecar of version {VERSION} written by "
                         f"bench/_results.py, found {str(doc)[:80]!r}")
    for k in ("bench", "command", "date", "rows"):
        if k not in doc:
            raise ValueError(f"{p}: missing field {k!r}")
    doc["rows"] = [_row(r) for r in doc["rows"]]
    return doc


def _cells(line: str) -> list[str]:
    """The cells of a table row; an escaped pipe (``\\|``) is a ``|`` of the cell."""
    body = line.strip()
    body = body[1:-1] if body.endswith("|") and not body.endswith("\\|") else body[1:]
    cells = re.split(r"(?<!\\)\|", body)
    return [c.strip().replace("\\|", "|") for c in cells]


def table_rows(markdown: str, columns: Sequence[str]) -> list[dict[str, str]]:
    """The rows of the first Markdown table of ``markdown`` whose header holds every
    name of ``columns``, as dicts keyed by the header (ValueError when there is none)."""
    lines = markdown.splitlines()
    for i, ln in enumerate(lines[:-1]):
        if not ln.lstrip().startswith("|") or not lines[i + 1].lstrip().startswith("|---"):
            continue
        head = _cells(ln)
        if not all(c in head for c in columns):
            continue
        rows = []
        for body in lines[i + 2:]:
            if not body.lstrip().startswith("|"):
                break
            cells = _cells(body)
            rows.append(dict(zip(head, cells + [""] * (len(head) - len(cells)))))
        return rows
    raise ValueError(f"no Markdown table with the columns {list(columns)}")
