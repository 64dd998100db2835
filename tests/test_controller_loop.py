"""Controller (15), (17), reference model (2), closed loop and SimulationResult.

The CasADi graphs of :mod:`fsmc_sym.model.controller` and :mod:`fsmc_sym.model.loop` -- as SX
and as MX -- are compared, to 1e-12 relative, with the plain-numpy oracle
``tests/numpy_reference.py`` (equations.md sections 2, 3, 6, 7): on random
inputs, and over full closed-loop rollouts (the three paper designs up to their
divergence, bounded small designs for 250 steps).
"""

from __future__ import annotations

import functools
import zlib
from dataclasses import replace

import casadi as ca
import matplotlib
import numpy as np
import numpy_reference as npref
import pytest
from conftest import EXAMPLES_DIR, PAPER_EXAMPLES, assert_close, make_small_design
from matplotlib.figure import Figure

import fsmc_sym
from fsmc_sym.model.controller import (
    adaptive_layout,
    adaptive_size,
    controller_function,
    graph_type,
    initial_adaptive_state,
    reference_function,
)
from fsmc_sym.model.loop import (
    RECORD_FIELDS,
    closed_loop_step,
    initial_state,
    result_from_arrays,
    simulate,
)

matplotlib.use("Agg")

GRAPHS = ("sx", "mx")
FIELDS = ("y", "ybar", "e", "S", "u", "ghat", "theta_norm")


def _with_graph(design: fsmc_sym.Design, graph: str) -> fsmc_sym.Design:
    return replace(design, codegen=replace(design.codegen, graph=graph))


def _spd(M: int, seed: int) -> list[list[float]]:
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(M, M))
    G = A @ A.T / M + np.eye(M)
    return (0.5 * (G + G.T)).tolist()


#: Small designs by id (see conftest.make_small_design_dict); all bounded over 250 steps.
SMALL = {
    "small_sat_gauss": {},
    "small_sign_gauss": {"switching": "sign"},
    "small_sat_tri_sub3": {"membership": "triangular", "substeps": 3},
    "small_sign_tri": {"membership": "triangular", "switching": "sign"},
    "small_order2_sub3": {"order": 2, "substeps": 3},
    "small_diagG": {"G": [1.0, 2.0, 0.5, 1.5, 1.0, 3.0, 2.0, 1.0, 0.8]},
    "small_fullG_sub2": {"G": _spd(9, 0), "substeps": 2},
    "small_steps_refs": {"references": [
        {"kind": "step", "amplitude": 0.2, "offset": -0.1, "start": 0.35},
        {"kind": "cosine", "amplitude": 0.25, "omega": 2.0, "phase": 0.3, "offset": 0.05}]},
}


@functools.cache
def _design(name: str) -> fsmc_sym.Design:
    if name in SMALL:
        return make_small_design(**SMALL[name])
    return fsmc_sym.load_design(EXAMPLES_DIR / f"{name}.toml")


def _random_inputs(design, rng):
    n, nz = design.n, adaptive_size(design)
    x = rng.uniform(-1.5, 1.5, n)
    xr = rng.uniform(-1.0, 1.0, n)
    z = rng.normal(scale=0.5, size=nz)
    k = float(rng.integers(0, 2000))
    return x, xr, z, k


# ---------------------------------------------------------------------------
# Graph type and adaptive state layout
# ---------------------------------------------------------------------------

def test_graph_setting_selects_sx_or_mx(small_design):
    d = small_design()
    assert graph_type(d) is ca.SX          # auto, 9 rules
    assert controller_function(d).is_a("SXFunction")
    dm = small_design(graph="mx")           # via design_from_dict, codegen = {graph = "mx"}
    assert dm.codegen.graph == "mx" and graph_type(dm) is ca.MX
    assert controller_function(dm).is_a("MXFunction")
    assert controller_function(_with_graph(d, "mx")).is_a("MXFunction")
    assert closed_loop_step(_with_graph(d, "sx")).is_a("SXFunction")


def test_adaptive_layout_and_initial_state(small_design):
    # z = per subsystem [ghat_i, Theta_i (3^n entries)]; w = [x; xr; z].
    theta0 = list(np.arange(9) / 10)
    d = small_design(subsystem_overrides=[{"fuzzy": {"ghat0": 0.5, "theta0": theta0}}])
    assert adaptive_layout(d) == [(0, 9), (10, 9)]
    z0 = initial_adaptive_state(d)
    assert_close(z0, [0.5, *theta0, 0.0, *[0.0] * 9], rtol=0, atol=0, what="z(0)")
    w0 = initial_state(d)
    assert_close(w0, [0.2, 0.2, 0.0, 0.0, *z0], rtol=0, atol=0, what="w(0)")


# ---------------------------------------------------------------------------
# Control law (15) + adaptive law (17), one step, random inputs
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("graph", GRAPHS)
@pytest.mark.parametrize("name", [*PAPER_EXAMPLES, *SMALL])
def test_controller_matches_numpy(name, graph):
    design = _with_graph(_design(name), graph)
    F = controller_function(design)
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    for _ in range(8):
        x, xr, z, k = _random_inputs(design, rng)
        u, S, zn = (np.array(v).ravel() for v in F(x, xr, z, k))
        want = npref.controller_step(design, x, xr, z, k)
        assert_close(S, want["S"], what=f"S ({name}, {graph})")
        assert_close(u, want["u"], what=f"u ({name}, {graph})")
        assert_close(zn, want["z_next"], what=f"z_next ({name}, {graph})")


@pytest.mark.parametrize("graph", GRAPHS)
def test_control_law_hand_values_sign_and_sat(small_design, graph):
    # (15) on the small design (chain plant, r = 1, C = [1], a = [-0.5], bbar = 1.25,
    # eps_h = 0.01, k1 = k2 = 0.2, so k1 + k2 bbar = 0.45; boundary layer 0.2).
    # x = [0.15, -0.3], xr = [0.1, 0.2] -> e = S = [0.05, -0.5]; k = 0:
    #   r_1(0) = 0.3 sin(0) = 0, r_2 = 0.1;  ybar_next = -a0 ybar + r = [0.05, 0.2]
    #   ybar_next / bbar = [0.04, 0.16];  ghat = [0.1, -0.2] (z[0], z[10])
    #   |S| term: eps + 0.45 |S| = [0.01 + 0.0225, 0.01 + 0.225] = [0.0325, 0.235]
    # sign: u1 = 0.04 - 0.1 - 0.0325 = -0.0925;   u2 = 0.16 + 0.2 + 0.235 = 0.595
    # sat : sat(0.05/0.2) = 0.25 -> u1 = 0.04 - 0.1 - 0.0325 * 0.25 = -0.068125
    #       sat(-0.5/0.2) = -1   -> u2 = 0.595
    x, xr, k = [0.15, -0.3], [0.1, 0.2], 0.0
    z = np.zeros(20)
    z[0], z[10] = 0.1, -0.2
    for switching, u_want in (("sign", [-0.0925, 0.595]), ("sat", [-0.068125, 0.595])):
        d = small_design(switching=switching, graph=graph)
        u, S, _ = (np.array(v).ravel() for v in controller_function(d)(x, xr, z, k))
        assert_close(S, [0.05, -0.5], rtol=1e-15, what="S")
        assert_close(u, u_want, rtol=1e-14, what=f"u ({switching})")
    # S = 0 exactly (x = xr): sgn(0) = 0, so u = ybar_next / bbar - ghat.
    d = small_design(switching="sign", graph=graph)
    u, S, _ = (np.array(v).ravel() for v in controller_function(d)(xr, xr, z, k))
    assert_close(S, [0.0, 0.0], rtol=0, atol=0, what="S at x = xr")
    assert_close(u, [0.04 - 0.1, 0.16 + 0.2], rtol=1e-14, what="u at S = 0")


# ---------------------------------------------------------------------------
# Reference model (2)
# ---------------------------------------------------------------------------

def test_reference_model_hand_values(paper_designs):
    # equations.md section 2: paper example a = (0.02, 0.3), r = 0:
    #   ybar_{k+2} = -0.3 ybar_{k+1} - 0.02 ybar_k;  xr = [1, 2, 3, 4]
    #   -> [-0.3*2 - 0.02*1, -0.3*4 - 0.02*3] = [-0.62, -1.26]
    # Robot (a = (-0.1, -0.3)), scenario A r = 1: 0.3*2 + 0.1*1 + 1 = 1.7; 0.3*4 + 0.1*3 + 1 = 2.5
    xr = [1.0, 2.0, 3.0, 4.0]
    R = reference_function(paper_designs["paper_numerical"])
    assert_close(np.array(R(xr, 7.0)).ravel(), [2.0, -0.62, 4.0, -1.26], rtol=1e-15,
                 what="reference (2), Sec. 5.1")
    R = reference_function(paper_designs["paper_arm_step"])
    assert_close(np.array(R(xr, 7.0)).ravel(), [2.0, 1.7, 4.0, 2.5], rtol=1e-15,
                 what="reference (2), Sec. 5.2 A")


@pytest.mark.parametrize("graph", GRAPHS)
@pytest.mark.parametrize("name", ["paper_numerical", "paper_arm_sine", "small_steps_refs",
                                  "small_order2_sub3"])
def test_reference_model_matches_numpy(name, graph):
    design = _design(name)
    R = reference_function(design, ca.SX if graph == "sx" else ca.MX)
    rng = np.random.default_rng(11)
    ks = [0.0, 3.0, 4.0, *rng.integers(0, 3000, 10).astype(float)]   # step at 0.35 s
    for k in ks:
        xr = rng.uniform(-1, 1, design.n)
        want_new = [npref.reference_next_output(b, s.a, npref.reference_signal(s.reference, k,
                                                                               design.Ts))
                    for s, b in zip(design.subsystems, npref._blocks(xr, design.plant.r),
                                    strict=True)]
        want = npref._shift(xr, design.plant.r, want_new)
        assert_close(np.array(R(xr, k)).ravel(), want, what=f"xr_next ({name}, k={k})")


# ---------------------------------------------------------------------------
# Closed loop: one step, and full rollouts
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("graph", GRAPHS)
@pytest.mark.parametrize("name", [*PAPER_EXAMPLES, "small_sat_tri_sub3", "small_order2_sub3"])
def test_closed_loop_step_matches_numpy(name, graph):
    design = _with_graph(_design(name), graph)
    step = closed_loop_step(design)
    rng = np.random.default_rng(12)
    n, r, m = design.n, design.plant.r, design.m
    spec = design.plant_spec
    for _ in range(5):
        x, xr, z, k = _random_inputs(design, rng)
        w_next, rec = (np.array(v).ravel() for v in step(np.concatenate([x, xr, z]), k))
        c = npref.controller_step(design, x, xr, z, k)
        x_next = npref.plant_step(spec.name, dict(spec.options), design.Ts, r, x, c["u"])
        want_w = np.concatenate([x_next, npref._shift(xr, r, c["ybar_next"]), c["z_next"]])
        offs = np.cumsum([0, *r[:-1]])
        # the record has no |Theta|: SimulationResult computes it from the states
        want_rec = np.concatenate([x[offs], xr[offs], c["e"], c["S"], c["u"], c["ghat"]])
        assert len(want_rec) == len(RECORD_FIELDS) * m and w_next.shape == (2 * n + len(z),)
        assert_close(w_next, want_w, what=f"w_next ({name}, {graph})")
        assert_close(rec, want_rec, what=f"record ({name}, {graph})")


def _compare_rollouts(res: fsmc_sym.SimulationResult, ref: npref.NumpyRollout, label: str):
    # The common prefix first (so a disagreement on the divergence step still shows whether
    # the trajectories agreed before it), then the divergence step, then everything.
    common = min(res.n_steps, len(ref.y))
    for f in FIELDS:
        assert_close(getattr(res, f)[:common], getattr(ref, f)[:common],
                     what=f"{label}: {f} (first {common} steps)")
    assert res.diverged_at == ref.diverged_at, (
        f"{label}: fsmc_sym diverged_at={res.diverged_at} ({res.reason}), "
        f"numpy oracle diverged_at={ref.diverged_at}; both agree on the first {common} "
        f"steps; max |w| of the oracle's state {common}: "
        f"{np.max(np.abs(ref.states[min(common, len(ref.states) - 1)])):.4g}")
    for f in FIELDS:
        assert_close(getattr(res, f), getattr(ref, f), what=f"{label}: {f}")
    if res.diverged:
        # The last state is the one after the last kept step: for a diverged run it is the
        # exploded state (|w| up to ~1e12 on the paper arm), the output of a step with inputs
        # of ~1e7 and heavy cancellation, where rounding differences of the order of the
        # operations are amplified: compare it to 1e-10 relative, everything before to 1e-12.
        assert_close(res.states[:-1], ref.states[:-1], what=f"{label}: states")
        assert_close(res.states[-1], ref.states[-1], rtol=1e-10,
                     what=f"{label}: exploded state after the last kept step")
    else:
        assert_close(res.states, ref.states, what=f"{label}: states")


@pytest.mark.parametrize("graph", GRAPHS)
@pytest.mark.parametrize("name", PAPER_EXAMPLES)
def test_paper_rollout_matches_numpy_until_divergence(name, graph):
    # The faithful implementation diverges on all three paper designs (PREAMBLE); the
    # trajectory up to divergence and the divergence step must agree with the oracle.
    design = _with_graph(_design(name), graph)
    res = simulate(design)
    ref = npref.rollout(design)
    assert res.diverged and res.diverged_at is not None and res.diverged_at < design.steps
    assert res.n_steps == res.diverged_at
    _compare_rollouts(res, ref, f"{name} ({graph})")


@pytest.mark.parametrize("graph", GRAPHS)
@pytest.mark.parametrize("name", sorted(SMALL))
def test_bounded_rollout_matches_numpy(name, graph):
    design = _with_graph(_design(name), graph)
    assert design.steps >= 200
    res = simulate(design)
    ref = npref.rollout(design)
    assert not res.diverged and res.reason == "completed" and res.n_steps == design.steps
    assert np.max(np.abs(res.e[-50:])) < 0.2, "the small design is meant to be bounded"
    _compare_rollouts(res, ref, f"{name} ({graph})")
    assert_close(res.t, np.arange(design.steps) * design.Ts, rtol=1e-15, what="t = k Ts")


# ---------------------------------------------------------------------------
# Divergence truncation
# ---------------------------------------------------------------------------

def test_divergence_truncation_from_arrays(small_design):
    d = small_design()
    nw, m, N = 2 * d.n + adaptive_size(d), d.m, 10
    rng = np.random.default_rng(13)
    w0 = rng.uniform(-1, 1, nw)
    W0, R0 = rng.uniform(-1, 1, (nw, N)), rng.uniform(-1, 1, (len(RECORD_FIELDS) * m, N))

    res = result_from_arrays(d, w0, W0, R0)
    assert not res.diverged and res.diverged_at is None and res.reason == "completed"
    assert res.n_steps == N and res.states.shape == (N + 1, nw)

    R = R0.copy()
    R[3 * m, 5] = np.nan                      # S_1 of step 5 is NaN
    res = result_from_arrays(d, w0, W0, R)
    assert res.diverged and res.diverged_at == 5 and res.n_steps == 5
    assert res.reason == "non-finite record at step 5"
    assert_close(res.S, R0[3 * m:4 * m, :5].T, rtol=0, atol=0, what="S kept before step 5")
    assert_close(res.states, np.vstack([w0, W0[:, :5].T]), rtol=0, atol=0, what="states kept")
    assert_close(res.k, np.arange(5), rtol=0, atol=0, what="k kept")

    W = W0.copy()
    W[0, 2] = 1e9                              # w_3 (state after step 2) exceeds 1e8
    res = result_from_arrays(d, w0, W, R)
    assert res.diverged_at == 3 and res.n_steps == 3
    assert res.reason == "|value| > 1e+08 state at step 3"

    W = W0.copy()
    W[1, N - 1] = np.inf                       # only the state after the last step is bad
    res = result_from_arrays(d, w0, W, R0)
    assert res.diverged and res.diverged_at == N and res.n_steps == N
    assert "after the last step 9" in res.reason


def test_divergence_threshold_of_the_design(small_design):
    # A low threshold makes the bounded design "diverge" where |state| or |record| > 0.25
    # first; the oracle applies the same rule independently.
    d = small_design(top_overrides={"simulation": {"Ts": 0.1, "steps": 250, "x0": [0.2, 0.2],
                                                   "divergence_threshold": 0.25}})
    res = simulate(d)
    ref = npref.rollout(d)
    assert res.diverged and res.diverged_at == ref.diverged_at
    assert res.reason.startswith("|value| > 0.25")
    for f in FIELDS:
        assert np.all(np.abs(getattr(res, f)) <= 0.25)
    _compare_rollouts(res, ref, "threshold 0.25")


# ---------------------------------------------------------------------------
# SimulationResult: CSV / NPZ, plots, summary
# ---------------------------------------------------------------------------

@pytest.fixture(scope="module")
def bounded_result() -> fsmc_sym.SimulationResult:
    return simulate(make_small_design(steps=60))


@pytest.fixture(scope="module")
def diverged_result() -> fsmc_sym.SimulationResult:
    return simulate(_design("paper_numerical"))


CSV_HEADER = "k,t,y1,y2,ybar1,ybar2,e1,e2,S1,S2,u1,u2,ghat1,ghat2"


@pytest.mark.parametrize("which", ["bounded", "diverged"])
def test_csv_round_trip(which, bounded_result, diverged_result, tmp_path):
    res = bounded_result if which == "bounded" else diverged_result
    path = res.to_csv(tmp_path / "traj.csv")
    lines = path.read_text().splitlines()
    assert lines[0] == CSV_HEADER
    assert len(lines) == 1 + res.n_steps
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    assert_close(data[:, 0], res.k, rtol=0, atol=0, what="k")
    assert_close(data[:, 1], res.t, rtol=0, atol=0, what="t")
    for j, f in enumerate(("y", "ybar", "e", "S", "u", "ghat")):
        assert_close(data[:, 2 + 2 * j:4 + 2 * j], getattr(res, f), rtol=0, atol=0, what=f)


@pytest.mark.parametrize("which", ["bounded", "diverged"])
def test_npz_round_trip(which, bounded_result, diverged_result, tmp_path):
    res = bounded_result if which == "bounded" else diverged_result
    with np.load(res.to_npz(tmp_path / "traj.npz")) as z:
        for f in (*FIELDS, "k", "t", "states"):
            assert_close(z[f], getattr(res, f), rtol=0, atol=0, what=f"npz {f}")
        assert bool(z["diverged"]) == res.diverged
        assert int(z["diverged_at"]) == (-1 if res.diverged_at is None else res.diverged_at)
        assert float(z["Ts"]) == res.Ts


@pytest.mark.parametrize("kind", ["outputs", "errors", "sliding", "inputs", "adaptive"])
def test_plot_returns_a_figure_not_registered_with_pyplot(kind, bounded_result):
    import matplotlib.pyplot as plt

    fig = bounded_result.plot(kind=kind)
    assert isinstance(fig, Figure)
    assert len(fig.axes) == bounded_result.m
    assert all(len(ax.lines) >= 1 for ax in fig.axes)
    assert plt.get_fignums() == []             # library code never uses pyplot


def test_plot_draws_onto_given_axes(bounded_result, diverged_result):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    out = bounded_result.plot(ax=ax)
    assert out is fig
    assert len(ax.lines) == 3 * bounded_result.m      # y_i, ybar_i and r_i(k) per subsystem
    assert_close(ax.lines[0].get_ydata(), bounded_result.y[:, 0], rtol=0, atol=0,
                 what="plotted y1")
    _, ax2 = plt.subplots()
    diverged_result.plot(ax=ax2, kind="sliding")
    assert len(ax2.lines) == diverged_result.m + 1       # S_i, and one divergence marker
    assert any(f"diverged at k={diverged_result.diverged_at}" in t.get_text() for t in ax2.texts)
    with pytest.raises(ValueError, match="kind must be one of"):
        bounded_result.plot(kind="phase")


def test_summary(bounded_result, diverged_result):
    s = bounded_result.summary()
    assert s["diverged"] is False and s["diverged_at"] is None and s["reason"] == "completed"
    assert s["steps_requested"] == 60 and s["steps_kept"] == 60
    assert_close(s["final_abs_e"], np.abs(bounded_result.e[-1]), rtol=0, atol=0, what="|e|")
    assert_close(s["max_abs_u"], np.max(np.abs(bounded_result.u), axis=0), rtol=0, atol=0,
                 what="max |u|")
    assert "did not diverge" in bounded_result.summary_text()
    s = diverged_result.summary()
    assert s["diverged"] is True and s["steps_kept"] == s["diverged_at"]
    assert s["steps_requested"] == 50
    assert f"DIVERGED at step {s['diverged_at']}" in diverged_result.summary_text()
    fsmc_sym.base._io.to_json(s)                       # JSON-serializable


def test_save_figures(bounded_result, tmp_path):
    paths = bounded_result.save_figures(tmp_path)
    names = sorted(p.name for p in paths)
    assert names == sorted(f"{k}.{e}" for k in ("outputs", "sliding", "inputs", "adaptive")
                           for e in ("png", "svg"))
    for p in paths:
        data = p.read_bytes()
        if p.suffix == ".png":
            assert data.startswith(b"\x89PNG\r\n\x1a\n"), p
        else:
            assert b"<svg" in data[:3000], p


def test_run_diverged_at_step_zero(small_design, tmp_path):
    # Nothing finite to keep: empty arrays, NaN summary entries, header-only CSV, a figure
    # that says so -- but no exception.
    d = small_design()
    nw, N = 2 * d.n + adaptive_size(d), 5
    R = np.zeros((len(RECORD_FIELDS) * d.m, N))
    R[0, 0] = np.nan
    res = result_from_arrays(d, np.zeros(nw), np.zeros((nw, N)), R)
    assert res.diverged_at == 0 and res.n_steps == 0 and res.states.shape == (1, nw)
    assert res.reason == "non-finite record at step 0"
    s = res.summary()
    assert s["steps_kept"] == 0 and all(np.isnan(s["final_abs_e"]))
    assert "DIVERGED at step 0" in res.summary_text()
    assert res.to_csv(tmp_path / "t.csv").read_text() == CSV_HEADER + "\n"
    fig = res.plot()
    assert any("no finite step" in t.get_text() for t in fig.axes[0].texts)
