"""The building blocks a design names, as CasADi expressions: plants, memberships, references.

* :mod:`~fsmc_sym.blocks.plant` -- the plant class (1) and the plant library (paper Sec. 5);
* :mod:`~fsmc_sym.blocks.fuzzy` -- memberships, the fuzzy basis (10) and the DFLS update
  (9), (17);
* :mod:`~fsmc_sym.blocks.reference` -- the reference model (2) and the reference signals.

Each block is a pure function of its arguments; none knows about a design file.

May import: :mod:`fsmc_sym.base`.
"""

from fsmc_sym.blocks.fuzzy import MEMBERSHIPS, dfls_update, fuzzy_basis, memberships
from fsmc_sym.blocks.plant import Plant, make_plant
from fsmc_sym.blocks.reference import SIGNAL_KINDS, ReferenceSignal, reference_next

__all__ = ["MEMBERSHIPS", "SIGNAL_KINDS", "Plant", "ReferenceSignal", "dfls_update",
           "fuzzy_basis", "make_plant", "memberships", "reference_next"]
