"""Figures of simulation results read at the size a reader sees them (issue 20 item 6).

A diverged run is marked at the step it diverged (t = k_div Ts), with the label
inside the panel; a diverged run's panel that spans orders of magnitude is drawn
on a symlog scale that the panel states; a bounded run keeps linear axes. The
axes carry the plant's names and units (the two-link arm: q1 [rad], tau1 [N m]),
and the outputs panel draws the reference signal r_i(k) of the model (2).
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import EXAMPLES_DIR
from matplotlib.backends.backend_agg import FigureCanvasAgg

import fsmc_sym
from fsmc_sym.base import _plotting


@pytest.fixture(scope="module")
def arm():
    return fsmc_sym.simulate(fsmc_sym.load_design(EXAMPLES_DIR / "paper_arm_step.toml"))


@pytest.fixture(scope="module")
def chain():
    return fsmc_sym.simulate(fsmc_sym.load_design(EXAMPLES_DIR / "chain_n4.toml"))


def _render(fig):
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return canvas.get_renderer()


@pytest.mark.parametrize("kind", ["outputs", "errors", "sliding", "inputs", "adaptive"])
def test_divergence_marker_at_the_step_and_inside_the_panel(arm, kind):
    assert arm.diverged and arm.diverged_at == arm.n_steps      # records kept up to k_div - 1
    fig = arm.plot(kind=kind)
    renderer = _render(fig)
    for ax in fig.axes:
        red = [ln for ln in ax.lines if ln.get_color() == "red"]
        assert len(red) == 1
        assert np.allclose(red[0].get_xdata(), arm.diverged_at * arm.Ts)
        assert ax.get_xlim()[1] >= arm.diverged_at * arm.Ts
        label = [t for t in ax.texts if t.get_text().startswith("diverged at k=")]
        assert [t.get_text().strip() for t in label] == [f"diverged at k={arm.diverged_at}"]
        box, frame = label[0].get_window_extent(renderer), ax.get_window_extent(renderer)
        assert frame.x0 <= box.x0 and box.x1 <= frame.x1 and box.y1 <= frame.y1 + 1


def test_a_diverged_run_goes_symlog_and_says_so(arm):
    fig = arm.plot(kind="inputs")
    for i, ax in enumerate(fig.axes):
        lt = _plotting.symlog_threshold([arm.u[:, i]])
        assert lt is not None                         # 1e3 N m spikes after a few N m
        assert ax.get_yscale() == "symlog"
        assert any(t.get_text() == f"symlog scale: linear within +-{lt:g}" for t in ax.texts)
        assert np.max(np.abs(arm.u[:, i])) > _plotting.SYMLOG_RANGE * np.median(
            np.abs(arm.u[:, i]))


def test_a_bounded_run_keeps_linear_axes(chain):
    assert not chain.diverged
    for kind in ("outputs", "sliding", "inputs"):
        for ax in chain.plot(kind=kind).axes:
            assert ax.get_yscale() == "linear"
            assert not [t for t in ax.texts if "symlog" in t.get_text() or "diverged" in
                        t.get_text()]


def test_symlog_threshold_rule():
    assert _plotting.symlog_threshold([np.array([1.0, 2.0, 3.0])]) is None
    assert _plotting.symlog_threshold([np.array([0.0, 0.0])]) is None
    assert _plotting.symlog_threshold([np.array([0.5, 0.7, 0.9, 1e6, np.nan])]) == 1.0
    # the log part spans at most six decades: linear within 1e-6 of the largest
    assert _plotting.symlog_threshold([np.array([3.0, 4.0, 5.0, 6.0, 1e9])]) == 1000.0
    # a reference at 0 does not pull the linear range down to 1e-9 (unreadable ticks)
    assert _plotting.symlog_threshold([np.zeros(8), np.array([0.2, 0.5, 0.9, 1e3])]) == 1.0
    assert _plotting._symlog_base([np.array([1.0, 1e3])], 1.0) == 10.0
    assert _plotting._symlog_base([np.array([1.0, 1e6])], 1e-6) == 1000.0


def test_plant_names_and_units_on_the_axes(arm, chain):
    assert [a.get_ylabel() for a in arm.plot(kind="outputs").axes] == ["q1 [rad]", "q2 [rad]"]
    assert [a.get_ylabel() for a in arm.plot(kind="inputs").axes] == ["tau1 [N m]",
                                                                      "tau2 [N m]"]
    assert arm.plot(kind="errors").axes[0].get_ylabel() == "e1 = q1 - ybar1 [rad]"
    assert all(a.get_xlabel() in ("", "t [s]") for a in arm.plot().axes)
    # a plant without names: y1, u1, no unit
    assert [a.get_ylabel() for a in chain.plot(kind="inputs").axes] == ["u1", "u2"]


def test_outputs_panel_draws_the_reference_signal(chain):
    design = fsmc_sym.load_design(EXAMPLES_DIR / "chain_n4.toml")
    fig = chain.plot(kind="outputs")
    for i, ax in enumerate(fig.axes):
        lines = {ln.get_label(): ln for ln in ax.lines}
        r = lines[f"r{i + 1}(k)"].get_ydata()
        sig = design.subsystems[i].reference
        want = [float(sig.expr(float(k), design.Ts)) for k in chain.k]
        np.testing.assert_allclose(r, want, rtol=0, atol=1e-15)
        assert f"ybar{i + 1} (reference model)" in lines


def test_campaign_axes_are_named_by_the_outputs(tmp_path):
    from fsmc_sym.campaign._plots import axis_labels
    from fsmc_sym.campaign.runner import load_campaign, run_campaign

    arm = fsmc_sym.load_design(EXAMPLES_DIR / "paper_arm_step.toml")
    assert axis_labels(arm) == {
        "x0[0]": "q1(0) [rad]  (x0[0])", "x0[1]": "q1(1) [rad]  (x0[1])",
        "x0[2]": "q2(0) [rad]  (x0[2])", "x0[3]": "q2(1) [rad]  (x0[3])",
        "xr0[0]": "ybar1(0) [rad]  (xr0[0])", "xr0[1]": "ybar1(1) [rad]  (xr0[1])",
        "xr0[2]": "ybar2(0) [rad]  (xr0[2])", "xr0[3]": "ybar2(1) [rad]  (xr0[3])"}
    design = fsmc_sym.load_design(EXAMPLES_DIR / "campaign_chain_n4.toml")
    res = run_campaign(design, tmp_path / "c", samples=40, steps=20, quiet=True)
    ax = res.plot_region().axes[0]
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("y1(0)  (x0[0])", "y2(0)  (x0[2])")
    # a summary.json written before the labels existed: the column names
    old = load_campaign(tmp_path / "c")
    old.summary.pop("axis_labels")
    assert old.plot_region().axes[0].get_xlabel() == "x0[0]"


def test_claim_audit_grid_is_a_readable_grid():
    """reports/claim_audit_figure.py: 4 x 4 panels, shared k1/k2 ranges, one legend."""
    import importlib.util
    import json

    root = EXAMPLES_DIR.parent / "reports"
    folder = root / "claim_audit" / "paper_numerical"
    if not (folder / "candidates.jsonl.gz").is_file():
        pytest.skip("no committed claim audit (bash reports/claim_audit.sh)")
    spec = importlib.util.spec_from_file_location("claim_audit_figure",
                                                  root / "claim_audit_figure.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    fig = mod.grid_figure(folder)
    ranges = json.loads((folder / "tune.json").read_text())["searched"]["ranges"]
    assert len(fig.axes) == 16 and len(fig.legends) == 1
    w, h = fig.get_size_inches() * 100
    assert w <= 1100 and h <= 1100                  # one screen, not a 2376 x 726 strip
    for n, ax in enumerate(fig.axes):
        i = 1 + n // 8
        assert ax.get_xlim() == tuple(ranges[f"k1[{i}]"])
        assert ax.get_ylim() == tuple(ranges[f"k2[{i}]"])
        assert ax.get_legend() is None
    n_points = sum(len(c.get_offsets()) for ax in fig.axes[:8] for c in ax.collections)
    assert n_points == json.loads((folder / "claim_audit.json").read_text())["candidates"]
