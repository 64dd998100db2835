"""The search space of ``fsmc tune``: the ``[tune]`` table of a design file.

It lives in :mod:`fsmc_sym` because validating a design file validates all
its tables (one direction of data flow: :mod:`fsmc_sym.design.schema` must not import
the higher :mod:`tuning` package); :mod:`tuning.space` re-exports it.

A ``[tune]`` table (or a ``--space FILE.toml`` holding one, at top level or
under ``[tune]``) gives ranges of the controller parameters of the control law
(15), the gain conditions (16) and the adaptive law (17), and how each
candidate's campaign of initial states is drawn and judged. Every key is
optional; ranges not given come from :func:`default_space`::

    [tune]
    k1 = [0.05, 1.5]            # every subsystem: k_{i,1} in [0.05, 1.5]
    "k2[2]" = [0.0, 2.0]        # subsystem 2 only (1-based, like the paper's i)
    alpha = [0.01, 1.0]
    beta = [0.05, 0.95]
    G_scale = [0.5, 20.0]       # G_i -> G_scale * G_i
    eps_h = [0.0, 0.05]
    boundary_layer = [0.01, 1.0]  # used by switching = "sat"
    log_scale = ["G_scale"]     # searched uniformly in log10 (needs lo > 0)
    finalists = 5               # at most this many verified after the search
    switching = ["sign", "sat"] # structural: each is a separate design
    samples = 8                 # initial states per candidate (the design's x0 first)
    x0_spread = 0.1             # half-width of the box of initial states around x0, or
    x0_lower = [0.1, -0.1, 0.4, -0.1]   # ... an explicit box (both bounds, n entries)
    x0_upper = [0.3, 0.1, 0.6, 0.1]
    steps = 200                 # horizon of the candidate campaigns (default 4x the design's)
    tol = 0.01                  # convergence tolerance of the campaigns (default the design's)
    plant_options = { root = "cube" }   # plant options replaced for the whole tune
    budget = 200                # candidate evaluations (``--budget`` overrides)
    seed = 0                    # ``--seed`` overrides

A range is ``[lo, hi]`` with ``lo < hi`` inside the parameter's domain. A
parameter named without ``[i]`` is expanded to every subsystem; a name with
``[i]`` overrides that subsystem. A table giving no range searches the default
ranges. Every error is a :class:`fsmc_sym.DesignError` naming the field.

When a design has no ``[tune]`` table and no ``--space`` is given,
:func:`default_space` derives one from the design (documented there).
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from fsmc_sym.base import limits
from fsmc_sym.base._fields import got, table
from fsmc_sym.base.errors import DesignError

__all__ = ["PARAMETERS", "SETTINGS", "DEFAULT_FINALISTS", "Range", "TuneSpace", "space_from_table",
           "validate_tune_table", "load_space", "default_space", "HORIZON_FACTOR"]

#: Tunable parameters and their domains ``(lo, hi, lo_open, hi_open)``.
PARAMETERS: dict[str, tuple[float, float, bool, bool]] = {
    "k1": (-math.inf, math.inf, False, False),
    "k2": (-math.inf, math.inf, False, False),
    "alpha": (0.0, math.inf, True, False),
    "beta": (0.0, 1.0, True, True),
    "G_scale": (0.0, math.inf, True, False),
    "eps_h": (0.0, math.inf, False, False),
    "boundary_layer": (0.0, math.inf, True, False),
}
#: Settings keys of the ``[tune]`` table (not parameters).
SETTINGS = ("switching", "samples", "x0_spread", "x0_lower", "x0_upper", "steps", "tol",
            "plant_options", "log_scale", "finalists", "budget", "seed")
#: Finalists verified after the search when ``[tune].finalists`` is not given.
DEFAULT_FINALISTS = 5
#: Default horizon of the candidate campaigns: this many times the design's steps.
HORIZON_FACTOR = 4
_NAME = re.compile(r"^(?P<base>[A-Za-z_0-9]+)(\[(?P<idx>[0-9]+)\])?$")


@dataclass(frozen=True)
class Range:
    """One searched parameter of one subsystem.

    Attributes
    ----------
    name : str
        ``"k1"``, ``"k2"``, ``"alpha"``, ``"beta"``, ``"G_scale"``, ``"eps_h"``
        or ``"boundary_layer"``.
    subsystem : int
        1-based subsystem index.
    lo, hi : float
        Bounds, ``lo < hi``.
    log : bool
        Searched uniformly in ``log10`` (``lo > 0``).
    """

    name: str
    subsystem: int
    lo: float
    hi: float
    log: bool = False

    @property
    def key(self) -> str:
        """Campaign parameter name, e.g. ``"k2[1]"``."""
        return f"{self.name}[{self.subsystem}]"

    def search_bounds(self) -> tuple[float, float]:
        """Bounds in the search coordinate (``log10`` of the value when :attr:`log`)."""
        return (math.log10(self.lo), math.log10(self.hi)) if self.log else (self.lo, self.hi)

    def value(self, z: float) -> float:
        """The parameter value of search coordinate ``z``, clipped into ``[lo, hi]``."""
        v = 10.0 ** float(z) if self.log else float(z)
        return min(max(v, self.lo), self.hi)


@dataclass(frozen=True)
class TuneSpace:
    """A validated search space.

    Attributes
    ----------
    ranges : tuple of Range
        The continuous dimensions, ordered by subsystem then parameter.
    switching : tuple of str
        Switching functions to search (``"sign"``, ``"sat"``); each is a separate
        design (and build).
    samples : int
        Initial states per candidate; run 0 is the design's own x0.
    x0_spread : float
        Half-width of the uniform box of initial states around x0 (when no
        explicit box is given).
    budget : int or None
        Candidate evaluations (the CLI's ``--budget`` overrides).
    seed : int or None
        Seed (``--seed`` overrides).
    source : str
        Where the space came from (``"[tune]"``, a file, or ``"default"``).
    steps : int or None
        Horizon of the candidate campaigns (None: ``HORIZON_FACTOR`` x the design's).
    tol : float or None
        Convergence tolerance of the campaigns (None: the design's
        ``verification.convergence_tol``).
    x0_lower, x0_upper : tuple of float or None
        An explicit box of initial states (both or neither).
    plant_options : tuple of (str, value)
        Plant options replaced for the whole tune (e.g. ``(("root", "cube"),)``).
    finalists : int
        At most this many candidates are verified after the search (``fsmc
        verify``), in rank order, stopping at the first certified one (nothing after
        it can outrank it; the best is verified in any case).
    """

    ranges: tuple[Range, ...]
    switching: tuple[str, ...]
    samples: int = 8
    x0_spread: float = 0.1
    budget: int | None = None
    seed: int | None = None
    source: str = "[tune]"
    steps: int | None = None
    tol: float | None = None
    x0_lower: tuple[float, ...] | None = None
    x0_upper: tuple[float, ...] | None = None
    plant_options: tuple[tuple[str, Any], ...] = ()
    finalists: int = DEFAULT_FINALISTS

    @property
    def dim(self) -> int:
        """Number of continuous dimensions."""
        return len(self.ranges)

    def bounds(self) -> list[tuple[float, float]]:
        """``[(lo, hi), ...]`` of the search coordinates for scipy's optimizers."""
        return [r.search_bounds() for r in self.ranges]

    def horizon(self, design_steps: int) -> int:
        """Steps of a candidate campaign for a design of ``design_steps`` steps."""
        if self.steps is not None:
            return self.steps
        return min(HORIZON_FACTOR * int(design_steps), limits.MAX_STEPS)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serializable description ("what was searched")."""
        return {"ranges": {r.key: [r.lo, r.hi] for r in self.ranges},
                "log_scale": [r.key for r in self.ranges if r.log],
                "switching": list(self.switching), "samples": self.samples,
                "x0_spread": self.x0_spread,
                "x0_lower": None if self.x0_lower is None else list(self.x0_lower),
                "x0_upper": None if self.x0_upper is None else list(self.x0_upper),
                "steps": self.steps, "tol": self.tol,
                "plant_options": dict(self.plant_options), "finalists": self.finalists,
                "budget": self.budget, "seed": self.seed, "source": self.source}


def _range(path: str, raw: Any, base: str) -> tuple[float, float]:
    if isinstance(raw, (str, bytes, Mapping)) or not isinstance(raw, Sequence):
        raise DesignError(f"{path} must be a range [lo, hi], got {type(raw).__name__} "
                          f"{raw!r}")
    if len(raw) != 2:
        raise DesignError(f"{path} must be a range [lo, hi] with 2 entries, got "
                          f"{len(raw)} entries{' (an empty range)' if not raw else ''}")
    vals = []
    for j, v in enumerate(raw):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise DesignError(f"{path}[{j}] must be a finite number, got {v!r}")
        vals.append(float(v))
    lo, hi = vals
    if not lo < hi:
        kind = "an empty" if lo == hi else "an inverted"
        raise DesignError(f"{path} must be a range [lo, hi] with lo < hi, got {kind} range "
                          f"[{lo:g}, {hi:g}] (to fix a parameter, set it in the design "
                          f"instead)")
    dlo, dhi, lo_open, hi_open = PARAMETERS[base]
    for v in (lo, hi):
        bad = (v <= dlo if lo_open else v < dlo) or (v >= dhi if hi_open else v > dhi)
        if bad:
            dom = f"{'(' if lo_open else '['}{dlo:g}, {dhi:g}{')' if hi_open else ']'}"
            raise DesignError(f"{path} must lie in the domain {dom} of {base}, got "
                              f"[{lo:g}, {hi:g}]")
    return lo, hi


def _int_setting(path: str, v: Any, lo: int, hi: int | None = None) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo or (hi is not None and v > hi):
        rule = f">= {lo}" if hi is None else f"in {lo}..{hi}"
        raise DesignError(f"{path} must be an integer {rule}, got {got(v)}")
    return int(v)


def _number(path: str, v: Any, *, positive: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or \
            v < 0 or (positive and v == 0):
        raise DesignError(f"{path} must be a finite number {'> 0' if positive else '>= 0'}, "
                          f"got {got(v)}")
    return float(v)


def _switching(path: str, raw: Any) -> tuple[str, ...]:
    vals = [raw] if isinstance(raw, str) else raw
    if isinstance(vals, (bytes, Mapping)) or not isinstance(vals, Sequence) or not vals:
        raise DesignError(f"{path} must be 'sign', 'sat' or a non-empty list of them, got "
                          f"{raw!r}")
    out: list[str] = []
    for j, v in enumerate(vals):
        if v not in ("sign", "sat"):
            raise DesignError(f"{path}[{j}] must be 'sign' or 'sat', got {v!r}")
        if v not in out:
            out.append(v)
    return tuple(out)


def _box(path: str, raw: Mapping[str, Any], n: int | None
         ) -> tuple[tuple[float, ...] | None, tuple[float, ...] | None]:
    """``x0_lower`` / ``x0_upper``: both or neither, n finite entries, lower <= upper."""
    have = [k for k in ("x0_lower", "x0_upper") if k in raw]
    if not have:
        return None, None
    if len(have) == 1:
        other = "x0_upper" if have[0] == "x0_lower" else "x0_lower"
        raise DesignError(f"{path}.{have[0]} needs {path}.{other} too (a box has both "
                          f"bounds), got only {have[0]}")
    if "x0_spread" in raw:
        raise DesignError(f"{path}: give either x0_spread or the box x0_lower / x0_upper, "
                          f"got both")
    out = []
    for k in ("x0_lower", "x0_upper"):
        v = raw[k]
        if isinstance(v, (str, bytes, Mapping)) or not isinstance(v, Sequence) or not v:
            raise DesignError(f"{path}.{k} must be a non-empty list of numbers, got {got(v)}")
        if n is not None and len(v) != n:
            raise DesignError(f"{path}.{k} must have {n} entries (one per state), got "
                              f"{len(v)}")
        for j, x in enumerate(v):
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
                raise DesignError(f"{path}.{k}[{j}] must be a finite number, got {got(x)}")
        out.append(tuple(float(x) for x in v))
    lo, hi = out
    if len(lo) != len(hi):
        raise DesignError(f"{path}.x0_lower and {path}.x0_upper must have the same length, "
                          f"got {len(lo)} and {len(hi)}")
    for j, (a, b) in enumerate(zip(lo, hi, strict=True)):
        if a > b:
            raise DesignError(f"{path}.x0_lower[{j}] must be <= x0_upper[{j}], got "
                              f"{a:g} > {b:g}")
    return lo, hi


def _plant_options(path: str, raw: Any) -> tuple[tuple[str, Any], ...]:
    table(path, raw)
    return tuple(sorted(dict(raw).items()))


def _log_scale(path: str, raw: Any) -> tuple[str, ...]:
    vals = [raw] if isinstance(raw, str) else raw
    if isinstance(vals, (bytes, Mapping)) or not isinstance(vals, Sequence):
        raise DesignError(f"{path} must be a list of parameter names, got {got(raw)}")
    for j, v in enumerate(vals):
        if v not in PARAMETERS:
            raise DesignError(f"{path}[{j}] must be one of {', '.join(PARAMETERS)}, got "
                              f"{got(v)}")
    return tuple(vals)


def _parse_ranges(path: str, raw: Mapping[str, Any], m: int
                  ) -> tuple[dict[str, tuple[float, float]],
                             dict[tuple[str, int], tuple[float, float]]]:
    glob: dict[str, tuple[float, float]] = {}
    per: dict[tuple[str, int], tuple[float, float]] = {}
    keys: dict[tuple[str, int], str] = {}       # aliases such as "k1[1]" and "k1[01]"
    for key, val in raw.items():
        if key in SETTINGS:
            continue
        mt = _NAME.match(str(key))
        base = mt.group("base") if mt else str(key)
        if mt is None or base not in PARAMETERS:
            raise DesignError(f"{path}.{key} is not a tunable parameter; allowed: "
                              f"{', '.join(PARAMETERS)} (optionally with a 1-based "
                              f"subsystem index, e.g. 'k2[1]'), and the settings "
                              f"{', '.join(SETTINGS)}")
        rng = _range(f"{path}.{key}", val, base)
        if mt.group("idx") is None:
            glob[base] = rng
        else:
            i = int(mt.group("idx"))
            if not 1 <= i <= m:
                raise DesignError(f"{path}.{key}: subsystem index must be in 1..{m}, got {i}")
            if (base, i) in keys:
                raise DesignError(f"{path}: {keys[(base, i)]!r} and {key!r} both set {base} of "
                                  f"subsystem {i}; give each parameter once")
            keys[(base, i)] = str(key)
            per[(base, i)] = rng
    return glob, per


def _ranges(path: str, raw: Mapping[str, Any], m: int, default: Sequence[Range]
            ) -> tuple[Range, ...]:
    glob, per = _parse_ranges(path, raw, m)
    log = _log_scale(f"{path}.log_scale", raw["log_scale"]) if "log_scale" in raw else None
    if not glob and not per:
        ranges = list(default)
    else:
        ranges = []
        for i in range(1, m + 1):
            for base in PARAMETERS:
                rng = per.get((base, i), glob.get(base))
                if rng is not None:
                    ranges.append(Range(base, i, *rng))
    if log is not None:
        for r in ranges:
            if r.name in log and not r.lo > 0:
                raise DesignError(f"{path}.log_scale: {r.key} needs a range with lo > 0 to "
                                  f"be searched in log10, got [{r.lo:g}, {r.hi:g}]")
        ranges = [replace(r, log=r.name in log) for r in ranges]
    return tuple(ranges)


def space_from_table(raw: Any, m: int, *, defaults: Mapping[str, Any] | None = None,
                     source: str = "[tune]", path: str = "tune", n: int | None = None
                     ) -> TuneSpace:
    """Validate a ``[tune]`` table for a design with ``m`` subsystems (``n`` states).

    Parameters
    ----------
    raw : mapping
        The parsed table.
    m : int
        Number of subsystems.
    defaults : mapping, optional
        ``{"switching": (...), "ranges": (Range, ...)}`` used when the table
        gives no switching or no range (the design's :func:`default_space`).
    source : str
        Recorded in the result.
    path : str
        Field prefix of the error messages.
    n : int, optional
        State dimension (checks the length of ``x0_lower`` / ``x0_upper``).

    Returns
    -------
    TuneSpace

    Raises
    ------
    DesignError
        Naming the field: unknown parameters, a subsystem index out of range,
        empty or inverted ranges, ranges outside a parameter's domain, bad
        settings.
    """
    table(path, raw)
    defaults = defaults or {}
    ranges = _ranges(path, raw, m, tuple(defaults.get("ranges", ())))
    sw = _switching(f"{path}.switching", raw["switching"]) if "switching" in raw else \
        tuple(defaults.get("switching", ("sign",)))
    samples = _int_setting(f"{path}.samples", raw.get("samples", 8), 1)
    if samples > limits.MAX_TUNE_SAMPLES:
        raise DesignError(f"{path}.samples must be <= {limits.MAX_TUNE_SAMPLES} (runs per "
                          f"candidate, MAX_TUNE_SAMPLES), got {samples}")
    spread = _number(f"{path}.x0_spread", raw.get("x0_spread", 0.1))
    lo, hi = _box(path, raw, n)
    steps = _int_setting(f"{path}.steps", raw["steps"], 1, limits.MAX_STEPS) \
        if "steps" in raw else None
    tol = _number(f"{path}.tol", raw["tol"], positive=True) if "tol" in raw else None
    popts = _plant_options(f"{path}.plant_options", raw["plant_options"]) \
        if "plant_options" in raw else ()
    finalists = _int_setting(f"{path}.finalists", raw.get("finalists", DEFAULT_FINALISTS), 0)
    budget = _int_setting(f"{path}.budget", raw["budget"], 1) if "budget" in raw else None
    seed = _int_setting(f"{path}.seed", raw["seed"], 0) if "seed" in raw else None
    return TuneSpace(ranges, sw, samples, spread, budget, seed, source, steps, tol, lo, hi,
                     popts, finalists)


def validate_tune_table(raw: Any, m: int, n: int | None = None) -> None:
    """Validate a design file's ``[tune]`` table (called by ``fsmc_sym.design.schema``).

    Raises
    ------
    DesignError
        See :func:`space_from_table`.
    """
    space_from_table(raw, m, n=n)


def load_space(path: str | Path, m: int, *, defaults: Mapping[str, Any] | None = None,
               n: int | None = None) -> TuneSpace:
    """Read a ``--space FILE.toml``: a ``[tune]`` table, or the keys at top level.

    Raises
    ------
    DesignError
        If the file cannot be read, is not TOML, or the table is invalid.
    """
    from fsmc_sym.base._files import read_design_text

    path = Path(path)
    try:
        text = read_design_text(path)
    except DesignError as exc:
        raise DesignError(f"space file: {exc}") from exc
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise DesignError(f"{path}: not valid TOML: {exc}") from exc
    if "tune" in raw:
        extra = [k for k in raw if k != "tune"]
        if extra:
            raise DesignError(f"{path}: a space file holds a [tune] table only, got also "
                              f"{extra[0]!r}")
        raw = raw["tune"]
    return space_from_table(raw, m, source=str(path), path=f"{path.name}:tune",
                            defaults=defaults, n=n)


def default_space(design) -> TuneSpace:
    """The search space used when a design has neither ``[tune]`` nor ``--space``.

    Per subsystem i (with the design's ``bbar_i``): ``k1 in [0.01, 1.5 / bbar_i]``,
    ``k2 in [0, 1.5 / bbar_i^2]`` (so ``bbar_i (k1 + k2 bbar_i)``, the size of the
    one-step switching term relative to ``|S|``, spans 0 to 3 and both sides of
    the discrete-time reaching bound are searched), ``alpha in [0.001, 1]``
    (log10), ``beta in [0.02, 0.98]``, ``G_scale in [0.1, 100]`` (log10),
    ``eps_h in [0, 0.05]``, ``boundary_layer in [0.01, 1]`` (log10, used by
    ``sat``); both switching functions ``sign`` and ``sat`` (Sec. 4.3); 8 initial
    states with ``x0_spread = 0.1``; a horizon of :data:`HORIZON_FACTOR` times the
    design's steps and the design's convergence tolerance.
    """
    ranges = []
    for i, s in enumerate(design.subsystems, start=1):
        b = s.bbar
        ranges += [Range("k1", i, 0.01, 1.5 / b), Range("k2", i, 0.0, 1.5 / b ** 2),
                   Range("alpha", i, 0.001, 1.0, log=True), Range("beta", i, 0.02, 0.98),
                   Range("G_scale", i, 0.1, 100.0, log=True), Range("eps_h", i, 0.0, 0.05),
                   Range("boundary_layer", i, 0.01, 1.0, log=True)]
    return TuneSpace(tuple(ranges), ("sign", "sat"), 8, 0.1, None, None, "default")
