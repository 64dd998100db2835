"""The fuzzy sliding-mode controller: law (15) and adaptive law (17) as one Function.

For subsystem i at step k (equations.md sections 3, 6, 7)::

    e_i   = y_i - ybar_i                 (block i of x - xr)
    S_i   = C_i e_i                                                  (3)-(7)
    u_i   = bbar_i^-1 (-sum_j a_ij ybar_{i,k+j} + r_i(k)) - ghat_i
            - [eps_ih + (k_i1 + k_i2 bbar_i) |S_i|] sw(S_i)            (15)
    Theta_i, ghat_i <- (17) with p = p(x_k), repeated dfls_substeps times

with ``sw = sign`` or, for ``switching = "sat"``, ``sat(S / boundary_layer)``.

The adaptive state z is explicit, in and out of the step, so that the
Function maps one-to-one onto the generated C arguments. Layout: for each
subsystem i in turn, ``[ghat_i, Theta_i[0], ..., Theta_i[M_i - 1]]``.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from fsmc_sym.blocks.fuzzy import dfls_update, fuzzy_basis_with_sqnorm
from fsmc_sym.blocks.reference import reference_next
from fsmc_sym.design.schema import Design

__all__ = [
    "adaptive_layout",
    "initial_adaptive_state",
    "graph_type",
    "controller_expressions",
    "controller_function",
    "sat",
]


def adaptive_layout(design: Design) -> list[tuple[int, int]]:
    """``(offset, M_i)`` of each subsystem's block ``[ghat_i, Theta_i]`` in z."""
    out, acc = [], 0
    for s in design.subsystems:
        out.append((acc, s.fuzzy.n_rules))
        acc += 1 + s.fuzzy.n_rules
    return out


def adaptive_size(design: Design) -> int:
    """Length of the adaptive state z."""
    return sum(1 + s.fuzzy.n_rules for s in design.subsystems)


def initial_adaptive_state(design: Design) -> np.ndarray:
    """z(0) from the design: ghat(0) and Theta(0) of each subsystem."""
    parts = []
    for s in design.subsystems:
        parts.append([s.fuzzy.ghat0])
        parts.append(s.fuzzy.theta0)
    return np.concatenate(parts).astype(float)


def graph_type(design: Design) -> type:
    """``casadi.SX`` or ``casadi.MX`` according to ``design.codegen.graph``.

    ``"auto"`` picks SX up to 81 rules per subsystem (fast straight-line
    code) and MX above (vector loops: code size independent of 3^n). The
    crossover was measured by ``bench/bench_codegen.py``: from 243 rules MX
    steps faster in C and compiles 10-30x faster.
    """
    g = design.codegen.graph
    if g == "auto":
        g = "sx" if max(s.fuzzy.n_rules for s in design.subsystems) <= 81 else "mx"
    return ca.SX if g == "sx" else ca.MX


def sat(v):
    """Saturation to [-1, 1] that propagates NaN (sat(NaN) is NaN)."""
    return ca.if_else(v > 1, 1, ca.if_else(v < -1, -1, v))


def controller_expressions(design: Design, x, xr, z, k) -> dict:
    """Control law and adaptive update as CasADi expressions.

    Parameters
    ----------
    design : Design
    x, xr : casadi column (n)
        Plant state and reference-model state at step k.
    z : casadi column
        Adaptive state at step k (layout: see module docstring).
    k : casadi scalar
        Step index (t = k Ts).

    Returns
    -------
    dict
        ``u``, ``S``, ``z_next`` (columns), and per-step extras ``ghat``,
        ``r`` (the reference signals r_i(k)), ``e`` (first
        error of each block) and ``xr_next`` (next reference state).
    """
    plant = design.plant
    e_full = x - xr
    e_blocks = plant.blocks(e_full)
    xr_blocks = plant.blocks(xr)
    bases: dict[tuple, object] = {}
    u, S, z_next, ghat, rs, ybar_next = [], [], [], [], [], []
    for i, ((off, M), s) in enumerate(zip(adaptive_layout(design), design.subsystems,
                                          strict=True)):
        fz = s.fuzzy
        key = (fz.membership, fz.phi, fz.sigma)
        if key not in bases:
            bases[key] = fuzzy_basis_with_sqnorm(x, fz.phi, fz.sigma, fz.membership)
        p, pp = bases[key]
        gh = z[off]
        theta = z[off + 1:off + 1 + M]
        Si = ca.dot(ca.DM(s.C), e_blocks[i]) if s.r > 1 else s.C[0] * e_blocks[i][0]
        r_k = s.reference.expr(k, design.Ts)
        yb_next = reference_next(xr_blocks[i], s.a, r_k)
        sw = ca.sign(Si) if s.switching == "sign" else sat(Si / s.boundary_layer)
        ui = yb_next / s.bbar - gh - (s.eps_h + (s.k1 + s.k2 * s.bbar) * ca.fabs(Si)) * sw
        th_n, gh_n = dfls_update(theta, gh, p, Si, alpha=s.alpha, beta=s.beta, bbar=s.bbar,
                                 ginv=s.ginv, substeps=fz.substeps, pp=pp)
        u.append(ui)
        S.append(Si)
        z_next += [gh_n, th_n]
        ghat.append(gh)
        rs.append(r_k)
        ybar_next.append(yb_next)
    return {
        "u": ca.vertcat(*u), "S": ca.vertcat(*S), "z_next": ca.vertcat(*z_next),
        "ghat": ca.vertcat(*ghat), "r": ca.vertcat(*rs),
        "e": plant.outputs(e_full), "xr_next": plant.shift(xr, ca.vertcat(*ybar_next)),
    }


def controller_function(design: Design, sym: type | None = None) -> ca.Function:
    """The controller step ``(x, xr, z, k) -> (u, S, z_next)`` as a Function.

    This is what runs on the target: plant state, reference state and
    adaptive state in; control, sliding variables and new adaptive state out.
    """
    sym = sym or graph_type(design)
    n, nz = design.n, adaptive_size(design)
    x, xr, z, k = sym.sym("x", n), sym.sym("xr", n), sym.sym("z", nz), sym.sym("k")
    ex = controller_expressions(design, x, xr, z, k)
    return ca.Function(f"{design.codegen.prefix}_controller", [x, xr, z, k],
                       [ex["u"], ex["S"], ex["z_next"]],
                       ["x", "xr", "z", "k"], ["u", "S", "z_next"])


def reference_function(design: Design, sym: type | None = None) -> ca.Function:
    """The reference model step ``(xr, k) -> xr_next`` of (2)."""
    sym = sym or ca.SX
    n = design.n
    xr, k = sym.sym("xr", n), sym.sym("k")
    nxt = []
    for s, blk in zip(design.subsystems, design.plant.blocks(xr), strict=True):
        nxt.append(reference_next(blk, s.a, s.reference.expr(k, design.Ts)))
    return ca.Function(f"{design.codegen.prefix}_reference", [xr, k],
                       [design.plant.shift(xr, ca.vertcat(*nxt))], ["xr", "k"], ["xr_next"])
