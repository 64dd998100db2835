"""The documentation a user expects (issue 20 item 10), built and executed.

* ``make -C docs html``: the Sphinx API reference (autodoc + napoleon from the
  numpydoc docstrings) and the tutorial, with warnings as errors;
* ``examples/worked_example.ipynb``: load, simulate, verify, codegen, campaign
  and plot, executed with nbclient;
* the tutorial "your own plant": its design and plant run, and what it quotes
  (the verify summary, the (16) bound, the DC gain of the reference model) is
  what the code gives.
"""

from __future__ import annotations

import importlib.util
import shutil
import subprocess
import sys

import numpy as np
import pytest
from conftest import EXAMPLES_DIR

import fsmc_sym

REPO = EXAMPLES_DIR.parent
DOCS = REPO / "docs"
TUTORIAL = DOCS / "tutorial"


def _missing(*modules: str) -> str | None:
    gone = [m for m in modules if importlib.util.find_spec(m) is None]
    return None if not gone else (f"{', '.join(gone)} not installed (pip install -e "
                                  f"'.[test]' installs it)")


@pytest.mark.slow
@pytest.mark.skipif(_missing("sphinx") is not None, reason=str(_missing("sphinx")))
@pytest.mark.skipif(shutil.which("make") is None, reason="make is required")
def test_sphinx_html_builds_without_warnings(tmp_path):
    out = tmp_path / "build"
    p = subprocess.run(["make", "-C", str(DOCS), "html", f"BUILDDIR={out}",
                        f"SPHINXBUILD={sys.executable} -m sphinx"],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert "WARNING" not in p.stderr and "ERROR" not in p.stderr, p.stderr[-3000:]
    html = out / "html"
    tutorial = (html / "tutorial_own_plant.html").read_text(encoding="utf-8")
    assert "no unit DC gain" in tutorial and "y_{i,k+r_i} = f_i(x_k, u_{i,k})" in tutorial
    # the API pages hold the docstrings, not just the names
    design = (html / "api" / "design.html").read_text(encoding="utf-8")
    assert "load_design" in design and "Raises" in design
    model = (html / "api" / "model.html").read_text(encoding="utf-8")
    assert "SimulationResult" in model and "simulate" in model
    assert "make_plant" in (html / "api" / "blocks.html").read_text(encoding="utf-8")
    assert "generate" in (html / "api" / "codegen.html").read_text(encoding="utf-8")
    assert "verify" in (html / "api" / "verification.html").read_text(encoding="utf-8")


@pytest.mark.slow
@pytest.mark.skipif(_missing("nbclient", "nbformat", "ipykernel") is not None,
                    reason=str(_missing("nbclient", "nbformat", "ipykernel")))
def test_worked_notebook_executes():
    import nbclient
    import nbformat

    nb = nbformat.read(EXAMPLES_DIR / "worked_example.ipynb", as_version=4)
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code"), \
        "commit the notebook without outputs"
    nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                            resources={"metadata": {"path": str(EXAMPLES_DIR)}}).execute()
    outs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outs if o.output_type == "error"]
    text = "".join(o.get("text", "") for o in outs if o.output_type == "stream")
    for want in ("did not diverge", "codegen campaign_chain_n4", "same steps: True",
                 "max |y_C - y_VM| = 0.0", "exit code 1", "'diverged'"):
        assert want in text, want
    images = [o for o in outs if o.output_type in ("display_data", "execute_result")
              and "image/png" in o.get("data", {})]
    assert len(images) == 3                           # outputs, region, inputs


@pytest.fixture(scope="module")
def tutorial_design():
    sys.path.insert(0, str(TUTORIAL))
    try:
        yield fsmc_sym.load_design(TUTORIAL / "my_plant.toml", allow_plant_module=True)
    finally:
        sys.path.remove(str(TUTORIAL))
        sys.modules.pop("my_plant", None)


def test_tutorial_quotes_what_the_code_gives(tutorial_design):
    from verification import verify

    text = (DOCS / "tutorial_own_plant.rst").read_text(encoding="utf-8")
    d = tutorial_design
    s = d.subsystems[0]
    bound = s.alpha / (2 * s.beta) + s.beta / 2 * float(np.linalg.norm(np.linalg.inv(
        np.atleast_2d(s.G)), 2))
    assert f"k2 > {bound:.2f}" in text and s.k2 > bound
    sim = fsmc_sym.simulate(d)
    res = verify(d, sim_result=sim)
    assert f"{res.counts_text()} -> NOT VERIFIED" in text
    fails = [c.name for c in res.checks if c.verdict.value == "FAIL"]
    undecided = [c.name for c in res.checks if c.verdict.value == "UNDECIDED"]
    assert (fails, undecided) == (["lemma1_eps_h"], ["closed_loop_certificate"])  # as it says
    # no unit DC gain: r = 1.32 = 1 + sum(a) makes ybar (and y) settle at 1
    assert s.reference.amplitude == pytest.approx(1 + sum(s.a))
    np.testing.assert_allclose(sim.ybar[-1, 0], 1.0, rtol=1e-6)
    assert abs(sim.y[-1, 0] - 1.0) < 1e-2
    # the plant's names and units reach the figures
    assert sim.plot(kind="inputs").axes[0].get_ylabel() == "q [m^3/s]"


def test_constraints_pin_every_dependency_within_its_range():
    """constraints.txt (issue 20 item 11) pins each dependency, inside pyproject's range."""
    import tomllib

    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name

    pins = {}
    for line in (REPO / "constraints.txt").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            name, _, ver = line.partition("==")
            assert ver, f"not a pin: {line!r}"
            pins[canonicalize_name(name)] = ver.strip()
    meta = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    for spec in [*meta["dependencies"], *meta["optional-dependencies"]["test"]]:
        req = Requirement(spec)
        name = canonicalize_name(req.name)
        assert name in pins, f"{req.name} is not pinned in constraints.txt"
        assert req.specifier.contains(pins[name], prereleases=True), (req, pins[name])
    assert "casadi" in pins and "fsmc-sym" not in pins          # the project itself is not
