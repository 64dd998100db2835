"""Embedded benchmark of fsmc_sym.codegen: fast mode, float32, Cortex-M4F footprint and QEMU.

Measures, in one run (CPU time of the timing process, medians of interleaved rounds;
the machine is shared, so the fastest round is printed too):

1. side by side in one binary per design (``bench/handwritten/bench_side.c``, interleaved
   rounds), at n = 6, 8 and 10 (chain_n6, chain_n8, bench/designs/chain_n10: 3 x 729,
   4 x 6,561 and 5 x 59,049 rules): the hand-written C of the same step
   (``bench/handwritten/chain_controller.c``: Kronecker basis, closed-form substeps,
   partial sums, one fused pass) vs the default (bitwise = VM) build, both at -O2, and
   vs the fast build, both at -O3; targets default <= 1.3 x and fast <= 1.1 x
   hand-written; the fraction of the memory-streaming floor (a memcpy of all Theta_i,
   one read and one write of each entry, timed in the same binary); the default build's
   output is compared with the CasADi VM bit for bit;
2. the paper's numerical controller (examples/paper_numerical.toml, 2 x 81 rules)
   step on the host, double/float, bitwise/fast; target <= 0.3 us;
3. n = 10 (bench/designs/chain_n10.toml: chain, 5 subsystems of order 2, 59,049 rules
   per subsystem, inside the limits since issue 21): generate + compile time (target
   <= 60 s) and the controller / closed-loop step time;
4. the Cortex-M4F footprint (flash, RAM, stack of the controller object) of the
   paper's numerical controller and the chain designs, float and double (target for
   the paper's controller in float: <= 32 KiB flash, <= 4 KiB RAM), and the QEMU run of
   the demo against the host CSV.

Writes its own section of bench/results.md between the markers
``<!-- bench_embedded:begin -->`` / ``<!-- bench_embedded:end -->`` (other sections
are kept). Usage::

    python bench/bench_embedded.py [--rounds 9] [--skip-n10] [--out bench/results.md]
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH))
sys.path.insert(0, str(BENCH.parent))

from _machine import cpu_model, gcc_version  # noqa: E402
from _sections import write_section  # noqa: E402

import fsmc_sym  # noqa: E402
from fsmc_sym.codegen import generator as cg  # noqa: E402

ROOT = BENCH.parent
HAND = BENCH / "handwritten"
SECTION = "bench_embedded"


def _c_array(vals) -> str:
    return "{" + ", ".join(repr(float(v)) for v in vals) + "}"


def hand_params(design: fsmc_sym.Design) -> str:
    """``hand_params.h`` of a chain design with one shared fuzzy basis and scalar G."""
    subs = design.subsystems
    fz = subs[0].fuzzy
    if any(s.fuzzy != fz for s in subs) or fz.membership != "gaussian":
        raise SystemExit("hand-written controller: needs one shared Gaussian fuzzy basis")
    if any(np.ndim(s.G) != 0 and not np.allclose(s.G, s.G.flat[0] * np.eye(len(s.G)))
           for s in subs):
        raise SystemExit("hand-written controller: needs a scalar G")
    r = subs[0].r
    kinds = {"constant": 0, "step": 1, "sine": 2, "cosine": 3}

    def arr(name, vals):
        return f"static const double {name}[{len(vals)}] = {_c_array(vals)};"

    ginv = [float(np.asarray(s.ginv).reshape(-1)[0]) for s in subs]
    lines = [
        "/* hand_params.h -- written by bench/bench_embedded.py from design "
        f"{design.name!r} */",
        f"#define HM {design.m}", f"#define HR {r}", f"#define HN {design.n}",
        f"#define HRULES {fz.n_rules}", f"#define HT_TS {design.Ts!r}",
        f"#define HT_SUBSTEPS {fz.substeps}",
        arr("HT_PHI", fz.phi), arr("HT_SIGMA", fz.sigma),
        f"static const double HT_C[{design.m}][{r}] = {{"
        + ", ".join(_c_array(s.C) for s in subs) + "};",
        f"static const double HT_A[{design.m}][{r}] = {{"
        + ", ".join(_c_array(s.a) for s in subs) + "};",
        arr("HT_BBAR", [s.bbar for s in subs]), arr("HT_ALPHA", [s.alpha for s in subs]),
        arr("HT_BETA", [s.beta for s in subs]), arr("HT_GINV", ginv),
        arr("HT_EPS", [s.eps_h for s in subs]), arr("HT_K1", [s.k1 for s in subs]),
        arr("HT_K2", [s.k2 for s in subs]),
        arr("HT_BL", [s.boundary_layer if s.switching == "sat" else 1.0 for s in subs]),
        f"static const int HT_SAT[{design.m}] = {{"
        + ", ".join("1" if s.switching == "sat" else "0" for s in subs) + "};",
        f"static const int HT_REF_KIND[{design.m}] = {{"
        + ", ".join(str(kinds[s.reference.kind]) for s in subs) + "};",
        arr("HT_REF_VALUE", [s.reference.value for s in subs]),
        arr("HT_REF_AMP", [s.reference.amplitude for s in subs]),
        arr("HT_REF_OMEGA", [s.reference.omega for s in subs]),
        arr("HT_REF_PHASE", [s.reference.phase for s in subs]),
        arr("HT_REF_OFFSET", [s.reference.offset for s in subs]),
        arr("HT_REF_START", [s.reference.start for s in subs]),
    ]
    return "\n".join(lines) + "\n"


def build_driver(build: cg.Build, hand: bool, work: Path) -> Path:
    """Compile the timing driver with the generated sources (and the hand-written step)."""
    d = build.out_dir
    srcs = [str(d / build.files[r]) for r in ("controller_gen", "loop_gen", "api")]
    extra = []
    if hand:
        (work / "hand_params.h").write_text(hand_params(FSMC_DESIGNS[str(d)]))
        extra = [str(HAND / "chain_controller.c"), "-DWITH_HAND", f"-I{work}"]
    exe = work / f"drv_{d.name}"
    flags = [f for f in build.cflags if f != "-fPIC"]
    subprocess.run(["gcc", *flags, f"-I{d}", "-o", str(exe), str(HAND / "bench_controller.c"),
                    *srcs, *extra, "-lm"], check=True)
    return exe


def run_driver(exe: Path, reps: int, rounds: int) -> dict[str, float]:
    out = subprocess.run([str(exe), str(reps), str(rounds)], capture_output=True, text=True,
                         check=True, timeout=3600)
    return {k: float(v) for k, v in (kv.split("=") for kv in out.stdout.split())}


FSMC_DESIGNS: dict[str, fsmc_sym.Design] = {}


def gen(design, out: Path, **kw) -> cg.Build:
    b = cg.generate(design, out, **kw)
    FSMC_DESIGNS[str(b.out_dir)] = design
    return b


def _us(ns: float) -> str:
    return f"{ns / 1000:.3g}"


def _table(head, rows) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head),
            *("| " + " | ".join(map(str, r)) + " |" for r in rows)]


#: The side-by-side designs: (label, path) of the chain family at n = 6, 8, 10 (MX graphs).
SIDE_DESIGNS = (("examples/chain_n6.toml", 6), ("examples/chain_n8.toml", 8),
                ("bench/designs/chain_n10.toml", 10))
#: Targets of issue 21 item 1: default build / hand-written at -O2, fast / hand-written at -O3.
TARGET_BIT, TARGET_FAST = 1.3, 1.1
#: Side-by-side rounds per --rounds (each round: about 4 ms of CPU for every kernel in turn).
SIDE_ROUNDS_PER = 8


def _renamed(design: fsmc_sym.Design, prefix: str) -> fsmc_sym.Design:
    """The design with another C prefix (two builds linked into one binary)."""
    return replace(design, codegen=replace(design.codegen, prefix=prefix))


def _gcc_c(flags, src: Path, obj: Path, *extra: str) -> Path:
    subprocess.run(["gcc", *[f for f in flags if f != "-fPIC"], *extra, "-c", str(src), "-o",
                    str(obj)], check=True)
    return obj


def build_side(design: fsmc_sym.Design, work: Path) -> Path:
    """The side-by-side binary of ``bench/handwritten/bench_side.c`` for one design.

    The default (bitwise) build and the hand-written step are compiled with the default
    flags (-O2), the fast build and the hand-written step again with the fast flags
    (-O3); each object with its own flags, all linked into one program.
    """
    d = work / design.name
    d.mkdir(parents=True, exist_ok=True)
    objs = []
    builds = {}
    for tag, mode in (("bit", "bitwise"), ("fast", "fast")):
        b = gen(_renamed(design, tag), d / tag, mode=mode, compile=False)
        builds[tag] = b
        for role in ("controller_gen", "loop_gen", "api"):
            objs.append(_gcc_c(b.cflags, b.out_dir / b.files[role], d / f"{tag}_{role}.o",
                               f"-I{b.out_dir}"))
    (d / "hand_params.h").write_text(hand_params(design))
    for tag, name in (("bit", "hand_o2"), ("fast", "hand_o3")):
        objs.append(_gcc_c(builds[tag].cflags, HAND / "chain_controller.c", d / f"{name}.o",
                           f"-Dhand_controller={name}", f"-I{d}"))
    n, m, nz = design.n, design.m, len(fsmc_sym.initial_adaptive_state(design))
    defs = ["-DSIDE_BIT=bit_controller_eval", "-DSIDE_FAST=fast_controller_eval",
            f"-DSIDE_N={n}", f"-DSIDE_M={m}", f"-DSIDE_NZ={nz}",
            f"-DSIDE_THETA={sum(s.fuzzy.n_rules for s in design.subsystems)}"]
    objs.append(_gcc_c(builds["bit"].cflags, HAND / "bench_side.c", d / "side.o", *defs))
    exe = d / "bench_side"
    subprocess.run(["gcc", "-o", str(exe), *map(str, objs), "-lm"], check=True)
    return exe


def _side_state(design: fsmc_sym.Design) -> tuple[np.ndarray, ...]:
    """(x, xr, z): the design's x0 and reference state, Theta_i drawn N(0, 0.1^2) (seed 0)."""
    w0 = fsmc_sym.initial_state(design)
    n = design.n
    z = w0[2 * n:].copy()
    rng = np.random.default_rng(0)
    for off, M in fsmc_sym.adaptive_layout(design):
        z[off + 1:off + 1 + M] = rng.normal(0.0, 0.1, M)
    return w0[:n], w0[n:2 * n], z


def run_side(design: fsmc_sym.Design, work: Path, rounds: int) -> dict:
    """Time the four steps and the stream kernel; check the bitwise build against the VM."""
    exe = build_side(design, work)
    x, xr, z = _side_state(design)
    state, out = work / f"{design.name}_state.bin", work / f"{design.name}_out.bin"
    np.concatenate([x, xr, z]).astype("<f8").tofile(state)
    res = subprocess.run([str(exe), str(state), str(out), str(rounds), "4"],
                         capture_output=True, text=True, check=True, timeout=1800)
    r = {k: float(v) for k, v in (kv.split("=") for kv in res.stdout.split())}
    r["ratio_bit"] = r["bit_ns"] / r["hand_o2_ns"]          # ratios of the medians
    r["ratio_fast"] = r["fast_ns"] / r["hand_o3_ns"]
    got = np.fromfile(out, dtype="<f8")
    f = fsmc_sym.controller_function(design)
    vm = np.concatenate([np.asarray(v, dtype=float).ravel() for v in f(x, xr, z, 0.0)])
    r["bitwise_vm"] = bool(got.shape == vm.shape and np.array_equal(got, vm))
    r["theta_bytes"] = 2 * 8 * sum(s.fuzzy.n_rules for s in design.subsystems)
    return r


def bench_side(work: Path, rounds: int, skip_n10: bool = False
               ) -> tuple[list[str], list[list[str]]]:
    """Hand-written vs default -O2 vs fast -O3 at n = 6, 8, 10, side by side in one binary."""
    rows, targets = [], []
    for rel, n in SIDE_DESIGNS:
        if skip_n10 and n == 10:
            continue
        design = fsmc_sym.load_design(ROOT / rel)
        r = run_side(design, work, SIDE_ROUNDS_PER * rounds)
        rules = f"{design.m} x {design.subsystems[0].fuzzy.n_rules:,}"
        bw = r["theta_bytes"] / r["stream_ns"]            # bytes per ns = GB/s
        rows.append([f"n = {n} ({rules})", _us(r["hand_o2_ns"]), _us(r["bit_ns"]),
                     f"{r['ratio_bit']:.2f} ({r['round_ratio_bit']:.2f})", _us(r["hand_o3_ns"]),
                     _us(r["fast_ns"]), f"{r['ratio_fast']:.2f} ({r['round_ratio_fast']:.2f})",
                     f"{_us(r['stream_ns'])} ({bw:.3g} GB/s)",
                     f"{r['stream_ns'] / r['bit_ns']:.2f} / {r['stream_ns'] / r['fast_ns']:.2f}"
                     f" / {r['stream_ns'] / r['hand_o2_ns']:.2f}",
                     "yes" if r["bitwise_vm"] else "NO", f"{r['check_max_rel']:.2g}"])
        for kind, key, lim, flags in (("default (bitwise) build, -O2", "ratio_bit", TARGET_BIT,
                                       "-O2"), ("fast mode, -O3", "ratio_fast", TARGET_FAST,
                                                "-O3")):
            ok = r[key] <= lim and (key != "ratio_bit" or r["bitwise_vm"])
            targets.append([f"n = {n}: {kind} <= {lim} x hand-written C ({flags})",
                            f"{r[key]:.2f} x", "PASS" if ok else "FAIL"])
    lines = _table(["controller step (chain)", "hand-written -O2 µs", "default -O2 µs",
                    "default / hand", "hand-written -O3 µs", "fast -O3 µs", "fast / hand",
                    "stream floor µs (read + write of all Theta)",
                    "fraction of floor: default / fast / hand -O2",
                    "default C == VM bitwise", "max rel. difference of the 4 steps"], rows)
    lines += ["", "One binary per design (bench/handwritten/bench_side.c): the default build and "
              "the hand-written step (bench/handwritten/chain_controller.c) compiled with the "
              "default flags (-O2), the fast build and the hand-written step with the fast "
              "flags (-O3), and a streaming kernel (memcpy of an array of the size of all "
              "Theta_i: one read and one write of every entry, the least the Theta pass must "
              "move). Times are medians of "
              f"{SIDE_ROUNDS_PER * rounds} interleaved rounds (about 4 ms of CPU per kernel and "
              "round) of CPU time per call; the ratios are ratios of the medians (in "
              "parentheses: the median of the per-round ratios). The fraction of the floor is "
              "stream time / step time (1 = at the streaming floor). The four steps agree to "
              "the relative difference shown (Theta_i drawn N(0, 0.1^2), the design's x0); "
              "the default build's u, S and "
              "z_next are compared with the CasADi VM bit for bit."]
    return lines, targets


def bench_paper(work: Path, rounds: int) -> tuple[list[str], dict]:
    """The four builds of the paper's controller, timed round-robin (one round each in turn)."""
    import statistics

    dp = fsmc_sym.load_design(ROOT / "examples" / "paper_numerical.toml")
    exes = {}
    for real in ("double", "float"):
        for mode in ("bitwise", "fast"):
            b = gen(dp, work / f"pn_{real}_{mode}", real=real, mode=mode)
            exes[(real, mode)] = build_driver(b, False, work)
    times: dict[tuple[str, str], list[float]] = {k: [] for k in exes}
    for _ in range(rounds):
        for k, exe in exes.items():
            times[k].append(run_driver(exe, 200000, 3)["gen_ns"])   # median of 3 rounds
    rows, res = [], {}
    for (real, mode), v in times.items():
        res[(real, mode)] = statistics.median(v)
        rows.append([real, mode, _us(res[(real, mode)]), _us(min(v))])
    return _table(["paper_numerical controller step (2 x 81 rules, SX)", "mode", "median µs",
                   "fastest µs"], rows), res


def bench_n10(work: Path, rounds: int) -> tuple[list[str], dict]:
    d10 = fsmc_sym.load_design(BENCH / "designs" / "chain_n10.toml")   # within the limits
    t0 = time.perf_counter()
    b = gen(d10, work / "n10_fast", mode="fast", jobs=2)
    total = time.perf_counter() - t0
    r = run_driver(build_driver(b, False, work), 5, rounds)
    demo = subprocess.run([str(b.demo), "--bench", "--steps", "20", "--repeat", "3"],
                          capture_output=True, text=True, check=True)
    step_ns = float(dict(kv.split("=") for kv in demo.stdout.split())["ns_per_step"])
    lines = _table(["n = 10 (chain, 5 x 59,049 rules), fast mode", "value"], [
        ["generate (CasADi graphs + C text)", f"{b.generate_time_s:.1f} s"],
        ["compile (gcc, 2 jobs)", f"{b.compile_time_s:.1f} s"],
        ["generate + compile, wall", f"{total:.1f} s"],
        ["C code", f"{b.code_bytes / 1024:.0f} KiB"],
        ["controller step (median / fastest)", f"{_us(r['gen_ns'])} / {_us(r['gen_min'])} µs"],
        ["closed-loop step (demo --bench)", f"{_us(step_ns)} µs"]])
    return lines, {"total": total, "ctrl": r["gen_ns"], "step": step_ns}


def bench_footprint(work: Path) -> tuple[list[str], dict]:
    if shutil.which("arm-none-eabi-gcc") is None:
        return ["Cortex-M4F: not measured (arm-none-eabi-gcc missing: Debian packages "
                "gcc-arm-none-eabi, picolibc-arm-none-eabi)"], {}
    rows, res = [], {}
    designs = [("examples/paper_numerical", None), ("examples/chain_n4", None),
               ("examples/chain_n6", None), ("examples/chain_n8", None)]
    for rel, _ in designs:
        d = fsmc_sym.load_design(ROOT / f"{rel}.toml")
        for real in ("float", "double"):
            try:
                b = gen(d, work / f"m4_{d.name}_{real}", real=real, target="cortex-m4f")
            except fsmc_sym.TargetError as exc:
                rows.append([d.name, real, "--", "--", "--", "--", f"does not fit: {exc}"])
                continue
            c = b.footprint["controller"]
            res[(d.name, real)] = c
            rows.append([d.name, real, c["flash"], c["ram"], c["stack"],
                         b.footprint["state_bytes"], f"{b.compile_time_s:.1f} s"])
    return _table(["design (Cortex-M4F controller object)", "real", "flash B (text+data)",
                   "RAM B (data+bss)", "stack B (bound)", "state B (x, xr, z, z_next, u, S)",
                   "cross compile"], rows), res


def bench_qemu(work: Path) -> list[str]:
    if shutil.which("qemu-system-arm") is None or shutil.which("arm-none-eabi-gcc") is None:
        return ["QEMU: not run (Debian packages qemu-system-arm, gcc-arm-none-eabi, "
                "picolibc-arm-none-eabi)"]
    d = fsmc_sym.load_design(BENCH / "designs" / "numerical_bounded.toml")
    rows = []
    for real in ("float", "double"):
        host = gen(d, work / f"qh_{real}", real=real)
        h = subprocess.run([str(host.demo)], capture_output=True, text=True, check=True).stdout
        b = gen(d, work / f"qm_{real}", real=real, target="cortex-m4f")
        t0 = time.perf_counter()
        q = cg.run_target_demo(b)
        dt = time.perf_counter() - t0
        A = np.loadtxt(h.splitlines()[1:], delimiter=",")
        B = np.loadtxt(q.stdout.splitlines()[1:], delimiter=",")
        same = h == q.stdout
        rel = float(np.max(np.max(np.abs(A - B), axis=1) / np.max(np.abs(A), axis=1)))
        rows.append([real, A.shape[0], "yes" if same else "no", f"{rel:.3g}",
                     f"{(A != B).sum()} of {A.size}", f"{dt:.1f} s"])
    return _table(["numerical_bounded demo under qemu-system-arm -M mps2-an386", "steps",
                   "CSV identical to host", "max relative difference per row",
                   "entries differing", "QEMU run"], rows)


def _machine() -> str:
    cpu = cpu_model(platform.processor() or platform.machine())
    return f"{cpu}, {os.cpu_count()} cores; {gcc_version()}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=9, help="interleaved timing rounds (median)")
    ap.add_argument("--skip-n10", action="store_true", help="skip the n = 10 builds")
    ap.add_argument("--side-only", action="store_true",
                    help="only the side-by-side section (hand-written vs generated)")
    ap.add_argument("--out", default=str(BENCH / "results.md"), help="markdown file")
    args = ap.parse_args(argv)
    rounds = max(1, min(args.rounds, 63))
    t_start = time.perf_counter()
    work = Path(tempfile.mkdtemp(prefix="fsmc_bench_emb_"))
    try:
        l8, targets = bench_side(work, rounds, args.skip_n10)
        if args.side_only:
            print("\n".join(["## Side by side (bench/bench_embedded.py --side-only)", "",
                              *_table(["target", "measured", "verdict"], targets), "", *l8]))
            return 0
        lp, rp = bench_paper(work, rounds)
        l10, r10 = ([], {}) if args.skip_n10 else bench_n10(work, rounds)
        lf, rf = bench_footprint(work)
        lq = bench_qemu(work)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    best_paper = min(rp.values())
    pf = rf.get(("paper_numerical", "float"))
    targets += [
        ["paper numerical controller step <= 0.3 µs",
         f"{_us(rp[('double', 'bitwise')])} µs (double, bitwise = VM), "
         f"{_us(rp[('double', 'fast')])} µs (double, fast); best build {_us(best_paper)} µs",
         "PASS" if rp[("double", "bitwise")] <= 300 else
         "PASS (fast mode)" if rp[("double", "fast")] <= 300 else "FAIL"],
    ]
    if r10:
        targets.append(["n = 10 (59,049 rules/subsystem) generates + compiles <= 60 s",
                        f"{r10['total']:.1f} s; controller step {_us(r10['ctrl'])} µs",
                        "PASS" if r10["total"] <= 60 else "FAIL"])
    if pf:
        ok = pf["flash"] <= 32768 and pf["ram"] <= 4096
        targets.append(["paper numerical controller, float, Cortex-M4F: <= 32 KiB flash, "
                        "<= 4 KiB RAM",
                        f"flash {pf['flash']} B, RAM {pf['ram']} B (+ stack <= {pf['stack']} B)",
                        "PASS" if ok else "FAIL"])
    md = ["## Embedded: fast mode, float32, Cortex-M4F (bench/bench_embedded.py)", "",
          f"Machine: {_machine()}; CasADi {fsmc_sym.codegen.generator.ca.__version__}. Run time "
          f"{time.perf_counter() - t_start:.0f} s. Shared machine: step times are CPU time of the "
          "timing process (clock_gettime(CLOCK_PROCESS_CPUTIME_ID), like `fsmc_demo --bench`'s "
          "clock()), medians of interleaved rounds with the fastest round beside them; build "
          "times are wall time.", "",
          *_table(["target", "measured", "verdict"], targets), "", *l8, "", *lp, "",
          *([*l10, ""] if l10 else []), *lf, "", *lq, ""]
    text = "\n".join(md)
    print(text)
    write_section(args.out, SECTION, text)
    print(f"wrote section {SECTION} of {args.out}", file=sys.stderr)
    from _results import write_results  # the sidecar of bench/readme_tables.py

    write_results("embedded", targets, beside=args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
