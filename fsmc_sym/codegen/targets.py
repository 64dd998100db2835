"""Build targets of the generated C: the host, and a Cortex-M4F microcontroller under QEMU.

The controller step of equations (3)-(7), (10), (15), (17) (see
:mod:`fsmc_sym.model.controller`) is what runs on a target. This module knows, per
target, the compiler and its flags, the memory the target has, how the demo is
linked (picolibc with semihosting for the emulated board ``mps2-an386``) and
how to read the footprint of an object back (``size`` and ``-fstack-usage``).
It knows nothing about CasADi or designs: :mod:`fsmc_sym.codegen.generator` uses it.

Targets
-------
``host``
    The machine running Python (gcc by default); shared library + demo.
``cortex-m4f``
    ARM Cortex-M4 with the single-precision FPU (``-mcpu=cortex-m4 -mthumb
    -mfpu=fpv4-sp-d16 -mfloat-abi=hard``), cross-compiled with
    ``arm-none-eabi-gcc`` (Debian ``gcc-arm-none-eabi``) against picolibc
    (Debian ``picolibc-arm-none-eabi``); the demo ELF runs under
    ``qemu-system-arm -M mps2-an386`` (Debian ``qemu-system-arm``), the
    controller is an object file. The memory checked is a Cortex-M4F
    microcontroller's of the STM32F405/407 class: 1 MiB flash, 128 KiB RAM.
"""

from __future__ import annotations

import dataclasses
import re
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fsmc_sym.base.errors import TargetError

__all__ = ["Target", "TARGETS", "REAL_TYPES", "get_target", "real_type", "Footprint",
           "object_size", "stack_usage", "require_tool", "qemu_command"]

#: Accepted real types of the generated C.
REAL_TYPES = ("double", "float")


@dataclass(frozen=True)
class Target:
    """One build target.

    Attributes
    ----------
    name : str
        ``host`` or ``cortex-m4f``.
    description : str
    cross : bool
        Cross-compiled (no shared library, nothing loadable by ctypes).
    cc : str
        Default C compiler command.
    cc_package : str
        Debian package that provides ``cc`` (named when it is missing).
    arch_flags : tuple of str
        Flags of every compile and link (CPU, FPU, ABI).
    libc_flags : tuple of str
        Flags selecting the C library (every compile and link).
    link_flags : tuple of str
        Extra flags of the demo link (C library, semihosting, memory map).
    flash_bytes, ram_bytes : int or None
        Memory of the target (None: not checked).
    runner : tuple of str
        Command that runs the demo (``{elf}`` is replaced), empty for the host.
    runner_package : str
        Debian package of the runner.
    """

    name: str
    description: str
    cross: bool
    cc: str
    cc_package: str
    arch_flags: tuple[str, ...] = ()
    link_flags: tuple[str, ...] = ()
    flash_bytes: int | None = None
    ram_bytes: int | None = None
    runner: tuple[str, ...] = ()
    runner_package: str = ""
    libc_package: str = ""
    libc_flags: tuple[str, ...] = ()

    def with_memory(self, flash_bytes: int | None, ram_bytes: int | None) -> Target:
        """The same target with other memory sizes (e.g. a smaller part)."""
        return dataclasses.replace(self, flash_bytes=flash_bytes, ram_bytes=ram_bytes)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description (manifest entry)."""
        return dataclasses.asdict(self)


# Memory map of QEMU's mps2-an386 (ARM AN386: Cortex-M4 on the MPS2 board): 4 MiB SSRAM1 at
# 0x0 holds the image, 4 MiB SSRAM2/3 at 0x20000000 the data. The demo runs there; the
# controller is checked against the microcontroller's memory below.
_MPS2_LINK = ("--oslib=semihost",
              "-Wl,--defsym=__flash=0x00000000", "-Wl,--defsym=__flash_size=0x400000",
              "-Wl,--defsym=__ram=0x20000000", "-Wl,--defsym=__ram_size=0x400000",
              "-Wl,--defsym=__stack_size=0x10000")

TARGETS: dict[str, Target] = {
    "host": Target("host", "the host machine (shared library + demo)", False, "gcc", "gcc"),
    "cortex-m4f": Target(
        "cortex-m4f",
        "ARM Cortex-M4F (single-precision FPU), picolibc + semihosting; demo for QEMU "
        "mps2-an386; memory checked against a 1 MiB flash / 128 KiB RAM microcontroller",
        True, "arm-none-eabi-gcc", "gcc-arm-none-eabi",
        arch_flags=("-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"),
        link_flags=_MPS2_LINK, flash_bytes=1 << 20, ram_bytes=128 << 10,
        runner=("qemu-system-arm", "-M", "mps2-an386", "-semihosting-config",
                "enable=on,target=native", "-nographic", "-monitor", "none", "-serial", "none",
                "-kernel", "{elf}"),
        runner_package="qemu-system-arm", libc_package="picolibc-arm-none-eabi",
        libc_flags=("--specs=picolibc.specs",)),
}


def get_target(target: str | Target) -> Target:
    """The :class:`Target` named ``target`` (or ``target`` itself).

    Raises
    ------
    TargetError
        Unknown target name.
    """
    if isinstance(target, Target):
        return target
    if not isinstance(target, str) or target not in TARGETS:
        raise TargetError(f"unknown target {target!r}: expected one of "
                          f"{', '.join(map(repr, TARGETS))}")
    return TARGETS[target]


def real_type(real: Any) -> str:
    """Check a real type name (``double`` or ``float``)."""
    if not isinstance(real, str) or real not in REAL_TYPES:
        raise TargetError(f"unknown real type {real!r}: expected 'double' or 'float'")
    return real


def require_tool(cmd: str, package: str, what: str) -> str:
    """The full path of ``cmd``, or a :class:`TargetError` naming the Debian package."""
    path = shutil.which(cmd)
    if path is None:
        raise TargetError(f"{what} {cmd!r} not found: install the Debian package {package!r} "
                          f"(apt-get install {package})")
    return path


def qemu_command(target: Target, elf: str) -> list[str]:
    """The command running ``elf`` on the target's emulator."""
    return [a.replace("{elf}", elf) for a in target.runner]


@dataclass(frozen=True)
class Footprint:
    """Memory footprint of a compiled object.

    Attributes
    ----------
    text, data, bss : int
        Section sizes from ``size`` (Berkeley format), bytes.
    stack : int
        Upper bound of the stack use: the sum of the static frames of every
        function in the object (``-fstack-usage``; no recursion, so any call
        chain uses at most this much).
    stack_dynamic : bool
        Whether some frame is dynamic (then ``stack`` is not a bound).
    """

    text: int
    data: int
    bss: int
    stack: int = 0
    stack_dynamic: bool = False

    @property
    def flash(self) -> int:
        """Flash use: text + data (initial values of data are stored in flash)."""
        return self.text + self.data

    @property
    def ram(self) -> int:
        """Static RAM use: data + bss."""
        return self.data + self.bss

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict with flash and ram."""
        return {"text": self.text, "data": self.data, "bss": self.bss, "flash": self.flash,
                "ram": self.ram, "stack": self.stack, "stack_dynamic": self.stack_dynamic}


def object_size(size_cmd: str, paths: list[Path]) -> tuple[int, int, int]:
    """Total text, data, bss of object or ELF files by ``size`` (Berkeley format)."""
    out = subprocess.run([size_cmd, "-B", *map(str, paths)], capture_output=True, text=True,
                         timeout=120)
    if out.returncode != 0:
        raise TargetError(f"{size_cmd} failed: {out.stderr.strip()[:300]}")
    tot = [0, 0, 0]
    for line in out.stdout.splitlines()[1:]:
        parts = line.split()
        if len(parts) >= 3 and all(p.isdigit() for p in parts[:3]):
            for j in range(3):
                tot[j] += int(parts[j])
    return tot[0], tot[1], tot[2]


_SU_RE = re.compile(r"^\S+:\d+:\d+:(\S+)\s+(\d+)\s+(\S+)\s*$")


def stack_usage(su_files: list[Path]) -> tuple[int, bool, dict[str, int]]:
    """Sum of the static frames in ``.su`` files; whether one is dynamic; frames by name."""
    total, dynamic, frames = 0, False, {}
    for p in su_files:
        for line in p.read_text(encoding="utf-8").splitlines():
            m = _SU_RE.match(line)
            if not m:
                continue
            frames[m.group(1)] = int(m.group(2))
            total += int(m.group(2))
            dynamic = dynamic or "dynamic" in m.group(3)
    return total, dynamic, frames
