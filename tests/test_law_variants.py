"""The law option (issue 17 item 2, docs/law_variants.md).

* ``law = "paper"`` (the default) is unchanged: every example's design hash and VM trajectory
  equal the values pinned from the main checkout before the option existed (commit 40e8204),
  and its closed-loop step is the same CasADi Function (serialized, so the same generated C) as
  a frozen copy of the pre-option law (15) + (17).
* ``law = "gao"`` (L1)-(L4) equals an independent numpy implementation written from
  docs/law_variants.md, runs in compiled C bit for bit like the VM, in the campaign batch, and
  converges on the paper's arm runs from the paper's x0 (the committed tuned designs).
* Its fields are validated (DesignError naming the field, expected and found; exit 2 from the
  command line).
"""

from __future__ import annotations

import hashlib
import itertools
import subprocess
import sys
import tomllib
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from fsmc_sym.base.errors import DesignError
from fsmc_sym.blocks.fuzzy import dfls_update, fuzzy_basis_with_sqnorm
from fsmc_sym.blocks.reference import reference_next
from fsmc_sym.design.schema import design_from_dict, law_keys, load_design
from fsmc_sym.model.controller import adaptive_layout, controller_function, graph_type, sat
from fsmc_sym.model.loop import closed_loop_step, initial_state, simulate, state_size

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"

#: (design hash, sha256 of the VM states of 20 steps), measured on /work/main at 40e8204
#: (before the law option) with ``simulate(load_design(f), 20).states``. chain_n6 and
#: chain_n8 (MX graphs) re-pinned for the blocked MX formulation of (10)/(17) (issue 21,
#: item 1: the same law, other rounding; tests/test_graph_formulation.py checks that their
#: trajectories equal those of the former formulation to rounding).
PINNED = {
    "campaign_chain_n4": ("2a787bc31c1eb460090169d5b783cb351058f34ff22e20d7d7868b039f2e8304",
                          "7214249a7337f588c4914223d549b3985031901726c4061e84eeb35aebf2fe99"),
    "chain_n4": ("d626bcd8e660a63acbff00d6c9bc873fd5c1964d62ae8d8d1fafad3f41cd17f9",
                 "7214249a7337f588c4914223d549b3985031901726c4061e84eeb35aebf2fe99"),
    "chain_n6": ("93a71614c18a7a57e569ceacaa82cbe8dec405c86f161cde61dd754f59dbee56",
                 "03f3ccff0b712a01307920156a2502633bf323d631d2d2857b5d76b74cbce867"),
    "chain_n8": ("6e96f16b1d1b32c253b24e96369c900df23673b833bada3d2a98312e85885881",
                 "a2bd201a742f5fde070f9f4551bf7fbe495b2227b6c211ff4951b373c3a25c1e"),
    "counterexample_theorem1_paper_numerical": (
        "860db62ebf5cc128c97b6a4b004dcb66c1ee29191a9e2efe4467e8a85ca5681f",
        "c1ff3612ff36779939936d3346f9ffea13a614de16d31b44b37e74ca1baf1485"),
    "counterexample_theorem1_paper_numerical_cube": (
        "d97e2761b7ef90ab7db3b5f19d73fdeba53f0e6176337d681a4f71c119e707ff",
        "c7e95d85127c336f8913c71e16bd3130e46c2c8e9efeca63ba94bae546a8a8e7"),
    "paper_arm_sine": ("c21a4e49f25ff763df1415517a0f3ec8361c2bf7bb088829ef862457fee2aa47",
                       "de05fe003a05466bb7f33212f737e313f43a46b9c56a183a316702575bf5baf1"),
    "paper_arm_step": ("c7b65254630c5b36b65f7c835ba6746137916b7f24a6acc65c0725424a8bf530",
                       "9f61cf7fb6bdcc9fb7eedf22c136893ed10df5c4725e5c19d092d8a775bcc26b"),
    "paper_numerical": ("271cb14590762453db294b3bb84fa5249ce2569d968221a0f91ceba784c3b7a2",
                        "c9300c8aa77216d4852fafa1f09dbc58b1bc743814ec1439336a93d29eea1f95"),
}


def _raw(name: str) -> dict:
    with open(EXAMPLES / f"{name}.toml", "rb") as fh:
        return tomllib.load(fh)


# ---------------------------------------------------------------------------
# law = "paper": unchanged
# ---------------------------------------------------------------------------

def _frozen_paper_step(design):
    """The closed-loop step with the law loop of 40e8204 (before the law option), verbatim."""
    sym = graph_type(design)
    n = design.n
    w, k = sym.sym("w", state_size(design)), sym.sym("k")
    x, xr, z = w[:n], w[n:2 * n], w[2 * n:]
    plant = design.plant
    e_full = x - xr
    e_blocks = plant.blocks(e_full)
    xr_blocks = plant.blocks(xr)
    bases: dict = {}
    u, S, z_next, ghat, ybar_next = [], [], [], [], []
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
        ybar_next.append(yb_next)
    uu = ca.vertcat(*u)
    x_next = plant.shift(x, plant.next_outputs(x, uu))
    w_next = ca.vertcat(x_next, plant.shift(xr, ca.vertcat(*ybar_next)), ca.vertcat(*z_next))
    rec = ca.vertcat(plant.outputs(x), plant.outputs(xr), plant.outputs(e_full),
                     ca.vertcat(*S), uu, ca.vertcat(*ghat))
    return ca.Function(f"{design.codegen.prefix}_step", [w, k], [w_next, rec],
                       ["w", "k"], ["w_next", "rec"])


@pytest.mark.parametrize("name", sorted(PINNED))
def test_paper_law_unchanged(name):
    """Hash and VM trajectory as pinned from main; the step Function as the frozen law."""
    d = load_design(EXAMPLES / f"{name}.toml")
    assert all(s.law == "paper" and s.leakage == 0.0 for s in d.subsystems)
    assert d.input_gain is None
    h, vm = PINNED[name]
    assert d.hash() == h
    assert hashlib.sha256(simulate(d, 20).states.tobytes()).hexdigest() == vm
    if d.n <= 4:  # the serialized graph of 729 / 6561 rules is slow to compare
        assert closed_loop_step(d).serialize() == _frozen_paper_step(d).serialize()


def test_explicit_paper_law_is_the_default():
    """law = "paper" written out gives the same design (hash) as leaving it out."""
    raw = _raw("paper_numerical")
    raw["law"] = "paper"
    raw["subsystems"][1]["law"] = "paper"
    assert design_from_dict(raw).hash() == PINNED["paper_numerical"][0]


# ---------------------------------------------------------------------------
# law = "gao": an independent numpy implementation of (L1)-(L4)
# ---------------------------------------------------------------------------

def _np_basis(x, phi, sigma):
    p = np.ones(1)
    for j in range(len(x)):
        a = -0.5 * ((x[j] - np.array([-phi[j], 0.0, phi[j]])) / sigma[j]) ** 2
        mu = np.exp(a - a.max())
        p = np.kron(p, mu / mu.sum())
    return p


def _np_gao_step(d, x, xr, z, k):
    """u and z_next of (L1)-(L4) written from docs/law_variants.md, in plain numpy."""
    m, off = d.m, 0
    blocks = np.cumsum([0, *d.plant.r])
    v, drive_s, parts, free = [], [], [], 1.0
    for i, s in enumerate(d.subsystems):
        sl = slice(blocks[i], blocks[i + 1])
        e, y, yr = x[sl] - xr[sl], x[sl], xr[sl]
        S = float(np.dot(s.C, e))
        ref, t = s.reference, k * d.Ts
        r_k = {"constant": ref.value, "sine": ref.amplitude * np.sin(ref.omega * t),
               "cosine": ref.amplitude * np.cos(ref.omega * t)}[ref.kind]
        yb = -float(np.dot(s.a, yr)) + r_k
        sw = np.sign(S) if s.switching == "sign" else min(1.0, max(-1.0, S / s.boundary_layer))
        target = s.contraction * S - s.eps_h * d.Ts * sw - float(np.dot(s.C[:-1], e[1:]))
        vi = yb + target / s.C[-1] - float(np.dot(s.nominal, y))              # (L2)
        if s.max_increment is not None:                                       # (L2')
            free *= float(abs(vi) <= s.max_increment)
            vi = float(np.clip(vi, -s.max_increment, s.max_increment))
        v.append(vi)
        drive_s.append(S / s.C[-1])
        M = s.fuzzy.n_rules
        parts.append((z[off], z[off + 1:off + 1 + M].copy(), s))
        off += 1 + M
    B0 = np.diag([s.bbar for s in d.subsystems]) if d.input_gain is None \
        else np.array(d.input_gain)
    u = np.linalg.solve(B0, np.array(v)) - np.array([g for g, _, _ in parts])
    drive = np.linalg.solve(B0, np.array(drive_s)) * free                     # (L3), (L3')
    z_next = []
    for i, (g, th, s) in enumerate(parts):
        p = _np_basis(x, s.fuzzy.phi, s.fuzzy.sigma)
        Ginv = np.linalg.inv(s.G_matrix)
        for _ in range(s.fuzzy.substeps):                                    # (L4)
            th_old = th.copy()
            th = (1 - s.leakage) * th_old + s.beta * (Ginv @ p) * drive[i]
            g = g - (1 - s.beta) * (g - th_old @ p) + (s.alpha + s.beta * p @ Ginv @ p) * drive[i]
        z_next += [g, *th]
    assert len(u) == m
    return u, np.array(z_next), free


def _gao_numerical(**sub):
    raw = _raw("paper_numerical")
    raw["law"] = "gao"
    for i, s in enumerate(raw["subsystems"]):
        s.update(switching="sat", boundary_layer=0.1, contraction=0.3, nominal=[0.0, 0.5 * i],
                 **sub)
    return design_from_dict(raw)


def _gao_arm(name="paper_arm_sine", **sub):
    raw = _raw(name)
    raw["law"] = "gao"
    raw["input_gain"] = [[0.004, -0.01], [-0.01, 0.11]]
    for s in raw["subsystems"]:
        s.update({"contraction": 0.5, "nominal": [0.0, 1.0], "max_increment": 0.02, **sub})
    return design_from_dict(raw)


@pytest.mark.parametrize("make, frees", [
    (lambda: _gao_numerical(), {1.0}),
    (lambda: _gao_numerical(leakage=0.05), {1.0}),
    (lambda: _gao_arm(), {0.0}),
    (lambda: _gao_arm(leakage=0.2, max_increment=0.4), {0.0, 1.0}),
], ids=["numerical", "numerical-leakage", "arm-input-gain-clipped", "arm-leakage-mixed"])
def test_gao_matches_numpy(make, frees):
    """The CasADi law equals the numpy one at random states (clipped and free increments)."""
    d = make()
    f = controller_function(d)
    rng = np.random.default_rng(3)
    nz = f.size1_in(2)
    seen = set()
    for _ in range(12):
        x, xr = rng.uniform(-0.6, 0.6, d.n), rng.uniform(-0.3, 0.3, d.n)
        z = rng.uniform(-0.5, 0.5, nz)
        u, _, zn = (np.asarray(v).ravel() for v in f(x, xr, z, 7.0))
        u_np, zn_np, free = _np_gao_step(d, x, xr, z, 7.0)
        np.testing.assert_allclose(u, u_np, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(zn, zn_np, rtol=1e-11, atol=1e-12)
        seen.add(free)
    assert seen == frees          # the branches of (L3') this case is meant to exercise


def test_mixed_laws_per_subsystem():
    """law per subsystem: subsystem 1 on the paper's law, subsystem 2 on gao (top-level
    default "gao" overridden), each equal to the design that uses its law everywhere."""
    paper = load_design(EXAMPLES / "paper_numerical.toml")
    gao = _gao_numerical()
    raw = _raw("paper_numerical")
    raw["law"] = "gao"
    for i, sub in enumerate(raw["subsystems"]):
        sub.update(switching="sat", boundary_layer=0.1)
        if i == 1:
            sub.update(contraction=0.3, nominal=[0.0, 0.5])
    raw["subsystems"][0]["law"] = "paper"
    raw["subsystems"][0]["switching"] = "sign"
    raw["subsystems"][0].pop("boundary_layer")
    mixed = design_from_dict(raw)
    assert [s.law for s in mixed.subsystems] == ["paper", "gao"]
    f_m, f_p, f_g = (controller_function(d) for d in (mixed, paper, gao))
    rng = np.random.default_rng(5)
    for _ in range(5):
        x, xr = rng.uniform(-0.5, 0.5, 4), rng.uniform(-0.2, 0.2, 4)
        z = rng.uniform(-0.3, 0.3, f_m.size1_in(2))
        um, up, ug = (np.asarray(f(x, xr, z, 3.0)[0]).ravel() for f in (f_m, f_p, f_g))
        assert um[0] == up[0] and um[1] == ug[1]


def test_gao_is_not_the_paper_law():
    """Selecting the variant changes u (and the hash): the option is not a no-op."""
    paper = load_design(EXAMPLES / "paper_numerical.toml")
    gao = _gao_numerical()
    x, xr = np.array([0.2, 0.1, 0.5, -0.1]), np.zeros(4)
    z = np.zeros(controller_function(paper).size1_in(2))
    up = np.asarray(controller_function(paper)(x, xr, z, 0.0)[0]).ravel()
    ug = np.asarray(controller_function(gao)(x, xr, z, 0.0)[0]).ravel()
    assert not np.allclose(up, ug)
    assert gao.hash() != paper.hash()
    assert gao.to_dict()["subsystems"][0]["law"] == "gao"


# ---------------------------------------------------------------------------
# everywhere: C == VM, fast mode, campaign batch
# ---------------------------------------------------------------------------

def test_gao_c_equals_vm_bitwise(tmp_path):
    from fsmc_sym.codegen.generator import simulate_c

    d = _gao_arm("paper_arm_step").with_steps(150)
    vm = simulate(d)
    c = simulate_c(d, tmp_path / "b")
    assert not vm.diverged
    assert np.array_equal(vm.states, c.states)


def test_gao_campaign_batch_equals_vm():
    from fsmc_sym.campaign.runner import run_batch

    d = _gao_numerical().with_steps(40)
    X0 = np.array([d.simulation.x0, [0.1, 0.05, 0.4, 0.0]])
    b = run_batch(d, x0=X0)
    for j in range(2):
        w0 = initial_state(d)
        w0[:d.n] = X0[j]
        r = simulate(d, w0=w0)
        assert b.final_e[j] == np.max(np.abs(r.e[-1]))


@pytest.mark.parametrize("tuned, paper, law, steps", [
    ("tuned_paper_arm_step", "paper_arm_step", "gao", 1000),
    ("tuned_paper_arm_sine", "paper_arm_sine", "gao", 1000),
    ("tuned_paper_numerical_cube_gao", "paper_numerical", "gao", 50),
    ("tuned_paper_numerical_cube", "paper_numerical", "paper", 200),
])
def test_tuned_designs_converge_from_paper_x0(tuned, paper, law, steps):
    """The committed tuned designs converge from the paper's x0 (paper's horizon for the
    variant; 200 steps, a stated longer horizon, for the paper's law in the cube reading)."""
    from fsmc_sym.model.outcome import classify, tail_steps

    d = load_design(EXAMPLES / f"{tuned}.toml")
    assert d.steps == steps
    assert tuple(d.simulation.x0) == tuple(_raw(paper)["simulation"]["x0"])
    assert all(s.law == law for s in d.subsystems)
    r = simulate(d)
    t = tail_steps(r.n_steps)
    tail = max(np.max(np.abs(r.e[-t:])), np.max(np.abs(r.S[-t:])))
    assert classify(r.diverged, tail, d.verification.convergence_tol) == "converged"


# ---------------------------------------------------------------------------
# validation
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("edit, message", [
    (lambda r: r.update(law="fast"), "law must be one of 'paper', 'gao', got 'fast'"),
    (lambda r: r["subsystems"][0].update(law=1), "subsystems[1].law must be a string"),
    (lambda r: r["subsystems"][0].update(contraction=0.5),
     "subsystems[1].contraction applies only to law = 'gao', got law = 'paper'"),
    (lambda r: r["subsystems"][1].update(nominal=[1.0, 0.0]),
     "subsystems[2].nominal applies only to law = 'gao'"),
    (lambda r: (r.update(law="gao"), r["subsystems"][0].update(contraction=1.0)),
     "subsystems[1].contraction must be in [0, 1), got 1"),
    (lambda r: (r.update(law="gao"), r["subsystems"][0].update(nominal=[1.0])),
     "subsystems[1].nominal must have 2 entries, got 1"),
    (lambda r: (r.update(law="gao"), r["subsystems"][0].update(max_increment=0.0)),
     "subsystems[1].max_increment must be > 0, got 0"),
    (lambda r: (r.update(law="gao"), r["subsystems"][0].update(C=[0.1, 0.0])),
     "subsystems[1].C: law = 'gao' divides by the last coefficient c_r"),
    (lambda r: r["subsystems"][0].update(leakage=1.0),
     "subsystems[1].leakage must be in [0, 1), got 1"),
    (lambda r: r.update(input_gain=[[1.0, 0.0], [0.0, 1.0]]),
     "every subsystem must use it, got subsystems[1].law = 'paper'"),
    (lambda r: r.update(law="gao", input_gain=[[1.0, 2.0], [2.0, 4.0]]),
     "input_gain must be invertible (condition number < 1e12)"),
    (lambda r: r.update(law="gao", input_gain=[[1.0, 2.0]]),
     "input_gain must be a list of 2 rows of 2 numbers (a 2x2 matrix), got list"),
    (lambda r: r.update(law="gao", input_gain=[1.0, 2.0]),
     "input_gain[0] must be a list of numbers, got float 1.0"),
])
def test_law_fields_validated(edit, message):
    raw = _raw("paper_numerical")
    edit(raw)
    with pytest.raises(DesignError) as exc:
        design_from_dict(raw)
    assert message in str(exc.value)


def test_bad_law_exits_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text((EXAMPLES / "paper_numerical.toml").read_text()
                   .replace('switching = "sign"', 'switching = "sign"\nlaw = "gao "', 1))
    p = subprocess.run([sys.executable, "-m", "fsmc_cli", "simulate", str(bad), "--out",
                        str(tmp_path / "o")], capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 2
    assert "subsystems[1].law must be one of 'paper', 'gao', got 'gao '" in p.stderr
    assert "Traceback" not in p.stderr


def test_leakage_closed_form_matches_loop():
    """(L4) with substeps: the closed form equals the plain repetition."""
    rng = np.random.default_rng(0)
    M = 9
    th, p = rng.normal(size=M), rng.dirichlet(np.ones(M))
    for substeps, sigma in itertools.product((1, 3, 10), (0.01, 0.3)):
        tn, gn = dfls_update(ca.DM(th), 0.2, ca.DM(p), 0.7, alpha=0.1, beta=0.4, bbar=1.3,
                             ginv=0.5, substeps=substeps, leakage=sigma)
        t, g = th.copy(), 0.2
        for _ in range(substeps):
            t_old = t.copy()
            t = (1 - sigma) * t_old + 0.4 * 0.5 * p * 0.7 * 1.3
            g = g - 0.6 * (g - t_old @ p) + (0.1 + 0.4 * 0.5 * p @ p) * 0.7 * 1.3
        np.testing.assert_allclose(np.asarray(tn).ravel(), t, rtol=1e-13)
        assert abs(float(gn) - g) < 1e-13


@pytest.mark.parametrize("name", ["tuned_paper_arm_step", "tuned_paper_numerical_cube_gao",
                                  "paper_numerical"])
def test_law_keys_round_trip(name):
    """law_keys (for design-file writers) and input_gain rebuild the same design (hash)."""
    d = load_design(EXAMPLES / f"{name}.toml")
    raw = _raw(name)
    for sub in raw["subsystems"]:
        for key in ("law", "contraction", "leakage", "nominal", "max_increment"):
            sub.pop(key, None)
    raw.pop("law", None)
    for sub, s in zip(raw["subsystems"], d.subsystems, strict=True):
        sub.update(law_keys(s))
    assert design_from_dict(raw, name=name).hash() == d.hash()
    assert (law_keys(d.subsystems[0]) == {}) == (name == "paper_numerical")


def test_linearization_check_says_it_does_not_cover_the_variant_law():
    """The linearization's target is law (15)'s: for a gao design it is UNDECIDED, named."""
    from verification.closed_loop import check_linearization

    d = load_design(EXAMPLES / "tuned_paper_arm_step.toml")
    r = check_linearization(d)
    assert r.verdict.value == "UNDECIDED" and "not covered for law gao" in r.message
