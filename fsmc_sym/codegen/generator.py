"""C code generation of the controller, the plant and the closed loop; compiled rollouts.

Generates, from the CasADi graphs of the symbolic core, C code of

* the controller step ``<prefix>_controller(x, xr, z, k) -> (u, S, z_next)``: control
  law (15) with sliding variables (3)-(7), fuzzy basis (10) and adaptive law (17)
  (:func:`fsmc_sym.model.controller.controller_function`) -- what runs on the target;
* the reference model step ``<prefix>_reference(xr, k) -> xr_next`` of (2);
* the plant step ``<prefix>_plant(x, u) -> x_next`` of (1);
* the closed-loop step ``<prefix>_step(w, k) -> (w_next, rec)`` (:mod:`fsmc_sym.model.loop`)
  and the N-step rollout ``<prefix>_rollout(w0, k0) -> (W, REC)`` (N = ``design.steps``),
  a C loop over the generated step with CasADi's C API (:func:`_ctemplates.rollout_source`:
  bit for bit the VM's ``mapaccum``, in code and work memory independent of N);

plus a documented header, wrappers with static work arrays (``<prefix>_<role>_eval``)
and ``<prefix>_run`` (the closed loop for any horizon), a standalone ``main.c``
that prints the closed loop as the CSV of ``fsmc simulate``, a ``Makefile`` and a
``manifest.json``. The generated functions never allocate heap memory (CasADi's
work sizes are static and written into the header) and need no CasADi at run time.

:func:`generate` writes a build folder (generated in a temporary folder inside it,
then moved into place file by file; an unchanged design reuses the build),
compiles it with gcc and :func:`load_library` loads it back with :mod:`ctypes`, so
that :func:`simulate_c` runs the rollout in compiled C and returns the same
:class:`~fsmc_sym.model.loop.SimulationResult` as the CasADi virtual machine.

``real`` (double / float32), ``mode`` (bitwise / fast: reordered sums) and
``target`` (host / cortex-m4f, :mod:`fsmc_sym.codegen.targets`) choose the build; the
float and fast text transforms are in :mod:`fsmc_sym.codegen._cpost`, the cross build
(ELF for QEMU, controller object, footprint) in :mod:`fsmc_sym.codegen._xbuild`.
"""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import json
import os
import re
import shutil
import signal
import stat
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from fsmc_sym.base import limits
from fsmc_sym.base._files import make_temp_dir, private_dir, remove_created, remove_stale
from fsmc_sym.base._io import atomic_write_text, sha256_text, to_json
from fsmc_sym.base.errors import CodegenError, PathError, TargetError
from fsmc_sym.codegen import _cpost, _xbuild
from fsmc_sym.codegen import _ctemplates as T
from fsmc_sym.codegen.targets import TARGETS, Target, get_target, real_type
from fsmc_sym.design.schema import Design
from fsmc_sym.model.controller import (
    adaptive_layout,
    adaptive_size,
    controller_function,
    graph_type,
    initial_adaptive_state,
    reference_function,
)
from fsmc_sym.model.loop import (
    SimulationResult,
    closed_loop_step,
    initial_state,
    simulate,
)

__all__ = [
    "GENERATOR_VERSION",
    "DEFAULT_CFLAGS",
    "ROLES",
    "Build",
    "FunctionInfo",
    "CFunction",
    "CLibrary",
    "generate",
    "load_library",
    "simulate_c",
    "default_build_dir",
    "cache_root",
    "dlopen_verified",
    "validate_prefix",
    "default_cflags",
    "run_target_demo",
]

#: Bumped whenever the generated files change for the same design.
GENERATOR_VERSION = 3


def _source_hash() -> str:
    """SHA-256 of this module and its templates: a changed generator invalidates builds."""
    here = Path(__file__).resolve().parent
    text = "".join((here / n).read_text(encoding="utf-8")
                   for n in ("generator.py", "_ctemplates.py", "_cpost.py", "_xbuild.py",
                             "targets.py"))
    return sha256_text(text)


_SOURCE_HASH = _source_hash()

#: Flags of every object file (library and demo). ``-ffp-contract=off`` keeps the
#: arithmetic unfused, as in the CasADi virtual machine.
DEFAULT_CFLAGS: tuple[str, ...] = ("-std=c99", "-O2", "-fPIC", "-ffp-contract=off",
                                   "-Wall", "-Wextra")
#: Link flags of the shared library, and libraries of every link.
SHARED_FLAGS: tuple[str, ...] = ("-shared",)
LIBS: tuple[str, ...] = ("-lm",)

#: Flags that break IEEE semantics (inf/NaN, signed zeros, evaluation order).
FORBIDDEN_FLAGS = ("-ffast-math", "-ffinite-math-only", "-Ofast", "-funsafe-math-optimizations",
                   "-fassociative-math", "-freciprocal-math", "-fno-signed-zeros",
                   "-ffp-contract=fast", "-fcx-limited-range")

#: The generated functions, in order; the C symbol is ``<prefix>_<role>``.
ROLES = ("controller", "reference", "plant", "step", "rollout")

DEMO_NAME = "fsmc_demo"
MANIFEST = "manifest.json"


# ---------------------------------------------------------------------------
# Names and paths
# ---------------------------------------------------------------------------

def validate_prefix(prefix: Any) -> str:
    """Check that ``prefix`` can prefix C function names; return it.

    Raises
    ------
    DesignError
        See :func:`fsmc_sym.base.limits.check_prefix` (the rule of the design loader:
        a C identifier that CasADi also accepts in ``<prefix>_<role>``).
    """
    return limits.check_prefix(prefix)


def _safe_name(name: str) -> str:
    s = re.sub(r"[^A-Za-z0-9_.-]", "_", name).strip(".")
    return s or "design"


def cache_root() -> Path:
    """The private build cache: ``$FSMC_CACHE``, else ``$XDG_CACHE_HOME/fsmc_sym``, else
    ``~/.cache/fsmc_sym``.

    It is created atomically with mode 0700 and checked on every use
    (:func:`fsmc_sym.base._files.private_dir`): a real folder (not a link) owned by this
    user that no one else can write. A folder planted by another user is refused
    (:class:`~fsmc_sym.base.errors.PathError`), never used.
    """
    env = os.environ.get("FSMC_CACHE")
    if env:
        return private_dir(Path(env), "FSMC_CACHE")
    xdg = os.environ.get("XDG_CACHE_HOME", "")
    base = Path(xdg) if xdg and os.path.isabs(xdg) else Path.home() / ".cache"
    return private_dir(base / "fsmc_sym", "the build cache")


def default_build_dir(design: Design) -> Path:
    """``<cache>/build/<design name>-<design hash>``: in the private cache
    (:func:`cache_root`), content-addressed by the design hash."""
    return private_dir(cache_root() / "build", "the build cache") / \
        f"{_safe_name(design.name)[:60]}-{design.hash()[:16]}"


#: Libraries built by this process: resolved path -> SHA-256.
_BUILT: dict[str, str] = {}


def _trust_dir() -> Path:
    return private_dir(cache_root() / "trusted", "the build cache")


def _trust(sha: str) -> None:
    """Record that this user built a library of this hash (in the private cache)."""
    with contextlib.suppress(OSError):
        fd = os.open(_trust_dir() / sha, os.O_WRONLY | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0),
                     0o600)
        os.close(fd)


def _trusted(sha: str) -> bool:
    """True when this user's private cache records building a library of this hash."""
    if not re.fullmatch(r"[0-9a-f]{64}", sha or ""):
        return False
    try:
        st = os.lstat(_trust_dir() / sha)
    except OSError:
        return False
    return stat.S_ISREG(st.st_mode) and st.st_uid == os.getuid()


def dlopen_verified(path: str | os.PathLike[str], sha256: str) -> ctypes.CDLL:
    """Load a shared library only if its content has the SHA-256 ``sha256``.

    The file is read once (no symbolic link followed) and hashed; the bytes checked are
    then loaded from a content-addressed copy in the private cache
    (``<cache>/lib/<sha256>.so``, re-hashed before each load), so a file changed after the
    check is never the one loaded, and two libraries never share a name in the loader.

    Raises
    ------
    CodegenError
        Not a regular file, or its hash differs (a planted or changed library).
    """
    p = str(path)
    try:
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise CodegenError(f"cannot open the library {p!r}: {exc.strerror} (a symbolic link "
                           f"is refused)") from exc
    with os.fdopen(fd, "rb") as fh:
        if not stat.S_ISREG(os.fstat(fh.fileno()).st_mode):
            raise CodegenError(f"refusing to load {p!r}: not a regular file")
        data = fh.read()
    found = hashlib.sha256(data).hexdigest()
    if found != sha256:
        raise CodegenError(f"refusing to load {p!r}: its SHA-256 {found[:16]}... is not the "
                           f"{str(sha256)[:16]}... recorded when it was built (a changed or "
                           f"planted library); delete it or rebuild with --force")
    return ctypes.CDLL(str(_private_copy(data, found)))


def _private_copy(data: bytes, sha: str) -> Path:
    """``<cache>/lib/<sha>.so`` holding ``data`` (written atomically if missing or wrong)."""
    root = private_dir(cache_root() / "lib", "the build cache")
    target = root / f"{sha}.so"
    try:
        st = os.lstat(target)
        ok = stat.S_ISREG(st.st_mode) and st.st_uid == os.getuid() and \
            hashlib.sha256(target.read_bytes()).hexdigest() == sha
    except OSError:
        ok = False
    if not ok:
        tmp = root / f".tmp-{os.getpid()}-{os.urandom(4).hex()}.so"
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0),
                     0o700)
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
            os.replace(tmp, target)
        except BaseException:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
            raise
    return target


def _prepare_root(out_dir: str | os.PathLike[str]) -> tuple[Path, list[Path]]:
    """The resolved output folder, created if missing, and the folders created for it.

    The created folders (outermost first; a folder that existed before is never
    among them) let :func:`generate` remove them again when a later stage fails.
    """
    p = Path(out_dir)
    if p.exists() and not p.is_dir():
        raise CodegenError(f"output folder {str(p)!r} exists and is not a folder")
    missing: list[Path] = []
    cur = p
    while not cur.exists() and not cur.is_symlink() and cur.parent != cur:
        missing.append(cur)
        cur = cur.parent
    created: list[Path] = []
    try:
        for d in reversed(missing):
            try:
                d.mkdir()
            except FileExistsError:
                continue        # made meanwhile by someone else: not ours to remove
            created.append(d)
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        remove_created(created)
        raise CodegenError(f"cannot create output folder {str(p)!r}: {exc}") from exc
    return p.resolve(), [d.resolve() for d in created]


def _check_foreign(root: Path, old: dict[str, Any] | None, names: list[str]) -> None:
    """Refuse a non-empty folder that is not an fsmc build, or files fsmc did not write.

    A file to be overwritten must be one the previous build's manifest lists;
    anything else (the user's own Makefile or main.c) is only overwritten with
    ``force``. Other files of the folder (``make`` outputs) are left alone.
    """
    entries = sorted(e.name for e in root.iterdir() if not e.name.startswith(".fsmc-tmp-"))
    if not entries:
        return
    hint = "; use an empty or new folder, or --force (force=True) to overwrite"
    if old is None:
        shown = ", ".join(entries[:5]) + (", ..." if len(entries) > 5 else "")
        raise PathError(f"output folder {str(root)!r} is not empty and is not an fsmc build "
                        f"(no {MANIFEST} written by fsmc codegen); it holds {shown}{hint}")
    listed = old.get("files") if isinstance(old.get("files"), dict) else {}
    for nm in names:
        p = root / nm
        if nm != MANIFEST and p.exists() and nm not in listed:
            raise PathError(f"{str(p)!r} was not written by fsmc codegen (not in {MANIFEST}); "
                            f"refusing to overwrite it{hint}")


def _target(root: Path, name: str) -> Path:
    """``root / name`` after checking it stays inside root and is not a symlink."""
    if not name or "/" in name or "\\" in name or name in (".", ".."):
        raise CodegenError(f"refusing to write {name!r}: not a plain file name")
    t = root / name
    if t.is_symlink():
        raise CodegenError(f"refusing to write {str(t)!r}: it is a symbolic link (to "
                           f"{os.readlink(t)!r}); generated files are only written inside "
                           f"{str(root)!r}")
    if t.exists() and not t.is_file():
        raise CodegenError(f"refusing to write {str(t)!r}: it exists and is not a regular file")
    if t.resolve().parent != root:
        raise CodegenError(f"refusing to write {str(t)!r}: it resolves outside {str(root)!r}")
    return t


def _file_names(prefix: str) -> dict[str, str]:
    return {
        "header": f"{prefix}.h",
        "controller_gen": f"{prefix}_controller_gen.c",
        "loop_gen": f"{prefix}_loop_gen.c",
        "api": f"{prefix}_api.c",
        "main": "main.c",
        "makefile": "Makefile",
    }


# ---------------------------------------------------------------------------
# Result objects
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class FunctionInfo:
    """Name and sizes of one generated function.

    Attributes
    ----------
    role : str
        One of :data:`ROLES`.
    name : str
        C symbol.
    sz_arg, sz_res, sz_iw, sz_w : int
        Work sizes of the generated C (as returned by ``<name>_work``).
    inputs, outputs : tuple of (name, rows, cols)
        Dense argument shapes.
    """

    role: str
    name: str
    sz_arg: int
    sz_res: int
    sz_iw: int
    sz_w: int
    inputs: tuple[tuple[str, int, int], ...]
    outputs: tuple[tuple[str, int, int], ...]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (manifest entry)."""
        return {"name": self.name, "sz_arg": self.sz_arg, "sz_res": self.sz_res,
                "sz_iw": self.sz_iw, "sz_w": self.sz_w,
                "inputs": [{"name": n, "size": [r, c]} for n, r, c in self.inputs],
                "outputs": [{"name": n, "size": [r, c]} for n, r, c in self.outputs]}

    @classmethod
    def from_dict(cls, role: str, d: dict[str, Any]) -> FunctionInfo:
        """Inverse of :meth:`to_dict`."""
        return cls(role, d["name"], int(d["sz_arg"]), int(d["sz_res"]), int(d["sz_iw"]),
                   int(d["sz_w"]),
                   tuple((a["name"], int(a["size"][0]), int(a["size"][1])) for a in d["inputs"]),
                   tuple((a["name"], int(a["size"][0]), int(a["size"][1]))
                         for a in d["outputs"]))

    def signature(self) -> str:
        """``name(x[4], k[1]) -> (u[2])`` style text."""
        def fmt(args):
            return ", ".join(f"{n}[{r}]" if c == 1 else f"{n}[{r}x{c}]" for n, r, c in args)
        return f"{self.name}({fmt(self.inputs)}) -> ({fmt(self.outputs)})"


@dataclass
class Build:
    """A generated (and possibly compiled) C build folder.

    Attributes
    ----------
    out_dir : pathlib.Path
        The build folder (resolved).
    design_name, design_hash, prefix, graph : str
        What was generated (``graph`` is ``"sx"`` or ``"mx"``).
    files : dict
        Role -> file name inside ``out_dir`` (sources, header, main, Makefile).
    functions : dict of FunctionInfo
        By role (:data:`ROLES`).
    library : pathlib.Path or None
        The shared library, if compiled.
    demo : pathlib.Path or None
        The standalone program, if compiled.
    reused : bool
        True if an existing, matching build was reused (nothing regenerated or
        recompiled).
    compiled : bool
        Whether the library exists.
    cc, compiler : str
        Compiler command and the first line of ``cc --version``.
    cflags : tuple of str
        Compile flags of every object file.
    casadi_version : str
    generate_time_s, compile_time_s : float
        Wall time of code generation and of compiling (0 when reused).
    code_bytes : int
        Size of the generated C (.c and .h files).
    warnings : str
        Compiler diagnostics (empty when clean).
    manifest : dict
        The content of ``manifest.json``.
    """

    out_dir: Path
    design_name: str
    design_hash: str
    prefix: str
    graph: str
    files: dict[str, str]
    functions: dict[str, FunctionInfo]
    library: Path | None
    demo: Path | None
    reused: bool
    compiled: bool
    cc: str
    compiler: str
    cflags: tuple[str, ...]
    casadi_version: str
    generate_time_s: float = 0.0
    compile_time_s: float = 0.0
    code_bytes: int = 0
    warnings: str = ""
    manifest: dict[str, Any] = field(default_factory=dict)
    real: str = "double"
    mode: str = "bitwise"
    target: str = "host"
    footprint: dict[str, Any] | None = None

    def path(self, role: str) -> Path:
        """Absolute path of a generated file by role (see :attr:`files`)."""
        return self.out_dir / self.files[role]

    def summary_text(self) -> str:
        """A few human-readable lines: what, where, how long, which functions."""
        if self.reused:
            how = "reused the existing build (design hash and flags match)"
        else:
            how = f"generated in {self.generate_time_s:.2f} s"
            if self.compiled:
                how += f", compiled in {self.compile_time_s:.2f} s"
        lines = [f"codegen {self.design_name} -> {self.out_dir}: {how}",
                 f"  {self.graph.upper()} graphs, CasADi {self.casadi_version}, "
                 f"{self.code_bytes / 1024:.1f} KiB of C; design hash {self.design_hash[:16]}",
                 f"  compiler: {self.compiler}; flags: {' '.join(self.cflags)}",
                 f"  real type {self.real}, mode {self.mode}, target {self.target}"]
        if self.footprint:
            lines.append("  " + _xbuild.footprint_text(self.footprint))
        for f in self.functions.values():
            lines.append(f"  {f.signature()}  [sz_arg {f.sz_arg}, sz_res {f.sz_res}, "
                         f"sz_iw {f.sz_iw}, sz_w {f.sz_w}]")
        lines.append(f"  wrappers <name>_eval (static work arrays) and {self.prefix}_run (closed "
                     f"loop for any horizon) in {self.files['api']}")
        lines.append(f"  header {self.files['header']}; sources "
                     f"{', '.join(self.files[r] for r in ('controller_gen', 'loop_gen', 'api'))}"
                     f"; main.c, Makefile, {MANIFEST}")
        if self.compiled and self.library is None:
            lines.append(f"  demo {self.demo.name} (run it: make -C {self.out_dir} qemu)")
            tgt = get_target(self.target) if self.target in TARGETS else None
            if tgt and tgt.runner and shutil.which(tgt.runner[0]) is None:
                lines.append(f"  note: {tgt.runner[0]} not found; install the Debian package "
                             f"{tgt.runner_package!r} to run the demo")
        elif self.compiled:
            lines.append(f"  library {self.library.name}; demo {self.demo.name} "
                         f"(or: cd {self.out_dir} && make && ./{DEMO_NAME} > out.csv)")
        else:
            lines.append(f"  not compiled (cd {self.out_dir} && make && ./{DEMO_NAME} > out.csv)")
        if self.warnings.strip():
            lines.append("  compiler warnings:\n    "
                         + "\n    ".join(self.warnings.strip().splitlines()[:20]))
        return "\n".join(lines)


# ---------------------------------------------------------------------------
# Graphs
# ---------------------------------------------------------------------------

def _densify(f: ca.Function) -> ca.Function:
    """``f`` with dense outputs (structural zeros become numeric zeros)."""
    if all(f.sparsity_out(i).is_dense() for i in range(f.n_out())):
        return f
    sym = ca.SX if f.is_a("SXFunction") else ca.MX
    ins = [sym.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
    outs = f.call(ins)
    return ca.Function(f.name(), ins, [ca.densify(o) for o in outs], f.name_in(), f.name_out())


def _plant_function(design: Design) -> ca.Function:
    plant = design.plant
    step = plant.step_function()
    sym = ca.SX if step.is_a("SXFunction") else ca.MX
    x, u = sym.sym("x", design.n), sym.sym("u", design.m)
    return ca.Function(f"{design.codegen.prefix}_plant", [x, u], [step(x, u)], ["x", "u"],
                       ["x_next"])


def _cse(f: ca.Function) -> ca.Function:
    """``f`` inlined into one graph with common subexpressions merged (same values).

    Merging identical subexpressions (e.g. ``p' G^-1 p`` of subsystems that
    share the fuzzy basis) changes no operation, so results stay bitwise equal
    to the original Function on the virtual machine (tested).
    """
    ins = f.sx_in() if f.is_a("SXFunction") else f.mx_in()
    outs = f.call(ins, True, False)
    return ca.Function(f.name(), ins, outs, f.name_in(), f.name_out(), {"cse": True})


def _graphs(design: Design) -> dict[str, ca.Function]:
    """The four CasADi Functions to generate, by role, named ``<prefix>_<role>``.

    The fifth role, the N-step rollout, is no CasADi expression: it is a C loop over
    the generated step (:func:`_rollout_loop`). The expression of N steps (a
    ``mapaccum``) materialized the concatenated states and took 75 % of the time and
    memory of code generation at n = 8 (issue 21).
    """
    ctrl = _cse(_densify(controller_function(design)))
    ref = _cse(_densify(reference_function(design)))
    plant = _cse(_densify(_plant_function(design)))
    step = _cse(_densify(closed_loop_step(design)))
    return {"controller": ctrl, "reference": ref, "plant": plant, "step": step}


def _meanings(design: Design) -> dict[str, tuple[str, dict[str, str]]]:
    m, n, N = design.m, design.n, design.steps
    return {
        "controller": ("controller step, run once per sample on the target: control law (15), "
                       "sliding variables (3)-(7) and adaptive law (17) with the fuzzy basis "
                       "(10) of x_k.",
                       {"x": "plant state x_k (layout above)",
                        "xr": "reference-model state at step k (layout of x)",
                        "z": "adaptive state z_k = per subsystem [ghat_i, Theta_i]",
                        "k": "step index k (t = k Ts; the reference signals r_i(k))",
                        "u": f"control input u_k ({m} entries, u_i of (15))",
                        "S": "sliding variables S_k = C_i e_i (3)-(7)",
                        "z_next": "adaptive state z_{k+1} after (17) (dfls substeps applied)"}),
        "reference": ("reference-model step (2): ybar_{i,k+r_i} = -sum_j a_ij ybar_{i,k+j} "
                      "+ r_i(k), shifted into the state layout.",
                      {"xr": "reference-model state at step k", "k": "step index k",
                       "xr_next": "reference-model state at step k+1"}),
        "plant": ("plant step (1): y_{i,k+r_i} = f_i(x_k, u_k) + d_i(x_k), shifted into the "
                  "state layout (the model; not needed on the target).",
                  {"x": "plant state x_k", "u": f"control input u_k ({m})",
                   "x_next": "plant state x_{k+1}"}),
        "step": ("one closed-loop step: plant + reference model + controller.",
                 {"w": "closed-loop state w_k = [x; xr; z]", "k": "step index k",
                  "w_next": "closed-loop state w_{k+1}",
                  "rec": f"record of step k: [y, ybar, e, S, u, ghat] ({6 * m})"}),
        "rollout": (f"N = {N} closed-loop steps (a C loop over {design.codegen.prefix}_step; "
                    f"bit for bit the mapaccum of the step on the VM), k = k0 .. k0+N-1.",
                    {"w0": f"closed-loop state at step k0 ({2 * n + adaptive_size(design)})",
                     "k0": "first step index",
                     "W": "column j = closed-loop state after step k0+j",
                     "REC": "column j = record of step k0+j"}),
    }


# ---------------------------------------------------------------------------
# Parsing generated C
# ---------------------------------------------------------------------------

def _parse_work(src: str, name: str) -> dict[str, int]:
    m = re.search(rf"int {re.escape(name)}_work\(casadi_int \*sz_arg.*?\{{(.*?)\n\}}", src,
                  re.S)
    if not m:
        raise CodegenError(f"cannot find {name}_work in the generated C")
    out = {}
    for key in ("sz_arg", "sz_res", "sz_iw", "sz_w"):
        mm = re.search(rf"if \({key}\) \*{key} = (\d+);", m.group(1))
        if not mm:
            raise CodegenError(f"cannot read {key} of {name}_work in the generated C")
        out[key] = int(mm.group(1))
    return out


def _stack_estimate(src: str) -> int:
    """About the largest local-variable frame of an SX function (8 bytes per ``a<i>``)."""
    best = 0
    for chunk in re.split(r"\nstatic int ", src):
        count = 0
        for ln in chunk.split("\n")[1:]:
            if ln.startswith("  casadi_real a"):
                count += ln.count(",") + 1
            elif count:
                break
        best = max(best, count)
    return 8 * best


# ---------------------------------------------------------------------------
# Compiler
# ---------------------------------------------------------------------------

def _check_flags(cflags: tuple[str, ...]) -> None:
    for f in cflags:
        if not isinstance(f, str):
            raise CodegenError(f"compiler flags must be strings, got {f!r}")
        for bad in FORBIDDEN_FLAGS:
            if f == bad or (bad == "-Ofast" and f.startswith("-Ofast")):
                raise CodegenError(f"compiler flag {f!r} is not allowed: it breaks IEEE "
                                   f"semantics (inf/NaN, signed zeros or evaluation order) "
                                   f"that the controller and the VM equivalence rely on")


def _compiler_id(cc: str) -> str:
    try:
        out = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.SubprocessError) as exc:
        raise CodegenError(f"C compiler {cc!r} not found or not runnable: {exc}") from exc
    if out.returncode != 0:
        raise CodegenError(f"{cc} --version failed: {out.stderr.strip()[:300]}")
    return (out.stdout.splitlines() or [cc])[0].strip()


def _run_parallel(cmds: list[list[str]], cwd: Path, env: dict[str, str], jobs: int
                  ) -> tuple[str, list[tuple[list[str], int, str]]]:
    """Run commands with at most ``jobs`` at a time; return (stderr text, failures)."""
    pending = list(cmds)
    running: list[tuple[list[str], subprocess.Popen]] = []
    diags, failed = [], []
    try:
        while pending or running:
            while pending and len(running) < jobs:
                c = pending.pop(0)
                # own process group: a stop kills the compiler driver and its cc1/as/ld
                running.append((c, subprocess.Popen(c, cwd=cwd, env=env, stdout=subprocess.PIPE,
                                                    stderr=subprocess.PIPE, text=True,
                                                    start_new_session=True)))
            c, proc = running[0]
            out, err = proc.communicate()
            running.pop(0)
            text = (out or "") + (err or "")
            if text.strip():
                diags.append(text.strip())
            if proc.returncode != 0:
                failed.append((c, proc.returncode, text))
    except BaseException:          # Ctrl-C, SIGTERM: no compiler is left running
        for _, proc in running:
            with contextlib.suppress(OSError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        raise
    return "\n".join(diags), failed


def _compile(work: Path, sources: list[str], main: str, lib_name: str, cc: str,
             cflags: tuple[str, ...], jobs: int) -> tuple[float, str]:
    env = dict(os.environ)
    env["TMPDIR"] = str(work)          # gcc's own temporary files stay inside the build folder
    t0 = time.perf_counter()
    objs = [s[:-2] + ".o" for s in sources]
    cmds = [[cc, *cflags, "-c", "-o", o, s] for s, o in zip([*sources, main],
                                                              [*objs, "main.o"])]
    diags, failed = _run_parallel(cmds, work, env, jobs)
    if not failed:
        links = [[cc, *cflags, *SHARED_FLAGS, "-o", lib_name, *objs, *LIBS],
                 [cc, *cflags, "-o", DEMO_NAME, *objs, "main.o", *LIBS]]
        d2, failed = _run_parallel(links, work, env, jobs)
        diags = "\n".join(x for x in (diags, d2) if x)
    if failed:
        cmd, rc, text = failed[0]
        tail = "\n".join(text.strip().splitlines()[-30:])
        raise CodegenError(f"compiling failed (exit {rc}): {' '.join(cmd)}\n{tail}")
    return time.perf_counter() - t0, diags


# ---------------------------------------------------------------------------
# Manifest / reuse
# ---------------------------------------------------------------------------

def _sha_file(path: Path) -> str:
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _read_manifest(root: Path) -> dict[str, Any] | None:
    p = root / MANIFEST
    if p.is_symlink() or not p.is_file():
        return None
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _reusable(man: dict[str, Any] | None, root: Path, key: dict[str, Any], need_lib: bool
              ) -> bool:
    if not man:
        return False
    for k, v in key.items():
        if man.get(k) != v:
            return False
    files = man.get("files")
    if not isinstance(files, dict):
        return False
    if need_lib and not man.get("demo"):
        return False
    for name, meta in files.items():
        p = root / name
        if p.is_symlink() or not p.is_file() or not isinstance(meta, dict):
            return False
        if name == man.get("demo"):
            continue    # present is enough: `make` in the folder may relink the demo
        if p.stat().st_size != meta.get("bytes") or _sha_file(p) != meta.get("sha256"):
            return False
        if name == man.get("library") and not _trusted(str(meta.get("sha256"))):
            return False     # a library this user did not build: rebuilt, never loaded
    return True


def _build_from_manifest(man: dict[str, Any], root: Path, reused: bool) -> Build:
    funcs = {r: FunctionInfo.from_dict(r, man["functions"][r]) for r in ROLES}
    lib = root / man["library"] if man.get("library") else None
    demo = root / man["demo"] if man.get("demo") else None
    return Build(
        out_dir=root, design_name=man["design"], design_hash=man["design_hash"],
        prefix=man["prefix"], graph=man["graph"], files=dict(man["roles"]), functions=funcs,
        library=lib, demo=demo, reused=reused, compiled=demo is not None, cc=man["cc"],
        compiler=man["compiler"], cflags=tuple(man["cflags"]),
        casadi_version=man["casadi_version"],
        generate_time_s=0.0 if reused else float(man.get("generate_time_s", 0.0)),
        compile_time_s=0.0 if reused else float(man.get("compile_time_s", 0.0)),
        code_bytes=int(man.get("code_bytes", 0)), warnings=man.get("compiler_warnings", ""),
        manifest=man, real=man.get("real", "double"), mode=man.get("mode", "bitwise"),
        target=(man.get("target") or {}).get("name", "host"), footprint=man.get("footprint"))


# ---------------------------------------------------------------------------
# generate: validate -> manifest key (reuse) -> Functions -> sources -> compile -> install
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class _Request:
    """The checked arguments of one :func:`generate` call (stage 1)."""

    prefix: str
    target: Target
    real: str
    mode: str
    cc: str
    cflags: tuple[str, ...]
    compile: bool
    root: Path
    created: tuple[Path, ...]     # folders this call created (removed again on failure)


@dataclass(frozen=True)
class _Outputs:
    """File names of one build: the sources by role, the library and the binaries."""

    names: dict[str, str]
    lib_name: str
    binaries: list[str]


def generate(design: Design, out_dir: str | os.PathLike[str], compile: bool = True,
             force: bool = False, *, cc: str | None = None, cflags: tuple[str, ...] | None = None,
             jobs: int | None = None, blocked_dot: bool = False, real: str | None = None,
             mode: str | None = None, target: str | Target = "host") -> Build:
    """Generate (and compile) the C code of a design into ``out_dir``.

    The stages: check the arguments and prepare the output folder
    (:func:`_validate`); reuse the build when its manifest matches
    (:func:`_manifest_key`); check the output files (:func:`_outputs`); in a
    temporary folder build the CasADi Functions (:func:`_graphs`), generate and
    post-process the sources (:func:`_generate_sources`) and compile them for
    the host or a cross target (:func:`_compile_for`); install the files and
    the manifest last
    (:func:`_manifest`, :func:`_install`). When a stage after the first fails
    (or is interrupted), the output folders this call created are removed again
    if empty; a folder that existed before is kept.

    Parameters
    ----------
    design : Design
    out_dir : path
        Build folder; created if missing. Only files named in the manifest are
        written (or removed) there; entries that are symbolic links are refused.
    compile : bool
        Also compile: on the host the shared library ``lib<prefix>_<tag>.so`` and
        the demo ``fsmc_demo``; on a cross target the demo ELF ``fsmc_demo.elf``
        and the controller object ``<prefix>_controller.o`` (with its footprint).
    force : bool
        Regenerate even if the existing build matches.
    cc : str, optional
        C compiler command (default: the target's, ``gcc`` on the host).
    cflags : tuple of str, optional
        Compile flags (default: :func:`default_cflags` of mode and target);
        IEEE-breaking flags such as ``-ffast-math`` are rejected.
    jobs : int, optional
        Parallel compiler processes (default: the number of CPUs).
    blocked_dot : bool
        Alias of ``mode="fast"`` (kept from earlier versions).
    real : {"double", "float"}, optional
        Real type of the C code (default ``design.codegen.real``).
    mode : {"bitwise", "fast"}, optional
        ``bitwise``: the VM's operations in its order, bit for bit. ``fast``:
        blocked dot products (independent partial sums) and -O3; within 1e-12
        relative of the VM in double. Default ``design.codegen.mode``.
    target : {"host", "cortex-m4f"} or Target
        Where the code runs (:mod:`fsmc_sym.codegen.targets`).

    Returns
    -------
    Build
        ``Build.reused`` is True when the manifest's design hash, generator and
        CasADi versions, real type, mode, target, compiler and flags match and
        every file is present and unchanged: then nothing is regenerated or
        recompiled.

    Raises
    ------
    DesignError
        ``codegen.prefix`` is not a valid C identifier.
    TargetError
        Unknown target, real type or mode; cross compiler or C library missing
        (the message names the Debian package); the controller does not fit the
        target's memory (the message gives the footprint against it).
    CodegenError
        Unsafe output path, compiler missing or compilation failed.
    """
    req = _validate(design, out_dir, target, real, mode, blocked_dot, cc, cflags, compile)
    try:
        key, compiler = _manifest_key(design, req)
        old = _read_manifest(req.root)
        if old is not None and old.get("generator") != "fsmc_sym.codegen":
            old = None
        if not force and _reusable(old, req.root, key, compile):
            return _build_from_manifest(old, req.root, reused=True)
        outs = _outputs(req, key, compiler, old, force)
        return _build_into(design, req, key, compiler, old, outs, jobs)
    except BaseException:
        remove_created(list(req.created))    # no empty output folder is left behind
        raise


def _validate(design: Design, out_dir: str | os.PathLike[str], target: str | Target,
              real: str | None, mode: str | None, blocked_dot: bool, cc: str | None,
              cflags: tuple[str, ...] | None, compile: bool) -> _Request:
    """Stage 1: check prefix, steps, target, real type, mode, flags; prepare the folder."""
    prefix = validate_prefix(design.codegen.prefix)
    limits.check_steps(design.steps, 2 * design.n + adaptive_size(design),
                       field="simulation.steps (or --steps)", codegen=True)
    tgt, real, mode, cc, cflags = _resolve(design, target, real, mode, blocked_dot, cc, cflags,
                                           compile)
    root, created = _prepare_root(out_dir)
    return _Request(prefix, tgt, real, mode, cc, cflags, compile, root, tuple(created))


def _manifest_key(design: Design, req: _Request) -> tuple[dict[str, Any], str]:
    """Stage 2: the manifest entries a reusable build must match, and the compiler id.

    The key holds the design hash, the generator's version and source hash, the
    CasADi version, prefix, real type, mode and target (and, when compiling, the
    compiler and its flags). A missing compiler is an error only when compiling.
    """
    if req.compile:
        compiler = _compiler_id(req.cc)
    else:
        try:
            compiler = _compiler_id(req.cc)
        except CodegenError:
            compiler = ""
    key: dict[str, Any] = {"generator_version": GENERATOR_VERSION,
                           "generator_source": _SOURCE_HASH, "design_hash": design.hash(),
                           "casadi_version": ca.__version__, "prefix": req.prefix,
                           "blocked_dot": req.mode == "fast", "real": req.real, "mode": req.mode,
                           "target": json.loads(json.dumps(req.target.to_dict()))}
    if req.compile:
        key.update({"cc": req.cc, "compiler": compiler, "cflags": list(req.cflags)})
    return key, compiler


def _outputs(req: _Request, key: dict[str, Any], compiler: str, old: dict[str, Any] | None,
             force: bool) -> _Outputs:
    """Stage 3: the build's file names, each checked safe to write into the folder."""
    names = _file_names(req.prefix)
    tag = sha256_text(json.dumps([key["design_hash"], list(req.cflags), req.cc, compiler,
                                  _SOURCE_HASH, ca.__version__, req.mode, req.real,
                                  req.target.name]))[:12]
    lib_name = f"lib{req.prefix}_{tag}.so"
    binaries = ([_xbuild.elf_name(DEMO_NAME), _xbuild.controller_object(req.prefix)]
                if req.target.cross else [lib_name, DEMO_NAME])
    for nm in [*names.values(), MANIFEST, *binaries]:
        _target(req.root, nm)
    if not force:
        _check_foreign(req.root, old, [*names.values(), MANIFEST, *binaries])
    return _Outputs(names, lib_name, binaries)


def _build_into(design: Design, req: _Request, key: dict[str, Any], compiler: str,
                old: dict[str, Any] | None, outs: _Outputs, jobs: int | None) -> Build:
    """Stages 4-7 in a temporary folder of the output folder, then install the files.

    ``generate_time_s`` of the manifest covers building the Functions and
    writing the sources; ``compile_time_s`` the compiler runs.
    """
    root, names = req.root, outs.names
    remove_stale(root, ".fsmc-tmp-")    # temporaries of earlier runs that were killed
    work = make_temp_dir(root, ".fsmc-tmp-")
    try:
        t0 = time.perf_counter()
        graphs = _graphs(design)
        ctx, funcs, graph = _generate_sources(design, req, work, outs, graphs,
                                              key["design_hash"])
        gen_time = time.perf_counter() - t0
        code_bytes = sum((work / names[r]).stat().st_size
                         for r in ("header", "controller_gen", "loop_gen", "api"))
        comp_time, diags, footprint = 0.0, "", None
        if req.compile:
            comp_time, diags, footprint = _compile_for(design, work, names, outs.lib_name,
                                                       req.cc, req.cflags, req.target, req.real,
                                                       jobs)
        installed = list(names.values()) + (outs.binaries if req.compile else [])
        files_meta = {nm: {"bytes": (work / nm).stat().st_size, "sha256": _sha_file(work / nm)}
                      for nm in installed}
        if req.compile:       # the library (host) or the demo ELF (cross) this user built
            own = outs.binaries[0] if req.target.cross else outs.lib_name
            _BUILT[str(root / own)] = files_meta[own]["sha256"]
            _trust(files_meta[own]["sha256"])
        man = _manifest(design, req, key, compiler, outs, ctx, funcs, graph, files_meta,
                        {"generate_time_s": gen_time, "compile_time_s": comp_time,
                         "code_bytes": code_bytes, "compiler_warnings": diags,
                         "footprint": footprint})
        _install(root, work, installed, old, man)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return _build_from_manifest(man, root, reused=False)


def _generate_sources(design: Design, req: _Request, work: Path, outs: _Outputs,
                      graphs: dict[str, ca.Function], design_hash: str
                      ) -> tuple[T.CContext, dict[str, FunctionInfo], str]:
    """Stage 5: write the post-processed sources (and a cross Makefile) into ``work``.

    Returns the template context, the functions' work sizes and the graph type.
    """
    names = outs.names
    ctx, funcs, graph = _write_sources(design, work, names, outs.lib_name, req.cflags,
                                       design_hash, req.mode, req.real, graphs)
    if req.target.cross:
        atomic_write_text(work / names["makefile"],
                          _xbuild.makefile(ctx, req.target, req.cc, req.cflags))
    return ctx, funcs, graph


def _manifest(design: Design, req: _Request, key: dict[str, Any], compiler: str,
              outs: _Outputs, ctx: T.CContext, funcs: dict[str, FunctionInfo], graph: str,
              files_meta: dict[str, dict[str, Any]], measured: dict[str, Any]
              ) -> dict[str, Any]:
    """Stage 7: the manifest of a new build (its key marks it reusable next time)."""
    tgt, compile = req.target, req.compile
    return {
        "generator": "fsmc_sym.codegen", "design": design.name,
        "description": design.description, **key,
        "cc": req.cc, "compiler": compiler, "cflags": list(req.cflags),
        "ldflags_shared": list(SHARED_FLAGS), "libs": list(LIBS),
        "graph": graph, "steps": design.steps,
        "sizes": {"n": design.n, "m": design.m, "nz": ctx.nz, "nw": ctx.nw,
                  "nrec": ctx.nrec, "rules": [s.fuzzy.n_rules for s in design.subsystems]},
        "functions": {r: funcs[r].to_dict() for r in ROLES},
        "roles": outs.names, "files": files_meta,
        "library": (None if tgt.cross else outs.lib_name) if compile else None,
        "demo": (outs.binaries[0] if tgt.cross else DEMO_NAME) if compile else None,
        "generate_time_s": measured["generate_time_s"],
        "compile_time_s": measured["compile_time_s"], "code_bytes": measured["code_bytes"],
        "compiler_warnings": measured["compiler_warnings"],
        "reductions": "blocked8" if req.mode == "fast" else "serial",
        "footprint": measured["footprint"],
        "standalone_build": ("make && make qemu" if tgt.cross else
                             "make && ./" + DEMO_NAME + " > out.csv   (or: gcc -std=c99 -O2 "
                             "-Wall -Wextra -Werror *.c -lm)"),
    }


def _resolve(design: Design, target: str | Target, real: str | None, mode: str | None,
             blocked_dot: bool, cc: str | None, cflags: tuple[str, ...] | None, compile: bool
             ) -> tuple[Target, str, str, str, tuple[str, ...]]:
    """Target, real type, mode, compiler and flags of a build (checked)."""
    tgt = get_target(target)
    real = real_type(design.codegen.real if real is None else real)
    mode = "fast" if blocked_dot else (design.codegen.mode if mode is None else mode)
    if mode not in ("bitwise", "fast"):
        raise TargetError(f"unknown mode {mode!r}: expected 'bitwise' or 'fast'")
    cc = tgt.cc if cc is None else cc
    cflags = tuple(default_cflags(mode, tgt) if cflags is None else cflags)
    _check_flags(cflags)
    if tgt.cross and compile:
        _xbuild.check_toolchain(tgt, cc)
    return tgt, real, mode, cc, cflags


def _compile_for(design: Design, work: Path, names: dict[str, str], lib_name: str, cc: str,
                 cflags: tuple[str, ...], tgt: Target, real: str, jobs: int | None
                 ) -> tuple[float, str, dict[str, Any] | None]:
    """Compile for the host (library + demo) or a cross target (ELF, object, footprint)."""
    sources = [names["controller_gen"], names["loop_gen"], names["api"]]
    sources.sort(key=lambda s: -(work / s).stat().st_size)     # largest units first
    if not tgt.cross:
        comp_time, diags = _compile(work, sources, names["main"], lib_name, cc, cflags,
                                    jobs or os.cpu_count() or 1)
        return comp_time, diags, None
    comp_time, diags, footprint = _xbuild.cross_compile(
        work, sources, names["main"], names["api"], names["controller_gen"],
        design.codegen.prefix, DEMO_NAME, cc, cflags, tgt)
    footprint["state_bytes"] = _state_bytes(design, real)
    _xbuild.check_fits(footprint, tgt, design.name)
    return comp_time, diags, footprint


def default_cflags(mode: str = "bitwise", target: str | Target = "host") -> tuple[str, ...]:
    """Default compile flags of a mode and target.

    The host's are :data:`DEFAULT_CFLAGS` (``-O3`` instead of ``-O2`` in fast
    mode); a cross target drops ``-fPIC`` and adds its CPU/FPU flags.
    """
    tgt = get_target(target)
    flags = [f if not (f == "-O2" and mode == "fast") else "-O3" for f in DEFAULT_CFLAGS]
    if tgt.cross:
        flags = [f for f in flags if f != "-fPIC"] + list(tgt.arch_flags) + list(tgt.libc_flags)
    return tuple(flags)


def _state_bytes(design: Design, real: str) -> int:
    """RAM the application holds for the controller: x, xr, z, z_next, u, S."""
    size = 4 if real == "float" else 8
    return size * (2 * design.n + 2 * adaptive_size(design) + 2 * design.m)


def _install(root: Path, work: Path, installed: list[str], old: dict[str, Any] | None,
             man: dict[str, Any]) -> None:
    """Move the new files into place; the manifest goes last (it marks a complete build)."""
    mpath = _target(root, MANIFEST)
    if mpath.exists():
        os.unlink(mpath)          # an interrupted install must not look complete
    for nm in installed:
        os.replace(work / nm, _target(root, nm))
    stale = set((old or {}).get("files", {}) or {}) - set(installed)
    for nm in sorted(stale):
        try:
            t = _target(root, nm)
        except CodegenError:
            continue
        if t.is_file():
            t.unlink()
    atomic_write_text(mpath, to_json(man) + "\n")


#: The CasADi translation units and the roles each holds. The rollout (a C loop over the
#: step, :func:`_rollout_loop`) is appended to the unit of the step, :data:`_ROLLOUT_UNIT`.
_UNITS = {"controller_gen": ("controller", "reference"), "loop_gen": ("plant", "step")}
_ROLLOUT_UNIT = "loop_gen"
_CPP_END = '#ifdef __cplusplus\n} /* extern "C" */\n#endif'


def _rollout_loop(design: Design, step: ca.Function, step_text: str) -> T.RolloutLoop:
    """The rollout of N = ``design.steps`` closed-loop steps as a C loop over the step."""
    sz = _parse_work(step_text, step.name())
    return T.RolloutLoop(name=f"{design.codegen.prefix}_rollout", step=step.name(),
                         nw=step.size1_in(0), nrec=step.size1_out(1), steps=design.steps,
                         step_sz=(sz["sz_arg"], sz["sz_res"], sz["sz_iw"], sz["sz_w"]))


def _append_rollout(text: str, loop: T.RolloutLoop) -> str:
    """The step's unit with the rollout's C inserted before its closing ``extern "C"``."""
    at = text.rfind(_CPP_END)
    if at < 0:
        raise CodegenError("cannot find the end of the generated C unit of the step")
    return text[:at] + T.rollout_source(loop).lstrip("\n") + "\n" + text[at:]


def _rollout_info(loop: T.RolloutLoop) -> FunctionInfo:
    """Name, work sizes and dense shapes of the rollout (as ``<name>_work`` reports them)."""
    sa, sr, siw, sw = loop.sizes
    return FunctionInfo("rollout", loop.name, sa, sr, siw, sw,
                        (("w0", loop.nw, 1), ("k0", 1, 1)),
                        (("W", loop.nw, loop.steps), ("REC", loop.nrec, loop.steps)))


def _casadi_units(graphs: dict[str, ca.Function], work: Path, names: dict[str, str], mode: str,
                  real: str) -> dict[str, str]:
    """CasADi's C of each unit, post-processed (:mod:`fsmc_sym.codegen._cpost`), by unit.

    The units are generated into ``work``; heap allocation is refused; fast mode
    blocks the dot products and ``float`` switches the real type.
    """
    texts: dict[str, str] = {}
    for unit, roles in _UNITS.items():
        cg_name = names[unit][:-2]
        cg = ca.CodeGenerator(cg_name, {"with_header": False, "casadi_real": real,
                                        "casadi_int": "long long int"})
        for r in roles:
            cg.add(graphs[r])
        cg.generate(str(work) + os.sep)
        raw = (work / names[unit]).read_text(encoding="utf-8")
        if re.search(r"\b(malloc|calloc|realloc|free)\s*\(", raw):
            raise CodegenError(f"CasADi generated heap allocation in {names[unit]}")
        try:
            text = _cpost.mx_passes(_cpost.strict_tests(T.fix_generated(raw, names["header"])))
            if mode == "fast":
                text = _cpost.fast_reductions(text)
            texts[unit] = _cpost.to_float(text) if real == "float" else text
        except ValueError as exc:
            raise CodegenError(str(exc)) from exc
    return texts


def _write_sources(design: Design, work: Path, names: dict[str, str], lib_name: str,
                   cflags: tuple[str, ...], design_hash: str, mode: str, real: str,
                   graphs: dict[str, ca.Function]
                   ) -> tuple[T.CContext, dict[str, FunctionInfo], str]:
    """Generate the CasADi units, post-process them and write them with the templates."""
    prefix = design.codegen.prefix
    graph = "sx" if graph_type(design) is ca.SX else "mx"
    texts = _casadi_units(graphs, work, names, mode, real)
    loop = _rollout_loop(design, graphs["step"], texts[_ROLLOUT_UNIT])
    texts[_ROLLOUT_UNIT] = _append_rollout(texts[_ROLLOUT_UNIT], loop)
    meanings = _meanings(design)
    funcs: dict[str, FunctionInfo] = {}
    for unit, roles in _UNITS.items():
        for r in roles:
            f = graphs[r]
            sz = _parse_work(texts[unit], f.name())
            ins = tuple((f.name_in(i), f.size1_in(i), f.size2_in(i)) for i in range(f.n_in()))
            outs = tuple((f.name_out(i), f.size1_out(i), f.size2_out(i))
                         for i in range(f.n_out()))
            funcs[r] = FunctionInfo(r, f.name(), sz["sz_arg"], sz["sz_res"], sz["sz_iw"],
                                    sz["sz_w"], ins, outs)
    funcs["rollout"] = _rollout_info(loop)
    cfuncs = []
    for r in ROLES:
        fi = funcs[r]
        summary, mean = meanings[r]
        cfuncs.append(T.CFunc(
            r, fi.name, summary,
            tuple(T.CArg(n, rr, cc_, mean.get(n, "")) for n, rr, cc_ in fi.inputs),
            tuple(T.CArg(n, rr, cc_, mean.get(n, "")) for n, rr, cc_ in fi.outputs),
            fi.sz_arg, fi.sz_res, fi.sz_iw, fi.sz_w, wrapper=r != "rollout"))
    x_layout = []
    for i, r in enumerate(design.plant.r):
        for j in range(r):
            x_layout.append(f"y_{{{i + 1},k{'+' + str(j) if j else ''}}}")
    z_layout = tuple((i + 1, off, M) for i, (off, M) in enumerate(adaptive_layout(design)))
    w0 = initial_state(design)
    n = design.n
    ctx = T.CContext(
        prefix=prefix, design_name=design.name, design_hash=design_hash,
        description=design.description.replace("*/", "* /"), casadi_version=ca.__version__,
        generator_version=GENERATOR_VERSION, graph=graph, n=n, m=design.m,
        nz=adaptive_size(design), steps=design.steps, Ts=design.Ts,
        threshold=design.simulation.divergence_threshold, x_layout=tuple(x_layout),
        z_layout=z_layout, x0=tuple(w0[:n]), xr0=tuple(w0[n:2 * n]),
        z0=tuple(initial_adaptive_state(design)), functions=tuple(cfuncs),
        gen_sources=(names["controller_gen"], names["loop_gen"]), api_source=names["api"],
        header=names["header"], lib_name=lib_name, demo_name=DEMO_NAME, cflags=cflags,
        stack_bytes=max(_stack_estimate(t) for t in texts.values())
        // (2 if real == "float" else 1),
        notes=(("", "fast mode: dot products use 8 partial sums -- results differ from the "
                    "CasADi VM by rounding.") if mode == "fast" else ()), real=real, mode=mode)
    for unit, text in texts.items():
        atomic_write_text(work / names[unit], text)
    atomic_write_text(work / names["header"], T.header(ctx))
    atomic_write_text(work / names["api"], T.api_source(ctx))
    atomic_write_text(work / names["main"], T.main_source(ctx))
    atomic_write_text(work / names["makefile"], T.makefile(ctx))
    return ctx, funcs, graph


# ---------------------------------------------------------------------------
# ctypes
# ---------------------------------------------------------------------------

class CFunction:
    """A generated function called through the CasADi C API with :mod:`ctypes`.

    Work arrays are allocated once, with the sizes returned by the library's
    ``<name>_work``; calls are serialized by a lock (the work arrays are shared).

    Parameters
    ----------
    lib : ctypes.CDLL
    name : str
        C symbol, e.g. ``fsmc_controller``.

    Examples
    --------
    ``u, S, z_next = lib.controller(x, xr, z, k)`` returns 2-D arrays, as
    ``numpy.asarray`` of the CasADi Function's outputs would.
    """

    def __init__(self, lib: ctypes.CDLL, name: str, real: str = "double") -> None:
        self.name = name
        self.dtype = np.float32 if real == "float" else np.float64
        ll = ctypes.c_longlong
        try:
            self._fn = getattr(lib, name)
        except AttributeError as exc:
            raise CodegenError(f"library has no function {name!r}") from exc
        self._fn.restype = ctypes.c_int
        self._fn.argtypes = [ctypes.c_void_p] * 4 + [ctypes.c_int]
        work = getattr(lib, f"{name}_work")
        work.restype = ctypes.c_int
        work.argtypes = [ctypes.POINTER(ll)] * 4
        sz = [ll() for _ in range(4)]
        if work(*[ctypes.byref(s) for s in sz]) != 0:
            raise CodegenError(f"{name}_work failed")
        self.sz_arg, self.sz_res, self.sz_iw, self.sz_w = (int(s.value) for s in sz)
        for suffix in ("n_in", "n_out"):
            getattr(lib, f"{name}_{suffix}").restype = ll
        for suffix in ("sparsity_in", "sparsity_out"):
            fn = getattr(lib, f"{name}_{suffix}")
            fn.restype, fn.argtypes = ctypes.POINTER(ll), [ll]
        for suffix in ("name_in", "name_out"):
            fn = getattr(lib, f"{name}_{suffix}")
            fn.restype, fn.argtypes = ctypes.c_char_p, [ll]
        self._checkout = getattr(lib, f"{name}_checkout")
        self._checkout.restype, self._checkout.argtypes = ctypes.c_int, []
        self._release = getattr(lib, f"{name}_release")
        self._release.restype, self._release.argtypes = None, [ctypes.c_int]
        self.inputs = tuple(self._arg_info(lib, "in", i)
                            for i in range(getattr(lib, f"{name}_n_in")()))
        self.outputs = tuple(self._arg_info(lib, "out", i)
                             for i in range(getattr(lib, f"{name}_n_out")()))
        self._arg = (ctypes.c_void_p * max(self.sz_arg, 1))()
        self._res = (ctypes.c_void_p * max(self.sz_res, 1))()
        self._iw = np.zeros(max(self.sz_iw, 1), dtype=np.int64)
        self._w = np.zeros(max(self.sz_w, 1), dtype=self.dtype)
        self._lock = threading.Lock()

    def _arg_info(self, lib: ctypes.CDLL, io: str, i: int) -> tuple[str, int, int]:
        sp = getattr(lib, f"{self.name}_sparsity_{io}")(i)
        nrow, ncol = int(sp[0]), int(sp[1])
        if int(sp[2]) != 1 and nrow * ncol > 0:
            raise CodegenError(f"{self.name}: {io}put {i} is not dense")
        nm = getattr(lib, f"{self.name}_name_{io}")(i).decode()
        return nm, nrow, ncol

    @property
    def n_in(self) -> int:
        """Number of inputs."""
        return len(self.inputs)

    def __call__(self, *args: Any) -> tuple[np.ndarray, ...]:
        """Evaluate; inputs are array_like of the right number of entries."""
        if len(args) != self.n_in:
            raise ValueError(f"{self.name} takes {self.n_in} inputs "
                             f"({', '.join(n for n, _, _ in self.inputs)}), got {len(args)}")
        bufs = []
        for (nm, r, c), a in zip(self.inputs, args, strict=True):
            arr = np.asarray(a, dtype=np.float64)
            if arr.size != r * c:
                raise ValueError(f"{self.name}: input {nm} must have {r * c} entries "
                                 f"({r}x{c}), got shape {arr.shape}")
            flat = arr.reshape(-1, order="F") if arr.ndim == 2 else arr.reshape(-1)
            bufs.append(np.ascontiguousarray(flat, dtype=self.dtype))
        outs = [np.empty(r * c, dtype=self.dtype) for _, r, c in self.outputs]
        with self._lock:
            for i, b in enumerate(bufs):
                self._arg[i] = b.ctypes.data
            for j, o in enumerate(outs):
                self._res[j] = o.ctypes.data
            mem = self._checkout()
            try:
                rc = self._fn(ctypes.addressof(self._arg), ctypes.addressof(self._res),
                              self._iw.ctypes.data, self._w.ctypes.data, mem)
            finally:
                self._release(mem)
        if rc != 0:
            raise CodegenError(f"{self.name} returned {rc}")
        return tuple(o.astype(np.float64).reshape((r, c), order="F")
                     for o, (_, r, c) in zip(outs, self.outputs, strict=True))


class CLibrary:
    """A compiled build loaded with :mod:`ctypes`.

    Attributes
    ----------
    controller, reference, plant, step, rollout : CFunction
        The generated functions (:data:`ROLES`); ``rollout(w0, k0) -> (W, REC)``
        is what :func:`fsmc_sym.model.loop.simulate` takes as ``rollout``.
    build : Build
    path : pathlib.Path
        The shared library.
    """

    def __init__(self, build: Build) -> None:
        if build.library is None or not build.library.is_file():
            raise CodegenError(f"build {build.out_dir} has no compiled library; run generate("
                               f"..., compile=True)")
        self.build = build
        self.path = build.library
        self._lib = dlopen_verified(build.library, _library_hash(build))
        self.functions = {r: CFunction(self._lib, build.functions[r].name, build.real)
                          for r in ROLES}
        self.dtype = np.float32 if build.real == "float" else np.float64
        c_real = ctypes.c_float if build.real == "float" else ctypes.c_double
        for r, f in self.functions.items():
            setattr(self, r, f)
        self._run = getattr(self._lib, f"{build.prefix}_run")
        self._run.restype = ctypes.c_int
        self._run.argtypes = [ctypes.c_void_p, c_real, ctypes.c_long, ctypes.c_void_p,
                              ctypes.c_void_p]
        self._run_lock = threading.Lock()

    def run(self, w0: Any, k0: float = 0.0, steps: int | None = None
            ) -> tuple[np.ndarray, np.ndarray]:
        """``steps`` closed-loop steps by ``<prefix>_run`` (a C loop over the step).

        Same numbers as :attr:`rollout` (which is fixed to ``design.steps``) for
        any horizon, without the rollout's work memory (it holds copies of W).

        Returns
        -------
        (W, REC) : numpy.ndarray
            ``(nw, steps)`` and ``(7 m, steps)``, as from the rollout.
        """
        nw = self.functions["step"].inputs[0][1]
        nrec = self.functions["step"].outputs[1][1]
        N = self.build.functions["rollout"].outputs[0][2] if steps is None else int(steps)
        if N < 1:
            raise ValueError(f"steps must be >= 1, got {N}")
        w = np.ascontiguousarray(np.asarray(w0, dtype=np.float64).reshape(-1), dtype=self.dtype)
        if w.size != nw:
            raise ValueError(f"w0 must have {nw} entries, got {w.size}")
        W = np.empty((nw, N), dtype=self.dtype, order="F")
        R = np.empty((nrec, N), dtype=self.dtype, order="F")
        with self._run_lock, self.functions["step"]._lock:
            rc = self._run(w.ctypes.data, float(k0), N, W.ctypes.data, R.ctypes.data)
        if rc != 0:
            raise CodegenError(f"{self.build.prefix}_run returned {rc}")
        return W.astype(np.float64, order="F"), R.astype(np.float64, order="F")

    def __getitem__(self, role: str) -> CFunction:
        return self.functions[role]


def _library_hash(build: Build) -> str:
    """The SHA-256 a build's library must have to be loaded: the one this process built,
    else the manifest's, if this user's private cache records building it."""
    lib = str(build.library)
    if lib in _BUILT:
        return _BUILT[lib]
    meta = (build.manifest.get("files") or {}).get(build.manifest.get("library") or "", {})
    sha = str(meta.get("sha256", "")) if isinstance(meta, dict) else ""
    if not _trusted(sha):
        raise CodegenError(f"refusing to load {lib!r}: it was not built by this process and "
                           f"its hash is not among the libraries this user built (private "
                           f"cache {str(cache_root())!r}); rebuild it with --force")
    return sha


_LOADED: dict[str, CLibrary] = {}
_LOAD_LOCK = threading.Lock()


def load_library(build: Build) -> CLibrary:
    """Load a compiled build (cached per library file; the file name carries a hash tag)."""
    if build.library is None:
        raise CodegenError(f"build {build.out_dir} was generated without compiling")
    key = str(Path(build.library).resolve())
    with _LOAD_LOCK:
        lib = _LOADED.get(key)
        if lib is None:
            lib = CLibrary(build)
            _LOADED[key] = lib
    return lib


def simulate_c(design: Design, build_dir: str | os.PathLike[str] | None = None, *,
               force: bool = False, cc: str = "gcc", cflags: tuple[str, ...] | None = None,
               real: str | None = None, mode: str | None = None) -> SimulationResult:
    """Simulate the closed loop with the compiled C rollout.

    Generates and compiles (or reuses) the build in ``build_dir`` (default
    ``fsmc_build/<design name>``), loads it and runs
    :func:`fsmc_sym.model.loop.simulate` with the C rollout, so the result is the same
    object as the VM backend's (``backend = "c"``), truncated at divergence in
    the same way. ``real`` and ``mode`` override the design's ``[codegen]``
    (a float build computes in float32; its results are returned as float64).
    """
    out = default_build_dir(design) if build_dir is None else Path(build_dir)
    build = generate(design, out, compile=True, force=force, cc=cc, cflags=cflags, real=real,
                     mode=mode)
    lib = load_library(build)
    res = simulate(design, rollout=lib.rollout, backend="c")
    res.metadata.update({"build_dir": str(build.out_dir), "library": str(build.library),
                         "design_hash": build.design_hash, "reused_build": build.reused,
                         "graph": build.graph, "real": build.real, "mode": build.mode})
    return res


def run_target_demo(build: Build, timeout: float = 600.0) -> subprocess.CompletedProcess:
    """Run the demo ELF of a cross build on the target's emulator (``make qemu``).

    Returns
    -------
    subprocess.CompletedProcess
        ``stdout`` is the CSV (as printed by the host demo of the same
        precision), ``stderr`` the demo's messages, ``returncode`` its exit code.

    Raises
    ------
    TargetError
        Not a cross build, no demo, or the emulator is missing (the message
        names the Debian package) or does not finish within ``timeout`` seconds.
    """
    tgt = get_target(build.target) if isinstance(build.target, str) else build.target
    if not tgt.cross or build.demo is None or not build.demo.is_file():
        raise TargetError(f"build {build.out_dir} has no demo ELF for an emulated target "
                          f"(target {build.target!r}, compiled: {build.compiled})")
    _check_demo_built_here(build.demo)
    return _xbuild.run_demo(tgt, build.demo, timeout=timeout)


def _check_demo_built_here(elf: Path) -> None:
    """Run only an ELF this process built, or one whose hash this user's private cache
    records building: the emulator gives the program access to the host's files
    (semihosting), so a planted ELF in a reused build folder must never run."""
    try:
        sha = _sha_file(elf)
    except OSError as exc:
        raise TargetError(f"cannot read the demo ELF {str(elf)!r}: {exc}") from None
    if _BUILT.get(str(elf)) == sha or _trusted(sha):
        return
    raise TargetError(f"refusing to run {str(elf)!r}: it was not built by this process and "
                      f"its hash is not among the programs this user built (private cache "
                      f"{str(cache_root())!r}; a `make` in the folder relinks it); rebuild it "
                      f"with --force")

