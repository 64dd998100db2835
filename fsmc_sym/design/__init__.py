"""The design-file format: TOML in, a validated and frozen :class:`Design` out.

* :mod:`~fsmc_sym.design.schema` -- :func:`load_design`, :func:`design_from_dict` and the
  frozen dataclasses (:class:`Design`, :class:`SubsystemDesign`, ...);
* :mod:`~fsmc_sym.design.campaign_spec` -- the ``[campaign]`` table;
* :mod:`~fsmc_sym.design.tune_spec` -- the ``[tune]`` table;
* :mod:`~fsmc_sym.design.params` -- names of the constants a campaign or tune varies, and
  the design with given values substituted.

Nothing here builds a controller graph: that is :mod:`fsmc_sym.model`.

May import: :mod:`fsmc_sym.base`, :mod:`fsmc_sym.blocks`.
"""

from fsmc_sym.design.campaign_spec import CampaignSpec, campaign_from_table
from fsmc_sym.design.schema import *  # noqa: F403
from fsmc_sym.design.schema import __all__ as _schema_all

__all__ = ["CampaignSpec", "campaign_from_table", *_schema_all]
