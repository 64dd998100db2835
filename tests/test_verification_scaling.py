"""Verdicts are invariant under rescalings that leave each condition unchanged.

* Schur stability of c_r z^{r-1} + ... + c_1 (equations.md §3) depends only on
  the roots, which do not change when C is multiplied by s > 0.
* Lemma 2 (§5): D(lambda; s C) = s D(lambda / s; C), so a feasible lambda for C
  gives one for s C.
* The gain inequality (16) (§6): scaling alpha, k1, k2 by s and G by 1/s scales
  both sides of ``k2 > alpha/(2 beta) + beta ||G^-1|| / 2`` by s.
"""

from __future__ import annotations

import pytest

from verification.gains import check_gains
from verification.lmi import check_lemma2
from verification.polynomials import check_sliding_polynomial
from verification.result import Verdict

SCALES = (1e-6, 1e-3, 0.37, 3.0, 1e3, 1e6)

# (C, expected verdict): the paper's C_1 and C_2 (Sec. 5.1, 5.2) are Schur;
# [2, 1] has its root at -2, outside the unit circle.
POLYS = [((0.1, 1.0), Verdict.PASS), ((0.05, 1.0), Verdict.PASS),
         ((0.2, 1.0), Verdict.PASS), ((2.0, 1.0), Verdict.FAIL),
         ((0.06, 0.5, 1.0), Verdict.PASS), ((1.0, 3.0, 1.0), Verdict.FAIL)]


@pytest.mark.parametrize("C, expected", POLYS)
@pytest.mark.parametrize("s", SCALES)
def test_sliding_polynomial_verdict_invariant_under_scaling(C, expected, s):
    base = check_sliding_polynomial(C)
    scaled = check_sliding_polynomial([s * c for c in C])
    assert base.verdict is expected
    assert scaled.verdict is expected
    assert scaled.margin == pytest.approx(base.margin, rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("C", [(0.1, 1.0), (0.05, 1.0), (0.06, 0.5, 1.0)])
@pytest.mark.parametrize("s", (1e-3, 0.37, 3.0, 1e3))
def test_lemma2_verdict_invariant_under_scaling(C, s):
    res = check_lemma2([s * c for c in C])
    assert res.verdict is Verdict.PASS, res.message
    assert all(v > 0 for v in res.evidence["lambda"])


# (alpha, beta, g, k1, k2, expected): bound = alpha/(2 beta) + beta/(2 g)
GAINS = [(0.3, 0.1, 1.0, 0.8, 1.6, Verdict.PASS),     # paper Sec. 5.1, subsystem 1: 1.55
         (0.58, 0.3, 1.0, 1.12, 0.6, Verdict.FAIL),   # paper Sec. 5.1, subsystem 2: 1.1167
         (2.0, 0.1, 1.0, 4.0, 3.0, Verdict.FAIL),     # paper Sec. 5.2 A, joint 1: 10.05
         (0.1, 0.2, 2.0, 1.0, 0.8, Verdict.PASS)]     # paper Sec. 5.2 A, joint 2: 0.3


@pytest.mark.parametrize("alpha, beta, g, k1, k2, expected", GAINS)
@pytest.mark.parametrize("s", (0.125, 0.37, 4.0, 1e3))
def test_gain_verdict_invariant_under_joint_scaling(alpha, beta, g, k1, k2, expected, s):
    base = check_gains(alpha, beta, g, k1, k2)
    scaled = check_gains(s * alpha, beta, g / s, s * k1, s * k2)
    assert base.verdict is expected
    assert scaled.verdict is expected
    assert scaled.evidence["k2_bound"] == pytest.approx(s * base.evidence["k2_bound"], rel=1e-12)
