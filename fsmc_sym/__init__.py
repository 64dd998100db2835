"""fsmc_sym: design, code-generate and verify discrete-time adaptive fuzzy sliding-mode controllers.

The data flow is one-directional::

    design file -> Design (validated) -> CasADi graphs -> VM rollout or C -> checks -> report

Public API (re-exported here): :func:`load_design`, :func:`design_from_dict`,
:class:`Design`, :class:`Plant`, :func:`make_plant`, :func:`simulate`,
:class:`SimulationResult`, the graph builders, C code generation
(:func:`generate`, :func:`simulate_c`, :func:`load_library`), campaigns
(:func:`run_batch`, :func:`evaluate_runs`, :func:`run_campaign`) and the errors.
Each name is imported from its module on first use (:data:`_EXPORTS`), so importing the
package -- or any ``fsmc_sym.base`` module -- costs no CasADi, numpy or campaign import.
"""

from __future__ import annotations

from types import ModuleType
from typing import Any

from fsmc_sym.base.errors import (
    CampaignError,
    CodegenError,
    DesignError,
    PathError,
    PlantError,
    SimulationError,
    TargetError,
)

#: Where each public name is defined (``fsmc_sym.<module>``). The modules are imported
#: on first use of one of their names (PEP 562 ``__getattr__``), so that ``import
#: fsmc_sym.base.errors`` -- and ``fsmc --help`` -- does not import CasADi, numpy and
#: every layer (issue 21, start-up time); ``from fsmc_sym import generate`` works as before.
_EXPORTS: dict[str, str] = {
    **dict.fromkeys(("dfls_update", "fuzzy_basis", "memberships"), "blocks.fuzzy"),
    **dict.fromkeys(("BUILTIN_PLANTS", "Plant", "chain", "make_plant", "paper_numerical",
                     "two_link_arm"), "blocks.plant"),
    "ReferenceSignal": "blocks.reference",
    **dict.fromkeys(("BatchResult", "CampaignResult", "CampaignSpec", "evaluate_runs",
                     "run_batch", "run_campaign"), "campaign.runner"),
    **dict.fromkeys(("Build", "generate", "load_library", "run_target_demo", "simulate_c"),
                    "codegen.generator"),
    **dict.fromkeys(("TARGETS", "Target", "get_target"), "codegen.targets"),
    **dict.fromkeys(("CodegenSettings", "Design", "FuzzySettings", "PlantSpec",
                     "SimulationSettings", "SubsystemDesign", "VerificationSettings",
                     "design_from_dict", "load_design"), "design.schema"),
    **dict.fromkeys(("adaptive_layout", "controller_expressions", "controller_function",
                     "initial_adaptive_state", "reference_function"), "model.controller"),
    **dict.fromkeys(("RECORD_FIELDS", "SimulationResult", "closed_loop_rollout",
                     "closed_loop_step", "initial_state", "simulate"), "model.loop"),
}
#: The subpackages, also reachable as attributes (``fsmc_sym.codegen``) before an import.
_SUBPACKAGES = ("base", "blocks", "design", "model", "codegen", "campaign")


def _module(where: str) -> ModuleType:
    """Import ``fsmc_sym.<where>`` (written out, so that the layer check sees each import)."""
    if where == "blocks.fuzzy":
        from fsmc_sym.blocks import fuzzy as mod
    elif where == "blocks.plant":
        from fsmc_sym.blocks import plant as mod
    elif where == "blocks.reference":
        from fsmc_sym.blocks import reference as mod
    elif where == "campaign.runner":
        from fsmc_sym.campaign import runner as mod
    elif where == "codegen.generator":
        from fsmc_sym.codegen import generator as mod
    elif where == "codegen.targets":
        from fsmc_sym.codegen import targets as mod
    elif where == "design.schema":
        from fsmc_sym.design import schema as mod
    elif where == "model.controller":
        from fsmc_sym.model import controller as mod
    elif where == "model.loop":
        from fsmc_sym.model import loop as mod
    elif where == "base":
        import fsmc_sym.base as mod
    elif where == "blocks":
        import fsmc_sym.blocks as mod
    elif where == "design":
        import fsmc_sym.design as mod
    elif where == "model":
        import fsmc_sym.model as mod
    elif where == "codegen":
        import fsmc_sym.codegen as mod
    elif where == "campaign":
        import fsmc_sym.campaign as mod
    else:
        raise AttributeError(f"module 'fsmc_sym' has no attribute {where!r}")
    return mod


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("fsmc_sym")
    except PackageNotFoundError:  # pragma: no cover - running from a source tree
        return "0.0.0+unknown"


def __getattr__(name: str) -> Any:
    """A public name, imported from its module on first use (then cached here)."""
    if name == "__version__":
        value: Any = _version()
    elif name in _EXPORTS:
        value = getattr(_module(_EXPORTS[name]), name)
    elif name in _SUBPACKAGES:
        value = _module(name)
    else:
        raise AttributeError(f"module 'fsmc_sym' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__, *_SUBPACKAGES})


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
