"""The closed-loop certificate (issue 16): soundness, refusals, budgets, the [certificate] table."""

from __future__ import annotations

import copy
import tomllib
from dataclasses import replace
from fractions import Fraction
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from fsmc_sym import DesignError, design_from_dict, load_design, simulate
from verification._cert_arb import ArbProgram, NonSmoothError, const_ball, flint_module
from verification.certificate import (
    NOT_COVERED,
    certify_hints,
    check_closed_loop_certificate,
    point_certificate,
)
from verification.result import Verdict

ROOT = Path(__file__).resolve().parents[1]
CERTIFIED = ROOT / "examples" / "certified_paper_numerical_cube.toml"


def _raw(path: Path) -> dict:
    return tomllib.loads(path.read_text())


def _second_design():
    """Another converging cube/sat design (drawn by bench/bench_certificate.py, rounded)."""
    raw = _raw(CERTIFIED)
    raw["name"] = "random_cube_sat"
    for s, (k1, k2, a, b, g) in zip(raw["subsystems"], [(0.5785, 0.1943, 0.04345, 0.3166, 9.374),
                                                        (0.5507, 0.5258, 0.02412, 0.8527, 6.417)],
                                    strict=True):
        s.update(k1=k1, k2=k2, alpha=a, beta=b, G=g)
    return design_from_dict(raw)


@pytest.fixture(scope="module", params=["certified_example", "second"])
def certified(request):
    design = load_design(CERTIFIED) if request.param == "certified_example" else _second_design()
    return design, check_closed_loop_certificate(design)


def test_certified_design_passes_with_the_evidence(certified):
    _, c = certified
    assert c.verdict is Verdict.PASS and c.kind == "proof"
    ev = c.evidence
    assert 0 < ev["q_prime"] < 1 and c.margin == pytest.approx(1 - ev["q_prime"])
    assert ev["N_star"] >= 1 and ev["X0"]["kind"] == "point"
    assert all(np.isfinite(ev[k]).all() for k in ("bound_abs_u", "bound_theta_norm",
                                                   "bound_abs_ghat"))
    assert ev["c_build"] == NOT_COVERED


def test_certified_runs_converge_within_the_proven_rate(certified):
    """Soundness: the run from X0 (a point: every sample is x0) converges after N*, inside
    the proven bounds |S_k| <= c q'^(k - N*) (with a float slack) and |u| <= the bound."""
    design, c = certified
    ev = c.evidence
    N, qp = ev["N_star"], ev["q_prime"]
    sim = simulate(design, N + 100)
    assert not sim.diverged
    for i, rate in enumerate(ev["S_rate"]):
        coef = float(rate.split("<=")[1].split("*")[0])
        k = np.arange(N, N + 100)
        assert np.all(np.abs(sim.S[N:, i]) <= coef * qp ** (k - N) + 1e-12)
    assert np.all(np.max(np.abs(sim.u), axis=0) <= np.asarray(ev["bound_abs_u"]) + 1e-9)
    assert np.all(np.max(np.abs(sim.ghat), axis=0) <= np.asarray(ev["bound_abs_ghat"]) + 1e-9)


@pytest.mark.parametrize("name", ["counterexample_theorem1_paper_numerical.toml",
                                  "counterexample_theorem1_paper_numerical_cube.toml"])
def test_counterexamples_do_not_pass(name):
    c = check_closed_loop_certificate(load_design(ROOT / "examples" / name))
    assert c.verdict is not Verdict.PASS
    if c.verdict is Verdict.FAIL:
        assert "divergence_threshold" in c.message and "witness_step" in c.evidence


def test_sign_switching_is_undecided_with_its_reason():
    raw = _raw(CERTIFIED)
    for s in raw["subsystems"]:
        s["switching"] = "sign"
    raw["certificate"] = {"steps": 60}   # (it diverges at step ~380: a FAIL with a witness)
    c = check_closed_loop_certificate(design_from_dict(raw))
    assert c.verdict is Verdict.UNDECIDED
    assert "sign switching" in c.message


def test_time_varying_reference_is_undecided():
    c = check_closed_loop_certificate(load_design(ROOT / "examples" / "paper_arm_sine.toml"))
    assert c.verdict is Verdict.UNDECIDED and "time-varying reference" in c.message


def test_budget_exhaustion_is_undecided():
    design = load_design(CERTIFIED)
    short = point_certificate(design, steps=20)
    assert short.status == "undecided" and "steps" in short.hint
    quick = point_certificate(design, seconds=1e-3)
    assert quick.status == "undecided" and "time budget" in quick.reason


def test_certificate_table_budgets_reach_the_check():
    raw = _raw(CERTIFIED)
    raw["certificate"] = {"steps": 20}
    c = check_closed_loop_certificate(design_from_dict(raw))
    assert c.verdict is Verdict.UNDECIDED and c.evidence["budgets"]["steps"] == 20


@pytest.mark.parametrize("table, field", [
    ({"x0_lower": [0.0, 0.0, 0.0]}, "certificate.x0_lower"),
    ({"x0_lower": [0.0] * 4}, "certificate.x0_upper"),
    ({"x0_lower": [1.0] * 4, "x0_upper": [0.0] * 4}, "certificate.x0_lower[0]"),
    ({"steps": 0}, "certificate.steps"),
    ({"seconds": -1.0}, "certificate.seconds"),
    ({"max_boxes": "many"}, "certificate.max_boxes"),
    ({"boxes": 3}, "boxes"),
])
def test_certificate_table_is_validated(table, field):
    raw = _raw(CERTIFIED)
    raw["certificate"] = table
    with pytest.raises(DesignError, match=field.replace("[", r"\[").replace("]", r"\]")):
        design_from_dict(raw)


def test_certificate_table_enters_the_hash_only_when_present():
    raw = _raw(CERTIFIED)
    base = design_from_dict(copy.deepcopy(raw))
    assert base.certificate is None and "certificate" not in base.to_dict()
    raw["certificate"] = {"steps": 300}
    with_table = design_from_dict(raw)
    assert with_table.certificate.steps == 300
    assert with_table.hash() != base.hash()
    assert replace(with_table, certificate=None).hash() == base.hash()


def test_const_ball_covers_both_readings():
    fl = flint_module()
    for c in (0.1, 1.1, 4 * np.pi, 1 / 3):
        b = const_ball(c)
        q = Fraction(repr(c))
        assert b.contains(fl.arb(c)) and b.contains(fl.arb(fl.fmpq(q.numerator, q.denominator)))


def test_tangents_follow_clarke_and_refuse_non_lipschitz():
    fl = flint_module()
    x = ca.SX.sym("x")
    prog = ArbProgram(ca.Function("f", [x], [ca.fabs(x) * x]))
    # |x| x is C^1 with derivative 2|x|: the Clarke enclosure over [-1, 1] must contain [0, 2]
    _, t = prog.run([fl.arb(0, 1)], [[fl.arb(1)]])
    assert t[0][0].contains(fl.arb(0)) and t[0][0].contains(fl.arb(2))
    with pytest.raises(NonSmoothError, match="sign"):
        ArbProgram(ca.Function("g", [x], [ca.sign(x) * x])).run([fl.arb(0, 1)], [[fl.arb(1)]])
    sat = ca.if_else(x > 1, 1, x)
    with pytest.raises(NonSmoothError, match="undecided"):
        ArbProgram(ca.Function("h", [x], [sat])).run([fl.arb(1, 0.5)], [[fl.arb(1)]])
    step = ca.if_else(x > 1, 1, 0)    # a jump with constant branches: no zero derivative
    with pytest.raises(NonSmoothError, match="undecided"):
        ArbProgram(ca.Function("s", [x], [step])).run([fl.arb(1, 0.5)], [[fl.arb(1)]])
    _, t = ArbProgram(ca.Function("h", [x], [sat])).run([fl.arb(0, 0.5)], [[fl.arb(1)]])
    assert t[0][0].contains(fl.arb(1)) and t[0][0].rad() < 1e-10   # decided: sat is x
    vals, _ = ArbProgram(ca.Function("h", [x], [sat])).run([fl.arb(1, 0.5)])
    assert vals[0].contains(fl.arb(0.5)) and vals[0].contains(fl.arb(1))


def test_hints_of_the_paper_example_are_not_kept_uncertified():
    from verification.gains import synthesize_gains

    design = load_design(ROOT / "examples" / "paper_numerical.toml")
    sugg = {}
    for i, s in enumerate(design.subsystems, start=1):
        sugg[f"subsystem_{i}"] = synthesize_gains(
            s.alpha, s.beta, s.fuzzy.n_rules, G=s.G, k1=s.k1, bbar=s.bbar, c_r=s.C[-1],
            eps_h=s.eps_h, switching=s.switching,
            boundary_layer=s.boundary_layer if s.switching == "sat" else None)
    out = certify_hints(design, sugg)
    assert all("certificate" in h for h in out.values())   # the hints diverge (issue 16)
    for h in out.values():
        if "certificate" in h:
            assert h["certificate"]["status"] != "proved"
            assert h["available"] is False and "no certified hint" in h["reason"]


def test_box_budget_exhaustion_is_undecided():
    raw = _raw(CERTIFIED)
    raw["certificate"] = {"x0_lower": [0.1999, 0.0, 0.4999, 0.0],
                          "x0_upper": [0.2001, 0.0, 0.5001, 0.0], "max_boxes": 1, "seconds": 5}
    c = check_closed_loop_certificate(design_from_dict(raw))
    assert c.verdict is Verdict.UNDECIDED and c.evidence["X0"]["kind"] == "box"
    assert "budget exhausted" in c.message
    assert "max_boxes" in c.message or "seconds budget" in c.message


# ---------------------------------------------------------------------------
# box X0 (issue 16, items 1 and 6): zonotope deviation enclosure + local theorem
# ---------------------------------------------------------------------------

BOX = ROOT / "examples" / "certified_box_paper_numerical_cube.toml"


@pytest.fixture(scope="module")
def certified_box():
    design = load_design(BOX)
    return design, check_closed_loop_certificate(design)


def _box_samples(design, n_samples: int, seed: int = 0) -> np.ndarray:
    """x0 samples in the [certificate] box: its 2^n corners, then uniform draws."""
    lo = np.asarray(design.certificate.x0_lower)
    hi = np.asarray(design.certificate.x0_upper)
    n = len(lo)
    corners = np.array([[hi[j] if (c >> j) & 1 else lo[j] for j in range(n)]
                        for c in range(2 ** n)])
    rng = np.random.default_rng(seed)
    draws = lo + (hi - lo) * rng.random((n_samples - len(corners), n))
    return np.vstack([corners, draws])


def _campaign(design, x0s: np.ndarray, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Float runs of the closed-loop step (CasADi VM, mapped): S (K, steps, m), |u| max."""
    from fsmc_sym.model.loop import closed_loop_step, initial_state

    K = len(x0s)
    fm = closed_loop_step(design, ca.SX).map(K)
    w = np.tile(initial_state(design)[:, None], (1, K))
    w[:design.n] = x0s.T
    m = design.m
    S = np.zeros((K, steps, m))
    umax = np.zeros(m)
    for k in range(steps):
        w_next, rec = fm(w, np.full((1, K), float(k)))
        rec = np.asarray(rec)
        S[:, k] = rec[3 * m:4 * m].T
        umax = np.maximum(umax, np.max(np.abs(rec[4 * m:5 * m]), axis=1))
        w = np.asarray(w_next)
    return S, umax


@pytest.mark.slow   # the box certificate takes about 25 s on a quiet 2-core machine
def test_box_certificate_passes(certified_box):
    design, c = certified_box
    assert c.verdict is Verdict.PASS and c.kind == "proof", c.message
    ev = c.evidence
    assert ev["X0"]["kind"] == "box" and ev["proved_boxes"] >= 1
    assert 0 < ev["q_prime"] < 1 and ev["N_star"] >= 1
    # the zonotope encloses the box: its bound at N* is at least the box half-width
    half = 0.5 * (np.asarray(design.certificate.x0_upper) - np.asarray(design.certificate.x0_lower))
    assert ev["deviation_bound_N"] > 0 and ev["deviation_bound_N"] < 1e3 * max(half)


@pytest.mark.slow   # the box certificate takes about 25 s on a quiet 2-core machine
def test_box_certificate_is_sound_on_500_samples(certified_box):
    """Issue 16 item 6: every sample of the certified box converges within N* and obeys
    the proven |S| rate after N* (and the proven bound on |u| over the whole run)."""
    design, c = certified_box
    assert c.verdict is Verdict.PASS
    ev = c.evidence
    N, qp = ev["N_star"], ev["q_prime"]
    x0s = _box_samples(design, 500)
    S, umax = _campaign(design, x0s, N + 100)
    assert np.isfinite(S).all()
    k = np.arange(N, N + 100)
    for i, rate in enumerate(ev["S_rate"]):
        coef = float(rate.split("<=")[1].split("*")[0])
        bound = coef * qp ** (k - N) + 1e-12          # float runs: rounding allowance
        assert np.all(np.abs(S[:, N:, i]) <= bound[None, :]), f"subsystem {i + 1}"
    assert np.all(umax <= np.asarray(ev["bound_abs_u"]) * (1 + 1e-9))


def test_zonotope_step_encloses_the_image():
    """The deviation step keeps every image M e of the set for M in [Jm +- Jr] (random)."""
    from verification._cert_zono import deviation_init, deviation_step

    rng = np.random.default_rng(1)
    nw, n = 12, 3
    dev = deviation_init(nw, np.array([1e-3, 2e-3, 0.0]))
    pts = [np.concatenate([rng.uniform(-1, 1, n) * [1e-3, 2e-3, 0.0], np.zeros(nw - n)])
           for _ in range(200)]
    for _ in range(30):
        Jm = rng.normal(size=(nw, nw)) / np.sqrt(nw)
        Jr = np.abs(rng.normal(size=(nw, nw))) * 1e-4
        dev = deviation_step(dev, Jm, Jr, max_gen=2 * nw)
        pts = [(Jm + Jr * rng.uniform(-1, 1, (nw, nw))) @ p for p in pts]
    bound = dev.bound()
    assert dev.G.shape[1] <= 2 * nw
    assert all(np.all(np.abs(p) <= bound) for p in pts)
    assert np.max(bound) < 1e6 * max(np.max(np.abs(p)) for p in pts)
