"""A TOML writer for validated designs: ``Design`` -> a complete design file.

The written file is explicit (every field of every subsystem, including its
fuzzy settings, Gaussian widths and Theta(0)), so that loading it gives a
design with the same :meth:`fsmc_sym.Design.hash`. Numbers are written with
``repr`` (the shortest decimal that round-trips the double), strings as TOML
basic strings with every quote, backslash and control character escaped, and
keys bare only when they are ``[A-Za-z0-9_-]+``.

The law keys of docs/law_variants.md are written too: every non-default key of
each subsystem (``law``, ``contraction``, ``nominal``, ``max_increment``,
``leakage``; :func:`fsmc_sym.design.schema.law_keys`), the top-level
``input_gain`` B0 and the ``[certificate]`` table when the design has one, so
that a ``law = "gao"`` design stays one when written.

A user plant given as a Python object and a reference of kind
``"expression"`` (a Python callable) have no file form; writing them raises
:class:`fsmc_sym.DesignError`.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fsmc_sym.base._io import atomic_write_text
from fsmc_sym.base.errors import DesignError
from fsmc_sym.design.schema import law_keys

__all__ = ["toml_value", "toml_key", "design_to_toml", "write_design"]

_BARE = re.compile(r"^[A-Za-z0-9_-]+$")
_ESC = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f",
        "\r": "\\r"}


def _string(s: str) -> str:
    out = []
    for ch in s:
        if ch in _ESC:
            out.append(_ESC[ch])
        elif ord(ch) < 0x20 or ord(ch) == 0x7F or 0xD800 <= ord(ch) <= 0xDFFF:
            out.append(f"\\u{ord(ch):04X}" if ord(ch) < 0xD800 else "\\uFFFD")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def toml_key(key: str) -> str:
    """A TOML key: bare when possible, else a quoted basic string."""
    if not isinstance(key, str):
        raise DesignError(f"TOML keys must be strings, got {type(key).__name__} {key!r}")
    return key if _BARE.match(key) else _string(key)


def toml_value(v: Any) -> str:
    """One TOML value (inline): bool, int, float, str, list or table.

    Raises
    ------
    DesignError
        For a non-finite float or a type TOML cannot hold.
    """
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        f = float(v)
        if not math.isfinite(f):
            raise DesignError(f"cannot write the non-finite number {f!r} into a design file")
        return repr(f)
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, np.ndarray):
        return toml_value(v.tolist())
    if isinstance(v, Mapping):
        return "{ " + ", ".join(f"{toml_key(k)} = {toml_value(x)}" for k, x in v.items()) \
            + " }" if v else "{}"
    if isinstance(v, Sequence):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise DesignError(f"cannot write a value of type {type(v).__name__} into a design file")


def _reference(ref) -> dict[str, Any]:
    if ref.kind == "constant":
        return {"kind": "constant", "value": ref.value}
    if ref.kind == "step":
        return {"kind": "step", "amplitude": ref.amplitude, "offset": ref.offset,
                "start": ref.start}
    if ref.kind in ("sine", "cosine"):
        return {"kind": ref.kind, "amplitude": ref.amplitude, "omega": ref.omega,
                "phase": ref.phase, "offset": ref.offset}
    raise DesignError(f"a reference of kind {ref.kind!r} (a Python function) cannot be "
                      f"written into a design file")


def _compact(vals: Sequence[float]) -> Any:
    vals = [float(v) for v in vals]
    return vals[0] if vals and all(v == vals[0] for v in vals) and \
        all(math.copysign(1, v) == math.copysign(1, vals[0]) for v in vals) else vals


def _subsystem(s) -> dict[str, Any]:
    fz = s.fuzzy
    G: Any = float(s.G) if s.G_kind == "scalar" else np.asarray(s.G, dtype=float).tolist()
    out = {"C": list(s.C), "a": list(s.a), "reference": _reference(s.reference),
           "bbar": s.bbar, "alpha": s.alpha, "beta": s.beta, "G": G, "eps_h": s.eps_h,
           "k1": s.k1, "k2": s.k2, "switching": s.switching,
           "boundary_layer": s.boundary_layer,
           "fuzzy": {"membership": fz.membership, "phi": list(fz.phi), "sigma": list(fz.sigma),
                     "substeps": fz.substeps, "theta0": _compact(fz.theta0),
                     "ghat0": fz.ghat0}}
    out.update(law_keys(s))  # the non-default law keys (docs/law_variants.md)
    if s.G_kind == "diagonal" and len(out["G"]) == 1:
        raise DesignError("a 1-entry diagonal G cannot be told apart from a scalar G in a "
                          "design file")
    return out


def _section(lines: list[str], header: str, table: Mapping[str, Any]) -> None:
    lines.append("")
    lines.append(header)
    for k, v in table.items():
        if v is not None:
            lines.append(f"{toml_key(k)} = {toml_value(v)}")


def design_to_toml(design, *, comment: str | None = None,
                   extra: Mapping[str, Mapping[str, Any]] | None = None) -> str:
    """The TOML text of a complete design file for ``design``.

    Parameters
    ----------
    design : fsmc_sym.Design
    comment : str, optional
        Lines written as ``#`` comments at the top (each line escaped of
        line breaks by splitting).
    extra : mapping, optional
        Further top-level tables, e.g. ``{"tune": {...}}``.

    Returns
    -------
    str

    Raises
    ------
    DesignError
        When a part of the design has no file form (see the module docstring).
    """
    spec = design.plant_spec
    if spec.name is None and (spec.module is None or spec.module.startswith("<")):
        raise DesignError("a plant given as a Python object cannot be written into a design "
                          "file; give it as plant.module = 'package.module:function'")
    lines: list[str] = []
    for line in (comment or "").splitlines():
        lines.append("# " + "".join(ch if ch.isprintable() else "?" for ch in line))
    lines.append(f"name = {toml_value(design.name)}")
    if design.description:
        lines.append(f"description = {toml_value(design.description)}")
    if design.input_gain is not None:  # B0 of law "gao", a top-level key before any table
        lines.append(f"input_gain = {toml_value([list(r) for r in design.input_gain])}")
    plant: dict[str, Any] = {"name": spec.name} if spec.name is not None else \
        {"module": spec.module}
    plant["options"] = dict(spec.options)
    _section(lines, "[plant]", plant)
    sim = design.simulation
    _section(lines, "[simulation]", {"Ts": sim.Ts, "steps": sim.steps, "x0": list(sim.x0),
                                     "xr0": list(sim.xr0),
                                     "divergence_threshold": sim.divergence_threshold})
    for s in design.subsystems:
        _section(lines, "[[subsystems]]", _subsystem(s))
    ver = design.verification
    _section(lines, "[verification]", {k: (list(v) if isinstance(v, tuple) else v)
                                       for k, v in vars(ver).items()})
    _section(lines, "[codegen]", vars(design.codegen))
    if design.certificate is not None:  # part of the design's hash when present
        _section(lines, "[certificate]", {k: (list(v) if isinstance(v, tuple) else v)
                                          for k, v in vars(design.certificate).items()})
    for name, table in (extra or {}).items():
        _section(lines, f"[{toml_key(name)}]", table)
    return "\n".join(lines) + "\n"


def write_design(design, path: str | Path, **kwargs: Any) -> Path:
    """Write ``design`` as a TOML design file, atomically (see :func:`design_to_toml`)."""
    return atomic_write_text(path, design_to_toml(design, **kwargs))
