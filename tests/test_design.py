"""Design files: every example loads, validates and simulates; bad files are rejected.

The rejection messages are the documented ones of :mod:`fsmc_sym.design.schema` (a field path
like ``subsystems[2].beta``, subsystems numbered from 1, what was expected, what was
got). Each bad case is checked through :func:`fsmc_sym.design_from_dict` and through a
TOML file read by :func:`fsmc_sym.load_design`.
"""

from __future__ import annotations

import copy
import json
import math
import re
import textwrap
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import EXAMPLES_DIR, assert_close, make_small_design_dict, to_toml

import fsmc_sym
from fsmc_sym import DesignError, design_from_dict, load_design
from fsmc_sym.base._io import to_json

EXAMPLE_FILES = sorted(EXAMPLES_DIR.glob("*.toml"))


def test_toml_writer_round_trips():
    raw = make_small_design_dict(G=[[1.0, 0.0], [0.0, 2.0]])
    raw["subsystems"][0]["k1"] = math.inf
    back = tomllib.loads(to_toml(raw))
    assert back["subsystems"][0]["k1"] == math.inf
    back["subsystems"][0]["k1"] = raw["subsystems"][0]["k1"] = 0.2
    assert back == raw


# ---------------------------------------------------------------------------
# Every example design
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("path", EXAMPLE_FILES, ids=[p.stem for p in EXAMPLE_FILES])
def test_example_loads_validates_and_simulates(path: Path):
    d = load_design(path)
    assert d.source == str(path) and d.name
    assert len(d.subsystems) == d.m and d.n == sum(d.plant.r)
    for s in d.subsystems:
        assert s.fuzzy.n_rules == 3 ** d.n and len(s.C) == s.r and len(s.a) == s.r
    # Validated content is deterministic and serializable.
    json.loads(to_json(d.to_dict()))
    again = design_from_dict(tomllib.loads(path.read_text()), name=path.stem)
    assert again.hash() == d.hash()
    # Simulates (a short horizon keeps large chain designs fast).
    N = min(d.steps, 20)
    res = fsmc_sym.simulate(d, steps=N)
    assert res.steps_requested == N and 1 <= res.n_steps <= N
    assert res.states.shape == (res.n_steps + 1, len(fsmc_sym.initial_state(d)))
    for f in ("y", "ybar", "e", "S", "u", "ghat", "theta_norm"):
        arr = getattr(res, f)
        assert arr.shape == (res.n_steps, d.m) and np.all(np.isfinite(arr))
    if res.diverged:
        assert res.diverged_at is not None and res.n_steps == min(res.diverged_at, N)
    else:
        assert res.diverged_at is None and res.n_steps == N and res.reason == "completed"


# Known answers: the paper's Sec. 5 values as restated in equations.md section 9.
PAPER_VALUES = {
    "paper_numerical": {
        "plant": ("paper_numerical", {"root": "cbrt"}), "Ts": 0.1, "steps": 50,
        "x0": (0.2, 0.0, 0.5, 0.0), "substeps": 10,
        "C": ((0.1, 1.0), (0.05, 1.0)), "a": ((0.02, 0.3), (0.02, 0.3)),
        "bbar": (1.4, 1.6), "alpha": (0.3, 0.58), "beta": (0.1, 0.3), "G": (1.0, 1.0),
        "eps_h": (0.01, 0.01), "k1": (0.8, 1.12), "k2": (1.6, 0.6),
        "ref": (("constant", 0.0), ("constant", 0.0)),
    },
    "paper_arm_step": {
        "plant": ("two_link_arm", {"discretization": "paper"}), "Ts": 0.01, "steps": 1000,
        "x0": (0.0, 0.0, 0.0, 0.0), "substeps": 10,
        "C": ((0.2, 1.0), (0.1, 1.0)), "a": ((-0.1, -0.3), (-0.1, -0.3)),
        "bbar": (0.4, 1.0), "alpha": (2.0, 0.1), "beta": (0.1, 0.2), "G": (1.0, 2.0),
        "eps_h": (0.01, 0.01), "k1": (4.0, 1.0), "k2": (3.0, 0.8),
        "ref": (("constant", 1.0), ("constant", 1.0)),
    },
    "paper_arm_sine": {
        "plant": ("two_link_arm", {"discretization": "paper"}), "Ts": 0.01, "steps": 1000,
        "x0": (0.5, 0.5, 0.0, 0.0), "substeps": 10,
        "C": ((0.2, 1.0), (0.1, 1.0)), "a": ((-0.1, -0.3), (-0.1, -0.3)),
        "bbar": (5.0, 5.0), "alpha": (2.0, 0.1), "beta": (0.1, 0.2), "G": (1.0, 2.0),
        "eps_h": (0.01, 0.01), "k1": (10.0, 5.0), "k2": (2.0, 1.0),
        "ref": (("sine", 0.5), ("cosine", 0.4)),
    },
}


@pytest.mark.parametrize("name", sorted(PAPER_VALUES))
def test_paper_examples_hold_the_papers_values(name, paper_designs):
    want = PAPER_VALUES[name]
    d = paper_designs[name]
    assert (d.plant_spec.name, dict(d.plant_spec.options)) == want["plant"]
    assert d.Ts == want["Ts"] and d.steps == want["steps"]
    assert d.simulation.x0 == want["x0"] and d.simulation.xr0 == (0.0,) * 4
    for i, s in enumerate(d.subsystems):
        assert (s.C, s.a) == (want["C"][i], want["a"][i])
        for key in ("bbar", "alpha", "beta", "eps_h", "k1", "k2"):
            assert getattr(s, key) == want[key][i], f"{name} subsystem {i + 1} {key}"
        assert s.G_kind == "scalar" and float(s.G) == want["G"][i]
        assert s.switching == "sign"
        kind, level = want["ref"][i]
        assert s.reference.kind == kind
        assert (s.reference.value if kind == "constant" else s.reference.amplitude) == level
        if kind != "constant":
            assert s.reference.omega == 1.0 and s.reference.phase == 0.0
        fz = s.fuzzy
        assert fz.membership == "gaussian" and fz.substeps == want["substeps"]
        assert fz.phi == (1.0,) * 4 and fz.sigma == (0.5,) * 4     # sigma = phi / 2
        assert fz.n_rules == 81 and not any(fz.theta0) and fz.ghat0 == 0.0


def test_defaults(small_design_dict):
    raw = small_design_dict()
    del raw["fuzzy"], raw["codegen"]
    for s in raw["subsystems"]:
        for key in ("reference", "switching", "boundary_layer"):
            s.pop(key, None)
    d = design_from_dict(raw)
    s = d.subsystems[0]
    assert s.switching == "sign" and s.reference.kind == "constant" and s.reference.value == 0
    fz = s.fuzzy
    assert fz.membership == "gaussian" and fz.phi == (1.0, 1.0) and fz.sigma == (0.5, 0.5)
    assert fz.substeps == 1 and fz.theta0 == (0.0,) * 9 and fz.ghat0 == 0.0
    assert d.codegen.graph == "auto" and d.codegen.prefix == "fsmc"
    assert d.simulation.xr0 == (0.0, 0.0) and d.simulation.divergence_threshold == 1e8


def test_per_subsystem_fuzzy_override_and_G_forms(small_design_dict):
    G_full = (np.eye(9) * 2 + 0.1).tolist()
    raw = small_design_dict(subsystem_overrides=[
        {"fuzzy": {"membership": "triangular", "phi": [0.5, 2.0], "sigma": 0.3},
         "G": [float(i + 1) for i in range(9)]},
        {"G": G_full}])
    d = design_from_dict(raw)
    s1, s2 = d.subsystems
    assert s1.fuzzy.membership == "triangular" and s1.fuzzy.phi == (0.5, 2.0)
    assert s1.fuzzy.sigma == (0.3, 0.3)
    assert s2.fuzzy.membership == "gaussian" and s2.fuzzy.phi == (1.0, 1.0)
    assert s1.G_kind == "diagonal" and s2.G_kind == "full"
    assert_close(s1.G_matrix, np.diag(np.arange(1.0, 10.0)), rtol=0, atol=0, what="diag G")
    assert_close(s2.G_matrix @ s2.ginv, np.eye(9), rtol=0, atol=1e-14, what="G G^-1")


def test_with_steps_and_hash(small_design):
    d = small_design()
    d2 = d.with_steps(7)
    assert d2.steps == 7 and d.steps == 250 and d2.hash() != d.hash()
    assert small_design().hash() == d.hash()
    with pytest.raises(DesignError, match=r"^simulation.steps must be >= 1, got 0$"):
        d.with_steps(0)


def test_user_plant_module(tmp_path, monkeypatch, small_design_dict):
    (tmp_path / "fsmc_test_userplant.py").write_text(textwrap.dedent("""
        import casadi as ca
        from fsmc_sym import Plant

        def make(Ts, gain=1.0):
            x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 2)
            return Plant.from_expressions("toy", (1, 1), x, u,
                                          ca.vertcat(0.5 * x[0] + gain * u[0],
                                                     0.5 * x[1] + gain * u[1]))

        def not_a_plant(Ts):
            return 42
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    raw = small_design_dict()
    raw["plant"] = {"module": "fsmc_test_userplant:make", "options": {"gain": 2.0}}
    with pytest.raises(DesignError, match=r"fsmc_test_userplant:make.*--allow-plant-module"):
        design_from_dict(raw)          # a design file never runs code without the opt-in
    d = design_from_dict(raw, allow_plant_module=True)
    assert d.plant.name == "toy" and d.plant_spec.module == "fsmc_test_userplant:make"
    assert_close(np.array(d.plant.step_function()([1.0, 2.0], [0.5, 0.25])).ravel(),
                 [1.5, 1.5], rtol=0, atol=0, what="user plant step")
    raw["plant"] = {"module": "fsmc_test_userplant:not_a_plant"}
    with pytest.raises(DesignError, match=r"must return fsmc_sym\.Plant, got int"):
        design_from_dict(raw, allow_plant_module=True)
    raw["plant"] = {"module": "fsmc_test_userplant:make", "options": {"speed": 1}}
    with pytest.raises(DesignError, match="rejected its arguments"):
        design_from_dict(raw, allow_plant_module=True)


# ---------------------------------------------------------------------------
# Bad designs
# ---------------------------------------------------------------------------

def _sub(i: int, **kv: Any) -> Callable[[dict], None]:
    """Mutation: update subsystem i (numbered from 1)."""
    def f(raw: dict) -> None:
        raw["subsystems"][i - 1].update(kv)
    return f


def _set(path: str, value: Any) -> Callable[[dict], None]:
    """Mutation: set raw[a][b]... = value (path 'a.b')."""
    def f(raw: dict) -> None:
        *head, last = path.split(".")
        node = raw
        for k in head:
            node = node[k]
        node[last] = value
    return f


def _del(path: str) -> Callable[[dict], None]:
    def f(raw: dict) -> None:
        *head, last = path.split(".")
        node = raw
        for k in head:
            node = node[int(k) - 1] if isinstance(node, list) else node[k]
        del node[last]
    return f


_EYE = np.eye(9).tolist()
_ASYM = copy.deepcopy(_EYE)
_ASYM[0][1] = 0.5
_SINGULAR = np.ones((9, 9)).tolist()
_NAN_G = copy.deepcopy(_EYE)
_NAN_G[2][2] = math.nan

_SUB_KEYS = ("C, a, reference, bbar, alpha, beta, G, eps_h, k1, k2, switching, "
             "boundary_layer, fuzzy, law, contraction, leakage, nominal, max_increment")
_FUZZY_KEYS = "membership, phi, sigma, substeps, theta0, ghat0"

#: (id, mutation of the small design dict, exact message or "re:" + regex)
BAD_CASES: list[tuple[str, Callable[[dict], None], str]] = [
    # unknown keys
    ("unknown-top", _set("solver", "x"),
     "design has an unknown key 'solver'; allowed keys: name, description, plant, simulation, "
     "fuzzy, subsystems, verification, codegen, campaign, tune, law, input_gain, certificate"),
    ("unknown-subsystem", _sub(2, gain=1.0),
     f"subsystems[2] has an unknown key 'gain'; allowed keys: {_SUB_KEYS}"),
    ("unknown-fuzzy", _set("fuzzy.width", 1.0),
     f"fuzzy has an unknown key 'width'; allowed keys: {_FUZZY_KEYS}"),
    ("unknown-subsystem-fuzzy", _sub(1, fuzzy={"centers": [1.0]}),
     f"subsystems[1].fuzzy has an unknown key 'centers'; allowed keys: {_FUZZY_KEYS}"),
    ("unknown-reference", _sub(1, reference={"kind": "sine", "freq": 1.0}),
     "subsystems[1].reference has an unknown key 'freq'; allowed keys: kind, value, "
     "amplitude, omega, phase, offset, start"),
    ("reference-key-not-applicable", _sub(2, reference={"kind": "constant", "amplitude": 1.0}),
     "subsystems[2].reference.amplitude does not apply to a 'constant' reference; "
     "allowed: value"),
    ("unknown-plant-option", _set("plant.options.speed", 1.0),
     "plant: plant 'chain' has no option 'speed'; allowed: coupling, order, subsystems"),
    ("unknown-plant-key", _set("plant.version", 2),
     "plant has an unknown key 'version'; allowed keys: name, module, options"),
    ("unknown-simulation-key", _set("simulation.solver", "rk4"),
     "simulation has an unknown key 'solver'; allowed keys: Ts, steps, x0, xr0, "
     "divergence_threshold"),
    ("unknown-verification-key", _set("verification", {"tolerance": 1.0}),
     "re:^verification has an unknown key 'tolerance'; allowed keys: omega_lower"),
    ("unknown-codegen-key", _set("codegen.language", "c"),
     "codegen has an unknown key 'language'; allowed keys: prefix, graph, real, mode"),
    # wrong types; strings are never evaluated
    ("string-expression-k1", _sub(1, k1="1+1"), "subsystems[1].k1 must be a number, got str '1+1'"),
    ("numeric-string-k2", _sub(2, k2="0.6"), "subsystems[2].k2 must be a number, got str '0.6'"),
    ("string-Ts", _set("simulation.Ts", "0.1"), "simulation.Ts must be a number, got str '0.1'"),
    ("string-x0", _set("simulation.x0", "[0.2, 0.2]"),
     "simulation.x0 must be a list of numbers, got str '[0.2, 0.2]'"),
    ("string-phi", _set("fuzzy.phi", "1"),
     "fuzzy.phi must be a list of numbers, got str '1'"),
    ("string-G", _sub(1, G="I"),
     "subsystems[1].G must be a scalar, a list (diagonal) or a list of lists (full), "
     "got str 'I'"),
    ("string-plant-option", _set("plant.options.order", "1"),
     "plant: plant 'chain': option order must be an integer >= 1, got '1'"),
    ("int-name", _set("name", 5), "name must be a string, got int 5"),
    ("plant-not-table", _set("plant", "chain"), "plant must be a table, got str 'chain'"),
    ("simulation-not-table", _set("simulation", [1]), "simulation must be a table, got list [1]"),
    ("subsystems-not-list", _set("subsystems", {"C": [1.0]}),
     "subsystems must be a list of tables ([[subsystems]]), got dict"),
    ("float-steps", _set("simulation.steps", 10.0),
     "simulation.steps must be an integer, got float 10.0"),
    ("float-substeps", _set("fuzzy.substeps", 2.5),
     "fuzzy.substeps must be an integer, got float 2.5"),
    # bool given for a number
    ("bool-bbar", _sub(1, bbar=True), "subsystems[1].bbar must be a number, got bool True"),
    ("bool-in-x0", _set("simulation.x0", [True, 0.0]),
     "simulation.x0[0] must be a number, got bool True"),
    ("bool-steps", _set("simulation.steps", True),
     "simulation.steps must be an integer, got bool True"),
    ("bool-G", _sub(2, G=False),
     "subsystems[2].G must be a scalar, a list (diagonal) or a list of lists (full), "
     "got bool False"),
    # NaN / inf (TOML nan / inf literals)
    ("nan-k2", _sub(1, k2=math.nan), "subsystems[1].k2 must be finite, got nan"),
    ("inf-Ts", _set("simulation.Ts", math.inf), "simulation.Ts must be finite, got inf"),
    ("neg-inf-x0", _set("simulation.x0", [0.2, -math.inf]),
     "simulation.x0[1] must be finite, got -inf"),
    ("nan-in-G", _sub(1, G=_NAN_G), "subsystems[1].G[2][2] must be finite, got nan"),
    ("inf-theta0", _set("fuzzy.theta0", math.inf), "fuzzy.theta0 must be finite, got inf"),
    ("nan-reference", _sub(1, reference={"kind": "sine", "amplitude": math.nan}),
     "subsystems[1].reference.amplitude must be finite, got nan"),
    ("inf-threshold", _set("simulation.divergence_threshold", math.inf),
     "simulation.divergence_threshold must be finite, got inf"),
    # out of range
    ("beta-above-one", _sub(2, beta=1.2), "subsystems[2].beta must be in (0, 1), got 1.2"),
    ("beta-one", _sub(1, beta=1.0), "subsystems[1].beta must be in (0, 1), got 1"),
    ("beta-zero", _sub(1, beta=0.0), "subsystems[1].beta must be in (0, 1), got 0.0"),
    ("alpha-negative", _sub(1, alpha=-0.1), "subsystems[1].alpha must be > 0, got -0.1"),
    ("bbar-zero", _sub(2, bbar=0.0), "subsystems[2].bbar must be > 0, got 0.0"),
    ("eps-negative", _sub(1, eps_h=-0.01), "subsystems[1].eps_h must be >= 0, got -0.01"),
    ("Ts-zero", _set("simulation.Ts", 0.0), "simulation.Ts must be > 0, got 0.0"),
    ("steps-zero", _set("simulation.steps", 0), "simulation.steps must be >= 1, got 0"),
    ("substeps-zero", _set("fuzzy.substeps", 0), "fuzzy.substeps must be >= 1, got 0"),
    ("phi-negative", _set("fuzzy.phi", -1.0), "fuzzy.phi must be > 0, got -1"),
    ("sigma-zero-entry", _set("fuzzy.sigma", [0.5, 0.0]), "fuzzy.sigma[1] must be > 0, got 0.0"),
    ("boundary-layer-zero", _sub(1, boundary_layer=0.0),
     "subsystems[1].boundary_layer must be > 0, got 0.0"),
    ("step-start-negative", _sub(1, reference={"kind": "step", "start": -1.0}),
     "subsystems[1].reference.start must be >= 0, got -1"),
    ("threshold-zero", _set("simulation.divergence_threshold", 0.0),
     "simulation.divergence_threshold must be > 0, got 0.0"),
    ("membership-unknown", _set("fuzzy.membership", "trapezoid"),
     "fuzzy.membership must be one of 'gaussian', 'triangular', got 'trapezoid'"),
    ("switching-unknown", _sub(1, switching="tanh"),
     "subsystems[1].switching must be one of 'sign', 'sat', got 'tanh'"),
    ("sat-without-boundary-layer", _sub(1, switching="sat", boundary_layer=None),
     "subsystems[1].boundary_layer is required with switching = 'sat'"),
    ("reference-kind-expression", _sub(1, reference={"kind": "expression"}),
     "subsystems[1].reference.kind must be one of 'constant', 'step', 'sine', 'cosine', "
     "got 'expression'"),
    ("reference-kind-missing", _sub(1, reference={"value": 1.0}),
     "subsystems[1].reference.kind is required but missing"),
    ("graph-unknown", _set("codegen.graph", "gpu"),
     "codegen.graph must be one of 'auto', 'sx', 'mx', got 'gpu'"),
    ("prefix-not-identifier", _set("codegen", {"prefix": "9lives"}),
     "re:^codegen.prefix must be a C identifier"),
    ("omega-box-half", _set("verification", {"omega_lower": [-1.0, -1.0]}),
     "verification.omega_lower and verification.omega_upper must be given together"),
    ("omega-box-empty", _set("verification", {"omega_lower": [-1.0, 1.0],
                                              "omega_upper": [1.0, 1.0]}),
     "verification.omega_lower[1] must be < verification.omega_upper[1], got 1 >= 1"),
    # wrong vector lengths
    ("C-length", _sub(1, C=[0.5, 1.0]), "subsystems[1].C must have 1 entries, got 2"),
    ("a-length", _sub(2, a=[]), "subsystems[2].a must have 1 entries, got 0"),
    ("x0-length", _set("simulation.x0", [0.0, 0.0, 0.0]),
     "simulation.x0 must have 2 entries, got 3"),
    ("xr0-length", _set("simulation.xr0", [0.0]), "simulation.xr0 must have 2 entries, got 1"),
    ("phi-length", _set("fuzzy.phi", [1.0, 1.0, 1.0]), "fuzzy.phi must have 2 entries, got 3"),
    ("theta0-length", _set("fuzzy.theta0", [0.0] * 8), "fuzzy.theta0 must have 9 entries, got 8"),
    ("G-diagonal-length", _sub(1, G=[1.0, 2.0]), "subsystems[1].G must have 9 entries, got 2"),
    ("G-matrix-shape", _sub(1, G=[[1.0, 0.0], [0.0, 1.0]]),
     "subsystems[1].G must be a scalar, a list of 9 diagonal entries or a 9x9 matrix "
     "(M = 3^n rules), got a 2x2 list"),
    ("subsystem-count", lambda raw: raw["subsystems"].pop(),
     "subsystems must have 2 entries (one per subsystem of plant 'chain'), got 1"),
    ("omega-length", _set("verification", {"omega_lower": [-1.0], "omega_upper": [1.0]}),
     "verification.omega_lower must have 2 entries, got 1"),
    # G structure
    ("G-not-symmetric", _sub(1, G=_ASYM),
     "subsystems[1].G must be symmetric, got G[0][1] = 0.5 but G[1][0] = 0"),
    ("G-singular", _sub(2, G=_SINGULAR),
     "subsystems[2].G must be invertible, got a singular 9x9 matrix"),
    ("G-zero", _sub(1, G=0.0), "subsystems[1].G must be invertible (G = g I with g != 0), got 0"),
    ("G-zero-diagonal", _sub(1, G=[1.0, 1.0, 1.0, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0]),
     "subsystems[1].G must be invertible, got a zero diagonal entry at index 3"),
    # missing required keys
    ("missing-alpha", _del("subsystems.1.alpha"), "subsystems[1].alpha is required but missing"),
    ("missing-k2", _del("subsystems.2.k2"), "subsystems[2].k2 is required but missing"),
    ("missing-simulation", _del("simulation"), "design.simulation is required but missing"),
    ("missing-plant", _del("plant"), "design.plant is required but missing"),
    ("missing-subsystems", _del("subsystems"), "design.subsystems is required but missing"),
    ("missing-x0", _del("simulation.x0"), "simulation.x0 is required but missing"),
    # bad plant name / module
    ("plant-unknown-name", _set("plant", {"name": "robot"}),
     "plant: unknown built-in plant 'robot'; built-ins: chain, paper_numerical, two_link_arm"),
    ("plant-name-and-module", _set("plant.module", "pkg.mod:make"),
     "plant must give exactly one of 'name' (a built-in) or 'module' "
     "('package.module:function'), got both"),
    ("plant-neither", _set("plant", {"options": {}}),
     "plant must give exactly one of 'name' (a built-in) or 'module' "
     "('package.module:function'), got neither"),
    ("plant-module-missing", _set("plant", {"module": "no_such_pkg_fsmc_test:make"}),
     "re:^plant: cannot import module 'no_such_pkg_fsmc_test' of user plant "
     "'no_such_pkg_fsmc_test:make'"),
    ("plant-module-no-colon", _set("plant", {"module": "os.path"}),
     "plant: a user plant must be named 'package.module:function', got 'os.path'"),
    ("plant-module-code", _set("plant", {"module": "os:system('true')"}),
     "plant: a user plant must be named 'package.module:function' with Python identifiers, "
     "got \"os:system('true')\""),
    ("plant-module-no-function", _set("plant", {"module": "math:no_such_function"}),
     "plant: module 'math' has no callable 'no_such_function' "
     "(user plant 'math:no_such_function')"),
    ("plant-option-bad-choice", _set("plant", {"name": "two_link_arm",
                                               "options": {"discretization": "midpoint"}}),
     "plant: plant 'two_link_arm': option discretization must be one of 'paper', 'euler', "
     "'rk4', got 'midpoint'"),
    ("plant-options-not-table", _set("plant.options", [1, 2]),
     "plant.options must be a table, got list"),
]


def _apply(mutate: Callable[[dict], None]) -> dict:
    raw = make_small_design_dict()
    mutate(raw)
    for s in raw.get("subsystems", []) if isinstance(raw.get("subsystems"), list) else []:
        for k in [k for k, v in s.items() if v is None]:
            del s[k]                      # a None value means "remove this key"
    return raw


def _check_message(exc: DesignError, expected: str, prefix: str = "") -> None:
    text = str(exc)
    if expected.startswith("re:"):
        assert re.search(expected[3:], text[len(prefix):]), f"message was: {text}"
    else:
        assert text == prefix + expected, f"message was: {text}"


@pytest.mark.parametrize(("case", "mutate", "expected"), BAD_CASES, ids=[c[0] for c in BAD_CASES])
def test_bad_design_dict_rejected(case, mutate, expected):
    # allow_plant_module: the plant-module cases check the module's own messages (without
    # the opt-in every plant.module is refused: tests/test_hostile.py)
    with pytest.raises(DesignError) as info:
        design_from_dict(_apply(mutate), allow_plant_module=True)
    _check_message(info.value, expected)


@pytest.mark.parametrize(("case", "mutate", "expected"), BAD_CASES, ids=[c[0] for c in BAD_CASES])
def test_bad_design_file_rejected(case, mutate, expected, tmp_path):
    path = tmp_path / f"{case}.toml"
    path.write_text(to_toml(_apply(mutate)))
    with pytest.raises(DesignError) as info:
        load_design(path, allow_plant_module=True)
    _check_message(info.value, expected)


def test_invalid_toml_rejected(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text('name = "x"\n[simulation\nTs = 0.1\n')
    with pytest.raises(DesignError, match=r"broken\.toml: not valid TOML"):
        load_design(path)
    path.write_text('name = "x"\nname = "y"\n')              # duplicate key
    with pytest.raises(DesignError, match="not valid TOML"):
        load_design(path)


def test_missing_file_rejected(tmp_path):
    with pytest.raises(DesignError, match="cannot read design file"):
        load_design(tmp_path / "nope.toml")


def test_nan_literal_in_toml_file(tmp_path):
    # TOML has nan / inf literals; they must be rejected, not propagated into the graphs.
    text = to_toml(make_small_design_dict()).replace("k1 = 0.2", "k1 = nan", 1)
    assert "k1 = nan" in text
    path = tmp_path / "nan.toml"
    path.write_text(text)
    with pytest.raises(DesignError, match=r"^subsystems\[1\]\.k1 must be finite, got nan$"):
        load_design(path)


@pytest.mark.parametrize("coupling", ["1+1", "0.5", True, math.nan])
def test_chain_coupling_string_rejected_as_design_error(coupling, small_design_dict):
    # A string where a number is expected is rejected, never converted or evaluated -- also
    # inside plant options; the error must be a DesignError naming the option.
    raw = small_design_dict()
    raw["plant"]["options"]["coupling"] = coupling
    with pytest.raises(DesignError, match=r"^plant: plant 'chain': option coupling"):
        design_from_dict(raw)
