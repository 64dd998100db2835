"""fsmc_sym: design, code-generate and verify discrete-time adaptive fuzzy sliding-mode controllers.

The data flow is one-directional::

    design file -> Design (validated) -> CasADi graphs -> VM rollout or C -> checks -> report

Public API (re-exported here): :func:`load_design`, :func:`design_from_dict`,
:class:`Design`, :class:`Plant`, :func:`make_plant`, :func:`simulate`,
:class:`SimulationResult`, the graph builders, C code generation
(:func:`generate`, :func:`simulate_c`, :func:`load_library`), campaigns
(:func:`run_batch`, :func:`evaluate_runs`, :func:`run_campaign`) and the errors.
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

from fsmc_sym.base.errors import (
    CampaignError,
    CodegenError,
    DesignError,
    PathError,
    PlantError,
    SimulationError,
    TargetError,
)
from fsmc_sym.blocks.fuzzy import dfls_update, fuzzy_basis, memberships
from fsmc_sym.blocks.plant import (
    BUILTIN_PLANTS,
    Plant,
    chain,
    make_plant,
    paper_numerical,
    two_link_arm,
)
from fsmc_sym.blocks.reference import ReferenceSignal
from fsmc_sym.campaign.runner import (
    BatchResult,
    CampaignResult,
    CampaignSpec,
    evaluate_runs,
    run_batch,
    run_campaign,
)
from fsmc_sym.codegen.generator import Build, generate, load_library, run_target_demo, simulate_c
from fsmc_sym.codegen.targets import TARGETS, Target, get_target
from fsmc_sym.design.schema import (
    CodegenSettings,
    Design,
    FuzzySettings,
    PlantSpec,
    SimulationSettings,
    SubsystemDesign,
    VerificationSettings,
    design_from_dict,
    load_design,
)
from fsmc_sym.model.controller import (
    adaptive_layout,
    controller_expressions,
    controller_function,
    initial_adaptive_state,
    reference_function,
)
from fsmc_sym.model.loop import (
    RECORD_FIELDS,
    SimulationResult,
    closed_loop_rollout,
    closed_loop_step,
    initial_state,
    simulate,
)

try:
    __version__ = version("fsmc_sym")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0+unknown"

__all__ = [
    "Build", "generate", "load_library", "simulate_c",
    "BatchResult", "CampaignError", "CampaignResult", "CampaignSpec", "evaluate_runs",
    "run_batch", "run_campaign",
    "BUILTIN_PLANTS", "RECORD_FIELDS", "CodegenError", "CodegenSettings", "Design",
    "DesignError", "FuzzySettings", "Plant", "PlantError", "PlantSpec", "ReferenceSignal",
    "SimulationError", "SimulationResult", "SimulationSettings", "SubsystemDesign",
    "VerificationSettings", "adaptive_layout", "chain", "closed_loop_rollout",
    "closed_loop_step", "controller_expressions", "controller_function", "design_from_dict",
    "dfls_update", "fuzzy_basis", "initial_adaptive_state", "initial_state", "load_design",
    "make_plant", "memberships", "paper_numerical", "reference_function", "simulate",
    "two_link_arm", "__version__",
    "PathError",
]
__all__ += ["TARGETS", "Target", "TargetError", "get_target", "run_target_demo"]  # issue 12
