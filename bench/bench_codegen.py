#!/usr/bin/env python
"""Benchmark of the generated C code (a script, not a timed test).

Measures in one run, on the same designs, the per-step time of

* a plain numpy loop of the same equations, written here from equations.md:
  plant (1), reference model (2), sliding variables (3)-(7), fuzzy basis (10) as a
  Kronecker product, control law (15) and adaptive law (17) (the substeps in the
  closed form the symbolic core also uses);
* the CasADi virtual-machine rollout (:func:`fsmc_sym.model.loop.closed_loop_rollout`);
* the compiled C: the generated rollout called through ctypes, the C step loop
  ``<prefix>_run`` over 100000 steps through ctypes, and the standalone demo's
  ``--bench`` mode (no Python at all);

and, for n = 4, 6, 8 fuzzy inputs (examples/chain_n*.toml), the generated code size,
generation and compile time and the per-step time with SX and MX graphs. Medians over
repeats. Prints a markdown table and writes it to bench/results.md (atomically).

Usage::

    python bench/bench_codegen.py [--repeats R] [--quick] [--with-sx-n8] [--memory]

``--memory`` runs only the code-generation time and memory table (n = 4 .. 10, one fresh
process per build, issue 21), written to its own section of bench/results.md.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import casadi as ca
import numpy as np

import fsmc_sym
from fsmc_sym.base._io import atomic_write_text
from fsmc_sym.codegen import generator as cg
from fsmc_sym.model.controller import adaptive_layout

BENCH = Path(__file__).resolve().parent
REPO = BENCH.parent


# ---------------------------------------------------------------------------
# Code generation in bounded memory (issue 21 item 2): one fresh process per build
# ---------------------------------------------------------------------------

#: Child process: generate the C of one design (no compiler run) and report the time of
#: code generation, the process's CPU time and its peak memory. ``mapaccum`` instead
#: generates the C of the N-step CasADi mapaccum rollout alone (how the rollout was
#: generated before issue 21), for comparison.
_GEN_CHILD = r"""
import json, resource, sys, tempfile, time
import casadi as ca
import fsmc_sym
from fsmc_sym.codegen import generator as cg
d = fsmc_sym.load_design(sys.argv[1])
t = time.perf_counter()
with tempfile.TemporaryDirectory() as tmp:
    if sys.argv[2] == "mapaccum":
        step = cg._cse(cg._densify(fsmc_sym.closed_loop_step(d)))
        cgen = ca.CodeGenerator("roll", {"with_header": False})
        cgen.add(cg._densify(fsmc_sym.closed_loop_rollout(d, d.steps, step=step)))
        cgen.generate(tmp + "/")
        gen = time.perf_counter() - t
    else:
        gen = cg.generate(d, tmp, compile=False, force=True).generate_time_s
ru = resource.getrusage(resource.RUSAGE_SELF)
print(json.dumps({"generate_s": gen, "process_cpu_s": ru.ru_utime + ru.ru_stime,
                  "rss_mb": ru.ru_maxrss / 1024}))
"""

#: Designs of the memory table (n = 4, 6, 8 examples and the n = 10 bench design) and the
#: targets of issue 21 (seconds, MB) where it sets one.
_GEN_DESIGNS = (("examples/chain_n4.toml", None), ("examples/chain_n6.toml", None),
                ("examples/chain_n8.toml", (1.0, 200)),
                ("bench/designs/chain_n10.toml", (5.0, 400)))


def _gen_child(rel: str, how: str) -> dict[str, float]:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(REPO), *filter(None, [os.environ.get("PYTHONPATH")])]))
    out = subprocess.run([sys.executable, "-c", _GEN_CHILD, str(REPO / rel), how],
                         capture_output=True, text=True, check=True, timeout=3600, env=env)
    return json.loads(out.stdout.strip().splitlines()[-1])


def codegen_memory(with_mapaccum: bool = True) -> str:
    """Markdown: generation time and peak memory per design, each in a fresh process."""
    rows, tgt = [], []
    for rel, target in _GEN_DESIGNS:
        d = fsmc_sym.load_design(REPO / rel)
        print(f"[mem] {d.name}", file=sys.stderr)
        r = _gen_child(rel, "generate")
        rules = f"{d.m} x {d.subsystems[0].fuzzy.n_rules}"
        rows.append([f"`{rel}`", str(d.n), rules, str(d.steps), "C loop over the step",
                     f"{r['generate_s']:.2f}", f"{r['process_cpu_s']:.2f}", f"{r['rss_mb']:.0f}"])
        if with_mapaccum and d.n == 8:
            a = _gen_child(rel, "mapaccum")
            rows.append([f"`{rel}`", str(d.n), rules, str(d.steps),
                         "CasADi mapaccum of N steps, alone (before issue 21)",
                         f"{a['generate_s']:.2f}", f"{a['process_cpu_s']:.2f}",
                         f"{a['rss_mb']:.0f}"])
        if target:
            ok = r["generate_s"] <= target[0] and r["rss_mb"] <= target[1]
            tgt.append([f"n = {d.n} code generation <= {target[0]:g} s and {target[1]} MB",
                        f"{r['generate_s']:.2f} s (CPU of the whole process "
                        f"{r['process_cpu_s']:.2f} s), {r['rss_mb']:.0f} MB",
                        "PASS" if ok else "FAIL"])
    return "\n".join([
        "## Code generation in bounded memory (bench/bench_codegen.py --memory)", "",
        f"Machine: {_machine()}. Each build in a fresh process (`fsmc_sym.codegen.generate`, "
        "compile=False): generate s is the wall time of building the CasADi graphs and writing "
        "the C (`Build.generate_time_s`); process CPU s includes the imports; peak MB is the "
        "process's max RSS. On a shared machine the wall times include waiting for a core.", "",
        _table(["target", "measured", "verdict"], tgt), "",
        _table(["design", "n", "m x rules", "N", "rollout", "generate s", "process CPU s",
                "peak MB"], rows), ""])


# ---------------------------------------------------------------------------
# The plain numpy loop
# ---------------------------------------------------------------------------

def _ref_value(sig: fsmc_sym.ReferenceSignal, k: float, Ts: float) -> float:
    t = k * Ts
    if sig.kind == "constant":
        return sig.value
    if sig.kind == "step":
        return sig.offset + sig.amplitude * (1.0 if t >= sig.start else 0.0)
    if sig.kind == "sine":
        return sig.amplitude * np.sin(sig.omega * t + sig.phase) + sig.offset
    if sig.kind == "cosine":
        return sig.amplitude * np.cos(sig.omega * t + sig.phase) + sig.offset
    return float(ca.DM(sig.expr(ca.DM(k), Ts)))


def _plant_numpy(design: fsmc_sym.Design) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """The new outputs y_{i,k+r_i} = f_i + d_i of the built-in plants (1)."""
    name, opts = design.plant_spec.name, dict(design.plant.options)
    if name == "chain":
        m, r, c = opts["subsystems"], opts["order"], opts["coupling"]

        def chain(x: np.ndarray, u: np.ndarray) -> np.ndarray:
            o = np.arange(m) * r
            prev = np.roll(o, 1)
            return (0.5 * np.tanh(x[o + r - 1]) + c * np.sin(x[prev])
                    + (1 + 0.25 / (1 + x[o] ** 2)) * u + 0.05 * np.cos(x[o]))
        return chain
    if name == "paper_numerical":
        cube = opts["root"] == "cube"

        def paper(x: np.ndarray, u: np.ndarray) -> np.ndarray:
            R = x[3] ** 3 if cube else np.cbrt(x[3])
            return np.array([x[1] ** 2 + (1.1 + 0.3 * np.cos(2 * x[2])) * u[0],
                             x[2] + x[1] + R + 1.3 * u[1] + 0.3 * np.cos(4 * np.pi * x[0])])
        return paper
    raise NotImplementedError(f"no numpy model of plant {name!r} in the benchmark")


def numpy_step(design: fsmc_sym.Design) -> Callable[[np.ndarray, float], tuple]:
    """``step(w, k) -> (w_next, rec)`` in plain numpy (equations.md sections 1-7)."""
    n, m = design.n, design.m
    offs = np.array(design.plant.offsets)
    rs = design.plant.r
    plant = _plant_numpy(design)
    layout = adaptive_layout(design)
    subs = design.subsystems
    centers = np.array([-1.0, 0.0, 1.0])

    def basis(x: np.ndarray, fz) -> np.ndarray:
        phi, sig = np.asarray(fz.phi), np.asarray(fz.sigma)
        if fz.membership == "gaussian":
            g = -0.5 * ((x[:, None] - centers * phi[:, None]) / sig[:, None]) ** 2
            mu = np.exp(g - g.max(axis=1, keepdims=True))   # the ratio (10) without underflow
            q = mu / mu.sum(axis=1, keepdims=True)
        else:
            a = x / phi
            q = np.stack([np.clip(-a, 0, 1), 1 - np.clip(np.abs(a), 0, 1), np.clip(a, 0, 1)], 1)
        p = q[0]
        for j in range(1, n):
            p = np.kron(p, q[j])          # input 1 varies slowest
        return p

    def step(w: np.ndarray, k: float) -> tuple[np.ndarray, np.ndarray]:
        x, xr, z = w[:n], w[n:2 * n], w[2 * n:]
        cache: dict = {}
        u = np.empty(m)
        S = np.empty(m)
        ybn = np.empty(m)
        gh = np.empty(m)
        thn = np.empty(m)
        z_next = np.empty_like(z)
        for i, (s, (off, M)) in enumerate(zip(subs, layout, strict=True)):
            fz = s.fuzzy
            key = (fz.membership, fz.phi, fz.sigma)
            if key not in cache:
                cache[key] = basis(x, fz)
            p = cache[key]
            o, r = offs[i], rs[i]
            e = x[o:o + r] - xr[o:o + r]
            S[i] = float(np.dot(s.C, e))
            ybn[i] = _ref_value(s.reference, k, design.Ts) - float(np.dot(s.a, xr[o:o + r]))
            sw = np.sign(S[i]) if s.switching == "sign" else \
                np.clip(S[i] / s.boundary_layer, -1, 1)
            ghat, theta = z[off], z[off + 1:off + 1 + M]
            u[i] = ybn[i] / s.bbar - ghat - (s.eps_h + (s.k1 + s.k2 * s.bbar) * abs(S[i])) * sw
            ginv = s.ginv
            gp = ginv @ p if np.ndim(ginv) == 2 else ginv * p
            wgt = float(p @ gp)
            sb = S[i] * s.bbar
            q, dq, drive = float(theta @ p), s.beta * sb * wgt, (s.alpha + s.beta * wgt) * sb
            g = ghat
            for j in range(fz.substeps):
                g = g - (1 - s.beta) * (g - (q + j * dq)) + drive
            z_next[off] = g
            z_next[off + 1:off + 1 + M] = theta + fz.substeps * (s.beta * sb) * gp
            gh[i], thn[i] = ghat, np.linalg.norm(theta)
        new = plant(x, u)
        x_next, xr_next = np.empty(n), np.empty(n)
        for i, (o, r) in enumerate(zip(offs, rs, strict=True)):
            x_next[o:o + r - 1], x_next[o + r - 1] = x[o + 1:o + r], new[i]
            xr_next[o:o + r - 1], xr_next[o + r - 1] = xr[o + 1:o + r], ybn[i]
        y, yb = x[offs], xr[offs]
        rec = np.concatenate([y, yb, y - yb, S, u, gh, thn])
        return np.concatenate([x_next, xr_next, z_next]), rec

    return step


def numpy_rollout(design: fsmc_sym.Design, steps: int) -> tuple[np.ndarray, np.ndarray]:
    step = numpy_step(design)
    w = fsmc_sym.initial_state(design)
    W, R = [], []
    for k in range(steps):
        w, rec = step(w, float(k))
        W.append(w)
        R.append(rec)
    return np.array(W).T, np.array(R).T


# ---------------------------------------------------------------------------
# Timers (medians)
# ---------------------------------------------------------------------------

def _median_time(fn: Callable[[], object], repeats: int) -> float:
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def time_numpy(design: fsmc_sym.Design, steps: int, repeats: int) -> float:
    """µs per step of the numpy loop; checked against the VM first."""
    _, R = numpy_rollout(design, steps)
    Wv, Rv = (np.asarray(v) for v in fsmc_sym.closed_loop_rollout(design, steps)(
        fsmc_sym.initial_state(design), 0.0))
    kf = min(_finite_steps(Wv, Rv), steps)
    nr = Rv.shape[0]  # the numpy record also carries |Theta| (computed after the VM rollout)
    if kf and not np.allclose(R[:nr, :kf], Rv[:, :kf], rtol=1e-8, atol=1e-10):
        raise RuntimeError(f"{design.name}: the numpy loop disagrees with the VM")
    return 1e6 * _median_time(lambda: numpy_rollout(design, steps), repeats) / steps


def _finite_steps(W: np.ndarray, R: np.ndarray) -> int:
    ok = np.all(np.isfinite(W), 0) & np.all(np.isfinite(R), 0) & np.all(np.abs(R) < 1e8, 0)
    bad = np.flatnonzero(~ok)
    return int(bad[0]) if bad.size else W.shape[1]


def time_vm(design: fsmc_sym.Design, steps: int, repeats: int) -> float:
    F = fsmc_sym.closed_loop_rollout(design, steps)
    w0 = fsmc_sym.initial_state(design)
    return 1e6 * _median_time(lambda: [np.asarray(v) for v in F(w0, 0.0)], repeats) / steps


def time_c_rollout(lib: cg.CLibrary, design: fsmc_sym.Design, repeats: int) -> float:
    w0 = fsmc_sym.initial_state(design)
    return 1e6 * _median_time(lambda: lib.rollout(w0, 0.0), repeats) / design.steps


def time_c_run(lib: cg.CLibrary, design: fsmc_sym.Design, steps: int, repeats: int) -> float:
    w0 = fsmc_sym.initial_state(design)
    return 1e6 * _median_time(lambda: lib.run(w0, 0.0, steps), repeats) / steps


#: Fastest run of each ``time_demo`` call, by build folder (shown next to the median).
DEMO_MIN: dict[str, float] = {}


def time_demo(build: cg.Build, steps: int, repeat: int, repeats: int) -> float:
    """µs per step of ``fsmc_demo --bench`` (median over ``2 repeats - 1`` runs).

    The demo is cheap to run, so it gets more runs than the other timings; the
    fastest run is kept in :data:`DEMO_MIN` (other processes share the 2 cores).
    """
    vals = []
    for _ in range(2 * repeats - 1):
        out = subprocess.run([str(build.demo), "--bench", "--steps", str(steps), "--repeat",
                              str(repeat)], capture_output=True, text=True, check=True)
        fields = dict(kv.split("=") for kv in out.stdout.split())
        vals.append(float(fields["ns_per_step"]) / 1000.0)
    DEMO_MIN[str(build.out_dir)] = min(vals)
    return statistics.median(vals)


def _with_min(build: cg.Build, median: float) -> str:
    return f"{_us(median)} (min {_us(DEMO_MIN[str(build.out_dir)])})"


# ---------------------------------------------------------------------------
# Formatting
# ---------------------------------------------------------------------------

def _us(v: float | None) -> str:
    if v is None:
        return "--"
    return f"{v:.3g}" if v < 100 else f"{v:.0f}"


def _table(head: list[str], rows: list[list[str]]) -> str:
    out = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


def _machine() -> str:
    import os

    from _machine import cpu_model, gcc_version  # bench/_machine.py, shared with bench_embedded

    cpu = cpu_model(platform.processor() or "cpu")
    return (f"{cpu}, {os.cpu_count()} cores; {gcc_version()}; "
            f"CasADi {ca.__version__}; numpy {np.__version__}; Python "
            f"{platform.python_version()}")


# ---------------------------------------------------------------------------
# Main
# ---------------------------------------------------------------------------

@dataclass
class _Bench:
    """What every stage of :func:`main` shares: the build folder and the number of repeats."""

    work: Path
    rep: int
    quick: bool
    with_sx_n8: bool

    @staticmethod
    def load(rel: str) -> fsmc_sym.Design:
        return fsmc_sym.load_design(REPO / rel)

    def build(self, design: fsmc_sym.Design, tag: str, **kw) -> tuple[cg.Build, cg.CLibrary]:
        b = cg.generate(design, self.work / tag, force=True, **kw)
        return b, cg.load_library(b)


@dataclass
class _Section:
    """One table of the benchmark and the measurements later tables refer to."""

    table: str
    data: dict = field(default_factory=dict)


#: Steps of the long runs (C `_run`, the demo, the VM on the bounded design).
LONG = 100_000


def _per_step_section(bench: _Bench) -> _Section:
    """Table 1: per-step time of numpy, VM, C rollout, C `_run` and the demo on the same designs.

    ``data`` holds the measurements by design name and the design ``numerical_bounded``
    under the key ``"nb"``.
    """
    nb = bench.load("bench/designs/numerical_bounded.toml")
    paper = bench.load("examples/paper_numerical.toml").with_steps(7)  # diverges at step 8
    rows1, results = [], {}
    rep = bench.rep
    for label, design, np_steps, demo_steps, demo_rep in (
            ("numerical_bounded (paper structure, bounded; see note 1)", nb, 200, LONG, 1),
            ("paper_numerical, exact paper design, first 7 steps (note 2)", paper, 7, 7, 15000),
            ("chain_n4", bench.load("examples/chain_n4.toml"), 200, LONG, 1),
            ("chain_n6", bench.load("examples/chain_n6.toml"), 50, 20_000, 1),
            ("chain_n8", bench.load("examples/chain_n8.toml"), 10, 2_000, 1)):
        print(f"[1] {design.name}", file=sys.stderr)
        b, lib = bench.build(design, f"s1_{design.name}")
        r = {"numpy": time_numpy(design, min(np_steps, design.steps), max(1, rep // 2)),
             "vm": time_vm(design, design.steps, rep),
             "c_rollout": time_c_rollout(lib, design, rep),
             "c_demo": time_demo(b, demo_steps, demo_rep, rep),
             "graph": b.graph, "rules": design.subsystems[0].fuzzy.n_rules, "m": design.m}
        r["c_demo_min"] = DEMO_MIN[str(b.out_dir)]
        if design.n <= 4 and design.name != "paper_numerical":
            r["c_run_long"] = time_c_run(lib, design, LONG, rep)
            if not bench.quick and design is nb:
                r["vm_long"] = time_vm(design, LONG, 1)
        results[design.name] = r
        rows1.append([label, f"{r['m']} x {r['rules']}", r["graph"].upper(), _us(r["numpy"]),
                      _us(r["vm"]), f"{_us(r['c_rollout'])} (N={design.steps})",
                      _us(r.get("c_run_long")), _with_min(b, r["c_demo"]),
                      f"{r['vm'] / r['c_demo']:.0f}x"])
    tab1 = _table(["design", "m x rules", "graph", "numpy loop", "CasADi VM rollout (N steps)",
                   "C rollout via ctypes", "C `_run` via ctypes, 1e5 steps",
                   "C step loop (demo --bench)", "VM / C step loop"], rows1)
    return _Section(tab1, {**results, "nb": nb})


def _scaling_section(bench: _Bench) -> _Section:
    """Table 2: scaling n = 4, 6, 8 with SX and MX; ``data`` by ``(n, graph)``."""
    rows2, scal = [], {}
    rep = bench.rep
    for n in (4, 6, 8):
        base = bench.load(f"examples/chain_n{n}.toml")
        for graph in ("sx", "mx"):
            if n == 8 and graph == "sx" and not bench.with_sx_n8:
                rows2.append([f"chain_n{n}", f"{3 ** n}", "SX", "not built", "--",
                              "> 600 (note 3)", "--", "--", "--"])
                continue
            print(f"[2] n={n} {graph}", file=sys.stderr)
            d = replace(base, codegen=replace(base.codegen, graph=graph))
            b, lib = bench.build(d, f"s2_{n}_{graph}")
            steps = {4: LONG, 6: 20_000, 8: 2_000}[n]
            c_us = time_demo(b, steps, 1, rep)
            vm_us = time_vm(d, d.steps, max(1, rep // 2))
            W, R = (np.asarray(v) for v in fsmc_sym.closed_loop_rollout(d)(
                fsmc_sym.initial_state(d), 0.0))
            Wc, Rc = lib.rollout(fsmc_sym.initial_state(d), 0.0)
            same = np.array_equal(W, Wc, equal_nan=True) and np.array_equal(R, Rc, equal_nan=True)
            scal[(n, graph)] = {"bytes": b.code_bytes, "gen": b.generate_time_s,
                                "cc": b.compile_time_s, "c": c_us, "vm": vm_us, "same": same}
            rows2.append([f"chain_n{n}", f"{3 ** n}", graph.upper(), f"{b.code_bytes / 1024:.0f}",
                          f"{b.generate_time_s:.2f}", f"{b.compile_time_s:.2f}", _with_min(b, c_us),
                          _us(vm_us), "yes" if same else "NO"])
    tab2 = _table(["design", "rules/subsystem", "graph", "C code KiB", "generate s",
                   "compile s (gcc -O2, 2 jobs)", "C step µs (demo)", "VM step µs (rollout)",
                   "C == VM bitwise"], rows2)
    return _Section(tab2, scal)


def _crossover_section(bench: _Bench) -> _Section:
    """Table 2b: SX/MX crossover on a chain plant of order 1 with m = n subsystems."""
    sys.path.insert(0, str(REPO / "tests"))
    from conftest import make_small_design_dict

    rows2b = []
    for n in (3, 4, 5):
        raw = make_small_design_dict(order=1, steps=50)
        raw["plant"]["options"]["subsystems"] = n
        raw["subsystems"] = [copy.deepcopy(raw["subsystems"][i % 2]) for i in range(n)]
        raw["simulation"]["x0"] = [0.2] * n
        row = [f"chain order 1, m = n = {n}", f"{3 ** n}"]
        for graph in ("sx", "mx"):
            print(f"[2b] n={n} {graph}", file=sys.stderr)
            raw["codegen"]["graph"] = graph
            raw["name"] = f"xover_{n}_{graph}"
            d = fsmc_sym.design_from_dict(raw)
            b, _ = bench.build(d, f"s2b_{n}_{graph}")
            row += [_us(time_demo(b, max(2000, 2_000_000 // 3 ** n), 1, bench.rep)),
                    f"{b.compile_time_s:.2f}", f"{b.code_bytes / 1024:.0f}"]
        rows2b.append(row)
    return _Section(_table(["design", "rules/subsystem", "SX step µs", "SX compile s", "SX KiB",
                            "MX step µs", "MX compile s", "MX KiB"], rows2b))


def _n8_section(bench: _Bench) -> _Section:
    """Table 3: what the 50 µs target needs at n = 8; ``data`` by build variant label."""
    print("[3] n=8 variants", file=sys.stderr)
    d8 = bench.load("examples/chain_n8.toml")
    O3 = ("-std=c99", "-O3", "-fPIC", "-ffp-contract=off", "-Wall", "-Wextra")
    rows3 = []
    W8, R8 = (np.asarray(v) for v in fsmc_sym.closed_loop_rollout(d8)(
        fsmc_sym.initial_state(d8), 0.0))
    var = {}
    for label, kw in (("default: serial dot, -O2", {}), ("serial dot, -O3", {"cflags": O3}),
                      ("blocked_dot=True, -O2", {"blocked_dot": True}),
                      ("blocked_dot=True, -O3", {"blocked_dot": True, "cflags": O3})):
        b, lib = bench.build(d8, "s3_" + "".join(c for c in label if c.isalnum()), **kw)
        c_us = time_demo(b, 2000, 1, bench.rep)
        Wc, Rc = lib.rollout(fsmc_sym.initial_state(d8), 0.0)
        rel = float(np.max(np.abs(Rc - R8) / np.maximum(np.abs(R8), 1e-300)))
        var[label] = c_us
        rows3.append([label, _with_min(b, c_us), f"{b.compile_time_s:.2f}",
                      "bitwise" if np.array_equal(Rc, R8) and np.array_equal(Wc, W8)
                      else f"max rel diff {rel:.1e}"])
    return _Section(_table(["chain_n8 (MX) build", "C step µs (demo)", "compile s", "vs VM"],
                           rows3), var)


def _targets_table(per_step: _Section, scaling: _Section, n8: _Section) -> str:
    """The targets: numerical example step time and speed-up, n = 8 compile and step time."""
    r_nb, nb = per_step.data["numerical_bounded"], per_step.data["nb"]
    s8 = scaling.data[(8, "mx")]
    var = n8.data
    c_nb = r_nb["c_demo"]
    tgt = [
        ["numerical example (2 x 81 rules) C step <= 0.5 µs", f"{_us(c_nb)} µs (step loop, "
         f"median; fastest run {_us(r_nb['c_demo_min'])} µs); "
         f"{_us(r_nb.get('c_run_long'))} µs (`_run`, 1e5 steps via ctypes); "
         f"{_us(r_nb['c_rollout'])} µs (generated rollout, N={nb.steps})",
         "PASS" if c_nb <= 0.5 else "FAIL"],
        ["... and >= 10x faster than the VM rollout",
         f"VM {_us(r_nb['vm'])} µs/step (N={nb.steps})"
         + (f", {_us(r_nb['vm_long'])} µs/step (N=1e5)" if "vm_long" in r_nb else "")
         + f" -> {r_nb['vm'] / c_nb:.0f}x (step loop), "
         f"{r_nb['vm'] / r_nb['c_rollout']:.0f}x (generated rollout)",
         "PASS" if r_nb["vm"] / c_nb >= 10 else "FAIL"],
        ["n = 8 (6561 rules) compiles in <= 30 s", f"{s8['cc']:.2f} s (MX, auto)",
         "PASS" if s8["cc"] <= 30 else "FAIL"],
        ["n = 8 steps in <= 50 µs", f"{_us(s8['c'])} µs (default, bitwise = VM); "
         f"{_us(var['blocked_dot=True, -O2'])} µs with blocked_dot",
         "PASS" if s8["c"] <= 50 else "FAIL (default); "
         + ("PASS with blocked_dot" if var["blocked_dot=True, -O2"] <= 50 else "FAIL")],
    ]
    return _table(["target", "measured", "verdict"], tgt)


def _notes(rep: int) -> str:
    """The notes under the tables (``rep`` repeats per timing)."""
    return f"""Notes

1. `bench/designs/numerical_bounded.toml`: the paper's numerical example (Sec. 5.1) diverges
   under the faithful implementation, and its plant cannot be kept bounded by any gains of this
   controller that we found: subsystem 2 linearizes to y_(k+2) = y_k + 1.3 u (poles +1, -1);
   with the paper's S_2 = 0.05 e_k + e_(k+1), u = -K S leaves a root below -1 for every K > 0,
   and random searches over about 6800 gain sets (also varying G, the cube reading and C_2)
   found no bounded run. The timing design therefore keeps the paper's controller STRUCTURE -- 2
   subsystems of relative degree 2, 4 fuzzy inputs, 81 rules each, Gaussian sets, 10 DFLS
   substeps, the paper's C_i, a_i, Ts and x0 -- on the bounded `chain` plant, with small gains.
2. The exact paper design (`examples/paper_numerical.toml`), timed on its first 7 steps (it
   diverges at step 8) repeated from w_0 in the demo (15000 runs), the VM and ctypes on a 7-step
   rollout: per-call overheads dominate those two.
3. SX code for n = 8 (272 663 SX instructions in the step) took 777 s in gcc -O2 for the step
   function alone when measured during development (not rebuilt here; `--with-sx-n8`).
4. Times are medians over {rep} repeats ({2 * rep - 1} for the demo, with its fastest run in
   parentheses: other processes share the 2 cores), µs per closed-loop step. "C step loop" is the
   standalone `fsmc_demo --bench` (C calling `<prefix>_step` in a loop, no Python);
   "C `_run`" the same loop (`<prefix>_run`) called once from Python for 100000 steps, writing
   W and REC; "C rollout" the generated `<prefix>_rollout` (N = design steps; since issue 21
   a C loop over the generated step, called through the CasADi C API). The numpy
   loop is checked against the VM before it is timed. Default flags: {' '.join(cg.DEFAULT_CFLAGS)}.
5. `blocked_dot=True` (opt-in, `fsmc_sym.codegen.generator.generate`) replaces CasADi's serial dot
   product -- a latency-bound chain of 6561 dependent additions; at n = 8 one per subsystem and
   step remains (Theta' p: p'G^-1 p comes from the Kronecker factors for a scalar G, and |Theta|
   is computed from the states after the rollout) -- by 4 partial sums: results then differ
   from the VM by rounding (shown in table 3).
"""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5, help="repeats per timing (median)")
    ap.add_argument("--quick", action="store_true", help="fewer repeats, skip the long VM run")
    ap.add_argument("--with-sx-n8", action="store_true",
                    help="also build n = 8 with SX graphs (gcc takes many minutes)")
    ap.add_argument("--out", default=str(BENCH / "results.md"), help="markdown output file")
    ap.add_argument("--memory", action="store_true",
                    help="only the code-generation time and memory table (section "
                         "codegen_memory of --out)")
    args = ap.parse_args(argv)
    from _sections import keep_sections, write_section  # the sections of results.md

    mem = codegen_memory()
    print(mem)
    write_section(args.out, "codegen_memory", mem)
    if args.memory:
        return 0
    rep = 3 if args.quick else max(1, args.repeats)
    work = Path(tempfile.mkdtemp(prefix="fsmc_bench_"))
    print(f"building in {work}", file=sys.stderr)
    t_start = time.perf_counter()
    bench = _Bench(work, rep, args.quick, args.with_sx_n8)
    per_step = _per_step_section(bench)
    scaling = _scaling_section(bench)
    crossover = _crossover_section(bench)
    n8 = _n8_section(bench)
    tab4 = _targets_table(per_step, scaling, n8)
    elapsed = time.perf_counter() - t_start
    md = (f"# fsmc_sym code generation benchmark\n\nMachine: {_machine()}.\n"
          f"Run time of this benchmark: {elapsed:.0f} s.\n\n"
          f"## Targets\n\n{tab4}\n\n"
          f"## Per-step time on the same designs (µs per closed-loop step)\n\n"
          f"{per_step.table}\n\n"
          f"## Scaling in the rule base (n fuzzy inputs, 3^n rules per subsystem)\n\n"
          f"{scaling.table}\n\n"
          f"SX/MX crossover (the core's graph='auto' picks SX up to 81 rules):\n\n"
          f"{crossover.table}\n\n"
          f"## n = 8: the 50 µs target\n\n{n8.table}\n\n{_notes(rep)}")
    print(md)
    atomic_write_text(args.out, keep_sections(args.out, md))
    print(f"wrote {args.out}", file=sys.stderr)
    from _results import FIELDS, table_rows, write_results

    write_results("codegen", [[r[k] for k in FIELDS] for r in table_rows(tab4, FIELDS)],
                  beside=args.out)
    import shutil

    shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
