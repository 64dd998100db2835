"""The target build the header documents, and the standalone demo's argument errors.

``<prefix>.h`` names the files a target compiles for the controller alone (the
controller step, control law (15) and adaptive law (17)) and the macro that
selects that build. These tests compile and link exactly those files, by the
command the header prints, with a small application, and compare the control
it computes with the CasADi VM bit for bit; ``make controller`` must give the
same object. The demo ``fsmc_demo`` must say why it refuses an argument, and
``--bench`` must refuse a closed loop that diverges within the steps it times.
"""

from __future__ import annotations

import re
import shlex
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import EXAMPLES_DIR

import fsmc_sym
from fsmc_sym.codegen import generator as cg
from fsmc_sym.model import controller as mc

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is required")

_APP = r"""#include <stdio.h>
#include "fsmc.h"

int main(void) {
  casadi_real u[FSMC_M], S[FSMC_M], z_next[FSMC_NZ];
  int i, flag = fsmc_controller_eval(fsmc_x0, fsmc_xr0, fsmc_z0, 0.0, u, S, z_next);
  if (flag) return 3;
  for (i = 0; i < FSMC_M; ++i) printf("u %a\n", (double)u[i]);
  for (i = 0; i < FSMC_M; ++i) printf("S %a\n", (double)S[i]);
  for (i = 0; i < FSMC_NZ; ++i) printf("z %a\n", (double)z_next[i]);
  return 0;
}
"""


@pytest.fixture(scope="module")
def paper_build(tmp_path_factory):
    """The paper's numerical example, generated (and compiled: the demo tests use it)."""
    design = fsmc_sym.load_design(EXAMPLES_DIR / "paper_numerical.toml")
    return design, cg.generate(design, tmp_path_factory.mktemp("target") / "c")


def _header_target(header: str) -> tuple[list[str], list[str]]:
    """The compile command of the header's ON THE TARGET section, and the files it names."""
    sec = header[header.index("ON THE TARGET"):]
    m = re.search(r"Compile exactly (\S+) and (\S+), with -D(\w+):", sec)
    assert m, "the header names the target's files and macro"
    cmd = re.search(r"^ \*\s+cc (-D\w+ -c .+)$", sec, flags=re.M)
    assert cmd, "the header prints the compile command"
    args = shlex.split(cmd.group(1))
    assert args == [f"-D{m.group(3)}", "-c", m.group(1), m.group(2)]
    return args, [m.group(1), m.group(2)]


def _vm_controller(design) -> dict[str, np.ndarray]:
    w0 = np.asarray(fsmc_sym.initial_state(design)).ravel()
    n, nz = design.n, mc.adaptive_size(design)
    x, xr, z = w0[:n], w0[n:2 * n], w0[2 * n:2 * n + nz]
    u, S, zn = (np.asarray(v).ravel() for v in mc.controller_function(design)(x, xr, z, 0.0))
    return {"u": u, "S": S, "z": zn}


def _parse_app(stdout: str) -> dict[str, np.ndarray]:
    out: dict[str, list[float]] = {"u": [], "S": [], "z": []}
    for line in stdout.splitlines():
        key, val = line.split()
        out[key].append(float.fromhex(val))
    return {k: np.array(v) for k, v in out.items()}


def _assert_same_bits(c: dict[str, np.ndarray], vm: dict[str, np.ndarray]) -> None:
    for key in ("u", "S", "z"):
        assert c[key].shape == vm[key].shape, key
        assert np.array_equal(c[key].view(np.uint64), vm[key].view(np.uint64)), key


def test_header_target_files_link_with_an_app(paper_build, tmp_path):
    """Exactly the files and the command fsmc.h names, plus app.c, link; the VM's bits."""
    design, build = paper_build
    header = build.path("header").read_text()
    args, files = _header_target(header)
    assert files == [build.files["controller_gen"], build.files["api"]]
    work = tmp_path / "target"
    work.mkdir()                       # only the header and the files it names
    for name in (build.files["header"], *files):
        shutil.copy2(build.path("header").parent / name, work / name)
    (work / "app.c").write_text(_APP)
    strict = ["-std=c99", "-O2", "-ffp-contract=off", "-Wall", "-Wextra", "-Werror"]
    cc = subprocess.run(["gcc", *strict, *args, "app.c"], cwd=work, capture_output=True,
                        text=True, timeout=300)
    assert cc.returncode == 0, cc.stderr
    objs = [Path(f).with_suffix(".o").name for f in [*files, "app.c"]]
    ld = subprocess.run(["gcc", "-o", "app", *objs, "-lm"], cwd=work, capture_output=True,
                        text=True, timeout=60)
    assert ld.returncode == 0, ld.stderr        # no undefined fsmc_step_checkout & co.
    run = subprocess.run(["./app"], cwd=work, capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    _assert_same_bits(_parse_app(run.stdout), _vm_controller(design))


def test_make_controller_builds_the_target_object(paper_build, tmp_path):
    """`make controller` gives <prefix>_controller.o, which links with app.c alone."""
    design, build = paper_build
    src = tmp_path / "src"
    src.mkdir()
    for role in ("header", "controller_gen", "loop_gen", "api", "main", "makefile"):
        shutil.copy2(build.path(role), src / build.files[role])
    mk = subprocess.run(["make", "-s", "controller"], cwd=src, capture_output=True, text=True,
                        timeout=300)
    assert mk.returncode == 0, mk.stderr
    obj = src / "fsmc_controller.o"
    nm = subprocess.run(["nm", "-u", str(obj)], capture_output=True, text=True, timeout=60)
    assert not [s for s in nm.stdout.split() if s.startswith("fsmc_")], nm.stdout
    assert not (src / "fsmc_loop_gen.o").exists()       # the loop code is not part of it
    (src / "app.c").write_text(_APP)
    ld = subprocess.run(["gcc", "-std=c99", "-Wall", "-Werror", "-o", "app", "app.c", obj.name,
                         "-lm"], cwd=src, capture_output=True, text=True, timeout=120)
    assert ld.returncode == 0, ld.stderr
    run = subprocess.run(["./app"], cwd=src, capture_output=True, text=True, timeout=60)
    _assert_same_bits(_parse_app(run.stdout), _vm_controller(design))


@pytest.mark.parametrize(("args", "message"), [
    (["--steps", "0"], "--steps must be an integer >= 1, found '0'"),
    (["--steps", "x7"], "--steps must be an integer >= 1, found 'x7'"),
    (["--repeat", "-1", "--bench"], "--repeat must be an integer >= 1, found '-1'"),
    (["--steps"], "--steps needs a value"),
    (["--stpes", "3"], "unknown argument '--stpes'"),
])
def test_demo_says_why_it_refuses_an_argument(paper_build, args, message):
    _, build = paper_build
    run = subprocess.run([str(build.demo), *args], capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and run.stdout == ""
    assert f"fsmc_demo: {message}" in run.stderr


def test_demo_bench_refuses_a_diverging_loop(paper_build):
    """--bench on the paper's example (it diverges): exit 1 naming the step; fewer steps time."""
    design, build = paper_build
    sim = fsmc_sym.simulate(design)
    assert sim.diverged
    run = subprocess.run([str(build.demo), "--bench"], capture_output=True, text=True,
                         timeout=60)
    assert run.returncode == 1 and run.stdout == ""
    assert (f"--bench refused: the closed loop DIVERGED at step {sim.diverged_at} of the "
            f"{design.steps} steps") in run.stderr
    m = re.search(r"--steps (\d+) or fewer stays finite", run.stderr)
    assert m
    ok = int(m.group(1))
    assert ok <= sim.diverged_at
    good = subprocess.run([str(build.demo), "--bench", "--steps", str(ok), "--repeat", "2"],
                          capture_output=True, text=True, timeout=60)
    assert good.returncode == 0 and f"steps={ok} repeat=2" in good.stdout
    assert np.isfinite(float(good.stdout.split("checksum=")[1]))
    bad = subprocess.run([str(build.demo), "--bench", "--steps", str(ok + 1)],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 1 and "DIVERGED" in bad.stderr
