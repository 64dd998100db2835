"""Tests of the embedded builds: float32 C, strict warnings, fast mode, Cortex-M4F under QEMU.

The controller step (15)/(17) with the basis (10) is generated in double or
float (``[codegen] real``), in bitwise or fast mode (``[codegen] mode``), for
the host or a Cortex-M4F (``target``). What must hold (issue 12):

* float: the closed loop stays within 1e-3 relative of the double one on every
  example and chain design that does not diverge, with the same converged /
  diverged verdict (and divergence step) on all of them;
* every generated .c compiles with gcc and clang at ``-std=c99 -Wall -Wextra
  -Wpedantic -Wconversion -Wshadow -Wdouble-promotion -Werror``, float and double;
* fast mode: within 1e-12 relative of the VM, same files and API;
* cortex-m4f: the demo ELF under QEMU prints the CSV of the host build of the same
  precision (within 1e-5 float / 1e-12 double relative per row), the footprint is in
  the manifest; bad targets, real types, missing tools and too-large designs exit 2.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import EXAMPLES_DIR, REPO_ROOT, make_small_design_dict, to_toml

import fsmc_sym
from fsmc_cli.cli import main as cli_main
from fsmc_sym.base.errors import DesignError, TargetError
from fsmc_sym.codegen import generator as cg
from fsmc_sym.codegen import targets
from verification.precision import FLOAT_RTOL, float_vs_double

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is required")

STRICT = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wshadow",
          "-Wdouble-promotion", "-Werror")

_HAVE_ARM = shutil.which("arm-none-eabi-gcc") is not None
_HAVE_QEMU = shutil.which("qemu-system-arm") is not None
needs_arm = pytest.mark.skipif(
    not _HAVE_ARM, reason="arm-none-eabi-gcc missing: Debian packages gcc-arm-none-eabi and "
                          "picolibc-arm-none-eabi")
needs_qemu = pytest.mark.skipif(
    not (_HAVE_ARM and _HAVE_QEMU),
    reason="arm-none-eabi-gcc or qemu-system-arm missing: Debian packages gcc-arm-none-eabi, "
           "picolibc-arm-none-eabi, qemu-system-arm")

FLOAT_DESIGNS = [*(f"examples/{p.stem}" for p in sorted(EXAMPLES_DIR.glob("*.toml"))),
                 "bench/designs/numerical_bounded"]


def _small(**kw) -> fsmc_sym.Design:
    return fsmc_sym.design_from_dict(make_small_design_dict(**kw))


def _csv(text: str) -> np.ndarray:
    lines = text.strip().splitlines()
    assert lines and lines[0].startswith("k,t,y1"), text[:200]
    return np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])


def _row_rel(a: np.ndarray, b: np.ndarray) -> float:
    assert a.shape == b.shape, (a.shape, b.shape)
    scale = np.maximum(np.max(np.abs(b), axis=1), np.finfo(float).tiny)
    return float(np.max(np.max(np.abs(a - b), axis=1) / scale))


# ---------------------------------------------------------------------------
# Design fields
# ---------------------------------------------------------------------------

def test_codegen_real_and_mode_fields():
    d = _small(steps=5)
    assert (d.codegen.real, d.codegen.mode) == ("double", "bitwise")
    raw = make_small_design_dict(steps=5)
    raw["codegen"].update({"real": "float", "mode": "fast"})
    d2 = fsmc_sym.design_from_dict(raw)
    assert (d2.codegen.real, d2.codegen.mode) == ("float", "fast")
    assert d2.hash() != d.hash()
    for key, bad in (("real", "half"), ("mode", "turbo"), ("real", 32)):
        raw = make_small_design_dict(steps=5)
        raw["codegen"][key] = bad
        with pytest.raises(DesignError, match=f"codegen.{key}"):
            fsmc_sym.design_from_dict(raw)


# ---------------------------------------------------------------------------
# float32 text and strict warnings
# ---------------------------------------------------------------------------

def test_float_code_has_no_double_literals_or_calls(tmp_path):
    b = cg.generate(_small(steps=5, graph="mx"), tmp_path / "f", compile=False, real="float")
    hdr = b.path("header").read_text()
    assert "#define casadi_real float" in hdr and "FSMC_REAL_IS_FLOAT" in hdr
    assert "casadi_real is float" in hdr
    for role in ("controller_gen", "loop_gen", "api"):
        code = re.sub(r"/\*.*?\*/", "", b.path(role).read_text(), flags=re.S)
        code = "\n".join(ln for ln in code.splitlines() if not ln.lstrip().startswith("#"))
        lits = re.findall(r"(?<![\w.])\d+\.\d*(?:e[+-]?\d+)?(?![\w.])", code)
        assert not lits, f"{role}: double literals {lits[:5]}"
        calls = re.findall(r"(?<![\w.])(exp|sin|cos|sqrt|fabs|fmax|fmin|tanh|pow)\s*\(", code)
        assert not calls, f"{role}: double math calls {calls[:5]}"
    assert b.manifest["real"] == "float"


@pytest.mark.slow
@pytest.mark.parametrize("compiler", ["gcc", "clang"])
def test_strict_warnings_float_and_double(tmp_path, compiler):
    if shutil.which(compiler) is None:
        pytest.skip(f"{compiler} missing: Debian package {compiler}")
    designs = {"sx": _small(steps=5), "mx": _small(steps=5, order=2, graph="mx")}
    n = 0
    for gname, d in designs.items():
        for real in ("double", "float"):
            for mode in ("bitwise", "fast"):
                out = tmp_path / f"{gname}_{real}_{mode}"
                b = cg.generate(d, out, compile=False, real=real, mode=mode)
                for src in sorted(out.glob("*.c")):
                    p = subprocess.run([compiler, *STRICT, "-c", "-o", "/dev/null", src.name],
                                       cwd=out, capture_output=True, text=True, timeout=300)
                    assert p.returncode == 0, f"{compiler} {b.real} {b.mode} {gname} " \
                                              f"{src.name}:\n{p.stderr[-3000:]}"
                    n += 1
    assert n == 2 * 2 * 2 * 4


# ---------------------------------------------------------------------------
# float versus double closed loop
# ---------------------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("rel", FLOAT_DESIGNS)
def test_float_closed_loop_within_bound_of_double(tmp_path, rel):
    design = fsmc_sym.load_design(REPO_ROOT / f"{rel}.toml")
    dres = cg.simulate_c(design, tmp_path / "d", real="double")
    fres = cg.simulate_c(design, tmp_path / "f", real="float")
    cmp = float_vs_double(dres, fres, design)
    assert cmp["same_verdict"], cmp["statement"]
    conv = cmp["convergence_verdicts"]
    assert conv[0] == conv[1] and conv[0] in ("PASS", "FAIL")
    assert fres.diverged_at == dres.diverged_at and fres.n_steps == dres.n_steps
    if dres.diverged_at is None:
        assert cmp["max_rel_diff"] <= FLOAT_RTOL, cmp["statement"]
    assert cmp["passed"]
    # the float run really is float32: not bitwise equal to the double one
    assert cmp["max_rel_diff"] > 0
    assert np.all(fres.u[: fres.n_steps] == fres.u[: fres.n_steps].astype(np.float32))


def test_float_vs_double_detects_a_different_verdict():
    d = _small(steps=20)
    a = fsmc_sym.simulate(d)
    same = float_vs_double(a, fsmc_sym.simulate(d))
    assert same["passed"] and same["same_verdict"] and same["max_rel_diff"] == 0
    short = float_vs_double(a, fsmc_sym.simulate(d.with_steps(10)))   # 10 steps against 20
    assert not short["same_verdict"] and not short["passed"]
    assert "DIFFERENT verdicts" not in same["statement"]


# ---------------------------------------------------------------------------
# fast mode
# ---------------------------------------------------------------------------

def test_fast_mode_within_1e12_of_vm_same_api(tmp_path):
    raw = make_small_design_dict(order=2, graph="mx", steps=80)
    raw["codegen"]["mode"] = "fast"
    design = fsmc_sym.design_from_dict(raw)
    b = cg.generate(design, tmp_path / "fast")
    bit = cg.generate(design, tmp_path / "bit", mode="bitwise")
    assert b.mode == "fast" and "-O3" in b.cflags and "-O2" in bit.cflags
    assert set(b.files) == set(bit.files) and sorted(b.files.values()) == \
        sorted(bit.files.values())
    hdr = b.path("header").read_text()
    for sym in ("fsmc_controller_eval(", "fsmc_run(", "fsmc_step_eval("):
        assert sym in hdr
    assert "8 partial sums" in b.path("controller_gen").read_text()
    # the MX adaptive law (17): the rank-1 update and the output copy in one pass
    assert "in one pass (the same operations)" in b.path("controller_gen").read_text()
    vm = fsmc_sym.simulate(design)
    lib = cg.load_library(b)
    W, _ = lib.run(vm.states[0], 0.0, vm.n_steps)
    ref = np.vstack([vm.states[1:].T])
    rel = np.max(np.abs(W - ref)) / np.max(np.abs(ref))
    assert 0 < rel <= 1e-12, rel          # reordered sums: close, and really not bitwise
    Wb, _ = cg.load_library(bit).run(vm.states[0], 0.0, vm.n_steps)
    assert np.array_equal(Wb, ref)


def test_fast_mode_sx_partial_sums_within_1e12_of_vm(tmp_path):
    """SX code: the Theta'p chains over 3^n rules become 4 partial sums (not bitwise)."""
    design = fsmc_sym.design_from_dict(make_small_design_dict(order=2, graph="sx", steps=80))
    b = cg.generate(design, tmp_path / "sxfast", mode="fast")
    assert "in 4 partial sums" in b.path("controller_gen").read_text()
    vm = fsmc_sym.simulate(design)
    W, R = cg.load_library(b).run(vm.states[0], 0.0, vm.n_steps)
    ref = vm.states[1:].T
    rel = np.max(np.abs(W - ref)) / np.max(np.abs(ref))
    assert 0 < rel <= 1e-12, rel
    assert np.max(np.abs(R[4 * design.m:5 * design.m].T - vm.u)) <= 1e-12 * np.max(
        np.abs(vm.u))


FAST_VARIANTS = {
    "mx-triangular-sign-substeps3": dict(order=2, graph="mx", membership="triangular",
                                         switching="sign", substeps=3),
    "mx-diagonal-G": dict(order=2, graph="mx", G=[1.0 + 0.01 * j for j in range(81)]),
    "mx-full-G": dict(order=1, graph="mx", G=(np.eye(9) + 0.05 * np.ones((9, 9))).tolist()),
    "sx-diagonal-G-substeps2": dict(order=2, graph="sx", substeps=2,
                                    G=[2.0 - 0.01 * j for j in range(81)]),
}


@pytest.mark.parametrize("variant", sorted(FAST_VARIANTS))
def test_fast_mode_variants_within_1e12_of_vm(tmp_path, variant):
    """The fast-mode text transforms on other graph shapes (sets, G, substeps, SX/MX)."""
    design = fsmc_sym.design_from_dict(make_small_design_dict(steps=60,
                                                              **FAST_VARIANTS[variant]))
    b = cg.generate(design, tmp_path / "v", mode="fast")
    vm = fsmc_sym.simulate(design)
    W, _ = cg.load_library(b).run(vm.states[0], 0.0, vm.n_steps)
    ref = vm.states[1:].T
    assert np.max(np.abs(W - ref)) <= 1e-12 * np.max(np.abs(ref))


# ---------------------------------------------------------------------------
# Cortex-M4F
# ---------------------------------------------------------------------------

@needs_qemu
@pytest.mark.slow
@pytest.mark.parametrize("real,rtol", [("float", 1e-5), ("double", 1e-12)])
def test_cortex_m4f_qemu_prints_the_host_csv(tmp_path, real, rtol):
    design = _small(steps=60)
    host = cg.generate(design, tmp_path / "host", real=real)
    hp = subprocess.run([str(host.demo)], capture_output=True, text=True, timeout=60)
    assert hp.returncode == 0
    b = cg.generate(design, tmp_path / "m4", real=real, target="cortex-m4f")
    assert b.target == "cortex-m4f" and b.library is None and b.demo.name == "fsmc_demo.elf"
    assert (tmp_path / "m4" / "fsmc_controller.o").is_file()
    man = b.manifest
    fp = man["footprint"]["controller"]
    assert fp["flash"] == fp["text"] + fp["data"] > 0 and fp["ram"] == fp["data"] + fp["bss"]
    assert fp["stack"] > 0 and man["target"]["name"] == "cortex-m4f"
    assert "-mfpu=fpv4-sp-d16" in b.cflags
    # the ELF is ARM code, the controller object too
    for f in (b.demo, tmp_path / "m4" / "fsmc_controller.o"):
        assert f.read_bytes()[:4] == b"\x7fELF" and f.read_bytes()[18] == 40   # EM_ARM
    # the API runs the ELF this process built
    r = cg.run_target_demo(b)
    assert r.returncode == 0
    # make -C DIR qemu: the CSV of the host build of the same precision
    mk = subprocess.run(["make", "-s", "-C", str(tmp_path / "m4"), "qemu"], capture_output=True,
                        text=True, timeout=300)
    assert mk.returncode == 0, mk.stderr[-2000:]
    assert "completed 60 steps" in mk.stderr
    q, h = _csv(mk.stdout), _csv(hp.stdout)
    assert q.shape == h.shape == (60, 2 + 6 * design.m)
    assert _row_rel(q, h) <= rtol
    assert np.array_equal(_csv(r.stdout), q)
    assert cg.generate(design, tmp_path / "m4", real=real, target="cortex-m4f").reused
    # make -C DIR qemu-csv, from a clean folder: qemu.csv is the CSV alone (the build and
    # make's own lines stay out of it), the same as make -s qemu's stdout
    m4 = tmp_path / "m4"
    assert subprocess.run(["make", "-s", "-C", str(m4), "clean"], timeout=60).returncode == 0
    mk2 = subprocess.run(["make", "-C", str(m4), "qemu-csv"], capture_output=True, text=True,
                         timeout=300)
    assert mk2.returncode == 0, mk2.stderr[-2000:]
    assert (m4 / "qemu.csv").read_text() == mk.stdout
    assert "Entering directory" not in (m4 / "qemu.csv").read_text()
    # a planted ELF in the build folder is never run (the emulator gives it the host's files)
    b.demo.write_bytes(b"\x7fELF planted" + bytes(64))
    with pytest.raises(TargetError, match="refusing to run"):
        cg.run_target_demo(b)


@needs_arm
def test_paper_numerical_float_footprint(tmp_path, capsys):
    """fsmc codegen --target cortex-m4f --real float: <= 32 KiB flash, <= 4 KiB RAM."""
    out = tmp_path / "pn"
    assert cli_main(["codegen", str(EXAMPLES_DIR / "paper_numerical.toml"), "--out", str(out),
                     "--target", "cortex-m4f", "--real", "float"]) == 0
    text = capsys.readouterr().out
    assert "controller on cortex-m4f: flash" in text and "stack" in text
    man = json.loads((out / "manifest.json").read_text())
    assert man["real"] == "float" and man["target"]["name"] == "cortex-m4f"
    c = man["footprint"]["controller"]
    assert 0 < c["flash"] <= 32 * 1024, c
    assert c["ram"] <= 4 * 1024, c
    assert 0 < c["stack"] < 4 * 1024 and not c["stack_dynamic"], c
    assert (out / "fsmc_controller.o").is_file() and (out / "fsmc_demo.elf").is_file()


def test_targets_table_and_errors(tmp_path, monkeypatch):
    assert targets.get_target("host").cross is False
    m4 = targets.get_target("cortex-m4f")
    assert m4.cross and "-mfloat-abi=hard" in m4.arch_flags
    with pytest.raises(TargetError, match="unknown target 'avr'"):
        cg.generate(_small(steps=5), tmp_path / "x", target="avr")
    with pytest.raises(TargetError, match="unknown real type 'half'"):
        cg.generate(_small(steps=5), tmp_path / "x", real="half")
    with pytest.raises(TargetError, match="unknown mode"):
        cg.generate(_small(steps=5), tmp_path / "x", mode="turbo")
    # a missing cross compiler names the Debian package
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    with pytest.raises(TargetError, match="gcc-arm-none-eabi"):
        cg.generate(_small(steps=5), tmp_path / "x", target="cortex-m4f")


def test_cli_exit_2_on_bad_target_real_and_missing_tools(tmp_path, monkeypatch, capsys):
    path = tmp_path / "d.toml"
    path.write_text(to_toml(make_small_design_dict(steps=5)))
    out = str(tmp_path / "o")
    assert cli_main(["codegen", str(path), "--out", out, "--target", "pic16"]) == 2
    assert "unknown target 'pic16'" in capsys.readouterr().err
    assert cli_main(["codegen", str(path), "--out", out, "--real", "long double"]) == 2
    assert "unknown real type" in capsys.readouterr().err
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    assert cli_main(["codegen", str(path), "--out", out, "--target", "cortex-m4f"]) == 2
    err = capsys.readouterr().err
    assert "gcc-arm-none-eabi" in err and "Traceback" not in err


@needs_arm
def test_too_large_for_the_target_exits_2(tmp_path, monkeypatch, capsys):
    tiny = targets.TARGETS["cortex-m4f"].with_memory(4096, 256)
    design = _small(steps=5)
    with pytest.raises(TargetError, match=r"too large .*flash \d+ B .* of 4096 B"):
        cg.generate(design, tmp_path / "a", target=tiny)
    assert not (tmp_path / "a" / "manifest.json").exists()
    monkeypatch.setitem(targets.TARGETS, "cortex-m4f", tiny)
    path = tmp_path / "d.toml"
    path.write_text(to_toml(make_small_design_dict(steps=5)))
    assert cli_main(["codegen", str(path), "--out", str(tmp_path / "b"), "--target",
                     "cortex-m4f"]) == 2
    err = capsys.readouterr().err
    assert "too large" in err and "of 256 B" in err and "Traceback" not in err


@needs_qemu
def test_missing_qemu_names_the_package(tmp_path, monkeypatch):
    b = cg.generate(_small(steps=5), tmp_path / "m4", real="float", target="cortex-m4f")
    host = cg.generate(_small(steps=5), tmp_path / "h")
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    with pytest.raises(TargetError, match="qemu-system-arm"):
        cg.run_target_demo(b)
    with pytest.raises(TargetError, match="no demo ELF"):
        cg.run_target_demo(host)


def test_manifest_key_includes_real_mode_target(tmp_path):
    d = _small(steps=5)
    out = tmp_path / "b"
    b1 = cg.generate(d, out, compile=False)
    assert cg.generate(d, out, compile=False).reused
    b2 = cg.generate(d, out, compile=False, real="float")
    assert not b2.reused and b2.manifest["real"] == "float"
    b3 = cg.generate(d, out, compile=False, real="float", mode="fast")
    assert not b3.reused and b3.manifest["mode"] == "fast"
    assert b1.manifest["design_hash"] == b3.manifest["design_hash"]
    assert cg.generate(d, out, compile=False, real="float", mode="fast").reused


@pytest.mark.slow
def test_report_of_a_float_design_shows_float_vs_double(tmp_path):
    from verification.report import write_report

    raw = make_small_design_dict(steps=40)
    raw["codegen"]["real"] = "float"
    rep = write_report(fsmc_sym.design_from_dict(raw), tmp_path / "rep")
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "float32 versus double C: max relative difference" in md
    assert "bitwise identical: C and VM agree exactly" in md      # the double build vs the VM
    assert "float32 versus double C: max relative difference" in (
        tmp_path / "rep" / "index.html").read_text()
    fv = rep.equivalence["float_vs_double"]
    assert fv["passed"] and 0 < fv["max_rel_diff"] <= FLOAT_RTOL
    if _HAVE_ARM:
        assert "controller on cortex-m4f: flash" in md
    else:
        assert "footprint not measured" in md
    assert not any(p.name.startswith("fsmc-float-") for p in Path(tmp_path).iterdir())
