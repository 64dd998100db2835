"""C source templates of :mod:`fsmc_sym.codegen` (private).

Text only: the documented header, the wrappers with static work arrays, the
standalone ``main.c`` (closed loop of equations (1), (2), (15), (17) printed
as CSV) and the ``Makefile``, plus the post-processing that makes
CasADi-generated C build warning-free under ``-Wall -Wextra -Werror``.
Nothing here knows CasADi; :mod:`fsmc_sym.codegen` fills in a
:class:`CContext`.
"""

from __future__ import annotations

import math
import re
import textwrap
from collections.abc import Sequence
from dataclasses import dataclass, field

from fsmc_sym.base._escape import c_comment, c_string_literal, makefile_comment

__all__: list[str] = []


@dataclass(frozen=True)
class CArg:
    """One input or output of a generated function.

    Attributes
    ----------
    name : str
        Argument name (as in the CasADi Function).
    rows, cols : int
        Dense shape (column-major in memory).
    meaning : str
        One-line description for the header.
    """

    name: str
    rows: int
    cols: int
    meaning: str

    @property
    def numel(self) -> int:
        """Number of entries."""
        return self.rows * self.cols

    def shape_text(self) -> str:
        """``[n]`` for a column, ``[r x c]`` for a matrix."""
        return f"[{self.rows}]" if self.cols == 1 else f"[{self.rows} x {self.cols}]"


@dataclass(frozen=True)
class CFunc:
    """A generated C function and what the header says about it.

    Attributes
    ----------
    role : str
        ``controller``, ``reference``, ``plant``, ``step`` or ``rollout``.
    name : str
        C symbol (``<prefix>_<role>``).
    summary : str
        One paragraph for the header.
    inputs, outputs : tuple of CArg
    sz_arg, sz_res, sz_iw, sz_w : int
        Work sizes reported by the generated ``<name>_work``.
    wrapper : bool
        Whether a ``<name>_eval`` wrapper with static work arrays is emitted.
    """

    role: str
    name: str
    summary: str
    inputs: tuple[CArg, ...]
    outputs: tuple[CArg, ...]
    sz_arg: int
    sz_res: int
    sz_iw: int
    sz_w: int
    wrapper: bool = True


@dataclass(frozen=True)
class CContext:
    """Everything the templates need (filled in by :mod:`fsmc_sym.codegen`)."""

    prefix: str
    design_name: str
    design_hash: str
    description: str
    casadi_version: str
    generator_version: int
    graph: str
    n: int
    m: int
    nz: int
    steps: int
    Ts: float
    threshold: float
    x_layout: tuple[str, ...]
    z_layout: tuple[tuple[int, int, int], ...]   # (subsystem i, offset, M_i)
    x0: tuple[float, ...]
    xr0: tuple[float, ...]
    z0: tuple[float, ...]
    functions: tuple[CFunc, ...]
    gen_sources: tuple[str, ...]
    api_source: str
    header: str
    lib_name: str
    demo_name: str
    cflags: tuple[str, ...]
    stack_bytes: int = 0
    notes: tuple[str, ...] = field(default_factory=tuple)
    real: str = "double"          # casadi_real: "double" or "float"
    mode: str = "bitwise"         # "bitwise" or "fast"

    @property
    def P(self) -> str:
        """Upper-case prefix for macros."""
        return self.prefix.upper()

    @property
    def nw(self) -> int:
        """Length of w = [x; xr; z]."""
        return 2 * self.n + self.nz

    @property
    def nrec(self) -> int:
        """Length of one record (7 m)."""
        return 6 * self.m


# ---------------------------------------------------------------------------
# Number formatting
# ---------------------------------------------------------------------------

def c_double(v: float) -> str:
    """A C double literal that parses back to exactly ``v`` (finite values only)."""
    v = float(v)
    if not math.isfinite(v):
        raise ValueError(f"cannot write the non-finite value {v!r} as a C literal")
    text = repr(v)
    if "e" not in text and "." not in text:
        text += ".0"
    return text


def _float_lit(v: float) -> str:
    from fsmc_sym.codegen._cpost import float_literal

    return float_literal(v)


def _initializer(values: Sequence[float], per_line: int = 6, real: str = "double") -> str:
    """Brace initializer, omitting the trailing (+0.0) zeros C fills in itself."""
    vals = [float(v) for v in values]
    last = -1
    for i, v in enumerate(vals):
        if v != 0.0 or math.copysign(1.0, v) < 0:
            last = i
    if last < 0:
        return "{0.0}" if real == "double" else "{0.0f}"
    lit = c_double if real == "double" else _float_lit
    items = [lit(v) for v in vals[:last + 1]]
    lines = [", ".join(items[i:i + per_line]) for i in range(0, len(items), per_line)]
    return "{\n  " + ",\n  ".join(lines) + "\n}"


# ---------------------------------------------------------------------------
# Post-processing of CasADi-generated C
# ---------------------------------------------------------------------------

_HELPER_RE = re.compile(r"^(?:casadi_real|casadi_int|void|int|const casadi_real\s*\*"
                        r"|casadi_real\s*\*)\s+casadi_\w+\s*\(")
_DEF_RE = re.compile(r"^(?!\s)(?!typedef)[A-Za-z_][\w \t\*]*?\b(\w+)\s*\(([^()]*)\)\s*\{\s*$")


def _param_names(params: str) -> list[str]:
    out = []
    for p in params.split(","):
        p = p.strip()
        if not p or p == "void" or p == "...":
            continue
        m = re.search(r"(\w+)\s*(\[[^\]]*\])?$", p)
        if m:
            out.append(m.group(1))
    return out


_DECL_RE = re.compile(r"^\s+(?:const\s+)?(?:casadi_real|casadi_int|int|double)\b[^(]*;\s*$")

def fix_generated(src: str, header: str) -> str:
    """Make a CasADi-generated C file build cleanly with ``-Wall -Wextra -Werror``.

    * includes the documented header first, so the compiler checks every
      exported definition against its documented prototype;
    * in every multi-line function definition, adds ``(void)param;`` (after
      the declarations) for each parameter the body never uses (CasADi passes
      ``iw``, ``w`` and ``mem`` to functions that do not use them:
      ``-Wunused-parameter``);
    * makes CasADi's helper functions (``casadi_sq``, ``casadi_sign``,
      ``casadi_dot``, ...; prefixed per file by a macro) ``static``: they are
      private to the file, and with ``-fPIC`` a global helper cannot be inlined
      (semantic interposition), which doubled the step time.

    The arithmetic is untouched (the fast mode's reordered sums and the float
    build are :mod:`fsmc_sym.codegen._cpost`).
    """
    lines = src.split("\n")
    out: list[str] = []
    inserted = False
    i = 0
    while i < len(lines):
        line = lines[i]
        if not inserted and line.startswith("#ifdef __cplusplus"):
            out.append(f'#include "{header}"  /* documented prototypes (fsmc_sym.codegen) */')
            out.append("")
            inserted = True
        if _HELPER_RE.match(line):
            line = "static " + line
        m = _DEF_RE.match(line)
        if m and m.group(1) not in ("if", "for", "while", "switch"):
            j = i + 1
            while j < len(lines) and lines[j] != "}":
                j += 1
            body = lines[i + 1:j]
            unused = [p for p in _param_names(m.group(2))
                      if not any(re.search(rf"\b{re.escape(p)}\b", b) for b in body)]
            k = 0
            while k < len(body) and _DECL_RE.match(body[k]):
                k += 1
            out.append(line)
            out.extend(body[:k])
            if unused:
                out.append("  " + " ".join(f"(void){p};" for p in unused))
            out.extend(body[k:])
            i = j
            continue
        out.append(line)
        i += 1
    if not inserted:
        out.insert(0, f'#include "{header}"')
    return "\n".join(out)


# ---------------------------------------------------------------------------
# Header
# ---------------------------------------------------------------------------

_CASADI_API = (
    "int {f}(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, "
    "int mem);",
    "int {f}_checkout(void);",
    "void {f}_release(int mem);",
    "void {f}_incref(void);",
    "void {f}_decref(void);",
    "casadi_int {f}_n_in(void);",
    "casadi_int {f}_n_out(void);",
    "casadi_real {f}_default_in(casadi_int i);",
    "const char* {f}_name_in(casadi_int i);",
    "const char* {f}_name_out(casadi_int i);",
    "const casadi_int* {f}_sparsity_in(casadi_int i);",
    "const casadi_int* {f}_sparsity_out(casadi_int i);",
    "int {f}_work(casadi_int *sz_arg, casadi_int* sz_res, casadi_int *sz_iw, casadi_int *sz_w);",
    "int {f}_work_bytes(casadi_int *sz_arg, casadi_int* sz_res, casadi_int *sz_iw, "
    "casadi_int *sz_w);",
)


def _wrapper_params(f: CFunc) -> str:
    parts = []
    for a in f.inputs:
        if a.numel == 1:
            parts.append(f"casadi_real {a.name}")
        else:
            parts.append(f"const casadi_real* {a.name}")
    parts += [f"casadi_real* {a.name}" for a in f.outputs]
    return ", ".join(parts)


def _comment_block(lines: Sequence[str]) -> str:
    body = "\n".join((" * " + ln).rstrip() for ln in lines)
    return "/*\n" + body + "\n */"


def target_files(ctx: CContext) -> tuple[str, ...]:
    """The files a target compiles: the controller's generated file and the wrappers.

    With ``-D<P>_CONTROLLER_ONLY`` (see :func:`target_define`) they hold the
    controller step of equations (15) and (17), its ``_eval`` wrapper and the
    initial state, and nothing that needs the loop file (plant, step, rollout).
    """
    return (ctx.gen_sources[0], ctx.api_source)


def target_define(ctx: CContext) -> str:
    """The macro that selects the controller-only build of the wrappers file."""
    return f"{ctx.P}_CONTROLLER_ONLY"


def _header_intro(ctx: CContext) -> list[str]:
    """Title, design, equations and conventions of the header comment."""
    doc = [
        f"{ctx.header} -- generated by fsmc_sym.codegen (generator version "
        f"{ctx.generator_version}) with CasADi {ctx.casadi_version}.",
        f"Design {c_comment(ctx.design_name)},",
        f"design hash {ctx.design_hash}.",
    ]
    if ctx.description:
        doc += textwrap.wrap(c_comment(ctx.description, quote=False), 92)
    return [
        *doc,
        "",
        "Discrete-time adaptive fuzzy sliding-mode controller: plant (1), reference model (2),",
        "sliding variables (3)-(7), fuzzy basis (10), control law (15) and adaptive law (17),",
        "as restated in equations.md. Expression graphs: " + ctx.graph.upper() + ".",
        "",
        "CONVENTIONS",
        f"  casadi_real is {ctx.real}, casadi_int is long long int (the generated .c files use "
        "the",
        "  same types; do not redefine them: the literals and math functions of the generated",
        f"  code are {ctx.real} ones). Code mode: {ctx.mode}"
        + (" (the VM's summation order, bitwise equal to it)." if ctx.mode == "bitwise" else
           " (reordered sums: within rounding of the VM, not bitwise)."),
        "  Every argument is a dense array; matrices are column-major (column j contiguous).",
        "  Outputs must not overlap inputs (use two buffers for z/z_next and w/w_next).",
        "  No generated function allocates heap memory. The CasADi API below takes caller-owned",
        "  work arrays of the sizes <NAME>_SZ_ARG/_SZ_RES/_SZ_IW/_SZ_W (static, known at compile",
        "  time); the <name>_eval wrappers own static work arrays of those sizes and are",
        "  therefore NOT re-entrant (one caller at a time, not from two threads or an ISR).",
        f"  SX-graph functions keep intermediates in local variables (stack use up to about "
        f"{ctx.stack_bytes} bytes).",
        "  Return value: 0 on success, nonzero if the CasADi code reports an error.",
        "  Build without -ffast-math / -ffinite-math-only: the code relies on IEEE inf and NaN",
        "  (sign(NaN) is NaN, not +-1) and on unfused, unreordered arithmetic for bitwise",
        "  agreement with the CasADi virtual machine (-ffp-contract=off is used by default).",
        "",
    ]


def _header_layout(ctx: CContext) -> list[str]:
    """The STATE LAYOUT section of the header comment (equations.md section 1)."""
    P = ctx.P
    doc = ["STATE LAYOUT (equations.md section 1)",
           f"  x  [{P}_N = {ctx.n}]   plant state x_k:"]
    doc += [f"      x[{j}] = {txt}" for j, txt in enumerate(ctx.x_layout)]
    doc += [
        f"  xr [{P}_N = {ctx.n}]   reference-model state (2), laid out like x "
        "(ybar instead of y)",
        f"  z  [{P}_NZ = {ctx.nz}]  adaptive state: per subsystem i the block "
        "[ghat_i, Theta_i[0..M_i-1]]:",
    ]
    doc += [f"      subsystem {i}: z[{off}] = ghat_{i}, z[{off + 1}..{off + M}] = Theta_{i} "
            f"(M_{i} = {M} rules)" for i, off, M in ctx.z_layout]
    return [
        *doc,
        "      rule l <-> set indices (s_1..s_n) in itertools.product(range(3), repeat=n) order",
        "      (input 1 varies slowest; sets N, Z, P = 0, 1, 2), equations.md section 4.",
        f"  w  [{P}_NW = {ctx.nw}]  closed-loop state [x; xr; z]",
        f"  rec [{P}_NREC = {ctx.nrec}]  record of step k, each block m = {ctx.m} long:",
        "      [y_k, ybar_k, e_k = y_k - ybar_k, S_k, u_k, ghat_k]",
        "",
    ]


def _header_files(ctx: CContext) -> list[str]:
    """The FILES and ON THE TARGET sections: what to compile for the host and the target."""
    ctrl, api = target_files(ctx)
    define = target_define(ctx)
    return [
        "FILES",
        f"  {', '.join(ctx.gen_sources)}: CasADi-generated code (controller + reference model;",
        "      plant, closed-loop step and rollout);",
        f"  {api}: the *_eval wrappers and the design's initial state;",
        f"  main.c + Makefile: standalone demo '{ctx.demo_name}' printing the closed loop as CSV.",
        f"  {ctx.prefix}_run (below): the closed loop for any horizon, a C loop over the step.",
        "",
        "ON THE TARGET (the controller alone; 'make controller' builds it)",
        f"  Compile exactly {ctrl} and {api}, with -D{define}:",
        f"      cc -D{define} -c {ctrl} {api}",
        f"  and link them with your application and -lm. That build has {ctx.prefix}_controller,",
        f"  {ctx.prefix}_controller_eval and the initial state {ctx.prefix}_x0, _xr0, _z0. "
        "The other",
        f"  *_eval wrappers and {ctx.prefix}_run need the loop code "
        f"({', '.join(ctx.gen_sources[1:])}) and a build",
        f"  without -D{define} (the host build of the Makefile).",
    ]


def _header_defines(ctx: CContext) -> list[str]:
    """Include guard, real and int types, sizes and design constants."""
    P = ctx.P
    guard = f"{P}_H_INCLUDED"
    return [f"#ifndef {guard}", f"#define {guard}", "",
            "#ifdef __cplusplus", 'extern "C" {', "#endif", "",
            "#ifndef casadi_real", f"#define casadi_real {ctx.real}", "#endif", "",
            f"#define {P}_REAL_IS_{ctx.real.upper()} 1  /* the real type of this build */", "",
            "#ifndef casadi_int", "#define casadi_int long long int", "#endif", "",
            "/* Sizes and design constants */",
            f"#define {P}_N {ctx.n}            /* plant state length n */",
            f"#define {P}_M {ctx.m}            /* number of subsystems (inputs, outputs) m */",
            f"#define {P}_NZ {ctx.nz}           /* adaptive state length */",
            f"#define {P}_NW {ctx.nw}           /* closed-loop state length 2 n + NZ */",
            f"#define {P}_NREC {ctx.nrec}         /* record length 6 m */",
            f"#define {P}_STEPS {ctx.steps}        /* closed-loop steps N of the rollout */",
            f"#define {P}_TS {c_double(ctx.Ts)}          /* sampling period Ts [s], t = k Ts */",
            f"#define {P}_DIVERGENCE_THRESHOLD {c_double(ctx.threshold)}"
            "  /* |value| above this = diverged */",
            ""]


def _header_function(ctx: CContext, f: CFunc) -> list[str]:
    """The documented prototypes of one generated function (and of its wrapper)."""
    P, R = ctx.P, f.role.upper()
    lines = [*textwrap.wrap(f"{f.name}: {f.summary}", 92), "", "Inputs (arg[i]):"]
    lines += [f"  arg[{i}] {a.name}{a.shape_text()}  {a.meaning}"
              for i, a in enumerate(f.inputs)]
    lines += ["Outputs (res[i]):"]
    lines += [f"  res[{i}] {a.name}{a.shape_text()}  {a.meaning}"
              for i, a in enumerate(f.outputs)]
    lines += [f"Work: sz_arg {f.sz_arg}, sz_res {f.sz_res}, sz_iw {f.sz_iw}, sz_w {f.sz_w} "
              f"(= {P}_{R}_SZ_*)."]
    out = [_comment_block(lines),
           f"#define {P}_{R}_SZ_ARG {f.sz_arg}", f"#define {P}_{R}_SZ_RES {f.sz_res}",
           f"#define {P}_{R}_SZ_IW {f.sz_iw}", f"#define {P}_{R}_SZ_W {f.sz_w}"]
    out += [t.format(f=f.name) for t in _CASADI_API]
    if f.wrapper:
        out.append(f"/* {f.name}_eval: the same with static work arrays (not re-entrant). */")
        out.append(f"int {f.name}_eval({_wrapper_params(f)});")
    return [*out, ""]


def _header_tail(ctx: CContext) -> list[str]:
    """``<prefix>_run``, the initial state and the closing of the include guard."""
    P, p = ctx.P, ctx.prefix
    return [
        _comment_block([
            f"{p}_run: n_steps closed-loop steps from w0 at step k0, by calling {p}_step_eval "
            "in a loop;",
            f"column j of W [{P}_NW x n_steps] is the state after step k0+j and column j of REC",
            f"[{P}_NREC x n_steps] the record of step k0+j (the same numbers as {p}_rollout, for",
            "any horizon, with no work memory beyond the static arrays of the wrapper).",
            "Returns 0, or the nonzero flag of the failing step."]),
        f"int {p}_run(const casadi_real* w0, casadi_real k0, long n_steps, casadi_real* W, "
        "casadi_real* REC);",
        "",
        "/* Initial state of the design (simulation.x0, simulation.xr0, z(0) = [ghat(0), "
        "Theta(0)] per subsystem) */",
        f"extern const casadi_real {p}_x0[{P}_N];",
        f"extern const casadi_real {p}_xr0[{P}_N];",
        f"extern const casadi_real {p}_z0[{P}_NZ];",
        "",
        "#ifdef __cplusplus", '} /* extern "C" */', "#endif", "",
        f"#endif /* {P}_H_INCLUDED */", "",
    ]


def header(ctx: CContext) -> str:
    """The documented header ``<prefix>.h``.

    It documents the C API of the controller (15), (17), the reference model (2),
    the plant (1), the closed-loop step and the rollout, the state layout, and
    the files to compile on the host and on the target (the controller-only
    build, :func:`target_files` with :func:`target_define`).
    """
    doc = [*_header_intro(ctx), *_header_layout(ctx), *_header_files(ctx), *ctx.notes]
    out = [_comment_block(doc), "", *_header_defines(ctx)]
    for f in ctx.functions:
        out += _header_function(ctx, f)
    out += _header_tail(ctx)
    return "\n".join(out)


# ---------------------------------------------------------------------------
# Wrappers and initial state
# ---------------------------------------------------------------------------

def api_source(ctx: CContext) -> str:
    """``<prefix>_api.c``: ``*_eval`` wrappers with static work arrays, initial state."""
    P, p = ctx.P, ctx.prefix
    out = [f"/* {ctx.api_source} -- generated by fsmc_sym.codegen for design "
           f"{c_comment(ctx.design_name)}.",
           " * Wrappers around the CasADi API with static work arrays (no heap, not "
           "re-entrant), and",
           " * the design's initial state. See " + ctx.header + " for every argument. */",
           f'#include "{ctx.header}"', "",
           f"#define {P}_ALLOC_(n) ((n) > 0 ? (n) : 1)", ""]
    for f in ctx.functions:
        if not f.wrapper:
            continue
        R = f.role.upper()
        s = f"{p}_{f.role}"
        if f.role != "controller":
            out.append(f"#ifndef {P}_CONTROLLER_ONLY  /* -D{P}_CONTROLLER_ONLY: the controller "
                       "alone, for a target */")
        out += [
            f"static const casadi_real* {s}_arg_[{P}_ALLOC_({P}_{R}_SZ_ARG)];",
            f"static casadi_real* {s}_res_[{P}_ALLOC_({P}_{R}_SZ_RES)];",
            f"static casadi_int {s}_iw_[{P}_ALLOC_({P}_{R}_SZ_IW)];",
            f"static casadi_real {s}_w_[{P}_ALLOC_({P}_{R}_SZ_W)];",
            "",
            f"int {f.name}_eval({_wrapper_params(f)}) {{",
            "  int mem, flag;",
        ]
        for i, a in enumerate(f.inputs):
            ref = f"&{a.name}" if a.numel == 1 else a.name
            out.append(f"  {s}_arg_[{i}] = {ref};")
        for i, a in enumerate(f.outputs):
            out.append(f"  {s}_res_[{i}] = {a.name};")
        out += [
            f"  mem = {f.name}_checkout();",
            f"  flag = {f.name}({s}_arg_, {s}_res_, {s}_iw_, {s}_w_, mem);",
            f"  {f.name}_release(mem);",
            "  return flag;",
            "}",
            "",
        ]
        if f.role != "controller":
            out += [f"#endif /* {P}_CONTROLLER_ONLY */", ""]
    out += [
        f"#ifndef {P}_CONTROLLER_ONLY",
        f"int {p}_run(const casadi_real* w0, casadi_real k0, long n_steps, casadi_real* W, "
        "casadi_real* REC) {",
        "  long j;",
        "  int flag;",
        "  const casadi_real* w = w0;",
        "  for (j = 0; j < n_steps; ++j) {",
        f"    flag = {p}_step_eval(w, k0 + (casadi_real)j, W + j * {P}_NW, REC + j * {P}_NREC);",
        "    if (flag) return flag;",
        f"    w = W + j * {P}_NW;",
        "  }",
        "  return 0;",
        "}",
        f"#endif /* {P}_CONTROLLER_ONLY */",
        "",
        f"const casadi_real {p}_x0[{P}_N] = {_initializer(ctx.x0, real=ctx.real)};",
        f"const casadi_real {p}_xr0[{P}_N] = {_initializer(ctx.xr0, real=ctx.real)};",
        f"const casadi_real {p}_z0[{P}_NZ] = {_initializer(ctx.z0, real=ctx.real)};",
        "",
    ]
    return "\n".join(out)


# ---------------------------------------------------------------------------
# Standalone program
# ---------------------------------------------------------------------------

_MAIN = r"""/* main.c -- standalone closed loop of design @NAME@ (generated by fsmc_sym.codegen).
 *
 * Runs @P@_STEPS steps of the closed loop from the design's initial state and prints the
 * trajectory as CSV with the header of `fsmc simulate` (k,t,y1..,ybar1..,e1..,S1..,u1..,ghat1..;
 * k as an integer, every other value with %.17g), so that the two files can be diffed.
 * Like fsmc_sym.model.loop, it stops at the first step k whose record rec_k or whose state
 * w_k (k >= 1) has an entry that is non-finite or larger than @P@_DIVERGENCE_THRESHOLD in
 * magnitude; the reason goes to stderr.
 *
 *   make && ./@DEMO@ > out.csv
 *   ./@DEMO@ --steps N          another horizon
 *   ./@DEMO@ --bench [--steps N] [--repeat R]
 *                          time R runs of N steps from w_0 (no output, no checks)
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "@HEADER@"

static casadi_real w_a[@P@_NW];
static casadi_real w_b[@P@_NW];
static casadi_real rec[@P@_NREC];

/* 1 if some v[i] is non-finite or |v[i]| > thr; *nonfinite = whether one is non-finite. */
static int bad_block(const casadi_real* v, long n, double thr, int* nonfinite) {
  long i;
  int bad = 0;
  *nonfinite = 0;
  for (i = 0; i < n; ++i) {
    if (!isfinite(v[i])) {
      *nonfinite = 1;
      return 1;
    }
    if (!(fabs((double)v[i]) <= thr)) bad = 1;
  }
  return bad;
}

/* w_0 = [x_0; xr_0; z_0] */
static void init_state(casadi_real* w) {
  long i;
  for (i = 0; i < @P@_N; ++i) w[i] = @p@_x0[i];
  for (i = 0; i < @P@_N; ++i) w[@P@_N + i] = @p@_xr0[i];
  for (i = 0; i < @P@_NZ; ++i) w[2 * @P@_N + i] = @p@_z0[i];
}

static void usage(FILE* f, const char* prog) {
  fprintf(f, "usage: %s [--steps N] [--bench [--repeat R]]\n"
             "  prints the closed-loop trajectory of design %s as CSV on stdout\n"
             "  --steps N   number of steps, an integer >= 1 (default %ld)\n"
             "  --bench     time the steps only (R runs of N steps from w_0, default R = 1);\n"
             "              print steps, seconds and ns per step; refused (exit 1) when the\n"
             "              closed loop diverges within the N steps\n",
          prog, @NAME_C@, (long)@P@_STEPS);
}

/* The value of option opt: an integer >= 1, or a message naming what is wrong and -1. */
static long count_arg(const char* opt, const char* text) {
  char* end = NULL;
  long v = strtol(text, &end, 10);
  if (end == text || *end != '\0' || v < 1) {
    fprintf(stderr, "@DEMO@: %s must be an integer >= 1, found '%s'\n", opt, text);
    return -1;
  }
  return v;
}

/* First step k < steps at which the closed loop from w_0 diverges (the checks of the CSV
   run), or -1 if it stays finite and within the threshold; -2 if a step fails. */
static long first_divergence(long steps) {
  casadi_real *w = w_a, *w_next = w_b, *tmp;
  long k;
  int nonfinite = 0;
  init_state(w);
  for (k = 0; k < steps; ++k) {
    if (@p@_step_eval(w, (casadi_real)k, w_next, rec) != 0) return -2;
    if (bad_block(rec, @P@_NREC, @P@_DIVERGENCE_THRESHOLD, &nonfinite)) return k;
    if (k > 0 && bad_block(w, @P@_NW, @P@_DIVERGENCE_THRESHOLD, &nonfinite)) return k;
    tmp = w;
    w = w_next;
    w_next = tmp;
  }
  return bad_block(w, @P@_NW, @P@_DIVERGENCE_THRESHOLD, &nonfinite) ? steps : -1;
}

/* --bench: time repeat runs of steps steps, after an untimed run that checks divergence. */
static int bench_main(long steps, long repeat) {
  double checksum = 0.0, seconds;
  casadi_real *w = w_a, *w_next = w_b, *tmp;
  clock_t t0, t1;
  long k, i, rep, bad = first_divergence(steps);
  if (bad == -2) {
    fprintf(stderr, "@DEMO@: @p@_step failed\n");
    return 1;
  }
  if (bad >= 0) {
    fprintf(stderr, "@DEMO@: --bench refused: the closed loop DIVERGED at step %ld of the %ld "
                    "steps (the timing would measure inf/NaN arithmetic)", bad, steps);
    /* the state w_k of the failing step may itself be the bad value: step back once */
    if (bad > 0 && first_divergence(bad) != -1) --bad;
    if (bad > 0) fprintf(stderr, "; --steps %ld or fewer stays finite", bad);
    fprintf(stderr, "\n");
    return 1;
  }
  t0 = clock();
  for (rep = 0; rep < repeat; ++rep) {
    init_state(w);
    for (k = 0; k < steps; ++k) {
      if (@p@_step_eval(w, (casadi_real)k, w_next, rec) != 0) {
        fprintf(stderr, "@DEMO@: @p@_step failed at step %ld\n", k);
        return 1;
      }
      tmp = w;
      w = w_next;
      w_next = tmp;
    }
  }
  t1 = clock();
  seconds = (double)(t1 - t0) / (double)CLOCKS_PER_SEC;
  for (i = 0; i < @P@_NW; ++i) checksum += (double)w[i];
  printf("steps=%ld repeat=%ld seconds=%.9g ns_per_step=%.6g checksum=%.17g\n", steps,
         repeat, seconds, 1e9 * seconds / ((double)steps * (double)repeat), checksum);
  return 0;
}

static int demo_main(int argc, char** argv) {
  long steps = @P@_STEPS, repeat = 1, k, i;
  int bench = 0, nonfinite = 0, diverged = 0;
  const double thr = @P@_DIVERGENCE_THRESHOLD;
  casadi_real *w = w_a, *w_next = w_b, *tmp;
  for (i = 1; i < argc; ++i) {
    if (strcmp(argv[i], "--bench") == 0) {
      bench = 1;
    } else if (strcmp(argv[i], "--steps") == 0 || strcmp(argv[i], "--repeat") == 0) {
      long v;
      if (i + 1 >= argc) {
        fprintf(stderr, "@DEMO@: %s needs a value (an integer >= 1)\n", argv[i]);
        return 2;
      }
      v = count_arg(argv[i], argv[i + 1]);
      if (v < 0) return 2;
      if (argv[i][2] == 's') steps = v; else repeat = v;
      ++i;
    } else if (strcmp(argv[i], "--help") == 0 || strcmp(argv[i], "-h") == 0) {
      usage(stdout, argv[0]);
      return 0;
    } else {
      fprintf(stderr, "@DEMO@: unknown argument '%s'\n", argv[i]);
      usage(stderr, argv[0]);
      return 2;
    }
  }
  if (bench) return bench_main(steps, repeat);
  init_state(w);

  printf("@CSV_HEADER@\n");
  for (k = 0; k < steps; ++k) {
    if (@p@_step_eval(w, (casadi_real)k, w_next, rec) != 0) {
      fprintf(stderr, "@DEMO@: @p@_step failed at step %ld\n", k);
      return 1;
    }
    if (bad_block(rec, @P@_NREC, thr, &nonfinite)) {
      diverged = 1;
      if (nonfinite) {
        fprintf(stderr, "@DEMO@: DIVERGED at step %ld: non-finite record at step %ld\n", k, k);
      } else {
        fprintf(stderr, "@DEMO@: DIVERGED at step %ld: |value| > %g record at step %ld\n", k,
                thr, k);
      }
      break;
    }
    if (k > 0 && bad_block(w, @P@_NW, thr, &nonfinite)) {
      diverged = 1;
      if (nonfinite) {
        fprintf(stderr, "@DEMO@: DIVERGED at step %ld: non-finite state at step %ld\n", k, k);
      } else {
        fprintf(stderr, "@DEMO@: DIVERGED at step %ld: |value| > %g state at step %ld\n", k,
                thr, k);
      }
      break;
    }
    printf("%ld,%.17g", k, (double)k * @P@_TS);
    for (i = 0; i < 6 * @P@_M; ++i) printf(",%.17g", (double)rec[i]);
    printf("\n");
    tmp = w;
    w = w_next;
    w_next = tmp;
  }
  if (!diverged) {
    if (bad_block(w, @P@_NW, thr, &nonfinite)) {
      fprintf(stderr, "@DEMO@: DIVERGED at step %ld: non-finite or exploding state after the "
                      "last step %ld\n", steps, steps - 1);
    } else {
      fprintf(stderr, "@DEMO@: completed %ld steps\n", steps);
    }
  }
  return 0;
}

/* exit() rather than a return from main: with semihosting (the cross target under QEMU)
   it is what ends the emulator with the demo's exit code. */
int main(int argc, char** argv) {
  exit(demo_main(argc, argv));
}
"""


def csv_header(m: int) -> str:
    """The CSV header of ``fsmc simulate`` for m subsystems."""
    names = ["k", "t"]
    for f in ("y", "ybar", "e", "S", "u", "ghat"):
        names += [f"{f}{i + 1}" for i in range(m)]
    return ",".join(names)


def main_source(ctx: CContext) -> str:
    """The standalone ``main.c``.

    The placeholders are substituted in one pass, so that text inserted for one
    (the design name, escaped for a comment and as a C string literal) is never
    read as another placeholder.
    """
    subs = {"@NAME@": c_comment(ctx.design_name), "@NAME_C@": c_string_literal(ctx.design_name),
            "@HEADER@": ctx.header, "@DEMO@": ctx.demo_name, "@CSV_HEADER@": csv_header(ctx.m),
            "@P@": ctx.P, "@p@": ctx.prefix}
    return re.sub("|".join(re.escape(k) for k in sorted(subs, key=len, reverse=True)),
                  lambda m: subs[m.group(0)], _MAIN)


def makefile(ctx: CContext) -> str:
    """The ``Makefile`` of the demo, of a shared library and of the controller-only object.

    ``make controller`` builds ``<prefix>_controller.o`` from exactly the files
    the header names for a target (:func:`target_files`, compiled with
    :func:`target_define`): the controller step (15), (17) and its wrapper.
    """
    srcs = " ".join([*ctx.gen_sources, ctx.api_source])
    cflags = " ".join(f for f in ctx.cflags if f != "-fPIC")
    ctrl, api = target_files(ctx)
    cobj = f"{ctx.prefix}_controller.o"
    return (
        f"# Makefile -- generated by fsmc_sym.codegen for design "
        f"{makefile_comment(ctx.design_name)}.\n"
        f"#   make             build the standalone demo {ctx.demo_name} (use make -j2 on "
        "big designs)\n"
        f"#   make run         ./{ctx.demo_name} > trajectory.csv\n"
        f"#   make lib         build lib{ctx.prefix}.so\n"
        f"#   make controller  build {cobj}: the controller alone, for a target\n"
        f"#                    ({ctrl} + {api} with -D{target_define(ctx)}, see "
        f"{ctx.header})\n"
        "# Never add -ffast-math or -ffinite-math-only (IEEE inf/NaN semantics are required).\n"
        "CC = gcc\n"
        f"CFLAGS = {cflags}\n"
        "LDFLAGS =\n"
        "LDLIBS = -lm\n"
        f"SRCS = {srcs}\n"
        "OBJS = $(SRCS:.c=.o)\n"
        "\n"
        f"all: {ctx.demo_name}\n"
        "\n"
        f"{ctx.demo_name}: $(OBJS) main.o\n"
        "\t$(CC) $(CFLAGS) -o $@ $(OBJS) main.o $(LDFLAGS) $(LDLIBS)\n"
        "\n"
        f"%.o: %.c {ctx.header}\n"
        "\t$(CC) $(CFLAGS) -c -o $@ $<\n"
        "\n"
        f"controller: {cobj}\n"
        "\n"
        f"ctrl_api.o: {api} {ctx.header}\n"
        f"\t$(CC) $(CFLAGS) -D{target_define(ctx)} -c -o $@ {api}\n"
        "\n"
        f"{cobj}: {ctrl[:-2]}.o ctrl_api.o\n"
        "\t$(CC) -r -nostdlib -o $@ $^\n"
        "\n"
        f"lib: lib{ctx.prefix}.so\n"
        "\n"
        f"lib{ctx.prefix}.so: $(SRCS) {ctx.header}\n"
        "\t$(CC) $(CFLAGS) -fPIC -shared -o $@ $(SRCS) $(LDFLAGS) $(LDLIBS)\n"
        "\n"
        f"run: {ctx.demo_name}\n"
        f"\t./{ctx.demo_name} > trajectory.csv\n"
        "\n"
        "clean:\n"
        f"\trm -f $(OBJS) main.o ctrl_api.o {cobj} {ctx.demo_name} lib{ctx.prefix}.so "
        "trajectory.csv\n"
        "\n"
        ".PHONY: all controller lib run clean\n"
    )


# ---------------------------------------------------------------------------
# The N-step rollout: a C loop over the generated closed-loop step
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class RolloutLoop:
    """What :func:`rollout_source` needs: names, sizes and the step's work sizes.

    Attributes
    ----------
    name, step : str
        C symbols of the rollout and of the closed-loop step it calls.
    nw, nrec, steps : int
        State length, record length and the horizon N.
    step_sz : tuple of int
        ``(sz_arg, sz_res, sz_iw, sz_w)`` of the step (from its ``<step>_work``).
    """

    name: str
    step: str
    nw: int
    nrec: int
    steps: int
    step_sz: tuple[int, int, int, int]

    @property
    def sizes(self) -> tuple[int, int, int, int]:
        """Work sizes of the rollout: 2 + the step's pointers, the step's ``iw``, the
        step's ``w`` plus two state buffers and one record (used when an output is NULL)."""
        a, r, iw, w = self.step_sz
        return 2 + a, 2 + r, iw, w + 2 * self.nw + self.nrec


def _switch(fn: str, rtype: str, cases: Sequence[str]) -> list[str]:
    out = [f"CASADI_SYMBOL_EXPORT {rtype} {fn}(casadi_int i) {{", "  switch (i) {"]
    out += [f"    case {i}: return {c};" for i, c in enumerate(cases)]
    return [*out, "    default: return 0;", "  }", "}", ""]


def rollout_source(r: RolloutLoop) -> str:
    """C of ``<prefix>_rollout(w0, k0) -> (W, REC)``: N calls of the step in a C loop.

    Step ``j`` is called on the state after step ``j - 1`` (``w0`` for ``j = 0``) with
    ``k = k0 + j``, and writes column ``j`` of ``W`` and ``REC`` -- the same
    operations in the same order as the ``mapaccum`` of the step on the CasADi virtual
    machine, so the outputs are bit for bit those of the VM rollout. A NULL input is
    read as zeros and a NULL output is skipped, as in CasADi's generated functions. The
    CasADi C API around it (``_work``, ``_sparsity_in``, ...) has CasADi's signatures;
    the code's size does not grow with N (the CasADi expression of N steps did).
    """
    f, s, nw, nrec, N = r.name, r.step, r.nw, r.nrec, r.steps
    sa, sr, siw, sw = r.sizes
    sw_step = r.step_sz[3]
    out = [
        "", f"/* {f}:(w0[{nw}],k0)->(W[{nw}x{N}],REC[{nrec}x{N}]): N = {N} calls of {s} in a "
        "C loop", "   (fsmc_sym.codegen; bit for bit the mapaccum of the step on the VM). */",
        f"static const casadi_int {f}_sp_w0_[3] = {{{nw}, 1, 1}};",
        f"static const casadi_int {f}_sp_k0_[3] = {{1, 1, 1}};",
        f"static const casadi_int {f}_sp_W_[3] = {{{nw}, {N}, 1}};",
        f"static const casadi_int {f}_sp_REC_[3] = {{{nrec}, {N}, 1}};", "",
        f"CASADI_SYMBOL_EXPORT int {f}(const casadi_real** arg, casadi_real** res, "
        "casadi_int* iw, casadi_real* w, int mem) {",
        "  casadi_int j;",
        "  casadi_real kj, k0 = arg[1] ? arg[1][0] : 0;",
        "  const casadi_real* wk = arg[0];     /* NULL: zeros, as in CasADi */",
        f"  casadi_real* buf[2] = {{w + {sw_step}, w + {sw_step + nw}}};",
        f"  casadi_real* rec = w + {sw_step + 2 * nw};",
        "  const casadi_real** arg1 = arg + 2;",
        "  casadi_real** res1 = res + 2;",
        "  (void)mem;",
        f"  for (j = 0; j < {N}; ++j) {{",
        f"    casadi_real* wn = res[0] ? res[0] + j * {nw} : buf[j % 2];",
        "    kj = k0 + (casadi_real)j;",
        "    arg1[0] = wk;",
        "    arg1[1] = &kj;",
        "    res1[0] = wn;",
        f"    res1[1] = res[1] ? res[1] + j * {nrec} : rec;",
        f"    if ({s}(arg1, res1, iw, w, 0)) return 1;",
        "    wk = wn;",
        "  }",
        "  return 0;",
        "}", "",
        f"CASADI_SYMBOL_EXPORT int {f}_checkout(void) {{", "  return 0;", "}", "",
        f"CASADI_SYMBOL_EXPORT void {f}_release(int mem) {{", "  (void)mem;", "}", "",
        f"CASADI_SYMBOL_EXPORT void {f}_incref(void) {{", "}", "",
        f"CASADI_SYMBOL_EXPORT void {f}_decref(void) {{", "}", "",
        f"CASADI_SYMBOL_EXPORT casadi_int {f}_n_in(void) {{ return 2;}}", "",
        f"CASADI_SYMBOL_EXPORT casadi_int {f}_n_out(void) {{ return 2;}}", "",
        *_switch(f"{f}_default_in", "casadi_real", ()),
        *_switch(f"{f}_name_in", "const char*", ('"w0"', '"k0"')),
        *_switch(f"{f}_name_out", "const char*", ('"W"', '"REC"')),
        *_switch(f"{f}_sparsity_in", "const casadi_int*", (f"{f}_sp_w0_", f"{f}_sp_k0_")),
        *_switch(f"{f}_sparsity_out", "const casadi_int*", (f"{f}_sp_W_", f"{f}_sp_REC_")),
    ]
    for fn, unit in (("work", ""), ("work_bytes", "*sizeof({})")):
        out.append(f"CASADI_SYMBOL_EXPORT int {f}_{fn}(casadi_int *sz_arg, casadi_int* sz_res, "
                   "casadi_int *sz_iw, casadi_int *sz_w) {")
        for key, v, t in (("sz_arg", sa, "const casadi_real*"), ("sz_res", sr, "casadi_real*"),
                          ("sz_iw", siw, "casadi_int"), ("sz_w", sw, "casadi_real")):
            out.append(f"  if ({key}) *{key} = {v}{unit.format(t)};")
        out += ["  return 0;", "}", ""]
    return "\n".join(out)
