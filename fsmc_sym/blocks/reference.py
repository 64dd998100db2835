"""Reference model (2) and reference signals r_i(k).

The reference model of subsystem i is (equations.md section 2)::

    ybar_{i,k+r_i} = - sum_{j=0}^{r_i-1} a_{i,j} ybar_{i,k+j} + r_i(k)

Its state is laid out like the plant state x. A signal r_i(k) is a constant, a
step, a sine or cosine ``amplitude * sin(omega t + phase) + offset`` with
``t = k Ts``, or -- from Python only -- a callable ``(k, t) -> expression``
built from CasADi operations.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import casadi as ca

__all__ = ["ReferenceSignal", "SIGNAL_KINDS", "reference_next"]

#: Kinds of reference signal accepted in design files.
SIGNAL_KINDS = ("constant", "step", "sine", "cosine", "expression")


@dataclass(frozen=True)
class ReferenceSignal:
    """A reference signal r_i(k).

    Attributes
    ----------
    kind : str
        ``"constant"`` (``value``), ``"step"`` (``offset`` before ``start``,
        ``offset + amplitude`` from ``start`` seconds on), ``"sine"`` or
        ``"cosine"`` (``amplitude * sin|cos(omega t + phase) + offset``) or
        ``"expression"`` (``function``; Python API only).
    value : float
        Constant value (kind ``"constant"``).
    amplitude : float
        Amplitude of a step, sine or cosine.
    omega : float
        Angular frequency in rad/s (sine, cosine).
    phase : float
        Phase in rad (sine, cosine).
    offset : float
        Constant added to a step, sine or cosine.
    start : float
        Step time in seconds (kind ``"step"``).
    function : callable or None
        ``function(k, t)`` returning a CasADi expression (kind ``"expression"``).
    """

    kind: str = "constant"
    value: float = 0.0
    amplitude: float = 1.0
    omega: float = 1.0
    phase: float = 0.0
    offset: float = 0.0
    start: float = 0.0
    function: Callable | None = None

    def expr(self, k, Ts: float):
        """The signal as a CasADi expression of the step ``k``."""
        t = k * Ts
        if self.kind == "constant":
            return self.value + 0 * k
        if self.kind == "step":
            return self.offset + self.amplitude * (t >= self.start)
        if self.kind == "sine":
            return self.amplitude * ca.sin(self.omega * t + self.phase) + self.offset
        if self.kind == "cosine":
            return self.amplitude * ca.cos(self.omega * t + self.phase) + self.offset
        if self.kind == "expression":
            return self.function(k, t)
        raise ValueError(f"reference kind must be one of {SIGNAL_KINDS}, got {self.kind!r}")

    def describe(self) -> str:
        """A short human-readable description, e.g. ``0.5 sin(1 t + 0)``."""
        if self.kind == "constant":
            return f"{self.value:g}"
        if self.kind == "step":
            return f"step {self.offset:g} -> {self.offset + self.amplitude:g} at t={self.start:g} s"
        if self.kind in ("sine", "cosine"):
            fn = "sin" if self.kind == "sine" else "cos"
            s = f"{self.amplitude:g} {fn}({self.omega:g} t + {self.phase:g})"
            return s + (f" + {self.offset:g}" if self.offset else "")
        name = getattr(self.function, "__name__", "function")
        return f"expression {name}(k, t)"


def reference_next(ybar_block, a: Sequence[float], r_k):
    """Next reference output ``ybar_{k+r}`` of one block of the model (2).

    Parameters
    ----------
    ybar_block : casadi column (r)
        ``[ybar_k, ..., ybar_{k+r-1}]`` of one subsystem.
    a : sequence of float
        ``[a_0, ..., a_{r-1}]``.
    r_k : casadi scalar
        The reference signal at step k.
    """
    acc = r_k
    for j, aj in enumerate(a):
        acc = acc - aj * ybar_block[j]
    return acc
