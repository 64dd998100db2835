"""Verdicts at the boundary (issue 9): exact decimals, interval proofs, reaching condition.

Every expected verdict is computed here independently in exact rational arithmetic
(Jury's criterion for quadratics, the closed-form bound of (16), the one-step reaching
factor), or from a closed form of the plant's derivative.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import tomllib
from decimal import Decimal
from fractions import Fraction
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import fsmc_sym
from fsmc_sym.base.exact import exact_numbers, exact_of_double, to_exact
from verification import check_reaching_condition, reaching_bound
from verification.assumptions import check_assumptions
from verification.gains import check_gains, synthesize_gains
from verification.intervals import EnclosureError, Interval, enclose, prove_bounds
from verification.polynomials import check_reference_polynomial, check_sliding_polynomial
from verification.result import CheckResult, Verdict, VerificationResult

ROOT = Path(__file__).resolve().parents[1]
PAPER = (ROOT / "examples" / "paper_numerical.toml").read_text()
HYP = settings(max_examples=60, deadline=None)


def _design_text(tmp_path: Path, text: str, name: str = "d") -> fsmc_sym.Design:
    p = tmp_path / f"{name}.toml"
    p.write_text(text)
    return fsmc_sym.load_design(p)


def _with(text: str, old: str, new: str) -> str:
    assert old in text
    return text.replace(old, new, 1)


# ---------------------------------------------------------------------------
# exact numbers
# ---------------------------------------------------------------------------

def test_exact_numbers_read_the_decimals_written():
    ex = exact_numbers("a = 1.55\nb = [0.1, 2]\n[[subsystems]]\nk2 = 1.5500000000000000000001\n")
    assert ex["a"] == Fraction(155, 100) and ex["b[0]"] == Fraction(1, 10) and ex["b[1]"] == 2
    assert ex["subsystems[1].k2"] == Fraction("1.5500000000000000000001")
    # graph constants one by one: 1.1 + 0.3 = 1.4 exactly (the double sum is not)
    assert exact_of_double(1.1) + exact_of_double(0.3) == Fraction(14, 10)
    assert exact_of_double(1.1 + 0.3) != Fraction(14, 10)
    assert to_exact(0.1) == Fraction(1, 10) and to_exact(Fraction(1, 3)) == Fraction(1, 3)
    with pytest.raises(ValueError):
        to_exact(float("nan"))


def test_design_exact_values_do_not_change_the_hash_and_fall_back(tmp_path):
    d = _design_text(tmp_path, PAPER)
    assert d.exact_value("subsystems[1].k2") == Fraction(8, 5)
    assert d.exact_value("subsystems[2].C[0]") == Fraction(1, 20)
    assert d.hash() == fsmc_sym.load_design(ROOT / "examples" / "paper_numerical.toml").hash()
    # a design changed after loading never uses the stale decimal
    from dataclasses import replace
    s1 = replace(d.subsystems[0], k2=2.5)
    d2 = replace(d, subsystems=(s1, d.subsystems[1]))
    assert d2.exact_value("subsystems[1].k2") == Fraction(5, 2)


# ---------------------------------------------------------------------------
# (16) is strict, on the decimals
# ---------------------------------------------------------------------------

def test_k2_exactly_at_the_bound_fails_in_a_design(tmp_path):
    from verification import verify

    d = _design_text(tmp_path, _with(PAPER, "k2 = 1.6", "k2 = 1.55"))
    res = verify(d)
    g1 = next(c for c in res.by_name("gain_16") if c.subsystem == 1)
    assert g1.verdict is Verdict.FAIL and g1.kind == "proof"
    assert res.exit_code == 1
    # 22 significant digits: the double is 1.55, the decimal is above the bound
    d = _design_text(tmp_path, _with(PAPER, "k2 = 1.6", "k2 = 1.5500000000000000000001"), "e")
    assert d.subsystems[0].k2 == 1.55
    from verification._exact import subsystem_exact
    q = subsystem_exact(d, 1)
    assert check_gains(q["alpha"], q["beta"], q["G"], q["k1"], q["k2"]).verdict is Verdict.PASS
    assert check_gains(0.3, 0.1, 1.0, 0.8, 1.55).verdict is Verdict.FAIL


@HYP
@given(alpha=st.integers(1, 10**6), beta=st.integers(1, 999), g=st.integers(1, 10**4),
       delta=st.sampled_from([-1, 0, 1]))
def test_gains_at_and_next_to_the_bound(alpha, beta, g, delta):
    a, b, gg = Fraction(alpha, 1000), Fraction(beta, 1000), Fraction(g, 100)
    bound = a / (2 * b) + b / (2 * gg)                     # independent exact bound
    k2 = bound + Fraction(delta, 10**40)
    res = check_gains(a, b, gg, Fraction(1), k2)
    assert res.kind == "proof"
    assert res.verdict is (Verdict.PASS if delta > 0 else Verdict.FAIL)
    # the same decimals as floats (at most 7 significant digits: repr gives them back)
    resf = check_gains(float(a), float(b), float(gg), 1.0, float(bound) if delta == 0 else 1e9)
    if delta == 0 and Fraction(repr(float(bound))) == bound:
        assert resf.verdict is Verdict.FAIL


def test_full_G_at_the_boundary_is_exact():
    # G = [[2, 1], [1, 2]] (eigenvalues 1, 3) padded to 81 x 81 with 3 I: bound 1/4 + 1/4
    G = 3.0 * np.eye(81)
    G[:2, :2] = [[2.0, 1.0], [1.0, 2.0]]
    at = check_gains(0.25, 0.5, G, 1.0, 0.5)
    assert at.verdict is Verdict.FAIL and at.kind == "proof"
    assert check_gains(0.25, 0.5, G, 1.0, Fraction(1, 2) + Fraction(1, 10**30)).passed


# ---------------------------------------------------------------------------
# Schur polynomials with roots on the unit circle
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("a", [[-0.7, -0.3], [0.2, 1.2]])
def test_reference_roots_on_the_circle_fail(a):
    res = check_reference_polynomial(a)
    assert res.verdict is Verdict.FAIL and res.kind == "proof"


def test_sliding_root_minus_one_fails():
    assert check_sliding_polynomial([0.2, 1.2, 1.0]).verdict is Verdict.FAIL


def _jury_quadratic(a0: Fraction, a1: Fraction) -> bool:
    """z^2 + a1 z + a0 Schur stable (Jury: |a0| < 1 and |a1| < 1 + a0), exactly."""
    return abs(a0) < 1 and abs(a1) < 1 + a0


def test_the_z_plus_minus_one_family_all_fail():
    wrong = []
    for qi in range(1, 100):
        q = Decimal(qi) / 100
        for s1 in (1, -1):
            for s2 in (1, -1):
                # (z - s1)(z - s2 q) = z^2 - (s1 + s2 q) z + s1 s2 q
                a0, a1 = s1 * s2 * q, -(s1 + s2 * q)
                assert not _jury_quadratic(Fraction(a0), Fraction(a1))
                if check_reference_polynomial([float(a0), float(a1)]).verdict is not \
                        Verdict.FAIL:
                    wrong.append((s1, s2, str(q)))
                if s1 == s2 == -1:   # all coefficients positive: the sliding check too
                    c = check_sliding_polynomial([float(a0), float(a1), 1.0])
                    if c.verdict is not Verdict.FAIL:
                        wrong.append(("C", str(q)))
    assert wrong == []


@HYP
@given(n0=st.integers(-10**6, 10**6), sign=st.sampled_from([1, -1]),
       d=st.integers(-3, 3), exact_input=st.booleans())
def test_quadratics_at_and_next_to_the_boundary(n0, sign, d, exact_input):
    a0 = Fraction(n0, 10**6)
    a1 = sign * (1 + a0) + Fraction(d, 10**6)             # |a1| = 1 + a0 is the boundary
    args = [a0, a1] if exact_input else [float(a0), float(a1)]
    res = check_reference_polynomial(args)
    assert res.verdict is (Verdict.PASS if _jury_quadratic(a0, a1) else Verdict.FAIL)


@HYP
@given(q=st.integers(1, 10**6), d=st.integers(-2, 2))
def test_quadratics_with_a0_at_one(q, d):
    a0 = 1 + Fraction(d, 10**12)
    a1 = Fraction(q, 10**6) - 1
    res = check_reference_polynomial([float(a0), float(a1)])
    assert res.verdict is (Verdict.PASS if _jury_quadratic(a0, a1) else Verdict.FAIL)


# ---------------------------------------------------------------------------
# Assumptions 1-2: interval proof at the attained maximum
# ---------------------------------------------------------------------------

_BOX = ("\n[verification]\nomega_lower = [-1.0, -1.0, -1.0, -1.0]\nomega_upper = [1.0, 1.0, 1.0, "
        "1.0]\nu_lower = [-1.0, -1.0]\nu_upper = [1.0, 1.0]\nsamples = 50\n")


def test_assumption2_bbar_just_below_the_max_fails_with_witness(tmp_path):
    d = _design_text(tmp_path, _with(PAPER, "bbar = 1.4", "bbar = 1.399999999999999") + _BOX)
    a1, a2, _, _ = check_assumptions(d)
    assert a1.verdict is Verdict.PASS and a1.kind == "proof"
    assert a2.verdict is Verdict.FAIL and a2.kind == "proof"
    w = a2.evidence["witness"]
    # independent check at the witness: 1.1 + 0.3 cos(2 y2) > 1.399999999999999
    y2 = Fraction(w["point_exact"]["y2_k"])
    assert 0.3 * (1 - math.cos(2 * float(y2))) < 1e-15 and w["violates"] == "upper"
    assert Fraction(w["enclosure_exact"][0]) > Fraction("1.399999999999999")
    assert "box Omega x U" in a2.message and "y2_k in [-1, 1]" in a2.message


def test_assumption2_bbar_equal_to_the_attained_max_passes(tmp_path):
    d = _design_text(tmp_path, PAPER + _BOX)
    a1, a2, b1, b2 = check_assumptions(d)
    assert all(c.verdict is Verdict.PASS and c.kind == "proof" for c in (a1, a2, b1, b2))
    lo, hi = a2.evidence["interval_proof"]["enclosure_exact"]
    # max 1.4 at y2 = 0 exactly; min 1.1 + 0.3 cos 2 at y2 = +-1 (enclosed from below)
    assert hi == "7/5" and Fraction(lo) <= Fraction(1.1 + 0.3 * math.cos(2.0)) * (1 + 10**-12)
    assert a2.margin == 0.0


def _df1():
    x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 2)
    return ca.Function("df", [x, u], [1.1 + 0.3 * ca.cos(2 * x[2])])


@HYP
@given(lo=st.integers(-3000, -1), hi=st.integers(1, 3000), d=st.integers(-5, 5))
def test_interval_proof_next_to_the_attained_max(lo, hi, d):
    # the box contains y2 = 0, where 1.1 + 0.3 cos(0) = 1.4 exactly: PASS iff bbar >= 1.4
    bbar = Fraction(14, 10) + Fraction(d, 10**15)
    box = [Interval.point(0)] * 2 + [Interval(Fraction(lo, 1000), Fraction(hi, 1000))] + \
        [Interval.point(0)] * 3
    r = prove_bounds(_df1(), box, lower=Fraction(0), upper=bbar, active=[2], max_seconds=5)
    assert r.status == ("proved" if d >= 0 else "violated")


def test_interval_evaluator_basics():
    x = ca.SX.sym("x")
    f = ca.Function("f", [x], [ca.sin(x) + ca.exp(x) * x ** 2 - ca.sqrt(x + 2) / (1 + x ** 2)])
    iv = enclose(f, [Interval(Fraction(-1, 2), Fraction(1, 3))])
    for v in np.linspace(-0.5, 1 / 3, 101):
        val = math.sin(v) + math.exp(v) * v * v - math.sqrt(v + 2) / (1 + v * v)
        assert float(iv.lo) <= val <= float(iv.hi)
    c = ca.Function("c", [x], [ca.cos(x)])
    assert enclose(c, [Interval(Fraction(-1), Fraction(1))]).hi == 1       # contains 0
    assert enclose(c, [Interval(Fraction(3), Fraction(4))]).lo == -1       # contains pi
    assert enclose(c, [Interval(Fraction(1), Fraction(2))]).hi < 0.55      # cos 1 = 0.5403
    inv = ca.Function("i", [x], [1 / x])
    with pytest.raises(EnclosureError):
        enclose(inv, [Interval(Fraction(-1), Fraction(1))])


def test_interval_budget_gives_undecided_with_boxes():
    x = ca.SX.sym("x", 2)
    # x0 - x0^2 <= 1/4 (attained at 1/2) holds, but a naive enclosure of any box around 1/2
    # is [a - b^2, b - a^2], above 1/4: the proof cannot close within the budget
    f = ca.Function("f", [x], [x[0] - x[0] ** 2 + 0 * x[1]])
    r = prove_bounds(f, [Interval(Fraction(0), Fraction(1))] * 2, upper=Fraction(1, 4),
                     max_boxes=200, refine=False)
    assert r.status == "undecided" and "budget" in r.reason and r.unresolved
    assert r.n_unresolved >= 1
    # the monotonicity test closes it: df/dx = 1 - 2x has a sign on each half, so the max
    # lies on the face x = 1/2, where the value is 1/4 exactly
    r = prove_bounds(f, [Interval(Fraction(0), Fraction(1))] * 2, upper=Fraction(1, 4),
                     max_boxes=200)
    assert r.status == "proved" and r.enclosure[1] == Fraction(1, 4)
    # and the strict version is violated at x = 1/2
    r = prove_bounds(f, [Interval(Fraction(0), Fraction(1))] * 2, upper=Fraction(1, 4),
                     upper_strict=True, max_boxes=200)
    assert r.status == "violated" and r.witness["point_exact"]["v0"] == "1/2"


@pytest.mark.parametrize("name, option", [("paper_numerical", {"root": "cbrt"}),
                                          ("paper_numerical", {"root": "cube"}),
                                          ("paper_arm_step", {"discretization": "paper"}),
                                          ("paper_arm_step", {"discretization": "euler"})])
def test_paper_plants_proved(name, option):
    raw = tomllib.loads((ROOT / "examples" / f"{name}.toml").read_text())
    raw["plant"]["options"] = option
    d = fsmc_sym.design_from_dict(raw)
    res = check_assumptions(d)
    assert all(c.verdict is Verdict.PASS and c.kind == "proof" for c in res)
    assert all(c.evidence["interval_proof"]["seconds"] <= 10 for c in res)


# ---------------------------------------------------------------------------
# reaching condition
# ---------------------------------------------------------------------------

def test_reaching_condition_paper_numerical():
    d = fsmc_sym.load_design(ROOT / "examples" / "paper_numerical.toml")
    r1, r2 = check_reaching_condition(d)
    assert r1.name == "reaching_condition" and r1.kind == "proof"
    # c_r bbar (k1 + k2 bbar) = 1 * 1.4 * (0.8 + 1.6 * 1.4) = 4.256 (exact)
    assert Fraction(r1.evidence["factor_exact"]) == Fraction("4.256")
    assert r1.verdict is Verdict.FAIL and r1.margin == pytest.approx(1 - 4.256)
    assert Fraction(r2.evidence["factor_exact"]) == Fraction("1.6") * (Fraction("1.12")
                                                                      + Fraction("0.96"))
    assert "incompatible with (16)" in r1.message
    assert "mean-value" in r1.evidence["derivation"]


@HYP
@given(bbar=st.integers(1, 5000), k1=st.integers(0, 1000), cr=st.integers(1, 2000),
       d=st.sampled_from([-1, 0, 1]), sat=st.booleans(), eps=st.integers(0, 100),
       phi=st.integers(1, 1000))
def test_reaching_bound_at_and_next_to_the_boundary(bbar, k1, cr, d, sat, eps, phi):
    b, k1q, c = Fraction(bbar, 1000), Fraction(k1, 10**4), Fraction(cr, 1000)
    e, ph = Fraction(eps, 1000), Fraction(phi, 100)
    rb = reaching_bound(b, c_r=c, eps_h=e, switching="sat" if sat else "sign",
                        boundary_layer=ph if sat else None)
    k2_edge = ((1 / (c * b)) - (e / ph if sat else 0) - k1q) / b   # independent
    assert rb.k2_max(k1q) == k2_edge
    k2 = k2_edge + Fraction(d, 10**30)
    factor = c * b * (k1q + k2 * b + (e / ph if sat else 0))
    assert rb.ratio(k1q, k2) == factor
    assert (factor < 1) == (d < 0)


def test_synthesis_hints_respect_both_bounds():
    # arm joint 2 (compatible) and Sec. 5.1 subsystem 1 (incompatible: suggests alpha, beta, G)
    h = synthesize_gains(0.1, 0.2, 81, G=2.0, k1=1.0, bbar=1.0, c_r=1.0)
    assert h["reaching"]["compatible"]
    assert check_gains(0.1, 0.2, 2.0, h["k1_suggested"], h["k2_suggested"]).passed
    rb = reaching_bound(1.0)
    assert rb.ratio(h["k1_suggested"], h["k2_suggested"]) < 1
    h = synthesize_gains(0.3, 0.1, 81, G=1.0, k1=0.8, bbar=1.4, c_r=1.0)
    r = h["reaching"]
    assert r["compatible"] is False and h["k2_suggested"] is None
    s = r["suggest"]
    assert check_gains(s["alpha"], s["beta"], s["G_scale"], s["k1"], s["k2"]).passed
    assert reaching_bound(1.4).ratio(s["k1"], s["k2"]) < 1
    # the hint no longer pushes k2 up into the unstable range (arm joint 1)
    h = synthesize_gains(2.0, 0.1, 81, G=1.0, k1=4.0, bbar=0.4, c_r=1.0)
    assert h["k2_suggested"] is None and "incompatible" in h["reaching"]["message"]


# ---------------------------------------------------------------------------
# verdict strength
# ---------------------------------------------------------------------------

def test_pass_counted_by_kind_and_proof_complete():
    checks = [CheckResult("gain_16", "g", Verdict.PASS, 1, kind="proof"),
              CheckResult("assumption_1", "a", Verdict.PASS, 1, kind="sampled"),
              CheckResult("lemma1_eps_h", "l", Verdict.PASS, 1, kind="estimate"),
              CheckResult("closed_loop_simulation", "c", Verdict.PASS, kind="simulation")]
    r = VerificationResult("x", "h", checks)
    assert r.pass_by_kind() == {"proved": 1, "sampled": 1, "estimated": 1, "simulated": 1,
                                "numerical": 0}
    assert "4 PASS (1 proved, 1 sampled, 1 estimated, 1 simulated)" in r.table()
    assert r.passed and not r.proof_complete
    assert {c.name for c in r.unproved_hypotheses()} == {"assumption_1", "lemma1_eps_h"}
    proved = VerificationResult("x", "h", [checks[0], checks[3]])
    assert proved.proof_complete        # the simulation check is excluded
    d = json.loads(r.to_json())
    assert d["pass_by_kind"]["proved"] == 1 and d["checks"][0]["kind"] == "proof"
    assert "Fraction(repr(x))" in d["number_convention"]


def test_cli_require_proof(tmp_path):
    exe = [sys.executable, "-m", "fsmc_cli.cli"]
    out = subprocess.run([*exe, "verify", "--help"], capture_output=True, text=True, check=True)
    assert "--require-proof" in out.stdout and "excluded" in out.stdout
    p = tmp_path / "d.toml"
    p.write_text(PAPER)
    js = tmp_path / "v.json"
    run = subprocess.run([*exe, "verify", str(p), "--require-proof", "--json", str(js)],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 1
    assert "--require-proof: not every hypothesis check is proved" in run.stdout
    data = json.loads(js.read_text())
    assert all("kind" in c for c in data["checks"])
    assert "reaching_condition" in {c["name"] for c in data["checks"]}


def test_rk4_arm_is_undecided_within_budget_and_says_why():
    raw = tomllib.loads((ROOT / "examples" / "paper_arm_sine.toml").read_text())
    raw["plant"]["options"] = {"discretization": "rk4"}
    raw["verification"] = {"omega_lower": [-1, -1, -1, -1], "omega_upper": [1, 1, 1, 1],
                           "u_lower": [-20, -20], "u_upper": [20, 20], "samples": 50,
                           "interval_max_seconds": 0.3}
    d = fsmc_sym.design_from_dict(raw)
    a1 = check_assumptions(d)[0]
    assert a1.verdict is Verdict.UNDECIDED and a1.kind == "proof"
    assert "budget exhausted" in a1.message and "sampling says PASS" in a1.message
    assert a1.evidence["interval_proof"]["unresolved"]
    # with the proof disabled the sampled verdict stands, labelled as such
    raw["verification"]["interval_max_boxes"] = 0
    a1 = check_assumptions(fsmc_sym.design_from_dict(raw))[0]
    assert a1.verdict is Verdict.PASS and a1.kind == "sampled" and "disabled" in a1.message


@pytest.mark.parametrize("key, value, match", [
    ("interval_max_boxes", -1, "interval_max_boxes must be >= 0"),
    ("interval_max_boxes", 1.5, "interval_max_boxes must be an integer"),
    ("interval_max_seconds", 0, "interval_max_seconds must be in"),
])
def test_interval_budget_settings_validated(tmp_path, key, value, match):
    with pytest.raises(fsmc_sym.DesignError, match=match):
        _design_text(tmp_path, PAPER + f"\n[verification]\n{key} = {value}\n")


@pytest.mark.parametrize("k2, verdict", [("0.45", Verdict.PASS), ("0.5", Verdict.FAIL)])
def test_reaching_condition_sat_design(k2, verdict):
    # y' = 0.5 y + 0.8 u, bbar = 1, C = [1], sat with phi = 2, eps_h = 0.2, k1 = 0.4:
    # factor = 1 * 1 * (0.2 / 2 + 0.4 + k2 * 1) -> 0.95 (PASS) and 1.0 (FAIL: strict)
    x, u = ca.SX.sym("x", 1), ca.SX.sym("u", 1)
    plant = fsmc_sym.Plant.from_expressions("lin", [1], x, u, 0.5 * x[0] + 0.8 * u[0])
    d = fsmc_sym.design_from_dict({
        "plant": plant, "simulation": {"Ts": 0.1, "steps": 5, "x0": [0.0]},
        "subsystems": [{"C": [1.0], "a": [-0.5], "bbar": 1.0, "alpha": 0.1, "beta": 0.5,
                        "G": 1.0, "eps_h": 0.2, "k1": 0.4, "k2": float(k2),
                        "switching": "sat", "boundary_layer": 2.0}]})
    (r,) = check_reaching_condition(d)
    assert r.verdict is verdict and "eps_h/phi" in r.title
    assert Fraction(r.evidence["factor_exact"]) == Fraction(1, 10) + Fraction(4, 10) + \
        Fraction(k2)
