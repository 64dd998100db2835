"""Verdicts and result objects shared by every verification check.

A check returns a :class:`CheckResult` with a :class:`Verdict` (PASS, FAIL or
UNDECIDED), its margin, the tolerance used and the evidence (solver, status,
residuals, witness points). :class:`VerificationResult` collects them.
UNDECIDED never rolls up into PASS.

The overall verdict (issue 16) is decided by one rule, :meth:`VerificationResult.overall`:

* default: **VERIFIED** (exit 0) iff the check ``closed_loop_certificate``
  (kind proof: every trajectory of the closed loop as built, from X0, stays
  bounded and converges, or is ultimately bounded in a stated ball) is PASS
  and every check it relies on
  (:data:`CERTIFICATE_RELIES_ON`) is PASS; otherwise **NOT VERIFIED** (exit 1)
  with the certificate's reason. A result without the certificate (older
  JSON, a verification run without it) counts it as UNDECIDED, "not run".
* ``paper=True`` (``fsmc verify --paper``): the rule before issue 16 -- every
  check PASS -- over every check but the certificate.

The checks fall into three sections (:data:`SECTIONS`): the certificate, the
hypotheses of the paper's Theorem 1 (checked and reported, but they neither
suffice nor are needed for convergence: :data:`HYPOTHESES_FINDING`), and
diagnostics (the reaching condition and the simulation checks of one run).
"""

from __future__ import annotations

import enum
import textwrap
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fsmc_sym.base._io import atomic_write_text, to_json
from fsmc_sym.base.exact import CONVENTION

__all__ = ["Verdict", "CheckResult", "VerificationResult", "OverallVerdict", "Section",
           "SECTIONS", "CERTIFICATE_CHECK", "CERTIFICATE_RELIES_ON", "section_of"]



def is_wall_time_key(key: str) -> bool:
    """Whether a result/evidence key holds a wall time (``seconds``, ``*_time_s``,
    ``*elapsed_s``, ``timings``): left out of the report pages, and of every file of a
    report written with ``fsmc report --no-timings``."""
    k = key.lower()
    return k.endswith(("_time_s", "elapsed_s", "time_s")) or k in (
        "elapsed", "wall_time", "seconds", "timings")

class Verdict(str, enum.Enum):
    """Outcome of one check."""

    PASS = "PASS"
    FAIL = "FAIL"
    UNDECIDED = "UNDECIDED"

    def __str__(self) -> str:  # pragma: no cover - trivial
        return self.value


#: How strong the evidence behind a verdict is.
KINDS = ("proof", "numerical", "sampled", "estimate", "simulation")

#: How a PASS of each kind is counted in summaries.
KIND_LABELS = {"proof": "proved", "sampled": "sampled", "estimate": "estimated",
               "simulation": "simulated", "numerical": "numerical"}

#: Checks of the closed loop (not hypotheses of Theorem 1): excluded from ``--require-proof``.
SIMULATION_CHECKS = ("closed_loop_simulation", "chattering", "closed_loop_linearization")

#: The check that decides ``fsmc verify`` (issue 16): kind proof, PASS / FAIL / UNDECIDED.
CERTIFICATE_CHECK = "closed_loop_certificate"

#: Checks the certificate's theorem relies on besides itself: none. As issue 16
#: specifies it (``docs/certificate.md`` states and proves it), the theorem is about the
#: CasADi closed-loop step exactly as built (plant, reference model, DFLS substeps, law
#: (15) with sign or sat, adaptive law (17)), in real arithmetic, from the initial set
#: X0: bounded |u|, ||Theta||, |ghat| and |e_k|, |S_k| -> 0 (or a proven ultimate bound)
#: are proved of that map directly. So none of the paper's hypotheses enters: not (16),
#: Lemma 1 or 2, Assumptions 1-2 (bbar_i is only a constant of (15) and (17)), the class
#: structure (1), nor the Schur sliding or reference polynomials (convergence of e is
#: proved, not deduced from S = 0). Should the theorem ever use a check, its name goes
#: here, and VERIFIED then also needs it PASS.
CERTIFICATE_RELIES_ON: tuple[str, ...] = ()

#: The hypotheses of the paper's Theorem 1 (equations.md §1-§8): section "hypotheses".
HYPOTHESIS_CHECKS = ("sliding_polynomial", "reference_polynomial", "lemma2", "gain_16",
                     "structure", "assumption_1", "assumption_2", "lemma1_eps_h")

#: Checks that are neither the certificate nor a hypothesis: section "diagnostics".
#: (A check of an unknown name is shown there too.)
DIAGNOSTIC_CHECKS = ("reaching_condition", *SIMULATION_CHECKS)

#: The measured fact of issue 16 about the hypotheses (not measured by this module).
HYPOTHESES_FINDING = (
    "Checked and reported, but they neither suffice nor are needed for convergence. "
    "Measured by issue 16's campaign of 5,760 designs of the numerical example (both "
    "readings; sign and sat with boundary layers 0.05/0.1/0.5; k1, k2, alpha, beta, G on a "
    "grid; outcome from the paper's x0 in 50 steps): of the 2,688 designs that PASS (16), 50 "
    "converged (1.9 %); of the 210 converging designs only those 50 PASS (16). The committed "
    "counterexamples (examples/counterexample_theorem1_*.toml) meet every hypothesis the "
    "toolkit can prove and diverge. These checks do not decide the verdict (fsmc verify "
    "--paper restores the rule under which they did).")

#: What the diagnostics are (the reaching condition's measured fact: issue 16's campaign).
DIAGNOSTICS_NOTE = (
    "Not hypotheses and not deciding the verdict. The reaching condition proves a contraction "
    "of the switching term over the whole boundary layer under an exact equivalent control; "
    "it is neither necessary nor sufficient for convergence (issue 16's campaign of 5,760 "
    "designs: of the 2,040 that PASS it 107 converged (5.2 %), of the 374 that PASS it and "
    "(16) 12 converged (3.2 %), and 103 of the 210 converging designs FAIL it). The "
    "simulation checks judge one run from x0: evidence, not proof.")

#: Shown for a result without the certificate (older JSON, verification without it).
CERTIFICATE_NOT_RUN = (f"not run: no {CERTIFICATE_CHECK} check in this verification (older "
                       f"JSON, or a verification without the certificate)")


@dataclass(frozen=True)
class Section:
    """A section of the verdict tables and reports.

    Attributes
    ----------
    key : str
        ``"certificate"``, ``"hypotheses"`` or ``"diagnostics"`` (JSON ``sections[].key``).
    title : str
        Heading in the terminal table, the HTML and the Markdown.
    note : str
        One paragraph under the heading.
    """

    key: str
    title: str
    note: str


#: The sections, in the order shown.
SECTIONS = (
    Section("certificate", "Closed-loop certificate",
            "Decides the verdict: a proof, for the closed loop exactly as built (the CasADi "
            "step that is code-generated), that every trajectory from X0 stays bounded and "
            "converges, or is ultimately bounded in a stated ball (the certificate says "
            "which); PASS only with the proof, FAIL only with a rigorous witness, otherwise "
            "UNDECIDED with the reason."),
    Section("hypotheses", "Theorem 1 hypotheses (paper)", HYPOTHESES_FINDING),
    Section("diagnostics", "Diagnostics", DIAGNOSTICS_NOTE),
)


def section_of(name: str) -> str:
    """The key of the section a check of machine name ``name`` belongs to."""
    if name == CERTIFICATE_CHECK:
        return "certificate"
    return "hypotheses" if name in HYPOTHESIS_CHECKS else "diagnostics"


def _roll(verdicts: list[Verdict]) -> Verdict:
    """FAIL if any FAIL, else UNDECIDED if any UNDECIDED (or none), else PASS."""
    if not verdicts:
        return Verdict.UNDECIDED
    if Verdict.FAIL in verdicts:
        return Verdict.FAIL
    return Verdict.UNDECIDED if Verdict.UNDECIDED in verdicts else Verdict.PASS


@dataclass(frozen=True)
class OverallVerdict:
    """The verdict of a whole verification under one rule (module docstring).

    Attributes
    ----------
    rule : {"certificate", "paper"}
        ``"certificate"`` (default) or ``"paper"`` (``--paper``: every check but the
        certificate PASS, the rule before issue 16).
    verified : bool
        VERIFIED under the rule.
    certificate : Verdict
        The certificate's verdict; UNDECIDED when it was not run.
    certificate_run : bool
        False when the result has no ``closed_loop_certificate`` check.
    reason : str
        Why (the certificate's message, or what is missing or not PASS).
    """

    rule: str
    verified: bool
    certificate: Verdict
    certificate_run: bool
    reason: str

    @property
    def label(self) -> str:
        """``"VERIFIED"`` or ``"NOT VERIFIED"``."""
        return "VERIFIED" if self.verified else "NOT VERIFIED"

    @property
    def exit_code(self) -> int:
        """0 when verified, 1 otherwise."""
        return 0 if self.verified else 1

    def text(self) -> str:
        """``"NOT VERIFIED: closed-loop certificate UNDECIDED, not run: ..."``."""
        return f"{self.label}: {self.reason}"

    def short_text(self) -> str:
        """The verdict without the certificate's message, which its table row already says.

        ``"NOT VERIFIED: closed-loop certificate UNDECIDED (see its row above)"``; the
        paper rule's reason is short and kept whole; a missing relied-on check is kept.
        """
        if self.rule != "certificate" or not self.certificate_run:
            return self.text()
        short = f"closed-loop certificate {self.certificate.value} (see its row above)"
        _, sep, relies = self.reason.partition("; but it relies on ")
        return f"{self.label}: {short}" + (f"; but it relies on {relies}" if sep else "")

    def to_dict(self) -> dict[str, Any]:
        """Plain-dict form (for JSON)."""
        return {"rule": self.rule, "verdict": self.label, "verified": self.verified,
                "exit_code": self.exit_code, "certificate": self.certificate.value,
                "certificate_run": self.certificate_run, "reason": self.reason}


@dataclass(frozen=True)
class CheckResult:
    """The outcome of one check.

    Attributes
    ----------
    name : str
        Machine name of the check, e.g. ``"lemma2"`` or ``"gain_16"``.
    title : str
        Human-readable title, e.g. ``"Lemma 2: D_1 positive definite"``.
    verdict : Verdict
        PASS, FAIL or UNDECIDED.
    subsystem : int or None
        1-based subsystem index, or None for a check on the whole design.
    margin : float or None
        Signed distance to the boundary of the condition (positive = holds).
    tolerance : float or None
        Tolerance the verdict was decided with.
    kind : str
        One of ``"proof"``, ``"numerical"``, ``"sampled"``, ``"estimate"``,
        ``"simulation"``: how strong the evidence is.
    message : str
        One sentence saying what was found.
    evidence : dict
        JSON-serializable evidence (solver, status, residuals, witnesses).
    """

    name: str
    title: str
    verdict: Verdict
    subsystem: int | None = None
    margin: float | None = None
    tolerance: float | None = None
    kind: str = "numerical"
    message: str = ""
    evidence: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.verdict, Verdict):
            object.__setattr__(self, "verdict", Verdict(self.verdict))
        if self.kind not in KINDS:
            raise ValueError(f"CheckResult.kind must be one of {KINDS}, got {self.kind!r}")

    @property
    def passed(self) -> bool:
        """True only for PASS."""
        return self.verdict is Verdict.PASS

    def to_dict(self) -> dict[str, Any]:
        """Plain-dict form (for JSON)."""
        return {
            "name": self.name,
            "title": self.title,
            "subsystem": self.subsystem,
            "verdict": self.verdict.value,
            "margin": self.margin,
            "tolerance": self.tolerance,
            "kind": self.kind,
            "message": self.message,
            "evidence": self.evidence,
        }


@dataclass
class VerificationResult:
    """All checks run on one design.

    Attributes
    ----------
    design_name : str
        Name of the design.
    input_hash : str
        SHA-256 of the validated design the checks ran on.
    checks : list of CheckResult
        Every check, in the order run.
    versions : dict
        Versions of the tools used (casadi, cvxpy, clarabel, numpy, ...).
    suggestions : dict
        Synthesis hints (not verdicts), e.g. the G minimizing the k2 bound.
    """

    design_name: str
    input_hash: str
    checks: list[CheckResult] = field(default_factory=list)
    versions: dict[str, str] = field(default_factory=dict)
    suggestions: dict[str, Any] = field(default_factory=dict)
    elapsed_s: float | None = None

    @property
    def passed(self) -> bool:
        """True when every check is PASS (and there is at least one); not the verdict."""
        return bool(self.checks) and all(c.passed for c in self.checks)

    def overall(self, *, paper: bool = False) -> OverallVerdict:
        """The verdict of the whole verification (module docstring).

        Parameters
        ----------
        paper : bool, optional
            False (default): VERIFIED iff ``closed_loop_certificate`` is PASS and every
            check of :data:`CERTIFICATE_RELIES_ON` is PASS. True: the rule before issue
            16, every check but the certificate PASS (``fsmc verify --paper``).

        Returns
        -------
        OverallVerdict
        """
        cert = self.by_name(CERTIFICATE_CHECK)
        cv = _roll([c.verdict for c in cert])
        if paper:
            return self._paper_verdict(cv, bool(cert))
        if not cert:
            return OverallVerdict("certificate", False, cv, False,
                                  f"closed-loop certificate UNDECIDED, {CERTIFICATE_NOT_RUN}")
        bad = next((c for c in cert if c.verdict is cv), cert[0])
        reason = f"closed-loop certificate {cv.value}: {bad.message}"
        if cv is not Verdict.PASS:
            return OverallVerdict("certificate", False, cv, True, reason)
        for name in CERTIFICATE_RELIES_ON:
            need = _roll([c.verdict for c in self.by_name(name)])
            if need is not Verdict.PASS:
                why = "not run" if not self.by_name(name) else need.value
                return OverallVerdict("certificate", False, cv, True,
                                      f"{reason}; but it relies on {name}, which is {why}")
        return OverallVerdict("certificate", True, cv, True, reason)

    def _paper_verdict(self, cv: Verdict, cert_run: bool) -> OverallVerdict:
        """``overall(paper=True)``: every check but the certificate PASS."""
        rest = [c for c in self.checks if c.name != CERTIFICATE_CHECK]
        bad = sorted({c.name for c in rest if not c.passed})
        ok = bool(rest) and not bad
        if ok:
            reason = f"--paper: all {len(rest)} checks of the paper's rule PASS"
        elif not rest:
            reason = "--paper: no check was run"
        else:
            reason = f"--paper: not every check PASS ({', '.join(bad)})"
        return OverallVerdict("paper", ok, cv, cert_run, reason)

    @property
    def verified(self) -> bool:
        """VERIFIED under the default rule (the certificate)."""
        return self.overall().verified

    @property
    def exit_code(self) -> int:
        """Exit code of ``fsmc verify``: 0 when VERIFIED (the certificate rule), else 1."""
        return self.overall().exit_code

    @property
    def paper_exit_code(self) -> int:
        """Exit code of ``fsmc verify --paper``: 0 when every check but the certificate
        passes, else 1."""
        return self.overall(paper=True).exit_code

    def sections(self) -> list[tuple[Section, list[int]]]:
        """Each section of :data:`SECTIONS` with the indices of its checks in ``checks``."""
        return [(sec, [i for i, c in enumerate(self.checks) if section_of(c.name) == sec.key])
                for sec in SECTIONS]

    def counts(self) -> dict[str, int]:
        """Number of checks per verdict."""
        out = {v.value: 0 for v in Verdict}
        for c in self.checks:
            out[c.verdict.value] += 1
        return out

    def pass_by_kind(self) -> dict[str, int]:
        """Number of PASS verdicts per strength (proved, sampled, estimated, simulated, ...)."""
        out = {label: 0 for label in KIND_LABELS.values()}
        for c in self.checks:
            if c.passed:
                out[KIND_LABELS[c.kind]] += 1
        return out

    def counts_text(self) -> str:
        """``"12 PASS (7 proved, ...), 2 FAIL, 5 UNDECIDED"``."""
        c = self.counts()
        k = self.pass_by_kind()
        kinds = ", ".join(f"{n} {label}" for label, n in k.items() if n or label != "numerical")
        return f"{c['PASS']} PASS ({kinds}), {c['FAIL']} FAIL, {c['UNDECIDED']} UNDECIDED"

    def unproved_hypotheses(self) -> list[CheckResult]:
        """Checks of the paper's hypotheses (section "hypotheses") not PASS of kind proof."""
        return [c for c in self.checks if section_of(c.name) == "hypotheses"
                and not (c.passed and c.kind == "proof")]

    @property
    def proof_complete(self) -> bool:
        """True when every hypothesis check (section "hypotheses") is proved."""
        return bool(self.checks) and not self.unproved_hypotheses()

    def by_name(self, name: str) -> list[CheckResult]:
        """All checks with a given machine name."""
        return [c for c in self.checks if c.name == name]

    def to_dict(self) -> dict[str, Any]:
        """Plain-dict form (for JSON)."""
        return {
            "design": self.design_name,
            "input_hash": self.input_hash,
            "passed": self.passed,
            "exit_code": self.exit_code,
            "verdict": self.overall().label,
            "overall": self.overall().to_dict(),
            "paper_rule": self.overall(paper=True).to_dict(),
            "paper_exit_code": self.paper_exit_code,
            "certificate_relies_on": list(CERTIFICATE_RELIES_ON),
            "sections": [{"key": sec.key, "title": sec.title, "note": sec.note,
                          "checks": idx} for sec, idx in self.sections()],
            "counts": self.counts(),
            "pass_by_kind": self.pass_by_kind(),
            "proof_complete": self.proof_complete,
            "number_convention": CONVENTION,
            "versions": self.versions,
            "elapsed_s": self.elapsed_s,
            "checks": [c.to_dict() | {"section": section_of(c.name)} for c in self.checks],
            "suggestions": self.suggestions,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> VerificationResult:
        """Rebuild a result from its JSON form (:meth:`to_dict`), also of older JSON.

        Keys this version added (``verdict``, ``sections``, ``section``, ...) are
        recomputed, never read; a JSON without the certificate gives a result whose
        certificate is UNDECIDED "not run".
        """
        fields = ("name", "title", "verdict", "subsystem", "margin", "tolerance", "kind",
                  "message", "evidence")
        checks = [CheckResult(**{k: c[k] for k in fields if k in c})
                  for c in data.get("checks", [])]
        return cls(design_name=data.get("design", ""), input_hash=data.get("input_hash", ""),
                   checks=checks, versions=dict(data.get("versions") or {}),
                   suggestions=dict(data.get("suggestions") or {}),
                   elapsed_s=data.get("elapsed_s"))

    def to_json(self, path: str | Path | None = None) -> str:
        """Serialize to JSON; write atomically to ``path`` when given."""
        text = to_json(self.to_dict())
        if path is not None:
            atomic_write_text(path, text + "\n")
        return text

    def suggestions_text(self) -> str:
        """The synthesis hints for (16) as human-readable lines (not verdicts)."""
        lines = []
        for key, h in self.suggestions.items():
            label = key.replace("subsystem_", "subsystem ")
            if not h.get("available"):
                why = h.get("reason") or h.get("error") or h.get("status")
                lines.append(f"  {label}: no hint ({why})")
                continue
            if h.get("reaching") and h["reaching"].get("k2_max") is None:
                lines.append(f"  {label}: {h['reaching']['message']}")
                continue
            g = h.get("G_suggested") or {}
            gtxt = (f"G = {g.get('scale'):g} I" if g.get("form") == "scaled_identity"
                    else "G from the SDP (see JSON)")
            reach = h.get("reaching")
            if reach is None:
                sug = (f"suggest k2 = {h['k2_suggested']:.6g}, any k1 > 0"
                       if h.get("k2_suggested") is not None else "no k2 suggested")
                lines.append(
                    f"  {label}: with {gtxt} (||G^-1|| = {h['norm_G_inv']:.4g}), (16) needs "
                    f"k2 > {h['k2_min']:.6g} ({sug}); beta = {h['beta_opt']:.4g} would lower "
                    f"the bound to {h['k2_min_at_beta_opt']:.6g}")
                continue
            if reach.get("compatible"):
                sug = (f"suggest k1 = {h['k1_suggested']:.3g}, k2 = {h['k2_suggested']:.6g}")
            else:
                sug = f"no k2 satisfies both with {gtxt}"
            lines.append(f"  {label}: with {gtxt}: {reach['message']} ({sug})"
                         if reach.get("compatible") else f"  {label}: {reach['message']}")
        return "Synthesis hints (suggestions, not verdicts):\n" + "\n".join(lines) if lines else ""

    def table(self, *, paper: bool = False, width: int | None = None) -> str:
        """A text table of the verdicts, for the terminal, by section.

        Parameters
        ----------
        paper : bool, optional
            Decide the last line by the paper's rule (``fsmc verify --paper``).
        width : int, optional
            None (default, ``fsmc verify --format wide``): one line per check, however
            long its message, and the last line with the certificate's message. An int
            (``--format brief``, the terminal's width): every line at most ``width``
            characters (at least :data:`MIN_WIDTH`); the message column is wrapped, and
            the last line gives the verdict and points at the certificate's row instead
            of repeating its message.
        """
        head = ("verdict", "check", "sub", "margin", "kind", "message")
        groups: list[tuple[Section, list[tuple[str, ...]]]] = []
        for sec, idx in self.sections():
            rows = [_table_row(self.checks[i]) for i in idx]
            if sec.key == "certificate" and not rows:
                rows = [("UNDECIDED", "Closed-loop certificate", "", "", "proof",
                         CERTIFICATE_NOT_RUN)]
            if rows:
                groups.append((sec, rows))
        every = [head] + [r for _, rows in groups for r in rows]
        widths = _fit_widths([max(len(r[i]) for r in every) for i in range(5)], width)
        fmt = _row_formatter(widths, width)
        note_w = 100 if width is None else min(100, max(width, MIN_WIDTH))
        rule = "  ".join("-" * w for w in widths) + "  -------"
        lines = [*fmt(head), rule if width is None else rule[:max(width, MIN_WIDTH)].rstrip()]
        for sec, rows in groups:
            lines += ["", f"{sec.title}:"]
            wrap = textwrap.wrap if width is None else _wrap       # wide: as before
            lines += wrap(sec.note, note_w, initial_indent="  ", subsequent_indent="  ")
            for r in rows:
                lines += fmt(r)
        ov = self.overall(paper=paper)
        last = [f"{self.counts_text()} -> {ov.text() if width is None else ov.short_text()}",
                f"Numbers: {CONVENTION}."]
        lines.append("")
        for line in last:
            lines += [line] if width is None else _wrap(
                line, max(width, MIN_WIDTH), subsequent_indent="  ")
        return "\n".join(lines)


#: Narrowest table :meth:`VerificationResult.table` wraps to.
MIN_WIDTH = 60
#: Narrowest message column beside the other columns; below it the message goes under the row.
_MIN_MESSAGE = 30


def _wrap(text: str, width: int, **kwargs: Any) -> list[str]:
    """:func:`textwrap.wrap` without breaking at hyphens ("closed-loop" stays whole)."""
    return textwrap.wrap(text, width, break_on_hyphens=False, **kwargs)


def _fit_widths(widths: list[int], width: int | None) -> list[int]:
    """Column widths of the verdict table: as measured, or with the check column narrowed
    so that the five columns fit in ``width`` (titles then wrap inside their column)."""
    if width is None:
        return list(widths)
    over = sum(widths) + 2 * len(widths) - max(width, MIN_WIDTH)
    return [widths[0], max(12, widths[1] - max(over, 0)), *widths[2:]]


def _row_formatter(widths: list[int], width: int | None):
    """The lines of one row of the verdict table: one line (``width`` None) or, within
    ``width``, the check title wrapped in its column and the message wrapped beside the
    columns or, when the space left is under ``_MIN_MESSAGE``, under the row."""
    indent = sum(widths) + 2 * len(widths)

    def cols(r: tuple[str, ...]) -> list[str]:
        title = [r[1]] if width is None else (_wrap(r[1], widths[1]) or [""])
        first = "  ".join(c.ljust(widths[i]) for i, c in enumerate((r[0], title[0], *r[2:5])))
        pad = " " * (widths[0] + 2)
        return [first] + [pad + t for t in title[1:]]

    def fmt(r: tuple[str, ...]) -> list[str]:
        head = cols(r)
        if width is None:
            return [(head[0] + "  " + r[5]).rstrip()]
        w = max(width, MIN_WIDTH)
        if w - indent >= _MIN_MESSAGE:
            msg = _wrap(r[5], w - indent)
            out = [h.ljust(indent) for h in head]
            out += [" " * indent] * (len(msg) - len(out))
            return [(o + m).rstrip() for o, m in zip(out, msg + [""] * len(out), strict=False)]
        return [h.rstrip() for h in head] + _wrap(
            r[5], w, initial_indent="    ", subsequent_indent="    ")

    return fmt


def _table_row(c: CheckResult) -> tuple[str, ...]:
    """One row of :meth:`VerificationResult.table`."""
    margin = "" if c.margin is None else f"{c.margin:.4g}"
    sub = "" if c.subsystem is None else str(c.subsystem)
    return (c.verdict.value, c.title, sub, margin, c.kind, c.message)
