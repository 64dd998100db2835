"""Exceptions raised by fsmc_sym.

Every error subclasses a builtin so that callers can catch it generically, and
reads like cvxpy's: what is wrong, where, and what to do.
"""

from __future__ import annotations

__all__ = ["DesignError", "PlantError", "CodegenError", "TargetError", "SimulationError",
           "PathError", "CampaignError"]


class DesignError(ValueError):
    """A design file or design dictionary is invalid.

    The message names the field (``subsystems[2].beta``), what was expected and
    what was found.
    """


class PlantError(ValueError):
    """A plant definition is inconsistent (sizes, relative degrees, symbols)."""


class CodegenError(RuntimeError):
    """C code generation or compilation failed."""


class TargetError(CodegenError):
    """A build target cannot be used: unknown target or real type, a missing cross
    compiler or emulator (the message names the Debian package), or a design too large
    for the target's memory. The command line exits with 2."""


class SimulationError(RuntimeError):
    """A simulation could not be run (not raised for a diverging run)."""


class PathError(ValueError):
    """An output path cannot be used: it is a file where a folder is needed (or the
    reverse), cannot be created or written, or holds files fsmc did not write.
    """


class CampaignError(ValueError):
    """A campaign cannot run as asked: unreachable scheduler, a folder holding another
    campaign, bad sizes (fsmc_sym.campaign.runner)."""
