"""The parametric closed-loop step: chosen design constants as symbolic inputs.

:func:`parametric_step` is the closed-loop step ``(w, k, p) -> (w_next, rec)`` of
:func:`fsmc_sym.model.loop.closed_loop_step` (plant (1), law (15), adaptive law (17)) with
the parameters named by :mod:`fsmc_sym.design.params` as the entries of the argument ``p``:
CasADi symbols instead of constants, the same operations, so the same numbers as a
separate build of :func:`fsmc_sym.design.params.apply_params`'s design.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from typing import Any

import casadi as ca
import numpy as np

from fsmc_sym.base.errors import DesignError, PlantError
from fsmc_sym.blocks.plant import make_plant
from fsmc_sym.design.params import ParamRef
from fsmc_sym.design.schema import Design, SubsystemDesign
from fsmc_sym.model.controller import controller_expressions, graph_type
from fsmc_sym.model.loop import state_size

__all__ = ["parametric_step"]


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
    """``step(w, k, p) -> (w_next, rec)``: :func:`fsmc_sym.model.loop.closed_loop_step` with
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
