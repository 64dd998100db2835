"""Verdicts and result objects shared by every verification check.

A check returns a :class:`CheckResult` with a :class:`Verdict` (PASS, FAIL or
UNDECIDED), its margin, the tolerance used and the evidence (solver, status,
residuals, witness points). :class:`VerificationResult` collects them; it
passes only when every check passes -- UNDECIDED never rolls up into PASS.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fsmc_sym.base._io import atomic_write_text, to_json
from fsmc_sym.base.exact import CONVENTION

__all__ = ["Verdict", "CheckResult", "VerificationResult"]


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
        """True when every check is PASS (and there is at least one)."""
        return bool(self.checks) and all(c.passed for c in self.checks)

    @property
    def exit_code(self) -> int:
        """0 when every check passes, 1 otherwise."""
        return 0 if self.passed else 1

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
        """Hypothesis checks (all but the closed-loop ones) that are not PASS of kind proof."""
        return [c for c in self.checks if c.name not in SIMULATION_CHECKS
                and not (c.passed and c.kind == "proof")]

    @property
    def proof_complete(self) -> bool:
        """True when every hypothesis check (closed-loop checks excluded) is proved."""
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
            "counts": self.counts(),
            "pass_by_kind": self.pass_by_kind(),
            "proof_complete": self.proof_complete,
            "number_convention": CONVENTION,
            "versions": self.versions,
            "elapsed_s": self.elapsed_s,
            "checks": [c.to_dict() for c in self.checks],
            "suggestions": self.suggestions,
        }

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

    def table(self) -> str:
        """A fixed-width text table of the verdicts, for the terminal."""
        rows = [("verdict", "check", "sub", "margin", "kind", "message")]
        for c in self.checks:
            margin = "" if c.margin is None else f"{c.margin:.4g}"
            sub = "" if c.subsystem is None else str(c.subsystem)
            rows.append((c.verdict.value, c.title, sub, margin, c.kind, c.message))
        widths = [max(len(r[i]) for r in rows) for i in range(5)]
        lines = []
        for j, r in enumerate(rows):
            cells = [r[i].ljust(widths[i]) for i in range(5)] + [r[5]]
            lines.append("  ".join(cells).rstrip())
            if j == 0:
                lines.append("  ".join("-" * w for w in widths) + "  -------")
        lines.append("")
        lines.append(f"{self.counts_text()} -> {'PASS' if self.passed else 'NOT VERIFIED'}")
        lines.append(f"Numbers: {CONVENTION}.")
        return "\n".join(lines)
