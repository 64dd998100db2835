"""Escaping of user text (design names, descriptions, paths) for each output context.

A design file is data: no string of it may change the meaning of the files the
toolkit writes. Every user string is passed through the function of the
context it lands in:

* :func:`c_string_literal` -- a C string literal (``"..."``) whose runtime value
  is exactly the UTF-8 bytes of the text: every byte outside printable ASCII,
  and ``"``, ``\\`` and ``?`` (trigraphs), as a three-digit octal escape;
* :func:`c_comment` -- text for inside a ``/* ... */`` comment, on one line,
  with control characters shown as escapes and no ``*/`` or ``/*``;
* :func:`makefile_comment` -- text for a ``#`` comment of a Makefile (ASCII
  letters, digits and ``_.+-`` only: no ``$``, newline or line continuation);
* :func:`markdown_text` -- inline Markdown that renders as the literal text
  (no raw HTML, no emphasis, links or code spans);
* :func:`mathtext` -- a matplotlib label shown literally (``$`` escaped, so no
  mathtext is parsed);
* :func:`path_component` -- a safe file or folder name (no separators, no
  ``..``, no leading dot, bounded length) for default output folders.

HTML uses :func:`html.escape`.
"""

from __future__ import annotations

import re

__all__ = ["c_string_literal", "c_comment", "makefile_comment", "markdown_text", "mathtext",
           "path_component"]

_C_PLAIN = frozenset(range(0x20, 0x7f)) - {ord('"'), ord("\\"), ord("?")}


def c_string_literal(text: str) -> str:
    """``text`` as a C string literal (with the quotes) of exactly its UTF-8 bytes.

    Examples
    --------
    >>> c_string_literal('a "b" 50%')
    '"a \\\\042b\\\\042 50%"'
    """
    out = []
    for b in text.encode("utf-8"):
        out.append(chr(b) if b in _C_PLAIN else f"\\{b:03o}")
    return '"' + "".join(out) + '"'


def c_comment(text: str, quote: bool = True) -> str:
    """``text`` (quoted) for a C block comment: one line, no ``*/``, no ``/*``.

    Control characters become ``\\n``, ``\\t`` or ``\\xNN``; non-ASCII text is kept
    (the files are UTF-8). ``quote=False`` leaves out the surrounding quotes.
    """
    s = text.replace("\\", "\\\\")
    s = re.sub(r"[\x00-\x1f\x7f-\x9f\u2028\u2029]",
               lambda m: {"\n": "\\n", "\t": "\\t", "\r": "\\r"}.get(
                   m.group(0), f"\\x{ord(m.group(0)):02x}"), s)
    while "*/" in s or "/*" in s:
        s = s.replace("*/", "*\\/").replace("/*", "/\\*")
    return '"' + s.replace('"', '\\"') + '"' if quote else s


def makefile_comment(text: str) -> str:
    """A sanitized, one-line form of ``text`` for a Makefile comment."""
    return re.sub(r"[^A-Za-z0-9_.+-]", "_", text)[:80] or "_"


#: Characters that are markup anywhere in a line (CommonMark + GFM tables, strikethrough,
#: and the $ of math extensions); the others (- + > = . ) #) only at the start of a line.
_MD_SPECIAL = re.compile(r"([\\`*_\[\]<&|~$#])")


def markdown_text(text: object) -> str:
    """Inline Markdown that renders as exactly ``text`` (on one line).

    ASCII punctuation that Markdown could read as markup is backslash-escaped
    (CommonMark: any ASCII punctuation may be escaped) -- inline markup characters
    everywhere, block markers (``-``, ``+``, ``>``, ``=``, ``1.``) at the start -- so
    ``<script>`` stays text, ``*x*`` is not emphasis and ``[a](b)`` is no link, while
    ordinary text (``cortex-m4f``, ``0.05``) stays readable in the raw file.
    """
    s = re.sub(r"[\r\n\u2028\u2029]+", " ", str(text))
    s = _MD_SPECIAL.sub(r"\\\1", s)
    s = re.sub(r"^([-+>=])", r"\\\1", s)                   # no list item, quote, heading
    s = re.sub(r"^(\d+)([.)])", r"\1\\\2", s)              # "1. x" is no list item
    return re.sub(r"^[ \t]+", lambda m: "&#32;" * len(m.group(0)), s)   # nor code


def mathtext(text: object) -> str:
    """``text`` for a matplotlib title or label, shown literally (no mathtext).

    matplotlib parses text with an even number of unescaped ``$`` as math, so
    every ``$`` is escaped as ``\\$`` (rendered as ``$``).
    """
    return str(text).replace("$", r"\$")


def path_component(text: str, default: str = "design", max_len: int = 80) -> str:
    """A safe single path component derived from ``text``.

    Keeps ASCII letters, digits and ``_.+-`` (anything else becomes ``_``), strips
    leading dots (no ``..``, no hidden folders) and bounds the length; never empty,
    never a separator, never absolute.

    Examples
    --------
    >>> path_component("../../escape_sim")
    '_.._escape_sim'
    >>> path_component("/etc/passwd")
    '_etc_passwd'
    """
    s = re.sub(r"[^A-Za-z0-9_.+-]", "_", text)
    s = s.lstrip(".")[:max_len].rstrip(".")
    if not s:
        return default
    return s
