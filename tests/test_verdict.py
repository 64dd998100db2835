"""Verdict semantics (issue 16, items 3-4): the certificate decides, ``--paper`` keeps the old
rule, the checks come in three sections, older JSON reads as "certificate not run".

Every result here is built by hand (no solver, no simulation), so the tests are fast and
say exactly which rule they exercise.
"""

from __future__ import annotations

import importlib.util
import json
from fractions import Fraction

import pytest
from conftest import REPO_ROOT

import verification
import verification.result as result_mod
from fsmc_cli.cli import main
from verification.result import (
    CERTIFICATE_CHECK,
    CERTIFICATE_NOT_RUN,
    CheckResult,
    Verdict,
    VerificationResult,
    section_of,
)

DESIGN = str(REPO_ROOT / "examples" / "paper_numerical.toml")


def _check(name: str, verdict: str, sub: int | None = 1, kind: str = "proof",
           message: str = "") -> CheckResult:
    return CheckResult(name, f"title of {name}", Verdict(verdict), sub, 0.25, kind=kind,
                       message=message or f"{name} {verdict}")


def _result(certificate: str | None, *, hypotheses: str = "PASS",
            diagnostics: str = "PASS") -> VerificationResult:
    """A result with a hypothesis, the reaching condition, a simulation check and (when not
    None) the certificate with the given verdicts."""
    checks = [_check("sliding_polynomial", hypotheses), _check("gain_16", hypotheses),
              _check("reaching_condition", diagnostics),
              _check("closed_loop_simulation", diagnostics, None, "simulation")]
    if certificate is not None:
        checks.append(_check(CERTIFICATE_CHECK, certificate, None,
                             message=f"certificate says {certificate}"))
    return VerificationResult("d", "h", checks)


# ---------------------------------------------------------------------------
# The rule
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("cert,hyp,diag,verified,paper", [
    ("PASS", "FAIL", "FAIL", True, False),        # hypotheses and diagnostics do not decide
    ("PASS", "PASS", "PASS", True, True),
    ("FAIL", "PASS", "PASS", False, True),        # --paper ignores the certificate
    ("UNDECIDED", "PASS", "PASS", False, True),
    (None, "PASS", "PASS", False, True),          # not run = UNDECIDED
    (None, "PASS", "UNDECIDED", False, False),    # --paper: every check PASS, as before
])
def test_verdict_rule(cert, hyp, diag, verified, paper):
    r = _result(cert, hypotheses=hyp, diagnostics=diag)
    ov = r.overall()
    assert (ov.verified, ov.exit_code, r.exit_code) == (verified, int(not verified),
                                                        int(not verified))
    assert ov.label == ("VERIFIED" if verified else "NOT VERIFIED")
    assert r.overall(paper=True).verified is paper and r.paper_exit_code == int(not paper)
    assert ov.certificate is (Verdict(cert) if cert else Verdict.UNDECIDED)
    assert ov.certificate_run is (cert is not None)
    if cert is None:
        assert CERTIFICATE_NOT_RUN in ov.reason and ov.reason.startswith(
            "closed-loop certificate UNDECIDED")
    else:
        assert ov.reason == f"closed-loop certificate {cert}: certificate says {cert}"


def test_paper_rule_is_the_rule_before_issue_16():
    # without a certificate, --paper is exactly "every check PASS" (VerificationResult.passed)
    for hyp in ("PASS", "FAIL", "UNDECIDED"):
        for diag in ("PASS", "FAIL"):
            r = _result(None, hypotheses=hyp, diagnostics=diag)
            assert r.overall(paper=True).verified is r.passed
    assert "gain_16" in _result("PASS", hypotheses="FAIL").overall(paper=True).reason
    assert not VerificationResult("d", "h", []).overall(paper=True).verified


def test_two_certificates_roll_up_fail_first():
    r = _result("PASS")
    r.checks.append(_check(CERTIFICATE_CHECK, "FAIL", None, message="second says FAIL"))
    ov = r.overall()
    assert not ov.verified and ov.certificate is Verdict.FAIL
    assert "second says FAIL" in ov.reason


def test_checks_the_certificate_relies_on(monkeypatch):
    assert result_mod.CERTIFICATE_RELIES_ON == ()      # its theorem uses no other check
    monkeypatch.setattr(result_mod, "CERTIFICATE_RELIES_ON", ("sliding_polynomial",))
    ov = _result("PASS", hypotheses="FAIL").overall()
    assert not ov.verified and "relies on sliding_polynomial, which is FAIL" in ov.reason
    assert _result("PASS").overall().verified
    r = _result("PASS")
    r.checks = [c for c in r.checks if c.name != "sliding_polynomial"]
    assert "which is not run" in r.overall().reason


def test_sections_and_require_proof_scope():
    r = _result("PASS")
    assert [(sec.key, [r.checks[i].name for i in idx]) for sec, idx in r.sections()] == [
        ("certificate", [CERTIFICATE_CHECK]),
        ("hypotheses", ["sliding_polynomial", "gain_16"]),
        ("diagnostics", ["reaching_condition", "closed_loop_simulation"])]
    assert [sec.title for sec, _ in r.sections()] == [
        "Closed-loop certificate", "Theorem 1 hypotheses (paper)", "Diagnostics"]
    for name in ("lemma2", "assumption_1", "assumption_2", "structure", "lemma1_eps_h",
                 "reference_polynomial"):
        assert section_of(name) == "hypotheses"
    for name in ("chattering", "closed_loop_linearization", "some_future_check"):
        assert section_of(name) == "diagnostics"
    # the reaching condition is a diagnostic: its FAIL leaves --require-proof complete
    r = _result(None, diagnostics="FAIL")
    assert r.proof_complete and r.unproved_hypotheses() == []


# ---------------------------------------------------------------------------
# JSON and the terminal table
# ---------------------------------------------------------------------------

_OLD_KEYS = ("design", "input_hash", "passed", "exit_code", "counts", "pass_by_kind",
             "proof_complete", "number_convention", "versions", "elapsed_s", "checks",
             "suggestions")


def test_json_fields():
    d = json.loads(_result("PASS", hypotheses="FAIL").to_json())
    assert all(k in d for k in _OLD_KEYS)
    assert d["passed"] is False and d["exit_code"] == 0 and d["paper_exit_code"] == 1
    assert d["verdict"] == "VERIFIED"
    assert d["overall"] == {"rule": "certificate", "verdict": "VERIFIED", "verified": True,
                            "exit_code": 0, "certificate": "PASS", "certificate_run": True,
                            "reason": "closed-loop certificate PASS: certificate says PASS"}
    assert d["paper_rule"]["verdict"] == "NOT VERIFIED" and d["paper_rule"]["rule"] == "paper"
    assert d["certificate_relies_on"] == []
    assert [(s["key"], s["checks"]) for s in d["sections"]] == [
        ("certificate", [4]), ("hypotheses", [0, 1]), ("diagnostics", [2, 3])]
    assert "5,760" in d["sections"][1]["note"] and d["sections"][1]["title"] == \
        "Theorem 1 hypotheses (paper)"
    assert [c["section"] for c in d["checks"]] == ["hypotheses", "hypotheses", "diagnostics",
                                                   "diagnostics", "certificate"]


def test_json_round_trip_and_older_json():
    r = _result("FAIL", hypotheses="PASS")
    d = json.loads(r.to_json())
    back = VerificationResult.from_dict(d)
    assert back.overall() == r.overall() and json.loads(back.to_json()) == d
    # a JSON of before issue 16: no certificate, none of the new keys
    old = {k: v for k, v in json.loads(_result(None).to_json()).items() if k in _OLD_KEYS}
    for c in old["checks"]:
        del c["section"]
    ov = VerificationResult.from_dict(old).overall()
    assert not ov.verified and not ov.certificate_run and ov.certificate is Verdict.UNDECIDED


def test_terminal_table_by_section():
    t = _result("UNDECIDED", hypotheses="FAIL").table()
    pos = [t.index(h) for h in ("Closed-loop certificate:", "Theorem 1 hypotheses (paper):",
                                "Diagnostics:")]
    assert pos == sorted(pos)
    assert t.index("title of gain_16") > pos[1] and t.index("title of reaching_condition") > pos[2]
    flat = " ".join(t.split())                       # the notes are wrapped at 100 columns
    assert "5,760" in flat and "neither necessary nor sufficient" in flat
    last = [ln for ln in t.splitlines() if "->" in ln][-1]
    assert last.endswith("-> NOT VERIFIED: closed-loop certificate UNDECIDED: "
                         "certificate says UNDECIDED")
    assert CERTIFICATE_NOT_RUN in _result(None).table()
    assert "-> VERIFIED: --paper" in _result("FAIL").table(paper=True)


# ---------------------------------------------------------------------------
# fsmc verify: exit codes
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("cert,hyp,args,code", [
    ("PASS", "FAIL", [], 0),
    ("FAIL", "PASS", [], 1),
    (None, "PASS", [], 1),
    ("PASS", "FAIL", ["--paper"], 1),
    ("FAIL", "PASS", ["--paper"], 0),
    ("PASS", "PASS", ["--require-proof"], 0),
])
def test_cli_verify_exit_codes(cert, hyp, args, code, monkeypatch, capsys, tmp_path):
    monkeypatch.setattr(verification, "verify",
                        lambda d, **kw: _result(cert, hypotheses=hyp))
    js = tmp_path / "v.json"
    assert main(["verify", DESIGN, "--json", str(js), *args]) == code
    out = " ".join(capsys.readouterr().out.split())     # brief wraps the last line
    label = "VERIFIED" if code == 0 else "NOT VERIFIED"
    assert f"-> {label}: " in out
    d = json.loads(js.read_text())
    assert d["verdict"] == ("VERIFIED" if cert == "PASS" else "NOT VERIFIED")


def test_cli_require_proof_still_needs_proved_hypotheses(monkeypatch, capsys):
    r = _result("PASS")
    r.checks[0] = _check("sliding_polynomial", "PASS", kind="numerical")
    monkeypatch.setattr(verification, "verify", lambda d, **kw: r)
    assert main(["verify", DESIGN]) == 0
    assert main(["verify", DESIGN, "--require-proof"]) == 1
    assert "sliding_polynomial" in capsys.readouterr().out


def test_cli_report_paper_flag_reaches_write_report(monkeypatch, tmp_path):
    import verification.report as report_mod

    seen = {}

    class _Rep:
        exit_code = 7

        def summary_text(self) -> str:
            return "fake report"

    def fake(design, out, *, build_dir=None, campaign_dir=None, paper=False, timings=True):
        seen["paper"], seen["timings"] = paper, timings
        return _Rep()

    monkeypatch.setattr(report_mod, "write_report", fake)
    for args, want in (([], False), (["--paper"], True)):
        assert main(["report", DESIGN, "--out", str(tmp_path / "r"), *args]) == 7
        assert seen["paper"] is want and seen["timings"] is True
    assert main(["report", DESIGN, "--out", str(tmp_path / "r"), "--no-timings"]) == 7
    assert seen["timings"] is False


# ---------------------------------------------------------------------------
# The reaching condition, said truly
# ---------------------------------------------------------------------------

def test_reaching_condition_messages_are_diagnostic(paper_designs):
    from verification.reaching import DERIVATION, FINDING, check_reaching_condition

    res = check_reaching_condition(paper_designs["paper_numerical"])
    assert [c.verdict for c in res] == [Verdict.FAIL, Verdict.FAIL]
    assert all(section_of(c.name) == "diagnostics" for c in res)
    for c in res:
        assert "grows" not in c.message and "not necessary for convergence" in c.message
        assert "does not contract" in c.message
        assert Fraction(c.evidence["factor_exact"]) >= 1     # 4.256 and 3.328
    for text in (DERIVATION, FINDING, " ".join(verification.reaching.__doc__.split())):
        assert "neither necessary nor sufficient" in text
        assert "Necessary:" not in text and "a necessary condition" not in text


# ---------------------------------------------------------------------------
# reports/verdict_table.py
# ---------------------------------------------------------------------------

def _verdict_table():
    spec = importlib.util.spec_from_file_location("verdict_table",
                                                  REPO_ROOT / "reports" / "verdict_table.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_verdict_table_with_and_without_certificate():
    vt = _verdict_table()
    data = {"with": json.loads(_result("PASS", hypotheses="FAIL").to_json()),
            "old": {k: v for k, v in json.loads(_result(None).to_json()).items()
                    if k in _OLD_KEYS}}
    text = vt.render(data)
    lines = text.splitlines()
    heads = [lines.index(f"| **{t}** | | | |") for t in
             ("Closed-loop certificate", "Theorem 1 hypotheses (paper)", "Diagnostics")]
    assert heads == sorted(heads)
    cert_row = lines[heads[0] + 1]
    assert cert_row.startswith("| title of closed_loop_certificate |")
    assert cert_row.endswith("| PASS (0.25) | not run |")
    assert any(ln.startswith("| title of gain_16 | 1 | FAIL (0.25) | PASS (0.25) |")
               for ln in lines[heads[1]:heads[2]])
    assert any(ln.startswith("| title of reaching_condition |") for ln in lines[heads[2]:])
    assert ("- `with`: VERIFIED (closed-loop certificate: PASS; exit code 0, with `--paper` 1)"
            in text)
    assert ("- `old`: NOT VERIFIED (closed-loop certificate: not run; exit code 1, with "
            "`--paper` 0)" in text)
    # only old JSON: the certificate row still shows, "not run"
    only_old = vt.render({"old": data["old"]}).splitlines()
    i = only_old.index("| **Closed-loop certificate** | | |")
    assert only_old[i + 1] == "| Closed-loop certificate | | not run |"


def test_verdict_table_reads_the_committed_reports(capsys):
    _verdict_table().main([])
    out = capsys.readouterr().out
    for name in ("paper_numerical", "paper_arm_step", "paper_arm_sine"):
        assert f"- `{name}`: " in out
    assert "| **Theorem 1 hypotheses (paper)** |" in out
