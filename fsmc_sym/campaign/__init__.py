"""Campaigns: many closed-loop runs over sampled initial states and constants.

* :mod:`~fsmc_sym.campaign.runner` -- :func:`run_campaign`, :func:`run_batch`,
  :func:`evaluate_runs` (Dask: tasks are pure functions of design, seed and chunk);
* ``_plots`` -- the campaign figures.

May import: :mod:`fsmc_sym.base`, :mod:`fsmc_sym.blocks`, :mod:`fsmc_sym.design`,
:mod:`fsmc_sym.model`, :mod:`fsmc_sym.codegen`.
"""

from fsmc_sym.campaign.runner import *  # noqa: F403
from fsmc_sym.campaign.runner import __all__  # noqa: F401
