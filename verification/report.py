"""Verification reports: simulation, C code generation, C-versus-VM equivalence, checks.

:func:`write_report` is what ``fsmc report DESIGN.toml --out DIR`` runs. It

1. simulates the closed loop -- plant (1), reference model (2), control law
   (15), adaptive law (17) -- on the CasADi virtual machine;
2. generates and compiles the C code (:func:`fsmc_sym.codegen.generator.generate`),
   runs the same N steps as compiled C (:func:`fsmc_sym.codegen.generator.simulate_c`)
   and compares it with the VM run step by step;
3. runs every verification check (:func:`verification.verify`), shown by
   section: the closed-loop certificate (it decides VERIFIED), Theorem 1's
   hypotheses (paper) -- the sliding polynomial (7), Lemma 2, the gain
   conditions (16), Assumptions 1-2, the structure of class (1), Lemma 1 /
   eps_h -- and the diagnostics (reaching condition, closed-loop simulation);
4. for the paper's own examples only (:func:`is_paper_example`: the name of one of
   :data:`PAPER_EXAMPLES` and the design hash of the committed ``examples/<name>.toml``),
   confronts the claims of the paper's Sec. 4-5 (conditions (16) and Lemma 2
   satisfied, outputs and sliding variables converge, no chattering) with what
   was measured, claim by claim; a report on any other design (the user's own)
   has no paper-claims table and does not speak of reproducing the paper;
5. writes ``index.html`` (self-contained: figures as data URIs, a print
   style sheet, no network), ``report.md``, ``verification.json``,
   ``report.json``, the figures (PNG and SVG) and the generated C sources
   (``c/``, without compiled binaries).

The report is built in a sibling temporary folder ``DIR.tmp-p<pid>-XXXX`` and
moved into place only when complete; a run that fails (or is stopped by Ctrl-C
or SIGTERM) leaves a previous report in ``DIR`` untouched and removes its
temporary folder, and the temporaries of runs that were killed outright are
removed by the next run. Every number in the report comes from the run.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import os
import secrets
import shutil
import subprocess
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fsmc_sym.base._escape import mathtext
from fsmc_sym.base._files import (
    TEMP_MARKER,
    make_temp_dir,
    mark_temp_dir,
    pid_tag,
    remove_stale,
    unmark_temp_dir,
)
from fsmc_sym.base._io import atomic_write_bytes, atomic_write_text, to_json
from verification.equivalence import EQUIVALENCE_RTOL, ReportError, compare_runs
from verification.result import (
    CERTIFICATE_CHECK,
    CheckResult,
    Verdict,
    VerificationResult,
    is_wall_time_key,
)

__all__ = ["Claim", "Report", "ReportError", "write_report", "compare_runs", "paper_claims",
           "EQUIVALENCE_RTOL", "PAPER_EXAMPLES", "is_paper_example"]

#: The paper's examples, committed as ``examples/<name>.toml``: only their reports carry
#: the paper-claims table.
PAPER_EXAMPLES = ("paper_numerical", "paper_arm_step", "paper_arm_sine")
#: Where the committed examples are (the repository's ``examples/``).
EXAMPLES_DIR = Path(__file__).resolve().parents[1] / "examples"

#: Marker written into ``report.json``: a folder holding it may be replaced.
REPORT_FORMAT = "fsmc-report/1"

#: Figure kinds drawn by :meth:`fsmc_sym.SimulationResult.save_figures`.
FIGURE_KINDS = ("outputs", "sliding", "inputs", "adaptive")

#: Salt of the SVG element ids: fixed, so that an unchanged run gives unchanged SVG files.
_SVG_SALT = "fsmc-report"

#: Suffixes of compiled artifacts never kept in a report.
_BINARY_SUFFIXES = (".so", ".o", ".a", ".dylib", ".dll", ".exe", ".obj", ".lib", ".pyc")

#: Claim verdicts.
REPRODUCED, NOT_REPRODUCED, UNDECIDED, NOT_CHECKED = (
    "REPRODUCED", "NOT REPRODUCED", "UNDECIDED", "NOT CHECKED")


# ---------------------------------------------------------------------------
# Result objects
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Claim:
    """One claim of the paper set against what this run measured.

    Attributes
    ----------
    key : str
        Machine name, e.g. ``"outputs_converge"``.
    claim : str
        The claim in words.
    source : str
        Where the paper makes it (section, figures, equation).
    checks : tuple of str
        Names of the verification checks that decide it.
    verdict : str
        ``"REPRODUCED"``, ``"NOT REPRODUCED"``, ``"UNDECIDED"`` or ``"NOT CHECKED"``.
    measured : str
        What was measured here, with the numbers of this run.
    details : tuple of str
        One line per check consulted (verdict, subsystem, message).
    """

    key: str
    claim: str
    source: str
    checks: tuple[str, ...]
    verdict: str
    measured: str
    details: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """Plain-dict form (for JSON)."""
        return {"key": self.key, "claim": self.claim, "source": self.source,
                "checks": list(self.checks), "verdict": self.verdict,
                "measured": self.measured, "details": list(self.details)}


@dataclass
class Report:
    """What :func:`write_report` wrote.

    Attributes
    ----------
    out_dir : pathlib.Path
        The report folder (final location).
    design_name : str
        Name of the design.
    verification : VerificationResult
        Every check with its evidence (also in ``verification.json``).
    equivalence : dict
        The C-versus-VM comparison (see :func:`compare_runs`); ``"passed"`` says
        whether it holds.
    claims : list of Claim
        The paper-claims table.
    exit_code : int
        The verification's under the rule used (``verification.overall(paper=paper)``:
        0 only when VERIFIED), or 1 when the C-versus-VM equivalence fails or could
        not be run.
    elapsed_s : float
        Wall time of the whole report.
    timings : dict
        Wall time of each stage in seconds.
    files : list of str
        Files of the report, relative to ``out_dir``.
    """

    out_dir: Path
    design_name: str
    verification: VerificationResult
    equivalence: dict[str, Any]
    claims: list[Claim]
    exit_code: int
    elapsed_s: float
    timings: dict[str, float] = field(default_factory=dict)
    files: list[str] = field(default_factory=list)
    paper: bool = False
    paper_example: bool = True

    def summary_text(self) -> str:
        """A few lines for the terminal."""
        eq = self.equivalence
        lines = [
            f"report for {self.design_name} written to {self.out_dir} "
            f"({self.elapsed_s:.1f} s)",
            f"  checks: {self.verification.counts_text()}"
            f" -> {self.verification.overall(paper=self.paper).text()}",
            f"  C vs VM: {eq.get('statement', eq.get('status', '?'))}",
        ]
        if self.paper_example:
            lines.append("  paper claims:")
            width = max((len(cl.claim) for cl in self.claims), default=0)
            for cl in self.claims:
                lines.append(f"    {cl.claim.ljust(width)}  {cl.verdict}")
        lines.append(f"  open {self.out_dir / 'index.html'}; exit code {self.exit_code}")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """Plain-dict form (the body of ``report.json``, without the per-step arrays)."""
        return {
            "format": REPORT_FORMAT,
            "design": self.design_name,
            "exit_code": self.exit_code,
            "verification_passed": self.verification.passed,
            "verdict": self.verification.overall(paper=self.paper).label,
            "verdict_rule": "paper" if self.paper else "certificate",
            "overall": self.verification.overall().to_dict(),
            "paper_rule": self.verification.overall(paper=True).to_dict(),
            "counts": self.verification.counts(),
            "pass_by_kind": self.verification.pass_by_kind(),
            "equivalence": {k: v for k, v in self.equivalence.items() if k != "per_step"},
            "paper_example": self.paper_example,
            "claims": [c.to_dict() for c in self.claims],
            "files": self.files,
        }


# ---------------------------------------------------------------------------
# C versus VM
# ---------------------------------------------------------------------------

# ---------------------------------------------------------------------------
# Paper claims
# ---------------------------------------------------------------------------

def _fmt_vec(v: Sequence[float]) -> str:
    return "[" + ", ".join(f"{float(x):.3g}" for x in v) + "]"


def _check_lines(checks: Sequence[CheckResult]) -> tuple[str, ...]:
    out = []
    for c in checks:
        sub = f"subsystem {c.subsystem}: " if c.subsystem is not None else ""
        out.append(f"{c.verdict.value} -- {sub}{c.title}: {c.message}")
    return tuple(out)


def _roll_up(checks: Sequence[CheckResult]) -> str:
    if not checks:
        return NOT_CHECKED
    if any(c.verdict is Verdict.FAIL for c in checks):
        return NOT_REPRODUCED
    if any(c.verdict is Verdict.UNDECIDED for c in checks):
        return UNDECIDED
    return REPRODUCED


def _per_check_summary(checks: Sequence[CheckResult]) -> str:
    """``S1 PASS (margin 0.05); S2 FAIL (margin -0.5): why``; check names added when mixed."""
    if not checks:
        return "no such check was run"
    mixed = len({c.name for c in checks}) > 1
    parts = []
    for c in checks:
        name = f"{c.name} " if mixed else ""
        sub = f"S{c.subsystem} " if c.subsystem is not None else ""
        marg = "" if c.margin is None else f" (margin {c.margin:.3g})"
        why = f": {c.message}" if (c.verdict is not Verdict.PASS and c.message) else ""
        parts.append(f"{name}{sub}{c.verdict.value}{marg}{why}")
    return "; ".join(parts)


def _divergence_text(sim) -> str:
    return (f"the closed loop DIVERGED at step {sim.diverged_at} of {sim.steps_requested} "
            f"(t = {sim.diverged_at * sim.Ts:.3g} s; {sim.reason})")


def is_paper_example(design) -> bool:
    """True when ``design`` is one of the paper's examples as committed.

    Its name is one of :data:`PAPER_EXAMPLES` and its :meth:`~fsmc_sym.Design.hash`
    equals that of ``examples/<name>.toml`` (so a renamed copy, an edited gain or another
    horizon is the user's own design). False when the committed file is not there.
    """
    name = getattr(design, "name", None)
    path = EXAMPLES_DIR / f"{name}.toml"
    if name not in PAPER_EXAMPLES or not path.is_file():
        return False
    from fsmc_sym.base.errors import DesignError
    from fsmc_sym.design.schema import load_design

    try:
        committed = load_design(path)
    except (DesignError, OSError):
        return False
    return committed.hash() == design.hash()


def paper_claims(design, sim, verification: VerificationResult) -> list[Claim]:
    """The paper's claims (Sec. 4-5) against this run.

    Parameters
    ----------
    design : fsmc_sym.Design
    sim : fsmc_sym.SimulationResult
        The VM run the verification used.
    verification : VerificationResult

    Returns
    -------
    list of Claim
        Design conditions (7), Lemma 2, (16) with eps_h, Assumptions 1-2, class (1);
        reachability of the sliding modes (decided by the closed-loop certificate,
        NOT CHECKED without it; the reaching condition is quoted as a diagnostic);
        then the closed-loop claims: outputs converge, sliding variables converge,
        control without chattering. A claim is NOT REPRODUCED when a check deciding
        it fails (or, for the convergence claims, when the run diverged), UNDECIDED
        when one is undecided, NOT CHECKED when no check was run.
    """
    by = verification.by_name
    tol = design.verification.convergence_tol
    claims: list[Claim] = []

    def simple(key: str, claim: str, source: str, names: Sequence[str],
               finding: str | None = None) -> None:
        checks = [c for nm in names for c in by(nm)]
        measured = _per_check_summary(checks)
        if finding:
            measured += f". Finding: {finding}"
        claims.append(Claim(key, claim, source, tuple(names), _roll_up(checks),
                            measured, _check_lines(checks)))

    from .lmi import FINDING as LEMMA2_FINDING
    from .reaching import FINDING as REACHING_FINDING

    simple("sliding_hurwitz", "Sliding manifolds S_i = C_i e_i are discrete Hurwitz",
           "Sec. 3, (3)-(7); C_i of Sec. 5", ["sliding_polynomial"])
    simple("lemma2", "Lemma 2 holds: D_i > 0 for some lambda > 0",
           "Sec. 4, Lemma 2 (used in the proof of Theorem 1)", ["lemma2"], LEMMA2_FINDING)
    simple("gains_16", "Gains satisfy inequality (16): k_1 > 0, k_2 > alpha/(2 beta) + "
           "beta ||G^-1|| / 2", "Sec. 4, (16); Sec. 5 'designed ... by inequality (16)'",
           ["gain_16"])
    reach = _per_check_summary(by("reaching_condition"))
    simple("reaching", "The sliding modes are reachable with the gains of (15)-(16)",
           "Sec. 4.2, Theorem 1 ('the sliding modes (6) and (7) are reachable')",
           [CERTIFICATE_CHECK], f"decided by the closed-loop certificate (S_k -> 0 from X0); "
           f"the reaching condition, a diagnostic that does not decide it: {reach}. "
           f"{REACHING_FINDING}")
    simple("eps_h", "eps_h > |eps| (the third condition of (16))",
           "Sec. 4, (16) and Lemma 1", ["lemma1_eps_h"])
    simple("assumptions", "bbar_i bounds df_i/du_i > 0 (Assumptions 1-2)",
           "Sec. 2, Assumptions 1-2; Sec. 5 'according to Assumption 1'",
           ["assumption_1", "assumption_2"])
    simple("class_1", "The plant belongs to class (1) (f_i depends on u_i only)",
           "Sec. 2, (1); Sec. 5.2 'model (23) is a typical example of Eq. (1)'",
           ["structure"])

    return claims + _closed_loop_claims(sim, verification, tol)


def _closed_loop_claims(sim, verification: VerificationResult, tol: float) -> list[Claim]:
    """The claims on the run: outputs and sliding variables converge, no chattering
    (the verdict of the simulation checks, and the run itself)."""
    by = verification.by_name
    claims: list[Claim] = []
    cl = by("closed_loop_simulation")
    if sim.diverged:
        last = (f"; last finite |e| = {_fmt_vec(np.abs(sim.e[-1]))}" if sim.n_steps else "")
        out_meas = _divergence_text(sim) + last
        out_verdict = NOT_REPRODUCED
    else:
        fe = np.abs(sim.e[-1]) if sim.n_steps else np.array([np.nan])
        out_meas = (f"completed {sim.n_steps} steps; final |e| = {_fmt_vec(fe)} "
                    f"(tolerance {tol:g}); {_per_check_summary(cl)}")
        out_verdict = _roll_up(cl)
    claims.append(Claim("outputs_converge", "Outputs converge to the reference",
                        "Sec. 4, Theorem 1; Sec. 5, Figs. 3-4, 10-11, 14-16",
                        ("closed_loop_simulation",), out_verdict, out_meas, _check_lines(cl)))

    if sim.diverged:
        mx = (f"; max |S| before = {_fmt_vec(np.max(np.abs(sim.S), axis=0))}"
              if sim.n_steps else "")
        s_meas = _divergence_text(sim) + mx
        s_verdict = NOT_REPRODUCED
    else:
        fs = np.abs(sim.S[-1]) if sim.n_steps else np.array([np.nan])
        s_meas = (f"completed {sim.n_steps} steps; final |S| = {_fmt_vec(fs)} "
                  f"(tolerance {tol:g}); {_per_check_summary(cl)}")
        s_verdict = _roll_up(cl)
        if s_verdict == REPRODUCED and not np.all(fs <= tol):
            s_verdict = NOT_REPRODUCED
    claims.append(Claim("sliding_converge", "Sliding variables converge to zero",
                        "Sec. 4, Theorem 1; Sec. 5, Figs. 5-6, 12, 17",
                        ("closed_loop_simulation",), s_verdict, s_meas, _check_lines(cl)))

    ch = by("chattering")
    ch_meas = ("; ".join((f"u_{c.subsystem}: " if c.subsystem is not None else "") + c.message
                         for c in ch) if ch else "no chattering check was run")
    if sim.diverged:
        ch_meas = f"{ch_meas} ({_divergence_text(sim)})"
    claims.append(Claim("no_chattering", "Control signals without chattering",
                        "Sec. 4.3; Sec. 5, Figs. 7-8, 13, 18", ("chattering",), _roll_up(ch),
                        ch_meas, _check_lines(ch)))
    return claims


# ---------------------------------------------------------------------------
# Figures
# ---------------------------------------------------------------------------

def _save_fig(fig, path: Path) -> Path:
    import io

    import matplotlib

    buf = io.BytesIO()
    kw = {"metadata": {"Date": None}} if path.suffix == ".svg" else {"dpi": 110}
    with matplotlib.rc_context({"svg.hashsalt": _SVG_SALT}):
        fig.savefig(buf, format=path.suffix.lstrip("."), **kw)
    return atomic_write_bytes(path, buf.getvalue())


def equivalence_figure(equivalence: dict[str, Any], design_name: str):
    """The C-versus-VM figure: relative difference per step on a log scale.

    Parameters
    ----------
    equivalence : dict
        Output of :func:`compare_runs` (or an ``available: False`` record).
    design_name : str

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.0, 2.8), layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    ax.set_xlabel("step k")
    ax.set_ylabel("|C - VM| / |VM|")
    ax.grid(True, alpha=0.3, which="both")
    if not equivalence.get("available"):
        ax.text(0.5, 0.5, "C backend not run:\n" + mathtext(equivalence.get("error", "?")),
                transform=ax.transAxes, ha="center", va="center", wrap=True)
        ax.set_title(f"{mathtext(design_name)}: C versus VM -- not available")
        return fig
    ps = equivalence["per_step"]
    k = np.asarray(ps["k"], dtype=float)
    rel = np.asarray(ps["rel_diff"], dtype=float)
    eps = float(np.finfo(float).eps)
    ax.set_yscale("log")
    if equivalence["bitwise_identical"]:
        ax.set_ylim(1e-18, 1e-6)
        ax.text(0.5, 0.5, f"bitwise identical on all {equivalence['steps_compared']} steps\n"
                          "(|C - VM| = 0: nothing to draw on a log scale)",
                transform=ax.transAxes, ha="center", va="center")
        if k.size:
            ax.set_xlim(k[0], k[-1] if k[-1] > k[0] else k[0] + 1)
    else:
        nz = rel > 0
        ax.semilogy(k[nz], rel[nz], ".", ms=3, label="relative difference (nonzero steps)")
        if np.any(~nz):
            ax.plot([], [], " ", label=f"{int(np.sum(~nz))} steps with |C - VM| = 0")
        ax.axhline(equivalence["rtol"], color="red", ls="--", lw=0.8,
                   label=f"tolerance {equivalence['rtol']:g}")
        ax.axhline(eps, color="gray", ls=":", lw=0.8, label="machine epsilon")
        ax.legend(loc="best", fontsize=8)
    ax.set_title(f"{mathtext(design_name)}: C versus VM, max relative difference "
                 f"{equivalence['max_rel_diff']:.3g}", fontsize=10)
    return fig


# ---------------------------------------------------------------------------
# Helpers: folders, C sources, versions
# ---------------------------------------------------------------------------

def _is_binary(path: Path) -> bool:
    if path.suffix.lower() in _BINARY_SUFFIXES:
        return True
    try:
        with path.open("rb") as fh:
            head = fh.read(4)
    except OSError:
        return False
    return head in (b"\x7fELF", b"MZ\x90\x00") or head[:4] in (
        b"\xcf\xfa\xed\xfe", b"\xce\xfa\xed\xfe")


def _keep_sources(src: Path, dst: Path, names: set[str] | None = None
                  ) -> list[dict[str, Any]]:
    """Copy (or, when ``src == dst``, prune) the generated C: keep text, drop binaries.

    ``names`` (paths relative to ``src``) restricts what is kept to the files the
    build's manifest names; anything else in the folder (binaries, outputs of a
    ``make`` run, stray files of a user build folder) is not kept.
    """
    kept = []
    same = src.resolve() == dst.resolve()
    for p in sorted(src.rglob("*")):
        if not p.is_file():
            continue
        rel = p.relative_to(src)
        if (_is_binary(p) or "__pycache__" in rel.parts
                or (names is not None and rel.as_posix() not in names)):
            if same:
                p.unlink()
            continue
        target = dst / rel
        if not same:
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(p, target)
        data = target.read_bytes()
        kept.append({"path": rel.as_posix(), "bytes": len(data),
                     "sha256": hashlib.sha256(data).hexdigest()[:16]})
    if same:  # remove folders emptied by the pruning
        for d in sorted((q for q in src.rglob("*") if q.is_dir()), reverse=True):
            if not any(d.iterdir()):
                d.rmdir()
    return kept


def _scrub_paths(folder: Path, replacements: Sequence[tuple[str, str]]) -> None:
    """Replace machine-specific absolute paths in the kept text files."""
    reps = [(a, b) for a, b in replacements if a]
    if not reps:
        return
    for p in folder.rglob("*"):
        if not p.is_file():
            continue
        try:
            text = p.read_text(encoding="utf-8")
        except (UnicodeDecodeError, OSError):
            continue
        new = text
        for a, b in reps:
            new = new.replace(a, b)
        if new != text:
            atomic_write_text(p, new)


def _compiler_version(manifest: dict[str, Any] | None) -> str:
    """The C compiler's version (from the build manifest when it says, else ``cc --version``)."""
    cc = None
    if manifest:
        for key in ("compiler_version", "compiler", "cc"):
            val = manifest.get(key)
            if isinstance(val, dict):
                val = val.get("version") or val.get("name")
            if isinstance(val, str) and val:
                if key == "compiler_version" or any(ch.isdigit() for ch in val):
                    return val.splitlines()[0]
                cc = val
    cc = cc or os.environ.get("CC") or "cc"
    exe = shutil.which(cc.split()[0]) if cc else None
    if exe is None:
        return f"{cc}: not found"
    try:
        out = subprocess.run([exe, "--version"], capture_output=True, text=True, timeout=20,
                             check=False).stdout
    except (OSError, subprocess.SubprocessError) as exc:
        return f"{cc}: {type(exc).__name__}"
    return out.splitlines()[0].strip() if out.strip() else cc


def _display_source(source: str | None) -> str | None:
    """The design file as a path relative to the working directory (never absolute)."""
    if not source:
        return None
    p = Path(source)
    if not p.is_absolute():
        return p.as_posix()
    try:
        return p.resolve().relative_to(Path.cwd().resolve()).as_posix()
    except ValueError:
        return p.name


def _check_out_dir(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise ReportError(f"out_dir must be a folder, got the existing file {str(out)!r}")
    if out.is_dir() and any(out.iterdir()):
        marker = out / "report.json"
        ok = False
        if marker.is_file():
            try:
                ok = f'"format": "{REPORT_FORMAT}"' in marker.read_text(encoding="utf-8")
            except (OSError, UnicodeDecodeError):
                ok = False
        if not ok:
            raise ReportError(f"out_dir {str(out)!r} exists, is not empty and is not an fsmc "
                              f"report (no report.json of format {REPORT_FORMAT}); refusing to "
                              f"replace it")
    cwd = Path.cwd().resolve()
    if out.resolve() == cwd or out.resolve() in cwd.parents:
        raise ReportError(f"out_dir must not be the working folder or one of its parents, got "
                          f"{str(out)!r}")


def _normalize_modes(folder: Path) -> None:
    """Give the report the umask's usual modes (temporary files are created 0600/0700)."""
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(folder, 0o777 & ~mask)
    for p in folder.rglob("*"):
        if p.is_symlink():
            continue
        os.chmod(p, (0o777 if p.is_dir() else 0o666) & ~mask)


def _swap_into_place(tmp: Path, out: Path) -> None:
    """Replace ``out`` by ``tmp``: rename the old report away, rename the new in, delete old."""
    old = None
    if out.exists():
        old = out.with_name(f"{out.name}.old-{pid_tag()}{secrets.token_hex(4)}")
        os.rename(out, old)
        mark_temp_dir(old)          # removed by a later run if this one is killed now
    unmark_temp_dir(tmp)             # it becomes the report
    try:
        os.rename(tmp, out)
    except BaseException:
        if old is not None:
            os.rename(old, out)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


# ---------------------------------------------------------------------------
# The report
# ---------------------------------------------------------------------------

def _run_c(design, vm, tmp: Path, build_dir: Path | None
           ) -> tuple[dict[str, Any], Any, float, float]:
    """Generate, compile and run the C code; compare it with the VM run."""
    from fsmc_sym.base.errors import CodegenError
    from fsmc_sym.codegen.generator import generate, simulate_c

    where = tmp / "c" if build_dir is None else build_dir
    t0 = time.perf_counter()
    try:
        # the VM computes in double: a float design is checked on its double build here
        build = generate(design, where, compile=True, force=False, real="double")
        t_gen = time.perf_counter() - t0
        t1 = time.perf_counter()
        c_res = simulate_c(design, build_dir=where, real="double")
        t_c = time.perf_counter() - t1
    except (CodegenError, OSError) as exc:
        eq = {"available": False, "passed": False, "bitwise_identical": False,
              "error": f"{type(exc).__name__}: {exc}",
              "statement": f"NOT RUN: the C code could not be generated, compiled or run "
                           f"({type(exc).__name__}: {exc})"}
        return eq, None, time.perf_counter() - t0, 0.0
    eq = compare_runs(vm, c_res)
    eq["c_elapsed_s"] = float(c_res.elapsed_s)
    eq["vm_elapsed_s"] = float(vm.elapsed_s)
    eq["backend"] = getattr(c_res, "backend", "c")
    if design.codegen.real == "float":     # issue 12: float32 next to the C-versus-VM check
        from .precision import float_report_section

        if build_dir is None:
            with tempfile.TemporaryDirectory(prefix="fsmc-float-") as emb:
                eq["float_vs_double"] = float_report_section(design, c_res, Path(emb))
        else:
            eq["float_vs_double"] = float_report_section(
                design, c_res, where.parent / f"{where.name}_embedded")
        eq["passed"] = bool(eq["passed"] and eq["float_vs_double"]["passed"])
    return eq, build, t_gen, t_c


def _load_campaign(design, campaign_dir):
    """The finished campaign in ``campaign_dir`` (None if not given); ReportError if bad."""
    if campaign_dir is None:
        return None
    from fsmc_sym.base.errors import CampaignError
    from fsmc_sym.campaign.runner import load_campaign

    try:
        camp = load_campaign(campaign_dir)
    except CampaignError as exc:
        raise ReportError(f"--campaign: {exc}") from None
    if camp.summary.get("design_hash") != design.hash():
        raise ReportError(f"--campaign {str(campaign_dir)!r} is a campaign of another design "
                          f"({camp.summary.get('design')!r})")
    return camp


def _campaign_figures(camp, fig_dir: Path) -> dict[str, Any]:
    import matplotlib

    with matplotlib.rc_context({"svg.hashsalt": _SVG_SALT}):
        paths = camp.save_figures(fig_dir / "_campaign")
    names = []
    for p in paths:
        target = fig_dir / f"campaign_{p.name}"
        os.replace(p, target)
        if p.suffix == ".png":
            names.append(target.stem)
    shutil.rmtree(fig_dir / "_campaign", ignore_errors=True)
    return {"summary": camp.summary, "figures": names,
            "dir": _display_source(str(camp.out_dir))}


def write_report(design, out_dir: str | os.PathLike[str], *, build_dir=None,
                 sim_result=None, campaign_dir=None, paper: bool = False,
                 timings: bool = True) -> Report:
    """Simulate, code-generate, compare C with the VM, verify, and write a report.

    Parameters
    ----------
    design : fsmc_sym.Design
        The validated design.
    out_dir : path
        Report folder. It is replaced atomically: the report is written into a
        sibling ``<out_dir>.tmp-XXXX`` and renamed into place only when complete.
        An existing non-empty folder is replaced only if it is an fsmc report.
    build_dir : path, optional
        Where to generate and compile the C code (an unchanged design reuses
        the build there). Default: ``out_dir/c`` (built inside the temporary
        folder). The C sources, header, Makefile and manifest are kept in
        ``out_dir/c`` either way; compiled binaries are not.
    sim_result : fsmc_sym.SimulationResult, optional
        A VM run of the design to reuse (default: simulated here).
    campaign_dir : path, optional
        A finished campaign folder (``fsmc campaign``) of this design: its counts,
        settings and figures are added (``figures/campaign_*``).
    paper : bool, optional
        Decide the exit code and the summary by the paper's rule (every check but the
        certificate PASS, the rule before issue 16) instead of the certificate
        (``fsmc report --paper``). The report's content is the same either way.
    timings : bool, optional
        False (``fsmc report --no-timings``, what ``reports/regenerate.sh`` writes): leave
        out every wall time and the date, in the pages and in the JSON, so that the
        report is a function of the design and the tool versions, byte for byte.

    Returns
    -------
    Report
        ``exit_code`` is the verification's under the rule (0 only when VERIFIED),
        or 1 when the C-versus-VM equivalence fails or could not be run.

    Raises
    ------
    ReportError
        If ``out_dir`` is an existing file or a non-empty folder that is not a report.
    """
    t_start = time.perf_counter()
    out = Path(out_dir)
    camp, build_dir = _check_report_inputs(design, out, build_dir, campaign_dir)
    tmp = _report_tmp_dir(out)
    try:
        report = _write_report_into(design, out, tmp, build_dir, sim_result, camp, t_start,
                                    paper, timings)
        _normalize_modes(tmp)
        _swap_into_place(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return report


def _check_report_inputs(design, out: Path, build_dir, campaign_dir) -> tuple[Any, Path | None]:
    """Validate before any work: ``out`` may be replaced (ReportError otherwise), the
    campaign folder belongs to this design, and ``build_dir`` is not inside ``out``.

    Returns the loaded campaign (or None) and the build folder (None: ``out/c``).
    """
    _check_out_dir(out)
    camp = _load_campaign(design, campaign_dir)
    if build_dir is not None:
        build_dir = Path(build_dir)
        if build_dir.resolve() == (out / "c").resolve():
            build_dir = None
        elif out.resolve() in build_dir.resolve().parents:
            raise ReportError(f"build_dir must not be inside out_dir (the old report is "
                              f"deleted); got {str(build_dir)!r} inside {str(out)!r}")
    return camp, build_dir


def _report_tmp_dir(out: Path) -> Path:
    """The sibling temporary folder the report is written into (stale ones of killed
    runs are removed first)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    for kind in ("tmp", "old"):   # left by earlier runs that were killed (SIGKILL)
        remove_stale(out.parent, f"{out.name}.{kind}-")
    return make_temp_dir(out.parent, f"{out.name}.tmp-")


def _write_report_into(design, out: Path, tmp: Path, build_dir: Path | None, sim_result,
                       camp, t_start: float, paper: bool = False,
                       keep_times: bool = True) -> Report:
    """Everything of :func:`write_report` written into ``tmp``: simulation, C
    equivalence, verification, figures, C sources, ``report.md``, ``index.html`` and
    ``report.json``."""
    from fsmc_sym.model.loop import simulate

    from . import verify

    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    vm = simulate(design) if sim_result is None else sim_result
    timings["simulation_vm"] = time.perf_counter() - t0 if sim_result is None else 0.0

    eq, build, t_gen, t_c = _run_c(design, vm, tmp, build_dir)
    timings["codegen_compile"] = t_gen
    timings["simulation_c"] = t_c

    t0 = time.perf_counter()
    result = verify(design, sim_result=vm)
    timings["verification"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    example = is_paper_example(design)
    claims = paper_claims(design, vm, result) if example else []
    fig_dir, campaign_ctx = _report_figures(design, vm, eq, camp, tmp)
    timings["figures"] = time.perf_counter() - t0

    manifest, c_files = _report_c_sources(build, tmp, build_dir, keep_times)
    versions = dict(result.versions)
    versions["compiler"] = _compiler_version(manifest)

    if keep_times:
        result.to_json(tmp / "verification.json")
    else:
        atomic_write_text(tmp / "verification.json", to_json(_untimed(result.to_dict())) + "\n")
    elapsed = time.perf_counter() - t_start
    exit_code = 1 if (result.overall(paper=paper).exit_code != 0 or not eq.get("passed")) else 0
    ctx = {
        "design": design,
        "source": _display_source(design.source),
        "sim": vm,
        "verification": result,
        "equivalence": eq,
        "claims": claims,
        "paper_example": example,
        "versions": versions,
        "c_files": c_files,
        "manifest": manifest,
        "build_dir": None if build_dir is None else _display_source(str(build_dir)),
        "exit_code": exit_code,
        "paper": paper,
        "timings": {k: round(v, 2) for k, v in timings.items()} if keep_times else None,
        "elapsed_s": elapsed if keep_times else None,
        "generated": _dt.date.today().isoformat() if keep_times else None,
        "out_name": _display_source(str(out)) or out.name,
        "figure_dir": fig_dir,
        "figure_kinds": (*FIGURE_KINDS, "equivalence"),
        "campaign": campaign_ctx,
    }
    files = _render_report(tmp, ctx)
    report = Report(out_dir=out, design_name=design.name, verification=result,
                    equivalence=eq, claims=claims, exit_code=exit_code,
                    elapsed_s=time.perf_counter() - t_start, timings=timings,
                    files=files, paper=paper, paper_example=example)
    body = report.to_dict()
    body["equivalence_per_step"] = eq.get("per_step")
    atomic_write_text(tmp / "report.json", to_json(body if keep_times else _untimed(body)) + "\n")
    return report


def _untimed(obj: Any) -> Any:
    """``obj`` with every wall-time entry (``seconds``, ``*_time_s``, ``*elapsed_s``,
    ``timings``) set to None, recursively (``fsmc report --no-timings``)."""
    if isinstance(obj, dict):
        return {k: (None if is_wall_time_key(str(k)) else _untimed(v)) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_untimed(v) for v in obj]
    return obj


def _report_figures(design, vm, eq: dict[str, Any], camp, tmp: Path
                    ) -> tuple[Path, dict[str, Any] | None]:
    """Write the simulation, equivalence and (if any) campaign figures into
    ``tmp/figures``; return that folder and the campaign's context (or None)."""
    fig_dir = tmp / "figures"
    fig_dir.mkdir()
    import matplotlib

    with matplotlib.rc_context({"svg.hashsalt": _SVG_SALT}):
        vm.save_figures(fig_dir, formats=("png", "svg"), kinds=FIGURE_KINDS)
    efig = equivalence_figure(eq, design.name)
    for fmt in ("png", "svg"):
        _save_fig(efig, fig_dir / f"equivalence.{fmt}")
    campaign_ctx = _campaign_figures(camp, fig_dir) if camp is not None else None
    return fig_dir, campaign_ctx


def _report_c_sources(build, tmp: Path, build_dir: Path | None, keep_times: bool = True
                      ) -> tuple[dict[str, Any] | None, list[dict[str, Any]]]:
    """Copy the generated C into ``tmp/c``: the sources are kept, binaries dropped,
    absolute paths scrubbed; a failed generation keeps nothing. Returns the build's
    manifest (or None) and the kept files with their sizes and hashes."""
    c_dir = tmp / "c"
    manifest = dict(getattr(build, "manifest", None) or {}) if build is not None else None
    c_files: list[dict[str, Any]] = []
    if build is not None:
        src = Path(getattr(build, "out_dir", c_dir if build_dir is None else build_dir))
        c_dir.mkdir(exist_ok=True)
        listed = getattr(build, "files", None)
        names = ({str(v) for v in listed.values()} | {"manifest.json"}
                 if isinstance(listed, dict) and listed else None)
        c_files = _keep_sources(src, c_dir, names)
        reps = [(str(src.resolve()), "."), (str(src), "."), (str(tmp.resolve()), "."),
                (str(Path.cwd().resolve()) + os.sep, "")]
        _scrub_paths(c_dir, reps)
        if not keep_times and (c_dir / "manifest.json").is_file():
            import json

            m = _untimed(json.loads((c_dir / "manifest.json").read_text(encoding="utf-8")))
            atomic_write_text(c_dir / "manifest.json", to_json(m) + "\n")
        c_files = _keep_sources(c_dir, c_dir)  # sizes/hashes after scrubbing
    elif c_dir.exists():  # a failed generation keeps nothing
        shutil.rmtree(c_dir)
    return manifest, c_files


def _render_report(tmp: Path, ctx: dict[str, Any]) -> list[str]:
    """Render ``report.md`` and ``index.html`` from ``ctx`` into ``tmp``; return the
    sorted relative paths of every file of the report (``report.json`` included, which
    the caller writes next)."""
    from ._html import render_html, render_markdown

    atomic_write_text(tmp / "report.md", render_markdown(ctx))
    atomic_write_text(tmp / "index.html", render_html(ctx))
    files = sorted(p.relative_to(tmp).as_posix() for p in tmp.rglob("*")
                   if p.is_file() and p.relative_to(tmp).as_posix() != TEMP_MARKER)
    files.append("report.json")
    return sorted(files)
