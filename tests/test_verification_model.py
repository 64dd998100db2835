"""Tests of the model-side checks: structure (1), Assumptions 1-2, Lemma 1, closed loop.

Known answers:

* equations.md section 9 -- the paper's Sec. 5.1 plant has df_1/du_1 =
  1.1 + 0.3 cos(2 y_{2,k}) (range [0.8, 1.4], bbar_1 = 1.4) and df_2/du_2 = 1.3
  (bbar_2 = 1.6); the two-link arm's f_1 depends on both torques through M^-1
  (at q_2 = 0: df_1/du_2 = -Ts m12 / det M = -0.01 * 0.3 / 0.3024);
* the measured divergence of the faithful paper runs (PREAMBLE: paper_numerical
  at step 6, the arm runs at steps 7-8; asserted as "within 10 steps");
* a linear toy plant y_{k+1} = a_p y_k + b u_k whose closed-loop Jacobian at the
  target is derived by hand below from (2), (15) and (17) (equations.md §2, §6, §7).
"""

from __future__ import annotations

import json
import math

import casadi as ca
import cvxpy as cp
import numpy as np
import pytest
from conftest import assert_close

import fsmc_sym
from fsmc_sym import Plant, design_from_dict
from verification.approximation import check_lemma1, omega_g_samples
from verification.assumptions import check_assumptions, omega_box
from verification.closed_loop import (
    chattering_metrics,
    check_closed_loop,
    check_linearization,
    closed_loop_target,
)
from verification.result import CheckResult, Verdict
from verification.structure import check_structure


def _plain_json(res: CheckResult) -> None:
    """Evidence must be plain Python (no numpy scalars/arrays): json.dumps without default."""
    json.dumps(res.to_dict())


@pytest.fixture(scope="module")
def paper_sims(paper_designs):
    return {name: fsmc_sym.simulate(d) for name, d in paper_designs.items()}


# ---------------------------------------------------------------------------
# toy designs
# ---------------------------------------------------------------------------

def _plant_1d(name: str, f_of) -> Plant:
    x, u = ca.SX.sym("x", 1), ca.SX.sym("u", 1)
    return Plant.from_expressions(name, [1], x, u, f_of(x, u))


A_P, B_P = 0.5, 0.8          # toy plant y_{k+1} = A_P y_k + B_P u_k
LIN_PLANT = _plant_1d("lin", lambda x, u: A_P * x[0] + B_P * u[0])


def _toy(plant: Plant = LIN_PLANT, *, eps_h: float = 0.0, switching: str = "sign",
         bl: float | None = None, steps: int = 300, r: float = 0.25, k1: float = 0.3,
         k2: float = 0.3, verification: dict | None = None, bbar: float = 1.0) -> fsmc_sym.Design:
    sub = {"C": [1.0], "a": [-0.5], "reference": r, "bbar": bbar, "alpha": 0.1, "beta": 0.5,
           "G": 1.0, "eps_h": eps_h, "k1": k1, "k2": k2, "switching": switching}
    if bl is not None:
        sub["boundary_layer"] = bl
    raw = {"name": "toy", "plant": plant, "simulation": {"Ts": 0.1, "steps": steps, "x0": [0.0]},
           "subsystems": [sub]}
    if verification is not None:
        raw["verification"] = verification
    return design_from_dict(raw)


# ---------------------------------------------------------------------------
# structure (1)
# ---------------------------------------------------------------------------

def test_structure_paper_numerical_pass(paper_designs):
    res = check_structure(paper_designs["paper_numerical"].plant)
    assert res.name == "structure" and res.kind == "proof"
    assert res.verdict is Verdict.PASS
    assert res.evidence["dependency_matrix"] == [[True, False], [False, True]]
    assert res.evidence["d_depends_on_u"] is False
    _plain_json(res)


def test_structure_arm_fails_naming_coupling(paper_designs):
    res = check_structure(paper_designs["paper_arm_step"].plant)
    assert res.verdict is Verdict.FAIL
    assert "f_1 depends on u_2" in res.message and "f_2 depends on u_1" in res.message
    c12 = next(c for c in res.evidence["couplings"] if (c["f"], c["u"]) == (1, 2))
    # the probe at the origin (q_2 = 0, cos = 1): -Ts (p2 + p3) / (p1 p2 - p2^2 - p3^2)
    assert c12["witness"] == {"x": [0.0] * 4, "u": [0.0, 0.0]}
    assert_close(c12["value"], -0.01 * 0.30 / (2.91 * 0.12 - 0.12 ** 2 - 0.18 ** 2), rtol=1e-12,
                 what="df_1/du_2 of the arm at the origin")
    _plain_json(res)


def _plant_2(name: str, f_of) -> Plant:
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 2)
    return Plant.from_expressions(name, [1, 1], x, u, ca.vertcat(*f_of(x, u)))


def test_structure_user_plants():
    inside = _plant_2("inside", lambda x, u: (x[1] + ca.exp(x[0]) * u[0], x[0] * x[1] + u[1]))
    assert check_structure(inside).verdict is Verdict.PASS

    outside = _plant_2("outside", lambda x, u: (u[0] + 0.1 * ca.sin(u[1]), u[1]))
    res = check_structure(outside)
    assert res.verdict is Verdict.FAIL
    assert "f_1 depends on u_2" in res.message and "f_2 depends on u_1" not in res.message
    assert res.evidence["dependency_matrix"] == [[True, True], [False, True]]
    c = res.evidence["couplings"][0]
    assert_close(c["value"], 0.1 * math.cos(c["witness"]["u"][1]), rtol=1e-12,
                 what="df_1/du_2 at the witness")

    no_own = _plant_2("no_own", lambda x, u: (u[0], x[0] + x[1]))
    res = check_structure(no_own)
    assert res.verdict is Verdict.FAIL
    assert "f_2 does not depend on u_2" in res.message
    assert res.evidence["own_input_missing"] == [2]


def test_structure_dependency_only_in_the_graph_is_undecided():
    # sin^2 + cos^2 - 1 references u_2 but is identically zero: proved by the exact normal
    # form of the derivative (issue 18), so no coupling
    p = _plant_2("fake", lambda x, u: (u[0] + ca.sin(u[1]) ** 2 + ca.cos(u[1]) ** 2 - 1, u[1]))
    res = check_structure(p)
    assert res.verdict is Verdict.PASS and res.kind == "proof"
    assert res.evidence["dependency_matrix"][0][1] is True
    # fmax(u_2 - 2, 0)^2 depends on u_2 only beyond the probe region [-1, 1]: not decided
    p = _plant_2("fake", lambda x, u: (u[0] + ca.fmax(u[1] - 2, 0) ** 2, u[1]))
    res = check_structure(p)
    assert res.verdict is Verdict.UNDECIDED
    assert res.evidence["structural_only_couplings"][0]["f"] == 1
    assert res.evidence["couplings"] == []


# ---------------------------------------------------------------------------
# Assumptions 1-2
# ---------------------------------------------------------------------------

def test_assumptions_paper_numerical_known_values(paper_designs, paper_sims):
    d, sim = paper_designs["paper_numerical"], paper_sims["paper_numerical"]
    res = check_assumptions(d, sim)
    assert [(c.name, c.subsystem) for c in res] == [
        ("assumption_1", 1), ("assumption_2", 1), ("assumption_1", 2), ("assumption_2", 2)]
    assert all(c.kind == "proof" and "proved" in c.message for c in res)
    assert all("box Omega x U" in c.message for c in res)
    a1, a2, b1, b2 = res
    # df1/du1 = 1.1 + 0.3 cos(2 y_{2,k}); the box contains y_2 = 0 and y_2 = pi/2
    assert a1.evidence["depends_on"] == ["y2_k"]
    for key, expected in (("argmin", 0.8), ("argmax", 1.4)):
        wit = a1.evidence[key]
        assert_close(wit["value"], 1.1 + 0.3 * math.cos(2 * wit["x"][2]), rtol=1e-14,
                     what=f"df1/du1 at the {key} point")
        assert_close(wit["value"], expected, rtol=1e-12, what=f"{key} value")
    assert a1.verdict is Verdict.PASS and a1.margin == 0.8
    # max = 1.4 = bbar_1 exactly (11/10 + 3/10 * 1): the exact enclosure reaches bbar, <= holds
    assert a2.verdict is Verdict.PASS and a2.margin == 0.0
    assert a2.evidence["interval_proof"]["enclosure_exact"] == ["4/5", "7/5"]
    assert "attained" in a2.message
    # the sampled falsifier's view is kept (one rounding unit above 1.4)
    assert abs(a2.evidence["max"] - 1.4) < 1e-15
    # df2/du2 = 1.3 constant
    assert b1.evidence["depends_on"] == [] and b1.evidence["exact"] is True
    assert b1.verdict is Verdict.PASS and b1.margin == 1.3
    assert b2.verdict is Verdict.PASS and abs(b2.margin - 0.3) < 1e-12
    for c in res:
        _plain_json(c)


def test_omega_box_is_the_widened_trajectory_box(paper_designs, paper_sims):
    d, sim = paper_designs["paper_numerical"], paper_sims["paper_numerical"]
    box = omega_box(d, sim)
    X = sim.states[:, :4]
    # rows that are non-finite or beyond the divergence threshold (the exploded state
    # after the last kept step) are not part of the box
    X = X[np.all(np.isfinite(X) & (np.abs(X) <= d.simulation.divergence_threshold), axis=1)]
    assert X.shape[0] < sim.states.shape[0]  # the paper run ends on an exploded state
    lo, hi = X.min(0), X.max(0)
    pad = 0.1 * np.maximum(hi - lo, 1e-3 * np.maximum(1, np.abs(0.5 * (lo + hi))))
    assert box["x_source"] == "trajectory" and box["u_source"] == "trajectory"
    assert_close(box["x_lower"], lo - pad, what="x_lower")
    assert_close(box["x_upper"], hi + pad, what="x_upper")
    ulo, uhi = sim.u.min(0), sim.u.max(0)
    assert_close(box["u_lower"], ulo - 0.1 * (uhi - ulo), what="u_lower")


def _dip_design(samples: int) -> fsmc_sym.Design:
    # df/du = 1 - 1.5 exp(-|x - c|^2 / 0.05^2), c = (0.19, 0.19, 0.19): min -0.5 at c.
    # The 17^3 grid on [-1, 1]^3 (spacing 0.125) has no point closer than 0.06 per axis
    # to c, where df/du > 0.98: only the refinement can find the dip.
    x, u = ca.SX.sym("x", 3), ca.SX.sym("u", 1)
    c = 0.19
    g = 1 - 1.5 * ca.exp(-((x[0] - c) ** 2 + (x[1] - c) ** 2 + (x[2] - c) ** 2) / 0.05 ** 2)
    plant = Plant.from_expressions("dip", [3], x, u, 0.5 * x[2] + g * u[0])
    return design_from_dict({
        "name": "dip", "plant": plant, "simulation": {"Ts": 0.1, "steps": 5, "x0": [0, 0, 0]},
        "subsystems": [{"C": [0.1, 0.5, 1.0], "a": [0, 0, 0], "bbar": 2.0, "alpha": 0.1,
                        "beta": 0.5, "G": 1.0, "eps_h": 0.0, "k1": 0.1, "k2": 1.0}],
        "verification": {"omega_lower": [-1, -1, -1], "omega_upper": [1, 1, 1],
                         "u_lower": [-1], "u_upper": [1], "samples": samples}})


def test_assumption_refinement_finds_a_narrow_dip_between_grid_points():
    a1, a2 = check_assumptions(_dip_design(samples=0))
    assert a1.evidence["random_points"] == 0
    assert a1.evidence["grid"]["grid_points"] == 17 ** 3
    assert a1.evidence["sampled_min"] > 0.9           # the grid alone sees no violation
    assert a1.verdict is Verdict.FAIL and a2.verdict is Verdict.FAIL
    assert_close(a1.margin, -0.5, rtol=1e-6, what="refined minimum")
    assert_close(a1.evidence["witness"]["x"], [0.19] * 3, rtol=0, atol=1e-5, what="witness x")


def test_assumptions_fail_with_witness_where_derivative_is_negative_or_too_big():
    # df/du = x: negative on half of the box [-1, 1]; the minimum -1 is at the corner x = -1
    d = _toy(_plant_1d("signchange", lambda x, u: x[0] * u[0]), verification={
        "omega_lower": [-1.0], "omega_upper": [1.0], "u_lower": [-1.0], "u_upper": [1.0],
        "samples": 10})
    a1, a2 = check_assumptions(d)
    assert a1.verdict is Verdict.FAIL and a2.verdict is Verdict.FAIL
    wit = a1.evidence["witness"]
    assert {k: wit[k] for k in ("x", "u", "value")} == {"x": [-1.0], "u": [0.0], "value": -1.0}
    assert wit["enclosure_exact"] == ["-1", "-1"] and a1.kind == "proof"
    assert a1.margin == -1.0
    # df/du = 2 + u^2 on u in [-1, 2]: positive, max 6 > bbar = 3 at u = 2
    d = _toy(_plant_1d("toobig", lambda x, u: 2 * u[0] + u[0] ** 3 / 3), bbar=3.0,
             verification={"omega_lower": [-1.0], "omega_upper": [1.0],
                           "u_lower": [-1.0], "u_upper": [2.0], "samples": 0})
    a1, a2 = check_assumptions(d)
    assert a1.verdict is Verdict.PASS and a1.margin == 2.0
    assert a2.verdict is Verdict.FAIL
    assert a2.evidence["witness"]["u"] == [2.0] and a2.evidence["witness"]["value"] == 6.0
    assert a2.margin == 3.0 - 6.0


def test_assumptions_undecided_where_derivative_is_not_finite():
    # df/du = 1 + sqrt(x) is NaN for x < 0
    d = _toy(_plant_1d("sqrt", lambda x, u: (1 + ca.sqrt(x[0])) * u[0]), verification={
        "omega_lower": [-1.0], "omega_upper": [1.0], "u_lower": [-1.0], "u_upper": [1.0],
        "samples": 0})
    a1, a2 = check_assumptions(d)
    assert a1.verdict is Verdict.UNDECIDED
    assert a1.evidence["witness"]["x"][0] < 0
    assert "not finite" in a1.message and "not defined" in a1.message
    # 1 + sqrt(x) > bbar = 1 wherever it is defined and x > 0: a proved violation
    assert a2.verdict is Verdict.FAIL and a2.kind == "proof"
    assert a2.evidence["witness"]["x"][0] > 0
    json.loads(fsmc_sym.base._io.to_json(a1.to_dict()))   # NaN witness value stays serializable


# ---------------------------------------------------------------------------
# Lemma 1
# ---------------------------------------------------------------------------

def test_lemma1_paper_run_g_unbounded_on_omega(paper_designs, paper_sims):
    d, sim = paper_designs["paper_numerical"], paper_sims["paper_numerical"]
    res = check_lemma1(d, sim)
    assert len(res) == 2
    for i, c in enumerate(res):
        assert c.name == "lemma1_eps_h" and c.kind == "estimate"
        assert c.verdict is Verdict.FAIL and "unbounded" in c.message
        unb = c.evidence["unbounded"]
        # the witness lies on S_i = 0 (reference 0: S = c_1 y_k + c_2 y_k+1) inside Omega
        x = np.array(unb["x"])
        Ci = d.subsystems[i].C
        o = 2 * i
        assert abs(Ci[0] * x[o] + Ci[1] * x[o + 1]) <= 1e-9 * (1 + np.abs(x[o:o + 2]).max())
        box = c.evidence["omega_box"]
        assert np.all(x >= np.array(box["x_lower"]) - 1e-9) and np.all(
            x <= np.array(box["x_upper"]) + 1e-9)
        assert abs(unb["numerator"]) > 0
        # the trajectory estimate is kept, and is underdetermined (6 samples, 81 rules)
        tr = c.evidence["trajectory"]
        assert tr["samples"] < 81 and "underdetermined" in tr["status"]
        assert tr["fd_consistency"] < 1e-9     # f + d reproduces y_{k+r}
        _plain_json(c)
    assert res[0].evidence["lambda_source"].startswith("fallback")
    lam = [[2.0, 3.0, 4.0], None]
    res = check_lemma1(d, sim, lam=lam)
    assert res[0].evidence["lambda"] == [2.0, 3.0, 4.0]
    assert res[0].evidence["lambda_source"] == "lemma2"
    assert res[1].evidence["lambda_source"].startswith("fallback")
    with pytest.raises(ValueError, match="lam"):
        check_lemma1(d, sim, lam=[[1.0, 2.0], None])


def _g_by_hand(sim, lam, bbar: float) -> tuple[list[int], list[float]]:
    """g_k of (11) for r = 1 from the record arrays (an independent reading of (11)).

    S_a(k) = 0.5 l0 (e_k^2 - e_{k-1}^2) - 0.5 l1 e_k^2 - S_{k-1} e_k,
    g_k = (S_a + 0.5 l1 e_{k+1}^2) / (S_k bbar) + y_{k+1} / bbar - u_k.
    """
    e, S, y, u = sim.e[:, 0], sim.S[:, 0], sim.y[:, 0], sim.u[:, 0]
    ks, gs = [], []
    for k in range(1, len(e) - 1):
        if abs(S[k]) <= 1e-12:
            continue
        Sa = 0.5 * lam[0] * (e[k] ** 2 - e[k - 1] ** 2) - 0.5 * lam[1] * e[k] ** 2 - S[k - 1] * e[k]
        ks.append(k)
        gs.append((Sa + 0.5 * lam[1] * e[k + 1] ** 2) / (S[k] * bbar) + y[k + 1] / bbar - u[k])
    return ks, gs


def _basis_1d(xs):
    mu = np.exp(-0.5 * ((np.asarray(xs)[:, None] - np.array([-1.0, 0.0, 1.0])) / 0.5) ** 2)
    return mu / mu.sum(1, keepdims=True)


def _minimax_by_hand(P, g) -> float:
    th = cp.Variable(P.shape[1])
    prob = cp.Problem(cp.Minimize(cp.norm_inf(P @ th - g)))
    prob.solve(solver=cp.CLARABEL)
    return float(prob.value)


def test_lemma1_trajectory_estimate_kept_and_unbounded_on_omega():
    d = _toy(eps_h=1.0, switching="sat", bl=10.0, steps=300)
    sim = fsmc_sym.simulate(d)
    lam = [0.7, 1.3]
    (res,) = check_lemma1(d, sim, lam=[lam])
    # Omega (the widened trajectory box) contains the surface S = 0: g is unbounded, FAIL
    assert res.verdict is Verdict.FAIL and res.evidence["unbounded"] is not None
    tr = res.evidence["trajectory"]
    ks, gs = _g_by_hand(sim, lam, 1.0)
    assert tr["steps_used"][:len(ks)] == ks
    assert_close(tr["g_samples"][:len(gs)], gs, rtol=1e-9, atol=1e-12, what="g samples")
    P = _basis_1d(sim.states[tr["steps_used"], 0])
    assert_close(tr["estimate"], _minimax_by_hand(P, np.array(tr["g_samples"])), rtol=1e-5,
                 atol=1e-8, what="trajectory minimax error")


@pytest.mark.parametrize("eps_h, verdict", [(0.0, Verdict.FAIL), (1e3, Verdict.PASS)])
def test_lemma1_estimate_on_omega_away_from_the_surface(eps_h, verdict):
    # Omega = [2, 3] while the reference stays in [0, 0.5]: S = y - ybar >= 1.5, g is bounded
    d = _toy(eps_h=eps_h, steps=60, verification={
        "omega_lower": [2.0], "omega_upper": [3.0], "u_lower": [-1.0], "u_upper": [1.0],
        "samples": 200})
    sim = fsmc_sym.simulate(d)
    lam = np.array([0.7, 1.3])
    (res,) = check_lemma1(d, sim, lam=[lam])
    ev = res.evidence
    assert ev["unbounded"] is None and ev["samples"] > 3 * ev["n_rules"]
    smp = omega_g_samples(d, sim, 0)
    # (11) by hand for r = 1 at the drawn points: e_k = x - ybar_k, e_{k-1} = y_prev - ybar_{k-1},
    # e_{k+1} = f(x, u) - ybar_{k+1}
    x, u, yp, R = smp["x"][:, 0], smp["u"][:, 0], smp["y_prev"], smp["ref"]
    ek, ekm1 = x - R[:, 1], yp - R[:, 0]
    ekp1 = A_P * x + B_P * u - R[:, 2]
    Sa = 0.5 * lam[0] * (ek ** 2 - ekm1 ** 2) - 0.5 * lam[1] * ek ** 2 - ekm1 * ek
    g = (Sa + 0.5 * lam[1] * ekp1 ** 2) / ek + (A_P * x + B_P * u) - u
    assert_close(smp["A"] @ lam + smp["b"], g, rtol=1e-10, atol=1e-12, what="g on Omega")
    est = _minimax_by_hand(_basis_1d(x), g)
    assert_close(ev["estimate"], est, rtol=1e-5, atol=1e-8, what="Omega minimax error")
    assert res.verdict is verdict
    assert_close(res.margin, eps_h - ev["estimate"], what="margin")
    _plain_json(res)


# ---------------------------------------------------------------------------
# closed loop: simulation, chattering
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["paper_numerical", "paper_arm_step", "paper_arm_sine"])
def test_closed_loop_paper_runs_fail_with_divergence_step(name, paper_designs, paper_sims):
    d, sim = paper_designs[name], paper_sims[name]
    res = check_closed_loop(d, sim)
    assert [c.name for c in res] == ["closed_loop_simulation", "chattering", "chattering",
                                     "closed_loop_linearization"]
    sim_chk = res[0]
    assert sim_chk.verdict is Verdict.FAIL and sim_chk.kind == "simulation"
    # measured (PREAMBLE): the faithful runs diverge within the first 10 steps (6, 8, 7)
    assert sim.diverged and sim_chk.evidence["diverged_at"] == sim.diverged_at <= 10
    assert f"diverged at step {sim.diverged_at}" in sim_chk.message
    for c in res[1:3]:
        assert c.verdict is Verdict.UNDECIDED and "not enough finite steps" in c.message
    for c in res:
        _plain_json(c)


def test_closed_loop_stable_toy_passes():
    d = _toy(eps_h=1.0, switching="sat", bl=10.0)
    sim, chat, lin = check_closed_loop(d, fsmc_sym.simulate(d))
    assert sim.verdict is Verdict.PASS and sim.margin > 0
    assert max(sim.evidence["tail_max_abs_e"] + sim.evidence["tail_max_abs_S"]) < 0.01
    assert chat.verdict is Verdict.PASS
    assert lin.verdict is Verdict.PASS


def test_chattering_detected_for_a_sign_law_with_a_large_switching_gain():
    d = _toy(eps_h=0.05, switching="sign")
    sim, chat, _ = check_closed_loop(d, fsmc_sym.simulate(d))
    assert sim.verdict is Verdict.FAIL and "not converged" in sim.message
    assert chat.verdict is Verdict.FAIL and chat.margin < 0
    assert chat.evidence["sign_change_rate"] > 0.5
    assert chat.evidence["mean_abs_increment"] > 0.01


def test_chattering_metrics_known_answers():
    alt = chattering_metrics(np.array([0.0, 1.0] * 10))       # du = +1, -1, ...: 18 changes
    assert alt["sign_changes"] == 18 and alt["sign_change_rate"] == 1.0
    assert alt["total_variation"] == 19.0 and alt["mean_abs_increment"] == 1.0
    ramp = chattering_metrics(np.arange(10.0))
    assert ramp["sign_changes"] == 0 and ramp["total_variation"] == 9.0


# ---------------------------------------------------------------------------
# closed loop: linearization
# ---------------------------------------------------------------------------

def test_linearization_undecided_for_the_paper_examples(paper_designs, paper_sims):
    res = check_linearization(paper_designs["paper_numerical"], paper_sims["paper_numerical"])
    # target y = 0: the cube root of y_{2,k+1} has no derivative there
    assert res.verdict is Verdict.UNDECIDED
    assert "not differentiable" in res.message and "y2_k+1" in res.message
    assert res.evidence["fixed_point_residual"] < 1e-12
    # the holding input solves 1.3 u_2 + 0.3 cos(0) = 0 (f_2 + d_2 at y = 0)
    assert_close(res.evidence["target"]["u"], [0.0, -0.3 / 1.3], atol=1e-15, what="u*")
    # the naive target (ghat = Theta(0)'p = 0) is not an equilibrium: y_2 moves by 0.3
    assert_close(res.evidence["naive_target_residual"], 0.3, rtol=1e-12, what="naive residual")
    res = check_linearization(paper_designs["paper_arm_sine"], paper_sims["paper_arm_sine"])
    assert res.verdict is Verdict.UNDECIDED and "time-varying" in res.message


def _p_and_dp(x: float, phi: float = 1.0, sigma: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Normalized Gaussian memberships (10) of one input and their x-derivative."""
    c = np.array([-phi, 0.0, phi])
    mu = np.exp(-0.5 * ((x - c) / sigma) ** 2)
    dmu = -(x - c) / sigma ** 2 * mu
    s, ds = mu.sum(), dmu.sum()
    return mu / s, (dmu * s - mu * ds) / s ** 2


def _hand_quotient_jacobian(K: float, alpha=0.1, beta=0.5, bbar=1.0, a0=-0.5, c1=1.0,
                            r=0.25) -> np.ndarray:
    """Closed-loop Jacobian of the toy at the target, by hand, in (x, xr, ghat, s).

    Target: ybar* = r / (1 + a0); u* = (1 - A_P) ybar* / B_P; ghat* = ybar*/bbar - u*;
    Theta* = ghat* p / |p|^2 (from Theta(0) = 0); s = p'Theta / |p|.
    u = (-a0 xr + r)/bbar - ghat - K c1 (x - xr)                       (15), eps_h dropped
    ghat' = beta ghat + (1 - beta) Theta'p(x) + (alpha + beta |p|^2) c1 (x - xr) bbar  (17)
    Theta' = Theta + beta p c1 (x - xr) bbar                           (17), G = 1
    """
    yb = r / (1 + a0)
    u_star = (1 - A_P) * yb / B_P
    g_star = yb / bbar - u_star
    p, dp = _p_and_dp(yb)
    theta = g_star * p / (p @ p)
    w = p @ p
    npn = np.linalg.norm(p)
    return np.array([
        [A_P - B_P * K * c1, B_P * (-a0 / bbar + K * c1), -B_P, 0.0],
        [0.0, -a0, 0.0, 0.0],
        [(1 - beta) * theta @ dp + (alpha + beta * w) * c1 * bbar,
         -(alpha + beta * w) * c1 * bbar, beta, (1 - beta) * npn],
        [beta * npn * c1 * bbar, -beta * npn * c1 * bbar, 0.0, 1.0],
    ])


@pytest.mark.parametrize("switching, k1, k2, verdict", [
    ("sign", 0.3, 0.3, Verdict.PASS),
    ("sign", 1.5, 1.5, Verdict.FAIL),
    ("sat", 0.3, 0.3, Verdict.PASS),
])
def test_linearization_known_answer_linear_toy(switching, k1, k2, verdict):
    if switching == "sign":
        # eps_h sgn(S) is left out; (k1 + k2 bbar)|S| sgn(S) = (k1 + k2 bbar) S
        d = _toy(eps_h=0.01, switching="sign", k1=k1, k2=k2)
        K = k1 + k2 * 1.0
    else:
        # (eps_h + K|S|) sat(S / phi_b) has derivative eps_h / phi_b at S = 0
        d = _toy(eps_h=1.0, switching="sat", bl=10.0, k1=k1, k2=k2)
        K = 1.0 / 10.0
    res = check_linearization(d, None, theta="initial")
    Jh = _hand_quotient_jacobian(K=K)
    eig_h = np.linalg.eigvals(Jh)
    rho_h = float(np.max(np.abs(eig_h)))
    assert res.verdict is verdict
    assert_close(res.evidence["spectral_radius"], rho_h, rtol=1e-10, what="spectral radius")
    assert_close(res.margin, 1 - rho_h, rtol=1e-9, atol=1e-12, what="margin")
    got = np.array(sorted((round(a, 8), round(b, 8))
                          for a, b in res.evidence["quotient_eigenvalues"]))
    want = np.array(sorted((round(z.real, 8), round(z.imag, 8)) for z in eig_h))
    assert_close(got, want, atol=2e-8, what="eigenvalues (re, im) of the quotient Jacobian")
    # the continuum of equilibria: M - 1 = 2 Theta directions with eigenvalue 1
    assert res.evidence["continuum_dimension"] == 2
    assert res.evidence["invariance_residual"] < 1e-12
    assert res.evidence["quotient_consistency"] < 1e-12
    assert res.evidence["fixed_point_residual"] < 1e-12
    if verdict is Verdict.PASS:
        assert_close(res.evidence["spectral_radius_full"], 1.0, rtol=1e-9, what="full radius")
    _plain_json(res)


def test_target_equilibrium_construction():
    d = _toy(r=0.25)
    tgt = closed_loop_target(d, None, theta="initial")
    yb = 0.25 / 0.5
    assert tgt["ok"] and tgt["ybar"] == [yb]
    assert_close(tgt["u"], [(1 - A_P) * yb / B_P], what="holding input")
    p, _ = _p_and_dp(yb)
    w = tgt["w"]                                     # [x, xr, ghat, Theta_1..3]
    assert_close(w[:2], [yb, yb], what="x*, xr*")
    assert_close(w[3:] @ p, w[2], what="Theta*'p = ghat*")


def test_linearization_without_the_full_jacobian(monkeypatch, paper_designs):
    """Large designs skip the full Jacobian: the quotient path alone gives the same answer."""
    from verification import closed_loop

    d = _toy(eps_h=0.01, switching="sign", k1=0.3, k2=0.3)
    full = check_linearization(d, None, theta="initial")
    monkeypatch.setattr(closed_loop, "FULL_JACOBIAN_LIMIT", 0)
    red = check_linearization(d, None, theta="initial")
    assert "not formed" in red.evidence["full_jacobian"]
    assert "spectral_radius_full" not in red.evidence
    assert_close(red.evidence["spectral_radius"], full.evidence["spectral_radius"], rtol=1e-12,
                 what="quotient spectral radius")
    res = check_linearization(paper_designs["paper_numerical"], None)
    assert res.verdict is Verdict.UNDECIDED and "y2_k+1" in res.message
