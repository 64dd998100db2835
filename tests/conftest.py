"""Shared fixtures and helpers of the test suite.

* :func:`assert_close` -- elementwise ``|a - b| <= atol + rtol |b|`` with a message
  naming the quantity, the worst entry and both values (NaN matches NaN, an
  infinity matches the same infinity);
* ``close_figures`` (autouse) -- ``matplotlib.pyplot.close("all")`` after each test;
* ``repo_root`` / ``examples_dir`` -- paths of the repository and its examples;
* ``paper_designs`` -- the three paper example designs (Sec. 5.1, 5.2 A and B);
* ``small_design`` / ``small_design_dict`` -- factories of a tiny, bounded design
  (the ``chain`` plant, 2 subsystems of relative degree 1: n = 2, 9 rules) built
  through :func:`fsmc_sym.design_from_dict`;
* :func:`to_toml` -- TOML text of a design dictionary (for design-file tests).
"""

from __future__ import annotations

import copy
import json
import math
import os
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np
import pytest

import fsmc_sym

#: The repository root (the folder holding pyproject.toml).
REPO_ROOT = Path(__file__).resolve().parent.parent
#: The example design files.
EXAMPLES_DIR = REPO_ROOT / "examples"
#: The three designs of the paper's Sec. 5 (equations.md section 9).
PAPER_EXAMPLES = ("paper_numerical", "paper_arm_step", "paper_arm_sine")

# tests/ has no __init__.py: make the numpy oracle importable from every test file.
_TESTS_DIR = str(Path(__file__).resolve().parent)
if _TESTS_DIR not in sys.path:
    sys.path.insert(0, _TESTS_DIR)


def assert_close(actual: Any, desired: Any, rtol: float = 1e-12, atol: float = 1e-14,
                 what: str = "value") -> None:
    """Assert ``|actual - desired| <= atol + rtol * |desired|`` elementwise.

    Parameters
    ----------
    actual, desired : array_like
        Same shape (a shape mismatch fails with its own message). NaN in the
        same place in both counts as equal; an infinity must match exactly.
    rtol, atol : float
        Relative and absolute tolerance.
    what : str
        Name of the compared quantity, used in the failure message.
    """
    a = np.asarray(actual, dtype=float)
    b = np.asarray(desired, dtype=float)
    if a.shape != b.shape:
        pytest.fail(f"{what}: shape {a.shape} != expected shape {b.shape}")
    nan_a, nan_b = np.isnan(a), np.isnan(b)
    if not np.array_equal(nan_a, nan_b):
        idx = np.unravel_index(int(np.argmax(nan_a != nan_b)), a.shape) if a.ndim else ()
        pytest.fail(f"{what}: NaN pattern differs, first at index {idx}: "
                    f"got {a[idx]!r}, expected {b[idx]!r}")
    inf_b = np.isinf(b)
    if not np.array_equal(np.isinf(a), inf_b) or np.any(a[inf_b] != b[inf_b]):
        pytest.fail(f"{what}: infinities differ (got {a[np.isinf(a) | inf_b]}, "
                    f"expected {b[np.isinf(a) | inf_b]})")
    ok = nan_a | inf_b
    with np.errstate(all="ignore"):
        err = np.where(ok, 0.0, np.abs(a - b))
        tol = np.where(ok, 1.0, atol + rtol * np.abs(b))
    if np.all(err <= tol):
        return
    ratio = np.where(ok, 0.0, err / tol)
    idx = np.unravel_index(int(np.argmax(ratio)), a.shape) if a.ndim else ()
    n_bad = int(np.sum(err > tol))
    rel = err[idx] / abs(b[idx]) if b[idx] != 0 else float("inf")
    pytest.fail(f"{what}: {n_bad} of {a.size} entries outside rtol={rtol:g}, atol={atol:g}; "
                f"worst at index {tuple(int(i) for i in idx)}: got {a[idx]!r}, expected "
                f"{b[idx]!r} (abs err {err[idx]:.3e}, rel err {rel:.3e})")


@pytest.fixture(autouse=True)
def close_figures():
    """Close every pyplot figure after each test (library code never uses pyplot)."""
    yield
    if "matplotlib.pyplot" in sys.modules:
        sys.modules["matplotlib.pyplot"].close("all")


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """The repository root."""
    return REPO_ROOT


@pytest.fixture(scope="session")
def examples_dir() -> Path:
    """The folder of the example design files."""
    return EXAMPLES_DIR


@pytest.fixture(scope="session")
def paper_designs() -> dict[str, fsmc_sym.Design]:
    """The three paper designs, loaded from examples/*.toml, by name."""
    return {name: fsmc_sym.load_design(EXAMPLES_DIR / f"{name}.toml") for name in PAPER_EXAMPLES}


def make_small_design_dict(*, order: int = 1, membership: str = "gaussian",
                           switching: str = "sat", substeps: int = 1, graph: str = "auto",
                           steps: int = 250, Ts: float = 0.1, G: Any = 1.0,
                           references: Sequence[Any] | None = None,
                           subsystem_overrides: Sequence[Mapping[str, Any]] = (),
                           top_overrides: Mapping[str, Any] | None = None) -> dict:
    """The raw dictionary of a tiny bounded design.

    Plant ``chain`` with 2 subsystems of relative degree ``order`` (n = 2 order,
    3^n rules), small gains, ``sat`` switching with boundary layer 0.2: with the
    defaults (and with ``substeps`` up to 3) the closed loop stays bounded for
    hundreds of steps (measured: |e| < 0.06 after 200 steps).

    Parameters
    ----------
    subsystem_overrides : sequence of mapping
        Entry i updates the table of subsystem i + 1.
    top_overrides : mapping
        Top-level sections to replace or add (e.g. ``{"verification": {...}}``).
    """
    C = [1.0] if order == 1 else [0.5, 1.0]
    a = [-0.5] if order == 1 else [0.02, 0.3]
    refs = list(references) if references is not None else [
        {"kind": "sine", "amplitude": 0.3, "omega": 1.0},
        {"kind": "constant", "value": 0.1},
    ]
    subs = []
    for i in range(2):
        sub = {"C": list(C), "a": list(a), "reference": copy.deepcopy(refs[i]), "bbar": 1.25,
               "alpha": 0.01, "beta": 0.1, "G": copy.deepcopy(G), "eps_h": 0.01, "k1": 0.2,
               "k2": 0.2, "switching": switching}
        if switching == "sat":
            sub["boundary_layer"] = 0.2
        if i < len(subsystem_overrides):
            sub.update(copy.deepcopy(dict(subsystem_overrides[i])))
        subs.append(sub)
    raw = {
        "name": "small",
        "description": "tiny bounded test design (chain plant)",
        "plant": {"name": "chain", "options": {"subsystems": 2, "order": order,
                                               "coupling": 0.2}},
        "simulation": {"Ts": Ts, "steps": steps, "x0": [0.2] * (2 * order)},
        "fuzzy": {"membership": membership, "phi": 1.0, "substeps": substeps},
        "subsystems": subs,
        "codegen": {"graph": graph},
    }
    raw.update(copy.deepcopy(dict(top_overrides or {})))
    return raw


def make_small_design(**kwargs: Any) -> fsmc_sym.Design:
    """:func:`make_small_design_dict` validated by :func:`fsmc_sym.design_from_dict`."""
    return fsmc_sym.design_from_dict(make_small_design_dict(**kwargs))


@pytest.fixture
def small_design() -> Callable[..., fsmc_sym.Design]:
    """Factory ``small_design(**kwargs) -> Design`` (see :func:`make_small_design_dict`)."""
    return make_small_design


@pytest.fixture
def small_design_dict() -> Callable[..., dict]:
    """Factory ``small_design_dict(**kwargs) -> dict`` (the raw, unvalidated design)."""
    return make_small_design_dict


# ---------------------------------------------------------------------------
# A minimal TOML writer (tomllib only reads): design dicts -> TOML text
# ---------------------------------------------------------------------------

def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def to_toml(raw: dict) -> str:
    """TOML text of a design dict: scalars first, then [tables] and [[arrays of tables]]."""
    lines = [f"{k} = {_toml_value(v)}" for k, v in raw.items()
             if not isinstance(v, dict) and not (isinstance(v, list) and v
                                                 and all(isinstance(x, dict) for x in v))]
    for k, v in raw.items():
        if isinstance(v, dict):
            lines.append(f"\n[{k}]")
            lines += [f"{kk} = {_toml_value(vv)}" for kk, vv in v.items()]
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for entry in v:
                lines.append(f"\n[[{k}]]")
                lines += [f"{kk} = {_toml_value(vv)}" for kk, vv in entry.items()]
    return "\n".join(lines) + "\n"
