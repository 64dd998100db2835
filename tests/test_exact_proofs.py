"""Proofs that stay proofs off the happy path (issue 18).

Each check of kind proof is compared with an independent exact computation
(sympy matrices, Fractions, exact difference quotients) on random inputs
(hypothesis, fast settings), and every example of the issue is a test.
"""

from __future__ import annotations

import math
import re
import subprocess
import sys
import time
from fractions import Fraction
from pathlib import Path

import casadi as ca
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import fsmc_sym
from fsmc_sym.base.errors import DesignError
from fsmc_sym.blocks.plant import Plant
from verification._exact import subsystem_exact
from verification.gains import check_gains
from verification.intervals import Expr, Interval, enclose, prove_bounds
from verification.result import Verdict
from verification.structure import check_structure

sympy = pytest.importorskip("sympy")

ROOT = Path(__file__).resolve().parents[1]
FAST = settings(max_examples=30, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow])


# ---------------------------------------------------------------------------
# gain condition (16): G exact end to end
# ---------------------------------------------------------------------------

def _truth_16(alpha: Fraction, beta: Fraction, G: list[list[Fraction]], k1: Fraction,
              k2: Fraction) -> bool:
    """(16) decided independently with sympy: symmetric, PD, lambda_min(G) > mu."""
    M = sympy.Matrix([[sympy.Rational(q.numerator, q.denominator) for q in row] for row in G])
    if M != M.T or not (alpha > 0 and 0 < beta < 1 and k1 > 0):
        return False
    if not M.is_positive_definite:
        return False
    K = k2 - alpha / (2 * beta)
    if K <= 0:
        return False
    mu = beta / (2 * K)
    mu_s = sympy.Rational(mu.numerator, mu.denominator)
    return bool((M - mu_s * sympy.eye(M.shape[0])).is_positive_definite)


_tiny = st.sampled_from([Fraction(0), Fraction(1, 10**400), Fraction(2, 10**324),
                         Fraction(-1, 10**30), Fraction(1, 10**17), Fraction(3, 10**11)])
_entry = st.fractions(min_value=-2, max_value=2, max_denominator=10**6)


@st.composite
def _matrices(draw):
    """2x2 / 3x3 G: near-singular, near-symmetric, with underflowing entries."""
    n = draw(st.integers(2, 3))
    base = [[draw(_entry) for _ in range(n)] for _ in range(n)]
    G = [[base[i][j] + base[j][i] for j in range(n)] for i in range(n)]  # symmetric
    for i in range(n):
        G[i][i] += draw(st.sampled_from([Fraction(0), Fraction(1), Fraction(4)]))
    kind = draw(st.sampled_from(["sym", "asym", "tiny_off", "singular"]))
    if kind == "asym":
        G[0][1] += draw(_tiny.filter(lambda q: q != 0))
    elif kind == "tiny_off":
        G = [[G[i][i] if i == j else draw(_tiny) for j in range(n)] for i in range(n)]
        G[1][0] = G[0][1]
    elif kind == "singular":
        G[1] = list(G[0])
        G = [[G[i][j] for j in range(n)] for i in range(n)]
        for i in range(n):
            G[i][1] = G[i][0]
        G[1][1] = G[0][0] + draw(_tiny)
    return G


@FAST
@given(_matrices(), st.fractions(1, 10, max_denominator=100),
       st.fractions(Fraction(1, 100), Fraction(99, 100), max_denominator=100),
       st.fractions(-1, 30, max_denominator=1000))
def test_gain_16_matches_exact_truth(G, alpha, beta, k2):
    res = check_gains(alpha, beta, G, Fraction(1), k2)
    truth = _truth_16(alpha, beta, G, Fraction(1), k2)
    assert res.kind == "proof"
    assert res.verdict is (Verdict.PASS if truth else Verdict.FAIL), (G, res.message)


@FAST
@given(_matrices(), st.fractions(-1, 30, max_denominator=1000))
def test_gain_16_float_path_never_decides_wrongly(G, k2):
    """Above exact_max_dim the float path may only say PASS (when true) or UNDECIDED."""
    alpha, beta = Fraction(1, 4), Fraction(1, 2)
    res = check_gains(alpha, beta, G, Fraction(1), k2, exact_max_dim=1)
    truth = _truth_16(alpha, beta, G, Fraction(1), k2)
    if res.kind == "proof":  # diagonal G, or an exactly asymmetric one: decided exactly
        assert res.verdict is (Verdict.PASS if truth else Verdict.FAIL)
    else:
        assert res.verdict in (Verdict.PASS, Verdict.UNDECIDED)
        assert res.verdict is not Verdict.PASS or truth


def test_underflowing_off_diagonal_is_full_not_diagonal():
    tiny = Fraction(1, 10**400)
    G = [[1, tiny], [tiny, 1]]
    res = check_gains(Fraction(3, 10), Fraction(1, 10), G, Fraction(8, 10), Fraction(155, 100))
    assert res.evidence["G_form"] == "full"
    # lambda_min = 1 - 1e-400 puts k2 = 1.55 below the bound (by ~5e-402)
    assert res.verdict is Verdict.FAIL and res.kind == "proof"
    for G2 in ([[1, 2e-324], [2e-324, 1]],):
        assert check_gains(0.3, 0.1, G2, 0.8, 1.55).verdict is Verdict.FAIL


@pytest.mark.parametrize("a, b", [
    (Fraction(3, 10), Fraction(3, 10) + Fraction(1, 10**20)),   # 0.3 vs 0.30000000000000000001
    (3e-11, 3.09e-11), (5e-13, -4e-13)])
def test_asymmetric_G_is_not_symmetric(a, b):
    res = check_gains(0.3, 0.1, [[1, a], [b, 1]], 0.8, 100.0)
    assert res.verdict is Verdict.FAIL and "not symmetric" in res.message
    assert res.evidence["asymmetry"] > 0


def test_tiny_lambda_min_is_accepted_and_decided():
    G = [[Fraction(1, 10**17), Fraction(1, 10**30)], [Fraction(1, 10**30), 1]]
    assert check_gains(0.3, 0.1, G, 0.8, 1e30).verdict is Verdict.PASS
    assert check_gains(0.3, 0.1, G, 0.8, 1e10).verdict is Verdict.FAIL


def test_overflowing_evidence_does_not_change_the_verdict():
    r = check_gains(0.3, 0.1, 1e-320, 0.8, 1.6)     # bound 5e318 is beyond the doubles
    assert r.verdict is Verdict.FAIL and r.kind == "proof"
    r = check_gains(0.3, 0.1, Fraction(1, 10**400), 0.8, Fraction(10**401))
    assert r.verdict is Verdict.PASS and r.kind == "proof"


def _paper_text(**subs1: str) -> str:
    text = (ROOT / "examples" / "paper_numerical.toml").read_text()
    head, first, rest = text.partition("[[subsystems]]")
    block, second, tail = rest.partition("[[subsystems]]")
    for key, value in subs1.items():
        block = re.sub(rf"(?m)^{key} = .*$", f"{key} = {value}", block)
    return head + first + block + second + tail


def _full_G(entries: dict[tuple[int, int], str], M: int = 81) -> str:
    rows = [["1.0" if i == j else "0.0" for j in range(M)] for i in range(M)]
    for (i, j), v in entries.items():
        rows[i][j] = v
    return "[" + ", ".join("[" + ", ".join(r) + "]" for r in rows) + "]"


def _gain_from_file(tmp_path, text):
    p = tmp_path / "d.toml"
    p.write_text(text)
    d = fsmc_sym.load_design(p)
    q = subsystem_exact(d, 1)
    return check_gains(q["alpha"], q["beta"], q["G"], q["k1"], q["k2"], subsystem=1)


def test_design_file_G_decided_on_the_decimals_written(tmp_path):
    G = _full_G({(0, 1): "1e-400", (1, 0): "1e-400"})
    # lambda_min = 1 - 1e-400: the bound is 1.55 + 5e-402 (to first order), so k2 = 1.55 as
    # written fails it (a float path that drops 1e-400 says "PASS, margin 0"); a design file
    # holds at most limits.MAX_DECIMAL_DIGITS digits, so the PASS side is 1.55 + 1e-98
    res = _gain_from_file(tmp_path, _paper_text(G=G, k2="1.55"))
    assert res.verdict is Verdict.FAIL and res.evidence["G_form"] == "full"
    assert res.kind == "proof"
    res = _gain_from_file(tmp_path, _paper_text(G=G, k2="1.55" + "0" * 95 + "1"))
    assert res.verdict is Verdict.PASS and res.kind == "proof"
    G = _full_G({(0, 1): "0.3", (1, 0): "0.30000000000000000001"})
    res = _gain_from_file(tmp_path, _paper_text(G=G))
    assert res.verdict is Verdict.FAIL and "not symmetric" in res.message
    G = _full_G({(0, 0): "1e-17", (0, 1): "1e-30", (1, 0): "1e-30"})
    res = _gain_from_file(tmp_path, _paper_text(G=G, k2="1e30"))
    assert res.verdict is Verdict.PASS and res.kind == "proof"


def test_unreadable_numbers_exit_2_with_the_field_named(tmp_path):
    p = tmp_path / "d.toml"
    p.write_text(_paper_text(k1="1" + "0" * 400))
    with pytest.raises(DesignError, match=r"subsystems\[1\]\.k1"):
        fsmc_sym.load_design(p)
    p.write_text((ROOT / "examples" / "paper_numerical.toml").read_text().replace(
        "steps = 50", "steps = 1" + "0" * 400))
    run = subprocess.run([sys.executable, "-m", "fsmc_cli", "verify", str(p)],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and "simulation.steps" in run.stdout + run.stderr
    assert "Traceback" not in run.stderr


# ---------------------------------------------------------------------------
# Assumptions 1-2: interval proofs on the expression as written
# ---------------------------------------------------------------------------

def _dfdu(f, n_y: int = 1) -> Expr:
    """The exact derivative in u of f(y, u) (y of size n_y, u scalar; u is the last entry)."""
    y, u = ca.SX.sym("y", n_y), ca.SX.sym("u")
    e = Expr.from_function(ca.Function("f", [y, u], [f(y, u)]))
    d = e.derivative(n_y)
    return d if d is not None else Expr(e.graph, e.graph.const(0), e.n_vars)


def _iv(a, b) -> Interval:
    return Interval(Fraction(a), Fraction(b))


def test_sign_squared_is_not_bounded_away_from_zero():
    d = _dfdu(lambda y, u: ca.sign(y[0]) ** 2 * (1 + 0.001 * y[0]) * u)
    box = [_iv(-1, 2), _iv(-1, 1)]
    pr = prove_bounds(d, box, lower=Fraction(0), active=[0], max_seconds=2.0,
                      candidates=[[Fraction(0), Fraction(0)]])
    assert pr.status == "violated"  # df/du = 0 at y = 0
    pr = prove_bounds(d, box, lower=Fraction(0), active=[0], max_seconds=1.0)
    assert pr.status != "proved"


@pytest.mark.parametrize("f, bbar, want", [
    (lambda y, u: 0.1 * u + 0.7 * u, Fraction("0.7999999999999999"), "violated"),
    (lambda y, u: 1.1 * u + 0.3 * u, Fraction(7, 5), "proved"),
    (lambda y, u: 1.1 * u + 0.3 * u, Fraction("1.399999999999999"), "violated"),
])
def test_constants_are_carried_exactly(f, bbar, want):
    d = _dfdu(f)
    pr = prove_bounds(d, [_iv(-1, 1), _iv(-1, 1)], lower=Fraction(0), upper=bbar,
                      active=[], max_seconds=2.0)
    assert pr.status == want
    if want == "proved":
        assert pr.enclosure == (Fraction(7, 5), Fraction(7, 5))


@pytest.mark.parametrize("f", [lambda y, u: u + 0.5 * ca.sign(u),
                               lambda y, u: u + ca.floor(u),
                               lambda y, u: ca.fabs(u) + 2 * u,
                               lambda y, u: ca.fmax(u, 2 * u) + u,
                               lambda y, u: ca.if_else(u > 0, 2 * u, 3 * u)])
def test_jumps_and_kinks_in_u_are_never_a_bound(f):
    d = _dfdu(f)
    box = [_iv(-1, 1), _iv("-0.7", "0.9")]
    pr = prove_bounds(d, box, lower=Fraction(0), upper=Fraction(10), active=[1],
                      max_seconds=1.0, candidates=[[Fraction(0), Fraction(0)]])
    assert pr.status == "undecided" and "may not exist" in pr.reason
    # away from the kink the derivative exists and is proved
    pr = prove_bounds(d, [_iv(-1, 1), _iv("0.1", "0.9")], lower=Fraction(0),
                      upper=Fraction(10), active=[1], max_seconds=2.0)
    assert pr.status == "proved"


def test_budget_holds_inside_one_enclosure():
    d = _dfdu(lambda y, u: (1 + ca.exp(-1e20 * (y[0] - 0.3) ** 2)) * u)
    t0 = time.perf_counter()
    pr = prove_bounds(d, [_iv(-1, 2), _iv(-1, 1)], lower=Fraction(0), upper=Fraction(3),
                      active=[0], max_seconds=1.0)
    assert time.perf_counter() - t0 < 3.0
    assert pr.status in ("proved", "undecided")
    if pr.status == "proved":  # 1 < df/du <= 2 holds
        assert Fraction(99, 100) <= pr.enclosure[0] and pr.enclosure[1] <= 3


def test_overflow_near_the_double_limit_is_decided():
    d = _dfdu(lambda y, u: ca.exp(y[0]) * u)
    pr = prove_bounds(d, [_iv(700, 710), _iv(-1, 1)], lower=Fraction(0),
                      upper=Fraction(10**308), active=[0], max_seconds=2.0)
    assert pr.status == "violated"  # e^710 > 1e308
    e = enclose(d, [_iv(709, 710), _iv(0, 0)])
    assert math.isinf(float(repr(e).split(",")[1].strip(" ]")))


# random expressions with non-smooth primitives, checked by exact difference quotients

_LEAVES = ["u", "y", "c"]
_UN = ["sign", "floor", "fabs", "sq", "neg"]
_BIN = ["add", "mul", "fmin", "fmax", "ifpos"]


@st.composite
def _exprs(draw, depth=3):
    if depth == 0 or draw(st.integers(0, 3)) == 0:
        leaf = draw(st.sampled_from(_LEAVES))
        if leaf == "c":
            return ("c", draw(st.sampled_from([0.1, 0.5, 0.7, 1.1, 0.3, -0.2, 2.0])))
        return (leaf,)
    if draw(st.booleans()):
        return (draw(st.sampled_from(_UN)), draw(_exprs(depth - 1)))
    return (draw(st.sampled_from(_BIN)), draw(_exprs(depth - 1)), draw(_exprs(depth - 1)))


def _build(t, y, u):
    op = t[0]
    if op == "u":
        return u
    if op == "y":
        return y
    if op == "c":
        return t[1]
    a = [_build(s, y, u) for s in t[1:]]
    return {"sign": lambda: ca.sign(a[0]), "floor": lambda: ca.floor(a[0]),
            "fabs": lambda: ca.fabs(a[0]), "sq": lambda: a[0] * a[0], "neg": lambda: -a[0],
            "add": lambda: a[0] + a[1], "mul": lambda: a[0] * a[1],
            "fmin": lambda: ca.fmin(a[0], a[1]), "fmax": lambda: ca.fmax(a[0], a[1]),
            "ifpos": lambda: ca.if_else(a[0] > 0, a[1], a[0])}[op]()


def _exact(t, y: Fraction, u: Fraction) -> Fraction:
    """Independent exact evaluation with Fractions (constants by their repr)."""
    op = t[0]
    if op == "u":
        return u
    if op == "y":
        return y
    if op == "c":
        return Fraction(repr(t[1]))
    a = [_exact(s, y, u) for s in t[1:]]
    sign = (a[0] > 0) - (a[0] < 0)
    return {"sign": lambda: Fraction(sign), "floor": lambda: Fraction(math.floor(a[0])),
            "fabs": lambda: abs(a[0]), "sq": lambda: a[0] * a[0], "neg": lambda: -a[0],
            "add": lambda: a[0] + a[1], "mul": lambda: a[0] * a[1],
            "fmin": lambda: min(a[0], a[1]), "fmax": lambda: max(a[0], a[1]),
            "ifpos": lambda: a[1] if a[0] > 0 else a[0]}[op]()


@FAST
@given(_exprs(), st.lists(st.fractions(Fraction(-3, 2), Fraction(3, 2), max_denominator=997),
                          min_size=8, max_size=8))
def test_random_nonsmooth_expressions_proofs_are_sound(tree, pts):
    f = lambda y, u: u + _build(tree, y[0], u)  # noqa: E731
    d = _dfdu(f)
    box = [_iv(-1, 1), _iv(-1, 1)]
    pr = prove_bounds(d, box, lower=Fraction(-1000), upper=Fraction(1000), active=[0, 1],
                      max_boxes=300, max_seconds=0.5)
    if pr.status != "proved":
        return
    lo, hi = pr.enclosure
    # mean-value theorem: every exact difference quotient in u lies in the proved range
    for y, (u1, u2) in zip(pts[:4], zip(pts[4:], pts[4:][1:] + pts[4:][:1], strict=True),
                           strict=True):
        y, u1, u2 = (max(-1, min(1, v)) for v in (y, u1, u2))
        if u1 == u2:
            continue
        q = ((u2 + _exact(tree, y, u2)) - (u1 + _exact(tree, y, u1))) / (u2 - u1)
        assert lo <= q <= hi, (tree, y, u1, u2, q, pr.enclosure)


@FAST
@given(st.lists(st.sampled_from(["0.1", "0.7", "0.2", "1.1", "0.3", "0.05"]), min_size=2,
                max_size=5),
       st.sampled_from([Fraction(0), Fraction(1, 10**20), -Fraction(1, 10**20)]))
def test_sums_of_decimals_that_are_not_doubles(parts, delta):
    total = sum(Fraction(p) for p in parts)
    d = _dfdu(lambda y, u: sum(float(p) * u for p in parts))
    bbar = total + delta
    pr = prove_bounds(d, [_iv(-1, 1), _iv(-1, 1)], lower=Fraction(0), upper=bbar,
                      active=[], max_seconds=1.0)
    assert pr.status == ("proved" if total <= bbar else "violated")


def test_plant_options_enter_as_the_decimals_written(tmp_path, monkeypatch):
    (tmp_path / "optplant.py").write_text(
        "import casadi as ca\nfrom fsmc_sym.blocks.plant import Plant\n"
        "def make(Ts, b=1.0):\n"
        "    x = ca.SX.sym('x', 4); u = ca.SX.sym('u', 2)\n"
        "    f = ca.vertcat(0.5 * x[1] + b * u[0], 0.5 * x[3] + 1.3 * u[1])\n"
        "    return Plant.from_expressions('optplant', (2, 2), x, u, f, ca.vertcat(0, 0),\n"
        "                                  'b u', {'b': b})\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    text = (ROOT / "examples" / "paper_numerical.toml").read_text().replace(
        'name = "paper_numerical"\noptions = { root = "cbrt" }',
        'module = "optplant:make"\noptions = { b = 1.40000000000000000001 }')
    text += ("\n[verification]\nomega_lower = [-1, -1, -1, -1]\nomega_upper = [1, 1, 1, 1]\n"
             "u_lower = [-1, -1]\nu_upper = [1, 1]\nsamples = 20\n")
    p = tmp_path / "d.toml"
    p.write_text(text)
    d = fsmc_sym.load_design(p, allow_plant_module=True)
    from verification.assumptions import check_assumptions

    a1, a2 = check_assumptions(d)[:2]
    assert a1.verdict is Verdict.PASS and a1.kind == "proof"
    assert a2.verdict is Verdict.FAIL and a2.kind == "proof"  # b > bbar = 1.4 exactly
    assert Fraction(a2.evidence["witness"]["enclosure_exact"][0]) == Fraction(
        "1.40000000000000000001")


# ---------------------------------------------------------------------------
# structure of class (1)
# ---------------------------------------------------------------------------

def _plant2(f1, f2) -> Plant:
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 2)
    return Plant.from_expressions("t", (1, 1), x, u, ca.vertcat(f1(x, u), f2(x, u)),
                                  ca.vertcat(0, 0), "t", {})


def test_structure_identically_zero_cross_derivative_passes():
    p = _plant2(lambda x, u: u[0] + (u[1] + 0.1) ** 2 - u[1] ** 2 - 0.2 * u[1],
                lambda x, u: u[1])
    r = check_structure(p)
    assert r.verdict is Verdict.PASS and r.kind == "proof"


def test_structure_own_input_needs_a_nonzero_derivative():
    p = _plant2(lambda x, u: ca.sin(u[0]) ** 2 + ca.cos(u[0]) ** 2, lambda x, u: u[1])
    r = check_structure(p)
    assert r.verdict is Verdict.FAIL and "f_1 does not depend on u_1" in r.message


def test_structure_jumps_never_cancel_into_independence():
    # d/du2 of sign(u2) - (u2 < 0) is 0 wherever it exists, but the function jumps at 0
    p = _plant2(lambda x, u: u[0] + ca.sign(u[1]) - (u[1] < 0), lambda x, u: u[1])
    assert check_structure(p).verdict is Verdict.UNDECIDED
    p = _plant2(lambda x, u: ca.sign(u[0]) - (u[0] < 0), lambda x, u: u[1])
    assert check_structure(p).verdict is Verdict.UNDECIDED


def test_structure_tiny_true_coupling_is_found():
    p = _plant2(lambda x, u: u[0] + 1e-20 * u[1], lambda x, u: u[1])
    r = check_structure(p)
    assert r.verdict is Verdict.FAIL and "f_1 depends on u_2" in r.message


_POLY = st.lists(st.tuples(st.sampled_from([0.1, 0.2, -0.3, 1.0, 0.7]),
                           st.integers(0, 2), st.integers(0, 2)), min_size=1, max_size=4)


@FAST
@given(_POLY, st.booleans())
def test_structure_cross_terms_against_sympy(terms, cancel):
    """f_1 = u1 + sum c u2^a x1^b (+ the same sum subtracted in another form)."""
    def f1(x, u):
        e = u[0]
        for c, a, b in terms:
            e = e + c * u[1] ** a * x[0] ** b
        if cancel:
            for c, a, b in terms:
                e = e - (c * x[0] ** b) * u[1] ** a
        return e

    p = _plant2(f1, lambda x, u: 2 * u[1])
    s_x, s_u2 = sympy.symbols("x1 u2")
    expr = sum(sympy.Rational(repr(c)) * s_u2 ** a * s_x ** b for c, a, b in terms)
    truth = bool(sympy.expand(sympy.diff(0 if cancel else expr, s_u2)) != 0)
    r = check_structure(p)
    if truth:
        assert r.verdict in (Verdict.FAIL, Verdict.UNDECIDED)
        assert r.verdict is not Verdict.PASS
    else:
        assert r.verdict is Verdict.PASS


# ---------------------------------------------------------------------------
# --require-proof
# ---------------------------------------------------------------------------

def test_require_proof_passes_a_design_of_the_class(tmp_path):
    text = (ROOT / "examples" / "chain_n4.toml").read_text().replace("k2 = 0.1", "k2 = 0.3")
    p = tmp_path / "chain.toml"
    p.write_text(text)
    run = subprocess.run([sys.executable, "-m", "fsmc_cli", "verify", str(p),
                          "--require-proof"], capture_output=True, text=True, timeout=300)
    assert "estimates by nature" in run.stdout and "Lemma 1" in run.stdout
    assert run.returncode == 0, run.stdout[-2000:]
    assert "every hypothesis that can be proven is proved" in run.stdout
