"""Campaign and tune parameters: names, admissible values and constant substitution.

A campaign varies some design constants per run. Names:

* ``"k1"``, ``"k2"``, ``"alpha"``, ``"beta"``, ``"G_scale"``, ``"eps_h"``,
  ``"boundary_layer"`` -- the constant of law (15) / adaptive law (17) of every
  subsystem (``G_scale`` multiplies G_i: G_i = G_scale G_i,design);
* the same with a 1-based subsystem index, ``"k2[1]"`` (subsystem 1 only);
* ``"plant.<option>"`` -- a numeric option of a built-in plant (the arm's
  ``p1``..``p3``, the chain's ``coupling``).

:func:`apply_params` returns the design with the values as constants (what a
separate run of the default build computes); :func:`fsmc_sym.model.parametric.parametric_step`
builds the closed-loop step with the same parameters as symbolic inputs.
Structural options (switching sign/sat, memberships, rule counts) are not
parameters: they change the graph.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from fsmc_sym.base.errors import DesignError
from fsmc_sym.blocks.plant import make_plant

if TYPE_CHECKING:  # annotations only: the schema builds a Design, then parses its [campaign]
    from fsmc_sym.design.schema import Design, SubsystemDesign

__all__ = ["CONTROLLER_PARAMETERS", "ParamRef", "parse_param", "apply_params",
           "param_bounds", "check_values"]

#: Controller constants a campaign can vary.
CONTROLLER_PARAMETERS = ("k1", "k2", "alpha", "beta", "G_scale", "eps_h", "boundary_layer")

_NAME_RE = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?")


@dataclass(frozen=True)
class ParamRef:
    """A parsed parameter name: ``field`` of ``subsystems`` (0-based), or a plant option."""

    name: str
    field: str
    subsystems: tuple[int, ...]
    plant_option: str | None = None


def parse_param(name: Any, design: Design) -> ParamRef:
    """Parse and check a parameter name against the design (DesignError naming it)."""
    if not isinstance(name, str):
        raise DesignError(f"campaign parameter names must be strings, got {name!r}")
    if name.startswith("plant."):
        opt = name[len("plant."):]
        if design.plant_spec.name is None:
            raise DesignError(f"campaign parameter {name!r}: only options of a built-in plant "
                              f"can vary (this design uses a user plant)")
        current = dict(design.plant.options)
        if opt not in current:
            raise DesignError(f"campaign parameter {name!r}: plant {design.plant_spec.name!r} "
                              f"has no option {opt!r}; numeric options: "
                              f"{', '.join(_numeric_options(design)) or 'none'}")
        if opt not in _numeric_options(design):
            raise DesignError(f"campaign parameter {name!r}: option {opt!r} is structural "
                              f"({current[opt]!r}); numeric options: "
                              f"{', '.join(_numeric_options(design)) or 'none'}")
        return ParamRef(name, opt, (), opt)
    m = _NAME_RE.fullmatch(name)
    if not m or m.group(1) not in CONTROLLER_PARAMETERS:
        raise DesignError(f"unknown campaign parameter {name!r}; expected one of "
                          f"{', '.join(CONTROLLER_PARAMETERS)} (optionally with a subsystem "
                          f"index, e.g. 'k2[1]') or 'plant.<option>'")
    fld = m.group(1)
    if m.group(2) is None:
        subs = tuple(range(design.m))
    else:
        i = int(m.group(2))
        if not 1 <= i <= design.m:
            raise DesignError(f"campaign parameter {name!r}: subsystem index must be in 1.."
                              f"{design.m}, got {i}")
        subs = (i - 1,)
    if fld == "boundary_layer":
        bad = [i + 1 for i in subs if design.subsystems[i].switching != "sat"]
        if bad:
            raise DesignError(f"campaign parameter {name!r}: subsystem {bad[0]} uses "
                              f"switching = 'sign' (no boundary layer)")
    return ParamRef(name, fld, subs)


def _numeric_options(design: Design) -> list[str]:
    return sorted(k for k, v in design.plant.options.items()
                  if isinstance(v, float) and not isinstance(v, bool))


def param_bounds(ref: ParamRef) -> tuple[float | None, float | None, bool, bool]:
    """Admissible (lo, hi, lo_open, hi_open) of a parameter (None = unbounded)."""
    return {"alpha": (0.0, None, True, False), "beta": (0.0, 1.0, True, True),
            "eps_h": (0.0, None, False, False), "G_scale": (0.0, None, True, False),
            "boundary_layer": (0.0, None, True, False)}.get(
                ref.field if ref.plant_option is None else "", (None, None, False, False))


def _scaled_G(s: SubsystemDesign, scale: float) -> np.ndarray:
    G = np.asarray(s.G, dtype=float) * scale
    G.setflags(write=False)
    return G


def apply_params(design: Design, refs: Sequence[ParamRef], values: Sequence[float]) -> Design:
    """The design with the parameters as constants (a plain design for the default build)."""
    subs = list(design.subsystems)
    plant_opts: dict[str, float] = {}
    for ref, v in zip(refs, values, strict=True):
        v = float(v)
        if ref.plant_option is not None:
            plant_opts[ref.plant_option] = v
            continue
        for i in ref.subsystems:
            s = subs[i]
            subs[i] = replace(s, G=_scaled_G(s, v)) if ref.field == "G_scale" else \
                replace(s, **{ref.field: v})
    out = replace(design, subsystems=tuple(subs))
    if plant_opts:
        spec = design.plant_spec
        opts = {**dict(spec.options), **plant_opts}
        plant = make_plant(name=spec.name, module=spec.module, Ts=design.Ts, options=opts)
        out = replace(out, plant=plant, plant_spec=replace(spec, options=tuple(sorted(
            opts.items()))))
    return out


def check_values(refs: Sequence[ParamRef], values: Mapping[str, np.ndarray]) -> None:
    """Every value finite and admissible for its parameter (DesignError naming it)."""
    for ref in refs:
        v = np.asarray(values[ref.name], dtype=float)
        if not np.all(np.isfinite(v)):
            raise DesignError(f"campaign parameter {ref.name!r} has non-finite values")
        lo, hi, lo_open, hi_open = param_bounds(ref)
        if lo is not None and np.any(v <= lo if lo_open else v < lo):
            raise DesignError(f"campaign parameter {ref.name!r} must be "
                              f"{'>' if lo_open else '>='} {lo:g}, got {float(np.min(v)):g}")
        if hi is not None and np.any(v >= hi if hi_open else v > hi):
            raise DesignError(f"campaign parameter {ref.name!r} must be "
                              f"{'<' if hi_open else '<='} {hi:g}, got {float(np.max(v)):g}")
