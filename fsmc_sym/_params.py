"""Campaign parameters: names, constant substitution, and the parametric step (private).

A campaign varies some design constants per run. Names:

* ``"k1"``, ``"k2"``, ``"alpha"``, ``"beta"``, ``"G_scale"``, ``"eps_h"``,
  ``"boundary_layer"`` -- the constant of law (15) / adaptive law (17) of every
  subsystem (``G_scale`` multiplies G_i: G_i = G_scale G_i,design);
* the same with a 1-based subsystem index, ``"k2[1]"`` (subsystem 1 only);
* ``"plant.<option>"`` -- a numeric option of a built-in plant (the arm's
  ``p1``..``p3``, the chain's ``coupling``).

:func:`apply_params` returns the design with the values as constants (what a
separate run of the default build computes); :func:`parametric_step` the
closed-loop step ``(w, k, p) -> (w_next, rec)`` of :mod:`fsmc_sym.loop` with
the same parameters as the entries of the argument ``p`` (CasADi symbols
instead of constants: the same operations, so the same numbers).
Structural options (switching sign/sat, memberships, rule counts) are not
parameters: they change the graph.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields, replace
from typing import Any

import casadi as ca
import numpy as np

from .controller import controller_expressions, graph_type
from .design import Design, SubsystemDesign
from .errors import DesignError, PlantError
from .loop import state_size
from .plant import make_plant

__all__ = ["CONTROLLER_PARAMETERS", "ParamRef", "parse_param", "apply_params",
           "parametric_step", "param_bounds"]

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


@dataclass(frozen=True, eq=False)
class _SymSubsystem(SubsystemDesign):
    """A subsystem whose constants may be CasADi symbols; ``ginv`` may be symbolic."""

    ginv_sym: Any = None

    @property
    def ginv(self):  # type: ignore[override]
        """G^-1 (symbolic when the campaign varies G_scale)."""
        return super().ginv if self.ginv_sym is None else self.ginv_sym


def _ginv_scaled(s: SubsystemDesign, scale, sym: type):
    """(scale G)^-1 with a symbolic scale: the operations of ``SubsystemDesign.ginv``."""
    if s.G_kind == "scalar":
        return 1.0 / (float(s.G) * scale)
    if s.G_kind == "diagonal":
        return 1.0 / (ca.DM(np.asarray(s.G, dtype=float)) * scale)
    return ca.DM(np.linalg.inv(s.G)) / scale      # equal to inv(scale G) up to rounding


def parametric_step(design: Design, refs: Sequence[ParamRef], sym: type | None = None
                    ) -> ca.Function:
    """``step(w, k, p) -> (w_next, rec)``: :func:`fsmc_sym.loop.closed_loop_step` with
    the parameters ``refs`` as the entries of ``p`` (in order)."""
    sym = sym or graph_type(design)
    n = design.n
    w, k = sym.sym("w", state_size(design)), sym.sym("k")
    P = sym.sym("p", len(refs))
    vals: dict[int, dict[str, Any]] = {i: {} for i in range(design.m)}
    plant_syms: dict[str, Any] = {}
    for j, ref in enumerate(refs):
        if ref.plant_option is not None:
            plant_syms[ref.plant_option] = j
            continue
        for i in ref.subsystems:
            vals[i][ref.field] = P[j]
    subs = []
    for i, s in enumerate(design.subsystems):
        kw = {f.name: getattr(s, f.name) for f in fields(s)}
        ginv = None
        for fld, v in vals[i].items():
            if fld == "G_scale":
                ginv = _ginv_scaled(s, v, sym)
            else:
                kw[fld] = v
        subs.append(_SymSubsystem(**kw, ginv_sym=ginv))
    pd = replace(design, subsystems=tuple(subs))
    x, xr, z = w[:n], w[n:2 * n], w[2 * n:]
    ex = controller_expressions(pd, x, xr, z, k)
    plant = design.plant
    if plant_syms:
        f_p, d_p = _parametric_plant(design, list(plant_syms))
        pv = ca.vertcat(*[P[j] for j in plant_syms.values()])
        new = f_p(x, ex["u"], pv) + d_p(x, pv)
    else:
        new = plant.next_outputs(x, ex["u"])
    x_next = plant.shift(x, new)
    w_next = ca.vertcat(x_next, ex["xr_next"], ex["z_next"])
    rec = ca.vertcat(plant.outputs(x), plant.outputs(xr), ex["e"], ex["S"], ex["u"],
                     ex["ghat"])
    return ca.Function(f"{design.codegen.prefix}_pstep", [w, k, P], [w_next, rec],
                       ["w", "k", "p"], ["w_next", "rec"])


def _parametric_plant(design: Design, options: list[str]) -> tuple[ca.Function, ca.Function]:
    """f(x, u, q) and d(x, q) of the built-in plant with the options ``q`` symbolic."""
    spec = design.plant_spec
    syms = {o: ca.SX.sym(f"plant_{o}") for o in options}
    try:
        plant = make_plant(name=spec.name, Ts=design.Ts,
                           options={**dict(spec.options), **syms})
    except (PlantError, TypeError, RuntimeError) as exc:
        raise DesignError(f"plant option(s) {', '.join(options)} of {spec.name!r} cannot vary "
                          f"per run: {exc}") from exc
    q = ca.vertcat(*syms.values())
    x, u = ca.SX.sym("x", design.n), ca.SX.sym("u", design.m)
    f = ca.Function("f_p", [x, u, q], [plant.f(x, u)])
    d = ca.Function("d_p", [x, q], [plant.d(x)])
    return f, d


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
