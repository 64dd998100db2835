"""Tests of the paper's design conditions: polynomials (3)-(7) and (2), Lemma 2, gains (16).

Known answers come from ``design/equations.md`` section 9 (the paper's Sec. 5.1
numerical example and the Sec. 5.2 two-link arm); each bound is recomputed by
hand in the test that uses it.
"""

from __future__ import annotations

import json
from fractions import Fraction

import clarabel
import cvxpy as cp
import numpy as np
import pytest
from conftest import assert_close

from fsmc_sym.base._io import to_json
from verification import gains, lmi, polynomials
from verification.gains import check_gains, synthesize_gains
from verification.lmi import (
    Lemma2Solution,
    certify_pd_exact,
    check_lemma2,
    lemma2_matrix,
    solve_lemma2,
)
from verification.polynomials import (
    _schur_stable_exact,
    check_reference_polynomial,
    check_sliding_polynomial,
)
from verification.result import CheckResult, Verdict

# equations.md section 9
PAPER_C = {
    "5.1 C_1": [0.1, 1.0],
    "5.1 C_2": [0.05, 1.0],
    "arm C_1": [0.2, 1.0],
    "arm C_2": [0.1, 1.0],
}


def _json_ok(res: CheckResult) -> None:
    """The result must serialize to standard JSON."""
    json.loads(to_json(res.to_dict()))


# ---------------------------------------------------------------------------
# Sliding polynomial (3)-(7)
# ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("C", "root"),
    [([0.1, 1.0], -0.1), ([0.05, 1.0], -0.05), ([0.2, 1.0], -0.2)],
)
def test_sliding_paper_cases_pass_with_root_margin(C, root):
    # S = c_2 e_{k+1} + c_1 e_k -> polynomial c_2 z + c_1, root -c_1/c_2 (eq. md sec. 3, 9)
    res = check_sliding_polynomial(C, subsystem=1)
    assert res.name == "sliding_polynomial"
    assert res.verdict is Verdict.PASS
    assert res.kind == "proof"
    assert res.subsystem == 1
    assert res.margin == pytest.approx(1 - abs(root), abs=1e-15)
    re, im = res.evidence["roots"][0]
    assert re == pytest.approx(root, abs=1e-15) and im == 0.0
    assert res.evidence["min_coefficient"] == min(C)
    assert res.evidence["coefficients"] == C
    _json_ok(res)


def test_sliding_root_on_unit_circle_fails():
    res = check_sliding_polynomial([1.0, 1.0])  # z + 1: root -1
    assert res.verdict is Verdict.FAIL
    assert res.margin <= 0.0
    assert res.evidence["schur_stable_exact"] is False
    res2 = check_sliding_polynomial([1.0, 2.0, 1.0])  # (z + 1)^2: double root on the circle
    assert res2.verdict is Verdict.FAIL


@pytest.mark.parametrize(
    ("delta", "verdict"),
    [
        (-1e-9, Verdict.PASS),
        (1e-9, Verdict.FAIL),
        (-(2.0**-52), Verdict.PASS),
        (2.0**-52, Verdict.FAIL),
    ],
)
def test_sliding_boundary_flips_exactly(delta, verdict):
    # root -(1 + delta): inside iff delta < 0; decided exactly even at 1 ulp
    res = check_sliding_polynomial([1.0 + delta, 1.0])
    assert res.verdict is verdict
    assert (res.margin > 0) == (verdict is Verdict.PASS)


def test_sliding_nonpositive_coefficient_fails_with_witness():
    # 1 * z - 0.1: root 0.1 is inside, but c_1 <= 0 violates the paper's c_j > 0
    res = check_sliding_polynomial([-0.1, 1.0])
    assert res.verdict is Verdict.FAIL
    assert res.evidence["nonpositive_indices"] == [1]
    assert res.evidence["schur_stable_exact"] is True
    assert res.margin == pytest.approx(-0.1)
    res0 = check_sliding_polynomial([0.1, 0.0])  # leading coefficient zero
    assert res0.verdict is Verdict.FAIL
    assert res0.evidence["nonpositive_indices"] == [2]


def test_sliding_r1_and_complex_roots():
    res = check_sliding_polynomial([2.0])
    assert res.verdict is Verdict.PASS and res.margin == 1.0 and res.evidence["roots"] == []
    res = check_sliding_polynomial([0.5, 1.0, 1.0])  # z^2 + z + 0.5: roots -0.5 +- 0.5 i
    assert res.verdict is Verdict.PASS
    assert res.evidence["max_modulus"] == pytest.approx(np.sqrt(0.5))
    assert sorted(im for _, im in res.evidence["roots"]) == pytest.approx([-0.5, 0.5])


def test_sliding_tol_requires_radius():
    assert check_sliding_polynomial([0.5, 1.0], tol=0.5).verdict is Verdict.FAIL  # |root| = 0.5
    res = check_sliding_polynomial([0.5, 1.0], tol=0.25)
    assert res.verdict is Verdict.PASS and res.margin == pytest.approx(0.25)


def test_sliding_verdict_comes_from_exact_test_not_numpy(monkeypatch):
    # pretend numpy.roots puts the root outside; the exact test still decides PASS
    monkeypatch.setattr(
        polynomials, "_roots_evidence", lambda asc: ([[-1.0000001, 0.0]], 1.0000001)
    )
    res = check_sliding_polynomial([1 - 1e-9, 1.0])
    assert res.verdict is Verdict.PASS
    assert res.margin == 0.0
    assert res.evidence["numeric_agrees_with_exact"] is False


def test_schur_exact_on_rationals_and_against_numpy():
    d = Fraction(1, 10**30)
    r = 1 - d  # double root -(1 - 1e-30): stable, far below float resolution
    assert _schur_stable_exact([r * r, 2 * r, 1]) is True
    r = 1 + d
    assert _schur_stable_exact([r * r, 2 * r, 1]) is False
    assert _schur_stable_exact([Fraction(1, 2), Fraction(3, 2), 1]) is False  # (z+1)(z+1/2)
    assert _schur_stable_exact([5.0]) is True
    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(400):
        p = rng.normal(size=int(rng.integers(2, 7)))
        mod = np.max(np.abs(np.roots(p[::-1])))
        if abs(mod - 1) < 1e-6:
            continue
        assert _schur_stable_exact(p.tolist()) == (mod < 1)
        checked += 1
    assert checked > 350
    with pytest.raises(ValueError, match="leading"):
        _schur_stable_exact([1.0, 0.0])
    with pytest.raises(ValueError, match="empty"):
        _schur_stable_exact([])


@pytest.mark.parametrize(
    "bad",
    [[np.nan, 1.0], [0.1, np.inf], [], [[0.1, 1.0]], "abc"],
)
def test_sliding_rejects_bad_input(bad):
    with pytest.raises(ValueError, match="C"):
        check_sliding_polynomial(bad)


def test_sliding_rejects_bad_tol():
    with pytest.raises(ValueError, match="tol"):
        check_sliding_polynomial([0.1, 1.0], tol=1.0)
    with pytest.raises(ValueError, match="tol"):
        check_sliding_polynomial([0.1, 1.0], tol=-0.1)


# ---------------------------------------------------------------------------
# Reference polynomial (2)
# ---------------------------------------------------------------------------


def test_reference_paper_cases():
    # 5.1: z^2 + 0.3 z + 0.02 = (z + 0.1)(z + 0.2)
    res = check_reference_polynomial([0.02, 0.3], subsystem=2)
    assert res.name == "reference_polynomial" and res.verdict is Verdict.PASS
    assert res.margin == pytest.approx(0.8) and res.kind == "proof"
    assert res.evidence["characteristic_polynomial"] == [0.02, 0.3, 1.0]
    # arm: z^2 - 0.3 z - 0.1 = (z - 0.5)(z + 0.2)
    res = check_reference_polynomial([-0.1, -0.3])
    assert res.verdict is Verdict.PASS and res.margin == pytest.approx(0.5)
    _json_ok(res)


def test_reference_boundary_and_unstable():
    assert check_reference_polynomial([1.0]).verdict is Verdict.FAIL  # z + 1
    assert check_reference_polynomial([1.0, 0.0]).verdict is Verdict.FAIL  # z^2 + 1: +-i
    assert check_reference_polynomial([-(1 - 1e-9)]).verdict is Verdict.PASS  # root 1 - 1e-9
    assert check_reference_polynomial([-(1 + 1e-9)]).verdict is Verdict.FAIL
    res = check_reference_polynomial([0.25, 1.0])  # (z + 0.5)^2
    assert res.verdict is Verdict.PASS and res.margin == pytest.approx(0.5, abs=1e-7)
    with pytest.raises(ValueError, match="a"):
        check_reference_polynomial([np.nan])


# ---------------------------------------------------------------------------
# Lemma 2
# ---------------------------------------------------------------------------

REQUIRED_LEMMA2_KEYS = {
    "lambda",
    "status",
    "solver",
    "solver_version",
    "cvxpy_version",
    "modeller",
    "min_eigenvalue",
    "certificate",
    "solve_time_s",
}


def test_lemma2_matrix_structure():
    D = lemma2_matrix([1.0, 2.0, 3.0], [0.1, 0.2])
    np.testing.assert_array_equal(D, [[1.0, 0.0, 0.1], [0.0, 2.0, 0.2], [0.1, 0.2, 3.0]])
    with pytest.raises(ValueError, match="lam"):
        lemma2_matrix([1.0, 2.0], [0.1, 0.2])


@pytest.mark.parametrize("label", list(PAPER_C))
def test_lemma2_paper_C_pass_with_exact_certificate(label):
    C = PAPER_C[label]
    res = check_lemma2(C, subsystem=1)
    assert res.name == "lemma2" and res.verdict is Verdict.PASS and res.kind == "proof"
    ev = res.evidence
    assert set(ev) >= REQUIRED_LEMMA2_KEYS
    lam = np.array(ev["lambda"])
    assert lam.shape == (len(C) + 1,) and np.all(lam > 0)
    D = lemma2_matrix(lam, C)
    eig = np.linalg.eigvalsh(D)
    assert np.all(eig > 0)
    assert res.margin == pytest.approx(eig[0], rel=1e-12)
    assert ev["min_eigenvalue"] == res.margin
    cert = ev["certificate"]
    assert cert["method"] == "exact rational Gaussian elimination"
    assert cert["min_pivot"] > 0 and len(cert["pivots"]) == len(C) + 1
    schur = Fraction(lam[-1]) - sum(Fraction(c) ** 2 / Fraction(x) for c, x in zip(C, lam[:-1]))
    assert cert["schur_complement"] == float(schur) and schur > 0
    assert ev["status"] == cp.OPTIMAL
    assert ev["solver"] == "CLARABEL" and ev["solver_version"] == clarabel.__version__
    # the direct Clarabel formulation by default: cvxpy not used, its version not reported
    assert ev["modeller"] == "clarabel (direct)" and ev["cvxpy_version"] is None
    _json_ok(res)
    cv = check_lemma2(C, subsystem=1, modeller="cvxpy").evidence
    assert cv["modeller"] == "cvxpy" and cv["cvxpy_version"] == cp.__version__
    assert cv["lambda"] == ev["lambda"] and cv["status"] == ev["status"]


def test_lemma2_large_coefficients_scaled_exactly():
    C = [1e4, 2e4, 1.0]
    sol = solve_lemma2(C)
    assert sol.status == cp.OPTIMAL and sol.scale == 2.0**15
    ok, info = certify_pd_exact(lemma2_matrix(sol.lam, C))
    assert ok and info["min_pivot"] > 0
    assert check_lemma2(C).verdict is Verdict.PASS


def test_certify_pd_exact_cases():
    ok, info = certify_pd_exact(np.array([[1.0, 1.0], [1.0, 1.0 + 2.0**-52]]))  # det = 2^-52
    assert ok and info["min_pivot"] == 2.0**-52
    ok, info = certify_pd_exact(np.array([[1.0, 1.0], [1.0, 1.0]]))  # singular
    assert not ok and info["pivots"] == [1.0, 0.0]
    ok, info = certify_pd_exact(np.array([[1.0, 0.5], [0.5 + 2.0**-50, 1.0]]))
    assert not ok and info["symmetric"] is False
    # arrow matrix with Schur complement exactly 0, then 2^-50
    assert certify_pd_exact(lemma2_matrix([1.0, 1.0, 0.5], [0.5, 0.5]))[0] is False
    ok, info = certify_pd_exact(lemma2_matrix([1.0, 1.0, 0.5 + 2.0**-50], [0.5, 0.5]))
    assert ok and info["schur_complement"] == 2.0**-50
    with pytest.raises(ValueError, match="D"):
        certify_pd_exact(np.ones((2, 3)))
    with pytest.raises(ValueError, match="D"):
        certify_pd_exact(np.array([[np.nan]]))


def _fake_solver(status, lam=(1.0, 1.0, 3.0), t=0.5, raise_error=None):
    """A replacement for lmi._solve_problem (the cvxpy modeller, ``modeller="cvxpy"``; the
    direct one's statuses: tests/test_lemma2_direct.py) that sets the variables and returns
    ``status``."""

    def fake(problem, solver):
        if raise_error is not None:
            raise cp.error.SolverError(raise_error)
        for v in problem.variables():
            if v.name() == "lam" and lam is not None:
                v.value = np.array(lam, dtype=float)
            elif v.name() == "t" and t is not None:
                v.value = t
        return status

    return fake


@pytest.mark.parametrize(
    ("status", "verdict", "reason_part"),
    [
        (cp.OPTIMAL, Verdict.PASS, "certificate exact"),
        (cp.OPTIMAL_INACCURATE, Verdict.UNDECIDED, "inaccurate, certificate holds"),
        (cp.INFEASIBLE, Verdict.UNDECIDED, "infeasible"),
        (cp.INFEASIBLE_INACCURATE, Verdict.UNDECIDED, "infeasible_inaccurate"),
        (cp.UNBOUNDED, Verdict.UNDECIDED, "unbounded"),
        (cp.UNBOUNDED_INACCURATE, Verdict.UNDECIDED, "unbounded_inaccurate"),
        (cp.USER_LIMIT, Verdict.UNDECIDED, "user limit"),
        (cp.SOLVER_ERROR, Verdict.UNDECIDED, "solver error"),
        ("infeasible_or_unbounded", Verdict.UNDECIDED, "infeasible_or_unbounded"),
        ("some_new_status", Verdict.UNDECIDED, "unknown solver status"),
    ],
)
def test_lemma2_every_status(monkeypatch, status, verdict, reason_part):
    # lam = (1, 1, 3) with C = [0.1, 1]: Schur complement 3 - 0.01 - 1 > 0, so D is PD
    monkeypatch.setattr(lmi, "_solve_problem", _fake_solver(status))
    res = check_lemma2([0.1, 1.0], modeller="cvxpy")
    assert res.verdict is verdict
    assert res.evidence["status"] == status
    assert reason_part in res.evidence["reason"]
    assert set(res.evidence) >= REQUIRED_LEMMA2_KEYS
    assert res.evidence["certificate"]["min_pivot"] > 0
    _json_ok(res)


def test_lemma2_solver_error_raised(monkeypatch):
    monkeypatch.setattr(lmi, "_solve_problem", _fake_solver(None, raise_error="Clarabel crashed"))
    res = check_lemma2([0.1, 1.0], modeller="cvxpy")
    assert res.verdict is Verdict.UNDECIDED
    assert res.evidence["status"] == "solver_error"
    assert res.evidence["error"] == "Clarabel crashed"
    assert "Clarabel crashed" in res.message
    assert res.evidence["lambda"] is None and res.margin is None


def test_lemma2_optimal_but_not_pd_is_not_pass(monkeypatch):
    # lam_2 = 0.5 < 0.1^2 + 1^2: D is indefinite although the "solver" says optimal with t = 0.4
    monkeypatch.setattr(lmi, "_solve_problem", _fake_solver(cp.OPTIMAL, lam=(1.0, 1.0, 0.5), t=0.4))
    res = check_lemma2([0.1, 1.0], modeller="cvxpy")
    assert res.verdict is Verdict.UNDECIDED
    assert res.evidence["reason"] == "solver optimal but certificate failed"
    assert res.margin < 0 and res.evidence["solver_t"] == 0.4
    assert res.evidence["certificate"]["min_pivot"] <= 0
    assert res.evidence["residuals"]["psd"] > 0


def test_lemma2_optimal_inaccurate_with_bad_point(monkeypatch):
    monkeypatch.setattr(
        lmi, "_solve_problem", _fake_solver(cp.OPTIMAL_INACCURATE, lam=(1.0, 1.0, 0.5))
    )
    res = check_lemma2([0.1, 1.0], modeller="cvxpy")
    assert res.verdict is Verdict.UNDECIDED and "certificate fails" in res.evidence["reason"]


def test_lemma2_optimal_certified_but_below_eps(monkeypatch):
    # Schur complement ~1e-9 > 0 exactly, but lambda_min(D) < eps = 1e-6
    lam = (1.0, 1.0, 1.01 + 1e-9)
    monkeypatch.setattr(lmi, "_solve_problem", _fake_solver(cp.OPTIMAL, lam=lam, t=1e-9))
    res = check_lemma2([0.1, 1.0], modeller="cvxpy")
    assert res.verdict is Verdict.UNDECIDED
    assert res.evidence["certificate"]["schur_complement"] > 0
    assert 0 < res.margin < 1e-6


def test_lemma2_optimal_without_point(monkeypatch):
    monkeypatch.setattr(lmi, "_solve_problem", _fake_solver(cp.OPTIMAL, lam=None, t=None))
    res = check_lemma2([0.1, 1.0], modeller="cvxpy")
    assert res.verdict is Verdict.UNDECIDED and res.margin is None


@pytest.mark.parametrize("C", [[-0.5, 1.0], [0.1, -1.0], [0.0, 1.0], [0.2, 1.2, 1.0]])
def test_lemma2_decides_only_D_positive_definite(C):
    # Lemma 2 holds for every real C: the Hurwitz premise is the sliding polynomial's business
    res = check_lemma2(C)
    assert res.verdict is Verdict.PASS and res.kind == "proof"
    an = res.evidence["analytic_certificate"]
    # lambda_j = 1, lambda_r = 1 + sum c_j^2: Schur complement exactly 1 (computed here)
    lam_r = 1 + sum(Fraction(repr(c)) ** 2 for c in C)
    assert an["lambda"][-1] == float(lam_r) and an["schur_complement"] == 1.0
    assert an["positive_definite"] is True
    assert "every real C" in res.evidence["finding"]


def test_lemma2_lambda_minimizes_sup_g_on_samples():
    # g_k = A_k lambda + b_k; the SDP minimizes max |g| subject to D >= 2 eps I
    rng = np.random.default_rng(3)
    A = rng.normal(size=(50, 3))
    b = rng.normal(size=50) + 5.0
    C = [0.1, 1.0]
    res = check_lemma2(C, g_affine=(A, b))
    assert res.verdict is Verdict.PASS and res.kind == "proof"
    lam = np.array(res.evidence["lambda"])
    val = res.evidence["criterion_value"]
    assert_close(val, np.max(np.abs(A @ lam + b)), rtol=1e-5, what="sup |g| at lambda")
    # independent check: no certified lambda on a coarse random search does better
    D = lambda lm: lemma2_matrix(lm, C)  # noqa: E731
    for _ in range(300):
        cand = np.exp(rng.uniform(-3, 3, size=3))
        if np.linalg.eigvalsh(D(cand))[0] > 1e-5:
            assert np.max(np.abs(A @ cand + b)) >= val * (1 - 1e-4)
    robust = check_lemma2(C)
    assert robust.evidence.get("criterion_value") is None


@pytest.mark.parametrize("bad", [[np.nan, 1.0], [np.inf], [], [[1.0]]])
def test_lemma2_rejects_bad_C(bad):
    with pytest.raises(ValueError, match="C"):
        check_lemma2(bad)


def test_lemma2_rejects_bad_eps_bound():
    with pytest.raises(ValueError, match="eps"):
        check_lemma2([0.1, 1.0], eps=10.0, bound=1.0)
    with pytest.raises(ValueError, match="bound"):
        solve_lemma2([0.1, 1.0], bound=np.inf)


def test_solve_lemma2_returns_solution_dataclass():
    sol = solve_lemma2([0.1, 1.0])
    assert isinstance(sol, Lemma2Solution)
    assert sol.status == cp.OPTIMAL and sol.solver == "CLARABEL"
    assert sol.solver_version == clarabel.__version__
    assert sol.t_min_eig > 0 and sol.solve_time > 0
    assert sol.residuals["psd"] < 1e-6 and sol.residuals["upper"] < 1e-6


# ---------------------------------------------------------------------------
# Gains (16)
# ---------------------------------------------------------------------------


def test_gains_paper_51_subsystem1_pass():
    # bound = 0.3 / (2 * 0.1) + (0.1 / 2) * ||I^-1|| = 1.5 + 0.05 = 1.55 < 1.6
    res = check_gains(0.3, 0.1, 1.0, 0.8, 1.6, subsystem=1)
    assert res.name == "gain_16" and res.verdict is Verdict.PASS and res.kind == "proof"
    assert res.evidence["k2_bound"] == pytest.approx(1.55, abs=1e-15)
    assert res.evidence["k2_margin"] == pytest.approx(0.05, abs=1e-15)
    assert res.margin == pytest.approx(0.05, abs=1e-15)  # the smallest sub-condition margin
    assert res.subsystem == 1
    _json_ok(res)


def test_gains_paper_51_subsystem2_fail():
    # bound = 0.58 / 0.6 + 0.3 / 2 = 0.96667 + 0.15 = 1.11667 > 0.6
    res = check_gains(0.58, 0.3, np.eye(81), 1.12, 0.6, subsystem=2)
    assert res.verdict is Verdict.FAIL
    assert res.evidence["k2_bound"] == pytest.approx(0.58 / 0.6 + 0.15, rel=1e-14)
    assert res.margin == pytest.approx(0.6 - (0.58 / 0.6 + 0.15), rel=1e-14)
    assert res.evidence["G_form"] == "diagonal" and res.evidence["G_size"] == 81
    failed = [s["name"] for s in res.evidence["sub_conditions"] if s["holds"] is False]
    assert failed == ["k2 > alpha/(2 beta) + (beta/2) ||G^-1||"]


def test_gains_arm_scenarios():
    # Scenario A: sub 1: 2 / 0.2 + 0.1 / 2 = 10.05 > 3 FAIL;
    #             sub 2 (G = 2I): 0.1 / 0.4 + 0.2 / 4 = 0.3 < 0.8 PASS
    r1 = check_gains(2.0, 0.1, np.eye(81), 4.0, 3.0)
    r2 = check_gains(0.1, 0.2, 2.0, 1.0, 0.8)
    assert r1.verdict is Verdict.FAIL and r1.evidence["k2_bound"] == pytest.approx(10.05)
    assert r2.verdict is Verdict.PASS and r2.evidence["k2_bound"] == pytest.approx(0.3)
    # Scenario B: k2 = (2, 1): 10.05 > 2 FAIL, 0.3 < 1 PASS
    assert check_gains(2.0, 0.1, 1.0, 10.0, 2.0).verdict is Verdict.FAIL
    assert check_gains(0.1, 0.2, 2 * np.ones(81), 5.0, 1.0).verdict is Verdict.PASS


@pytest.mark.parametrize("G", [1.0, np.ones(3), np.eye(3), np.array([1.0, 2.0, 4.0])])
def test_gains_boundary_exact_for_diagonal_G(G):
    # alpha = 1/4, beta = 1/2, lambda_min(G) = 1: bound = 1/4 + 1/4 = 1/2 exactly
    assert check_gains(0.25, 0.5, G, 1.0, 0.5).verdict is Verdict.FAIL  # equality fails
    assert check_gains(0.25, 0.5, G, 1.0, 0.5 + 1e-9).verdict is Verdict.PASS
    assert check_gains(0.25, 0.5, G, 1.0, 0.5 - 1e-9).verdict is Verdict.FAIL
    up = check_gains(0.25, 0.5, G, 1.0, float(np.nextafter(0.5, 1.0)))
    assert up.verdict is Verdict.PASS and up.kind == "proof"


def test_gains_boundary_paper_values():
    # decimals: 0.3 / 0.2 + 0.1 / 2 = 1.55 exactly; (16) is strict, so k2 = 1.55 FAILS
    k2 = 1.55
    assert check_gains(0.3, 0.1, 1.0, 0.8, k2 + 1e-9).verdict is Verdict.PASS
    assert check_gains(0.3, 0.1, 1.0, 0.8, k2 - 1e-9).verdict is Verdict.FAIL
    at = check_gains(0.3, 0.1, 1.0, 0.8, k2)
    assert at.verdict is Verdict.FAIL and at.kind == "proof"
    assert check_gains(0.3, 0.1, 1.0, 0.8, Fraction(155, 100) + Fraction(1, 10**30)).passed


def test_gains_full_G_exact_fallback():
    # G = [[2, 1], [1, 2]]: eigenvalues 1 and 3, so the bound is 1/4 + 1/4 = 1/2
    G = np.array([[2.0, 1.0], [1.0, 2.0]])
    eq = check_gains(0.25, 0.5, G, 1.0, 0.5)
    assert eq.verdict is Verdict.FAIL and eq.kind == "proof"
    assert eq.evidence["exact"]["G_minus_mu_I_min_pivot"] == 0.0
    assert check_gains(0.25, 0.5, G, 1.0, 0.5 + 1e-13).verdict is Verdict.PASS
    assert check_gains(0.25, 0.5, G, 1.0, 0.5 - 1e-13).verdict is Verdict.FAIL
    far = check_gains(0.25, 0.5, G, 1.0, 0.5 + 1e-9)
    assert far.verdict is Verdict.PASS and far.kind == "proof"
    assert far.evidence["method"].startswith("exact rational")
    # above exact_max_dim a far-from-boundary comparison is numerical
    num = check_gains(0.25, 0.5, G, 1.0, 0.5 + 1e-9, exact_max_dim=1)
    assert num.verdict is Verdict.PASS and num.kind == "numerical"
    assert num.evidence["method"] == "numpy.linalg.eigvalsh"
    # without the exact fallback the near-boundary comparison is UNDECIDED
    und = check_gains(0.25, 0.5, G, 1.0, 0.5, exact_max_dim=1)
    assert und.verdict is Verdict.UNDECIDED and "exact_max_dim" in und.message


def test_gains_ill_conditioned_G_undecided():
    Q, _ = np.linalg.qr(np.random.default_rng(1).normal(size=(3, 3)))
    G = Q @ np.diag([1.0, 1.0, 1e-14]) @ Q.T
    G = 0.5 * (G + G.T)
    res = check_gains(0.25, 0.5, G, 1.0, 1e20, exact_max_dim=1)
    assert res.verdict is Verdict.UNDECIDED and "cond" in res.message
    assert res.evidence["cond_G"] > 1e12
    # a diagonal G is exact whatever its conditioning: 1/4 + 1/(4e-14) > 1e12 -> FAIL
    assert check_gains(0.25, 0.5, [1.0, 1e-14], 1.0, 1e12).verdict is Verdict.FAIL


def test_gains_nonsymmetric_and_not_pd():
    res = check_gains(0.3, 0.1, np.array([[1.0, 0.5], [0.0, 1.0]]), 0.8, 10.0)
    assert res.verdict is Verdict.FAIL and res.evidence["asymmetry"] == 0.5
    # symmetry is exact (issue 18): a tiny asymmetry of the decimals is not symmetric
    no = check_gains(0.3, 0.1, np.array([[1.0, 0.5], [0.5 + 1e-14, 1.0]]), 0.8, 10.0)
    assert no.verdict is Verdict.FAIL and no.kind == "proof"
    ok = check_gains(0.3, 0.1, np.array([[1.0, 0.5], [0.5, 1.0]]), 0.8, 10.0)
    assert ok.verdict is Verdict.PASS and ok.kind == "proof"
    for G in (-1.0, [1.0, 0.0], np.array([[1.0, 2.0], [2.0, 1.0]])):
        r = check_gains(0.3, 0.1, G, 0.8, 10.0)
        assert r.verdict is Verdict.FAIL
        names = [s["name"] for s in r.evidence["sub_conditions"] if s["holds"] is False]
        assert names == ["G positive definite"]


@pytest.mark.parametrize(
    ("args", "failed"),
    [
        ((0.0, 0.1, 1.0, 0.8, 100.0), "alpha > 0"),
        ((0.3, 0.0, 1.0, 0.8, 100.0), "0 < beta < 1"),
        ((0.3, 1.0, 1.0, 0.8, 100.0), "0 < beta < 1"),
        ((0.3, 0.1, 1.0, 0.0, 100.0), "k1 > 0"),
    ],
)
def test_gains_each_subcondition_fails(args, failed):
    res = check_gains(*args)
    assert res.verdict is Verdict.FAIL
    names = [s["name"] for s in res.evidence["sub_conditions"] if s["holds"] is False]
    assert failed in names
    assert res.margin <= 0


def test_gains_scaling_G_changes_bound_as_predicted():
    for s in (0.5, 2.0, 10.0):
        res = check_gains(0.3, 0.1, s * np.eye(4), 0.8, 5.0)
        assert res.evidence["k2_bound"] == pytest.approx(1.5 + 0.05 / s, rel=1e-15)
        assert res.evidence["norm_G_inv"] == pytest.approx(1 / s)


@pytest.mark.parametrize("name", ["alpha", "beta", "k1", "k2"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_gains_nonfinite_scalars(name, bad):
    kw = {"alpha": 0.3, "beta": 0.1, "G": 1.0, "k1": 0.8, "k2": 1.6}
    kw[name] = bad
    with pytest.raises(ValueError, match=name):
        check_gains(**kw)


@pytest.mark.parametrize(
    "G", [np.nan, [1.0, np.inf], np.ones((2, 3)), np.ones((2, 2, 2)), np.zeros((0, 0)), "I"]
)
def test_gains_bad_G(G):
    with pytest.raises(ValueError, match="G"):
        check_gains(0.3, 0.1, G, 0.8, 1.6)


def test_synthesize_sdp_small_M():
    out = synthesize_gains(0.3, 0.1, 9)
    assert out["available"] and out["method"] == "sdp" and out["status"] == cp.OPTIMAL
    assert out["sdp_lambda_min"] == pytest.approx(1.0, rel=1e-6)
    assert out["G_suggested"] == {"form": "scaled_identity", "scale": 1.0, "size": 9}
    assert out["k2_min"] == pytest.approx(1.55)
    b = out["beta_opt"]
    assert b == pytest.approx(np.sqrt(0.3)) and not out["beta_opt_clipped"]
    assert out["k2_min_at_beta_opt"] == pytest.approx(np.sqrt(0.3))  # sqrt(alpha ||G^-1||)

    def f(x):
        return 0.3 / (2 * x) + x / 2

    assert f(b) < f(b - 0.01) and f(b) < f(b + 0.01)
    # the suggested gains satisfy (16)
    chk = check_gains(0.3, 0.1, np.eye(9), out["k1_suggested"], out["k2_suggested"])
    assert chk.verdict is Verdict.PASS
    chk = check_gains(0.3, b, 1.0, out["k1_suggested"], out["k2_suggested_at_beta_opt"])
    assert chk.verdict is Verdict.PASS


def test_synthesize_large_M_is_analytic(monkeypatch):
    def boom(problem, solver):
        raise AssertionError("no SDP for M = 6561")

    monkeypatch.setattr(gains, "_solve_problem", boom)
    out = synthesize_gains(0.1, 0.2, 6561, G=2.0, k1=5.0)
    assert out["available"] and out["method"] == "analytic"
    assert out["g_max"] == 2.0 and out["norm_G_inv"] == 0.5
    assert out["k2_min"] == pytest.approx(0.1 / 0.4 + 0.2 * 0.5 / 2)
    assert out["k2_min_user_G"] == pytest.approx(0.3)
    assert out["k1_suggested"] == pytest.approx(5e-3)


def test_synthesize_beta_clipped():
    out = synthesize_gains(2.0, 0.1, 100)  # beta* = sqrt(2 * 1) > 1
    assert out["beta_opt_clipped"] and out["beta_opt"] == 0.999


@pytest.mark.parametrize("status", [cp.OPTIMAL_INACCURATE, cp.INFEASIBLE, cp.USER_LIMIT, "weird"])
def test_synthesize_nonoptimal_status_unavailable(monkeypatch, status):
    monkeypatch.setattr(gains, "_solve_problem", lambda problem, solver: status)
    out = synthesize_gains(0.3, 0.1, 4)
    assert out["available"] is False and out["status"] == status
    assert out["k2_min"] is None and status in out["reason"]


def test_synthesize_solver_error(monkeypatch):
    def err(problem, solver):
        raise cp.error.SolverError("boom")

    monkeypatch.setattr(gains, "_solve_problem", err)
    out = synthesize_gains(0.3, 0.1, 4)
    assert out["available"] is False and out["status"] == "solver_error" and out["error"] == "boom"


def test_synthesize_rejects_bad_input():
    with pytest.raises(ValueError, match="M"):
        synthesize_gains(0.3, 0.1, 0)
    with pytest.raises(ValueError, match="beta"):
        synthesize_gains(0.3, 1.0, 4)
    with pytest.raises(ValueError, match="G"):
        synthesize_gains(0.3, 0.1, 4, G=np.eye(3))


def test_gains_singular_full_G():
    # [[1, 1], [1, 1]] is PSD but singular: eigvalsh gives ~0, the exact pivots give 0 -> FAIL
    res = check_gains(0.25, 0.5, np.array([[1.0, 1.0], [1.0, 1.0]]), 1.0, 1e3)
    assert res.verdict is Verdict.FAIL and res.kind == "proof"
    assert res.evidence["exact"]["G_min_pivot"] == 0.0
    # too large for the exact re-check: UNDECIDED, not a guess
    res = check_gains(0.25, 0.5, np.ones((40, 40)), 1.0, 1e3, exact_max_dim=32)
    assert res.verdict is Verdict.UNDECIDED and "lambda_min(G)" in res.message
    # within exact_max_dim (default 128) it is decided exactly
    res = check_gains(0.25, 0.5, np.ones((40, 40)), 1.0, 1e3)
    assert res.verdict is Verdict.FAIL and res.kind == "proof"
