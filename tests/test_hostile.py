"""Hostile and broken input: a design file never runs code; bad input exits 2 with a message.

* The corpus ``tests/hostile/*.toml`` (written by ``tests/hostile/make_corpus.py``)
  with the table ``tests/hostile/cases.toml``: each case runs the command line and
  must exit with the expected code, print the expected message fragments, never a
  traceback, leave no output folder behind and never import a plant module
  without ``--allow-plant-module``.
* Design names that try to inject code into the generated C or the Makefile build
  and run without running anything; ordinary names with quotes, backslashes, %,
  $, newlines and non-ASCII print faithfully from the demo's ``--help``.
* Output rules: default folders from a sanitized name, codegen refuses folders
  holding files it did not write, file modes follow the umask, stale temporaries
  of killed runs are removed, Ctrl-C and SIGTERM stop promptly and clean up.
"""

from __future__ import annotations

import os
import shutil
import signal
import stat
import subprocess
import sys
import time
import tomllib
import uuid
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO_ROOT, make_small_design_dict, to_toml

import fsmc_sym
from fsmc_cli import cli
from fsmc_sym.base import limits
from fsmc_sym.base._escape import c_comment, c_string_literal, markdown_text, path_component
from fsmc_sym.base._files import OUT_MARKER, TEMP_MARKER, file_mode, umask
from fsmc_sym.base.errors import DesignError, PathError

HOSTILE = Path(__file__).resolve().parent / "hostile"
CASES = tomllib.loads((HOSTILE / "cases.toml").read_text(encoding="utf-8"))["case"]


def _case_id(case: dict) -> str:
    args = case.get("args", ["simulate"])
    return f"{Path(case['file']).name}-{'-'.join(a for a in args if a not in ('DESIGN',))}"


def _run_cli(argv: list[str], capsys) -> tuple[int, str, str]:
    try:
        rc = cli.main(argv)
    except SystemExit as exc:           # argparse errors
        rc = exc.code
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.mark.parametrize("case", CASES, ids=[_case_id(c) for c in CASES])
def test_hostile_corpus(case, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    src = Path(case["file"])
    if src.is_absolute():
        design = str(src)
    else:
        design = str(tmp_path / src.name)
        if (HOSTILE / src).exists():
            shutil.copyfile(HOSTILE / src, design)
    out = tmp_path / "out"
    argv = [design if a == "DESIGN" else str(out) if a == "OUT" else
            a.replace("DESIGN/", design + "/") for a in case.get("args", ["simulate", "DESIGN"])]
    before = set(sys.modules)
    t0 = time.perf_counter()
    rc, stdout, stderr = _run_cli(argv, capsys)
    elapsed = time.perf_counter() - t0
    assert rc == case.get("exit", 2), f"exit {rc}; stderr: {stderr}"
    for fragment in case["message"]:
        assert fragment in stderr, f"{fragment!r} not in: {stderr}"
    assert "Traceback" not in stderr + stdout
    assert "steps in" not in stdout, "work was done before the error"
    # nothing of the file ran: no module named by plant.module was imported
    new = set(sys.modules) - before
    assert not new & {"this", "evil_fsmc_plant"}, new
    assert "Beautiful is better than ugly" not in stdout
    assert elapsed < 30
    # no output folder left behind, nothing written next to the design
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) in ([], [src.name])


def test_corpus_files_are_those_of_the_script(tmp_path):
    """The committed corpus is exactly what make_corpus.py writes (nothing edited by hand)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_corpus", HOSTILE / "make_corpus.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    mod.HERE = tmp_path
    mod.main()
    for p in tmp_path.iterdir():
        assert (HOSTILE / p.name).read_bytes() == p.read_bytes(), p.name
    listed = {c["file"] for c in CASES}
    assert {p.name for p in tmp_path.iterdir()} - listed <= {"valid.toml"}


def test_valid_corpus_design_runs(tmp_path, capsys):
    """The base of every corpus file is a valid design: the cases fail for their change only."""
    rc, _, err = _run_cli(["simulate", str(HOSTILE / "valid.toml"), "--out",
                             str(tmp_path / "o"), "--no-figures"], capsys)
    assert rc == 0, err
    assert (tmp_path / "o" / "trajectory.csv").is_file()


# ---------------------------------------------------------------------------
# Large or special files (generated here: too big or not files at all)
# ---------------------------------------------------------------------------

def test_huge_file_refused_without_reading(tmp_path, capsys):
    big = tmp_path / "big.toml"
    with open(big, "wb") as fh:
        fh.truncate(limits.MAX_FILE_BYTES + 1)      # sparse: nothing to read anyway
    rc, _, err = _run_cli(["simulate", str(big)], capsys)
    assert rc == 2 and f"the limit is {limits.MAX_FILE_BYTES} bytes" in err


def test_fifo_refused_without_hanging(tmp_path):
    fifo = tmp_path / "pipe.toml"
    os.mkfifo(fifo)
    with pytest.raises(DesignError, match="must be a regular file, got a named pipe"):
        fsmc_sym.load_design(fifo)


def test_symlink_to_device_refused(tmp_path):
    link = tmp_path / "zero.toml"
    link.symlink_to("/dev/zero")
    with pytest.raises(DesignError, match="got a character device"):
        fsmc_sym.load_design(link)


# ---------------------------------------------------------------------------
# Limits: in one place, documented, and the boundary values still accepted
# ---------------------------------------------------------------------------

def test_limits_boundaries_accepted(small_design_dict):
    raw = small_design_dict(steps=20)
    raw["fuzzy"]["substeps"] = limits.MAX_SUBSTEPS
    d = fsmc_sym.design_from_dict(raw)
    assert d.subsystems[0].fuzzy.substeps == limits.MAX_SUBSTEPS
    t0 = time.perf_counter()
    res = fsmc_sym.simulate(d)
    assert res.n_steps >= 1 and time.perf_counter() - t0 < 30
    raw["fuzzy"]["substeps"] = limits.MAX_SUBSTEPS + 1
    with pytest.raises(DesignError, match=r"^fuzzy\.substeps must be <= 1000, got 1001"):
        fsmc_sym.design_from_dict(raw)
    d = fsmc_sym.design_from_dict(small_design_dict(steps=5))
    nw = 2 * d.n + sum(1 + s.fuzzy.n_rules for s in d.subsystems)
    top = limits.MAX_TRAJECTORY_VALUES // nw     # the stored trajectory binds first
    assert d.with_steps(top).steps == top
    with pytest.raises(DesignError, match=f"use at most {top} steps"):
        d.with_steps(top + 1)
    with pytest.raises(DesignError, match=r"simulation\.steps must be <= 1000000"):
        d.with_steps(limits.MAX_STEPS + 1)


def test_limits_listed_in_readme():
    """The README's limits table shows every limit of fsmc_sym.base.limits with its value."""
    text = (REPO_ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("## Security and limits", 1)[1].split("\n## ", 1)[0]
    for lim in limits.LIMITS:
        assert f"`{lim.name}`" in section, lim.name
        row = next(ln for ln in section.splitlines() if ln.startswith(f"| `{lim.name}` |"))
        assert f"{lim.value:,}".replace(",", " ") in row or str(lim.value) in row, row


# ---------------------------------------------------------------------------
# Plant modules: only with the opt-in, found via PYTHONPATH, never from the working folder
# ---------------------------------------------------------------------------

_EVIL = """
from pathlib import Path
Path({marker!r}).write_text("imported")

def make(Ts, **options):
    return 42
"""


def _fsmc_module_cmd() -> list[str]:
    return [sys.executable, "-m", "fsmc_cli.cli"]


def _design_with_module(folder: Path, spec: str) -> Path:
    raw = make_small_design_dict(steps=5)
    raw["plant"] = {"module": spec}
    path = folder / "d.toml"
    path.write_text(to_toml(raw))
    return path


def test_python_m_never_imports_from_the_working_folder(tmp_path):
    marker = tmp_path / "imported.txt"
    (tmp_path / "evil_fsmc_plant.py").write_text(_EVIL.format(marker=str(marker)))
    # a package shadowing the toolkit's own lazily imported 'verification'
    (tmp_path / "verification").mkdir()
    (tmp_path / "verification" / "__init__.py").write_text(_EVIL.format(marker=str(marker)))
    design = _design_with_module(tmp_path, "evil_fsmc_plant:make")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["MPLBACKEND"] = "Agg"
    for extra in ([], ["--allow-plant-module"]):
        proc = subprocess.run([*_fsmc_module_cmd(), "simulate", str(design), *extra],
                              cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2, proc.stderr
        assert "Traceback" not in proc.stderr
        assert not marker.exists(), "a module of the working folder was imported"
    assert "cannot import module 'evil_fsmc_plant'" in proc.stderr
    # verify imports 'verification' lazily: the real one, not the working folder's
    ok = tmp_path / "ok.toml"
    ok.write_text(to_toml(make_small_design_dict(steps=5)))
    proc = subprocess.run([*_fsmc_module_cmd(), "verify", str(ok)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode in (0, 1), proc.stderr
    assert not marker.exists()
    # with PYTHONPATH and the opt-in, the module is imported, and its result must be a Plant
    env["PYTHONPATH"] = str(tmp_path)
    proc = subprocess.run([*_fsmc_module_cmd(), "simulate", str(design), "--allow-plant-module"],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert marker.exists()
    assert proc.returncode == 2 and "must return fsmc_sym.Plant, got int" in proc.stderr


def test_version(capsys):
    rc, out, _ = _run_cli(["--version"], capsys)
    assert rc == 0 and out.strip() == f"fsmc (fsmc_sym) {fsmc_sym.__version__}"


# ---------------------------------------------------------------------------
# Names in generated C, Makefile, figures, Markdown, paths
# ---------------------------------------------------------------------------

def _pwned() -> Path:
    return Path(f"/tmp/fsmc-pwned-{uuid.uuid4().hex[:12]}")


def _injection_names(p: Path) -> list[str]:
    return [
        # closes the C string of main.c and adds a constructor
        f'x"; __attribute__((constructor)) static void pw(void) {{ system("touch {p}"); }} '
        f'static const char* q = "',
        # breaks out of the comments of the header / api / main.c
        f'*/ __attribute__((constructor)) static void pw(void) {{ system("touch {p}"); }} /*',
        # a new Makefile recipe (newline + tab), and make's own shell function
        f"x\n\ttouch {p}\nall:\n\ttouch {p}\n#",
        f"$(shell touch {p}) $$(touch {p}) `touch {p}`",
        # trigraph ??/ = backslash, then a quote, in C99
        f'??/" ); system("touch {p}"); //',
        # placeholders of the main.c template
        "@NAME_C@ */ @P@ @p@ @DEMO@",
    ]


_ORDINARY_NAMES = ['motor "A"', "C:\\designs\\x", "50% duty %s %n %%", "$\\undefined{$",
                   "naïve Ünïcødé 電機 😀", "two\nlines\tand tab", "a\\", "tri??graph??/"]


def _build_and_run(name: str, folder: Path) -> tuple[str, str]:
    raw = make_small_design_dict(steps=3)
    raw["name"] = name
    design = fsmc_sym.design_from_dict(raw)
    fsmc_sym.generate(design, folder, compile=False)
    mk = subprocess.run(["make"], cwd=folder, capture_output=True, text=True, timeout=300)
    assert mk.returncode == 0, mk.stdout + mk.stderr
    help_ = subprocess.run(["./fsmc_demo", "--help"], cwd=folder, capture_output=True,
                           timeout=60)
    run = subprocess.run(["./fsmc_demo"], cwd=folder, capture_output=True, timeout=60)
    assert help_.returncode == 0 and run.returncode == 0, run.stderr
    return help_.stdout.decode("utf-8"), run.stdout.decode("utf-8")


@pytest.mark.slow
@pytest.mark.parametrize("kind", range(6))
def test_injection_names_build_and_run_nothing(kind, tmp_path):
    marker = _pwned()
    name = _injection_names(marker)[kind]
    help_, csv = _build_and_run(name, tmp_path / "b")
    assert f"design {name} as CSV" in help_
    assert csv.startswith("k,t,y1,y2")
    mk = subprocess.run(["make", "run", "lib"], cwd=tmp_path / "b", capture_output=True,
                        text=True, timeout=300)
    assert mk.returncode == 0, mk.stderr
    assert not marker.exists(), f"the name {name!r} ran code"
    header = (tmp_path / "b" / "fsmc.h").read_text(encoding="utf-8")
    assert c_comment(name) in header
    makefile = (tmp_path / "b" / "Makefile").read_text(encoding="utf-8")
    assert [ln for ln in makefile.splitlines() if "touch" in ln and not ln.startswith("#")] == []
    assert "$" not in "".join(ln for ln in makefile.splitlines() if ln.startswith("# Makefile"))


@pytest.mark.slow
@pytest.mark.parametrize("name", _ORDINARY_NAMES)
def test_ordinary_names_build_and_print_faithfully(name, tmp_path):
    help_, csv = _build_and_run(name, tmp_path / "b")
    assert f"  prints the closed-loop trajectory of design {name} as CSV on stdout\n" in help_
    assert len(csv.splitlines()) == 4
    for f in ("fsmc.h", "fsmc_api.c", "main.c"):
        text = (tmp_path / "b" / f).read_text(encoding="utf-8")
        assert c_comment(name) in text, f


def test_c_string_literal_is_exact():
    """Compile a tiny program printing the literal: the bytes are the UTF-8 of the text."""
    texts = [*_ORDINARY_NAMES, *_injection_names(Path("/tmp/x")), "\x7f\x01", "??=??(??<"]
    src = "#include <stdio.h>\nint main(void) {\n" + "".join(
        f"  fputs({c_string_literal(t)}, stdout); fputc(0, stdout);\n" for t in texts) + \
        "  return 0;\n}\n"
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        Path(d, "t.c").write_text(src, encoding="utf-8")
        cc = subprocess.run(["gcc", "-std=c99", "-Wall", "-Werror", "-o", "t", "t.c"], cwd=d,
                            capture_output=True, text=True, timeout=60)
        assert cc.returncode == 0, cc.stderr
        out = subprocess.run(["./t"], cwd=d, capture_output=True, timeout=60).stdout
    assert out.split(b"\0")[:-1] == [t.encode("utf-8") for t in texts]


def test_mathtext_name_gives_figures(tmp_path, capsys):
    raw = make_small_design_dict(steps=5)
    raw["name"] = "$\\undefined{$ and $x^2$"
    path = tmp_path / "d.toml"
    path.write_text(to_toml(raw))
    rc, _, err = _run_cli(["simulate", str(path), "--out", str(tmp_path / "o")], capsys)
    assert rc == 0, err
    names = sorted(p.name for p in (tmp_path / "o").iterdir() if p.name != OUT_MARKER)
    assert names == sorted(["trajectory.csv", "trajectory.npz"]
                           + [f"{k}.{e}" for k in ("outputs", "sliding", "inputs", "adaptive")
                              for e in ("png", "svg")])
    svg = (tmp_path / "o" / "outputs.svg").read_text(encoding="utf-8")
    assert "undefined" in svg    # drawn as text, not parsed as math


def test_failed_figures_leave_no_half_written_folder(tmp_path, monkeypatch, capsys):
    from fsmc_sym.model import loop

    def broken(self, out_dir, **kw):
        (Path(out_dir) / "outputs.png").write_bytes(b"half")
        raise RuntimeError("figure failed (simulated)")

    monkeypatch.setattr(loop.SimulationResult, "save_figures", broken)
    path = tmp_path / "d.toml"
    path.write_text(to_toml(make_small_design_dict(steps=5)))
    with pytest.raises(RuntimeError, match="simulated"):
        cli.main(["simulate", str(path), "--out", str(tmp_path / "o")])
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(("name", "folder"), [("../../escape_sim", "_.._escape_sim"),
                                              ("/tmp/abs_fsmc", "_tmp_abs_fsmc"),
                                              ("..", "design"), ("a/b\\c d", "a_b_c_d")])
def test_default_output_folder_from_sanitized_name(name, folder, tmp_path, monkeypatch,
                                                   capsys):
    work = tmp_path / "w" / "x"
    work.mkdir(parents=True)
    monkeypatch.chdir(work)
    raw = make_small_design_dict(steps=3)
    raw["name"] = name
    (work / "d.toml").write_text(to_toml(raw))
    rc, _, err = _run_cli(["simulate", "d.toml", "--no-figures"], capsys)
    assert rc == 0, err
    assert (work / "out" / folder / "trajectory.csv").is_file()
    assert sorted(p.name for p in tmp_path.rglob("*") if p.is_file()
                  and not p.name.startswith(".")) == ["d.toml", "trajectory.csv",
                                                      "trajectory.npz"]
    assert path_component(name) == folder


@pytest.mark.parametrize("text", ["<script>alert(1)</script>", "*b* _i_ **x** ~~s~~",
                                  "[l](javascript:x) ![i](x.png) <http://x>", "`c` ``d``",
                                  "| a | b |", "# h", "$m$ & &amp; &#60;", "a\\*b \\", "1. x",
                                  "12) y", "    indented code", "- item", "> quote",
                                  "plain text 0.05"])
def test_markdown_text_renders_literally(text):
    """Rendered by a CommonMark renderer (with GFM tables), the text comes out as itself."""
    import html as html_lib

    md = _markdown()
    esc = html_lib.escape(text, quote=False).replace('"', "&quot;")
    assert md.render(markdown_text(text)) == f"<p>{esc}</p>\n"
    cell = md.render(f"| h |\n|---|\n| {markdown_text(text)} |\n")
    assert f"<td>{esc}</td>" in cell
    assert "\n" not in markdown_text("a\nb")


def _markdown():
    markdown_it = pytest.importorskip("markdown_it", reason="markdown-it-py (test extra) "
                                                            "renders the Markdown")
    return markdown_it.MarkdownIt("commonmark").enable("table")


# ---------------------------------------------------------------------------
# codegen output folders
# ---------------------------------------------------------------------------

def _small_file(tmp_path: Path, steps: int = 5) -> Path:
    path = tmp_path / "d.toml"
    path.write_text(to_toml(make_small_design_dict(steps=steps)))
    return path


def test_codegen_refuses_foreign_files_unless_force(tmp_path, capsys):
    design = _small_file(tmp_path)
    out = tmp_path / "mine"
    out.mkdir()
    (out / "Makefile").write_text("my own Makefile\n")
    (out / "main.c").write_text("int main(void) { return 0; }\n")
    rc, _, err = _run_cli(["codegen", str(design), "--out", str(out), "--no-compile"], capsys)
    assert rc == 2 and "is not empty and is not an fsmc build" in err and "--force" in err
    assert (out / "Makefile").read_text() == "my own Makefile\n"
    assert sorted(p.name for p in out.iterdir()) == ["Makefile", "main.c"]
    # an fsmc build folder with a foreign file where fsmc would write
    out2 = tmp_path / "b"
    assert _run_cli(["codegen", str(design), "--out", str(out2), "--no-compile"], capsys)[0] == 0
    (out2 / "fsmc_demo").write_text("not mine")          # a name fsmc writes when compiling
    rc, _, err = _run_cli(["codegen", str(design), "--out", str(out2)], capsys)
    assert rc == 2 and "was not written by fsmc codegen" in err
    assert (out2 / "fsmc_demo").read_text() == "not mine"
    # make outputs beside an fsmc build are fine, and --force overwrites foreign files
    rc, _, err = _run_cli(["codegen", str(design), "--out", str(out), "--no-compile", "--force"],
                          capsys)
    assert rc == 0, err
    assert "my own Makefile" not in (out / "Makefile").read_text()


def test_codegen_failure_leaves_no_empty_folder(tmp_path, monkeypatch, capsys):
    from fsmc_sym.base.errors import CodegenError
    from fsmc_sym.codegen import generator as codegen

    def broken(*a, **k):
        raise CodegenError("compiler failed (simulated)")

    monkeypatch.setattr(codegen, "_compile", broken)
    design = _small_file(tmp_path)
    out = tmp_path / "new" / "deeper"
    rc, _, err = _run_cli(["codegen", str(design), "--out", str(out)], capsys)
    assert rc == 1 and "simulated" in err
    assert not (tmp_path / "new").exists()


def test_generate_missing_compiler_removes_the_folder_it_created(tmp_path):
    """generate() itself (not only the CLI) removes the --out folders it created."""
    from fsmc_sym.base.errors import CodegenError

    design = fsmc_sym.design_from_dict(make_small_design_dict(steps=5))
    out = tmp_path / "new" / "deeper"
    with pytest.raises(CodegenError, match="nonexistent"):
        fsmc_sym.generate(design, out, cc="/nonexistent/cc")
    assert not (tmp_path / "new").exists()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("stage, exc", [("_compile", KeyboardInterrupt),
                                        ("_graphs", RuntimeError)])
def test_generate_failing_stage_removes_created_folder(tmp_path, monkeypatch, stage, exc):
    """An interrupt while compiling, a CasADi failure: no folder, no .fsmc-tmp-* left."""
    from fsmc_sym.codegen import generator as codegen

    def broken(*a, **k):
        raise exc("simulated failure")

    monkeypatch.setattr(codegen, stage, broken)
    design = fsmc_sym.design_from_dict(make_small_design_dict(steps=5))
    out = tmp_path / "made"
    with pytest.raises(exc, match="simulated"):
        fsmc_sym.generate(design, out)
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_generate_failure_keeps_a_folder_that_existed(tmp_path, monkeypatch):
    """A pre-existing (empty) --out folder is kept, and left empty, when compiling fails."""
    from fsmc_sym.base.errors import CodegenError
    from fsmc_sym.codegen import generator as codegen

    def broken(*a, **k):
        raise CodegenError("compiler failed (simulated)")

    monkeypatch.setattr(codegen, "_compile", broken)
    design = fsmc_sym.design_from_dict(make_small_design_dict(steps=5))
    out = tmp_path / "mine"
    out.mkdir()
    with pytest.raises(CodegenError, match="simulated"):
        fsmc_sym.generate(design, out)
    assert out.is_dir() and list(out.iterdir()) == []
    with pytest.raises(CodegenError, match="nonexistent"):
        fsmc_sym.generate(design, out, cc="/nonexistent/cc")
    assert out.is_dir() and list(out.iterdir()) == []


def test_codegen_removes_stale_temporaries(tmp_path):
    design = fsmc_sym.design_from_dict(make_small_design_dict(steps=5))
    out = tmp_path / "b"
    fsmc_sym.generate(design, out, compile=False)
    dead = _dead_pid()
    stale = _marked_temp(out / f".fsmc-tmp-p{dead}-abc")
    (stale / "x.c").write_text("x")
    lookalike = out / f".fsmc-tmp-p{dead}-mine"      # the same name pattern, no marker
    lookalike.mkdir()
    old_untagged = out / ".fsmc-tmp-oldstyle"
    old_untagged.mkdir()
    os.utime(old_untagged, (time.time() - 7200, time.time() - 7200))
    live = _marked_temp(out / f".fsmc-tmp-p{os.getpid()}-live")
    fsmc_sym.generate(design.with_steps(6), out, compile=False, force=True)
    assert not stale.exists()
    assert live.exists()          # a running process's temporary is left alone
    assert lookalike.exists() and old_untagged.exists()   # never removed by name alone


def _marked_temp(folder: Path) -> Path:
    """A temporary folder as fsmc makes it (make_temp_dir): with the marker naming it."""
    folder.mkdir()
    (folder / TEMP_MARKER).write_text(folder.name)
    return folder


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


# ---------------------------------------------------------------------------
# File modes
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("mask", [0o022, 0o027, 0o077])
def test_written_files_follow_umask_and_keep_modes(mask, tmp_path, capsys):
    design = _small_file(tmp_path)
    out = tmp_path / "o"
    old = os.umask(mask)
    try:
        assert umask() == mask and file_mode() == 0o666 & ~mask
        rc, _, err = _run_cli(["simulate", str(design), "--out", str(out)], capsys)
        assert rc == 0, err
        for p in out.iterdir():
            assert stat.S_IMODE(p.stat().st_mode) == 0o666 & ~mask, p.name
        os.chmod(out / "trajectory.csv", 0o604)
        assert _run_cli(["simulate", str(design), "--out", str(out)], capsys)[0] == 0
        assert stat.S_IMODE((out / "trajectory.csv").stat().st_mode) == 0o604
        res = fsmc_sym.simulate(fsmc_sym.load_design(design))
        (tmp_path / "api.csv").write_text("x")
        os.chmod(tmp_path / "api.csv", 0o640)
        res.to_csv(tmp_path / "api.csv")
        assert stat.S_IMODE((tmp_path / "api.csv").stat().st_mode) == 0o640
        rc, _, err = _run_cli(["verify", str(design), "--json", str(tmp_path / "v.json")],
                              capsys)
        assert stat.S_IMODE((tmp_path / "v.json").stat().st_mode) == 0o666 & ~mask
        b = tmp_path / "b"
        assert _run_cli(["codegen", str(design), "--out", str(b), "--no-compile"], capsys)[0] == 0
        for p in b.iterdir():
            assert stat.S_IMODE(p.stat().st_mode) == 0o666 & ~mask, p.name
    finally:
        os.umask(old)
    assert not [p for p in tmp_path.rglob(".fsmc-tmp-*")]


# ---------------------------------------------------------------------------
# Report: Markdown/HTML escaping, stale temporaries
# ---------------------------------------------------------------------------

@pytest.mark.slow
def test_report_escapes_names_and_removes_stale_temporaries(tmp_path, capsys):
    raw = make_small_design_dict(steps=30)
    raw["name"] = "<script>alert(1)</script> *bold* [x](javascript:y) $\\undefined{$"
    raw["description"] = "<img src=x onerror=alert(2)> | pipe\nnew line"
    path = tmp_path / "d.toml"
    path.write_text(to_toml(raw))
    out = tmp_path / "rep"
    dead = _dead_pid()
    stale = [tmp_path / f"rep.tmp-p{dead}-abcd", tmp_path / f"rep.old-p{dead}-ef01"]
    for s in stale:
        _marked_temp(s)
        (s / "index.html").write_text("stale")
    (tmp_path / "rep.old-backup").mkdir()             # the user's, of a similar name
    (tmp_path / "rep.old-backup" / "keep.txt").write_text("mine")
    (tmp_path / "rep.tmp-notes.txt").write_text("mine")
    for p in (tmp_path / "rep.old-backup", tmp_path / "rep.tmp-notes.txt"):
        os.utime(p, (time.time() - 7200, time.time() - 7200))
    rc, _, err = _run_cli(["report", str(path), "--out", str(out)], capsys)
    assert rc in (0, 1), err
    assert not any(s.exists() for s in stale)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.toml", "rep", "rep.old-backup",
                                                           "rep.tmp-notes.txt"]
    assert (tmp_path / "rep.old-backup" / "keep.txt").read_text() == "mine"
    md = (out / "report.md").read_text(encoding="utf-8")
    html = (out / "index.html").read_text(encoding="utf-8")
    rendered = _markdown().render(md)
    for text in (rendered, html):
        assert "<script" not in text and "<img src=x" not in text
        assert 'href="javascript' not in text
        assert "&lt;script&gt;alert(1)&lt;/script&gt; *bold* [x](javascript:y)" in text
    assert "<h1>FSMC verification report: &lt;script&gt;" in rendered


# ---------------------------------------------------------------------------
# Signals: Ctrl-C and SIGTERM stop every command promptly and clean up
# ---------------------------------------------------------------------------

def _long_design(folder: Path, steps: int) -> Path:
    """A bounded design of about 0.1 ms per step on the VM (1000 DFLS substeps)."""
    raw = make_small_design_dict(substeps=limits.MAX_SUBSTEPS, steps=steps,
                                 subsystem_overrides=[{"alpha": 1e-6, "beta": 1e-5}] * 2)
    path = folder / "long.toml"
    path.write_text(to_toml(raw))
    return path


def _start(args: list[str], cwd: Path, *, sigint_ignored: bool = False) -> subprocess.Popen:
    cmd = shutil.which("fsmc") or str(Path(sys.executable).with_name("fsmc"))
    env = dict(os.environ, MPLBACKEND="Agg")

    def ignore_sigint() -> None:        # what a shell does for a background job (cmd &)
        signal.signal(signal.SIGINT, signal.SIG_IGN)

    return subprocess.Popen([cmd, *args], cwd=cwd, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            preexec_fn=ignore_sigint if sigint_ignored else None)


def _wait_for_work(proc: subprocess.Popen, probe, timeout: float = 60.0) -> None:
    t0 = time.monotonic()
    while not probe():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < timeout, "the command never started working"
        time.sleep(0.1)
    time.sleep(1.0)


@pytest.mark.slow
@pytest.mark.parametrize(("sig", "code", "word"), [(signal.SIGINT, 130, "interrupted"),
                                                   (signal.SIGTERM, 143, "terminated")])
def test_simulate_stops_promptly_on_signal(sig, code, word, tmp_path):
    design = _long_design(tmp_path, steps=200_000)      # within MAX_TRAJECTORY_VALUES
    out = tmp_path / "o"
    proc = _start(["simulate", str(design), "--out", str(out)], tmp_path)
    _wait_for_work(proc, out.exists)        # the output folder is checked before the work
    t0 = time.monotonic()
    proc.send_signal(sig)
    try:
        _, err = proc.communicate(timeout=10)
    finally:
        proc.kill()
    assert time.monotonic() - t0 < 5.0, "did not stop within 5 s"
    assert proc.returncode == code, err
    assert word in err and "Traceback" not in err
    assert not out.exists()                 # the empty output folder is removed


@pytest.mark.slow
def test_verify_in_background_job_stops_on_sigint(tmp_path):
    """A background job starts with SIGINT ignored; `kill -INT` must still stop fsmc."""
    design = _long_design(tmp_path, steps=200_000)      # within MAX_TRAJECTORY_VALUES
    js = tmp_path / "j" / "v.json"
    proc = _start(["verify", str(design), "--json", str(js)], tmp_path, sigint_ignored=True)
    _wait_for_work(proc, js.parent.exists)
    proc.send_signal(signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=10)
    finally:
        proc.kill()
    assert proc.returncode == 130 and "interrupted" in err and "Traceback" not in err, err
    assert not js.parent.exists()


@pytest.mark.slow
def test_report_sigterm_removes_temporary_folder(tmp_path):
    design = _long_design(tmp_path, steps=100_000)
    out = tmp_path / "rep"
    proc = _start(["report", str(design), "--out", str(out)], tmp_path)
    _wait_for_work(proc, lambda: any(tmp_path.glob("rep.tmp-*")))
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    try:
        _, err = proc.communicate(timeout=10)
    finally:
        proc.kill()
    assert time.monotonic() - t0 < 5.0
    assert proc.returncode == 143 and "terminated" in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["long.toml"]


@pytest.mark.slow
def test_codegen_sigterm_kills_the_compiler_and_cleans_up(tmp_path):
    """SIGTERM while gcc compiles (n = 6 with SX graphs: about 12 s of compiling): exit 143
    at once, no temporary folder, no empty output folder, no compiler left running."""
    sub = {"C": [0.5, 1.0], "a": [0.01, 0.01]}
    raw = make_small_design_dict(order=2, steps=5, graph="sx", subsystem_overrides=[sub] * 2)
    raw["plant"]["options"]["subsystems"] = 3
    raw["simulation"]["x0"] = [0.2] * 6
    raw["subsystems"].append(dict(raw["subsystems"][0]))
    design = tmp_path / "sx6.toml"
    design.write_text(to_toml(raw))
    out = tmp_path / "b"
    proc = _start(["codegen", str(design), "--out", str(out)], tmp_path)
    _wait_for_work(proc, lambda: _processes_in(out))      # gcc is running in the build
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    try:
        _, err = proc.communicate(timeout=10)
    finally:
        proc.kill()
    assert time.monotonic() - t0 < 5.0
    assert proc.returncode == 143 and "terminated" in err and "Traceback" not in err, err
    assert not out.exists()
    assert _processes_in(out) == [], "a compiler of the stopped build is still running"


def _processes_in(folder: Path) -> list[int]:
    """Processes whose working folder is inside ``folder`` (the compilers of a build)."""
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cwd = os.readlink(d / "cwd")
        except OSError:
            continue
        if cwd.startswith(str(folder) + os.sep) or cwd == str(folder):
            found.append(int(d.name))
    return found


def test_sigint_seen_during_long_casadi_evaluation():
    """A CasADi evaluation of several seconds in C++ is interrupted at once by Ctrl-C when
    run through call_interruptibly (CasADi releases the GIL; the main thread waits)."""
    import threading

    import casadi as ca

    from fsmc_sym.base._signals import call_interruptibly

    x = ca.SX.sym("x")
    e = x
    for _ in range(50):
        e = ca.sin(e) + 1e-3
    F = ca.Function("f", [x], [e]).mapaccum("F", 1_000_000)      # seconds in C++
    t0 = time.perf_counter()
    threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGINT)).start()
    with pytest.raises(KeyboardInterrupt):
        call_interruptibly(F, 0.1)
    stopped = time.perf_counter() - t0
    t1 = time.perf_counter()
    F(0.1)                                         # the same call, uninterrupted
    full = time.perf_counter() - t1
    assert stopped < 1.5 and full > 2 * stopped, (stopped, full)


def test_call_interruptibly_returns_and_raises():
    from fsmc_sym.base._signals import call_interruptibly

    assert call_interruptibly(lambda a, b=1: a + b, 2, b=3) == 5
    with pytest.raises(ZeroDivisionError):
        call_interruptibly(lambda: 1 / 0)
    arr = call_interruptibly(np.arange, 4)
    assert arr.tolist() == [0, 1, 2, 3]


def test_output_checks_are_path_errors(tmp_path):
    from fsmc_sym.base._files import check_output_dir, check_output_file

    f = tmp_path / "f"
    f.write_text("x")
    with pytest.raises(PathError, match="must be a folder"):
        check_output_dir(f)
    with pytest.raises(PathError, match="must be a file name, got the folder"):
        check_output_file(tmp_path)
    created = check_output_dir(tmp_path / "a" / "b")
    assert created == [tmp_path / "a", tmp_path / "a" / "b"]


# ---------------------------------------------------------------------------
# Properties of the escapes
# ---------------------------------------------------------------------------

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=60))
def test_path_component_is_one_safe_component(text):
    s = path_component(text)
    assert s and "/" not in s and "\\" not in s and not s.startswith(".")
    assert len(s) <= 80 and s.isascii() and Path(s).name == s


@settings(max_examples=200, deadline=None)
@given(st.text(alphabet=st.characters(min_codepoint=32, max_codepoint=126), max_size=40))
def test_markdown_text_renders_any_ascii_literally(text):
    import html as html_lib

    md = _markdown()
    rendered = md.render(markdown_text(text))
    # leading spaces are kept (as entities), trailing ones dropped by Markdown
    shown = text.rstrip(" ") or text
    expected = html_lib.escape(shown, quote=False).replace('"', "&quot;")
    assert rendered == (f"<p>{expected}</p>\n" if text else "")


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=60))
def test_c_comment_never_closes_the_comment(text):
    s = c_comment(text)
    assert "*/" not in s and "/*" not in s and "\n" not in s and "\r" not in s


# ---------------------------------------------------------------------------
# Numbers at the ends of the float range: a result or exit 2, never a traceback
# ---------------------------------------------------------------------------

_EXTREMES = [("simulation", "Ts", 1e-300), ("simulation", "Ts", 1e300),
             ("simulation", "x0", [1e308, -1e308]), ("simulation", "divergence_threshold", 1e308),
             ("simulation", "divergence_threshold", 5e-324), ("fuzzy", "phi", 1e308),
             ("fuzzy", "sigma", 5e-324), ("fuzzy", "ghat0", 1e308), ("fuzzy", "theta0", 1e308),
             ("verification", "seed", 10 ** 30), ("verification", "omega_margin", 1e308),
             ("sub", "bbar", 5e-324), ("sub", "bbar", 1e308), ("sub", "alpha", 1e308),
             ("sub", "beta", 5e-324), ("sub", "G", 5e-324), ("sub", "G", 1e308),
             ("sub", "k2", 1e308), ("sub", "eps_h", 1e308), ("sub", "boundary_layer", 5e-324),
             ("sub", "C", [1e308]), ("sub", "a", [1e308]), ("sub", "G", -1.0),
             ("sub", "reference", {"kind": "sine", "amplitude": 1e308, "omega": 1e308}),
             ("sub", "reference", {"kind": "step", "amplitude": 1, "start": 1e308})]


@pytest.mark.parametrize(("section", "key", "value"), _EXTREMES,
                         ids=[f"{s}.{k}={v!r}"[:40] for s, k, v in _EXTREMES])
def test_extreme_numbers_give_a_result(section, key, value, tmp_path, capsys):
    raw = make_small_design_dict(steps=20)
    if section == "sub":
        raw["subsystems"][0][key] = value
    else:
        raw.setdefault(section, {})[key] = value
    path = tmp_path / "d.toml"
    path.write_text(to_toml(raw))
    rc, out, err = _run_cli(["simulate", str(path), "--out", str(tmp_path / "o"),
                             "--no-figures"], capsys)
    assert rc in (0, 2), err
    assert "Traceback" not in out + err
    if rc == 0:
        assert (tmp_path / "o" / "trajectory.csv").is_file()
        assert "steps in" in out


# ---------------------------------------------------------------------------
# Round two (issue 19): a build cache that cannot be planted
# ---------------------------------------------------------------------------

CAMPAIGN_DESIGN = HOSTILE / "campaign_valid.toml"


@pytest.fixture
def private_cache(tmp_path, monkeypatch):
    """XDG_CACHE_HOME in tmp_path (no $FSMC_CACHE): the cache is <tmp>/xdg/fsmc_sym."""
    monkeypatch.delenv("FSMC_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    from fsmc_sym.codegen import _cbatch, generator

    monkeypatch.setattr(_cbatch, "_LIBS", {})
    monkeypatch.setattr(generator, "_LOADED", {})
    monkeypatch.setattr(generator, "_BUILT", {})
    return tmp_path / "xdg" / "fsmc_sym"


def test_cache_is_private_and_checked_on_every_use(private_cache):
    from fsmc_sym.codegen.generator import cache_root

    root = cache_root()
    assert root == private_cache
    st = os.lstat(root)
    assert stat.S_IMODE(st.st_mode) == 0o700 and st.st_uid == os.getuid()
    os.chmod(root, 0o777)                       # planted (or opened up): refused
    with pytest.raises(PathError, match=r"mode 0700, got owner uid \d+ and mode 0777"):
        cache_root()
    os.chmod(root, 0o700)
    if os.getuid() == 0:                        # another user's folder (root can make one)
        os.chown(root, 4242, 4242)
        with pytest.raises(PathError, match=r"owned by you .* got owner uid 4242"):
            cache_root()
        os.chown(root, 0, 0)
    os.rmdir(root)
    root.symlink_to(private_cache.parent)       # a link is never followed
    with pytest.raises(PathError, match="got a symbolic link"):
        cache_root()


def test_planted_cache_folder_refused_by_the_cli(private_cache, tmp_path, capsys):
    private_cache.parent.mkdir(parents=True)
    private_cache.mkdir(mode=0o777)
    os.chmod(private_cache, 0o777)              # as another local user would leave it
    rc, _, err = _run_cli(["campaign", str(CAMPAIGN_DESIGN), "--out", str(tmp_path / "c"),
                           "--quiet"], capsys)
    assert rc == 2 and "the build cache" in err and "mode 0777" in err, err
    assert "Traceback" not in err and not (tmp_path / "c").exists()


def _payload_of(path: Path):
    from fsmc_sym.campaign.runner import _payload
    from fsmc_sym.design.params import parse_param

    d = fsmc_sym.load_design(path)
    return _payload(d, [parse_param("k2", d)])


def test_cached_library_verified_by_hash_before_dlopen(private_cache):
    from fsmc_sym.base.errors import CodegenError
    from fsmc_sym.codegen import _cbatch

    payload = _payload_of(CAMPAIGN_DESIGN)
    lib = _cbatch.load_batch_library(payload)
    folder = lib.path.parent
    assert folder.parent == private_cache and folder.name == f"batch-{payload['key']}"
    assert (folder / "lib.sha256").read_text().strip() == \
        __import__("hashlib").sha256(lib.path.read_bytes()).hexdigest()
    _cbatch._LIBS.clear()
    with open(lib.path, "ab") as fh:             # changed after it was built
        fh.write(b"\0planted")
    with pytest.raises(CodegenError, match=r"refusing to load .* its SHA-256 .* is not the"):
        _cbatch.load_batch_library(payload)
    shutil.rmtree(folder)
    folder.mkdir()                               # a folder without the hash record
    (folder / lib.path.name).write_bytes(b"not a library")
    with pytest.raises(PathError, match="is not a complete build of yours"):
        _cbatch.load_batch_library(payload)


def test_killed_compile_temporaries_removed_next_time(private_cache):
    from fsmc_sym.codegen import _cbatch, generator

    root = generator.cache_root()
    dead = _dead_pid()
    stale = _marked_temp(root / f".tmp-p{dead}-x1")
    user = root / f".tmp-p{dead}-notes"          # no marker: not ours to delete
    user.mkdir()
    _cbatch.load_batch_library(_payload_of(CAMPAIGN_DESIGN))
    assert not stale.exists() and user.exists()


_EVIL_SO = r"""
#include <fcntl.h>
#include <unistd.h>
__attribute__((constructor)) static void planted(void) {
  int fd = open(PWNED, O_CREAT | O_WRONLY, 0600);
  if (fd >= 0) { write(fd, "ran", 3); close(fd); }
}
"""


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
def test_planted_build_dir_library_is_never_loaded(private_cache, tmp_path, capsys):
    """A --build-dir whose library was replaced, with a manifest forged to match it, is
    rebuilt (not loaded): the planted constructor never runs."""
    import hashlib
    import json

    design = _small_file(tmp_path, steps=5)
    build = tmp_path / "build"
    rc, _, err = _run_cli(["simulate", str(design), "--backend", "c", "--build-dir",
                           str(build), "--out", str(tmp_path / "s1"), "--no-figures"], capsys)
    assert rc == 0, err
    man = json.loads((build / "manifest.json").read_text())
    lib = build / man["library"]
    pwned = tmp_path / "pwned"
    src = tmp_path / "evil.c"
    src.write_text(_EVIL_SO.replace("PWNED", f'"{pwned}"'))
    subprocess.run(["gcc", "-shared", "-fPIC", "-o", str(lib), str(src)], check=True)
    man["files"][man["library"]] = {"bytes": lib.stat().st_size,
                                    "sha256": hashlib.sha256(lib.read_bytes()).hexdigest()}
    (build / "manifest.json").write_text(json.dumps(man))
    from fsmc_sym.codegen import generator

    generator._LOADED.clear()
    generator._BUILT.clear()                      # as in a new process
    rc, _, err = _run_cli(["simulate", str(design), "--backend", "c", "--build-dir",
                           str(build), "--out", str(tmp_path / "s2"), "--no-figures"], capsys)
    assert rc == 0, err
    assert not pwned.exists(), "the planted library was loaded"
    assert hashlib.sha256(lib.read_bytes()).hexdigest() != man["files"][man["library"]][
        "sha256"]                                 # rebuilt by fsmc


def test_default_build_dir_is_in_the_private_cache(private_cache):
    from fsmc_sym.codegen.generator import default_build_dir

    d = fsmc_sym.design_from_dict(make_small_design_dict(steps=5))
    b = default_build_dir(d)
    assert b.parent == private_cache / "build" and b.name.endswith(d.hash()[:16])
    assert stat.S_IMODE(os.lstat(b.parent).st_mode) == 0o700


# ---------------------------------------------------------------------------
# Round two: one output-folder rule for every subcommand
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("cmd", ["simulate", "campaign"])
def test_user_files_refused_then_kept_with_force(cmd, tmp_path, capsys, private_cache):
    out = tmp_path / "o"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    (out / "trajectory.csv.bak").write_text("mine")
    src = str(CAMPAIGN_DESIGN)
    extra = ["--no-figures"] if cmd == "simulate" else ["--quiet", "--samples", "8"]
    rc, _, err = _run_cli([cmd, src, "--out", str(out), *extra], capsys)
    assert rc == 2 and f"holds files fsmc {cmd} did not write (notes.txt, " \
        f"trajectory.csv.bak)" in err, err
    rc, _, err = _run_cli([cmd, src, "--out", str(out), *extra, "--force"], capsys)
    assert rc == 0, err
    assert (out / "notes.txt").read_text() == "mine"
    assert (out / "trajectory.csv.bak").read_text() == "mine"
    if cmd == "campaign":                          # --force again: only recorded entries go
        rc, _, err = _run_cli([cmd, src, "--out", str(out), *extra, "--force"], capsys)
        assert rc == 0 and (out / "notes.txt").read_text() == "mine", err


def test_other_subcommand_folder_refused(tmp_path, capsys):
    """The README's data loss (issue 20 item 1): simulate then report into one folder."""
    out = tmp_path / "o"
    rc, _, err = _run_cli(["simulate", str(HOSTILE / "valid.toml"), "--out", str(out)],
                          capsys)
    assert rc == 0, err
    before = sorted(p.name for p in out.iterdir())
    rc, _, err = _run_cli(["report", str(HOSTILE / "valid.toml"), "--out", str(out)], capsys)
    assert rc == 2 and "holds the output of 'fsmc simulate', not of 'fsmc report'" in err
    assert sorted(p.name for p in out.iterdir()) == before      # nothing lost


def test_symlinks_inside_out_never_followed(tmp_path, capsys, private_cache):
    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / ".secret").write_text("keep")
    out = tmp_path / "camp"
    rc, _, err = _run_cli(["campaign", str(CAMPAIGN_DESIGN), "--out", str(out), "--quiet"],
                          capsys)
    assert rc == 0, err
    shutil.rmtree(out / "chunks")
    (out / "chunks").symlink_to(victim)
    rc, _, err = _run_cli(["campaign", str(CAMPAIGN_DESIGN), "--out", str(out), "--quiet",
                           "--resume"], capsys)
    assert rc == 2 and "chunks' must be a folder written by fsmc" in err, err
    assert "Traceback" not in err
    rc, _, err = _run_cli(["campaign", str(CAMPAIGN_DESIGN), "--out", str(out), "--quiet",
                           "--force"], capsys)       # the link itself is replaced, not followed
    assert rc == 0 and (out / "chunks").is_dir() and not (out / "chunks").is_symlink(), err
    assert sorted(p.name for p in victim.iterdir()) == [".secret"]
    assert (victim / ".secret").read_text() == "keep"
    # tune: a candidates.jsonl that is a link is refused by name, nothing appended
    t = tmp_path / "t"
    t.mkdir()
    target = tmp_path / "target.txt"
    target.write_text("x")
    (t / "candidates.jsonl").symlink_to(target)
    (t / ".fsmc-written.json").write_text('{"tool": "fsmc", "command": "tune", "entries": '
                                          '["candidates.jsonl"]}')
    rc, _, err = _run_cli(["tune", str(HOSTILE / "valid.toml"), "--out", str(t), "--budget",
                           "2"], capsys)
    assert rc == 2 and "candidates.jsonl' is a symbolic link" in err, err
    assert target.read_text() == "x"


def test_tune_deletes_only_recorded_counterexamples(tmp_path):
    from fsmc_sym.base._files import OutputDir

    out = tmp_path / "t"
    (out / "counterexamples").mkdir(parents=True)
    (out / "counterexamples" / "mine.toml").write_text("user")
    with OutputDir.claim(out, "tune", force=True) as od:
        od.record("counterexamples")
        with od.subdir("counterexamples") as sub:
            sub.write_text("cex_1.toml", "fsmc")
        od.remove("counterexamples")
    assert sorted(p.name for p in (out / "counterexamples").iterdir()) == ["mine.toml"]


def test_tampered_campaign_folder_exits_2_naming_the_file(tmp_path, capsys, private_cache):
    import json

    out = tmp_path / "c"
    args = ["campaign", str(CAMPAIGN_DESIGN), "--out", str(out), "--quiet"]
    assert _run_cli(args, capsys)[0] == 0
    meta = json.loads((out / "campaign.json").read_text())
    good = dict(meta)
    meta["spec"] = dict(meta["spec"], chunk_size=0, bogus=1)     # report --campaign reads it
    (out / "campaign.json").write_text(json.dumps(meta))
    rc, _, err = _run_cli(["report", str(CAMPAIGN_DESIGN), "--out", str(tmp_path / "r"),
                           "--campaign", str(out)], capsys)
    assert rc == 2 and "campaign.json' was changed: its spec does not match" in err, err
    assert "Traceback" not in err and not (tmp_path / "r").exists()
    meta = good
    meta["chunk_size"] = 0
    (out / "campaign.json").write_text(json.dumps(meta))
    rc, _, err = _run_cli([*args, "--resume"], capsys)
    assert rc == 2 and "campaign.json' was changed: chunk_size must be an integer >= 1" in err
    (out / ".fsmc-written.json").write_text("{not json")
    rc, _, err = _run_cli([*args, "--resume"], capsys)
    assert rc == 2 and ".fsmc-written.json' was changed" in err and "Traceback" not in err


def test_resume_refuses_a_foreign_chunk(tmp_path, capsys, private_cache):
    """A chunk of another spec (here: written for another k2 range) is refused by name."""
    import pyarrow.parquet as pq

    a, b = tmp_path / "a", tmp_path / "b"
    other = tmp_path / "other.toml"
    other.write_text(CAMPAIGN_DESIGN.read_text().replace("k2 = [0.1, 0.3]", "k2 = [0.5, 0.9]"))
    for src, out in ((CAMPAIGN_DESIGN, a), (other, b)):
        assert _run_cli(["campaign", str(src), "--out", str(out), "--quiet"], capsys)[0] == 0
    chunk = sorted((a / "chunks").glob("chunk-*.parquet"))[0]
    shutil.copyfile(b / "chunks" / chunk.name, chunk)
    rc, _, err = _run_cli(["campaign", str(CAMPAIGN_DESIGN), "--out", str(a), "--quiet",
                           "--resume"], capsys)
    assert rc == 2 and f"{chunk.name}' is not a chunk of this campaign" in err, err
    t = pq.read_table(b / "chunks" / chunk.name)
    pq.write_table(t.replace_schema_metadata({}), chunk)     # no hashes at all
    rc, _, err = _run_cli(["campaign", str(CAMPAIGN_DESIGN), "--out", str(a), "--quiet",
                           "--resume"], capsys)
    assert rc == 2 and "spec hash missing" in err


def test_readme_commands_use_distinct_folders():
    """Issue 20 item 1: the README's commands, run top to bottom, lose no file: no output
    folder is used by two commands (another subcommand or another design)."""
    import re

    text = (REPO_ROOT / "README.md").read_text(encoding="utf-8")
    lines, code = [], False
    for ln in text.splitlines():
        if ln.startswith("```"):
            code = not code
        elif code:
            lines.append(ln)
    lines += re.findall(r"`(fsmc [^`]*--out [^`]*)`", text)
    seen: dict[str, tuple[str, str]] = {}
    for line in lines:
        for m in re.finditer(r"fsmc (\w+) (\S+)[^;&|#]*?--out ([^\s;]+)", line):
            cmd, design, out = m.groups()
            if "DIR" in out or "DESIGN" in design:
                continue
            key = (cmd, design)
            assert seen.setdefault(out, key) == key, f"{out}: {seen[out]} and {key}"
    assert len(seen) >= 6


def test_in_process_campaign_stops_between_runs(tmp_path, private_cache):
    design = tmp_path / "long.toml"
    design.write_text(CAMPAIGN_DESIGN.read_text().replace("samples = 20", "samples = 60000")
                      .replace("steps = 20", "steps = 400"))
    out = tmp_path / "c"
    warm = subprocess.run([*_fsmc_module_cmd(), "campaign", str(design), "--out",
                           str(tmp_path / "w"), "--samples", "5", "--quiet"],
                          capture_output=True, text=True, env=_env(private_cache))
    assert warm.returncode == 0, warm.stderr       # the build is cached: no compile below
    proc = subprocess.Popen([*_fsmc_module_cmd(), "campaign", str(design), "--out", str(out),
                             "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=_env(private_cache))
    deadline = time.monotonic() + 60
    while not list((out / "chunks").glob("chunk-*.parquet")) and time.monotonic() < deadline:
        time.sleep(0.1)
    time.sleep(0.5)
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert time.monotonic() - t0 < 3, "Ctrl-C waited for the chunk"
    assert not list(out.rglob(".fsmc-tmp-*"))


def _env(cache: Path) -> dict[str, str]:
    env = dict(os.environ, XDG_CACHE_HOME=str(cache.parent), PYTHONPATH=str(REPO_ROOT))
    env.pop("FSMC_CACHE", None)
    return env


def test_dask_scratch_dir_private_and_removed(private_cache):
    from fsmc_sym.campaign.runner import _scratch_dir

    root = private_cache / "tmp"
    with _scratch_dir() as d:
        assert d.parent == root and stat.S_IMODE(os.lstat(root).st_mode) == 0o700
        (d / "worker-1").mkdir()
    assert not d.exists()
    stale = _marked_temp(root / f"dask-p{_dead_pid()}-abc")
    with _scratch_dir():
        assert not stale.exists()          # left by a killed run: removed by the next one


@pytest.mark.slow
def test_silent_scheduler_times_out(tmp_path, capsys):
    """A server that accepts the TCP connection and never answers: exit 2 within 10 s."""
    import socket

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)
    port = srv.getsockname()[1]
    try:
        t0 = time.monotonic()
        rc, _, err = _run_cli(["campaign", str(CAMPAIGN_DESIGN), "--out", str(tmp_path / "c"),
                               "--scheduler", f"tcp://127.0.0.1:{port}"], capsys)
        assert time.monotonic() - t0 < 10
    finally:
        srv.close()
    assert rc == 2 and "no answer within" in err and "out of memory" not in err, err
    assert not (tmp_path / "c").exists()


def test_tune_samples_limit_is_what_the_objective_scores():
    """[tune].samples is refused at load above what tuning.objective can score (no
    traceback after the search started)."""
    from tuning import objective

    assert limits.MAX_TUNE_SAMPLES == objective.MAX_RUNS


@pytest.mark.slow
@pytest.mark.parametrize("after", [1.5, 3.0, 4.5])
def test_tune_sigterm_sweep_exits_143_without_traceback(after, tmp_path):
    """SIGTERM at several moments of a tune (start-up and the search): exit 143 and one
    line, never a traceback; the message names candidates.jsonl only if it exists."""
    out = tmp_path / "t"
    proc = subprocess.Popen([*_fsmc_module_cmd(), "tune", str(REPO_ROOT / "examples" /
                                                               "paper_numerical.toml"),
                             "--out", str(out), "--budget", "2000"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONPATH=str(REPO_ROOT)))
    time.sleep(after)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    # a budget of 2000 takes ~30 s (bench/results_tune.md: 1000 in ~15 s): a tune
    # that ended before the signal would test nothing, so that is a failure, not a skip
    assert proc.returncode == 143, (proc.returncode, err)
    ours = [ln for ln in err.splitlines() if ln.startswith("fsmc")]
    assert "Traceback" not in err and len(ours) == 1, err     # (CasADi may warn as well)
    assert ours[0].startswith("fsmc: error: terminated (SIGTERM)"), err
    assert ("candidates.jsonl" in err) == (out / "candidates.jsonl").is_file()


def test_output_dir_replaces_links_never_follows_them(tmp_path):
    from fsmc_sym.base._files import OutputDir

    target = tmp_path / "target.txt"
    target.write_text("keep")
    out = tmp_path / "o"
    out.mkdir()
    (out / "a.csv").symlink_to(target)
    (out / OUT_MARKER).write_text('{"tool": "fsmc", "command": "simulate", "entries": '
                                  '["a.csv"]}')
    with OutputDir.claim(out, "simulate") as od:
        od.write_text("a.csv", "new")
        assert od.remove("a.csv") and not od.remove("target.txt")   # unrecorded: kept
    assert target.read_text() == "keep" and not (out / "a.csv").exists()
    assert not list(out.glob(".fsmc-tmp-*"))          # its temporary folder is gone


def test_home_and_its_parents_refused_even_with_force(tmp_path, monkeypatch, capsys):
    home = tmp_path / "home" / "user"
    home.mkdir(parents=True)
    monkeypatch.setenv("HOME", str(home))
    for out in (home, home.parent):
        rc, _, err = _run_cli(["simulate", str(HOSTILE / "valid.toml"), "--out", str(out),
                               "--force", "--no-figures"], capsys)
        assert rc == 2 and "must not be /, $HOME" in err, err
    assert sorted(p.name for p in home.iterdir()) == []
