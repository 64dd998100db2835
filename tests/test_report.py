"""Tests of :mod:`verification.report`: ``fsmc report`` (issue 5).

One full report of a tiny design (``conftest.make_small_design``, 40 steps)
is written once per module; the other tests reuse it, or reuse its C build
(``build_dir``) so that a second report does not recompile.
"""

from __future__ import annotations

import base64
import json
import re
import shutil
import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import PAPER_EXAMPLES, REPO_ROOT, make_small_design

import verification
import verification._html as report_html
from fsmc_sym.design.schema import load_design
from fsmc_sym.model.loop import simulate
from verification import report as report_mod
from verification.report import (
    NOT_CHECKED,
    NOT_REPRODUCED,
    REPRODUCED,
    UNDECIDED,
    ReportError,
    compare_runs,
    paper_claims,
    write_report,
)
from verification.result import CheckResult, Verdict, VerificationResult

CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium"
                                        if Path("/usr/bin/chromium").exists() else None)
_NO_CHROMIUM = "headless Chromium not installed (Debian package 'chromium', /usr/bin/chromium)"
FIGURES = ("outputs", "sliding", "inputs", "adaptive", "equivalence")


def _small():
    return make_small_design(steps=40)


@pytest.fixture(scope="module")
def small_report(tmp_path_factory):
    """One complete report of the small design, C built in a separate build folder."""
    base = tmp_path_factory.mktemp("report")
    design = _small()
    rep = write_report(design, base / "rep", build_dir=base / "build")
    return {"design": design, "report": rep, "dir": base / "rep", "base": base,
            "build": base / "build"}


def _fake_verification(design, verdicts=("PASS",), certificate=None) -> VerificationResult:
    """Checks named gain_16 with ``verdicts``; a closed_loop_certificate too when given."""
    checks = [CheckResult(name="gain_16", title=f"fake check {j}", verdict=Verdict(v),
                          subsystem=1, margin=0.5, kind="proof", message=f"fake {v}")
              for j, v in enumerate(verdicts)]
    if certificate is not None:
        checks.append(CheckResult(name="closed_loop_certificate", title="Closed-loop certificate",
                                  verdict=Verdict(certificate), kind="proof",
                                  message=f"fake certificate {certificate}"))
    return VerificationResult(design_name=design.name, input_hash=design.hash(), checks=checks,
                              versions=verification.tool_versions())


def _external_refs(text: str) -> list[str]:
    """src/href attributes and CSS url()s that point outside the file."""
    bad = []
    for m in re.finditer(r'(?:src|href)\s*=\s*["\']([^"\']*)["\']', text, flags=re.I):
        val = m.group(1)
        if not (val.startswith("#") or val.startswith("data:")):
            bad.append(val)
    bad += re.findall(r"url\(\s*['\"]?(?!data:|#)[^)]*\)", text)
    bad += re.findall(r"<link\b[^>]*>", text, flags=re.I)
    bad += re.findall(r"<script\b[^>]*\bsrc\b[^>]*>", text, flags=re.I)
    bad += re.findall(r"@import", text)
    return bad


# ---------------------------------------------------------------------------
# The written report
# ---------------------------------------------------------------------------

def test_report_writes_every_file(small_report):
    out = small_report["dir"]
    for name in ("index.html", "report.md", "verification.json", "report.json"):
        assert (out / name).is_file(), name
    for kind in FIGURES:
        png = (out / "figures" / f"{kind}.png").read_bytes()
        svg = (out / "figures" / f"{kind}.svg").read_text()
        assert png[:8] == b"\x89PNG\r\n\x1a\n", kind
        assert "<svg" in svg, kind
    c_files = [p for p in (out / "c").rglob("*") if p.is_file()]
    names = {p.name for p in c_files}
    assert any(n.endswith(".c") for n in names), names
    assert any(n.endswith(".h") for n in names), names
    assert "manifest.json" in names and "Makefile" in names, names
    # compiled binaries are not kept
    for p in c_files:
        assert p.suffix not in (".so", ".o", ".a", ".dylib"), p
        assert p.read_bytes()[:4] != b"\x7fELF", p
    # no temporary or old folder left next to the report
    assert sorted(p.name for p in small_report["base"].iterdir()) == ["build", "rep"]
    assert small_report["report"].out_dir == out
    listed = set(small_report["report"].files)
    on_disk = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()}
    assert listed == on_disk


def test_verification_json_matches_result(small_report):
    rep = small_report["report"]
    data = json.loads((small_report["dir"] / "verification.json").read_text())
    assert data == json.loads(rep.verification.to_json())
    assert [c["name"] for c in data["checks"]] == [c.name for c in rep.verification.checks]
    assert data["exit_code"] == rep.verification.exit_code
    body = json.loads((small_report["dir"] / "report.json").read_text())
    assert body["format"] == report_mod.REPORT_FORMAT
    assert body["exit_code"] == rep.exit_code
    assert [c["verdict"] for c in body["claims"]] == [c.verdict for c in rep.claims]
    assert body["equivalence"]["passed"] == rep.equivalence["passed"]


def test_exit_code_is_verification_and_equivalence(small_report):
    rep = small_report["report"]
    assert rep.equivalence["available"], rep.equivalence
    expected = 0 if (rep.verification.exit_code == 0 and rep.equivalence["passed"]) else 1
    assert rep.exit_code == expected
    assert rep.equivalence["passed"], rep.equivalence["statement"]  # C and VM agree


def test_html_is_self_contained(small_report):
    text = (small_report["dir"] / "index.html").read_text(encoding="utf-8")
    assert _external_refs(text) == []
    assert "http://" not in text and "https://" not in text
    imgs = re.findall(r'<img[^>]+src="([^"]+)"', text)
    assert len(imgs) == len(FIGURES)
    for src in imgs:
        assert src.startswith("data:image/svg+xml;base64,")
        assert b"<svg" in base64.b64decode(src.split(",", 1)[1])
    assert "@media print" in text
    # no machine-specific absolute paths (the temporary folders of this test)
    for name in ("index.html", "report.md", "verification.json", "report.json"):
        body = (small_report["dir"] / name).read_text(encoding="utf-8")
        assert str(small_report["base"]) not in body, name
        assert str(Path.cwd().resolve()) + "/" not in body, name
    for p in (small_report["dir"] / "c").rglob("*"):
        if p.is_file():
            assert str(small_report["base"]) not in p.read_text(encoding="utf-8",
                                                                errors="replace"), p


def test_html_and_markdown_show_checks_claims_versions(small_report):
    rep = small_report["report"]
    html = (small_report["dir"] / "index.html").read_text(encoding="utf-8")
    md = (small_report["dir"] / "report.md").read_text(encoding="utf-8")
    import html as html_lib

    for text, esc in ((html, html_lib.escape), (md, report_html._md)):
        for ch in rep.verification.checks:
            assert esc(ch.title) in text, ch.title
            assert esc(ch.message) in text, ch.message
        for cl in rep.claims:
            assert esc(cl.claim) in text and cl.verdict in text
        for tool in ("casadi", "cvxpy", "clarabel", "compiler"):
            assert esc(rep.verification.versions.get(tool, "")) in text or tool == "compiler"
        assert rep.equivalence["statement"].split(":")[0] in text
    import casadi

    assert casadi.__version__ in html and casadi.__version__ in md
    # the design table holds the design's numbers
    for s in small_report["design"].subsystems:
        assert report_html._num(s.k2) in html
    for kind in FIGURES:
        assert f"figures/{kind}.png" in md
    assert html.count("Generated on") == 1


def _report_texts(folder: Path) -> tuple[str, str, dict]:
    return ((folder / "index.html").read_text(encoding="utf-8"),
            (folder / "report.md").read_text(encoding="utf-8"),
            json.loads((folder / "report.json").read_text()))


def test_report_on_a_users_design_does_not_speak_of_the_paper(small_report):
    """Issue 20 item 8: no paper-claims table, no "reproduced", on a design of one's own."""
    rep = small_report["report"]
    assert not rep.paper_example and rep.claims == []
    html, md, body = _report_texts(small_report["dir"])
    assert body["paper_example"] is False and body["claims"] == []
    shown = re.sub(r"<style>.*?</style>", "", html, flags=re.S)    # CSS class names aside
    for text in (shown, md, rep.summary_text()):
        assert "reproduc" not in text.lower()
        assert "paper claims" not in text.lower()
    assert 'href="#claims"' not in html and 'id="claims"' not in html
    for text in (html, md):
        assert "not one of the paper" in text
    # the checks are all still there
    for ch in rep.verification.checks:
        assert report_html._md(ch.title) in md


def test_report_on_a_paper_example_keeps_the_claims(small_report, tmp_path, monkeypatch):
    """The same renderers with the paper-example branch: the claims table and its words."""
    monkeypatch.setattr(report_mod, "is_paper_example", lambda design: True)
    design = small_report["design"]
    rep = write_report(design, tmp_path / "rep", build_dir=small_report["build"])
    assert rep.paper_example and rep.claims
    html, md, body = _report_texts(tmp_path / "rep")
    assert body["paper_example"] is True and len(body["claims"]) == len(rep.claims)
    assert 'href="#claims"' in html and "Paper claims against this run" in md
    assert "paper claims:" in rep.summary_text()
    assert "not one of the paper" not in html + md
    for cl in rep.claims:
        assert cl.verdict in html and report_html._md(cl.claim) in md


def test_paper_example_is_the_committed_file_not_the_name(tmp_path):
    examples = REPO_ROOT / "examples"
    for name in PAPER_EXAMPLES:
        assert report_mod.is_paper_example(load_design(examples / f"{name}.toml")), name
    text = (examples / "paper_numerical.toml").read_text()
    edited = tmp_path / "paper_numerical.toml"      # same name, one gain changed
    edited.write_text(text.replace("k2 = 1.6", "k2 = 1.7", 1))
    assert "k2 = 1.7" in edited.read_text()
    assert not report_mod.is_paper_example(load_design(edited))
    same = tmp_path / "copy.toml"                   # the same numbers: the paper's example
    same.write_text(text)
    assert report_mod.is_paper_example(load_design(same))
    renamed = tmp_path / "mine.toml"
    renamed.write_text(text.replace('\nname = "paper_numerical"', '\nname = "mine"', 1))
    assert 'name = "mine"' in renamed.read_text()
    assert not report_mod.is_paper_example(load_design(renamed))
    assert not report_mod.is_paper_example(make_small_design(steps=40))


@pytest.mark.skipif(CHROMIUM is None, reason=_NO_CHROMIUM)
def test_html_renders_in_headless_chromium(small_report, tmp_path):
    _assert_renders(small_report["dir"] / "index.html", tmp_path, n_images=len(FIGURES),
                    claims=False)        # the small design is not one of the paper's


def _chromium(args: list[str], tmp_path: Path) -> subprocess.CompletedProcess:
    prof = tmp_path / "profile"
    prof.mkdir(exist_ok=True)
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
           "--no-first-run", "--disable-background-networking", "--disable-component-update",
           "--disable-sync", "--hide-scrollbars", f"--user-data-dir={prof}", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)


def _assert_renders(index: Path, tmp_path: Path, n_images: int, claims: bool = True) -> None:
    """--dump-dom holds the figures; a screenshot shows plotted lines (non-blank)."""
    url = index.resolve().as_uri()
    dom = _chromium(["--dump-dom", url], tmp_path)
    assert dom.returncode == 0, dom.stderr[-2000:]
    assert dom.stdout.count('src="data:image/svg+xml;base64,') == n_images
    assert ("Paper claims against this run" in dom.stdout) is claims
    shot = tmp_path / "shot.png"
    res = _chromium(["--window-size=1280,9000", f"--screenshot={shot}", url], tmp_path)
    assert res.returncode == 0 and shot.is_file(), res.stderr[-2000:]
    from matplotlib.image import imread

    img = imread(shot)[..., :3]
    nonwhite = np.mean(np.any(img < 0.9, axis=-1))
    assert nonwhite > 0.01, f"screenshot nearly blank ({nonwhite:.4f} non-white)"
    # matplotlib's first line colour (#1f77b4) is on screen: the figures were decoded
    blue = np.all(np.abs(img - np.array([0x1F, 0x77, 0xB4]) / 255) < 0.06, axis=-1)
    assert blue.sum() > 200, f"only {int(blue.sum())} line-coloured pixels: figures missing"


# ---------------------------------------------------------------------------
# Atomic replacement
# ---------------------------------------------------------------------------

def test_failed_run_leaves_previous_report_intact(small_report, tmp_path, monkeypatch):
    out = tmp_path / "rep"
    shutil.copytree(small_report["dir"], out)
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}

    def boom(ctx):
        raise RuntimeError("simulated failure while rendering")

    monkeypatch.setattr(report_html, "render_html", boom)
    with pytest.raises(RuntimeError, match="simulated failure"):
        write_report(small_report["design"], out, build_dir=small_report["build"])
    after = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert after == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rep"]  # no DIR.tmp-* left


def test_successful_run_replaces_old_report(small_report, tmp_path, monkeypatch):
    out = tmp_path / "rep"
    shutil.copytree(small_report["dir"], out)
    (out / "stale.txt").write_text("from an older report")
    design = small_report["design"]
    monkeypatch.setattr(verification, "verify",
                        lambda d, *, sim_result=None: _fake_verification(d, ("PASS", "PASS"),
                                                                         "PASS"))
    (small_report["build"] / "out.csv").write_text("k,t\n")  # e.g. left by `make` there
    rep = write_report(design, out, build_dir=small_report["build"])
    (small_report["build"] / "out.csv").unlink()
    assert not (out / "stale.txt").exists()
    assert not (out / "c" / "out.csv").exists()  # only the files the manifest names
    assert (out / "c" / "manifest.json").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rep"]  # old one deleted
    assert rep.verification.exit_code == 0 and rep.equivalence["passed"]
    assert rep.exit_code == 0
    assert json.loads((out / "verification.json").read_text())["counts"]["PASS"] == 3


def test_exit_code_one_when_a_check_fails_or_c_differs(small_report, tmp_path, monkeypatch):
    design = small_report["design"]
    monkeypatch.setattr(verification, "verify",
                        lambda d, *, sim_result=None: _fake_verification(d, ("PASS", "PASS"),
                                                                         "FAIL"))
    rep = write_report(design, tmp_path / "a", build_dir=small_report["build"])
    assert rep.verification.exit_code == 1 and rep.exit_code == 1
    # every check passes, but the C run differs from the VM run -> still exit 1
    monkeypatch.setattr(verification, "verify",
                        lambda d, *, sim_result=None: _fake_verification(d, ("PASS",), "PASS"))
    real = report_mod.compare_runs

    def perturbed(vm, c, rtol=report_mod.EQUIVALENCE_RTOL):
        return real(vm, replace(c, u=c.u * (1 + 1e-6)), rtol)

    monkeypatch.setattr(report_mod, "compare_runs", perturbed)
    rep = write_report(design, tmp_path / "b", build_dir=small_report["build"])
    assert rep.verification.exit_code == 0
    assert not rep.equivalence["passed"] and "MISMATCH" in rep.equivalence["statement"]
    assert rep.exit_code == 1
    assert "MISMATCH" in (tmp_path / "b" / "index.html").read_text()


def test_codegen_failure_is_reported_not_hidden(small_report, tmp_path, monkeypatch):
    import fsmc_sym.codegen.generator
    from fsmc_sym.base.errors import CodegenError

    def no_compiler(*args, **kwargs):
        raise CodegenError("compiler 'gcc' not found (simulated)")

    monkeypatch.setattr(fsmc_sym.codegen.generator, "generate", no_compiler)
    monkeypatch.setattr(verification, "verify",
                        lambda d, *, sim_result=None: _fake_verification(d, ("PASS",), "PASS"))
    rep = write_report(small_report["design"], tmp_path / "rep")
    assert rep.verification.exit_code == 0
    assert rep.exit_code == 1  # no C-versus-VM evidence: not a success
    assert not rep.equivalence["available"] and not rep.equivalence["passed"]
    assert "simulated" in rep.equivalence["statement"]
    assert not (tmp_path / "rep" / "c").exists()
    html = (tmp_path / "rep" / "index.html").read_text()
    assert "NOT RUN" in html and "compiler &#x27;gcc&#x27; not found" in html
    assert (tmp_path / "rep" / "figures" / "equivalence.svg").is_file()


def test_refuses_to_replace_a_folder_that_is_not_a_report(small_report, tmp_path):
    out = tmp_path / "precious"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    with pytest.raises(ReportError, match="not an fsmc report"):
        write_report(small_report["design"], out, build_dir=small_report["build"])
    assert (out / "notes.txt").read_text() == "keep me"
    (tmp_path / "file").write_text("x")
    with pytest.raises(ReportError, match="must be a folder"):
        write_report(small_report["design"], tmp_path / "file")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "precious"]


# ---------------------------------------------------------------------------
# C versus VM comparison and the claims table
# ---------------------------------------------------------------------------

@pytest.fixture(scope="module")
def vm_run():
    return simulate(_small())


def test_compare_runs_identical_is_bitwise(vm_run):
    eq = compare_runs(vm_run, replace(vm_run, backend="c"))
    assert eq["passed"] and eq["bitwise_identical"]
    assert eq["max_rel_diff"] == 0.0 and eq["steps_compared"] == vm_run.n_steps
    assert eq["statement"].startswith("bitwise identical")
    assert eq["per_step"]["rel_diff"] == [0.0] * vm_run.n_steps


def test_compare_runs_measures_relative_difference(vm_run):
    c = replace(vm_run, u=vm_run.u * (1 + 1e-12))
    eq = compare_runs(vm_run, c)
    assert eq["passed"] and not eq["bitwise_identical"]
    # normwise: |u| * 1e-12 / max |record and state| at each step, so <= 1e-12
    assert 0 < eq["max_rel_diff"] <= 1.000001e-12
    assert "not bitwise identical" in eq["statement"]
    bad = compare_runs(vm_run, replace(vm_run, u=vm_run.u * (1 + 1e-6)))
    assert not bad["passed"] and bad["statement"].startswith("MISMATCH")
    assert bad["max_rel_diff"] > 1e-9


def test_compare_runs_detects_different_divergence(vm_run):
    short = replace(vm_run, k=vm_run.k[:10], t=vm_run.t[:10],
                    **{f: getattr(vm_run, f)[:10] for f in ("y", "ybar", "e", "S", "u",
                                                            "ghat", "theta_norm")},
                    states=vm_run.states[:11], diverged=True, diverged_at=10)
    eq = compare_runs(vm_run, short)
    assert not eq["passed"] and eq["steps_compared"] == 10
    assert "MISMATCH" in eq["statement"] and eq["c_diverged_at"] == 10


def test_compare_runs_treats_equal_non_finite_last_state_as_equal(vm_run):
    st = vm_run.states.copy()
    st[-1, 0] = np.nan
    a = replace(vm_run, states=st)
    assert compare_runs(a, replace(a, states=st.copy()))["bitwise_identical"]
    st2 = st.copy()
    st2[-1, 0] = 1.0
    eq = compare_runs(a, replace(a, states=st2))
    assert not eq["passed"] and eq["max_rel_diff"] == np.inf


def _sectioned_verification(design, certificate: str | None) -> VerificationResult:
    """One check per section (the certificate only when given): a hypothesis that FAILs, a
    diagnostic that FAILs, a simulation check that PASSes."""
    checks = [CheckResult("gain_16", "Fake gain (16)", Verdict.FAIL, 1, -0.5, kind="proof",
                          message="fake hypothesis FAIL"),
              CheckResult("reaching_condition", "Fake reaching", Verdict.FAIL, 1, -1.0,
                          kind="proof", message="fake diagnostic FAIL"),
              CheckResult("closed_loop_simulation", "Fake closed loop", Verdict.PASS,
                          kind="simulation", message="fake converged")]
    if certificate is not None:
        checks.insert(0, CheckResult("closed_loop_certificate", "Fake certificate",
                                     Verdict(certificate), kind="proof",
                                     message=f"fake certificate {certificate}"))
    return VerificationResult(design.name, design.hash(), checks=checks,
                              versions=verification.tool_versions())


def _between(text: str, start: str, end: str) -> str:
    a = text.index(start)
    return text[a:text.index(end, a)]


def test_report_verdict_is_the_certificate_and_paper_keeps_the_old_rule(
        small_report, tmp_path, monkeypatch):
    design = small_report["design"]
    monkeypatch.setattr(verification, "verify",
                        lambda d, *, sim_result=None: _sectioned_verification(d, "PASS"))
    rep = write_report(design, tmp_path / "a", build_dir=small_report["build"])
    assert rep.equivalence["passed"] and rep.exit_code == 0     # a hypothesis FAILs: no matter
    body = json.loads((tmp_path / "a" / "report.json").read_text())
    assert body["verdict"] == "VERIFIED" and body["verdict_rule"] == "certificate"
    assert body["overall"]["certificate"] == "PASS" and body["paper_rule"]["exit_code"] == 1
    assert body["verification_passed"] is False                 # the old key, its old meaning
    assert "VERIFIED: closed-loop certificate PASS: fake certificate PASS" in rep.summary_text()
    rep = write_report(design, tmp_path / "b", build_dir=small_report["build"], paper=True)
    assert rep.exit_code == 1
    body = json.loads((tmp_path / "b" / "report.json").read_text())
    assert body["verdict"] == "NOT VERIFIED" and body["verdict_rule"] == "paper"
    assert "--paper" in (tmp_path / "b" / "report.md").read_text()
    monkeypatch.setattr(verification, "verify",
                        lambda d, *, sim_result=None: _sectioned_verification(d, "UNDECIDED"))
    rep = write_report(design, tmp_path / "c", build_dir=small_report["build"])
    assert rep.exit_code == 1
    assert "NOT VERIFIED: closed-loop certificate UNDECIDED" in rep.summary_text()


def test_html_and_markdown_show_the_three_sections(small_report, tmp_path, monkeypatch):
    from verification.result import CERTIFICATE_NOT_RUN, HYPOTHESES_FINDING

    design = small_report["design"]
    monkeypatch.setattr(verification, "verify",
                        lambda d, *, sim_result=None: _sectioned_verification(d, "FAIL"))
    write_report(design, tmp_path / "a", build_dir=small_report["build"])
    html = (tmp_path / "a" / "index.html").read_text(encoding="utf-8")
    md = (tmp_path / "a" / "report.md").read_text(encoding="utf-8")
    import html as html_lib

    heads = [('<h3 id="checks-certificate">Closed-loop certificate</h3>',
              '<h3 id="checks-hypotheses">Theorem 1 hypotheses (paper)</h3>',
              '<h3 id="checks-diagnostics">Diagnostics</h3>', '<h2 id="figures">'),
             ("### Closed-loop certificate", "### Theorem 1 hypotheses (paper)",
              "### Diagnostics", "## Figures")]
    for text, (h_c, h_h, h_d, end), esc in ((html, heads[0], html_lib.escape),
                                            (md, heads[1], report_html._md)):
        cert, hyp, diag = (_between(text, h_c, h_h), _between(text, h_h, h_d),
                           _between(text, h_d, end))
        assert "Fake certificate" in cert and "Fake gain (16)" not in cert
        assert "Fake gain (16)" in hyp and "Fake reaching" not in hyp
        assert esc(HYPOTHESES_FINDING) in hyp and "5,760" in hyp
        assert "Fake reaching" in diag and "Fake closed loop" in diag
        assert "NOT VERIFIED: closed-loop certificate FAIL: fake certificate FAIL" in text
    # without the certificate (an older verification): UNDECIDED, "not run"
    monkeypatch.setattr(verification, "verify",
                        lambda d, *, sim_result=None: _sectioned_verification(d, None))
    rep = write_report(design, tmp_path / "b", build_dir=small_report["build"])
    assert rep.exit_code == 1
    html = (tmp_path / "b" / "index.html").read_text(encoding="utf-8")
    md = (tmp_path / "b" / "report.md").read_text(encoding="utf-8")
    assert html_lib.escape(CERTIFICATE_NOT_RUN) in _between(html, heads[0][0], heads[0][1])
    assert report_html._md(CERTIFICATE_NOT_RUN) in _between(md, heads[1][0], heads[1][1])


def test_reachability_claim_is_decided_by_the_certificate(paper_designs):
    design = paper_designs["paper_numerical"]
    sim = simulate(design)
    reach = CheckResult("reaching_condition", "Reaching", Verdict.PASS, 1, 0.5, kind="proof")
    for cert, want in ((None, NOT_CHECKED), ("FAIL", NOT_REPRODUCED), ("UNDECIDED", UNDECIDED),
                       ("PASS", REPRODUCED)):
        checks = [reach] + ([] if cert is None else [
            CheckResult("closed_loop_certificate", "Certificate", Verdict(cert), kind="proof")])
        claims = {c.key: c for c in paper_claims(design, sim, VerificationResult(
            design.name, design.hash(), checks=checks))}
        assert claims["reaching"].verdict == want, cert
        assert claims["reaching"].checks == ("closed_loop_certificate",)
        assert "a diagnostic that does not decide it: S1 PASS" in claims["reaching"].measured


def test_claims_of_a_diverging_paper_run(paper_designs):
    # PREAMBLE / equations.md section 9: the faithful paper_numerical run diverges.
    design = paper_designs["paper_numerical"]
    sim = simulate(design)
    assert sim.diverged
    res = VerificationResult(design.name, design.hash(), checks=[
        CheckResult("lemma2", "Lemma 2", Verdict.PASS, subsystem=1, margin=1.0, kind="proof"),
        CheckResult("gain_16", "(16)", Verdict.PASS, subsystem=1, margin=0.05, kind="proof"),
        CheckResult("gain_16", "(16)", Verdict.FAIL, subsystem=2, margin=-0.5, kind="proof",
                    message="k2 = 0.6 <= bound 1.1"),
        CheckResult("chattering", "Chattering", Verdict.UNDECIDED, kind="simulation",
                    message="run diverged"),
        CheckResult("closed_loop_simulation", "Closed loop", Verdict.PASS, kind="simulation"),
    ])
    claims = {c.key: c for c in paper_claims(design, sim, res)}
    assert claims["lemma2"].verdict == REPRODUCED
    assert claims["gains_16"].verdict == NOT_REPRODUCED
    # the failing subsystem, its margin and why, in the measured column
    assert "S2 FAIL (margin -0.5): k2 = 0.6 <= bound 1.1" in claims["gains_16"].measured
    assert "S1 PASS (margin 0.05)" in claims["gains_16"].measured
    assert claims["no_chattering"].verdict == UNDECIDED
    assert claims["class_1"].verdict == NOT_CHECKED  # no structure check in this result
    # a diverged run never reproduces convergence, whatever a check says
    for key in ("outputs_converge", "sliding_converge"):
        assert claims[key].verdict == NOT_REPRODUCED
        assert f"DIVERGED at step {sim.diverged_at} of {design.steps}" in claims[key].measured


# ---------------------------------------------------------------------------
# The committed paper reports (reports/, regenerated by reports/regenerate.sh)
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("name", PAPER_EXAMPLES)
def test_committed_paper_report_is_self_contained(name):
    folder = REPO_ROOT / "reports" / name
    html = (folder / "index.html").read_text(encoding="utf-8")
    body = json.loads((folder / "report.json").read_text())
    ver = json.loads((folder / "verification.json").read_text())
    assert _external_refs(html) == []
    for text in (html, (folder / "report.md").read_text(encoding="utf-8")):
        assert not re.search(r"(/work/|/tmp/|/root/|/home/)", text), "absolute path"
    assert body["design"] == ver["design"] == name
    assert body["counts"] == ver["counts"]
    claims = {c["key"]: c for c in body["claims"]}
    assert set(claims) >= {"gains_16", "lemma2", "outputs_converge", "sliding_converge",
                           "no_chattering"}
    for c in body["claims"]:
        assert c["verdict"] in html
    assert html.count('src="data:image/svg+xml;base64,') == len(FIGURES)
    assert not any(p.suffix in (".so", ".o") for p in (folder / "c").rglob("*"))


@pytest.mark.skipif(CHROMIUM is None, reason=_NO_CHROMIUM)
def test_committed_paper_numerical_report_renders(tmp_path):
    _assert_renders(REPO_ROOT / "reports" / "paper_numerical" / "index.html", tmp_path,
                    n_images=len(FIGURES))


def test_untimed_report_json_has_no_wall_time():
    """``--no-timings`` (reports/regenerate.sh): every wall-time entry is None, the rest kept
    (a committed report is then a function of the design and the tool versions)."""
    from verification.report import _untimed

    body = {"elapsed_s": 1.5, "timings": {"figures": 3.2}, "checks": [
        {"evidence": {"interval_proof": {"seconds": 0.01, "boxes": 3}, "solve_time_s": 0.2}}],
        "runs_per_s": 10.0}
    out = _untimed(body)
    assert out["elapsed_s"] is None and out["timings"] is None
    ev = out["checks"][0]["evidence"]
    assert ev["interval_proof"] == {"seconds": None, "boxes": 3} and ev["solve_time_s"] is None
    assert out["runs_per_s"] == 10.0
