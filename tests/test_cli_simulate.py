"""The ``fsmc simulate`` command line: outputs of the paper runs and bad-design exits.

The three paper designs are run through the real console script (a subprocess); the
CSV must have exactly the documented header, the figures must exist as PNG and SVG,
and the printed summary must name the divergence step -- the same step, and the same
numbers, as :func:`fsmc_sym.simulate` in-process. A bad design must exit with 2 and
print the validation message on stderr. Wall-clock times of the paper runs are
recorded as test properties (``record_property``), never asserted.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import EXAMPLES_DIR, PAPER_EXAMPLES, assert_close, make_small_design_dict, to_toml

import fsmc_sym
from fsmc_cli import cli

CSV_HEADER = "k,t,y1,y2,ybar1,ybar2,e1,e2,S1,S2,u1,u2,ghat1,ghat2"
FIGURES = [f"{k}.{e}" for k in ("outputs", "sliding", "inputs", "adaptive") for e in ("png", "svg")]
BETA_MESSAGE = "subsystems[2].beta must be in (0, 1), got 1.2"


def _fsmc_command() -> list[str]:
    script = Path(sys.executable).with_name("fsmc")
    if script.exists():
        return [str(script)]
    found = shutil.which("fsmc")
    return [found] if found else [sys.executable, "-m", "fsmc_cli.cli"]


def _run(args: list[str], cwd: Path) -> tuple[subprocess.CompletedProcess, float]:
    env = dict(os.environ, MPLBACKEND="Agg")
    t0 = time.perf_counter()
    proc = subprocess.run([*_fsmc_command(), *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=120)
    return proc, time.perf_counter() - t0


def _bad_design_file(tmp_path: Path) -> Path:
    raw = make_small_design_dict()
    raw["subsystems"][1]["beta"] = 1.2
    path = tmp_path / "bad_beta.toml"
    path.write_text(to_toml(raw))
    return path


@pytest.mark.parametrize("name", PAPER_EXAMPLES)
def test_cli_simulate_paper_design(name, tmp_path, record_property):
    out = tmp_path / "out"
    proc, elapsed = _run(["simulate", str(EXAMPLES_DIR / f"{name}.toml"), "--out", str(out)],
                         tmp_path)
    record_property("cli_simulate_seconds", round(elapsed, 3))
    print(f"fsmc simulate {name}: {elapsed:.2f} s wall clock")
    assert proc.returncode == 0, proc.stderr
    # The in-process run gives the reference numbers.
    res = fsmc_sym.simulate(fsmc_sym.load_design(EXAMPLES_DIR / f"{name}.toml"))
    assert res.diverged, "the faithful implementation diverges on every paper design"
    # CSV: exact header, one row per kept step, the same numbers.
    lines = (out / "trajectory.csv").read_text().splitlines()
    assert lines[0] == CSV_HEADER
    assert len(lines) - 1 == res.n_steps == res.diverged_at
    data = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1, ndmin=2)
    assert_close(data[:, 0], np.arange(res.n_steps), rtol=0, atol=0, what="k column")
    for j, f in enumerate(("y", "ybar", "e", "S", "u", "ghat")):
        assert_close(data[:, 2 + 2 * j:4 + 2 * j], getattr(res, f), rtol=0, atol=0,
                     what=f"CSV {f} vs in-process simulate")
    assert (out / "trajectory.npz").is_file()
    for fig in FIGURES:
        p = out / fig
        assert p.is_file() and p.stat().st_size > 0, f"missing figure {fig}"
    assert (out / "outputs.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "<svg" in (out / "outputs.svg").read_text()[:3000]
    # Summary with the divergence step.
    assert f"design {name} (vm backend): {res.n_steps}/{res.steps_requested} steps" in proc.stdout
    assert f"DIVERGED at step {res.diverged_at}: {res.reason}" in proc.stdout
    assert proc.stderr == ""


def test_cli_simulate_options(tmp_path):
    design = str(EXAMPLES_DIR / "paper_numerical.toml")
    out = tmp_path / "short"
    assert cli.main(["simulate", design, "--out", str(out), "--steps", "3", "--no-figures"]) == 0
    lines = (out / "trajectory.csv").read_text().splitlines()
    assert lines[0] == CSV_HEADER and len(lines) == 4
    assert not any((out / f).exists() for f in FIGURES)
    out2 = tmp_path / "fail"
    assert cli.main(["simulate", design, "--out", str(out2), "--no-figures",
                     "--fail-on-divergence"]) == 1
    assert cli.main(["simulate", design, "--out", str(out2), "--no-figures", "--steps", "3",
                     "--fail-on-divergence"]) == 0


def test_cli_bad_design_exits_2_with_message(tmp_path, capsys):
    path = _bad_design_file(tmp_path)
    out = tmp_path / "out"
    assert cli.main(["simulate", str(path), "--out", str(out)]) == 2
    captured = capsys.readouterr()
    assert captured.err == f"fsmc: error: bad design: {BETA_MESSAGE}\n"
    assert captured.out == ""
    assert not out.exists()


def test_cli_bad_design_process_exit_code(tmp_path):
    proc, _ = _run(["simulate", str(_bad_design_file(tmp_path)), "--out", "o"], tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.strip() == f"fsmc: error: bad design: {BETA_MESSAGE}"
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize(("content", "message"), [
    ('name = "x"\n[simulation\n', r"not valid TOML"),
    (None, r"cannot read design file"),
])
def test_cli_unreadable_design_exits_2(content, message, tmp_path, capsys):
    path = tmp_path / "d.toml"
    if content is not None:
        path.write_text(content)
    assert cli.main(["simulate", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("fsmc: error: bad design: ")
    assert message.replace("\\", "") in err


def test_cli_bad_steps_exits_2(capsys, tmp_path):
    """A bad --steps is the flag's error, never labelled "bad design"."""
    with pytest.raises(SystemExit) as info:
        cli.main(["simulate", str(EXAMPLES_DIR / "paper_numerical.toml"), "--steps", "0",
                  "--no-figures"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "argument --steps: must be >= 1, got '0'" in err and "bad design" not in err
    assert cli.main(["codegen", str(EXAMPLES_DIR / "paper_numerical.toml"), "--steps", "20001",
                     "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("fsmc: error: bad argument: --steps must be <= 20000")
    assert not (tmp_path / "c").exists()


def test_cli_help_states_the_steps_caps(capsys):
    with pytest.raises(SystemExit):
        cli.main(["simulate", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert f"1 to {cli.limits.MAX_STEPS}; at most {cli.limits.MAX_CODEGEN_STEPS} where C code" \
        in text


def test_cli_closed_stdout_pipe_is_quiet_with_sigpipe_status(tmp_path):
    """`fsmc simulate ... | head -0`: no "Broken pipe" message, exit 128 + SIGPIPE."""
    import signal
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "fsmc_cli", "simulate", str(EXAMPLES_DIR /
           "paper_numerical.toml"), "--no-figures", "--out", str(tmp_path / "o")]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.close()                       # the reader is gone before the first line
    _, err = p.communicate(timeout=120)
    assert p.returncode == 128 + signal.SIGPIPE
    assert err == b""


def test_cli_json_below_a_file_names_the_file(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert cli.main(["verify", str(EXAMPLES_DIR / "paper_numerical.toml"), "--json",
                     str(blocker / "v.json")]) == 2
    err = capsys.readouterr().err
    assert f"--json: cannot write '{blocker / 'v.json'}': '{blocker}' is a file, not a folder" \
        in err


def test_cli_bad_arguments_exit_2(capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(["simulate"])
    assert info.value.code == 2
    assert "DESIGN.toml" in capsys.readouterr().err


def test_cli_string_plant_option_exits_2(tmp_path, capsys):
    # A string in a plant option (chain coupling = "1+1") is a bad design: exit 2 with a
    # message, not a traceback.
    raw = make_small_design_dict()
    raw["plant"]["options"]["coupling"] = "1+1"
    path = tmp_path / "coupling.toml"
    path.write_text(to_toml(raw))
    assert cli.main(["simulate", str(path), "--no-figures", "--out", str(tmp_path / "o")]) == 2
    assert "option coupling" in capsys.readouterr().err
