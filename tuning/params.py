"""Candidate designs: a design with some controller parameters replaced.

Parameter names are those of the campaign engine: ``"k1"``, ``"k2"``,
``"alpha"``, ``"beta"``, ``"G_scale"``, ``"eps_h"``, ``"boundary_layer"``
(every subsystem) or with a 1-based subsystem index, ``"k2[1]"``. ``G_scale``
multiplies the design's G_i (scalar, diagonal or full, the form is kept).
The switching function (sgn or sat, Sec. 4.3) is structural and set with
:func:`with_switching`.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import replace

import numpy as np

from fsmc_sym.base.errors import DesignError

__all__ = ["apply_params", "with_switching", "candidate_design"]

_NAME = re.compile(r"^(?P<base>[A-Za-z_0-9]+)(\[(?P<idx>[0-9]+)\])?$")
_FIELDS = ("k1", "k2", "alpha", "beta", "eps_h", "boundary_layer")


def apply_params(design, params: Mapping[str, float]):
    """A copy of ``design`` with the named controller parameters replaced.

    Parameters
    ----------
    design : fsmc_sym.Design
    params : mapping of str to float
        Campaign parameter names to values.

    Returns
    -------
    fsmc_sym.Design
        Re-validated through the design's own rules (domains of alpha, beta,
        eps_h, boundary_layer, G invertible).

    Raises
    ------
    DesignError
        For an unknown name, a subsystem index out of range, or a value
        outside the parameter's domain.
    """
    m = design.m
    changes: list[dict[str, object]] = [{} for _ in range(m)]
    for key, val in params.items():
        mt = _NAME.match(key)
        base = mt.group("base") if mt else key
        if mt is None or (base not in _FIELDS and base != "G_scale"):
            raise DesignError(f"unknown tuning parameter {key!r}; allowed: "
                              f"{', '.join((*_FIELDS, 'G_scale'))} (optionally '[i]')")
        idx = range(m) if mt.group("idx") is None else [int(mt.group("idx")) - 1]
        for i in idx:
            if not 0 <= i < m:
                raise DesignError(f"tuning parameter {key!r}: subsystem index must be in "
                                  f"1..{m}")
            changes[i][base] = float(val)
    subs = []
    for i, (s, ch) in enumerate(zip(design.subsystems, changes, strict=True), start=1):
        _check_domains(i, ch)
        scale = ch.pop("G_scale", None)
        if scale is not None:
            G = np.array(s.G, dtype=float) * scale
            G.setflags(write=False)
            ch["G"] = G
        subs.append(replace(s, **ch) if ch else s)
    return replace(design, subsystems=tuple(subs))


def _check_domains(i: int, ch: Mapping[str, float]) -> None:
    def bad(name: str, rule: str) -> None:
        raise DesignError(f"subsystems[{i}].{name} must be {rule}, got {ch[name]!r}")

    for name, val in ch.items():
        if not np.isfinite(val):
            bad(name, "finite")
    if "alpha" in ch and not ch["alpha"] > 0:
        bad("alpha", "> 0")
    if "beta" in ch and not 0 < ch["beta"] < 1:
        bad("beta", "in (0, 1)")
    if "eps_h" in ch and not ch["eps_h"] >= 0:
        bad("eps_h", ">= 0")
    if "boundary_layer" in ch and not ch["boundary_layer"] > 0:
        bad("boundary_layer", "> 0")
    if "G_scale" in ch and not ch["G_scale"] > 0:
        bad("G_scale", "> 0")


def with_switching(design, switching: str):
    """A copy of ``design`` whose every subsystem uses ``switching`` ("sign" or "sat")."""
    if switching not in ("sign", "sat"):
        raise DesignError(f"switching must be 'sign' or 'sat', got {switching!r}")
    subs = tuple(replace(s, switching=switching) for s in design.subsystems)
    return replace(design, subsystems=subs)


def candidate_design(design, cand, name: str | None = None):
    """The design of a candidate (a :class:`tuning.search.Candidate`: its switching and
    parameters applied), described as a tune candidate."""
    d = apply_params(with_switching(design, cand.switching), cand.params)
    return replace(d, name=name or d.name, description=(
        f"fsmc tune candidate {cand.index} of {design.name}: " + ", ".join(
            f"{k} = {v:g}" for k, v in cand.params.items()) + f", switching = {cand.switching}"))
