"""Cross builds of the generated C for a microcontroller target (private).

Used by :func:`fsmc_sym.codegen.generate` with ``target="cortex-m4f"``
(:mod:`fsmc_sym.codegen.targets`): compiles every translation unit with the target's
CPU/FPU flags and ``-fstack-usage``, links the demo (``main.c``, the closed loop
of (1), (2), (15), (17) printed as CSV) into an ELF for the emulated board,
builds the controller alone as one relocatable object (the controller step and
its wrapper, ``-D<P>_CONTROLLER_ONLY``) and measures its footprint: flash
(text + data), RAM (data + bss) and the stack bound from the ``.su`` files.
"""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path
from typing import Any

from fsmc_sym.base.errors import CodegenError, TargetError
from fsmc_sym.codegen.targets import (
    Footprint,
    Target,
    object_size,
    qemu_command,
    require_tool,
    stack_usage,
)

__all__: list[str] = []


def elf_name(demo: str) -> str:
    """File name of the demo ELF."""
    return demo + ".elf"


def controller_object(prefix: str) -> str:
    """File name of the controller object."""
    return f"{prefix}_controller.o"


def size_tool(cc: str) -> str:
    """``arm-none-eabi-size`` next to ``arm-none-eabi-gcc`` (``size`` for ``gcc``)."""
    base = os.path.basename(cc)
    return cc[: len(cc) - len(base)] + (base[:-3] + "size" if base.endswith("gcc") else "size")


def check_toolchain(target: Target, cc: str) -> None:
    """The cross compiler, its ``size`` and the C library exist, else a :class:`TargetError`."""
    require_tool(cc, target.cc_package, "cross compiler")
    require_tool(size_tool(cc), target.cc_package, "size tool")
    if target.libc_package:
        out = subprocess.run([cc, "-print-file-name=picolibc.specs"], capture_output=True,
                             text=True, timeout=60)
        if out.returncode != 0 or not os.path.isabs(out.stdout.strip()):
            raise TargetError(f"picolibc for {cc} not found: install the Debian package "
                              f"{target.libc_package!r} (apt-get install {target.libc_package})")


def _run(cmd: list[str], cwd: Path, env: dict[str, str]) -> str:
    p = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=3600)
    text = (p.stdout + p.stderr).strip()
    if p.returncode != 0:
        tail = "\n".join(text.splitlines()[-30:])
        raise CodegenError(f"compiling failed (exit {p.returncode}): {' '.join(cmd)}\n{tail}")
    return text


def cross_compile(work: Path, sources: list[str], main: str, api: str, ctrl_gen: str,
                  prefix: str, demo: str, cc: str, cflags: tuple[str, ...], target: Target
                  ) -> tuple[float, str, dict[str, Any]]:
    """Compile for ``target``; return (seconds, diagnostics, footprint dict).

    Writes ``<demo>.elf`` and ``<prefix>_controller.o`` into ``work``.
    """
    env = dict(os.environ)
    env["TMPDIR"] = str(work)
    t0 = time.perf_counter()
    flags = [*cflags, "-fstack-usage"]
    diags = []
    objs = []
    for s in [*sources, main]:
        o = s[:-2] + ".o"
        diags.append(_run([cc, *flags, "-c", "-o", o, s], work, env))
        objs.append(o)
    P = prefix.upper()
    diags.append(_run([cc, *flags, f"-D{P}_CONTROLLER_ONLY", "-c", "-o", "ctrl_api.o", api],
                      work, env))
    cobj = controller_object(prefix)
    # a relocatable link without the C library's specs (they add its linker script)
    rflags = [f for f in cflags if not f.startswith("--specs")]
    diags.append(_run([cc, *rflags, "-r", "-nostdlib", "-o", cobj,
                       ctrl_gen[:-2] + ".o", "ctrl_api.o"], work, env))
    elf = elf_name(demo)
    diags.append(_run([cc, *cflags, *target.link_flags, "-o", elf, *objs, "-lm"], work, env))
    seconds = time.perf_counter() - t0
    size = size_tool(cc)
    text, data, bss = object_size(size, [work / cobj])
    stack, dynamic, frames = stack_usage([work / (ctrl_gen[:-2] + ".su"), work / "ctrl_api.su"])
    fp = Footprint(text, data, bss, stack, dynamic)
    etext, edata, ebss = object_size(size, [work / elf])
    out = {"target": target.name, "controller_object": cobj, "controller": fp.to_dict(),
           "controller_frames": frames,
           "demo_elf": elf, "demo": Footprint(etext, edata, ebss).to_dict(),
           "target_flash_bytes": target.flash_bytes, "target_ram_bytes": target.ram_bytes}
    return seconds, "\n".join(d for d in diags if d), out


def check_fits(fp: dict[str, Any], target: Target, design_name: str) -> None:
    """Raise :class:`TargetError` if the controller does not fit the target's memory."""
    c = fp["controller"]
    ram_need = c["ram"] + c["stack"] + fp.get("state_bytes", 0)
    bad = []
    if target.flash_bytes is not None and c["flash"] > target.flash_bytes:
        bad.append("flash")
    if target.ram_bytes is not None and ram_need > target.ram_bytes:
        bad.append("RAM")
    if bad:
        raise TargetError(f"design {design_name!r} is too large for target {target.name!r} "
                          f"({' and '.join(bad)}): {footprint_text(fp)}")


def footprint_text(fp: dict[str, Any]) -> str:
    """One line: the controller's flash, RAM and stack against the target's memory."""
    c = fp["controller"]
    fl, rm = fp.get("target_flash_bytes"), fp.get("target_ram_bytes")
    st = fp.get("state_bytes", 0)
    txt = (f"controller on {fp['target']}: flash {c['flash']} B (text {c['text']} + data "
           f"{c['data']})" + (f" of {fl} B" if fl else "")
           + f"; RAM {c['ram']} B (data {c['data']} + bss {c['bss']}) + stack "
           f"{'>= ' if c['stack_dynamic'] else '<= '}{c['stack']} B + state {st} B = "
           f"{c['ram'] + c['stack'] + st} B" + (f" of {rm} B" if rm else ""))
    return txt


def run_demo(target: Target, elf: Path, timeout: float = 600.0, args: tuple[str, ...] = ()
             ) -> subprocess.CompletedProcess:
    """Run the demo ELF on the target's emulator; its stdout is the CSV."""
    require_tool(target.runner[0], target.runner_package, "emulator")
    cmd = qemu_command(target, str(elf))
    if args:
        cmd += ["-append", " ".join(args)]
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired as exc:
        raise TargetError(f"{target.runner[0]} did not finish within {timeout:g} s") from exc
    # QEMU 7.2 writes the whole semihosting console (the demo's stdout and stderr) to its
    # stderr: split it back into the CSV and the messages, as `make qemu` does.
    demo = elf.name[:-4] if elf.name.endswith(".elf") else elf.name
    lines = (p.stdout + p.stderr).splitlines(keepends=True)
    msg = [ln for ln in lines if ln.startswith((demo + ": ", "qemu"))]
    csv = [ln for ln in lines if not ln.startswith((demo + ": ", "qemu"))]
    return subprocess.CompletedProcess(cmd, p.returncode, "".join(csv), "".join(msg))


def makefile(ctx: Any, target: Target, cc: str, cflags: tuple[str, ...]) -> str:
    """The ``Makefile`` of a cross build: ``make`` builds the ELF, ``make qemu`` runs it."""
    srcs = " ".join([*ctx.gen_sources, ctx.api_source])
    elf = elf_name(ctx.demo_name)
    cobj = controller_object(ctx.prefix)
    ctrl = ctx.gen_sources[0]
    run = " ".join(a if a != "{elf}" else elf for a in target.runner)
    return (
        f"# Makefile -- generated by fsmc_sym.codegen, target {target.name}.\n"
        f"#   make             build the demo {elf} and the controller object {cobj}\n"
        f"#   make qemu        run the demo under QEMU ({target.runner_package}); prints the "
        "CSV\n"
        "#   make qemu-csv    the same into qemu.csv (make -C DIR qemu > x.csv would also "
        "catch\n"
        "#                    make's 'Entering directory' lines: use make -s -C DIR qemu)\n"
        "# Never add -ffast-math or -ffinite-math-only (IEEE inf/NaN semantics are required).\n"
        f"CC = {cc}\n"
        f"CFLAGS = {' '.join(cflags)}\n"
        f"LDFLAGS = {' '.join(target.link_flags)}\n"
        "LDLIBS = -lm\n"
        f"SRCS = {srcs}\n"
        "OBJS = $(SRCS:.c=.o)\n"
        "\n"
        f"all: {elf} {cobj}\n"
        "\n"
        f"{elf}: $(OBJS) main.o\n"
        "\t$(CC) $(CFLAGS) $(LDFLAGS) -o $@ $(OBJS) main.o $(LDLIBS)\n"
        "\n"
        f"ctrl_api.o: {ctx.api_source} {ctx.header}\n"
        f"\t$(CC) $(CFLAGS) -D{ctx.P}_CONTROLLER_ONLY -c -o $@ {ctx.api_source}\n"
        "\n"
        f"{cobj}: {ctrl[:-2]}.o ctrl_api.o\n"
        f"\t$(CC) {' '.join(f for f in cflags if not f.startswith('--specs'))} -r -nostdlib "
        "-o $@ $^\n"
        "\n"
        f"%.o: %.c {ctx.header}\n"
        "\t$(CC) $(CFLAGS) -fstack-usage -c -o $@ $<\n"
        "\n"
        "# QEMU 7.2 writes all semihosting console output (stdout and stderr of the demo) to\n"
        "# its stderr: the CSV lines go back to stdout, the demo's messages to stderr.\n"
        "# The build goes to stderr, so that stdout is the CSV alone.\n"
        "qemu:\n"
        f"\t@$(MAKE) -s --no-print-directory {elf} >&2\n"
        f"\t@{run} 2> qemu.out; rc=$$?; grep -v -e '^{ctx.demo_name}: ' -e '^qemu' qemu.out; "
        f"grep -e '^{ctx.demo_name}: ' -e '^qemu' qemu.out >&2; rm -f qemu.out; exit $$rc\n"
        "\n"
        "qemu-csv:\n"
        "\t@$(MAKE) -s --no-print-directory qemu > qemu.csv\n"
        "\n"
        "clean:\n"
        f"\trm -f $(OBJS) main.o ctrl_api.o *.su {elf} {cobj} qemu.csv\n"
        "\n"
        ".PHONY: all qemu qemu-csv clean\n"
    )
