"""The closed-loop step Function, built once per design and graph type (issue 21 item 3).

``fsmc verify`` builds the step of the same design in several checks (the linearization's
fixed point, the point certificate, and the linearization itself for a design whose
every subsystem uses sat switching); building it means differentiating nothing but
still composing the whole law (15), the adaptive law (17) and the plant as a CasADi
graph. :func:`closed_loop_step` returns the Function built the first time for a design
with the same :meth:`~fsmc_sym.design.schema.Design.hash` (which covers everything that
determines the graph) and the same graph type. A CasADi Function is immutable and its
evaluation has no state, so sharing it changes no number. The cache keeps the last
:data:`MAX_CACHED` Functions (``fsmc tune`` verifies many designs in one process).
"""

from __future__ import annotations

from collections import OrderedDict
from typing import Any

import casadi as ca

from fsmc_sym.model.controller import graph_type
from fsmc_sym.model.loop import closed_loop_step as _build_step

__all__ = ["closed_loop_step", "MAX_CACHED"]

#: How many step Functions are kept (the most recently used ones).
MAX_CACHED = 8

_STEPS: OrderedDict[tuple[str, str], ca.Function] = OrderedDict()


def closed_loop_step(design: Any, sym: type | None = None) -> ca.Function:
    """:func:`fsmc_sym.model.loop.closed_loop_step` of ``design`` (graph type ``sym``,
    default :func:`~fsmc_sym.model.controller.graph_type`), built once per design hash."""
    sym = sym or graph_type(design)
    key = (design.hash(), sym.__name__)
    step = _STEPS.get(key)
    if step is None:
        step = _build_step(design, sym)
        _STEPS[key] = step
        while len(_STEPS) > MAX_CACHED:
            _STEPS.popitem(last=False)
    else:
        _STEPS.move_to_end(key)
    return step
