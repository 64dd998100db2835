"""Tests of fsmc_sym.codegen.generator: generated C, compiled rollouts, VM equivalence, safety.

The C code is generated from the same CasADi graphs the VM evaluates (the
controller (15)/(17), reference model (2), plant (1) and closed loop of
equations.md sections 1-7), so the compiled rollout must agree with the VM
rollout to 1e-12 relative -- and, compiled without FMA contraction or fast-math,
bit for bit. Builds are shared per module (one gcc run per design).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from dataclasses import replace
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from conftest import EXAMPLES_DIR, make_small_design_dict

import fsmc_sym
from fsmc_cli.cli import main as cli_main
from fsmc_sym.base.errors import CodegenError, DesignError
from fsmc_sym.codegen import generator as cg
from fsmc_sym.design.schema import CodegenSettings

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is required")

EXAMPLE_STEMS = sorted(p.stem for p in EXAMPLES_DIR.glob("*.toml"))
SCALABLE = ("chain_n4", "chain_n6", "chain_n8")

#: IEEE edge values (equations.md: sign(NaN) is NaN, not +-1).
EDGE = (0.0, -0.0, np.inf, -np.inf, np.nan, 1e308, -1e308, 5e-324, -5e-324, 1e-300)


class _Builds:
    """Builds shared by the tests of this module, generated on first use."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self._cache: dict[str, tuple] = {}

    def get(self, key: str, design: fsmc_sym.Design | None = None, **kwargs):
        if key not in self._cache:
            if design is None:
                design = fsmc_sym.load_design(EXAMPLES_DIR / f"{key}.toml")
            build = cg.generate(design, self.root / key, **kwargs)
            self._cache[key] = (design, build, cg.load_library(build))
        return self._cache[key]


@pytest.fixture(scope="module")
def builds(tmp_path_factory) -> _Builds:
    return _Builds(tmp_path_factory.mktemp("codegen"))


def _vm_rollout(design: fsmc_sym.Design) -> tuple[np.ndarray, np.ndarray]:
    F = fsmc_sym.closed_loop_rollout(design)
    W, R = F(fsmc_sym.initial_state(design), 0.0)
    return np.asarray(W), np.asarray(R)


def _finite_prefix(W: np.ndarray, R: np.ndarray) -> int:
    """Number of leading steps whose state and record are all finite."""
    ok = np.all(np.isfinite(W), axis=0) & np.all(np.isfinite(R), axis=0)
    bad = np.flatnonzero(~ok)
    return int(bad[0]) if bad.size else W.shape[1]


def _bitwise_equal(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal values, NaN where NaN, and the same sign of every zero."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return (a.shape == b.shape and np.array_equal(a, b, equal_nan=True)
            and np.array_equal(np.signbit(a) | np.isnan(a), np.signbit(b) | np.isnan(b)))


def _assert_rollouts_agree(design, lib) -> bool:
    """VM vs C rollout: 1e-12 relative while finite, same finite horizon; returns bitwise."""
    W, R = _vm_rollout(design)
    Wc, Rc = lib.rollout(fsmc_sym.initial_state(design), 0.0)
    assert Wc.shape == W.shape and Rc.shape == R.shape
    kf = _finite_prefix(W, R)
    assert _finite_prefix(Wc, Rc) == kf, "C and VM become non-finite at different steps"
    np.testing.assert_allclose(Wc[:, :kf], W[:, :kf], rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(Rc[:, :kf], R[:, :kf], rtol=1e-12, atol=1e-300)
    # <prefix>_run (C loop over the step) gives the rollout's numbers for any horizon
    Wr, Rr = lib.run(fsmc_sym.initial_state(design), 0.0, W.shape[1])
    assert _bitwise_equal(Wr, Wc) and _bitwise_equal(Rr, Rc)
    return _bitwise_equal(Wc, W) and _bitwise_equal(Rc, R)


# ---------------------------------------------------------------------------
# Equivalence VM vs C
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("stem", EXAMPLE_STEMS)
def test_example_rollout_matches_vm(builds, stem, record_property):
    """Every example design: compiled rollout == VM rollout (issue item 3)."""
    design, build, lib = builds.get(stem)
    bitwise = _assert_rollouts_agree(design, lib)
    record_property("bitwise_identical", bitwise)
    # claimed in the header: no FMA contraction, no fast-math -> the same bits
    assert bitwise, f"{stem}: C rollout agrees to 1e-12 but is not bitwise identical"
    assert build.warnings == "", f"{stem}: compiler diagnostics:\n{build.warnings}"


@pytest.mark.parametrize("stem", SCALABLE)
def test_scalable_designs_graph_and_boundedness(builds, stem):
    """n = 4, 6, 8 generate, compile, match the VM (test above) and stay bounded 10000 steps."""
    design, build, _ = builds.get(stem)
    n = {"chain_n4": 4, "chain_n6": 6, "chain_n8": 8}[stem]
    assert design.n == n and all(s.fuzzy.n_rules == 3 ** n for s in design.subsystems)
    # the build follows the core's graph choice (design.codegen.graph = "auto")
    assert build.graph == ("sx" if fsmc_sym.model.controller.graph_type(design) is ca.SX else "mx")
    # the demo runs the same bits as the VM (test above); 10000 steps must stay bounded
    out = subprocess.run([str(build.demo), "--steps", "10000"], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0
    assert "completed 10000 steps" in out.stderr, out.stderr


def _random_design(seed: int) -> fsmc_sym.Design:
    """A randomly drawn small design (chain plant, 9 or 81 rules), possibly diverging."""
    rng = np.random.default_rng(seed)
    order = int(rng.integers(1, 3))
    n, M = 2 * order, 3 ** (2 * order)
    G_kind = ["scalar", "diagonal", "full"][seed % 3]
    if G_kind == "scalar":
        G = float(rng.uniform(0.3, 3.0))
    elif G_kind == "diagonal":
        G = rng.uniform(0.3, 3.0, M).tolist()
    else:
        A = rng.normal(size=(M, M))
        G = (A @ A.T / M + np.eye(M)).tolist()
    kinds = [{"kind": "constant", "value": float(rng.uniform(-0.3, 0.3))},
             {"kind": "sine", "amplitude": 0.3, "omega": float(rng.uniform(0.2, 2.0))},
             {"kind": "cosine", "amplitude": 0.2, "omega": 1.0, "phase": 0.3},
             {"kind": "step", "amplitude": 0.4, "start": 1.0, "offset": -0.1}]
    refs = [kinds[int(i)] for i in rng.integers(0, 4, 2)]
    overrides = [{"k1": float(rng.uniform(0, 2)), "k2": float(rng.uniform(0, 2)),
                  "alpha": float(rng.uniform(0.001, 1)), "beta": float(rng.uniform(0.05, 0.9)),
                  "eps_h": float(rng.uniform(0, 0.2)), "bbar": float(rng.uniform(1.0, 2.0))}
                 for _ in range(2)]
    raw = make_small_design_dict(order=order, membership=str(rng.choice(["gaussian",
                                                                           "triangular"])),
                                 switching=str(rng.choice(["sign", "sat"])),
                                 substeps=int(rng.integers(1, 4)), graph=["sx", "mx"][seed % 2],
                                 steps=80, G=G, references=refs, subsystem_overrides=overrides)
    raw["name"] = f"random_{seed}"
    raw["fuzzy"]["theta0"] = rng.normal(0, 0.2, M).tolist()
    raw["fuzzy"]["ghat0"] = float(rng.normal(0, 0.1))
    raw["simulation"]["x0"] = rng.uniform(-0.8, 0.8, n).tolist()
    return fsmc_sym.design_from_dict(raw)


#: Seeds of the random designs: 2 and 5 draw a full G of 81 x 81 (SX and MX: ~25 s each to
#: generate and compile), so they run with the slow tests; 11 and 14 draw a full G of 9 x 9
#: (MX and SX) for the default run. Seed s draws G scalar / diagonal / full for s % 3 = 0 / 1 /
#: 2 and SX / MX for s % 2 = 0 / 1.
_RANDOM_SEEDS = [0, 1, 3, 4, 11, 14] + [pytest.param(s, marks=pytest.mark.slow) for s in (2, 5)]


@pytest.mark.parametrize("seed", _RANDOM_SEEDS)
def test_random_design_rollout_matches_vm(builds, seed):
    """Randomly drawn designs (memberships, switching, G kinds, substeps, SX/MX)."""
    design = _random_design(seed)
    _, build, lib = builds.get(f"random_{seed}", design)
    assert _assert_rollouts_agree(design, lib), "not bitwise identical"
    assert build.warnings == ""


def _edge_cases(design: fsmc_sym.Design, seed: int = 0):
    """(x, xr, z, k) tuples with IEEE edge values in x, xr, z and k."""
    rng = np.random.default_rng(seed)
    n, nz = design.n, fsmc_sym.model.controller.adaptive_size(design)
    base = (rng.uniform(-0.5, 0.5, n), rng.uniform(-0.5, 0.5, n), rng.normal(0, 0.3, nz), 3.0)
    cases = [base]
    for v in EDGE:
        cases.append((np.full(n, v), base[1], base[2], base[3]))            # all of x
        for j in range(n):                                                    # one entry of x
            x = base[0].copy()
            x[j] = v
            cases.append((x, base[1], base[2], base[3]))
        xr = base[1].copy()
        xr[0] = v
        cases.append((base[0], xr, base[2], base[3]))
        z = base[2].copy()
        z[0] = v                                                              # ghat_1
        z[1 + int(rng.integers(0, nz - 1))] = v                               # a Theta entry
        cases.append((base[0], base[1], z, base[3]))
        cases.append((base[0], base[1], base[2], v))                          # k
    return cases


@pytest.mark.parametrize("stem", ["paper_numerical", "chain_n8", "random_1"])
def test_controller_edge_inputs_identical(builds, stem):
    """±0, ±inf, NaN, huge and subnormal inputs give the same bits in VM and C."""
    if stem.startswith("random"):
        design = _random_design(1)
        design, _, lib = builds.get(stem, design)
    else:
        design, _, lib = builds.get(stem)
    F = fsmc_sym.controller_function(design)
    with np.errstate(all="ignore"):
        for i, (x, xr, z, k) in enumerate(_edge_cases(design)):
            vm = [np.asarray(v) for v in F(x, xr, z, k)]
            c = lib.controller(x, xr, z, k)
            for name, a, b in zip(("u", "S", "z_next"), c, vm, strict=True):
                assert _bitwise_equal(a, b), f"case {i}: {name} differs (C {a.ravel()[:4]}, " \
                                             f"VM {b.ravel()[:4]})"


def test_sign_of_nan_is_nan(builds):
    """With k1 = k2 = 0 the control is u = ... - eps_h sgn(S): sgn(NaN) must give NaN (15)."""
    raw = make_small_design_dict(switching="sign", subsystem_overrides=[
        {"k1": 0.0, "k2": 0.0, "eps_h": 0.3}, {"k1": 0.0, "k2": 0.0, "eps_h": 0.3}])
    raw["name"] = "sign_nan"
    design, _, lib = builds.get("sign_nan", fsmc_sym.design_from_dict(raw))
    n, nz = design.n, fsmc_sym.model.controller.adaptive_size(design)
    x = np.array([np.nan, 0.1])
    u, S, _ = lib.controller(x, np.zeros(n), np.zeros(nz), 0.0)
    assert np.isnan(S[0, 0]) and np.isnan(u[0, 0]), "sign(NaN) must propagate NaN, not +-1"
    assert np.isfinite(u[1, 0])                         # subsystem 2 has S_2 finite
    # sgn(+0) = +0 and sgn(-0) = -0: u is the feedforward term exactly
    for zero in (0.0, -0.0):
        u, S, _ = lib.controller(np.full(n, zero), np.zeros(n), np.zeros(nz), 0.0)
        vm = fsmc_sym.controller_function(design)(np.full(n, zero), np.zeros(n),
                                                  np.zeros(nz), 0.0)
        assert _bitwise_equal(u, np.asarray(vm[0]))


def test_simulate_c_same_result_object(builds, tmp_path):
    """simulate_c returns the VM's SimulationResult, truncated at the same step."""
    for stem in ("paper_numerical", "chain_n4"):
        design = fsmc_sym.load_design(EXAMPLES_DIR / f"{stem}.toml")
        vm = fsmc_sym.simulate(design)
        c = cg.simulate_c(design, tmp_path / stem)
        assert c.backend == "c" and vm.backend == "vm"
        assert (c.diverged, c.diverged_at, c.reason, c.n_steps) == \
            (vm.diverged, vm.diverged_at, vm.reason, vm.n_steps)
        for f in ("k", "t", "y", "ybar", "e", "S", "u", "ghat", "theta_norm", "states"):
            np.testing.assert_allclose(getattr(c, f), getattr(vm, f), rtol=1e-12, atol=0)
        assert c.metadata["build_dir"] == str((tmp_path / stem).resolve())
    # the paper's example diverges under the faithful implementation (PREAMBLE): so does C
    assert fsmc_sym.simulate(fsmc_sym.load_design(EXAMPLES_DIR /
                                                  "paper_numerical.toml")).diverged


# ---------------------------------------------------------------------------
# The standalone program
# ---------------------------------------------------------------------------

def _copy_sources(build: cg.Build, dest: Path) -> Path:
    dest.mkdir(parents=True)
    for role in ("header", "controller_gen", "loop_gen", "api", "main", "makefile"):
        shutil.copy2(build.path(role), dest / build.files[role])
    return dest


@pytest.mark.parametrize("stem", ["paper_numerical", "chain_n4"])
def test_make_demo_csv_equals_fsmc_simulate_csv(builds, tmp_path, stem):
    """`make && ./fsmc_demo > out.csv` == `fsmc simulate` CSV, byte for byte."""
    design, build, _ = builds.get(stem)
    src = _copy_sources(build, tmp_path / "src")
    mk = subprocess.run(["make", "-j2"], cwd=src, capture_output=True, text=True, timeout=300)
    assert mk.returncode == 0, mk.stdout + mk.stderr
    assert "warning" not in (mk.stdout + mk.stderr).lower()
    run = subprocess.run(["./fsmc_demo"], cwd=src, capture_output=True, text=True, timeout=60)
    assert run.returncode == 0
    vm = fsmc_sym.simulate(design)
    vm.to_csv(tmp_path / "vm.csv")
    assert run.stdout == (tmp_path / "vm.csv").read_text()
    if vm.diverged:
        assert f"DIVERGED at step {vm.diverged_at}: {vm.reason}" in run.stderr
    else:
        assert f"completed {design.steps} steps" in run.stderr


@pytest.mark.parametrize("stem", ["paper_numerical", "chain_n8"])
def test_plain_gcc_werror_build(builds, tmp_path, stem):
    """`gcc -std=c99 -O2 -Wall -Wextra -Werror *.c -lm` builds the demo (SX and MX code)."""
    _, build, _ = builds.get(stem)
    src = _copy_sources(build, tmp_path / "src")
    cfiles = sorted(p.name for p in src.glob("*.c"))
    out = subprocess.run(["gcc", "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", *cfiles,
                          "-lm", "-o", "demo"], cwd=src, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0 and out.stderr == "", out.stderr
    run = subprocess.run(["./demo", "--steps", "3"], cwd=src, capture_output=True, text=True)
    assert run.returncode == 0 and len(run.stdout.splitlines()) == 4


@pytest.mark.slow
def test_sanitized_demo_runs_clean(builds, tmp_path):
    """-fsanitize=address,undefined: the demo runs clean, also through inf/NaN (divergence)."""
    for stem in ("paper_numerical", "chain_n4"):
        design, build, _ = builds.get(stem)
        diverges = fsmc_sym.simulate(design.with_steps(50)).diverged
        src = _copy_sources(build, tmp_path / stem)
        san = "-fsanitize=address,undefined"
        mk = subprocess.run(["make", "-j2", f"CFLAGS=-std=c99 -O1 -g {san} "
                             "-fno-sanitize-recover=all -fno-omit-frame-pointer",
                             f"LDFLAGS={san}"], cwd=src, capture_output=True, text=True,
                            timeout=300)
        assert mk.returncode == 0, mk.stderr
        env = dict(os.environ, ASAN_OPTIONS="detect_leaks=1:abort_on_error=0",
                   UBSAN_OPTIONS="print_stacktrace=1")
        for args in ([], ["--steps", "300"], ["--bench", "--steps", "50", "--repeat", "3"]):
            run = subprocess.run(["./fsmc_demo", *args], cwd=src, capture_output=True,
                                 text=True, env=env, timeout=120)
            # --bench refuses a loop that diverges within its steps (after an untimed,
            # checked run through the inf/NaN): exit 1, still sanitizer-clean
            refused = diverges and "--bench" in args
            assert run.returncode == (1 if refused else 0), run.stderr
            assert ("--bench refused" in run.stderr) == refused
            assert "runtime error" not in run.stderr and "Sanitizer" not in run.stderr


# ---------------------------------------------------------------------------
# Manifest, header, reuse, no heap
# ---------------------------------------------------------------------------

def test_manifest_contents_and_work_sizes(builds):
    design, build, lib = builds.get("paper_numerical")
    man = json.loads((build.out_dir / "manifest.json").read_text())
    assert man["design_hash"] == design.hash()
    assert man["casadi_version"] == ca.__version__
    gcc_line = subprocess.run(["gcc", "--version"], capture_output=True,
                              text=True).stdout.splitlines()[0]
    assert man["compiler"] == gcc_line
    assert man["cflags"] == list(cg.DEFAULT_CFLAGS)
    assert not any(f in man["cflags"] for f in ("-ffast-math", "-ffinite-math-only"))
    assert set(man["functions"]) == set(cg.ROLES)
    for role in cg.ROLES:
        info = man["functions"][role]
        assert info["name"] == f"{design.codegen.prefix}_{role}"
        f = lib[role]
        # sizes in the manifest are what the compiled <name>_work returns
        assert (f.sz_arg, f.sz_res, f.sz_iw, f.sz_w) == \
            (info["sz_arg"], info["sz_res"], info["sz_iw"], info["sz_w"])
        assert [[n, r, c] for n, r, c in f.inputs] == \
            [[a["name"], *a["size"]] for a in info["inputs"]]
        assert [[n, r, c] for n, r, c in f.outputs] == \
            [[a["name"], *a["size"]] for a in info["outputs"]]
    nw = 2 * design.n + fsmc_sym.model.controller.adaptive_size(design)
    assert man["functions"]["rollout"]["outputs"][0]["size"] == [nw, design.steps]
    for name, meta in man["files"].items():
        assert (build.out_dir / name).stat().st_size == meta["bytes"]


def test_header_documents_every_argument(builds):
    design, build, _ = builds.get("paper_numerical")
    h = build.path("header").read_text()
    P = design.codegen.prefix.upper()
    for role in cg.ROLES:
        info = build.functions[role]
        assert f"int {info.name}(const casadi_real** arg" in h
        for key in ("SZ_ARG", "SZ_RES", "SZ_IW", "SZ_W"):
            assert f"#define {P}_{role.upper()}_{key} {getattr(info, key.lower())}\n" in h
        for i, (nm, r, c) in enumerate(info.inputs):
            shape = f"[{r}]" if c == 1 else f"[{r} x {c}]"
            assert f"arg[{i}] {nm}{shape}" in h
        for i, (nm, r, c) in enumerate(info.outputs):
            shape = f"[{r}]" if c == 1 else f"[{r} x {c}]"
            assert f"res[{i}] {nm}{shape}" in h
    # state layout of equations.md section 1 and the adaptive layout
    assert "x[0] = y_{1,k}" in h and "x[1] = y_{1,k+1}" in h and "x[2] = y_{2,k}" in h
    assert "subsystem 2: z[82] = ghat_2, z[83..163] = Theta_2 (M_2 = 81 rules)" in h
    assert f"#define {P}_NW 172" in h and f"#define {P}_STEPS {design.steps}" in h


def test_no_heap_allocation_and_no_casadi_runtime(builds):
    for stem in ("paper_numerical", "chain_n8"):
        _, build, _ = builds.get(stem)
        for role in ("controller_gen", "loop_gen", "api"):
            text = build.path(role).read_text()
            for fn in ("malloc", "calloc", "realloc", "free("):
                assert fn not in text, f"{role} mentions {fn}"
            assert "#include <casadi" not in text
        nm = subprocess.run(["nm", "-D", "--undefined-only", str(build.library)],
                            capture_output=True, text=True)
        if nm.returncode == 0:
            undefined = nm.stdout
            for fn in ("malloc", "calloc", "realloc", "casadi"):
                assert f" {fn}" not in undefined.replace("U ", " "), undefined
        ldd = subprocess.run(["ldd", str(build.library)], capture_output=True, text=True)
        if ldd.returncode == 0:
            assert "casadi" not in ldd.stdout


def test_reuse_and_regeneration(tmp_path):
    raw = make_small_design_dict(steps=20)
    design = fsmc_sym.design_from_dict(raw)
    out = tmp_path / "b"
    b1 = cg.generate(design, out)
    assert not b1.reused and b1.compiled and b1.library.is_file() and b1.demo.is_file()
    mtimes = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    b2 = cg.generate(design, out)
    assert b2.reused and b2.library == b1.library and b2.compile_time_s == 0.0
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir()} == mtimes
    assert "reused" in b2.summary_text()
    # `make` in the build folder relinks the demo: the build is still reused
    mk = subprocess.run(["make"], cwd=out, capture_output=True, text=True, timeout=300)
    assert mk.returncode == 0, mk.stderr
    assert cg.generate(design, out).reused
    # force regenerates; a modified file invalidates; another design replaces the library
    assert not cg.generate(design, out, force=True).reused
    hdr = b1.path("header")
    hdr.write_text(hdr.read_text() + "\n/* edited */\n")
    assert not cg.generate(design, out).reused
    b5 = cg.generate(design.with_steps(30), out)
    assert not b5.reused and b5.library != b1.library and not b1.library.exists()
    assert b5.functions["rollout"].outputs[0][2] == 30
    assert not any(p.name.startswith(".fsmc-tmp-") for p in out.iterdir())
    # other flags: a new build; -ffast-math and friends are refused
    b6 = cg.generate(design.with_steps(30), out, cflags=("-std=c99", "-O1", "-fPIC"))
    assert not b6.reused and b6.cflags == ("-std=c99", "-O1", "-fPIC")
    for bad in ("-ffast-math", "-ffinite-math-only", "-Ofast"):
        with pytest.raises(CodegenError, match="not allowed"):
            cg.generate(design, tmp_path / "bad", cflags=("-O2", bad))
    # generate-only, then the CLI-style compile of the same design
    b7 = cg.generate(design, tmp_path / "nocc", compile=False)
    assert not b7.compiled and b7.library is None and (tmp_path / "nocc" / "main.c").is_file()
    with pytest.raises(CodegenError):
        cg.load_library(b7)
    assert cg.generate(design, tmp_path / "nocc").compiled


def test_blocked_dot_option_close_but_labelled(tmp_path):
    """blocked_dot (an alias of mode = "fast") stays within 1e-12 of the VM (not bitwise)."""
    design = fsmc_sym.design_from_dict(make_small_design_dict(order=2, graph="mx", steps=60))
    b = cg.generate(design, tmp_path / "bd", blocked_dot=True)
    assert b.manifest["reductions"] == "blocked8" and b.mode == "fast"
    assert "8 partial sums" in b.path("loop_gen").read_text()
    lib = cg.load_library(b)
    W, R = _vm_rollout(design)
    Wc, Rc = lib.rollout(fsmc_sym.initial_state(design), 0.0)
    np.testing.assert_allclose(Wc, W, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(Rc, R, rtol=1e-12, atol=1e-15)


# ---------------------------------------------------------------------------
# Names and paths
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("bad", ["1abc", "a-b", "int", "__x", "_Xy", "casadi_x", "ctl.x", "",
                                 "é", "a" * 41, "a b"])
def test_invalid_prefixes_rejected(bad):
    with pytest.raises(DesignError, match=r"codegen\.prefix"):
        cg.validate_prefix(bad)


def test_prefix_used_for_every_symbol(tmp_path):
    raw = make_small_design_dict(steps=10)
    raw["codegen"]["prefix"] = "ctl_1"
    design = fsmc_sym.design_from_dict(raw)
    b = cg.generate(design, tmp_path / "p")
    assert b.files["header"] == "ctl_1.h"
    assert {f.name for f in b.functions.values()} == {f"ctl_1_{r}" for r in cg.ROLES}
    lib = cg.load_library(b)
    u, _, z = lib.controller(np.zeros(design.n), np.zeros(design.n),
                             fsmc_sym.initial_adaptive_state(design), 0.0)
    assert u.shape == (2, 1) and z.shape == (fsmc_sym.model.controller.adaptive_size(design), 1)
    # a prefix that is not a C identifier never reaches the compiler
    bad = replace(design, codegen=CodegenSettings(prefix="ctl; system(1)"))
    with pytest.raises(DesignError, match=r"codegen\.prefix"):
        cg.generate(bad, tmp_path / "q")
    assert not (tmp_path / "q").exists()


def test_output_stays_inside_dir(tmp_path):
    design = fsmc_sym.design_from_dict(make_small_design_dict(steps=10))
    outside = tmp_path / "outside.txt"
    outside.write_text("precious")
    out = tmp_path / "sub" / "out"
    out.mkdir(parents=True)
    (out / "fsmc.h").symlink_to(outside)                       # escape attempt
    with pytest.raises(CodegenError, match="symbolic link"):
        cg.generate(design, out)
    assert outside.read_text() == "precious"
    assert sorted(p.name for p in out.iterdir()) == ["fsmc.h"]  # nothing else written
    (out / "fsmc.h").unlink()
    (out / "manifest.json").symlink_to(outside)
    with pytest.raises(CodegenError, match="symbolic link"):
        cg.generate(design, out)
    (out / "manifest.json").unlink()
    before = sorted(str(p) for p in tmp_path.rglob("*"))
    b = cg.generate(design, out)
    after = sorted(str(p) for p in tmp_path.rglob("*"))
    new = set(after) - set(before)
    assert new and all(Path(p).parent == out for p in new)
    assert b.out_dir == out.resolve()
    afile = tmp_path / "afile"
    afile.write_text("x")
    with pytest.raises(CodegenError, match="not a folder"):
        cg.generate(design, afile)


# ---------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------

def test_cli_codegen_and_simulate_backend_c(tmp_path, capsys):
    path = EXAMPLES_DIR / "paper_numerical.toml"
    out = tmp_path / "cbuild"
    assert cli_main(["codegen", str(path), "--out", str(out)]) == 0
    assert "compiled in" in capsys.readouterr().out
    assert cli_main(["codegen", str(path), "--out", str(out)]) == 0
    assert "reused" in capsys.readouterr().out
    for backend in ("vm", "c"):
        assert cli_main(["simulate", str(path), "--backend", backend, "--build-dir", str(out),
                         "--out", str(tmp_path / backend), "--no-figures"]) == 0
    capsys.readouterr()
    assert (tmp_path / "c" / "trajectory.csv").read_text() == \
        (tmp_path / "vm" / "trajectory.csv").read_text()
