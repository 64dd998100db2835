"""Lemma 2's SDPs formulated directly for Clarabel (``modeller="clarabel"``, the default, no
cvxpy import) against the cvxpy formulation (``modeller="cvxpy"``), an independent
cross-check: the same problems, the same statuses, the same lambdas within solver
tolerance, the same verdicts and exact certificates.

The known answer (:func:`test_robust_criterion_known_answer`): the robust criterion is
``max t s.t. D(lambda_hat) - t I >> 0, eps <= lambda_hat <= bound`` on ``C_hat = C / s``.
``lambda_min(D)`` is non-decreasing in every diagonal entry (Weyl: ``D + d e_j e_j' >= D``
for ``d >= 0``), so ``lambda_hat = bound (1, ..., 1)`` is optimal, and then
``D = bound I + K`` with ``K`` the arrow of ``C_hat``, whose eigenvalues are ``0`` (``r - 1``
times) and ``+-||C_hat||``: ``t = bound - ||C_hat||``. For r = 1 this is the 2 x 2 case
``lambda_min([[l0, c], [c, l1]]) = (l0 + l1) / 2 - sqrt(((l0 - l1) / 2)^2 + c^2)``, whose
partial derivatives ``1/2 -+ (l0 - l1) / (4 sqrt(...))`` are positive for ``c != 0``: the
optimum is unique, ``l0 = l1 = bound`` (default ``bound = 1 + r = 2``), ``t = 2 - |c_hat|``;
in the units of C (``lambda = s lambda_hat``, ``t = s t_hat``): ``lambda = (2 s, 2 s)``,
``t = 2 s - |c|``. With every ``c_j != 0`` the minimizing eigenvector has no zero
entry, so the optimum is unique for every r (used on random C).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import clarabel
import numpy as np
import pytest
from conftest import EXAMPLES_DIR

from verification import lmi
from verification.lmi import (
    CLARABEL_STATUS_MAP,
    MODELLERS,
    STATUS,
    check_lemma2,
    clarabel_status,
    solve_lemma2,
)
from verification.result import Verdict

REPO = Path(__file__).resolve().parent.parent

#: Relative agreement of the two modellers' points (Clarabel's default tolerances are 1e-8).
RTOL = 1e-6


def _clarabel_names() -> list[str]:
    return sorted(n for n in dir(clarabel.SolverStatus) if not n.startswith("_"))


def test_status_strings_are_cvxpys():
    import cvxpy.settings as s

    for name, value in STATUS.items():
        assert getattr(s, name) == value, name
    assert list(lmi._SOLUTION_PRESENT) == list(s.SOLUTION_PRESENT)


@pytest.mark.parametrize("name", _clarabel_names())
def test_every_clarabel_status_maps_as_cvxpy_maps_it(name):
    from cvxpy.reductions.solvers.conic_solvers.clarabel_conif import CLARABEL

    status = getattr(clarabel.SolverStatus, name)
    assert str(status) == name                      # what _clarabel_solve reports
    assert name in CLARABEL_STATUS_MAP              # every status is mapped by name
    # cvxpy: status_map.get(str(solution.status), SOLVER_ERROR)
    assert clarabel_status(name) == CLARABEL.STATUS_MAP.get(name, STATUS["SOLVER_ERROR"])


def test_unknown_clarabel_status_is_a_solver_error():
    assert clarabel_status("SomeFutureStatus") == STATUS["SOLVER_ERROR"]


def _fake_clarabel(name: str, x=(0.5, 1.0, 1.0, 3.0)):
    """A replacement for lmi._clarabel_solve returning the Clarabel status ``name`` and the
    point ``x = [t_hat, lambda_hat]`` (cvxpy's variable order, :func:`lmi._direct_data`)."""

    def fake(P, q, A, b, cones):
        return name, None if x is None else np.array(x, dtype=float), 7

    return fake


@pytest.mark.parametrize("name", _clarabel_names())
def test_every_clarabel_status_gives_the_verdict_of_its_cvxpy_status(monkeypatch, name):
    # lam = (1, 1, 3) with C = [0.1, 1]: Schur complement 3 - 0.01 - 1 > 0, so D is PD
    monkeypatch.setattr(lmi, "_clarabel_solve", _fake_clarabel(name))
    res = check_lemma2([0.1, 1.0])
    status = clarabel_status(name)
    ev = res.evidence
    assert ev["status"] == status and ev["modeller"] == MODELLERS["clarabel"]
    # only Solved is a PASS: an inaccurate solve never is
    assert (res.verdict is Verdict.PASS) == (name == "Solved")
    if status in lmi._SOLUTION_PRESENT:
        assert ev["lambda"] == [1.0, 1.0, 3.0] and ev["residuals"]["num_iters"] == 7
        assert ev["certificate"]["min_pivot"] > 0
    else:                                           # as cvxpy: no point then
        assert ev["lambda"] is None and res.margin is None
    if status == STATUS["SOLVER_ERROR"]:
        assert name in ev["error"] and name in res.message


def test_clarabel_raising_is_a_solver_error(monkeypatch):
    def boom(*args):
        raise RuntimeError("Clarabel panicked")

    monkeypatch.setattr(lmi, "_clarabel_solve", boom)
    res = check_lemma2([0.1, 1.0])
    assert res.verdict is Verdict.UNDECIDED and res.evidence["status"] == "solver_error"
    assert "Clarabel panicked" in res.evidence["error"]


def test_solved_but_indefinite_point_is_not_a_pass(monkeypatch):
    # lam_2 = 0.5 < 0.1^2 + 1^2: D indefinite although "Solved"; the solver is never trusted
    monkeypatch.setattr(lmi, "_clarabel_solve", _fake_clarabel("Solved", (0.4, 1.0, 1.0, 0.5)))
    res = check_lemma2([0.1, 1.0])
    assert res.verdict is Verdict.UNDECIDED
    assert res.evidence["reason"] == "solver optimal but certificate failed"


@pytest.mark.parametrize("c", [0.5, -0.3, 0.75, 1e3, -7.0, 0.0])
def test_robust_criterion_known_answer(c):
    # module docstring: lambda = (2 s, 2 s), t = 2 s - |c| (r = 1, bound = 2)
    sol = solve_lemma2([c])
    s = lmi._power_of_two_scale(np.array([c]))
    assert sol.status == "optimal" and sol.scale == s
    np.testing.assert_allclose(sol.lam, [2 * s, 2 * s], rtol=1e-7)
    assert sol.t_min_eig == pytest.approx(2 * s - abs(c), rel=1e-7, abs=1e-8 * s)


@pytest.mark.parametrize("r", [2, 3, 4])
def test_robust_criterion_known_answer_any_r(r):
    rng = np.random.default_rng(100 + r)
    C = rng.uniform(0.2, 2.0, size=r) * rng.choice([-1, 1], size=r)
    sol = solve_lemma2(C)
    s = sol.scale
    np.testing.assert_allclose(sol.lam, np.full(r + 1, (1 + r) * s), rtol=1e-7)
    assert sol.t_min_eig == pytest.approx((1 + r) * s - np.linalg.norm(C), rel=1e-7)


def _random_case(seed: int):
    rng = np.random.default_rng(seed)
    r = 1 + seed % 4
    C = rng.uniform(0.05, 3.0, size=r) * rng.choice([-1, 1], size=r) * 10.0 ** rng.integers(-2, 3)
    g = None
    if seed % 2:
        n = int(rng.integers(5, 80))
        g = (rng.normal(size=(n, r + 1)) * 10.0 ** rng.integers(-2, 2),
             rng.normal(size=n) + rng.uniform(-3, 6))
    return C, g


def _same_solution(C, g, eps: float = 1e-6) -> None:
    a = solve_lemma2(C, eps=eps, g_affine=g)
    b = solve_lemma2(C, eps=eps, g_affine=g, modeller="cvxpy")
    assert a.modeller == "clarabel (direct)" and b.modeller == "cvxpy"
    assert a.status == b.status == "optimal"
    assert a.scale == b.scale and a.criterion == b.criterion
    assert a.t_min_eig == pytest.approx(b.t_min_eig, rel=RTOL, abs=1e-9 * a.scale)
    # the same Clarabel data (test_direct_data_is_cvxpys), so the same point; within solver
    # tolerance is what is asserted (the sup |g| minimizer need not even be unique)
    np.testing.assert_allclose(a.lam, b.lam, rtol=RTOL)
    assert a.residuals.keys() == b.residuals.keys()
    ra = check_lemma2(C, eps=eps, g_affine=g)
    rb = check_lemma2(C, eps=eps, g_affine=g, modeller="cvxpy")
    assert ra.verdict is rb.verdict and ra.kind == rb.kind
    assert ra.evidence["reason"] == rb.evidence["reason"]
    assert ra.evidence["certificate"] == rb.evidence["certificate"]     # the exact outcome
    assert ra.evidence["certificate"]["min_pivot"] > 0
    assert ra.evidence["cvxpy_version"] is None and rb.evidence["cvxpy_version"]
    assert set(ra.evidence) == set(rb.evidence)


@pytest.mark.parametrize("seed", range(24))
def test_direct_agrees_with_cvxpy_on_random_C(seed):
    C, g = _random_case(seed)
    _same_solution(C, g)
    if g is not None:       # t is sup |g| at lambda (well scaled samples)
        sol = solve_lemma2(C, g_affine=g)
        A, b = (np.asarray(v, dtype=float) for v in g)
        assert np.max(np.abs(A @ sol.lam + b)) == pytest.approx(sol.t_min_eig, rel=RTOL)


def _example_calls():
    """The Lemma 2 inputs of every committed example, as :func:`verification.verify` makes them."""
    import fsmc_sym
    from fsmc_sym.model.loop import simulate
    from verification import _omega_samples
    from verification._exact import subsystem_exact
    from verification.approximation import g_affine_for_lemma2

    out = []
    for path in sorted(EXAMPLES_DIR.glob("*.toml")):
        try:
            design = fsmc_sym.load_design(path)
        except Exception:           # an example that needs a plant module or a campaign file
            continue
        smp = _omega_samples(design, simulate(design))
        for i in range(1, design.m + 1):
            g = g_affine_for_lemma2(smp[i - 1]) if smp is not None else None
            out.append((f"{path.stem}[{i}]", subsystem_exact(design, i)["C"],
                        design.verification.lemma2_eps, g))
    return out


@pytest.mark.slow
def test_direct_agrees_with_cvxpy_on_the_examples():
    calls = _example_calls()
    assert len(calls) >= 10
    for _name, C, eps, g in calls:
        _same_solution([float(c) for c in C], g, eps)
        if g is not None:
            _same_solution([float(c) for c in C], None, eps)


def test_direct_agrees_with_cvxpy_on_the_paper_example():
    import fsmc_sym
    from fsmc_sym.model.loop import simulate
    from verification import _omega_samples
    from verification._exact import subsystem_exact
    from verification.approximation import g_affine_for_lemma2

    design = fsmc_sym.load_design(EXAMPLES_DIR / "paper_numerical.toml")
    smp = _omega_samples(design, simulate(design))
    assert smp is not None
    for i in range(1, design.m + 1):
        C = [float(c) for c in subsystem_exact(design, i)["C"]]
        _same_solution(C, g_affine_for_lemma2(smp[i - 1]), design.verification.lemma2_eps)
        _same_solution(C, None, design.verification.lemma2_eps)


@pytest.mark.parametrize("seed", range(8))
def test_direct_data_is_cvxpys(seed):
    # the direct formulation is cvxpy's, entry for entry: same A, b, q and cones
    import cvxpy as cp

    C, g = _random_case(seed)
    c = np.asarray(C, dtype=float)
    bound = float(1 + c.size)
    sdp = lmi._lemma2_problem(c, 1e-6, bound, g)
    data = sdp.problem.get_problem_data(cp.CLARABEL)[0]
    scaling, (P, q, A, b, cones) = lmi._direct_data(c, 1e-6, bound, g)
    np.testing.assert_array_equal(A.toarray(), data["A"].toarray())
    np.testing.assert_array_equal(b, data["b"])
    np.testing.assert_array_equal(q, data["c"])
    dims = data["dims"]
    n_psd = (c.size + 1) * (c.size + 2) // 2
    assert (dims.zero, dims.nonneg, list(dims.psd)) == (0, b.size - n_psd, [c.size + 1])
    assert [type(k).__name__ for k in cones] == ["NonnegativeConeT", "PSDTriangleConeT"]
    assert P.nnz == 0 and scaling.scale == sdp.scaling.scale


def test_svec_is_clarabels_upper_triangle_by_columns():
    # the PSD rows of D - t I for r = 2 read back as a matrix: entry (i, j) of D at
    # svec index j (j + 1) / 2 + i, off-diagonals times sqrt(2)
    c_hat = np.array([0.25, -0.5])
    A, b = lmi._psd_rows(c_hat, 0.0, 1.0)
    x = np.array([0.5, 1.0, 2.0, 3.0])                 # [t, lambda]
    v = b - A @ x
    expect = np.array([[0.5, 0.0, 0.25], [0.0, 1.5, -0.5], [0.25, -0.5, 2.5]])
    for j in range(3):
        for i in range(j + 1):
            k = j * (j + 1) // 2 + i
            assert v[k] == pytest.approx(expect[i, j] * (1.0 if i == j else math.sqrt(2.0)))


def test_bad_modeller_and_solver():
    with pytest.raises(ValueError, match="modeller"):
        solve_lemma2([0.1, 1.0], modeller="mosek")
    with pytest.raises(ValueError, match="modeller"):
        check_lemma2([0.1, 1.0], modeller="")
    with pytest.raises(ValueError, match="CLARABEL"):
        solve_lemma2([0.1, 1.0], solver="SCS")


_NO_CVXPY = r'''
import json, sys
from verification.lmi import check_lemma2
import verification
res = check_lemma2([0.1, 1.0], g_affine=([[1.0, 0.5, 0.2], [0.3, -1.0, 0.1]], [2.0, 1.0]))
v = verification.tool_versions()
print(json.dumps({"cvxpy": "cvxpy" in sys.modules, "verdict": res.verdict.value,
                  "modeller": res.evidence["modeller"], "versions": v}))
'''


def test_direct_path_and_tool_versions_import_no_cvxpy():
    p = subprocess.run([sys.executable, "-c", _NO_CVXPY], cwd=REPO, capture_output=True,
                       text=True, timeout=300, check=True)
    out = json.loads(p.stdout)
    assert out["cvxpy"] is False and out["verdict"] == "PASS"
    assert out["modeller"] == "clarabel (direct)"
    assert "cvxpy" not in out["versions"] and out["versions"]["clarabel"] == clarabel.__version__


def test_tool_versions_report_cvxpy_once_imported():
    import cvxpy

    import verification

    assert verification.tool_versions()["cvxpy"] == cvxpy.__version__
