"""The ``[campaign]`` table of a design file: what a campaign varies (private).

Validated like the rest of :mod:`fsmc_sym.design.schema` (a DesignError naming the
field, what was expected and what was found)::

    [campaign]
    samples = 1000                 # number of runs (not for "grid")
    sampling = "lhs"               # "uniform" | "lhs" (Latin hypercube) | "grid"
    seed = 0
    steps = 200                    # horizon (default simulation.steps)
    x0_lower = [-0.5, 0, -0.5, 0]  # box of x0 (lower == upper: held fixed)
    x0_upper = [0.5, 0, 0.5, 0]
    # xr0_lower = [...]; xr0_upper = [...]
    # grid_points = 11             # "grid": points per varied coordinate (or a list)
    # chunk_size = 250             # runs per task
    # plot_state = ["x0[0]", "x0[2]"]          # axes of the region-of-attraction figure
    # plot_parameters = ["k1", "plant.coupling"]

    [campaign.parameters]          # ranges [lo, hi] with lo < hi
    k1 = [0.05, 0.3]
    "k2[2]" = [0.05, 0.2]
    "plant.coupling" = [0.0, 0.4]
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from fsmc_sym.base import limits
from fsmc_sym.base._fields import table
from fsmc_sym.base.errors import DesignError
from fsmc_sym.design.params import check_values, parse_param

__all__ = ["CampaignSpec", "SAMPLINGS", "campaign_from_table"]

SAMPLINGS = ("uniform", "lhs", "grid")
_KEYS = ("samples", "sampling", "seed", "steps", "x0_lower", "x0_upper", "xr0_lower",
         "xr0_upper", "grid_points", "chunk_size", "plot_state", "plot_parameters",
         "parameters")
#: Upper limit of runs per campaign (a size guard: the final table is held in memory,
#: about 200 bytes per run).
MAX_RUNS = 5_000_000


def _num(path: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise DesignError(f"{path} must be a number, got {type(v).__name__} {v!r}")
    if not math.isfinite(float(v)):
        raise DesignError(f"{path} must be finite, got {v}")
    return float(v)


def _int(path: str, v: Any, lo: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise DesignError(f"{path} must be an integer, got {type(v).__name__} {v!r}")
    if v < lo:
        raise DesignError(f"{path} must be >= {lo}, got {v}")
    return int(v)


def _steps(v: Any) -> int:
    steps = _int("campaign.steps", v, 1)
    limits.check_steps(steps, 1, field="campaign.steps")   # no trajectory is stored
    return steps


def _vec(path: str, v: Any, n: int) -> tuple[float, ...]:
    if isinstance(v, (str, bytes, Mapping)) or not isinstance(v, Sequence):
        raise DesignError(f"{path} must be a list of {n} numbers, got {type(v).__name__}")
    if len(v) != n:
        raise DesignError(f"{path} must have {n} entries, got {len(v)}")
    return tuple(_num(f"{path}[{j}]", x) for j, x in enumerate(v))


@dataclass(frozen=True)
class CampaignSpec:
    """What a campaign varies and how it samples (see the module docstring).

    Attributes
    ----------
    sampling : {"uniform", "lhs", "grid"}
    samples : int
        Number of runs (for ``"grid"`` the product of ``grid_points``).
    seed : int
    steps : int or None
        Horizon (None: the design's).
    x0_lower, x0_upper, xr0_lower, xr0_upper : tuple of float or None
        Boxes of the initial states (None: the design's values).
    parameters : tuple of (name, lo, hi)
        Ranges of the varied parameters (names of :mod:`fsmc_sym.design.params`).
    grid_points : tuple of int or None
        Points per varied coordinate (``"grid"``).
    chunk_size : int or None
        Runs per task (None: chosen from the campaign size).
    plot_state, plot_parameters : tuple of str or None
        Axes of the figures.
    """

    sampling: str = "uniform"
    samples: int = 100
    seed: int = 0
    steps: int | None = None
    x0_lower: tuple[float, ...] | None = None
    x0_upper: tuple[float, ...] | None = None
    xr0_lower: tuple[float, ...] | None = None
    xr0_upper: tuple[float, ...] | None = None
    parameters: tuple[tuple[str, float, float], ...] = ()
    grid_points: tuple[int, ...] | None = None
    chunk_size: int | None = None
    plot_state: tuple[str, ...] | None = None
    plot_parameters: tuple[str, ...] | None = None

    @classmethod
    def from_table(cls, mapping: Mapping[str, Any], design: Any) -> CampaignSpec:
        """Validate a ``[campaign]`` table against ``design`` (DesignError naming the field)."""
        return campaign_from_table(mapping, design)

    def dimensions(self, design: Any) -> list[tuple[str, float, float]]:
        """The varied coordinates ``(column, lo, hi)``: x0[j], xr0[j] with lo < hi, params."""
        out = []
        for key in ("x0", "xr0"):
            lo, hi = getattr(self, f"{key}_lower"), getattr(self, f"{key}_upper")
            if lo is not None:
                out += [(f"{key}[{j}]", a, b) for j, (a, b) in enumerate(zip(lo, hi,
                                                                               strict=True))
                        if a < b]
        return out + [tuple(p) for p in self.parameters]

    def fixed_state(self, design: Any, key: str) -> tuple[float, ...]:
        """The x0 / xr0 used for coordinates that do not vary."""
        lo = getattr(self, f"{key}_lower")
        return tuple(lo) if lo is not None else tuple(getattr(design.simulation, key))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (stored in the campaign folder)."""
        return {"sampling": self.sampling, "samples": self.samples, "seed": self.seed,
                "steps": self.steps, "x0_lower": self.x0_lower, "x0_upper": self.x0_upper,
                "xr0_lower": self.xr0_lower, "xr0_upper": self.xr0_upper,
                "parameters": [list(p) for p in self.parameters],
                "grid_points": self.grid_points, "chunk_size": self.chunk_size,
                "plot_state": self.plot_state, "plot_parameters": self.plot_parameters}


def _box(tbl: Mapping[str, Any], key: str, n: int):
    lo_k, hi_k = f"{key}_lower", f"{key}_upper"
    if (lo_k in tbl) != (hi_k in tbl):
        raise DesignError(f"campaign.{lo_k} and campaign.{hi_k} must be given together")
    if lo_k not in tbl:
        return None, None
    lo = _vec(f"campaign.{lo_k}", tbl[lo_k], n)
    hi = _vec(f"campaign.{hi_k}", tbl[hi_k], n)
    for j, (a, b) in enumerate(zip(lo, hi, strict=True)):
        if a > b:
            raise DesignError(f"campaign.{lo_k}[{j}] must be <= campaign.{hi_k}[{j}] (an "
                              f"inverted range), got {a:g} > {b:g}")
    return lo, hi


def _parameters(raw: Any, design: Any) -> tuple[tuple[str, float, float], ...]:
    if not isinstance(raw, Mapping):
        raise DesignError(f"campaign.parameters must be a table of name = [lo, hi], got "
                          f"{type(raw).__name__}")
    flat: dict[str, Any] = {}
    for name, rng in raw.items():
        if name == "plant" and isinstance(rng, Mapping):   # TOML: plant.coupling = [..]
            flat.update({f"plant.{k}": v for k, v in rng.items()})
        else:
            flat[name] = rng
    out = []
    for name, rng in flat.items():
        path = f"campaign.parameters.{name}"
        ref = parse_param(name, design)
        if isinstance(rng, (str, bytes, Mapping)) or not isinstance(rng, Sequence) or \
                len(rng) != 2:
            got = len(rng) if isinstance(rng, Sequence) and not isinstance(rng, str) else rng
            raise DesignError(f"{path} must be a range [lo, hi] of two numbers, got {got!r}"
                              + (" entries" if isinstance(got, int) else ""))
        lo, hi = _num(f"{path}[0]", rng[0]), _num(f"{path}[1]", rng[1])
        if not lo < hi:
            what = "an empty range" if lo == hi else "an inverted range"
            raise DesignError(f"{path} must have lo < hi, got [{lo:g}, {hi:g}] ({what})")
        try:
            check_values([ref], {name: [lo, hi]})
        except DesignError as exc:
            raise DesignError(f"{path}: {exc}") from exc
        out.append((name, lo, hi))
    return tuple(out)


def _names(path: str, raw: Any, allowed: Sequence[str]) -> tuple[str, ...]:
    if isinstance(raw, (str, bytes)) or not isinstance(raw, Sequence) or len(raw) != 2:
        raise DesignError(f"{path} must be a list of two column names, got {raw!r}")
    for v in raw:
        if v not in allowed:
            raise DesignError(f"{path}: {v!r} is not a varied coordinate; varied: "
                              f"{', '.join(allowed) or 'none'}")
    return tuple(raw)


def campaign_from_table(raw: Any, design: Any) -> CampaignSpec:
    """Validate a ``[campaign]`` table (see :class:`CampaignSpec`)."""
    table("campaign", raw, _KEYS)
    n = design.n
    sampling = raw.get("sampling", "uniform")
    if sampling not in SAMPLINGS:
        raise DesignError(f"campaign.sampling must be one of "
                          f"{', '.join(map(repr, SAMPLINGS))}, got {sampling!r}")
    x0_lo, x0_hi = _box(raw, "x0", n)
    xr_lo, xr_hi = _box(raw, "xr0", n)
    params = _parameters(raw.get("parameters", {}), design)
    spec = CampaignSpec(sampling=sampling, seed=_int("campaign.seed", raw.get("seed", 0), 0),
                        steps=_steps(raw["steps"]) if "steps" in raw else None,
                        x0_lower=x0_lo, x0_upper=x0_hi, xr0_lower=xr_lo, xr0_upper=xr_hi,
                        parameters=params)
    dims = spec.dimensions(design)
    if not dims:
        raise DesignError("campaign varies nothing: give a box x0_lower < x0_upper (or xr0) "
                          "in some coordinate, or campaign.parameters")
    samples = _int("campaign.samples", raw.get("samples", 100), 1)
    grid = None
    if sampling == "grid":
        gp = raw.get("grid_points", 5)
        if isinstance(gp, int) and not isinstance(gp, bool):
            grid = (_int("campaign.grid_points", gp, 1),) * len(dims)
        elif isinstance(gp, Sequence) and not isinstance(gp, str) and len(gp) == len(dims):
            grid = tuple(_int(f"campaign.grid_points[{j}]", g, 1) for j, g in enumerate(gp))
        else:
            raise DesignError(f"campaign.grid_points must be an integer or a list of "
                              f"{len(dims)} integers (one per varied coordinate), got {gp!r}")
        total = math.prod(grid)
        if "samples" in raw and samples != total:
            raise DesignError(f"campaign.samples must equal the product of grid_points "
                              f"({total}) for sampling = 'grid', got {samples}")
        samples = total
    elif "grid_points" in raw:
        raise DesignError("campaign.grid_points applies to sampling = 'grid' only")
    if samples > MAX_RUNS:
        raise DesignError(f"campaign.samples must be <= {MAX_RUNS}, got {samples}")
    chunk = _int("campaign.chunk_size", raw["chunk_size"], 1) if "chunk_size" in raw else None
    names = [d[0] for d in dims]
    ps = _names("campaign.plot_state", raw["plot_state"], [c for c in names if "x" in c[:3]]) \
        if "plot_state" in raw else None
    pp = _names("campaign.plot_parameters", raw["plot_parameters"],
                [p[0] for p in params]) if "plot_parameters" in raw else None
    return CampaignSpec(sampling=sampling, samples=samples, seed=spec.seed, steps=spec.steps,
                        x0_lower=x0_lo, x0_upper=x0_hi, xr0_lower=xr_lo, xr0_upper=xr_hi,
                        parameters=params, grid_points=grid, chunk_size=chunk,
                        plot_state=ps, plot_parameters=pp)
