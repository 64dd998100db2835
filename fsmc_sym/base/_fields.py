"""Shared checks of design-file fields: one wording for every table of a design file.

Used by :mod:`fsmc_sym.design.schema` and by the ``[campaign]`` and ``[tune]`` table
validators, so that a value that is not a table, or a table with an unknown key,
reads the same whichever table it is in.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from fsmc_sym.base.errors import DesignError


def type_name(v: Any) -> str:
    """The type name shown in messages (``int``, ``str``, ...)."""
    return type(v).__name__


def got(v: Any) -> str:
    """The value shown in messages, shortened to 60 characters."""
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def table(path: str, value: Any, allowed: Sequence[str] | None = None,
          required: Sequence[str] = ()) -> Mapping[str, Any]:
    """``value`` as a table at ``path``: a mapping, with only ``allowed`` keys
    (any key when None) and every ``required`` key.

    Raises
    ------
    DesignError
        Naming the field, what was expected and what was found.
    """
    if not isinstance(value, Mapping):
        raise DesignError(f"{path} must be a table, got {type_name(value)} {got(value)}")
    if allowed is not None:
        unknown = [k for k in value if k not in allowed]
        if unknown:
            raise DesignError(f"{path} has an unknown key {unknown[0]!r}; allowed keys: "
                              f"{', '.join(allowed)}")
    for k in required:
        if k not in value:
            raise DesignError(f"{path}.{k} is required but missing")
    return value
