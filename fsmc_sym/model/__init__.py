"""The closed loop as CasADi graphs: controller, step, rollout, simulation and outcome.

* :mod:`~fsmc_sym.model.controller` -- error and sliding variable (3)-(7), law (15) and the
  adaptive law (17) of a design, as one graph;
* :mod:`~fsmc_sym.model.loop` -- the closed-loop step Function, the N-step rollout and
  :func:`simulate` (the CasADi VM);
* :mod:`~fsmc_sym.model.parametric` -- the same step with chosen constants as inputs;
* :mod:`~fsmc_sym.model.outcome` -- the outcome classes of a run (converged, ...).

May import: :mod:`fsmc_sym.base`, :mod:`fsmc_sym.blocks`, :mod:`fsmc_sym.design`.
"""

from fsmc_sym.model.controller import *  # noqa: F403
from fsmc_sym.model.controller import __all__ as _controller_all
from fsmc_sym.model.loop import *  # noqa: F403
from fsmc_sym.model.loop import __all__ as _loop_all
from fsmc_sym.model.parametric import parametric_step

__all__ = [*_controller_all, *_loop_all, "parametric_step"]
