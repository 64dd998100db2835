"""The fuzzy sliding-mode controller: law (15) and adaptive law (17) as one Function.

For subsystem i at step k (equations.md sections 3, 6, 7)::

    e_i   = y_i - ybar_i                 (block i of x - xr)
    S_i   = C_i e_i                                                  (3)-(7)
    u_i   = bbar_i^-1 (-sum_j a_ij ybar_{i,k+j} + r_i(k)) - ghat_i
            - [eps_ih + (k_i1 + k_i2 bbar_i) |S_i|] sw(S_i)            (15)
    Theta_i, ghat_i <- (17) with p = p(x_k), repeated dfls_substeps times

with ``sw = sign`` or, for ``switching = "sat"``, ``sat(S / boundary_layer)``.

A subsystem with ``law = "gao"`` uses instead the discrete-time reaching-law
variant (docs/law_variants.md, (L1)-(L4))::

    v_i   = ybar_{i,k+r} + (q_i S_i - eps_ih Ts sw(S_i) - sum_{j<r} c_ij e_{i,k+j}) / c_ir
    f0_i  = sum_j n_ij y_{i,k+j}        (known nominal free response, default 0)
    v_i - f0_i clipped to [-delta_i, delta_i] when max_increment = delta_i is given
    u     = B0^-1 (v - f0) - ghat             (B0 = diag(bbar) or the design's input_gain)
    Theta_i, ghat_i <- (17) driven by (B0^-1 S / c_r)_i instead of S_i bbar_i

MX graphs (more than 81 rules per subsystem) with a scalar G evaluate (10) and (17) in
the blocked formulation of :func:`fsmc_sym.blocks.fuzzy.dfls_update_blocked` (Theta_i as
a 27 x 3^(n-3) matrix, p as two Kronecker factors never multiplied out): the same law,
results that differ from the former formulation by rounding. SX graphs are unchanged.

The adaptive state z is explicit, in and out of the step, so that the
Function maps one-to-one onto the generated C arguments. Layout: for each
subsystem i in turn, ``[ghat_i, Theta_i[0], ..., Theta_i[M_i - 1]]``.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from fsmc_sym.blocks.fuzzy import (
    BLOCK_INPUTS,
    dfls_update,
    dfls_update_blocked,
    fuzzy_basis_blocked,
    fuzzy_basis_with_sqnorm,
    is_scalar_ginv,
)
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

    Each subsystem uses its ``law``: the paper's (15) with (17), or the
    reaching-law variant (L1)-(L4) of docs/law_variants.md (``"gao"``). A
    design's ``input_gain`` B0 couples the inputs of (L2), so then every
    input and update is formed after all sliding variables.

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
    y_blocks = plant.blocks(x)
    bases: dict[tuple, object] = {}
    parts: list[_Parts] = []
    for i, ((off, M), s) in enumerate(zip(adaptive_layout(design), design.subsystems,
                                          strict=True)):
        fz = s.fuzzy
        blocked = _use_blocked(x, s)
        key = (blocked, fz.membership, fz.phi, fz.sigma)
        if key not in bases:
            bases[key] = (fuzzy_basis_blocked if blocked else fuzzy_basis_with_sqnorm)(
                x, fz.phi, fz.sigma, fz.membership)
        p, pp = (bases[key][:2], bases[key][2]) if blocked else bases[key]
        gh = z[off]
        theta = z[off + 1:off + 1 + M]
        Si = ca.dot(ca.DM(s.C), e_blocks[i]) if s.r > 1 else s.C[0] * e_blocks[i][0]
        r_k = s.reference.expr(k, design.Ts)
        yb_next = reference_next(xr_blocks[i], s.a, r_k)
        sw = ca.sign(Si) if s.switching == "sign" else sat(Si / s.boundary_layer)
        part = _Parts(s, p, pp, gh, theta, Si, r_k, yb_next, sw)
        part.y = y_blocks[i]
        if design.input_gain is None:     # per subsystem, in the order of the paper's build
            _finish(part, *_law_terms(design, part, e_blocks[i]))
        else:
            part.v = _desired_output(design, part, e_blocks[i])
        parts.append(part)
    if design.input_gain is not None:
        _finish_coupled(design, parts)
    z_next = []
    for part in parts:
        z_next += [part.gh_next, part.th_next]
    return {
        "u": ca.vertcat(*[q.u for q in parts]), "S": ca.vertcat(*[q.S for q in parts]),
        "z_next": ca.vertcat(*z_next), "ghat": ca.vertcat(*[q.gh for q in parts]),
        "r": ca.vertcat(*[q.r_k for q in parts]), "e": plant.outputs(e_full),
        "xr_next": plant.shift(xr, ca.vertcat(*[q.yb_next for q in parts])),
    }


def _use_blocked(x, s) -> bool:
    """Whether subsystem ``s`` uses the blocked formulation of (10), (17).

    MX graphs (> 81 rules per subsystem under ``graph = "auto"``) with n > 3 inputs and
    a scalar G do (:func:`fsmc_sym.blocks.fuzzy.dfls_update_blocked`: Theta as a
    27 x 3^(n-3) matrix, the basis as two Kronecker factors; the same law, other
    rounding); SX graphs keep the formulation of :func:`dfls_update` unchanged.
    """
    return isinstance(x, ca.MX) and x.shape[0] > BLOCK_INPUTS and is_scalar_ginv(s.ginv)


class _Parts:
    """The pieces of one subsystem's law at step k (CasADi expressions)."""

    def __init__(self, s, p, pp, gh, theta, S, r_k, yb_next, sw) -> None:
        self.s, self.p, self.pp, self.gh, self.theta = s, p, pp, gh, theta
        self.S, self.r_k, self.yb_next, self.sw = S, r_k, yb_next, sw
        self.v = self.u = self.gh_next = self.th_next = self.y = self.free = None


def _desired_output(design: Design, part: _Parts, e_block):
    """v_i - f0_i of (L2): the output y_{i,k+r} that puts S_{i,k+1} on the reaching law
    (L1), less the known nominal free response f0_i = sum_j n_j y_{i,k+j}.

    ``v = ybar_{k+r} + (q S - eps_h Ts sw(S) - sum_{j<r} c_j e_{k+j}) / c_r``. With
    ``max_increment`` delta the result is clipped to [-delta, delta] (L2') and
    ``part.free`` is set to 1 where it was not clipped, 0 where it was (the
    conditional integration (L3') of the adaptive law).
    """
    s = part.s
    target = s.contraction * part.S - (s.eps_h * design.Ts) * part.sw
    if s.r > 1:
        target = target - ca.dot(ca.DM(s.C[:-1]), e_block[1:])
    v = part.yb_next + target / s.C[-1]
    if any(s.nominal):
        v = v - ca.dot(ca.DM(s.nominal), part.y)
    if s.max_increment is not None:                                            # (L2')
        part.free = ca.if_else(ca.fabs(v) <= s.max_increment, 1, 0)
        v = s.max_increment * sat(v / s.max_increment)
    return v


def _law_terms(design: Design, part: _Parts, e_block) -> tuple:
    """(u_i, adaptation drive, bbar factor of (17)) for a subsystem without input_gain."""
    s = part.s
    if s.law == "paper":                                                       # (15)
        ui = part.yb_next / s.bbar - part.gh - (
            s.eps_h + (s.k1 + s.k2 * s.bbar) * ca.fabs(part.S)) * part.sw
        return ui, part.S, s.bbar
    v = _desired_output(design, part, e_block)                                 # (L2)
    drive = part.S / (s.C[-1] * s.bbar)                                         # (L3)
    if part.free is not None:
        drive = drive * part.free                                               # (L3')
    return v / s.bbar - part.gh, drive, 1.0


def _finish(part: _Parts, ui, drive, bbar) -> None:
    """Set u_i and the adaptive update (17) / (L4) driven by ``drive * bbar``."""
    s = part.s
    part.u = ui
    kw = {"alpha": s.alpha, "beta": s.beta, "bbar": bbar, "ginv": s.ginv,
          "substeps": s.fuzzy.substeps, "pp": part.pp, "leakage": s.leakage}
    if isinstance(part.p, tuple):                     # (prefix, inner): the MX formulation
        part.th_next, part.gh_next = dfls_update_blocked(part.theta, part.gh, *part.p, drive,
                                                         **kw)
    else:
        part.th_next, part.gh_next = dfls_update(part.theta, part.gh, part.p, drive, **kw)


def _finish_coupled(design: Design, parts: list[_Parts]) -> None:
    """(L2)-(L3) with the nominal input map B0 = input_gain: u = B0^-1 v - ghat."""
    b0inv = ca.DM(np.linalg.inv(np.array(design.input_gain, dtype=float)))
    u0 = ca.mtimes(b0inv, ca.vertcat(*[q.v for q in parts]))
    d0 = ca.mtimes(b0inv, ca.vertcat(*[q.S / q.s.C[-1] for q in parts]))
    flags = [q.free for q in parts if q.free is not None]
    if flags:                       # (L3'): adapt only at steps where no increment is clipped
        free = flags[0]
        for f in flags[1:]:
            free = free * f
        d0 = d0 * free
    for i, part in enumerate(parts):
        _finish(part, u0[i] - part.gh, d0[i], 1.0)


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
