"""Spectral radius of the reduced local model (L5) of docs/law_variants.md for a design.

For each law-"gao" subsystem of the design, near the target x* with p = p(x*) and the unknown
part frozen, the sliding variable S, the DFLS output ghat and mu = Theta' p evolve by the 3x3
matrix A(rho) of (L5), rho the ratio of the true to the nominal input gain (exact for rho = 1;
for rho != 1 the gain error is applied to the reaching and adaptation terms only). This prints
max |eig A(rho)| over a range of rho. A local, linear argument (docs/law_variants.md, section 5):
evidence for the choice of constants, not a proof of convergence.

    python bench/law_local_stability.py DESIGN.toml RHO_LO RHO_HI [x*, comma-separated]
    python bench/law_local_stability.py --arm-gain-range
"""

from __future__ import annotations

import sys

import casadi as ca
import numpy as np

from fsmc_sym.blocks.fuzzy import fuzzy_basis
from fsmc_sym.design.schema import load_design


def reduced_matrix(q: float, beta: float, alpha: float, w: float, sigma: float,
                   substeps: int, rho: float) -> np.ndarray:
    """A(rho) of (L5) in the scaled state (S, c_r b ghat, c_r b mu)."""
    N = np.array([[beta, 1.0 - beta], [0.0, 1.0 - sigma]])
    d = np.array([alpha + beta * w, beta * w])
    Ns = np.linalg.matrix_power(N, substeps)
    acc = sum(np.linalg.matrix_power(N, j) for j in range(substeps)) @ d
    A = np.zeros((3, 3))
    A[0, 0], A[0, 1] = rho * q, -1.0
    A[1:, 0] = rho * acc
    A[1:, 1:] = Ns
    return A


def arm_gain_range(q2_lo: float = -0.6, q2_hi: float = 2.0) -> tuple[float, float]:
    """Range of the eigenvalues of B0^-1 Ts M(q2)^-1 over q2 (the arm's rho of (L5)), B0 the
    committed input_gain (Ts M(0)^-1 rounded), p = (2.91, 0.12, 0.18), Ts = 0.01."""
    p1, p2, p3 = 2.91, 0.12, 0.18
    B0 = np.array([[0.00396825, -0.00992063], [-0.00992063, 0.108135]])
    ev = []
    for q2 in np.linspace(q2_lo, q2_hi, 261):
        c = np.cos(q2)
        M = np.array([[p1 + 2 * p3 * c, p2 + p3 * c], [p2 + p3 * c, p2]])
        ev.extend(np.linalg.eigvals(np.linalg.solve(B0, 0.01 * np.linalg.inv(M))).real)
    return float(min(ev)), float(max(ev))


def main() -> None:
    if sys.argv[1] == "--arm-gain-range":
        lo, hi = arm_gain_range()
        print(f"eigenvalues of B0^-1 Ts M(q2)^-1, q2 in [-0.6, 2]: {lo:.4f} .. {hi:.4f}")
        return
    d = load_design(sys.argv[1])
    lo, hi = float(sys.argv[2]), float(sys.argv[3])
    x_star = np.zeros(d.n)   # the fuzzy inputs at the target (outputs at the reference's end)
    if len(sys.argv) > 4:
        x_star = np.array([float(v) for v in sys.argv[4].split(",")])
    for i, s in enumerate(d.subsystems, start=1):
        if s.law != "gao":
            print(f"subsystem {i}: law {s.law!r}, not law gao")
            continue
        p = np.asarray(ca.evalf(fuzzy_basis(ca.DM(x_star), s.fuzzy.phi, s.fuzzy.sigma,
                                            s.fuzzy.membership))).ravel()
        w = float(p @ (np.linalg.solve(s.G_matrix, p)))
        def radius(r: float, s=s, w=w) -> float:
            return float(max(abs(np.linalg.eigvals(reduced_matrix(
                s.contraction, s.beta, s.alpha, w, s.leakage, s.fuzzy.substeps, r)))))

        sweep = max(radius(r) for r in np.linspace(lo, hi, 201))
        print(f"subsystem {i}: p'G^-1p = {w:.4g}; max |eig A| at rho = 1: {radius(1.0):.4f}; "
              f"over rho in [{lo}, {hi}] (approximate, see (L5)): {sweep:.4f}")


if __name__ == "__main__":
    main()
