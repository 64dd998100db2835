"""C code generation in stages: validate, build Functions, generate, manifest, compile.

* :mod:`~fsmc_sym.codegen.generator` -- :func:`generate`, :func:`simulate_c`,
  :func:`load_library` (the staged pipeline, manifest with the design hash, reuse);
* ``_ctemplates`` / ``_cpost`` -- the hand-written C around CasADi's output, and its
  post-processing;
* :mod:`~fsmc_sym.codegen.targets` and ``_xbuild`` -- host and Cortex-M4F targets;
* ``_cbatch`` -- the compiled campaign batch (many runs in one call).

May import: :mod:`fsmc_sym.base`, :mod:`fsmc_sym.blocks`, :mod:`fsmc_sym.design`,
:mod:`fsmc_sym.model`.
"""

from fsmc_sym.codegen.generator import *  # noqa: F403
from fsmc_sym.codegen.generator import __all__  # noqa: F401
