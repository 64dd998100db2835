"""Rendering of verification reports as self-contained HTML and as Markdown.

Private helpers of :mod:`verification.report`. Both renderers take the same
context dict and lay out the same content, one named stage per section: the
bottom line (VERIFIED only with the closed-loop certificate PASS, or by the
paper's rule with ``ctx["paper"]``), the design (parameters of (1), (2),
(3)-(7), (9)-(10), (15)-(17)), the paper-claims table (for the paper's own examples
only, ``ctx["paper_example"]``: a report on the user's design neither has it nor
speaks of reproducing the paper), the checks by section
(closed-loop certificate, Theorem 1 hypotheses (paper), diagnostics;
:data:`verification.result.SECTIONS`), the figures, the C-versus-VM
comparison, the evidence of every check, the generated C, the tool versions
and the command that regenerates the report.

The HTML embeds every figure as a base64 ``data:image/svg+xml`` URI and its
style sheet inline (with a print style sheet); it references nothing outside
the file, so it reads offline and prints.
"""

from __future__ import annotations

import base64
import html
import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any
from urllib.parse import quote

from fsmc_sym.base._escape import markdown_text
from fsmc_sym.base.exact import CONVENTION

from .precision import float_rows
from .result import CERTIFICATE_NOT_RUN, is_wall_time_key

__all__: list[str] = []

#: Longest list shown in full in the evidence tables (the JSON holds everything).
_MAX_LIST = 8
#: Deepest nesting of evidence shown.
_MAX_DEPTH = 4

_CAPTIONS = {
    "outputs": "Outputs y<sub>i</sub> (solid) against the reference-model outputs "
               "ybar<sub>i</sub> (dashed), VM run. A red dotted line marks the step where "
               "the run diverged.",
    "sliding": "Sliding variables S<sub>i,k</sub> = C<sub>i</sub> e<sub>i,k</sub> (3)-(7).",
    "inputs": "Control inputs u<sub>i,k</sub> of the control law (15).",
    "adaptive": "DFLS output ghat<sub>i</sub> and the norm of Theta<sub>i</sub> "
                "(adaptive law (17)).",
    "equivalence": "Compiled C versus CasADi VM: relative difference per step "
                   "(infinity norm over the record and the next state), log scale.",
}
_TITLES = {"outputs": "Outputs against reference", "sliding": "Sliding variables",
           "inputs": "Control inputs", "adaptive": "ghat and |Theta|",
           "equivalence": "C versus VM"}

_CSS = """
:root { --pass: #1b7f3b; --fail: #b3261e; --und: #9a6700; --muted: #555; }
* { box-sizing: border-box; }
body { font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; margin: 0 auto;
       max-width: 62rem; padding: 1rem 1.5rem 3rem; line-height: 1.45; color: #111; }
h1 { font-size: 1.6rem; margin-bottom: .2rem; }
h2 { font-size: 1.25rem; border-bottom: 1px solid #ccc; padding-bottom: .2rem;
     margin-top: 2rem; }
h3 { font-size: 1.05rem; margin-bottom: .3rem; }
table { border-collapse: collapse; margin: .5rem 0 1rem; font-size: .88rem; }
th, td { border: 1px solid #ccc; padding: .25rem .45rem; text-align: left;
         vertical-align: top; }
th { background: #f3f3f3; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
table.ev { font-size: .8rem; margin: .2rem 0; }
table.ev th { background: #fafafa; font-weight: normal; color: var(--muted); }
code, .mono { font-family: "SFMono-Regular", Consolas, "Liberation Mono", monospace;
              font-size: .85em; }
.v { font-weight: bold; white-space: nowrap; }
.v-PASS, .v-REPRODUCED, .v-ok { color: var(--pass); }
.v-FAIL, .v-NOT-REPRODUCED, .v-bad { color: var(--fail); }
.v-UNDECIDED, .v-NOT-CHECKED { color: var(--und); }
.banner { border: 2px solid; padding: .6rem .9rem; margin: 1rem 0; border-radius: 4px; }
.banner.ok { border-color: var(--pass); background: #eef8f1; }
.banner.bad { border-color: var(--fail); background: #fdf0ef; }
.muted { color: var(--muted); }
figure { margin: 1rem 0; page-break-inside: avoid; break-inside: avoid; }
figure img { max-width: 100%; height: auto; border: 1px solid #eee; }
figcaption { font-size: .85rem; color: var(--muted); }
nav ol { columns: 2; font-size: .9rem; }
.check { border-left: 4px solid #ccc; padding: .1rem .8rem; margin: .8rem 0;
         break-inside: avoid; }
.check.PASS { border-color: var(--pass); } .check.FAIL { border-color: var(--fail); }
.check.UNDECIDED { border-color: var(--und); }
@media print {
  body { max-width: none; padding: 0; font-size: 10pt; }
  nav { display: none; }
  a { color: inherit; text-decoration: none; }
  h2 { break-after: avoid; }
  table, .check { break-inside: avoid; }
  .banner { border-width: 1px; }
  @page { margin: 1.5cm; }
}
"""


# ---------------------------------------------------------------------------
# Formatting
# ---------------------------------------------------------------------------

def _num(v: Any, digits: int = 6) -> str:
    """A number with ``digits`` significant digits; other values as text."""
    if v is None:
        return ""
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return f"{v:.{digits}g}"
    return str(v)


def _vec(v: Sequence[Any], digits: int = 6) -> str:
    return "[" + ", ".join(_num(float(x), digits) for x in v) + "]"


def _esc(s: Any) -> str:
    return html.escape(str(s), quote=True)


class _Raw(str):
    """Markdown written by this module (bold verdicts, links, code): not escaped again."""


def _md(s: Any) -> str:
    """Text shown literally in Markdown (also in a table cell): no raw HTML, no markup."""
    return s if isinstance(s, _Raw) else markdown_text(s)


def _md_code(s: str) -> str:
    """A Markdown code span holding ``s`` literally (fence longer than any backtick run)."""
    s = " ".join(str(s).splitlines())
    run = max((len(m) for m in re.findall("`+", s)), default=0)
    fence = "`" * (run + 1)
    return f"{fence} {s} {fence}" if run else f"{fence}{s}{fence}"


def _vclass(verdict: str) -> str:
    return "v v-" + verdict.replace(" ", "-")


def _verdict_html(verdict: str) -> str:
    return f'<span class="{_vclass(verdict)}">{_esc(verdict)}</span>'


def _verdict_md(verdict: str) -> str:
    return _Raw(f"**{_md(verdict)}**")




def _shorten(obj: Any, depth: int = 0) -> Any:
    """Evidence for display: long lists cut, deep nesting summarized, wall times left out."""
    if isinstance(obj, Mapping):
        if depth >= _MAX_DEPTH:
            return f"{{{len(obj)} entries; see verification.json}}"
        return {str(k): _shorten(v, depth + 1) for k, v in obj.items()
                if not is_wall_time_key(str(k))}
    if isinstance(obj, (list, tuple)):
        if depth >= _MAX_DEPTH:
            return f"[{len(obj)} entries; see verification.json]"
        items = [_shorten(v, depth + 1) for v in obj[:_MAX_LIST]]
        if len(obj) > _MAX_LIST:
            items.append(f"... {len(obj) - _MAX_LIST} more (see verification.json)")
        return items
    return obj


def _is_scalar(v: Any) -> bool:
    return v is None or isinstance(v, (str, int, float, bool))


def _ev_html(obj: Any) -> str:
    """Evidence as nested HTML tables."""
    if isinstance(obj, Mapping):
        if not obj:
            return '<span class="muted">(none)</span>'
        rows = "".join(f"<tr><th>{_esc(k)}</th><td>{_ev_html(v)}</td></tr>"
                       for k, v in obj.items())
        return f'<table class="ev">{rows}</table>'
    if isinstance(obj, list):
        if all(_is_scalar(v) for v in obj):
            return '<span class="mono">[' + ", ".join(_esc(_num(v)) for v in obj) + "]</span>"
        if all(isinstance(v, Mapping) for v in obj[:_MAX_LIST]) and obj and isinstance(
                obj[0], Mapping):
            keys: list[str] = []
            for v in obj:
                if isinstance(v, Mapping):
                    keys += [k for k in v if k not in keys]
            head = "".join(f"<th>{_esc(k)}</th>" for k in keys)
            body = ""
            for v in obj:
                if isinstance(v, Mapping):
                    body += "<tr>" + "".join(f"<td>{_ev_html(v.get(k, ''))}</td>"
                                             for k in keys) + "</tr>"
                else:
                    body += f'<tr><td colspan="{len(keys)}">{_esc(v)}</td></tr>'
            return f'<table class="ev"><tr>{head}</tr>{body}</table>'
        return "<br>".join(_ev_html(v) for v in obj)
    if isinstance(obj, str):
        return _esc(obj)
    return f'<span class="mono">{_esc(_num(obj))}</span>'


def _ev_md(obj: Any, indent: int = 0) -> list[str]:
    """Evidence as a nested Markdown bullet list."""
    pad = "  " * indent
    lines: list[str] = []
    if isinstance(obj, Mapping):
        for k, v in obj.items():
            if _is_scalar(v) or (isinstance(v, list) and all(_is_scalar(x) for x in v)):
                lines.append(f"{pad}- {_md(k)}: {_ev_inline(v)}")
            else:
                lines.append(f"{pad}- {_md(k)}:")
                lines += _ev_md(v, indent + 1)
    elif isinstance(obj, list):
        for v in obj:
            if isinstance(v, Mapping):
                lines.append(f"{pad}- " + ", ".join(f"{_md(k)}: {_ev_inline(x)}"
                                                     for k, x in v.items()))
            else:
                lines.append(f"{pad}- {_ev_inline(v)}")
    else:
        lines.append(f"{pad}- {_ev_inline(obj)}")
    return lines


def _ev_inline(v: Any) -> str:
    if isinstance(v, list):
        return "[" + ", ".join(_ev_inline(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{_md(k)}: {_ev_inline(x)}" for k, x in v.items()) + "}"
    if isinstance(v, str):
        return _md(v)
    return f"`{_num(v)}`"


# ---------------------------------------------------------------------------
# Content shared by both renderers
# ---------------------------------------------------------------------------

def _g_text(s) -> str:
    M = s.fuzzy.n_rules
    if s.G_kind == "scalar":
        return f"{_num(float(s.G))} I ({M}x{M})"
    if s.G_kind == "diagonal":
        return f"diag, {M} entries in [{_num(float(min(s.G)))}, {_num(float(max(s.G)))}]"
    return f"full {M}x{M}"


def _design_tables(design, source: str | None) -> tuple[list[tuple[str, str]],
                                                        list[str], list[list[str]]]:
    """(general rows, subsystem header, subsystem rows)."""
    sim = design.simulation
    opts = ", ".join(f"{k} = {v}" for k, v in design.plant_spec.options) or "(defaults)"
    plant_name = design.plant_spec.name or design.plant_spec.module or design.plant.name
    ver = design.verification
    general = [
        ("design", design.name),
        ("description", design.description or "-"),
        ("design file", source or "(built in Python)"),
        ("design hash (SHA-256)", design.hash()),
        ("plant", f"{plant_name} ({opts})"),
        ("plant description", getattr(design.plant, "description", "") or "-"),
        ("subsystems m / states n / relative degrees r",
         f"{design.m} / {design.n} / {list(design.plant.r)}"),
        ("sampling period Ts", f"{_num(sim.Ts)} s"),
        ("steps N", f"{sim.steps} ({_num(sim.steps * sim.Ts)} s)"),
        ("x0 (plant state)", _vec(sim.x0)),
        ("xr0 (reference state)", _vec(sim.xr0)),
        ("divergence threshold", _num(sim.divergence_threshold)),
        ("convergence tolerance (|e|, |S| at the end)", _num(ver.convergence_tol)),
        ("bound of a small run (tail |e|, |S|; else large)", _num(ver.small_tol)),
        ("Lemma 2: required lambda_min(D)", _num(ver.lemma2_eps)),
        ("Omega box (Assumptions 1-2)",
         "from the trajectory, widened by " + _num(ver.omega_margin)
         if ver.omega_lower is None else f"{_vec(ver.omega_lower)} .. {_vec(ver.omega_upper)}"),
        ("random samples in Omega / seed", f"{ver.samples} / {ver.seed}"),
        ("code generation", f"prefix {design.codegen.prefix}, graph {design.codegen.graph}"),
    ]
    header = ["parameter", "symbol"] + [f"subsystem {i}" for i in range(1, design.m + 1)]
    subs = design.subsystems
    spec = [
        ("relative degree", "r_i", lambda s: str(s.r)),
        ("sliding coefficients (3)-(7)", "C_i", lambda s: _vec(s.C)),
        ("reference model (2)", "a_i = [a_0..a_{r-1}]", lambda s: _vec(s.a)),
        ("reference signal", "r_i(k)", lambda s: s.reference.describe()),
        ("bound of df_i/du_i", "bbar_i", lambda s: _num(s.bbar)),
        ("adaptation", "alpha_i", lambda s: _num(s.alpha)),
        ("adaptation", "beta_i", lambda s: _num(s.beta)),
        ("adaptation gain", "G_i", _g_text),
        ("switching gain", "eps_{i,h}", lambda s: _num(s.eps_h)),
        ("gain", "k_{i,1}", lambda s: _num(s.k1)),
        ("gain", "k_{i,2}", lambda s: _num(s.k2)),
        ("switching function", "sgn / sat",
         lambda s: s.switching + (f" (boundary layer {_num(s.boundary_layer)})"
                                  if s.switching == "sat" else "")),
        ("membership functions (9)-(10)", "", lambda s: s.fuzzy.membership),
        ("partition", "phi_j", lambda s: _vec(s.fuzzy.phi, 4)),
        ("Gaussian width", "sigma_j", lambda s: _vec(s.fuzzy.sigma, 4)),
        ("rules", "M = 3^n", lambda s: str(s.fuzzy.n_rules)),
        ("DFLS substeps per plant step", "round(Ts/tau)", lambda s: str(s.fuzzy.substeps)),
        ("initial consequents", "Theta_i(0)",
         lambda s: "0" if not any(s.fuzzy.theta0) else f"given ({len(s.fuzzy.theta0)} values)"),
        ("initial DFLS output", "ghat_i(0)", lambda s: _num(s.fuzzy.ghat0)),
    ]
    rows = [[label, sym] + [fn(s) for s in subs] for label, sym, fn in spec]
    return general, header, rows


def _bottom_line(ctx: Mapping[str, Any]) -> dict[str, Any]:
    """The verdicts in a few sentences: what holds, what does not, and why."""
    res = ctx["verification"]
    eq = ctx["equivalence"]
    sim = ctx["sim"]
    claims = ctx["claims"]

    ov = res.overall(paper=bool(ctx.get("paper")))
    head = (f"{ov.text()}. {res.counts_text()} "
            f"checks; C versus VM: {eq.get('statement', '?')}; exit code {ctx['exit_code']}.")
    d = ctx["design"]
    designed = (f"A discrete-time adaptive fuzzy sliding-mode controller (15), (17) for the "
                f"plant {d.plant_spec.name or d.plant.name} ({d.m} subsystems, {d.n} states), "
                f"Ts = {_num(d.Ts)} s, {d.steps} steps, references "
                + ", ".join(s.reference.describe() for s in d.subsystems) + ".")
    holds = [cl for cl in claims if cl.verdict == "REPRODUCED"]
    fails = [cl for cl in claims if cl.verdict == "NOT REPRODUCED"]
    other = [cl for cl in claims if cl.verdict not in ("REPRODUCED", "NOT REPRODUCED")]
    why: list[str] = []
    if sim.diverged:
        why.append(f"The closed loop diverged at step {sim.diverged_at} of "
                   f"{sim.steps_requested} ({sim.reason}); the records before it are kept "
                   f"and plotted.")
    conds = {cl.key: cl.verdict for cl in claims}
    if (all(conds.get(k) == "REPRODUCED" for k in ("sliding_hurwitz", "lemma2", "gains_16"))
            and conds.get("outputs_converge") == "NOT REPRODUCED"):
        why.append("The design conditions the paper gives -- C_i discrete Hurwitz, Lemma 2 and "
                   "the gain inequality (16) -- hold, yet the outputs do not converge: those "
                   "conditions are not sufficient here. The checks that fail name the "
                   "hypotheses of Theorem 1 that do not hold for this design.")
    unmet = [cl for cl in claims if cl.key in _DESIGN_CLAIMS and cl.verdict == "NOT REPRODUCED"]
    for cl in unmet:
        why.append(f"Hypothesis of Theorem 1 not met -- {cl.claim}: {cl.measured}.")
    if unmet:
        why.append("Theorem 1's convergence guarantee therefore does not apply to this design "
                   "as given.")
    reach = [ch for ch in res.by_name("reaching_condition") if ch.verdict.value == "FAIL"]
    if reach:
        why.append("Diagnostic, not a hypothesis (neither necessary nor sufficient for "
                   "convergence): the reaching condition fails -- under an exact equivalent "
                   "control the switching term alone would not contract S ("
                   + "; ".join(f"subsystem {ch.subsystem}: factor "
                               f"{_num(ch.evidence.get('factor'), 4) or 'undefined'}"
                               for ch in reach) + ").")
    bad_checks = [ch for ch in res.checks if not ch.passed]
    note = "" if _paper_example(ctx) else _USER_DESIGN_NOTE
    return {"head": head, "note": note, "ok": ov.verified and bool(eq.get("passed")),
            "designed": designed, "holds": holds, "fails": fails, "other": other, "why": why,
            "bad_checks": bad_checks}


def _check_label(ch) -> str:
    return ch.title + (f" (subsystem {ch.subsystem})" if ch.subsystem is not None
                       and f"{ch.subsystem}" not in ch.title else "")


def _anchor(i: int) -> str:
    return f"check-{i + 1}"


#: The summary's sentence on a report of a design that is not one of the paper's examples.
_USER_DESIGN_NOTE = ("This design is not one of the paper's examples (examples/paper_*.toml "
                     "as committed), so the report does not set it against the paper's "
                     "claims; the checks below judge it on its own.")


def _paper_example(ctx: Mapping[str, Any]) -> bool:
    """Whether the report is on one of the paper's examples (it then has the claims table)."""
    return bool(ctx.get("paper_example", True))


#: Claims that are hypotheses of Theorem 1 (design conditions), not closed-loop outcomes.
_DESIGN_CLAIMS = ("sliding_hurwitz", "lemma2", "gains_16", "eps_h", "assumptions", "class_1")

_TIMING_LABELS = {"simulation_vm": "VM simulation", "codegen_compile": "C generation + compile",
                  "simulation_c": "C simulation", "verification": "verification",
                  "figures": "figures"}


def _figure_uri(fig_dir: Path, kind: str) -> str:
    data = (fig_dir / f"{kind}.svg").read_bytes()
    return "data:image/svg+xml;base64," + base64.b64encode(data).decode("ascii")


def _c_summary(ctx: Mapping[str, Any]) -> list[str]:
    """Sentences about where the C is and how it was built."""
    out = []
    if ctx["build_dir"]:
        out.append(f"Built in {ctx['build_dir']}; the sources are copied into c/ of this "
                   f"report (compiled binaries are not kept).")
    else:
        out.append("Generated and compiled in c/ of this report; the compiled binaries were "
                   "deleted after the C-versus-VM run (rebuild with the Makefile in c/).")
    man = ctx["manifest"] or {}
    for key in ("design_hash", "casadi", "casadi_version", "cflags", "compiler", "graph",
                "functions"):
        if key in man and _is_scalar(man[key]):
            out.append(f"manifest {key}: {man[key]}")
        elif key in man and isinstance(man[key], list) and all(_is_scalar(v) for v in man[key]):
            out.append(f"manifest {key}: {', '.join(str(v) for v in man[key])}")
    return out


def _reproduce_cmd(ctx: Mapping[str, Any]) -> str:
    src = ctx["source"] or "DESIGN.toml"
    camp = ctx.get("campaign")
    extra = f" --campaign {camp['dir']}" if camp and camp.get("dir") else ""
    extra += " --paper" if ctx.get("paper") else ""
    extra += " --no-timings" if ctx.get("timings") is None else ""
    return f"fsmc report {src} --out {ctx['out_name']}{extra}"


# ---------------------------------------------------------------------------
# HTML
# ---------------------------------------------------------------------------

def _table_html(header: Sequence[str], rows: Sequence[Sequence[str]], num_cols=()) -> str:
    th = "".join(f"<th>{_esc(h)}</th>" for h in header)
    body = ""
    for r in rows:
        body += "<tr>" + "".join(
            f'<td class="num">{c}</td>' if j in num_cols else f"<td>{c}</td>"
            for j, c in enumerate(r)) + "</tr>"
    return f"<table><thead><tr>{th}</tr></thead><tbody>{body}</tbody></table>"


def render_html(ctx: Mapping[str, Any]) -> str:
    """The self-contained ``index.html``: the stages below, in order, one per section."""
    parts: list[str] = []
    for stage in (_html_head, _html_summary, _html_design, _html_claims, _html_checks,
                  _html_figures, _html_equivalence, _campaign_html, _html_evidence,
                  _html_code, _html_versions):
        parts += stage(ctx)
    parts.append("</body></html>\n")
    return "\n".join(p for p in parts if p)


def _html_head(ctx: Mapping[str, Any]) -> list[str]:
    """Doctype, style sheet, title and the table of contents."""
    d = ctx["design"]
    return [
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
        "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">"
        f"<title>FSMC verification report: {_esc(d.name)}</title>"
        f"<style>{_CSS}</style></head><body>",
        f"<h1>FSMC verification report: {_esc(d.name)}</h1>",
        f'<p class="muted">{_esc(d.description)}</p>' if d.description else "",
        '<nav><ol><li><a href="#summary">Summary</a></li><li><a href="#design">Design</a></li>'
        + ('<li><a href="#claims">Paper claims against this run</a></li>'
           if _paper_example(ctx) else "")
        + '<li><a href="#checks">Verification checks</a></li>'
        '<li><a href="#figures">Figures</a></li><li><a href="#equivalence">C versus VM</a></li>'
        '<li><a href="#evidence">Evidence of each check</a></li>'
        '<li><a href="#code">Generated C</a></li><li><a href="#versions">Versions and run</a>'
        "</li></ol></nav>",
    ]


def _claim_items_html(title: str, claims: Sequence[Any]) -> str:
    return (f"<p><strong>{title}.</strong></p><ul>" + "".join(
        f"<li>{_esc(cl.claim)}: {_verdict_html(cl.verdict)} -- {_esc(cl.measured)}</li>"
        for cl in claims) + "</ul>")


def _html_summary(ctx: Mapping[str, Any]) -> list[str]:
    """The bottom line: verdict banner, what was designed, what holds and why."""
    res = ctx["verification"]
    bl = _bottom_line(ctx)
    out = ['<h2 id="summary">Summary</h2>',
           f'<div class="banner {"ok" if bl["ok"] else "bad"}"><strong>{_esc(bl["head"])}'
           "</strong></div>",
           f"<p><strong>What was designed.</strong> {_esc(bl['designed'])}</p>"]
    if bl["note"]:
        out.append(f"<p>{_esc(bl['note'])}</p>")
    for title, key in (("What holds", "holds"), ("What does not hold", "fails"),
                       ("Not decided", "other")):
        if bl[key]:
            out.append(_claim_items_html(title, bl[key]))
    if bl["why"] or bl["bad_checks"]:
        out.append("<p><strong>Why.</strong></p><ul>" + "".join(f"<li>{_esc(w)}</li>"
                                                                 for w in bl["why"]) + "</ul>")
        if bl["bad_checks"]:
            idx = {id(ch): i for i, ch in enumerate(res.checks)}
            out.append("<p>Checks that did not pass:</p><ul>" + "".join(
                f'<li>{_verdict_html(ch.verdict.value)} <a href="#{_anchor(idx[id(ch)])}">'
                f"{_esc(_check_label(ch))}</a>: {_esc(ch.message)}</li>"
                for ch in bl["bad_checks"]) + "</ul>")
    return out


def _html_design(ctx: Mapping[str, Any]) -> list[str]:
    """The design: general parameters and the controller parameters per subsystem."""
    general, header, rows = _design_tables(ctx["design"], ctx["source"])
    return ['<h2 id="design">Design</h2>',
            _table_html(["item", "value"], [[_esc(a), _esc(b)] for a, b in general]),
            "<h3>Controller parameters per subsystem</h3>",
            _table_html(header, [[_esc(c) for c in r] for r in rows])]


def _html_claims(ctx: Mapping[str, Any]) -> list[str]:
    """The paper-claims table (none for a design that is not one of the paper's examples)."""
    if not _paper_example(ctx):
        return []
    return [
        '<h2 id="claims">Paper claims against this run</h2>',
        "<p>Each claim the paper makes in Sec. 4-5 about its method and examples, against "
        "what was measured here. A claim is NOT REPRODUCED when a check deciding it fails "
        "(for the convergence claims also when the run diverged), UNDECIDED when a check is "
        "undecided.</p>",
        _table_html(["claim", "where in the paper", "measured here", "verdict"],
                    [[_esc(cl.claim), _esc(cl.source),
                      _esc(cl.measured) + ("<br><span class=\"muted\">"
                                           + "<br>".join(_esc(x) for x in cl.details)
                                           + "</span>" if cl.details else ""),
                      _verdict_html(cl.verdict)] for cl in ctx["claims"]]),
    ]


def _html_check_rows(res, indices: Sequence[int]) -> list[list[str]]:
    """One row per check (``indices`` into ``res.checks``) of the verdict tables."""
    return [[f'<a href="#{_anchor(i)}">{i + 1}</a>', _verdict_html(ch.verdict.value),
             _esc(ch.title), _esc("" if ch.subsystem is None else ch.subsystem),
             _esc(ch.kind), _esc(_num(ch.margin, 4)), _esc(_num(ch.tolerance, 3)),
             _esc(ch.message)] for i, ch in ((i, res.checks[i]) for i in indices)]


def _html_checks(ctx: Mapping[str, Any]) -> list[str]:
    """The checks, by section: certificate, Theorem 1 hypotheses (paper), diagnostics."""
    res = ctx["verification"]
    out = [
        '<h2 id="checks">Verification checks</h2>',
        f"<p>{_esc(res.counts_text())}. Numbers: {_esc(CONVENTION)}. The margin is "
        "the signed distance to the boundary of the condition (positive = holds); the kind "
        "says how strong the evidence is (proof, numerical, sampled, estimate, simulation). "
        "Every check with its complete evidence (including solver wall times, left out "
        "here) is in verification.json.</p>",
        f"<p><strong>{_esc(res.overall(paper=bool(ctx.get('paper'))).text())}</strong></p>",
    ]
    for sec, idx in res.sections():
        out += [f'<h3 id="checks-{sec.key}">{_esc(sec.title)}</h3>', f"<p>{_esc(sec.note)}</p>"]
        if idx:
            out.append(_table_html(["#", "verdict", "check", "sub", "kind", "margin",
                                    "tolerance", "message"], _html_check_rows(res, idx),
                                   num_cols=(5, 6)))
        elif sec.key == "certificate":
            out.append(f"<p>{_verdict_html('UNDECIDED')} {_esc(CERTIFICATE_NOT_RUN)}</p>")
        else:
            out.append('<p class="muted">(no check of this section was run)</p>')
    out.append('<p>The evidence of each check follows the figures (<a href="#evidence">'
               'Evidence of each check</a>).</p>')
    return out


def _html_figures(ctx: Mapping[str, Any]) -> list[str]:
    """The simulation figures (SVG embedded as data URIs)."""
    out = ['<h2 id="figures">Figures</h2>']
    fig_dir = ctx["figure_dir"]
    for kind in ctx["figure_kinds"]:
        if kind == "equivalence":
            continue
        out.append(f'<figure id="fig-{kind}"><img src="{_figure_uri(fig_dir, kind)}" '
                   f'alt="{_esc(_TITLES[kind])}"><figcaption>{_CAPTIONS[kind]} '
                   f"(figures/{kind}.svg, figures/{kind}.png)</figcaption></figure>")
    return out


def _equivalence_rows(eq: Mapping[str, Any]) -> list[list[str]]:
    """The C-versus-VM table (the verdict cell is plain PASS / FAIL)."""
    return [["steps compared", str(eq["steps_compared"])],
            ["VM steps kept / diverged at", f"{eq['vm_steps_kept']} / {eq['vm_diverged_at']}"],
            ["C steps kept / diverged at", f"{eq['c_steps_kept']} / {eq['c_diverged_at']}"],
            ["max relative difference", _num(eq["max_rel_diff"], 4)],
            ["max absolute difference", _num(eq["max_abs_diff"], 4)],
            ["tolerance", _num(eq["rtol"])],
            ["bitwise identical", str(eq["bitwise_identical"])],
            ["verdict", "PASS" if eq["passed"] else "FAIL"], *float_rows(eq)]


def _html_equivalence(ctx: Mapping[str, Any]) -> list[str]:
    """The C-versus-VM comparison and its figure."""
    eq = ctx["equivalence"]
    out = ['<h2 id="equivalence">C versus VM</h2>',
           f"<p><strong>{_esc(eq.get('statement', ''))}</strong></p>"]
    if eq.get("available"):
        rows = [[_esc(a), _verdict_html(b) if a == "verdict" else _esc(b)]
                for a, b in _equivalence_rows(eq)]
        out.append(_table_html(["item", "value"], rows))
    out.append(f'<figure id="fig-equivalence"><img src="'
               f'{_figure_uri(ctx["figure_dir"], "equivalence")}" '
               f'alt="C versus VM"><figcaption>{_CAPTIONS["equivalence"]} '
               "(figures/equivalence.svg, figures/equivalence.png)</figcaption></figure>")
    return out


def _html_evidence(ctx: Mapping[str, Any]) -> list[str]:
    """The evidence of each check, and the synthesis hints."""
    res = ctx["verification"]
    out = ['<h2 id="evidence">Evidence of each check</h2>']
    for i, ch in enumerate(res.checks):
        out.append(
            f'<div class="check {ch.verdict.value}" id="{_anchor(i)}">'
            f"<h3>{i + 1}. {_esc(_check_label(ch))} -- {_verdict_html(ch.verdict.value)}</h3>"
            f"<p>{_esc(ch.message)}<br><span class=\"muted\">name <code>{_esc(ch.name)}"
            f"</code>, kind {_esc(ch.kind)}, margin {_esc(_num(ch.margin))}, tolerance "
            f"{_esc(_num(ch.tolerance))}</span></p>{_ev_html(_shorten(ch.evidence))}</div>")
    if res.suggestions:
        out += ["<h3>Synthesis hints (not verdicts)</h3>", _ev_html(_shorten(res.suggestions))]
    return out


def _html_code(ctx: Mapping[str, Any]) -> list[str]:
    """The generated C: where it was built, the manifest, the files kept."""
    out = ['<h2 id="code">Generated C</h2>',
           "<ul>" + "".join(f"<li>{_esc(s)}</li>" for s in _c_summary(ctx)) + "</ul>"]
    if ctx["c_files"]:
        out.append(_table_html(["file", "bytes", "sha256 (first 16 hex)"],
                               [[f"<code>c/{_esc(f['path'])}</code>", str(f["bytes"]),
                                 f"<code>{_esc(f['sha256'])}</code>"] for f in ctx["c_files"]],
                               num_cols=(1,)))
    else:
        out.append("<p>No C code was kept: "
                   + _esc(ctx["equivalence"].get("error", "code generation did not run"))
                   + "</p>")
    return out


def _version_keys(vers: Mapping[str, Any]) -> list[str]:
    order = ["casadi", "cvxpy", "clarabel", "compiler", "numpy", "python", "fsmc_sym"]
    return [k for k in order if k in vers] + [k for k in vers if k not in order]


def _html_versions(ctx: Mapping[str, Any]) -> list[str]:
    """Tool versions, stage timings and the command that regenerates the report."""
    vers = ctx["versions"]
    t = ctx["timings"]
    times = ([_table_html(["stage", "seconds"],
                          [[_esc(_TIMING_LABELS.get(k, k)), _esc(f"{v:.2f}")]
                           for k, v in t.items()]
                          + [["total", _esc(f"{ctx['elapsed_s']:.1f}")]], num_cols=(1,))]
             if t is not None else [f"<p>{_esc(_NO_TIMINGS)}</p>"])
    when = f" on {_esc(ctx['generated'])}" if ctx.get("generated") else ""
    return [
        '<h2 id="versions">Versions and run</h2>',
        _table_html(["tool", "version"], [[_esc(k), _esc(vers[k])] for k in _version_keys(vers)]),
        *times,
        f"<p>Generated{when} by <code>{_esc(_reproduce_cmd(ctx))}</code>"
        f" (exit code {ctx['exit_code']}). Files: index.html (this page), report.md, "
        "verification.json, report.json, figures/, c/.</p>",
    ]


#: Said instead of the stage timings of a report written with ``--no-timings``.
_NO_TIMINGS = ("Stage timings and the date are left out (fsmc report --no-timings, as "
               "reports/regenerate.sh writes the committed reports): the report is then a "
               "function of the design and the tool versions, byte for byte.")


def _campaign_rows(c: Mapping[str, Any]) -> list[list[str]]:
    s = c["summary"]
    rows = [["runs", str(s["runs"])]]
    rows += [[f"runs {k}", str(v)] for k, v in s["counts"].items() if k != "bounded"]
    if "small_tol" in s:
        rows.append(["classes", f"converged: tail max(|e|, |S|) < {_num(s['convergence_tol'])}; "
                                f"small: < {_num(s['small_tol'])}; large: finite, not small"])
    rows += [["steps per run", str(s["steps"])], ["sampling", f"{s['sampling']} (seed "
                                                             f"{s['seed']})"]]
    rows += [[f"varied {name}", f"[{_num(lo)}, {_num(hi)}]"] for name, lo, hi in s["varied"]]
    rows += [["execution", f"{s['execution']}, {s['workers']} workers"],
             ["runs/s (last session)", _num(s["runs_per_s"], 4)],
             ["design hash", str(s["design_hash"])[:16]]]
    return rows


def _campaign_html(ctx: Mapping[str, Any]) -> list[str]:
    """The campaign section (``fsmc report --campaign DIR``), or nothing."""
    c = ctx.get("campaign")
    if not c:
        return []
    out = ['<h2 id="campaign">Campaign</h2>',
           "<p>Closed-loop runs of the compiled campaign build over sampled initial states "
           "and parameters (simulation: each outcome is a sampled result, not a proof).</p>",
           _table_html(["item", "value"], [[_esc(a), _esc(b)] for a, b in _campaign_rows(c)])]
    for name in c["figures"]:
        uri = _figure_uri(ctx["figure_dir"], name)
        out.append(f'<figure id="fig-{_esc(name)}"><img src="{uri}" alt="{_esc(name)}">'
                   f"<figcaption>{_esc(name)} (figures/{_esc(name)}.svg, "
                   f"figures/{_esc(name)}.png)</figcaption></figure>")
    return out


def _campaign_md(ctx: Mapping[str, Any]) -> list[str]:
    c = ctx.get("campaign")
    if not c:
        return []
    L = ["## Campaign", "", "Closed-loop runs of the compiled campaign build over sampled "
         "initial states and parameters (simulation: sampled results, not a proof).", ""]
    L += _table_md(["item", "value"], _campaign_rows(c))
    L += [f"![{name}](figures/{name}.png)" for name in c["figures"]] + [""]
    return L


# ---------------------------------------------------------------------------
# Markdown
# ---------------------------------------------------------------------------

def _table_md(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    out = ["| " + " | ".join(_md(h) for h in header) + " |",
           "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(_md(c) for c in r) + " |" for r in rows]
    return [*out, ""]


def render_markdown(ctx: Mapping[str, Any]) -> str:
    """``report.md``: the same content, figures as relative links to figures/*.png."""
    L: list[str] = []
    for stage in (_md_summary, _md_design, _md_claims, _md_checks, _md_figures,
                  _md_equivalence, _campaign_md, _md_evidence, _md_c_files, _md_versions):
        L += stage(ctx)
    return "\n".join(L)


def _md_summary(ctx: Mapping[str, Any]) -> list[str]:
    """Title and the bottom line."""
    d = ctx["design"]
    bl = _bottom_line(ctx)
    L: list[str] = [f"# FSMC verification report: {_md(d.name)}", ""]
    if d.description:
        L += [f"_{_md(d.description)}_", ""]
    L += ["## Summary", "", f"**{_md(bl['head'])}**", "",
          f"**What was designed.** {_md(bl['designed'])}", ""]
    if bl["note"]:
        L += [_md(bl["note"]), ""]
    for title, key in (("What holds", "holds"), ("What does not hold", "fails"),
                       ("Not decided", "other")):
        if bl[key]:
            L += [f"**{title}.**", ""]
            L += [f"- {_md(cl.claim)}: {_verdict_md(cl.verdict)} -- {_md(cl.measured)}"
                  for cl in bl[key]]
            L.append("")
    if bl["why"] or bl["bad_checks"]:
        L += ["**Why.**", "", *[f"- {_md(w)}" for w in bl["why"]], ""]
        if bl["bad_checks"]:
            L += ["Checks that did not pass:", ""]
            L += [f"- {_verdict_md(ch.verdict.value)} {_md(_check_label(ch))}: {_md(ch.message)}"
                  for ch in bl["bad_checks"]]
            L.append("")
    return L


def _md_design(ctx: Mapping[str, Any]) -> list[str]:
    """The design tables."""
    general, header, rows = _design_tables(ctx["design"], ctx["source"])
    return ["## Design", "", *_table_md(["item", "value"], general),
            "### Controller parameters per subsystem", "", *_table_md(header, rows)]


def _md_claims(ctx: Mapping[str, Any]) -> list[str]:
    """The paper-claims table (none for a design that is not one of the paper's examples)."""
    if not _paper_example(ctx):
        return []
    return ["## Paper claims against this run", "",
            "Each claim the paper makes in Sec. 4-5 about its method and examples, against what "
            "was measured here.", "",
            *_table_md(["claim", "where in the paper", "measured here", "verdict"],
                       [[cl.claim, cl.source, cl.measured, _verdict_md(cl.verdict)]
                        for cl in ctx["claims"]])]


def _md_check_rows(res, indices: Sequence[int]) -> list[list[str]]:
    """One row per check (``indices`` into ``res.checks``) of the verdict tables."""
    return [[str(i + 1), _verdict_md(ch.verdict.value), ch.title,
             "" if ch.subsystem is None else str(ch.subsystem), ch.kind,
             _num(ch.margin, 4), _num(ch.tolerance, 3), ch.message]
            for i, ch in ((i, res.checks[i]) for i in indices)]


def _md_checks(ctx: Mapping[str, Any]) -> list[str]:
    """The checks, by section: certificate, Theorem 1 hypotheses (paper), diagnostics."""
    res = ctx["verification"]
    L = ["## Verification checks", "",
         f"{res.counts_text()}. Numbers: {CONVENTION}. Margin: signed "
         "distance to the boundary of the condition (positive = holds). Full evidence: "
         "verification.json.", "",
         f"**{_md(res.overall(paper=bool(ctx.get('paper'))).text())}**", ""]
    for sec, idx in res.sections():
        L += [f"### {_md(sec.title)}", "", _md(sec.note), ""]
        if idx:
            L += _table_md(["#", "verdict", "check", "sub", "kind", "margin", "tolerance",
                            "message"], _md_check_rows(res, idx))
        elif sec.key == "certificate":
            L += [f"{_verdict_md('UNDECIDED')} {_md(CERTIFICATE_NOT_RUN)}", ""]
        else:
            L += ["(no check of this section was run)", ""]
    return L


def _md_figures(ctx: Mapping[str, Any]) -> list[str]:
    """The simulation figures as links to figures/*.png."""
    L = ["## Figures", ""]
    for kind in ctx["figure_kinds"]:
        if kind == "equivalence":
            continue
        cap = _CAPTIONS[kind].replace("<sub>", "_").replace("</sub>", "")
        L += [f"![{_TITLES[kind]}](figures/{kind}.png)", "", f"_{cap}_", ""]
    return L


def _md_equivalence(ctx: Mapping[str, Any]) -> list[str]:
    """The C-versus-VM comparison and its figure."""
    eq = ctx["equivalence"]
    L = ["## C versus VM", "", f"**{_md(eq.get('statement', ''))}**", ""]
    if eq.get("available"):
        L += _table_md(["item", "value"], _equivalence_rows(eq))
    return [*L, "![C versus VM](figures/equivalence.png)", "",
            f"_{_CAPTIONS['equivalence']}_", ""]


def _md_evidence(ctx: Mapping[str, Any]) -> list[str]:
    """The evidence of each check, and the synthesis hints."""
    res = ctx["verification"]
    L = ["## Evidence of each check", ""]
    for i, ch in enumerate(res.checks):
        L += [f"### {i + 1}. {_md(_check_label(ch))} -- {ch.verdict.value}", "", _md(ch.message),
              "", f"name `{ch.name}`, kind {ch.kind}, margin {_num(ch.margin)}, tolerance "
              f"{_num(ch.tolerance)}", ""]
        L += [*_ev_md(_shorten(ch.evidence)), ""]
    if res.suggestions:
        L += ["### Synthesis hints (not verdicts)", "", *_ev_md(_shorten(res.suggestions))]
        L.append("")
    return L


def _md_c_files(ctx: Mapping[str, Any]) -> list[str]:
    """The generated C files (links into c/)."""
    L = ["## Generated C", ""] + [f"- {_md(s)}" for s in _c_summary(ctx)] + [""]
    if ctx["c_files"]:
        L += _table_md(["file", "bytes", "sha256 (first 16 hex)"],
                       [[_Raw(f"[{_md('c/' + f['path'])}](c/{quote(f['path'])})"),
                         str(f["bytes"]), _Raw(f"`{f['sha256']}`")] for f in ctx["c_files"]])
    return L


def _md_versions(ctx: Mapping[str, Any]) -> list[str]:
    """Tool versions, stage timings and the command that regenerates the report."""
    vers = ctx["versions"]
    L = ["## Versions and run", "",
         *_table_md(["tool", "version"], [[k, vers[k]] for k in _version_keys(vers)])]
    if ctx["timings"] is not None:
        L += _table_md(["stage", "seconds"],
                       [[_TIMING_LABELS.get(k, k), f"{v:.2f}"] for k, v in ctx["timings"].items()]
                       + [["total", f"{ctx['elapsed_s']:.1f}"]])
    else:
        L += [_md(_NO_TIMINGS), ""]
    when = f" on {ctx['generated']}" if ctx.get("generated") else ""
    L += [f"Generated{when} by {_md_code(_reproduce_cmd(ctx))} "
          f"(exit code {ctx['exit_code']}).", ""]
    return L
