"""The search space of ``fsmc tune`` (the ``[tune]`` table).

Defined in :mod:`fsmc_sym.design.tune_spec`, beside the other design-file tables, so
that :mod:`fsmc_sym.design.schema` validates it without importing this higher package;
re-exported here as the tuning API.
"""

from fsmc_sym.design.tune_spec import (
    HORIZON_FACTOR,
    PARAMETERS,
    SETTINGS,
    Range,
    TuneSpace,
    default_space,
    load_space,
    space_from_table,
    validate_tune_table,
)

__all__ = ["HORIZON_FACTOR", "PARAMETERS", "SETTINGS", "Range", "TuneSpace", "default_space",
           "load_space", "space_from_table", "validate_tune_table"]
