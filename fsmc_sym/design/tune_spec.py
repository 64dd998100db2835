"""The search space of ``fsmc tune``: the ``[tune]`` table of a design file.

It lives in :mod:`fsmc_sym` because validating a design file validates all
its tables (one direction of data flow: :mod:`fsmc_sym.design.schema` must not import
the higher :mod:`tuning` package); :mod:`tuning.space` re-exports it.

A ``[tune]`` table (or a ``--space FILE.toml`` holding one, at top level or
under ``[tune]``) gives ranges of the controller parameters of the control law
(15), the gain conditions (16) and the adaptive law (17), and how each
candidate's campaign of initial states is drawn::

    [tune]
    k1 = [0.05, 1.5]            # every subsystem: k_{i,1} in [0.05, 1.5]
    "k2[2]" = [0.0, 2.0]        # subsystem 2 only (1-based, like the paper's i)
    alpha = [0.01, 1.0]
    beta = [0.05, 0.95]
    G_scale = [0.5, 20.0]       # G_i -> G_scale * G_i
    eps_h = [0.0, 0.05]
    boundary_layer = [0.01, 1.0]  # used by switching = "sat"
    switching = ["sign", "sat"] # structural: each is a separate design
    samples = 8                 # initial states per candidate (the design's x0 first)
    x0_spread = 0.1             # half-width of the box of initial states around x0
    budget = 200                # candidate evaluations (``--budget`` overrides)
    seed = 0                    # ``--seed`` overrides

A range is ``[lo, hi]`` with ``lo < hi`` inside the parameter's domain. A
parameter named without ``[i]`` is expanded to every subsystem; a name with
``[i]`` overrides that subsystem. Every error is a
:class:`fsmc_sym.DesignError` naming the field.

When a design has no ``[tune]`` table and no ``--space`` is given,
:func:`default_space` derives one from the design (documented there).
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fsmc_sym.base import limits
from fsmc_sym.base._fields import table
from fsmc_sym.base.errors import DesignError

__all__ = ["PARAMETERS", "Range", "TuneSpace", "space_from_table", "validate_tune_table",
           "load_space", "default_space"]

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
SETTINGS = ("switching", "samples", "x0_spread", "budget", "seed")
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
    """

    name: str
    subsystem: int
    lo: float
    hi: float

    @property
    def key(self) -> str:
        """Campaign parameter name, e.g. ``"k2[1]"``."""
        return f"{self.name}[{self.subsystem}]"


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
        Half-width of the uniform box of initial states around x0.
    budget : int or None
        Candidate evaluations (the CLI's ``--budget`` overrides).
    seed : int or None
        Seed (``--seed`` overrides).
    source : str
        Where the space came from (``"[tune]"``, a file, or ``"default"``).
    """

    ranges: tuple[Range, ...]
    switching: tuple[str, ...]
    samples: int = 8
    x0_spread: float = 0.1
    budget: int | None = None
    seed: int | None = None
    source: str = "[tune]"

    @property
    def dim(self) -> int:
        """Number of continuous dimensions."""
        return len(self.ranges)

    def bounds(self) -> list[tuple[float, float]]:
        """``[(lo, hi), ...]`` for scipy's optimizers."""
        return [(r.lo, r.hi) for r in self.ranges]

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serializable description ("what was searched")."""
        return {"ranges": {r.key: [r.lo, r.hi] for r in self.ranges},
                "switching": list(self.switching), "samples": self.samples,
                "x0_spread": self.x0_spread, "budget": self.budget, "seed": self.seed,
                "source": self.source}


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


def _int_setting(path: str, v: Any, lo: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise DesignError(f"{path} must be an integer >= {lo}, got {v!r}")
    return int(v)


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


def space_from_table(raw: Any, m: int, *, defaults: Mapping[str, Any] | None = None,
                     source: str = "[tune]", path: str = "tune") -> TuneSpace:
    """Validate a ``[tune]`` table for a design with ``m`` subsystems.

    Parameters
    ----------
    raw : mapping
        The parsed table.
    m : int
        Number of subsystems.
    defaults : mapping, optional
        ``{"switching": (...)}`` used when the table gives none.
    source : str
        Recorded in the result.
    path : str
        Field prefix of the error messages.

    Returns
    -------
    TuneSpace

    Raises
    ------
    DesignError
        Naming the field: unknown parameters, a subsystem index out of range,
        empty or inverted ranges, ranges outside a parameter's domain, bad
        settings, or a table without any parameter.
    """
    table(path, raw)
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
    if not glob and not per:
        raise DesignError(f"{path} gives no parameter range; give at least one of "
                          f"{', '.join(PARAMETERS)}")
    ranges = []
    for i in range(1, m + 1):
        for base in PARAMETERS:
            rng = per.get((base, i), glob.get(base))
            if rng is not None:
                ranges.append(Range(base, i, *rng))
    sw = _switching(f"{path}.switching", raw["switching"]) if "switching" in raw else \
        tuple((defaults or {}).get("switching", ("sign",)))
    samples = _int_setting(f"{path}.samples", raw.get("samples", 8), 1)
    if samples > limits.MAX_TUNE_SAMPLES:
        raise DesignError(f"{path}.samples must be <= {limits.MAX_TUNE_SAMPLES} (runs per "
                          f"candidate, MAX_TUNE_SAMPLES), got {samples}")
    spread = raw.get("x0_spread", 0.1)
    if isinstance(spread, bool) or not isinstance(spread, (int, float)) or \
            not math.isfinite(spread) or spread < 0:
        raise DesignError(f"{path}.x0_spread must be a finite number >= 0, got {spread!r}")
    budget = _int_setting(f"{path}.budget", raw["budget"], 1) if "budget" in raw else None
    seed = _int_setting(f"{path}.seed", raw["seed"], 0) if "seed" in raw else None
    return TuneSpace(tuple(ranges), sw, samples, float(spread), budget, seed, source)


def validate_tune_table(raw: Any, m: int) -> None:
    """Validate a design file's ``[tune]`` table (called by ``fsmc_sym.design.schema``).

    Raises
    ------
    DesignError
        See :func:`space_from_table`.
    """
    space_from_table(raw, m)


def load_space(path: str | Path, m: int) -> TuneSpace:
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
    return space_from_table(raw, m, source=str(path), path=f"{path.name}:tune")


def default_space(design) -> TuneSpace:
    """The search space used when a design has neither ``[tune]`` nor ``--space``.

    Per subsystem i (with the design's ``bbar_i``): ``k1 in [0.01, 1.5 / bbar_i]``,
    ``k2 in [0, 1.5 / bbar_i^2]`` (so ``bbar_i (k1 + k2 bbar_i)``, the size of the
    one-step switching term relative to ``|S|``, spans 0 to 3 and both sides of
    the discrete-time reaching bound are searched), ``alpha in [0.01, 1]``,
    ``beta in [0.02, 0.98]``, ``G_scale in [0.1, 10]``, ``eps_h in [0, 0.05]``;
    the design's own switching function; 8 initial states with
    ``x0_spread = 0.1``.
    """
    ranges = []
    for i, s in enumerate(design.subsystems, start=1):
        b = s.bbar
        ranges += [Range("k1", i, 0.01, 1.5 / b), Range("k2", i, 0.0, 1.5 / b ** 2),
                   Range("alpha", i, 0.01, 1.0), Range("beta", i, 0.02, 0.98),
                   Range("G_scale", i, 0.1, 10.0), Range("eps_h", i, 0.0, 0.05)]
    sw = tuple(dict.fromkeys(s.switching for s in design.subsystems))
    return TuneSpace(tuple(ranges), sw, 8, 0.1, None, None, "default")
