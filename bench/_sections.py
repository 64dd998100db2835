"""Named sections of bench/results.md, so that several benchmarks share one file.

A section is the text between ``<!-- NAME:begin -->`` and ``<!-- NAME:end -->``;
:func:`write_section` replaces (or appends) one section and keeps everything else,
atomically. :func:`keep_sections` lets a benchmark that writes the whole file carry
the other benchmarks' sections over.
"""

from __future__ import annotations

import re
from pathlib import Path

from fsmc_sym.base._io import atomic_write_text

__all__ = ["write_section", "keep_sections"]


def _markers(name: str) -> tuple[str, str]:
    return f"<!-- {name}:begin -->", f"<!-- {name}:end -->"


def _sections(text: str) -> dict[str, str]:
    out = {}
    for m in re.finditer(r"<!-- (\w+):begin -->\n.*?<!-- \1:end -->\n?", text, re.S):
        out[m.group(1)] = m.group(0)
    return out


def write_section(path: str | Path, name: str, body: str) -> None:
    """Replace section ``name`` of ``path`` by ``body`` (appended if missing)."""
    p = Path(path)
    old = p.read_text(encoding="utf-8") if p.is_file() else ""
    begin, end = _markers(name)
    block = f"{begin}\n{body.rstrip()}\n{end}\n"
    cur = _sections(old).get(name)
    new = old.replace(cur, block) if cur else (old.rstrip() + "\n\n" + block if old else block)
    atomic_write_text(p, new)


def keep_sections(path: str | Path, text: str) -> str:
    """``text`` with the marked sections of the existing ``path`` appended (if absent)."""
    p = Path(path)
    if not p.is_file():
        return text
    have = _sections(text)
    extra = [blk for name, blk in _sections(p.read_text(encoding="utf-8")).items()
             if name not in have]
    return text.rstrip() + "\n\n" + "\n".join(extra) if extra else text
