"""Validated designs: the TOML design-file format and its frozen dataclasses.

A design gathers everything the paper's method needs -- the plant (1), the
reference model (2), the sliding manifolds (3)-(7), the fuzzy system (9)-(10),
the control law (15) with its gains (16) and the adaptive law (17) -- plus the
simulation, verification and code-generation settings.

Validation happens here and only here (:func:`design_from_dict`). Every error
is a :class:`~fsmc_sym.base.errors.DesignError` naming the field, what was expected
and what was found, e.g. ``subsystems[2].beta must be in (0, 1), got 1.2``.
Subsystems are numbered from 1, like the paper's i. Unknown keys are
rejected; strings are never evaluated.
"""

from __future__ import annotations

import decimal
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from fsmc_sym.base import limits
from fsmc_sym.base._fields import got as _got
from fsmc_sym.base._fields import table as _table
from fsmc_sym.base._fields import type_name as _type_name
from fsmc_sym.base._files import read_design_text
from fsmc_sym.base._io import sha256_text, to_json
from fsmc_sym.base.errors import DesignError, PlantError
from fsmc_sym.base.exact import (
    ExactNumbers,
    check_numbers,
    exact_of_table,
    exact_singular,
    exact_value,
    floats_of_table,
)
from fsmc_sym.blocks.fuzzy import MEMBERSHIPS
from fsmc_sym.blocks.plant import Plant, make_plant, split_user_plant_name
from fsmc_sym.blocks.reference import SIGNAL_KINDS, ReferenceSignal
from fsmc_sym.design.campaign_spec import campaign_from_table
from fsmc_sym.design.tune_spec import validate_tune_table

__all__ = [
    "FuzzySettings",
    "SubsystemDesign",
    "PlantSpec",
    "SimulationSettings",
    "VerificationSettings",
    "CodegenSettings",
    "CertificateSettings",
    "Design",
    "design_from_dict",
    "law_keys",
    "load_design",
]


# ---------------------------------------------------------------------------
# Dataclasses
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class FuzzySettings:
    """Settings of the dynamic fuzzy logic system of one subsystem.

    Attributes
    ----------
    membership : {"gaussian", "triangular"}
        Membership family of the three sets N, Z, P of each input.
    phi : tuple of float
        Partition parameter per input (set centers -phi, 0, +phi); length n.
    sigma : tuple of float
        Gaussian width per input; default ``phi / 2``.
    substeps : int
        DFLS repetitions per plant step, ``round(Ts / tau)`` (default 1).
    theta0 : tuple of float
        Initial consequents Theta(0), length 3^n (default all zero).
    ghat0 : float
        Initial lagged output ghat(0) (default 0).
    """

    membership: str
    phi: tuple[float, ...]
    sigma: tuple[float, ...]
    substeps: int
    theta0: tuple[float, ...]
    ghat0: float

    @property
    def n_rules(self) -> int:
        """Number of rules M = 3^n."""
        return len(self.theta0)


@dataclass(frozen=True, eq=False)
class SubsystemDesign:
    """Design of subsystem i (numbered from 1).

    Attributes
    ----------
    r : int
        Relative degree (from the plant).
    C : tuple of float
        Sliding coefficients ``[c_1, ..., c_r]``: S = C e (3)-(7).
    a : tuple of float
        Reference model coefficients ``[a_0, ..., a_{r-1}]`` of (2).
    reference : ReferenceSignal
        The signal r_i(k).
    bbar : float
        Upper bound of df_i/du_i (Assumption 2), > 0.
    alpha : float
        Adaptation constant alpha_i > 0 of (16)-(17).
    beta : float
        Adaptation constant beta_i in (0, 1).
    G_kind : {"scalar", "diagonal", "full"}
        How G_i was given.
    G : numpy.ndarray
        G_i as given: shape () for ``g I``, (M,) for a diagonal, (M, M) full.
    eps_h : float
        Switching gain eps_{i,h} of (15).
    k1, k2 : float
        Gains k_{i,1}, k_{i,2} of (15)-(16).
    switching : {"sign", "sat"}
        sgn(S) of (15), or sat(S / boundary_layer) (Sec. 4.3).
    boundary_layer : float
        Boundary-layer width phi_b (used with ``"sat"``).
    fuzzy : FuzzySettings
        The DFLS settings.
    law : {"paper", "gao"}
        Control law: ``"paper"`` is (15); ``"gao"`` the discrete-time reaching-law variant
        (L1)-(L4) of docs/law_variants.md.
    contraction : float
        Contraction factor q_i in [0, 1) of the reaching law (L1) (``law = "gao"`` only).
    leakage : float
        Leakage sigma_i in [0, 1) of the sigma-modified adaptive law (L4) (default 0:
        the paper's (17)).
    nominal : tuple of float
        Coefficients ``[n_0, ..., n_{r-1}]`` of the known nominal free response
        f0_i = sum_j n_j y_{i,k+j} of (L2) (``law = "gao"`` only; default zeros: all of
        f_i is unknown, as in the paper).
    max_increment : float or None
        Bound delta_i > 0 of the demanded increment |v_i - f0_i| per step, (L2') (``law =
        "gao"`` only; None, the default: no bound).
    """

    r: int
    C: tuple[float, ...]
    a: tuple[float, ...]
    reference: ReferenceSignal
    bbar: float
    alpha: float
    beta: float
    G_kind: str
    G: np.ndarray
    eps_h: float
    k1: float
    k2: float
    switching: str
    boundary_layer: float
    fuzzy: FuzzySettings
    law: str = "paper"
    contraction: float = 0.5
    leakage: float = 0.0
    nominal: tuple[float, ...] = ()
    max_increment: float | None = None

    @property
    def G_matrix(self) -> np.ndarray:
        """G_i as a dense M x M matrix (avoid for large M)."""
        M = self.fuzzy.n_rules
        if self.G_kind == "scalar":
            return float(self.G) * np.eye(M)
        if self.G_kind == "diagonal":
            return np.diag(self.G)
        return np.array(self.G)

    @property
    def ginv(self) -> float | np.ndarray:
        """G_i^{-1}: a float (scalar G), its diagonal (1-D) or the full inverse."""
        if self.G_kind == "scalar":
            return 1.0 / float(self.G)
        if self.G_kind == "diagonal":
            return 1.0 / np.asarray(self.G)
        return np.linalg.inv(self.G)


@dataclass(frozen=True)
class PlantSpec:
    """Which plant: a built-in ``name`` or a user ``module`` (``pkg.mod:function``).

    Attributes
    ----------
    name : str or None
        Built-in plant name (see ``fsmc_sym.BUILTIN_PLANTS``).
    module : str or None
        User plant constructor ``"package.module:function"``.
    options : tuple of (str, value)
        Options passed to the constructor, sorted by key.
    """

    name: str | None
    module: str | None
    options: tuple[tuple[str, Any], ...] = ()


@dataclass(frozen=True)
class SimulationSettings:
    """Simulation settings.

    Attributes
    ----------
    Ts : float
        Sampling period in seconds (t = k Ts).
    steps : int
        Number of closed-loop steps N.
    x0 : tuple of float
        Initial plant state (equations.md layout), length n.
    xr0 : tuple of float
        Initial reference-model state, length n (default zero).
    divergence_threshold : float
        A run is declared diverged at the first step where a state or output
        is non-finite or exceeds this magnitude.
    """

    Ts: float
    steps: int
    x0: tuple[float, ...]
    xr0: tuple[float, ...]
    divergence_threshold: float = 1e8


@dataclass(frozen=True)
class VerificationSettings:
    """Settings of the verification checks (all optional in a design file).

    Attributes
    ----------
    omega_lower, omega_upper : tuple of float or None
        The compact box Omega for Assumptions 1-2 (length n). Default: the box
        of the simulated trajectory widened by ``omega_margin``.
    u_lower, u_upper : tuple of float or None
        The input box for Assumptions 1-2 (length m). Default: the range of
        the simulated inputs widened by ``omega_margin``.
    omega_margin : float
        Widening of the trajectory box: each side moves out by
        ``omega_margin * max(width, 1e-3 * max(1, |center|))``.
    samples : int
        Random sample points in Omega (in addition to the grid).
    seed : int
        Seed of the random sampling.
    convergence_tol : float
        |e| and |S| must end below this for the closed-loop verdict.
    small_tol : float
        Outcome class "small" (not converged, tail max(|e|, |S|) < small_tol) versus
        "large" (:mod:`fsmc_sym.model.outcome`); default 1.0, or convergence_tol when
        that is larger; must be >= convergence_tol.
    lemma2_eps : float
        Required smallest eigenvalue of D_i (Lemma 2).
    interval_max_boxes : int
        Budget of the interval proof of Assumptions 1-2: boxes per bound
        (0 disables the proof; the sampled verdict then stands).
    interval_max_seconds : float
        Budget of the interval proof: seconds per bound.
    """

    omega_lower: tuple[float, ...] | None = None
    omega_upper: tuple[float, ...] | None = None
    u_lower: tuple[float, ...] | None = None
    u_upper: tuple[float, ...] | None = None
    omega_margin: float = 0.1
    samples: int = 2000
    seed: int = 0
    convergence_tol: float = 1e-2
    small_tol: float = 1.0
    lemma2_eps: float = 1e-6
    interval_max_boxes: int = 20000
    interval_max_seconds: float = 10.0


@dataclass(frozen=True)
class CertificateSettings:
    """The optional ``[certificate]`` table (verification.certificate; issue 16).

    Attributes
    ----------
    x0_lower, x0_upper : tuple of float or None
        The initial box X0 of the plant state (length n); None: the point x0.
    steps : int or None
        Finite-horizon budget (steps enclosed before the local theorem).
    seconds : float or None
        Time budget of the certificate.
    max_boxes : int or None
        Splitting budget of a box X0.
    """

    x0_lower: tuple[float, ...] | None = None
    x0_upper: tuple[float, ...] | None = None
    steps: int | None = None
    seconds: float | None = None
    max_boxes: int | None = None


@dataclass(frozen=True)
class CodegenSettings:
    """Code-generation settings.

    Attributes
    ----------
    prefix : str
        Prefix of the generated C functions (a C identifier).
    graph : {"auto", "sx", "mx"}
        Expression graph type: ``"sx"`` (scalar, fastest for small rule
        bases), ``"mx"`` (vector operations, generated code size independent
        of 3^n) or ``"auto"`` (SX up to 81 rules per subsystem, else MX).
    real : {"double", "float"}
        Real type of the generated C (``casadi_real``), literals and math functions.
    mode : {"bitwise", "fast"}
        ``"bitwise"`` (the VM's summation order, bit for bit) or ``"fast"``
        (reordered sums and -O3, within 1e-12 relative of the VM).
    """

    prefix: str = "fsmc"
    graph: str = "auto"
    real: str = "double"
    mode: str = "bitwise"


@dataclass(frozen=True, eq=False)
class Design:
    """A validated design. Build it with :func:`load_design` or :func:`design_from_dict`.

    Attributes
    ----------
    name : str
        Design name.
    description : str
        Free text.
    plant_spec : PlantSpec
        Which plant and its options.
    plant : Plant
        The plant built from ``plant_spec`` (CasADi Functions).
    simulation : SimulationSettings
        Ts, steps, initial states.
    subsystems : tuple of SubsystemDesign
        One per plant subsystem, numbered from 1.
    verification : VerificationSettings
        Verification settings.
    codegen : CodegenSettings
        Code-generation settings.
    source : str or None
        File the design was loaded from.
    exact : ExactNumbers or None
        The exact decimals of the design file's numbers (see
        :mod:`fsmc_sym.base.exact`); not part of the hash, never used by simulation or C.
    """

    name: str
    description: str
    plant_spec: PlantSpec
    plant: Plant
    simulation: SimulationSettings
    subsystems: tuple[SubsystemDesign, ...]
    verification: VerificationSettings = field(default_factory=VerificationSettings)
    codegen: CodegenSettings = field(default_factory=CodegenSettings)
    source: str | None = None
    exact: ExactNumbers | None = field(default=None, repr=False, compare=False)
    #: The validated ``[campaign]`` table (fsmc_sym.design.campaign_spec.CampaignSpec) or None.
    campaign: Any = None
    #: Nominal input-gain matrix B0 (m x m tuple of rows) of the ``"gao"`` law (L2), or None
    #: (then B0 = diag(bbar)); see docs/law_variants.md.
    input_gain: tuple[tuple[float, ...], ...] | None = None
    #: The validated ``[certificate]`` table (CertificateSettings) or None.
    certificate: CertificateSettings | None = None

    def exact_value(self, path: str, value: Any = None):
        """The exact rational of a field, e.g. ``"subsystems[1].k2"`` (see
        :mod:`fsmc_sym.base.exact`)."""
        return exact_value(self, path, value)

    @property
    def m(self) -> int:
        """Number of subsystems."""
        return self.plant.m

    @property
    def n(self) -> int:
        """State dimension."""
        return self.plant.n

    @property
    def Ts(self) -> float:
        """Sampling period."""
        return self.simulation.Ts

    @property
    def steps(self) -> int:
        """Number of closed-loop steps."""
        return self.simulation.steps

    def with_steps(self, steps: int) -> Design:
        """A copy of the design with another horizon."""
        steps = _int("simulation.steps", steps, 1)
        new = replace(self, simulation=replace(self.simulation, steps=steps))
        limits.check_design(new)
        return new

    def to_dict(self) -> dict[str, Any]:
        """A plain, JSON-serializable summary of the validated design."""
        subs = []
        for s in self.subsystems:
            G = s.G.tolist() if s.G_kind != "full" else f"full {s.G.shape[0]}x{s.G.shape[1]}"
            ref = asdict(s.reference)
            ref["function"] = (None if s.reference.function is None
                               else getattr(s.reference.function, "__name__", "function"))
            subs.append({
                "r": s.r, "C": list(s.C), "a": list(s.a), "reference": ref,
                "bbar": s.bbar, "alpha": s.alpha, "beta": s.beta,
                "G_kind": s.G_kind, "G": G, "eps_h": s.eps_h, "k1": s.k1, "k2": s.k2,
                "switching": s.switching, "boundary_layer": s.boundary_layer,
                "fuzzy": {"membership": s.fuzzy.membership, "phi": list(s.fuzzy.phi),
                          "sigma": list(s.fuzzy.sigma), "substeps": s.fuzzy.substeps,
                          "n_rules": s.fuzzy.n_rules, "ghat0": s.fuzzy.ghat0,
                          "theta0_zero": not any(s.fuzzy.theta0)},
            })
            subs[-1].update(_law_dict(s))
        return {
            "name": self.name,
            "description": self.description,
            "plant": {"name": self.plant_spec.name, "module": self.plant_spec.module,
                      "options": dict(self.plant_spec.options),
                      "description": self.plant.description, "r": list(self.plant.r)},
            "simulation": asdict(self.simulation),
            "subsystems": subs,
            "verification": asdict(self.verification),
            "codegen": asdict(self.codegen),
        } | ({} if self.input_gain is None else {"input_gain": [list(r) for r in
                                                                 self.input_gain]})

    def hash(self) -> str:
        """SHA-256 of everything that determines the generated graphs and results.

        Includes the serialized plant Functions (so a changed user plant
        changes the hash), the reference expressions and the full G and
        Theta(0).
        """
        payload = self.to_dict()
        payload.pop("description", None)
        if self.certificate is not None:  # only when present: existing hashes do not change
            payload["certificate"] = asdict(self.certificate)
        ver = payload["verification"]        # small_tol only when not the default (issue 20):
        if ver["small_tol"] == max(1.0, ver["convergence_tol"]):   # existing hashes stay
            del ver["small_tol"]
        payload["plant_f"] = sha256_text(self.plant.f.serialize())
        payload["plant_d"] = sha256_text(self.plant.d.serialize())
        k = ca.SX.sym("k")
        for s, sd in zip(payload["subsystems"], self.subsystems, strict=True):
            s["reference_expr"] = str(sd.reference.expr(k, self.Ts))
            s["G_full"] = sha256_text(np.ascontiguousarray(sd.G, dtype=float).tobytes().hex())
            s["theta0"] = sha256_text(repr(sd.fuzzy.theta0))
        return sha256_text(to_json(payload))


def law_keys(s: SubsystemDesign) -> dict[str, Any]:
    """The design-file keys of subsystem ``s``'s law (docs/law_variants.md), for writers of
    design files: empty for the paper's law without leakage; values as a TOML table takes."""
    out = {k: v for k, v in _law_dict(s).items() if v is not None}
    if "nominal" in out and not any(out["nominal"]):
        del out["nominal"]
    return out


def _law_dict(s: SubsystemDesign) -> dict[str, Any]:
    """The law keys of a subsystem summary: none for the paper's law without leakage, so
    that the hash and JSON of a design that does not use them are unchanged."""
    out: dict[str, Any] = {}
    if s.law != "paper":
        out.update(law=s.law, contraction=s.contraction, nominal=list(s.nominal),
                   max_increment=s.max_increment)
    if s.leakage != 0.0:
        out["leakage"] = s.leakage
    return out


# ---------------------------------------------------------------------------
# Field validators (private)
# ---------------------------------------------------------------------------

def _num(path: str, value: Any, *, lo: float | None = None, hi: float | None = None,
         lo_open: bool = False, hi_open: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise DesignError(f"{path} must be a number, got {_type_name(value)} {_got(value)}")
    try:
        v = float(value)
    except OverflowError:
        raise DesignError(f"{path} must be a number a double can hold (|x| < 1.8e308), got "
                          f"an integer of {value.bit_length()} bits") from None
    if not math.isfinite(v):
        raise DesignError(f"{path} must be finite, got {v}")
    bad_lo = lo is not None and (v <= lo if lo_open else v < lo)
    bad_hi = hi is not None and (v >= hi if hi_open else v > hi)
    if bad_lo or bad_hi:
        if lo is not None and hi is not None:
            rng = f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
            raise DesignError(f"{path} must be in {rng}, got {_g(v)}")
        if lo is not None:
            raise DesignError(f"{path} must be {'>' if lo_open else '>='} {lo:g}, got {_g(v)}")
        raise DesignError(f"{path} must be {'<' if hi_open else '<='} {hi:g}, got {_g(v)}")
    return v


def _g(v: float) -> str:
    return repr(v) if abs(v) < 1e-4 or abs(v) >= 1e6 else f"{v:g}"


#: Largest integer a design-file integer field may hold (int64).
_INT_MAX = 2**63 - 1


def _int(path: str, value: Any, lo: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise DesignError(f"{path} must be an integer, got {_type_name(value)} {_got(value)}")
    if abs(value) > _INT_MAX:
        raise DesignError(f"{path} must be an integer of at most 64 bits (|n| <= {_INT_MAX}), "
                          f"got an integer of {value.bit_length()} bits")
    if lo is not None and value < lo:
        raise DesignError(f"{path} must be >= {lo}, got {value}")
    return int(value)


def _str(path: str, value: Any, choices: Sequence[str] | None = None) -> str:
    if not isinstance(value, str):
        raise DesignError(f"{path} must be a string, got {_type_name(value)} {_got(value)}")
    if choices is not None and value not in choices:
        raise DesignError(f"{path} must be one of {', '.join(map(repr, choices))}, got {value!r}")
    return value


def _vec(path: str, value: Any, length: int | None = None, **bounds: Any) -> tuple[float, ...]:
    if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, Sequence):
        raise DesignError(f"{path} must be a list of numbers, got {_type_name(value)} "
                          f"{_got(value)}")
    if length is not None and len(value) != length:
        raise DesignError(f"{path} must have {length} entries, got {len(value)}")
    return tuple(_num(f"{path}[{j}]", v, **bounds) for j, v in enumerate(value))


def _scalar_or_vec(path: str, value: Any, length: int, **bounds: Any) -> tuple[float, ...]:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return (_num(path, value, **bounds),) * length
    return _vec(path, value, length, **bounds)


# ---------------------------------------------------------------------------
# Sections
# ---------------------------------------------------------------------------

_TOP_KEYS = ("name", "description", "plant", "simulation", "fuzzy", "subsystems",
             "verification", "codegen", "campaign", "tune", "law", "input_gain",
             "certificate")
#: Control laws (docs/law_variants.md): the paper's (15) and the reaching-law variant.
LAWS = ("paper", "gao")
_FUZZY_KEYS = ("membership", "phi", "sigma", "substeps", "theta0", "ghat0")
_SUB_KEYS = ("C", "a", "reference", "bbar", "alpha", "beta", "G", "eps_h", "k1", "k2",
             "switching", "boundary_layer", "fuzzy", "law", "contraction", "leakage",
             "nominal", "max_increment")
_REF_KEYS = ("kind", "value", "amplitude", "omega", "phase", "offset", "start")


def _plant(raw: Any, Ts: float, allow_module: bool = False) -> tuple[PlantSpec, Plant]:
    if isinstance(raw, Plant):
        return PlantSpec(name=None, module=f"<python object {raw.name}>"), raw
    tbl = _table("plant", raw, ("name", "module", "options"))
    if ("name" in tbl) == ("module" in tbl):
        raise DesignError("plant must give exactly one of 'name' (a built-in) or 'module' "
                          "('package.module:function'), got "
                          + ("both" if "name" in tbl else "neither"))
    name = _str("plant.name", tbl["name"]) if "name" in tbl else None
    module = _str("plant.module", tbl["module"]) if "module" in tbl else None
    options = tbl.get("options", {})
    if not isinstance(options, Mapping):
        raise DesignError(f"plant.options must be a table, got {_type_name(options)}")
    if module is not None and not allow_module:
        try:
            split_user_plant_name(module)
        except PlantError as exc:
            raise DesignError(f"plant: {exc}") from exc
        raise DesignError(f"plant.module = {module!r} names a user plant module: loading it "
                          f"imports and runs that Python code, which a design file may not do "
                          f"on its own; allow it with --allow-plant-module (Python: "
                          f"load_design(..., allow_plant_module=True)); the module is found "
                          f"via PYTHONPATH")
    try:
        plant = make_plant(name=name, module=module, Ts=Ts, options=options)
    except PlantError as exc:
        raise DesignError(f"plant: {exc}") from exc
    spec = PlantSpec(name=name, module=module, options=tuple(sorted(dict(options).items())))
    return spec, plant


def _fuzzy(path: str, raw: Mapping[str, Any], n: int) -> FuzzySettings:
    _table(path, raw, _FUZZY_KEYS)
    membership = _str(f"{path}.membership", raw.get("membership", "gaussian"), MEMBERSHIPS)
    phi = _scalar_or_vec(f"{path}.phi", raw.get("phi", 1.0), n, lo=0.0, lo_open=True)
    if "sigma" in raw:
        sigma = _scalar_or_vec(f"{path}.sigma", raw["sigma"], n, lo=0.0, lo_open=True)
    else:
        sigma = tuple(p / 2 for p in phi)
        if 0.0 in sigma:
            raise DesignError(f"{path}.phi is too small: its default Gaussian width phi / 2 "
                              f"underflows to 0, got phi = {min(phi)!r}")
    substeps = _int(f"{path}.substeps", raw.get("substeps", 1), 1)
    M = 3 ** n
    theta0 = _scalar_or_vec(f"{path}.theta0", raw.get("theta0", 0.0), M)
    ghat0 = _num(f"{path}.ghat0", raw.get("ghat0", 0.0))
    return FuzzySettings(membership, phi, sigma, substeps, theta0, ghat0)


def _reference(path: str, raw: Any) -> ReferenceSignal:
    if isinstance(raw, ReferenceSignal):
        if raw.kind == "expression" and not callable(raw.function):
            raise DesignError(f"{path}.function must be callable for kind 'expression'")
        return raw
    if isinstance(raw, (int, float)) and not isinstance(raw, bool):
        return ReferenceSignal("constant", value=_num(path, raw))
    tbl = _table(path, raw, _REF_KEYS, ("kind",))
    kind = _str(f"{path}.kind", tbl["kind"], [k for k in SIGNAL_KINDS if k != "expression"])
    allowed = {"constant": ("value",), "step": ("amplitude", "offset", "start"),
               "sine": ("amplitude", "omega", "phase", "offset"),
               "cosine": ("amplitude", "omega", "phase", "offset")}[kind]
    extra = [k for k in tbl if k not in allowed and k != "kind"]
    if extra:
        raise DesignError(f"{path}.{extra[0]} does not apply to a {kind!r} reference; "
                          f"allowed: {', '.join(allowed)}")
    vals = {k: _num(f"{path}.{k}", tbl[k]) for k in allowed if k in tbl}
    if kind == "step" and "start" in vals and vals["start"] < 0:
        raise DesignError(f"{path}.start must be >= 0, got {vals['start']:g}")
    return ReferenceSignal(kind, **vals)


def _G(path: str, raw: Any, M: int) -> tuple[str, np.ndarray]:
    if isinstance(raw, (int, float)) and not isinstance(raw, bool):
        g = _num(path, raw)
        if g == 0:
            raise DesignError(f"{path} must be invertible (G = g I with g != 0), got 0")
        return "scalar", np.array(g)
    if isinstance(raw, np.ndarray):
        raw = raw.tolist()
    if isinstance(raw, Sequence) and not isinstance(raw, str) and raw and \
            all(isinstance(v, Sequence) and not isinstance(v, str) for v in raw):
        if len(raw) != M or any(len(row) != M for row in raw):
            shape = f"{len(raw)}x{len(raw[0]) if raw else 0}"
            raise DesignError(f"{path} must be a scalar, a list of {M} diagonal entries or a "
                              f"{M}x{M} matrix (M = 3^n rules), got a {shape} list")
        G = np.array([_vec(f"{path}[{i}]", row, M) for i, row in enumerate(raw)])
        asym = float(np.max(np.abs(G - G.T)))
        if asym > 1e-12 * max(1.0, float(np.max(np.abs(G)))):
            i, j = np.unravel_index(int(np.argmax(np.abs(G - G.T))), G.shape)
            raise DesignError(f"{path} must be symmetric, got G[{i}][{j}] = {G[i, j]:g} but "
                              f"G[{j}][{i}] = {G[j, i]:g}")
        # no float symmetrization: G keeps the doubles of the decimals as written, so the
        # exact view (fsmc_sym.base.exact) of every entry stays valid; verification decides
        # symmetry and definiteness exactly on those decimals (issue 18)
        if exact_singular(G.tolist()):
            raise DesignError(f"{path} must be invertible, got a singular {M}x{M} matrix")
        return "full", G
    if isinstance(raw, Sequence) and not isinstance(raw, str):
        diag = np.array(_vec(path, raw, M))
        if np.any(diag == 0):
            raise DesignError(f"{path} must be invertible, got a zero diagonal entry "
                              f"at index {int(np.argmin(np.abs(diag)))}")
        return "diagonal", diag
    raise DesignError(f"{path} must be a scalar, a list (diagonal) or a list of lists (full), "
                      f"got {_type_name(raw)} {_got(raw)}")


def _law_fields(path: str, tbl: Mapping[str, Any], default_law: str,
                C: tuple[float, ...]) -> dict[str, Any]:
    """``law``, ``contraction``, ``leakage``, ``nominal``, ``max_increment`` of a subsystem
    table, validated (docs/law_variants.md section 1)."""
    law = _str(f"{path}.law", tbl.get("law", default_law), LAWS)
    for key in ("contraction", "nominal", "max_increment"):
        if law != "gao" and key in tbl:
            raise DesignError(f"{path}.{key} applies only to law = 'gao', got law = {law!r}")
    nominal = _vec(f"{path}.nominal", tbl.get("nominal", [0.0] * len(C)), len(C))
    q = _num(f"{path}.contraction", tbl.get("contraction", 0.5), lo=0.0, hi=1.0, hi_open=True)
    if law == "gao" and C[-1] == 0:
        raise DesignError(f"{path}.C: law = 'gao' divides by the last coefficient c_r, "
                          f"which must be nonzero, got C = {list(C)}")
    leak = _num(f"{path}.leakage", tbl.get("leakage", 0.0), lo=0.0, hi=1.0, hi_open=True)
    inc = (_num(f"{path}.max_increment", tbl["max_increment"], lo=0.0, lo_open=True)
           if "max_increment" in tbl else None)
    return {"law": law, "contraction": q, "leakage": leak,
            "nominal": nominal if law == "gao" else (), "max_increment": inc}


def _input_gain(raw: Any, m: int, subsystems: Sequence[SubsystemDesign]
                ) -> tuple[tuple[float, ...], ...]:
    """The design's ``input_gain`` B0: m x m, finite, well conditioned, only with 'gao'."""
    paper = [i + 1 for i, s in enumerate(subsystems) if s.law != "gao"]
    if paper:
        raise DesignError(f"input_gain is a constant of law = 'gao' and couples all "
                          f"subsystems; every subsystem must use it, got subsystems[{paper[0]}]"
                          f".law = {subsystems[paper[0] - 1].law!r}")
    if isinstance(raw, (str, bytes, Mapping)) or not isinstance(raw, Sequence) or \
            len(raw) != m:
        raise DesignError(f"input_gain must be a list of {m} rows of {m} numbers (a {m}x{m} "
                          f"matrix), got {_type_name(raw)} {_got(raw)}")
    rows = tuple(_vec(f"input_gain[{j}]", row, m) for j, row in enumerate(raw))
    cond = float(np.linalg.cond(np.array(rows)))
    if not cond < 1e12:
        raise DesignError(f"input_gain must be invertible (condition number < 1e12), got "
                          f"condition number {cond:.3g}")
    return rows


def _subsystem(i: int, raw: Any, r: int, n: int, fuzzy_defaults: Mapping[str, Any],
               default_law: str = "paper") -> SubsystemDesign:
    path = f"subsystems[{i}]"
    tbl = _table(path, raw, _SUB_KEYS, ("C", "a", "bbar", "alpha", "beta", "G", "eps_h",
                                        "k1", "k2"))
    C = _vec(f"{path}.C", tbl["C"], r)
    a = _vec(f"{path}.a", tbl["a"], r)
    ref = _reference(f"{path}.reference", tbl.get("reference", 0.0))
    bbar = _num(f"{path}.bbar", tbl["bbar"], lo=0.0, lo_open=True)
    alpha = _num(f"{path}.alpha", tbl["alpha"], lo=0.0, lo_open=True)
    beta = _num(f"{path}.beta", tbl["beta"], lo=0.0, hi=1.0, lo_open=True, hi_open=True)
    eps_h = _num(f"{path}.eps_h", tbl["eps_h"], lo=0.0)
    k1 = _num(f"{path}.k1", tbl["k1"])
    k2 = _num(f"{path}.k2", tbl["k2"])
    switching = _str(f"{path}.switching", tbl.get("switching", "sign"), ("sign", "sat"))
    if switching == "sat" and "boundary_layer" not in tbl:
        raise DesignError(f"{path}.boundary_layer is required with switching = 'sat'")
    bl = _num(f"{path}.boundary_layer", tbl.get("boundary_layer", 1.0), lo=0.0, lo_open=True)
    fz_raw = dict(fuzzy_defaults)
    over = tbl.get("fuzzy", {})
    _table(f"{path}.fuzzy", over, _FUZZY_KEYS)
    fz_raw.update(over)
    fuzzy = _fuzzy(f"{path}.fuzzy" if over else "fuzzy", fz_raw, n)
    G_kind, G = _G(f"{path}.G", tbl["G"], fuzzy.n_rules)
    G.setflags(write=False)
    return SubsystemDesign(r, C, a, ref, bbar, alpha, beta, G_kind, G, eps_h, k1, k2,
                           switching, bl, fuzzy, **_law_fields(path, tbl, default_law, C))


def _optional_vec(path: str, raw: Mapping[str, Any], key: str, length: int):
    return _vec(f"{path}.{key}", raw[key], length) if key in raw else None


def _verification(raw: Any, n: int, m: int) -> VerificationSettings:
    keys = ("omega_lower", "omega_upper", "u_lower", "u_upper", "omega_margin", "samples",
            "seed", "convergence_tol", "small_tol", "lemma2_eps", "interval_max_boxes",
            "interval_max_seconds")
    tbl = _table("verification", raw, keys)
    tol = _num("verification.convergence_tol", tbl.get("convergence_tol", 1e-2), lo=0.0,
               lo_open=True)
    lo = _optional_vec("verification", tbl, "omega_lower", n)
    hi = _optional_vec("verification", tbl, "omega_upper", n)
    ulo = _optional_vec("verification", tbl, "u_lower", m)
    uhi = _optional_vec("verification", tbl, "u_upper", m)
    for a_name, b_name, a, b in (("omega_lower", "omega_upper", lo, hi),
                                 ("u_lower", "u_upper", ulo, uhi)):
        if (a is None) != (b is None):
            raise DesignError(f"verification.{a_name} and verification.{b_name} must be given "
                              f"together")
        if a is not None:
            for j, (x, y) in enumerate(zip(a, b, strict=True)):
                if not x < y:
                    raise DesignError(f"verification.{a_name}[{j}] must be < "
                                      f"verification.{b_name}[{j}], got {x:g} >= {y:g}")
    return VerificationSettings(
        omega_lower=lo, omega_upper=hi, u_lower=ulo, u_upper=uhi,
        omega_margin=_num("verification.omega_margin", tbl.get("omega_margin", 0.1), lo=0.0),
        samples=_int("verification.samples", tbl.get("samples", 2000), 0),
        seed=_int("verification.seed", tbl.get("seed", 0), 0),
        convergence_tol=tol,
        small_tol=_small_tol(tbl, tol),
        lemma2_eps=_num("verification.lemma2_eps", tbl.get("lemma2_eps", 1e-6),
                        lo=0.0, lo_open=True),
        interval_max_boxes=_int("verification.interval_max_boxes",
                                tbl.get("interval_max_boxes", 20000), 0),
        interval_max_seconds=_num("verification.interval_max_seconds",
                                  tbl.get("interval_max_seconds", 10.0), lo=0.0, lo_open=True,
                                  hi=3600.0),
    )


def _small_tol(tbl: Mapping[str, Any], tol: float) -> float:
    """``verification.small_tol``: >= convergence_tol; default max(1.0, convergence_tol)."""
    if "small_tol" not in tbl:
        return max(1.0, tol)
    v = _num("verification.small_tol", tbl["small_tol"], lo=0.0, lo_open=True)
    if v < tol:
        raise DesignError(f"verification.small_tol must be >= verification.convergence_tol "
                          f"= {_g(tol)} (a converged run is small), got {_g(v)}")
    return v


def _certificate(raw: Any, n: int) -> CertificateSettings:
    tbl = _table("certificate", raw, ("x0_lower", "x0_upper", "steps", "seconds", "max_boxes"))
    lo = _optional_vec("certificate", tbl, "x0_lower", n)
    hi = _optional_vec("certificate", tbl, "x0_upper", n)
    if (lo is None) != (hi is None):
        raise DesignError("certificate.x0_lower and certificate.x0_upper must be given together, "
                          f"got only {'x0_lower' if hi is None else 'x0_upper'}")
    if lo is not None:
        for j, (x, y) in enumerate(zip(lo, hi, strict=True)):
            if not x <= y:
                raise DesignError(f"certificate.x0_lower[{j}] must be <= "
                                  f"certificate.x0_upper[{j}], got {x:g} > {y:g}")
    steps = _int("certificate.steps", tbl["steps"], 1) if "steps" in tbl else None
    if steps is not None and steps > 100000:
        raise DesignError(f"certificate.steps must be <= 100000, got {steps}")
    secs = (_num("certificate.seconds", tbl["seconds"], lo=0.0, lo_open=True, hi=86400.0)
            if "seconds" in tbl else None)
    boxes = _int("certificate.max_boxes", tbl["max_boxes"], 1) if "max_boxes" in tbl else None
    if boxes is not None and boxes > 10**6:
        raise DesignError(f"certificate.max_boxes must be <= 1000000, got {boxes}")
    return CertificateSettings(lo, hi, steps, secs, boxes)


def _codegen(raw: Any) -> CodegenSettings:
    tbl = _table("codegen", raw, ("prefix", "graph", "real", "mode"))
    prefix = limits.check_prefix(_str("codegen.prefix", tbl.get("prefix", "fsmc")))
    graph = _str("codegen.graph", tbl.get("graph", "auto"), ("auto", "sx", "mx"))
    real = _str("codegen.real", tbl.get("real", "double"), ("double", "float"))
    mode = _str("codegen.mode", tbl.get("mode", "bitwise"), ("bitwise", "fast"))
    return CodegenSettings(prefix, graph, real, mode)


def design_from_dict(raw: Mapping[str, Any], *, name: str | None = None,
                     source: str | None = None, allow_plant_module: bool = False) -> Design:
    """Validate a design given as a dictionary (the parsed TOML).

    Parameters
    ----------
    raw : mapping
        The design; see the README for the format. From Python, ``plant`` may
        also be a :class:`~fsmc_sym.blocks.plant.Plant` and a subsystem's
        ``reference`` a :class:`~fsmc_sym.blocks.reference.ReferenceSignal`.
    name : str, optional
        Name used when ``raw`` has no ``name``.
    source : str, optional
        Where the design came from (for messages and reports).
    allow_plant_module : bool
        Allow ``plant.module`` (a user plant ``"package.module:function"``, found
        via ``sys.path`` / PYTHONPATH): importing and calling it runs that code.
        Without it such a design is refused.

    Returns
    -------
    Design

    Raises
    ------
    DesignError
        On the first invalid field, naming it.
    """
    top = _table("design", raw, _TOP_KEYS, ("plant", "simulation", "subsystems"))
    limits.check_raw(top)
    dname = limits.check_name(_str("name", top.get("name", name or "design")))
    desc = _str("description", top.get("description", ""))
    sim = _table("simulation", top["simulation"],
                 ("Ts", "steps", "x0", "xr0", "divergence_threshold"), ("Ts", "steps", "x0"))
    Ts = _num("simulation.Ts", sim["Ts"], lo=0.0, lo_open=True)
    steps = _int("simulation.steps", sim["steps"], 1)
    spec, plant = _plant(top["plant"], Ts, allow_plant_module)
    n, m = plant.n, plant.m
    limits.check_plant(n, m)
    x0 = _vec("simulation.x0", sim["x0"], n)
    xr0 = _vec("simulation.xr0", sim["xr0"], n) if "xr0" in sim else (0.0,) * n
    thr = _num("simulation.divergence_threshold", sim.get("divergence_threshold", 1e8),
               lo=0.0, lo_open=True)
    fuzzy_defaults = _table("fuzzy", top.get("fuzzy", {}), _FUZZY_KEYS)
    subs_raw = top["subsystems"]
    if isinstance(subs_raw, Mapping) or not isinstance(subs_raw, Sequence):
        raise DesignError(f"subsystems must be a list of tables ([[subsystems]]), got "
                          f"{_type_name(subs_raw)}")
    if len(subs_raw) != m:
        raise DesignError(f"subsystems must have {m} entries (one per subsystem of plant "
                          f"{plant.name!r}), got {len(subs_raw)}")
    default_law = _str("law", top.get("law", "paper"), LAWS)
    subsystems = tuple(_subsystem(i + 1, s, plant.r[i], n, fuzzy_defaults, default_law)
                       for i, s in enumerate(subs_raw))
    gain = _input_gain(top["input_gain"], m, subsystems) if "input_gain" in top else None
    if "tune" in top:  # the search space of `fsmc tune` (fsmc_sym.design.tune_spec)
        validate_tune_table(top["tune"], m, n)
    design = Design(
        name=dname, description=desc, plant_spec=spec, plant=plant,
        simulation=SimulationSettings(Ts, steps, x0, xr0, thr), subsystems=subsystems,
        verification=_verification(top.get("verification", {}), n, m),
        codegen=_codegen(top.get("codegen", {})), source=source, input_gain=gain,
        certificate=_certificate(top["certificate"], n) if "certificate" in top else None,
    )
    limits.check_design(design)
    if "campaign" in top:
        design = replace(design, campaign=campaign_from_table(top["campaign"], design))
    return design


def load_design(path: str | Path, *, allow_plant_module: bool = False) -> Design:
    """Load and validate a TOML design file.

    The file must be a regular UTF-8 file within the limits of
    :mod:`fsmc_sym.base.limits`; a design file never runs code, unless
    ``allow_plant_module`` allows its ``plant.module`` (see :func:`design_from_dict`).

    Raises
    ------
    DesignError
        If the file cannot be read, is not valid TOML, or a field is invalid.
    """
    path = Path(path)
    text = read_design_text(path)
    try:  # one parse: exact decimals for the proofs, their nearest doubles for the rest
        parsed = tomllib.loads(text, parse_float=decimal.Decimal)
    except (tomllib.TOMLDecodeError, decimal.InvalidOperation) as exc:
        raise DesignError(f"{path}: not valid TOML: {exc}") from exc
    except ValueError as exc:  # e.g. an integer beyond Python's int-string conversion limit
        raise DesignError(f"{path}: a number cannot be read: {exc}") from exc
    except RecursionError as exc:
        raise DesignError(f"{path}: tables and arrays are nested too deeply (the limit is "
                          f"{limits.MAX_NESTING} levels)") from exc
    limits.check_nesting(parsed, str(path))
    check_numbers(parsed)            # bounded decimals and integers before any work
    design = design_from_dict(floats_of_table(parsed), name=path.stem, source=str(path),
                              allow_plant_module=allow_plant_module)
    return replace(design, exact=exact_of_table(parsed))
