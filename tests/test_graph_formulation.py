"""The blocked MX formulation of the basis (10) and the adaptive law (17) (issue 21, item 1).

MX graphs (more than 81 rules per subsystem) read Theta_i as a 27 x 3^(n-3) matrix and the
basis as ``kron(prefix, inner)`` (:func:`fsmc_sym.blocks.fuzzy.dfls_update_blocked`); SX
graphs keep the formulation of :func:`fsmc_sym.blocks.fuzzy.dfls_update`. Checked here:

* the factors multiply out to the basis of (10) (fsmc_sym's and the numpy oracle's);
* the MX controller equals the SX one (the former formulation) and the numpy oracle to
  rounding, with substeps, leakage, triangular sets and a symbolic G scale;
* the generated C of MX designs equals the VM bit for bit (controller on random inputs,
  closed-loop rollout), in fast mode to rounding, in float to float rounding;
* no work vector of length 3^n but the one CasADi needs for the updated Theta, and the
  C makes one pass for the update (no copies of 3^n-long vectors).
"""

from __future__ import annotations

import copy
import os
import re
import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest

import fsmc_sym
from fsmc_sym.blocks import fuzzy as fz
from fsmc_sym.codegen import _cpost
from fsmc_sym.codegen import generator as cg
from fsmc_sym.design import params as _params
from fsmc_sym.model.controller import adaptive_size, controller_function, graph_type
from fsmc_sym.model.loop import closed_loop_step, initial_state
from fsmc_sym.model.parametric import parametric_step
from tests import numpy_reference as ref
from tests.conftest import EXAMPLES_DIR

pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")


def _n5_raw(fuzzy: dict | None = None, **sub) -> dict:
    subs = []
    for i in range(5):
        s = {"C": [1.0], "a": [-0.5], "reference": {"kind": "sine", "amplitude": 0.2,
                                                    "omega": 0.3 + 0.2 * i},
             "bbar": 1.25, "alpha": 0.01, "beta": 0.05, "G": 1.0 + 0.5 * i, "eps_h": 0.01,
             "k1": 0.1, "k2": 0.1, "switching": "sat", "boundary_layer": 0.1}
        s.update(copy.deepcopy(sub))
        subs.append(s)
    return {"name": "chain_n5", "description": "n = 5 test design",
            "plant": {"name": "chain", "options": {"subsystems": 5, "order": 1,
                                                   "coupling": 0.2}},
            "simulation": {"Ts": 0.1, "steps": 40, "x0": [0.2, -0.1, 0.15, 0.05, -0.2]},
            "fuzzy": {"membership": "gaussian", "phi": 1.0, "substeps": 1, **(fuzzy or {})},
            "subsystems": subs}


def n5(fuzzy: dict | None = None, **sub) -> fsmc_sym.Design:
    return fsmc_sym.design_from_dict(_n5_raw(fuzzy, **sub))


def _random_inputs(design, rng):
    x = rng.uniform(-1.2, 1.2, design.n)
    xr = rng.uniform(-0.5, 0.5, design.n)
    z = rng.normal(0.0, 0.3, adaptive_size(design))
    return x, xr, z, float(rng.integers(0, 50))


# ---------------------------------------------------------------------------
# The factors and the formulation, on the VM
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("n,kind", [(4, "gaussian"), (5, "triangular"), (6, "gaussian")])
def test_blocked_basis_multiplies_out_to_the_basis(n, kind):
    rng = np.random.default_rng(n)
    phi, sigma = list(rng.uniform(0.5, 1.5, n)), list(rng.uniform(0.3, 0.9, n))
    x = ca.MX.sym("x", n)
    pre, inner, pp = fz.fuzzy_basis_blocked(x, phi, sigma, kind)
    assert pre.shape == (3 ** (n - 3), 1) and inner.shape == (27, 1)
    f = ca.Function("f", [x], [pre, inner, pp, fz.fuzzy_basis(x, phi, sigma, kind)])
    for _ in range(5):
        xv = rng.uniform(-2, 2, n)
        P, I, PP, p_old = (np.asarray(v).ravel() for v in f(xv))
        p_new = np.kron(P, I)                      # rule l = 27 o + t: prefix[o] inner[t]
        np.testing.assert_allclose(p_new, p_old, rtol=1e-14, atol=1e-300)
        np.testing.assert_allclose(p_new, ref.basis_direct(xv, phi, sigma, kind), rtol=1e-12,
                                   atol=1e-300)
        np.testing.assert_allclose(PP[0], p_new @ p_new, rtol=1e-13)
    with pytest.raises(ValueError, match="n > 3"):
        fz.fuzzy_basis_blocked(ca.MX.sym("x", 3), phi[:3], sigma[:3], kind)


def _assert_controllers_close(design, rtol=1e-12, seeds=4):
    """MX (blocked) vs SX (the former formulation) vs the numpy oracle."""
    assert graph_type(design) is ca.MX
    f_mx, f_sx = controller_function(design, ca.MX), controller_function(design, ca.SX)
    rng = np.random.default_rng(1)
    for _ in range(seeds):
        x, xr, z, k = _random_inputs(design, rng)
        a = [np.asarray(v).ravel() for v in f_mx(x, xr, z, k)]
        b = [np.asarray(v).ravel() for v in f_sx(x, xr, z, k)]
        for va, vb in zip(a, b, strict=True):
            np.testing.assert_allclose(va, vb, rtol=rtol, atol=1e-15)
        o = ref.controller_step(design, x, xr, z, k)
        np.testing.assert_allclose(a[0], o["u"], rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(a[2], o["z_next"], rtol=1e-10, atol=1e-14)
    return f_mx


def test_mx_controller_equals_former_formulation_and_numpy():
    _assert_controllers_close(n5())
    d6 = fsmc_sym.load_design(EXAMPLES_DIR / "chain_n6.toml")
    _assert_controllers_close(d6, seeds=2)


def test_mx_substeps_triangular_and_leakage():
    _assert_controllers_close(n5({"substeps": 3, "membership": "triangular"}))
    d = n5({"substeps": 2}, leakage=0.05)
    f_mx, f_sx = controller_function(d, ca.MX), controller_function(d, ca.SX)
    rng = np.random.default_rng(7)
    x, xr, z, k = _random_inputs(d, rng)
    for va, vb in zip(f_mx(x, xr, z, k), f_sx(x, xr, z, k), strict=True):
        np.testing.assert_allclose(np.asarray(va), np.asarray(vb), rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("stem", ["chain_n6", "chain_n8"])
def test_mx_example_trajectories_equal_former_formulation(stem):
    """20 closed-loop steps of the MX examples: the former formulation's states to rounding
    (tests/test_law_variants.py pins the new VM states' hash)."""
    d = fsmc_sym.load_design(EXAMPLES_DIR / f"{stem}.toml")
    new = fsmc_sym.simulate(d, 20).states
    from fsmc_sym.model import controller as ctl

    old_use, ctl._use_blocked = ctl._use_blocked, (lambda x, s: False)
    try:
        old = fsmc_sym.simulate(d, 20).states
    finally:
        ctl._use_blocked = old_use
    assert not np.array_equal(new, old)
    np.testing.assert_allclose(new, old, rtol=1e-11, atol=1e-14)


def test_mx_diagonal_G_keeps_the_former_formulation():
    """A diagonal G is not a scalar: the MX graph uses dfls_update (p formed), still right."""
    d = n5(G=list(np.linspace(0.5, 2.0, 243)))
    _assert_controllers_close(d, seeds=2)


def test_mx_results_differ_from_former_only_by_rounding_not_bitwise():
    """The docstrings say so: the MX numbers are not bitwise those of the former graph."""
    d = n5()
    f_mx, f_sx = controller_function(d, ca.MX), controller_function(d, ca.SX)
    rng = np.random.default_rng(5)
    differ = False
    for _ in range(6):
        x, xr, z, k = _random_inputs(d, rng)
        a, b = np.asarray(f_mx(x, xr, z, k)[2]), np.asarray(f_sx(x, xr, z, k)[2])
        differ |= not np.array_equal(a, b)
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-15)
    assert differ


def test_parametric_step_mx_equals_constant_design():
    """The campaign build's step with symbolic constants = the constant design's step:
    bitwise for k1; for beta and G_scale to rounding (the constant design's graph folds
    constant products, as in the former formulation: tests/test_campaign_batch.py)."""
    d = n5()
    w0 = initial_state(d)
    w0[2 * d.n:] = np.random.default_rng(2).normal(0, 0.2, w0.size - 2 * d.n)
    for names, vals, exact in ((("k1[2]", "k2"), [0.3, 0.05], True),
                               (("beta", "G_scale"), [0.07, 1.7], False)):
        refs = [_params.parse_param(nm, d) for nm in names]
        step_p = parametric_step(d, refs)
        step_c = closed_loop_step(_params.apply_params(d, refs, vals))
        w = w0.copy()
        for k in range(4):
            a, b = step_p(w, k, vals), step_c(w, k)
            for va, vb in zip(a, b, strict=True):
                va, vb = np.asarray(va), np.asarray(vb)
                if exact:
                    assert np.array_equal(va, vb), (names, k)
                else:
                    np.testing.assert_allclose(va, vb, rtol=1e-13, atol=1e-15)
            w = np.asarray(a[0]).ravel()
        assert not np.array_equal(w, w0)


# ---------------------------------------------------------------------------
# Generated C
# ---------------------------------------------------------------------------

def _bitwise(a, b) -> bool:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and np.array_equal(a, b, equal_nan=True) and np.array_equal(
        np.signbit(a), np.signbit(b))


@pytest.fixture(scope="module")
def mx_builds(tmp_path_factory):
    root = tmp_path_factory.mktemp("graph")
    out = {}
    for name, d in (("n5", n5({"substeps": 2})),
                    ("n6", fsmc_sym.load_design(EXAMPLES_DIR / "chain_n6.toml"))):
        b = cg.generate(d, root / name)
        out[name] = (d, b, cg.load_library(b))
    return out


@pytest.mark.parametrize("name", ["n5", "n6"])
def test_mx_c_equals_vm_bitwise(mx_builds, name):
    d, build, lib = mx_builds[name]
    assert build.graph == "mx"
    f = controller_function(d)
    rng = np.random.default_rng(11)
    for _ in range(5):
        x, xr, z, k = _random_inputs(d, rng)
        vm = [np.asarray(v).ravel() for v in f(x, xr, z, k)]
        c = [np.asarray(v).ravel() for v in lib["controller"](x, xr, z, k)]
        assert all(_bitwise(a, b) for a, b in zip(vm, c, strict=True))
    W, R = (np.asarray(v) for v in fsmc_sym.closed_loop_rollout(d)(initial_state(d), 0.0))
    Wc, Rc = lib.rollout(initial_state(d), 0.0)
    assert _bitwise(W, Wc) and _bitwise(R, Rc)
    assert np.all(np.isfinite(W))


def _controller_body(build) -> str:
    src = (build.out_dir / build.files["controller_gen"]).read_text()
    return src


@pytest.mark.parametrize("name", ["n5", "n6"])
def test_mx_c_one_update_pass_and_no_long_copies(mx_builds, name):
    d, build, _ = mx_builds[name]
    M = 3 ** d.n
    src = _controller_body(build)
    assert "in a faster loop order" in src          # the casadi_mtimes_dense rewrite
    bodies = re.findall(r"^static int casadi_f\d+\(.*?\n\}\n", src, re.S | re.M)
    body = "\n".join(bodies)
    # one fused rank-1 pass per subsystem writes the new Theta straight into the output
    assert body.count("casadi_fs_rank1(") == d.m
    # no copy, clear, dot or elementwise loop over 3^n entries (Theta'p is blocked)
    sizes = [int(n) for n in re.findall(r"casadi_(?:copy|clear)\(\w+, (\d+)", body)]
    sizes += [int(n) for n in re.findall(r"casadi_dot\((\d+), ", body)]
    assert len(sizes) > 10 and max(sizes) < M, max(sizes)
    assert not re.search(rf"i<{M}\b", body)


def _c_work(f: ca.Function) -> int:
    """The real work-vector length of f's generated C (``<name>_work``'s sz_w)."""
    cgen = ca.CodeGenerator("w", {"with_header": False})
    cgen.add(f)
    return int(re.search(r"\*sz_w = (\d+);", cgen.dump()).group(1))


@pytest.mark.parametrize("name", ["n5", "n6"])
def test_mx_work_vector_sizes(mx_builds, name):
    """Theta's updated copy (CasADi's output of the mac) is the only 3^n-long work vector."""
    d, _, lib = mx_builds[name]
    M, K = 3 ** d.n, 3 ** (d.n - 3)
    f = cg._graphs(d)["controller"]
    assert lib["controller"].sz_w == _c_work(f)
    assert M <= _c_work(f) < M + 4 * K + 60 * d.n + 100, _c_work(f)
    former = cg._cse(cg._densify(_former_controller(d)))
    assert _c_work(former) >= 2 * M                 # the former MX graph: p and temporaries


def _former_controller(d):
    """The former MX formulation (p formed, one dot of 3^n) for the work-size comparison."""
    from fsmc_sym.model import controller as ctl

    old = ctl._use_blocked
    ctl._use_blocked = lambda x, s: False
    try:
        return controller_function(d, ca.MX)
    finally:
        ctl._use_blocked = old


def test_mx_campaign_build_bitwise_equal_to_vm_parametric_step():
    """The campaign build (fsmc_sym.codegen._cbatch) of an MX design: its runs are the VM's
    parametric step iterated, bit for bit (with the rewrites of _cpost.mx_passes)."""
    from fsmc_sym.codegen._cbatch import batch_sources, load_batch_library

    d = n5()
    refs = [_params.parse_param(nm, d) for nm in ("beta", "k1[2]")]
    payload = batch_sources(d, refs)
    gen = next(t for name, t in payload["files"].items() if name.endswith("_batch_gen.c"))
    assert "casadi_fs_rank1(" in gen and "in a faster loop order" in gen
    lib = load_batch_library(payload)
    vals = [0.07, 0.3]
    w0 = initial_state(d)
    W, R = lib.prun(w0, vals, 6)
    step = parametric_step(d, refs)
    w = w0
    for k in range(6):
        w_next, rec = (np.asarray(v).ravel() for v in step(w, k, vals))
        assert _bitwise(W[:, k], w_next) and _bitwise(R[:, k], rec), k
        w = w_next


def test_mx_fast_and_float_builds(tmp_path):
    d = n5()
    f = controller_function(d)
    rng = np.random.default_rng(3)
    inputs = [_random_inputs(d, rng) for _ in range(3)]
    for mode, real, rtol in (("fast", "double", 1e-12), ("bitwise", "float", 2e-4)):
        b = cg.generate(d, tmp_path / f"{mode}_{real}", mode=mode, real=real)
        lib = cg.load_library(b)
        for x, xr, z, k in inputs:
            vm = [np.asarray(v).ravel() for v in f(x, xr, z, k)]
            c = [np.asarray(v, dtype=float).ravel() for v in lib["controller"](x, xr, z, k)]
            for a, bb in zip(vm, c, strict=True):
                np.testing.assert_allclose(bb, a, rtol=rtol, atol=rtol * 1e-2)


@pytest.mark.slow
def test_mx_sanitized_demo_runs_clean(mx_builds, tmp_path):
    """-fsanitize=address,undefined on the MX code (restrict helpers, fused rank-1 pass)."""
    _, build, _ = mx_builds["n5"]
    src = tmp_path / "san"
    src.mkdir()
    for role in ("header", "controller_gen", "loop_gen", "api", "main", "makefile"):
        shutil.copy2(build.path(role), src / build.files[role])
    san = "-fsanitize=address,undefined"
    mk = subprocess.run(["make", "-j2", f"CFLAGS=-std=c99 -O1 -g {san} -fno-sanitize-recover=all "
                         "-fno-omit-frame-pointer", f"LDFLAGS={san}"], cwd=src,
                        capture_output=True, text=True, timeout=300)
    assert mk.returncode == 0, mk.stderr
    env = dict(os.environ, ASAN_OPTIONS="detect_leaks=1:abort_on_error=0",
               UBSAN_OPTIONS="print_stacktrace=1")
    run = subprocess.run(["./fsmc_demo", "--steps", "40"], cwd=src, capture_output=True,
                         text=True, env=env, timeout=300)
    assert run.returncode == 0, run.stderr
    assert "runtime error" not in run.stderr and "Sanitizer" not in run.stderr


def test_cpost_rewrites_only_casadis_exact_text():
    """The bitwise-neutral rewrites match CasADi's text exactly, and leave SX code alone."""
    x = ca.MX.sym("x", 27, 9)
    y, z = ca.MX.sym("y", 9), ca.MX.sym("z", 27)
    f = ca.Function("f", [x, y, z], [ca.mtimes(x, y) + z])
    cgen = ca.CodeGenerator("t", {"with_header": False})
    cgen.add(f)
    raw = cgen.dump()
    # CasADi 3.6-3.8's text (fix_generated makes it static), else no rewrite would happen
    assert _cpost.MTIMES_DENSE[len("static "):] in raw
    sx = ca.SX.sym("s", 3)
    g = ca.Function("g", [sx], [ca.dot(sx, sx)])
    cgen = ca.CodeGenerator("u", {"with_header": False})
    cgen.add(g)
    text = cgen.dump()
    assert _cpost.mx_passes(text) == text
