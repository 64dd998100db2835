"""The dynamic fuzzy logic system: memberships, basis (10), adaptive law (17).

Every CasADi graph of :mod:`fsmc_sym.blocks.fuzzy` is evaluated (as SX and as MX) on
random inputs and compared, to 1e-12 relative, with the plain-numpy oracle
``tests/numpy_reference.py`` written from equations.md sections 4 and 7.
Known-answer cases are computed by hand in the comments.
"""

from __future__ import annotations

import itertools
import math

import casadi as ca
import numpy as np
import numpy_reference as npref
import pytest
from conftest import assert_close

from fsmc_sym.blocks.fuzzy import dfls_update, fuzzy_basis, memberships

GRAPHS = {"sx": ca.SX, "mx": ca.MX}
KINDS = ("gaussian", "triangular")


def _membership_fn(sym, phi: float, sigma: float, kind: str) -> ca.Function:
    x = sym.sym("x")
    return ca.Function("mu", [x], [memberships(x, phi, sigma, kind)])


def _basis_fn(sym, phi, sigma, kind: str) -> ca.Function:
    x = sym.sym("x", len(phi))
    return ca.Function("p", [x], [fuzzy_basis(x, list(phi), list(sigma), kind)])


def _eval_points(F: ca.Function, pts: np.ndarray) -> np.ndarray:
    """Evaluate a one-input Function at each column of ``pts`` (or each scalar)."""
    pts = np.atleast_2d(pts)
    return np.array(F.map(pts.shape[1])(pts)).T


def _test_points(rng: np.random.Generator, phi: float) -> np.ndarray:
    """Random points inside and outside [-phi, phi], plus the breakpoints and extremes."""
    special = np.array([-phi, -phi / 2, 0.0, phi / 2, phi, -3 * phi, 3 * phi,
                        np.nextafter(-phi, 0), np.nextafter(phi, 0), np.nextafter(0, 1),
                        np.nextafter(0, -1), -1e300, 1e300])
    return np.concatenate([rng.uniform(-3 * phi, 3 * phi, 400), special])


# ---------------------------------------------------------------------------
# Memberships (equations.md section 4)
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("graph", sorted(GRAPHS))
@pytest.mark.parametrize("kind", KINDS)
def test_memberships_match_numpy(kind, graph):
    rng = np.random.default_rng(1)
    for phi, sigma in ((1.0, 0.5), (0.37, 0.9), (2.5, 0.2)):
        F = _membership_fn(GRAPHS[graph], phi, sigma, kind)
        pts = _test_points(rng, phi)
        got = _eval_points(F, pts)
        want = np.array([npref.memberships(v, phi, sigma, kind) for v in pts])
        assert_close(got, want, what=f"{kind} memberships (phi={phi}, sigma={sigma})")


def test_gaussian_membership_known_values():
    # equations.md section 4: mu_c(x) = exp(-0.5 ((x - c)/sigma)^2), centers -phi, 0, phi.
    # x = 0.5, phi = 1, sigma = 0.5: (x+1)/sigma = 3 -> exp(-4.5); x/sigma = 1 -> exp(-0.5);
    # (x-1)/sigma = -1 -> exp(-0.5).
    F = _membership_fn(ca.SX, 1.0, 0.5, "gaussian")
    assert_close(np.array(F(0.5)).ravel(), [math.exp(-4.5), math.exp(-0.5), math.exp(-0.5)],
                 rtol=1e-15, atol=0, what="gaussian grades at x=0.5")


def test_triangular_membership_known_values():
    # equations.md section 4 / Fig. 1, phi = 2: N is 1 for x <= -2 and falls linearly to 0 at
    # x = 0; Z is the triangle (-2, 0, 2); P mirrors N.
    #   x = -5 -> (1, 0, 0);   x = -2 -> (1, 0, 0);   x = -1 -> (1/2, 1/2, 0)
    #   x =  0 -> (0, 1, 0);   x = 0.5 -> (0, 3/4, 1/4);   x = 2 -> (0, 0, 1);  x = 7 -> (0, 0, 1)
    F = _membership_fn(ca.SX, 2.0, 1.0, "triangular")
    cases = {-5.0: (1, 0, 0), -2.0: (1, 0, 0), -1.0: (0.5, 0.5, 0), 0.0: (0, 1, 0),
             0.5: (0, 0.75, 0.25), 2.0: (0, 0, 1), 7.0: (0, 0, 1)}
    for x, want in cases.items():
        assert_close(np.array(F(x)).ravel(), want, rtol=0, atol=1e-15, what=f"grades at x={x}")


@pytest.mark.parametrize("graph", sorted(GRAPHS))
def test_triangular_partition_of_unity(graph):
    # Property of the triangular sets (equations.md section 4): mu_N + mu_Z + mu_P = 1
    # everywhere, each grade in [0, 1] -- inside, outside [-phi, phi], at the breakpoints,
    # at +-inf.
    rng = np.random.default_rng(2)
    for phi in (1.0, 0.3, 4.0):
        F = _membership_fn(GRAPHS[graph], phi, phi / 2, "triangular")
        pts = np.concatenate([_test_points(rng, phi), rng.uniform(-50, 50, 300),
                              [-np.inf, np.inf]])
        mu = _eval_points(F, pts)
        assert np.all((mu >= 0) & (mu <= 1)), f"grade outside [0, 1] for phi={phi}"
        assert_close(mu.sum(axis=1), np.ones(len(pts)), rtol=0, atol=2e-16,
                     what=f"mu_N + mu_Z + mu_P (phi={phi})")


# ---------------------------------------------------------------------------
# Basis (10): Kronecker form against the direct formula, rule order, sum = 1
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("graph", sorted(GRAPHS))
@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_kron_basis_matches_direct_formula(n, kind, graph):
    # fsmc_sym computes p = kron_j(mu_j / sum mu_j); the oracle evaluates (10) directly:
    # prod_j mu_{l_j}(x_j) / sum over all 3^n rules of the same product.
    rng = np.random.default_rng(10 + n)
    phi = rng.uniform(0.3, 2.0, n)
    sigma = rng.uniform(0.2, 1.5, n)
    F = _basis_fn(GRAPHS[graph], phi, sigma, kind)
    X = rng.uniform(-2.5, 2.5, (n, 40)) * phi[:, None]
    X[:, 0] = phi          # breakpoints
    X[:, 1] = -phi
    X[:, 2] = 0.0
    got = _eval_points(F, X)
    want = np.array([npref.basis_direct(X[:, c], phi, sigma, kind) for c in range(X.shape[1])])
    assert got.shape == (X.shape[1], 3 ** n)
    assert_close(got, want, what=f"basis (10), n={n}, {kind}")


@pytest.mark.parametrize("kind", KINDS)
def test_numpy_oracle_kron_equals_direct(kind):
    # Self-check of the oracle: numpy's kron of normalised grades equals the direct (10).
    rng = np.random.default_rng(3)
    for n in (1, 2, 3):
        phi, sigma = rng.uniform(0.5, 2, n), rng.uniform(0.3, 1, n)
        for _ in range(20):
            x = rng.uniform(-3, 3, n)
            assert_close(npref.basis_kron(x, phi, sigma, kind),
                         npref.basis_direct(x, phi, sigma, kind), what="oracle kron vs direct")


def test_basis_rule_order_input_one_slowest():
    # Rule order of equations.md section 4: itertools.product(range(3), repeat=n), sets
    # (N, Z, P) = (0, 1, 2), input 1 slowest. With triangular sets, x_j = -phi, 0, +phi
    # selects exactly one set per input, so p is the unit vector of that rule:
    #   n=2, x = (-1, +1)     -> rule (0, 2)    -> index 0*3 + 2 = 2
    #   n=2, x = (+1, 0)      -> rule (2, 1)    -> index 2*3 + 1 = 7
    #   n=3, x = (0, -1, +1)  -> rule (1, 0, 2) -> index 1*9 + 0*3 + 2 = 11
    #   n=3, x = (+1, +1, -1) -> rule (2, 2, 0) -> index 2*9 + 2*3 + 0 = 24
    cases = [((-1.0, 1.0), 2), ((1.0, 0.0), 7), ((0.0, -1.0, 1.0), 11), ((1.0, 1.0, -1.0), 24)]
    for x, index in cases:
        n = len(x)
        for graph in GRAPHS.values():
            F = _basis_fn(graph, [1.0] * n, [0.5] * n, "triangular")
            p = np.array(F(x)).ravel()
            want = np.zeros(3 ** n)
            want[index] = 1.0
            assert_close(p, want, rtol=0, atol=1e-15, what=f"basis at x={x}")
            rules = list(itertools.product(range(3), repeat=n))
            assert rules[index] == tuple(int(v) + 1 for v in x)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("n", [1, 2, 4])
def test_basis_sums_to_one(n, kind):
    rng = np.random.default_rng(20 + n)
    phi, sigma = np.ones(n), 0.5 * np.ones(n)
    F = _basis_fn(ca.SX, phi, sigma, kind)
    X = rng.uniform(-4, 4, (n, 200))
    P = _eval_points(F, X)
    assert np.all(P >= 0)
    assert_close(P.sum(axis=1), np.ones(X.shape[1]), rtol=0, atol=1e-14,
                 what=f"sum of the basis, n={n}")


@pytest.mark.parametrize("graph", sorted(GRAPHS))
def test_gaussian_basis_finite_far_outside_the_partition(graph):
    # (10) is a quotient of strictly positive Gaussians, finite for every finite x, and for
    # x_1 -> +inf it tends to the rule set of "P" for input 1: p -> kron((0, 0, 1), q_2).
    # With phi = 1, sigma = 0.5, at x_1 = 25 each grade exp(-0.5 ((25 - c)/0.5)^2) is below
    # exp(-1152) and underflows to 0 in double precision; the normalised grades must not
    # become 0/0 = NaN (that would make a merely large state look "non-finite").
    F = _basis_fn(GRAPHS[graph], [1.0, 1.0], [0.5, 0.5], "gaussian")
    for x in ((25.0, 0.3), (-40.0, 2.0), (0.1, 1e3)):
        p = np.array(F(x)).ravel()
        assert np.all(np.isfinite(p)), f"basis at x={x} is not finite: {p}"
        assert_close(p, npref.basis_direct(x, [1.0, 1.0], [0.5, 0.5]), what=f"basis at {x}")
        assert_close(p.sum(), 1.0, rtol=0, atol=1e-14, what="sum of the basis")


@pytest.mark.parametrize("kind", KINDS)
def test_basis_propagates_nan(kind):
    # A NaN state must give a NaN basis (so a diverged run is detected, not masked).
    F = _basis_fn(ca.SX, [1.0, 1.0], [0.5, 0.5], kind)
    p = np.array(F([np.nan, 0.2])).ravel()
    assert np.all(np.isnan(p))


# ---------------------------------------------------------------------------
# Adaptive law (17), dfls_substeps = 1 and > 1 (equations.md section 7)
# ---------------------------------------------------------------------------

def _dfls_fn(sym, M: int, *, alpha, beta, bbar, ginv, substeps) -> ca.Function:
    th, g, p, S = sym.sym("th", M), sym.sym("g"), sym.sym("p", M), sym.sym("S")
    th_n, g_n = dfls_update(th, g, p, S, alpha=alpha, beta=beta, bbar=bbar, ginv=ginv,
                            substeps=substeps)
    return ca.Function("dfls", [th, g, p, S], [th_n, g_n])


def _random_spd(rng: np.random.Generator, M: int) -> np.ndarray:
    A = rng.normal(size=(M, M))
    return A @ A.T / M + 0.5 * np.eye(M)


@pytest.mark.parametrize("graph", sorted(GRAPHS))
@pytest.mark.parametrize("G_kind", ["scalar", "diagonal", "full"])
@pytest.mark.parametrize("substeps", [1, 2, 10])
def test_adaptive_law_matches_naive_loop(substeps, G_kind, graph):
    # fsmc_sym evaluates the substeps in closed form; the oracle repeats (17) `substeps`
    # times in a loop with p and S held.
    rng = np.random.default_rng(100 + substeps)
    M = 27
    if G_kind == "scalar":
        g = rng.uniform(0.5, 3)
        ginv, Ginv = 1.0 / g, np.eye(M) / g
    elif G_kind == "diagonal":
        d = rng.uniform(0.5, 3, M)
        ginv, Ginv = 1.0 / d, np.diag(1.0 / d)
    else:
        G = _random_spd(rng, M)
        Ginv = np.linalg.inv(G)
        ginv = Ginv
    for _ in range(10):
        alpha, beta, bbar = rng.uniform(0.05, 3), rng.uniform(0.05, 0.95), rng.uniform(0.2, 5)
        F = _dfls_fn(GRAPHS[graph], M, alpha=alpha, beta=beta, bbar=bbar, ginv=ginv,
                     substeps=substeps)
        theta, ghat = rng.normal(size=M), rng.normal()
        p = rng.uniform(0, 1, M)
        p /= p.sum()
        S = rng.normal()
        th_n, g_n = (np.array(v).ravel() for v in F(theta, ghat, p, S))
        th_w, g_w = npref.adaptive_update(theta, ghat, p, S, alpha=alpha, beta=beta,
                                          bbar=bbar, Ginv=Ginv, substeps=substeps)
        assert_close(th_n, th_w, what=f"Theta(k+1), substeps={substeps}, G {G_kind}")
        assert_close(g_n, [g_w], what=f"ghat(k+1), substeps={substeps}, G {G_kind}")


def test_adaptive_law_known_values():
    # Hand computation of (17), equations.md section 7, with M = 3:
    # Theta = (1, 2, 3), ghat = 1, p = (0.2, 0.3, 0.5), S = 0.5, bbar = 2, beta = 0.25,
    # alpha = 0.5, G = 2 I (G^-1 = 0.5 I).
    #   Theta' p = 0.2 + 0.6 + 1.5 = 2.3;  S bbar = 1;  G^-1 p = (0.1, 0.15, 0.25)
    #   p' G^-1 p = 0.5 (0.04 + 0.09 + 0.25) = 0.19
    #   Theta(k+1) = Theta + 0.25 (0.1, 0.15, 0.25) = (1.025, 2.0375, 3.0625)
    #   ghat(k+1)  = 1 - 0.75 (1 - 2.3) + (0.5 + 0.25 * 0.19) * 1 = 1 + 0.975 + 0.5475 = 2.5225
    # Second repetition (substeps = 2, p and S held):
    #   Theta_1' p = 2.3 + 0.25 * 0.19 = 2.3475
    #   ghat = 2.5225 - 0.75 (2.5225 - 2.3475) + 0.5475 = 2.93875
    #   Theta = Theta + 2 * 0.25 (0.1, 0.15, 0.25) = (1.05, 2.075, 3.125)
    kw = {"alpha": 0.5, "beta": 0.25, "bbar": 2.0, "ginv": 0.5}
    args = ([1.0, 2.0, 3.0], 1.0, [0.2, 0.3, 0.5], 0.5)
    for substeps, th_want, g_want in ((1, (1.025, 2.0375, 3.0625), 2.5225),
                                      (2, (1.05, 2.075, 3.125), 2.93875)):
        F = _dfls_fn(ca.SX, 3, substeps=substeps, **kw)
        th, g = (np.array(v).ravel() for v in F(*args))
        assert_close(th, th_want, rtol=1e-14, what=f"Theta, substeps={substeps}")
        assert_close(g, [g_want], rtol=1e-14, what=f"ghat, substeps={substeps}")
