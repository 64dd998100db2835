"""Terminal output of ``fsmc verify`` (issue 20, item 7): ``--format brief|wide|json``.

brief (default) wraps every line to the terminal width (100 when stdout is not a
terminal); wide keeps one line per check; json prints the JSON alone on stdout. The
last line of brief gives the verdict and points at the certificate's row instead of
repeating its message.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from verification.result import (
    MIN_WIDTH,
    CheckResult,
    Verdict,
    VerificationResult,
)

ROOT = Path(__file__).resolve().parents[1]
DESIGN = ROOT / "examples" / "paper_numerical.toml"
#: A message longer than any terminal, with a marker that must appear exactly once.
LONG = "the certificate says MARKER-42 " + " ".join(f"word{i}" for i in range(120))


def _result(cert: str = "UNDECIDED") -> VerificationResult:
    checks = [
        CheckResult("closed_loop_certificate", "Closed-loop certificate (real arithmetic)",
                    Verdict(cert), kind="proof", message=LONG),
        CheckResult("gains_16", "Gain condition (16): k1 > 0, k2 > alpha/(2 beta) + beta "
                    "||G^-1|| / 2 and a title long enough to be wrapped in its column",
                    Verdict.PASS, subsystem=1, margin=0.05, kind="proof",
                    message="(16) holds: " + "k2 = 1.6 > 1.55 " * 20),
    ]
    return VerificationResult(design_name="t", input_hash="h", checks=checks)


@pytest.mark.parametrize("width", [MIN_WIDTH, 80, 100, 137])
def test_brief_table_fits_the_width_and_keeps_every_word(width):
    r = _result()
    t = r.table(width=width)
    assert max(len(line) for line in t.splitlines()) <= width
    words = " ".join(t.split())
    for w in LONG.split():                      # nothing of the message is cut
        assert w in words
    assert "alpha/(2" in words and "wrapped in its column" in words


def test_brief_says_the_long_message_once_and_points_at_the_row():
    r = _result()
    brief, wide = r.table(width=100), r.table()
    assert brief.count("MARKER-42") == 1
    assert wide.count("MARKER-42") == 2          # wide: today's output, row and last line
    last = [ln for ln in brief.splitlines() if "->" in ln][-1]
    assert "NOT VERIFIED: closed-loop certificate UNDECIDED (see its row above)" in \
        " ".join(brief.split())
    assert "MARKER" not in last


def test_short_text_keeps_what_the_row_does_not_say(monkeypatch):
    import verification.result as vr

    assert _result("PASS").overall().short_text() == \
        "VERIFIED: closed-loop certificate PASS (see its row above)"
    monkeypatch.setattr(vr, "CERTIFICATE_RELIES_ON", ("lemma2",))
    r = _result("PASS")                 # PASS, but a relied-on check is not run
    ov = r.overall()
    assert not ov.verified and "relies on" in ov.reason
    assert "relies on" in ov.short_text() and "MARKER" not in ov.short_text()
    assert ov.short_text().startswith("NOT VERIFIED: closed-loop certificate PASS")


def test_wide_is_one_line_per_check():
    t = _result().table()
    assert any(len(line) > 460 for line in t.splitlines())
    assert sum("Gain condition (16)" in line for line in t.splitlines()) == 1


def _committed() -> VerificationResult:
    """The committed verification of the paper's numerical example (long messages)."""
    return VerificationResult.from_dict(json.loads(
        (ROOT / "reports" / "paper_numerical" / "verification.json").read_text()))


@pytest.mark.parametrize("fmt,columns,limit", [
    ([], None, 100),                               # not a terminal: width 100
    (["--format", "brief"], "72", 72),             # $COLUMNS, as shutil reads it
    (["--format", "wide"], "72", None),
])
def test_cli_table_formats(fmt, columns, limit, monkeypatch, capsys):
    import verification
    from fsmc_cli.cli import main

    res = _committed()
    monkeypatch.setattr(verification, "verify", lambda d, **kw: res)
    monkeypatch.delenv("COLUMNS", raising=False)
    if columns is not None:
        monkeypatch.setenv("COLUMNS", columns)
    assert main(["verify", str(DESIGN), *fmt]) == 1
    out = capsys.readouterr().out
    longest = max(len(line) for line in out.splitlines())
    if limit is None:
        assert longest > 400 and out.startswith(res.table())
    else:
        assert longest <= limit
        assert " ".join(out.split()).startswith(" ".join(res.table(width=limit).split()))


def _fsmc(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "fsmc_cli", "verify", str(DESIGN), *args],
                          capture_output=True, text=True, env=env, cwd=ROOT, timeout=120)


def test_cli_json_is_stdout_alone(tmp_path):
    js = _fsmc("--format", "json", "--json", str(tmp_path / "v.json"))
    assert js.returncode == 1
    data = json.loads(js.stdout)          # stdout is the JSON alone
    assert data["verdict"] == "NOT VERIFIED" and data["checks"]
    assert f"wrote {tmp_path / 'v.json'}" in js.stderr
    assert json.loads((tmp_path / "v.json").read_text())["checks"] == data["checks"]


def test_cli_bad_format_exits_2(capsys):
    from fsmc_cli.cli import main

    with pytest.raises(SystemExit) as exc:       # argparse: exit 2 with usage and reason
        main(["verify", str(DESIGN), "--format", "tall"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--format" in err and "'brief'" in err and "'tall'" in err
