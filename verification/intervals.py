"""Rigorous interval evaluation of CasADi SX graphs and branch-and-bound proofs.

Used to *prove* Assumptions 1-2 (equations.md section 8) on a box Omega x U::

    0 < df_i/du_i(x, u) <= bbar_i     for every (x, u) in the box

:func:`enclose` walks the instructions of an SX :class:`casadi.Function`
(``instruction_id``, ``instruction_input``, ``instruction_output``,
``instruction_constant``) and evaluates each operation on :class:`Interval`
values whose ends are exact :class:`~fractions.Fraction` numbers:

* ``+ - *``, ``/`` (denominator not containing 0), ``sq``, integer powers are
  exact rational interval arithmetic (no rounding at all, so a maximum that
  equals ``bbar`` exactly is enclosed exactly: ``1.1 + 0.3 * 1 = 1.4``);
* transcendental functions are enclosed with python-flint ``arb`` balls at 128
  bits and rounded outward to rationals; ``sin``/``cos`` use the exact values
  +-1 when the interval may contain an extremum, monotone functions (``exp``,
  ``log``, ``sqrt``, ``tanh``, ``atan``, fractional powers, ...) their end points;
* a constant of the graph is the shortest decimal of its double,
  ``Fraction(repr(c))`` (equations.md section 10).

Long rationals are rounded outward to 256-bit dyadics, so every enclosure is
rigorous. An operation that cannot be enclosed (division by an interval
containing 0, ``log`` of a non-positive number, an unsupported operation)
raises :class:`EnclosureError`; the branch-and-bound then subdivides that box.

:func:`prove_bounds` is a branch-and-bound over a box: a box is resolved when
its enclosure lies inside the required range; otherwise its midpoint is
evaluated exactly (a point enclosure strictly outside the range is a witness:
FAIL) and the box is bisected along its widest (relative) side, until no box
is left (PASS), a witness is found (FAIL) or the budget of boxes and seconds
is used up (UNDECIDED with the unresolved boxes). A box whose naive enclosure
does not decide is first re-enclosed with the mean-value form and the
monotonicity test (the partial derivatives enclosed over the box): where
df/dv_j has a constant sign the extremum lies on a face, which keeps an
attained bound exact (e.g. x - x^2 <= 1/4 on [0, 1]).
"""

from __future__ import annotations

import heapq
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

import casadi as ca

from . import _symdiff as _sd

__all__ = ["Interval", "EnclosureError", "EnclosureBudget", "NonSmooth", "Expr", "enclose",
           "prove_bounds", "BoundProof", "sx_function"]

_PREC = 128
_MAX_BITS = 256


def sfloat(q: Fraction | int) -> float:
    """``float(q)`` for evidence and messages: a signed infinity beyond the doubles."""
    try:
        return float(q)
    except OverflowError:
        return math.inf if q > 0 else -math.inf


class EnclosureError(ArithmeticError):
    """An operation cannot be enclosed on the given interval (e.g. 1 / [-1, 1])."""


def _too_big(q: Fraction) -> bool:
    return q.numerator.bit_length() - q.denominator.bit_length() > 4096


def _round_down(q: Fraction) -> Fraction:
    if q.denominator.bit_length() <= _MAX_BITS and q.numerator.bit_length() <= 2 * _MAX_BITS:
        return q
    if _too_big(q):
        raise EnclosureError("an enclosure end beyond 2^4096 (about 1e1233)")
    s = 1 << _MAX_BITS
    return Fraction(math.floor(q * s), s)


def _round_up(q: Fraction) -> Fraction:
    if q.denominator.bit_length() <= _MAX_BITS and q.numerator.bit_length() <= 2 * _MAX_BITS:
        return q
    if _too_big(q):
        raise EnclosureError("an enclosure end beyond 2^4096 (about 1e1233)")
    s = 1 << _MAX_BITS
    return Fraction(math.ceil(q * s), s)


@dataclass(frozen=True)
class Interval:
    """A closed interval ``[lo, hi]`` with exact rational ends."""

    lo: Fraction
    hi: Fraction

    @staticmethod
    def point(q: Fraction | int) -> Interval:
        q = Fraction(q)
        return Interval(q, q)

    def __post_init__(self) -> None:
        if self.lo > self.hi:
            raise ValueError(f"Interval: lo > hi ({self.lo} > {self.hi})")

    @property
    def width(self) -> Fraction:
        return self.hi - self.lo

    def contains_zero(self) -> bool:
        return self.lo <= 0 <= self.hi

    def __add__(self, o: Interval) -> Interval:
        return Interval(_round_down(self.lo + o.lo), _round_up(self.hi + o.hi))

    def __sub__(self, o: Interval) -> Interval:
        return Interval(_round_down(self.lo - o.hi), _round_up(self.hi - o.lo))

    def __neg__(self) -> Interval:
        return Interval(-self.hi, -self.lo)

    def __mul__(self, o: Interval) -> Interval:
        if self.lo == self.hi == 0 or o.lo == o.hi == 0:
            return Interval.point(0)
        p = (self.lo * o.lo, self.lo * o.hi, self.hi * o.lo, self.hi * o.hi)
        return Interval(_round_down(min(p)), _round_up(max(p)))

    def inv(self) -> Interval:
        if self.contains_zero():
            raise EnclosureError(f"1/x with x in [{sfloat(self.lo):.6g}, {sfloat(self.hi):.6g}] "
                                 f"(contains 0)")
        return Interval(_round_down(1 / self.hi), _round_up(1 / self.lo))

    def __truediv__(self, o: Interval) -> Interval:
        if o.lo == o.hi:
            if o.lo == 0:
                raise EnclosureError("division by 0")
            a, b = self.lo / o.lo, self.hi / o.lo
            return Interval(_round_down(min(a, b)), _round_up(max(a, b)))
        return self * o.inv()

    def sq(self) -> Interval:
        a, b = self.lo * self.lo, self.hi * self.hi
        lo = Fraction(0) if self.contains_zero() else min(a, b)
        return Interval(_round_down(lo), _round_up(max(a, b)))

    def ipow(self, k: int) -> Interval:
        if k == 0:
            return Interval.point(1)
        if k < 0:
            return self.ipow(-k).inv()
        if k % 2 == 0:
            return self.sq().ipow(k // 2) if k > 2 else self.sq()
        if k > 16:  # monotone; arb keeps the ends small (a huge k would build huge rationals)
            return _monotone(self, lambda a: a ** k)
        return Interval(_round_down(self.lo ** k), _round_up(self.hi ** k))

    def fabs(self) -> Interval:
        if self.lo >= 0:
            return self
        if self.hi <= 0:
            return -self
        return Interval(Fraction(0), max(-self.lo, self.hi))

    def sign(self) -> Interval:
        lo = -1 if self.lo < 0 else (0 if self.lo == 0 else 1)
        hi = -1 if self.hi < 0 else (0 if self.hi == 0 else 1)
        return Interval(Fraction(lo), Fraction(hi))

    def __repr__(self) -> str:
        return f"[{sfloat(self.lo):.17g}, {sfloat(self.hi):.17g}]"


# ---------------------------------------------------------------------------
# arb helpers
# ---------------------------------------------------------------------------

def _flint():
    import flint

    return flint


def _arb(q: Fraction):
    fl = _flint()
    return fl.arb(fl.fmpq(q.numerator, q.denominator))


#: Largest binary exponent of an enclosure end: beyond, the end is clamped outward
#: (a tiny value to 0 or +-2^-_MAX_EXP) or the enclosure fails (a huge one). Keeps every
#: rational small: exp(-1e20) is enclosed in [0, 2^-4096], never as a 1e20-bit fraction.
_MAX_EXP = 4096


def _dyadic_clamped(a, upward: bool) -> Fraction:
    """An exact arb midpoint or radius as a Fraction, clamped to +-2^+-_MAX_EXP outward."""
    m, e = a.man_exp()
    m, e = int(m), int(e)
    if m == 0:
        return Fraction(0)
    top = e + abs(m).bit_length()
    if top > _MAX_EXP:
        raise EnclosureError(f"an enclosure end beyond 2^{_MAX_EXP} (about 1e1233)")
    if top < -_MAX_EXP:  # tiny: round outward to 0 or to the smallest kept magnitude
        tiny = Fraction(1, 1 << _MAX_EXP)
        if upward:
            return tiny if m > 0 else Fraction(0)
        return Fraction(0) if m > 0 else -tiny
    return Fraction(m * 2 ** e) if e >= 0 else Fraction(m, 2 ** -e)


def _dyadic(a) -> Fraction:
    return _dyadic_clamped(a, True)


def _ball_bounds(b) -> tuple[Fraction, Fraction]:
    if not b.is_finite():
        raise EnclosureError("arb enclosure not finite")
    r = b.rad()
    rad = _dyadic_clamped(r.mid(), True) + _dyadic_clamped(r.rad(), True)
    lo = _dyadic_clamped(b.mid(), False) - rad
    hi = _dyadic_clamped(b.mid(), True) + rad
    return _round_down(lo), _round_up(hi)


def _monotone(iv: Interval, fn, increasing: bool = True) -> Interval:
    lo_b = _ball_bounds(fn(_arb(iv.lo)))
    hi_b = _ball_bounds(fn(_arb(iv.hi))) if iv.hi != iv.lo else lo_b
    if increasing:
        return Interval(lo_b[0], hi_b[1])
    return Interval(hi_b[0], lo_b[1])


def _may_contain(iv: Interval, offset: Fraction) -> bool:
    """Whether [lo, hi] may contain 2 pi (k + offset) for an integer k (conservative)."""
    fl = _flint()
    two_pi = 2 * fl.arb.pi()
    t_lo = _ball_bounds(_arb(iv.lo) / two_pi)[0] - offset
    t_hi = _ball_bounds(_arb(iv.hi) / two_pi)[1] - offset
    return math.floor(t_hi) >= math.ceil(t_lo)


def _trig(iv: Interval, kind: str) -> Interval:
    if iv.width >= 7:  # > 2 pi
        return Interval(Fraction(-1), Fraction(1))
    fn = (lambda a: a.cos()) if kind == "cos" else (lambda a: a.sin())
    a = _ball_bounds(fn(_arb(iv.lo)))
    b = _ball_bounds(fn(_arb(iv.hi))) if iv.hi != iv.lo else a
    lo, hi = min(a[0], b[0]), max(a[1], b[1])
    top, bottom = (Fraction(0), Fraction(1, 2)) if kind == "cos" else (Fraction(1, 4),
                                                                       Fraction(3, 4))
    if _may_contain(iv, top):
        hi = Fraction(1)
    if _may_contain(iv, bottom):
        lo = Fraction(-1)
    return Interval(max(lo, Fraction(-1)), min(hi, Fraction(1)))


def _real_pow(x: Interval, p: Fraction) -> Interval:
    """x^p for a constant p (x >= 0 required unless p is an integer)."""
    if p.denominator == 1:
        return x.ipow(int(p))
    if x.lo < 0:
        raise EnclosureError(f"x^{sfloat(p):g} with x < 0 (x in {x!r})")
    if p > 0:
        lo = Fraction(0) if x.lo == 0 else _ball_bounds(_arb(x.lo) ** _arb(p))[0]
        hi = Fraction(0) if x.hi == 0 else _ball_bounds(_arb(x.hi) ** _arb(p))[1]
        return Interval(lo, hi)
    if x.lo == 0:
        raise EnclosureError(f"x^{sfloat(p):g} with x = 0 in the interval")
    return _monotone(x, lambda a: a ** _arb(p), increasing=False)


def _unary(op: int, x: Interval) -> Interval:
    if op == ca.OP_NEG:
        return -x
    if op == ca.OP_SQ:
        return x.sq()
    if op == ca.OP_TWICE:
        return x + x
    if op == ca.OP_INV:
        return x.inv()
    if op == ca.OP_FABS:
        return x.fabs()
    if op == ca.OP_SIGN:
        return x.sign()
    if op == ca.OP_ASSIGN:
        return x
    if op == ca.OP_COS:
        return _trig(x, "cos")
    if op == ca.OP_SIN:
        return _trig(x, "sin")
    if op == ca.OP_EXP:
        return _monotone(x, lambda a: a.exp())
    if op == ca.OP_LOG:
        if x.lo <= 0:
            raise EnclosureError(f"log of {x!r}")
        return _monotone(x, lambda a: a.log())
    if op == ca.OP_SQRT:
        if x.lo < 0:
            raise EnclosureError(f"sqrt of {x!r}")
        return _monotone(x, lambda a: a.sqrt())
    if op == ca.OP_TANH:
        return _monotone(x, lambda a: a.tanh())
    if op == ca.OP_ATAN:
        return _monotone(x, lambda a: a.atan())
    if op == ca.OP_SINH:
        return _monotone(x, lambda a: a.sinh())
    if op == ca.OP_ASINH:
        return _monotone(x, lambda a: a.asinh())
    if op == ca.OP_ERF:
        return _monotone(x, lambda a: a.erf())
    if op == ca.OP_COSH:
        m = Fraction(1) if x.contains_zero() else None
        r = _monotone(x.fabs(), lambda a: a.cosh())
        return Interval(m if m is not None else r.lo, r.hi)
    raise EnclosureError(f"operation {_op_name(op)} is not supported by the interval evaluator")


def _binary(op: int, a: Interval, b: Interval) -> Interval:
    if op == ca.OP_ADD:
        return a + b
    if op == ca.OP_SUB:
        return a - b
    if op == ca.OP_MUL:
        return a * b
    if op == ca.OP_DIV:
        return a / b
    if op in (ca.OP_CONSTPOW, ca.OP_POW):
        if b.lo == b.hi:
            return _real_pow(a, b.lo)
        if a.lo <= 0:
            raise EnclosureError("x^y with a non-constant y and x <= 0")
        return _monotone_pow(a, b)
    if op == ca.OP_FMIN:
        return Interval(min(a.lo, b.lo), min(a.hi, b.hi))
    if op == ca.OP_FMAX:
        return Interval(max(a.lo, b.lo), max(a.hi, b.hi))
    raise EnclosureError(f"operation {_op_name(op)} is not supported by the interval evaluator")


def _monotone_pow(a: Interval, b: Interval) -> Interval:
    cands = [_ball_bounds(_arb(x) ** _arb(y)) for x in (a.lo, a.hi) for y in (b.lo, b.hi)]
    return Interval(min(c[0] for c in cands), max(c[1] for c in cands))


def _op_name(op: int) -> str:
    for k in dir(ca):
        if k.startswith("OP_") and getattr(ca, k) == op:
            return k
    return f"op {op}"


def sx_function(fn: ca.Function) -> ca.Function:
    """An SX version of ``fn`` (``expand`` an MX Function); raises ValueError if impossible."""
    if fn.is_a("SXFunction"):
        return fn
    try:
        return fn.expand()
    except RuntimeError as exc:
        raise ValueError(f"{fn.name()} cannot be expanded to SX for interval evaluation: "
                         f"{exc}") from exc


class NonSmooth(EnclosureError):
    """A non-smooth primitive (sign, fabs, floor, fmin/fmax, a comparison, if_else) may have
    its kink in a neighbourhood of the box: the derivative may not exist there."""


class EnclosureBudget(TimeoutError):
    """The time budget ran out inside an enclosure."""


#: Deadline (``time.perf_counter()``) checked inside every enclosure; None: no deadline.
_DEADLINE: list[float | None] = [None]


@dataclass(frozen=True)
class Expr:
    """One node of an exact expression graph (:mod:`verification._symdiff`) as a scalar
    function of ``n_vars`` entries (the box). Constants are exact, as written."""

    graph: _sd.Graph
    node: int
    n_vars: int

    @staticmethod
    def from_function(fn: ca.Function) -> Expr:
        """The first (scalar) output of an SX (or expandable MX) Function."""
        fs = sx_function(fn)
        if fs.n_out() != 1 or fs.nnz_out(0) != 1:
            raise ValueError("enclose: the Function must have one scalar output")
        try:
            g, outs = _sd.from_casadi(fs)
        except _sd.UnsupportedOperation as exc:
            raise EnclosureError(str(exc)) from None
        return Expr(g, outs[0], sum(fs.nnz_in(j) for j in range(fs.n_in())))

    def derivative(self, var: int) -> Expr | None:
        """d/d(entry var), exact and guarded (None: a structural zero)."""
        try:
            d = self.graph.diff(self.node, var)
        except _sd.UnsupportedOperation as exc:
            raise EnclosureError(str(exc)) from None
        return None if d is None else Expr(self.graph, d, self.n_vars)


def _truth(x: Interval) -> int | None:
    """1 when x excludes 0, 0 when x is the point 0, None when undecided."""
    if x.lo > 0 or x.hi < 0:
        return 1
    return 0 if x.lo == x.hi == 0 else None


def _bool_iv(t: int | None) -> Interval:
    return Interval(Fraction(0), Fraction(1)) if t is None else Interval.point(t)


def _compare(op: str, a: Interval, b: Interval) -> Interval:
    if op == "lt":
        return _bool_iv(1 if a.hi < b.lo else (0 if a.lo >= b.hi else None))
    if op == "le":
        return _bool_iv(1 if a.hi <= b.lo else (0 if a.lo > b.hi else None))
    eq = 1 if a.lo == a.hi == b.lo == b.hi else (0 if a.hi < b.lo or b.hi < a.lo else None)
    if op == "eq":
        return _bool_iv(eq)
    return _bool_iv(None if eq is None else 1 - eq)


def _logic(op: str, a: Interval, b: Interval) -> Interval:
    ta, tb = _truth(a), _truth(b)
    if op == "and":
        return _bool_iv(0 if 0 in (ta, tb) else (1 if ta == tb == 1 else None))
    return _bool_iv(1 if 1 in (ta, tb) else (0 if ta == tb == 0 else None))


def _guard(op: str, args: list[Interval]) -> Interval:
    """Guard nodes of the exact derivative (see :mod:`verification._symdiff`)."""
    a = args[0]
    if op == "g_nonzero":
        if _truth(a) == 1:
            return Interval.point(0)
        raise NonSmooth(f"a sign, fabs, comparison or if_else switches where its argument "
                        f"{a!r} is 0: the derivative may not exist")
    if op == "g_nonint":
        if math.ceil(a.lo) > a.hi:
            return Interval.point(0)
        raise NonSmooth(f"floor/ceil jumps at an integer in {a!r}: the derivative may not exist")
    if op == "gsign":
        if _truth(a) == 1:
            return Interval.point(1 if a.lo > 0 else -1)
        raise NonSmooth(f"fabs has its kink where its argument {a!r} is 0: the derivative may "
                        f"not exist")
    if _truth(a) == 1:  # select_neg(d, x, y)
        return args[1] if a.hi < 0 else args[2]
    raise NonSmooth(f"fmin/fmax switches where its arguments are equal ({a!r} contains 0): "
                    f"the derivative may not exist")


_NAMED_UNARY = {v: k for k, v in _sd._UNARY.items()}
_NAMED_BINARY = {"add": ca.OP_ADD, "sub": ca.OP_SUB, "mul": ca.OP_MUL, "div": ca.OP_DIV,
                 "pow": ca.OP_POW, "fmin": ca.OP_FMIN, "fmax": ca.OP_FMAX}


def _two_over_sqrt_pi() -> Interval:
    fl = _flint()
    return Interval(*_ball_bounds(2 / fl.arb.pi().sqrt()))


def _eval_node(node: _sd.Node, args: list[Interval], box: Sequence[Interval]) -> Interval:
    """The enclosure of one node given its arguments' enclosures."""
    op = node.op
    if op == "const":
        return Interval.point(node.const)
    if op == "input":
        return box[node.index]
    if op in _NAMED_BINARY:
        return _binary(_NAMED_BINARY[op], args[0], args[1])
    if op in ("floor", "ceil"):
        f = math.floor if op == "floor" else math.ceil
        return Interval(Fraction(f(args[0].lo)), Fraction(f(args[0].hi)))
    if op == "not":
        t = _truth(args[0])
        return _bool_iv(None if t is None else 1 - t)
    if op in ("lt", "le", "eq", "ne"):
        return _compare(op, args[0], args[1])
    if op in ("and", "or"):
        return _logic(op, args[0], args[1])
    if op == "if_else_zero":
        t = _truth(args[0])
        x = args[1]
        if t is None:
            return Interval(min(x.lo, Fraction(0)), max(x.hi, Fraction(0)))
        return x if t == 1 else Interval.point(0)
    if op in ("g_nonzero", "g_nonint", "gsign", "select_neg"):
        return _guard(op, args)
    if op == "two_over_sqrt_pi":
        return _two_over_sqrt_pi()
    if op in _NAMED_UNARY:
        return _unary(_NAMED_UNARY[op], args[0])
    raise EnclosureError(f"operation {op} is not supported by the interval evaluator")


class _Program:
    """Nodes of an exact expression graph to evaluate on boxes (the needed ones, in order)."""

    def __init__(self, fn: ca.Function | Expr, scalar: bool = True,
                 extra: Sequence[int | None] = ()) -> None:
        if isinstance(fn, Expr):
            self.graph, self.outputs, self.n_vars = fn.graph, [fn.node], fn.n_vars
        else:
            fs = sx_function(fn)
            if scalar and (fs.n_out() != 1 or fs.nnz_out(0) != 1):
                raise ValueError("enclose: the Function must have one scalar output")
            try:
                self.graph, self.outputs = _sd.from_casadi(fs)
            except _sd.UnsupportedOperation as exc:
                raise EnclosureError(str(exc)) from None
            self.n_vars = sum(fs.nnz_in(j) for j in range(fs.n_in()))
        self.targets = list(self.outputs) + [k for k in extra if k is not None]
        self.extra = list(extra)
        need: set[int] = set()
        stack = list(self.targets)
        while stack:
            k = stack.pop()
            if k not in need:
                need.add(k)
                stack.extend(self.graph.nodes[k].args)
        self.order = sorted(need)

    @property
    def n_out(self) -> int:
        return len(self.outputs)

    def _values(self, box: Sequence[Interval]) -> dict[int, Interval]:
        vals: dict[int, Interval] = {}
        nodes = self.graph.nodes
        deadline = _DEADLINE[0]
        for count, k in enumerate(self.order):
            if deadline is not None and count % 64 == 0 and time.perf_counter() > deadline:
                raise EnclosureBudget("the time budget ran out inside an enclosure")
            node = nodes[k]
            vals[k] = _eval_node(node, [vals[a] for a in node.args], box)
        return vals

    def run_all(self, box: Sequence[Interval]) -> list[Interval]:
        """Enclosures of every nonzero of the first output (structural zeros are 0)."""
        vals = self._values(box)
        return [vals[k] for k in self.outputs]

    def run_with_extra(self, box: Sequence[Interval]) -> tuple[Interval, list[Interval]]:
        """The first output and the extra nodes (None: the point 0)."""
        vals = self._values(box)
        zero = Interval.point(0)
        return vals[self.outputs[0]], [zero if k is None else vals[k] for k in self.extra]

    def run(self, box: Sequence[Interval]) -> Interval:
        return self.run_all(box)[0]


class _Refined:
    """Naive enclosure tightened by the mean-value form and the monotonicity test.

    With G_j an enclosure of the partial derivative in entry j over the box B
    and m its midpoint: f(B) is inside f(m) + sum_j G_j (B_j - m_j) (mean-value
    theorem); where G_j >= 0 (<= 0) the maximum over B is attained on the upper
    (lower) face in j, so the upper end is the enclosure over that face, and
    symmetrically for the minimum. Each is intersected with the naive enclosure.
    The partial derivatives are the exact, guarded symbolic derivatives of
    :mod:`verification._symdiff` (not CasADi's AD, which gives ``sign`` the
    derivative 0): where one may not exist on the box (a kink of a non-smooth
    primitive), :class:`NonSmooth` is raised and the naive enclosure stands.
    """

    def __init__(self, prog: _Program, active: Sequence[int]) -> None:
        self.prog = prog
        g, node = prog.graph, prog.outputs[0]
        # every entry the expression references (not only the split ones): the mean-value
        # form needs all of them; an entry of zero width adds nothing
        self.active = sorted(set(active) | g.inputs_of(node))
        self.grad = None
        if not self.active:
            return
        grads = [g.diff(node, j) for j in self.active]
        self.grad = _Program(Expr(g, node, prog.n_vars), extra=grads)

    def run(self, box: Sequence[Interval], mid_value: Interval | None) -> Interval:
        e = self.prog.run(box)
        if self.grad is None or mid_value is None:
            return e
        try:
            _, G = self.grad.run_with_extra(box)
        except EnclosureError:
            return e
        mid = [(b.lo + b.hi) / 2 for b in box]
        mv = mid_value
        for g, j in zip(G, self.active, strict=True):
            mv = mv + g * Interval(box[j].lo - mid[j], box[j].hi - mid[j])
        lo, hi = max(e.lo, mv.lo), min(e.hi, mv.hi)
        up, down = list(box), list(box)
        changed = False
        for g, j in zip(G, self.active, strict=True):
            if g.lo >= 0:
                up[j], down[j], changed = Interval.point(box[j].hi), Interval.point(box[j].lo), True
            elif g.hi <= 0:
                up[j], down[j], changed = Interval.point(box[j].lo), Interval.point(box[j].hi), True
        if changed:
            try:
                hi = min(hi, self.prog.run(up).hi)
                lo = max(lo, self.prog.run(down).lo)
            except EnclosureError:
                pass
        return Interval(lo, hi) if lo <= hi else e


def enclose(fn: ca.Function | Expr, box: Sequence[Interval],
            max_seconds: float | None = None) -> Interval:
    """Rigorous enclosure of a scalar SX Function (or an :class:`Expr`) over a box.

    Parameters
    ----------
    fn : casadi.Function or Expr
        SX (or expandable MX) Function with one scalar output, or an exact expression.
    box : sequence of Interval
        One interval per input entry (inputs concatenated in order).
    max_seconds : float, optional
        Time budget of this one enclosure (default: none).

    Raises
    ------
    EnclosureError
        When an operation cannot be enclosed on the box (:class:`NonSmooth` where a
        derivative's non-smooth primitive may switch on it).
    EnclosureBudget
        When ``max_seconds`` ran out.
    """
    prev = _flint().ctx.prec
    _flint().ctx.prec = _PREC
    old = _DEADLINE[0]
    if max_seconds is not None:
        _DEADLINE[0] = time.perf_counter() + max_seconds
    try:
        return _Program(fn).run(box)
    finally:
        _flint().ctx.prec = prev
        _DEADLINE[0] = old


@dataclass
class BoundProof:
    """Outcome of :func:`prove_bounds`.

    Attributes
    ----------
    status : {"proved", "violated", "undecided"}
    boxes : int
        Boxes evaluated.
    seconds : float
        Wall time.
    enclosure : tuple of Fraction or None
        Hull of the enclosures of the resolved boxes (the proved range).
    witness : dict or None
        ``point`` (exact rationals as strings and floats) and its point enclosure.
    unresolved : list of dict
        Up to 10 unresolved boxes (budget exhausted) with their enclosures and why.
    reason : str
    """

    status: str
    boxes: int
    seconds: float
    enclosure: tuple[Fraction, Fraction] | None = None
    witness: dict[str, Any] | None = None
    unresolved: list[dict[str, Any]] = field(default_factory=list)
    n_unresolved: int = 0
    reason: str = ""


def _box_dict(box: Sequence[Interval], labels: Sequence[str]) -> dict[str, list[float]]:
    return {lab: [sfloat(b.lo), sfloat(b.hi)] for lab, b in zip(labels, box, strict=True)}


def prove_bounds(fn: ca.Function | Expr, box: Sequence[Interval], *, lower: Fraction | None = None,
                 lower_strict: bool = True, upper: Fraction | None = None,
                 upper_strict: bool = False, active: Sequence[int] | None = None,
                 labels: Sequence[str] | None = None, max_boxes: int = 20000,
                 max_seconds: float = 10.0, candidates: Sequence[Sequence[Fraction]] = (),
                 refine: bool = True) -> BoundProof:
    """Prove ``lower < fn <= upper`` (strictness configurable) on a box by branch and bound.

    Parameters
    ----------
    fn : casadi.Function or Expr
        Scalar SX Function of the concatenated box entries, or an exact expression
        (e.g. the guarded exact derivative :meth:`Expr.derivative`).
    box : sequence of Interval
        The box (one interval per input entry).
    lower, upper : Fraction, optional
        The bounds to prove (None: not required).
    lower_strict, upper_strict : bool
        ``fn > lower`` (default) / ``fn >= lower``; ``fn < upper`` / ``fn <= upper`` (default).
    active : sequence of int, optional
        Entries that may be split (the variables ``fn`` depends on); default all.
    labels : sequence of str, optional
        Names of the entries (for the evidence).
    max_boxes, max_seconds : int, float
        Budget; the time is checked inside every enclosure too (the whole proof
        stops within ``max_seconds`` plus one node's evaluation).
    candidates : sequence of points
        Points evaluated first as potential witnesses (e.g. a sampled argmax).
    refine : bool
        Tighten a box's naive enclosure, when it does not decide, by the
        mean-value form and the monotonicity test (partial derivatives enclosed
        over the box: the exact, guarded symbolic derivatives, never CasADi's AD).

    Returns
    -------
    BoundProof
    """
    labels = list(labels) if labels is not None else [f"v{j}" for j in range(len(box))]
    active = list(range(len(box))) if active is None else list(active)
    prev = _flint().ctx.prec
    _flint().ctx.prec = _PREC
    t0 = time.perf_counter()
    old_deadline = _DEADLINE[0]
    _DEADLINE[0] = t0 + max_seconds
    try:
        try:
            prog = _Program(fn)
        except EnclosureError as exc:  # e.g. an operation the evaluator does not read
            return BoundProof("undecided", 0, time.perf_counter() - t0, None, None, [], 0,
                              f"the function cannot be enclosed: {exc}")
        refined = None
        if refine:
            try:
                refined = _Refined(prog, active)
            except (RuntimeError, ValueError, EnclosureError):
                refined = None
        return _branch_and_bound(prog, list(box), lower, lower_strict, upper, upper_strict,
                                 active, labels, max_boxes, max_seconds, candidates, t0, refined)
    except EnclosureBudget:
        return BoundProof("undecided", 0, time.perf_counter() - t0, None, None,
                          [{"box": _box_dict(box, labels),
                            "enclosure": "not finished: the time budget ran out inside it"}], 1,
                          f"budget exhausted inside one enclosure ({max_seconds:g} s): the "
                          f"expression is too costly to enclose within the budget")
    finally:
        _flint().ctx.prec = prev
        _DEADLINE[0] = old_deadline


def _violates(e: Interval, lower, lower_strict, upper, upper_strict) -> str | None:
    """Which bound a (point) enclosure violates for sure, or None."""
    if lower is not None and (e.hi <= lower if lower_strict else e.hi < lower):
        return "lower"
    if upper is not None and (e.lo >= upper if upper_strict else e.lo > upper):
        return "upper"
    return None


def _holds(e: Interval, lower, lower_strict, upper, upper_strict) -> bool:
    ok_lo = lower is None or (e.lo > lower if lower_strict else e.lo >= lower)
    ok_hi = upper is None or (e.hi < upper if upper_strict else e.hi <= upper)
    return ok_lo and ok_hi


def _point_text(point, labels) -> str:
    return "(" + ", ".join(f"{lab} = {sfloat(q):.17g}" for lab, q in zip(labels, point,
                                                                          strict=True)) + ")"


def _witness(prog, point, bounds, labels, t0, boxes) -> BoundProof | None:
    return _witness_and_value(prog, point, bounds, labels, t0, boxes)[0]


def _witness_and_value(prog, point, bounds, labels, t0, boxes
                       ) -> tuple[BoundProof | None, Interval | None]:
    """(a violation or undefined-point outcome or None, the point enclosure or None)."""
    pbox = [Interval.point(q) for q in point]
    try:
        e = prog.run(pbox)
    except EnclosureError as exc:
        why = (f"at a point of the box {_point_text(point, labels)}: {exc}"
               if isinstance(exc, NonSmooth) else
               f"the function cannot be evaluated at a point of the box ({exc}): "
               f"not defined (or not finite) there")
        return BoundProof("undecided", boxes, time.perf_counter() - t0, None, None,
                          [{"point": {lab: sfloat(q) for lab, q in zip(labels, point,
                                                                      strict=True)},
                            "enclosure": str(exc)}], 1, why), None
    side = _violates(e, *bounds)
    if side is None:
        return None, e
    wit = {"point": {lab: sfloat(q) for lab, q in zip(labels, point, strict=True)},
           "point_exact": {lab: str(q) for lab, q in zip(labels, point, strict=True)},
           "enclosure": [sfloat(e.lo), sfloat(e.hi)],
           "enclosure_exact": [str(e.lo), str(e.hi)], "violates": side}
    return BoundProof("violated", boxes, time.perf_counter() - t0, witness=wit,
                      reason=f"the value at the witness point is enclosed in {e!r}, "
                             f"outside the required range ({side} bound)"), e


def _budget_result(prog, heap, labels, boxes, max_boxes, max_seconds, t0) -> BoundProof:
    """UNDECIDED with (up to 10 of) the unresolved boxes and why they stayed open."""
    unresolved = []
    kinks = 0
    _DEADLINE[0] = time.perf_counter() + 1.0  # a short grace for the evidence
    for _, _, b in heap[:10]:
        try:
            e = prog.run(b)
            enc = [sfloat(e.lo), sfloat(e.hi)]
        except (EnclosureError, EnclosureBudget) as exc:
            kinks += isinstance(exc, NonSmooth)
            enc = str(exc)
        unresolved.append({"box": _box_dict(b, labels), "enclosure": enc})
    cause = ("some contain a possible kink of a non-smooth primitive (the derivative may not "
             "exist there)" if kinks else
             "their interval enclosures still cross the bound (dependency/wrapping effect of "
             "naive interval arithmetic)")
    why = (f"budget exhausted ({boxes} boxes of {max_boxes}, "
           f"{time.perf_counter() - t0:.1f} s of {max_seconds:g} s) with "
           f"{len(heap)} boxes unresolved: {cause}")
    return BoundProof("undecided", boxes, time.perf_counter() - t0, None, None,
                      unresolved, len(heap), why)


def _try_candidates(prog, box, candidates, bounds, labels, t0
                    ) -> tuple[BoundProof | None, BoundProof | None]:
    """(a final outcome at a candidate point or None, an undefined-point outcome or None)."""
    undefined = None
    for cand in candidates:
        if all(b.lo <= q <= b.hi for b, q in zip(box, cand, strict=True)):
            hit = _witness(prog, cand, bounds, labels, t0, 0)
            if hit is not None and (hit.status == "violated" or "may not exist" in hit.reason):
                return hit, None  # a witness, or a kink of a non-smooth primitive at a point
            undefined = undefined or hit
    return None, undefined


class _BnB:
    """State of one branch and bound: the heap of open boxes and the proved hull."""

    def __init__(self, prog, box, bounds, active, labels, t0, refined) -> None:
        self.prog, self.bounds, self.active, self.labels = prog, bounds, active, labels
        self.t0, self.refined = t0, refined
        self.scale = [max(b.width, Fraction(1, 10**12)) for b in box]
        self.heap: list[tuple[float, int, list[Interval]]] = [(0.0, 0, box)]
        self.counter = 1
        self.boxes = 0
        self.hull: tuple[Fraction, Fraction] | None = None
        self.undefined: BoundProof | None = None

    def _resolved(self, e: Interval) -> None:
        lo, hi = (e.lo, e.hi) if self.hull is None else (min(self.hull[0], e.lo),
                                                         max(self.hull[1], e.hi))
        self.hull = (lo, hi)

    def step(self, b: list[Interval]) -> BoundProof | None:
        """Resolve, refute or split one box; a final outcome or None."""
        try:
            e, why_open = self.prog.run(b), None
        except EnclosureError as exc:
            e, why_open = None, str(exc)
        if e is not None and _holds(e, *self.bounds):
            self._resolved(e)
            return None
        mid = [(x.lo + x.hi) / 2 for x in b]
        hit, mid_e = _witness_and_value(self.prog, mid, self.bounds, self.labels, self.t0,
                                        self.boxes)
        if hit is not None and hit.status == "violated":
            return hit
        if hit is not None:  # not defined at the midpoint: keep it as the reason, do not split
            self.undefined = self.undefined or hit
            return None
        if self.refined is not None and e is not None:
            e2 = self.refined.run(b, mid_e)
            if _holds(e2, *self.bounds):
                self._resolved(e2)
                return None
        widths = [(b[j].width / self.scale[j], j) for j in self.active]
        if not widths or max(widths)[0] == 0:
            # a point box that is neither proved nor violated: cannot be decided
            enc = why_open or f"[{sfloat(e.lo)!r}, {sfloat(e.hi)!r}]"
            return BoundProof("undecided", self.boxes, time.perf_counter() - self.t0, None,
                              None, [{"box": _box_dict(b, self.labels), "enclosure": enc}], 1,
                              "a degenerate box cannot be separated from the bound")
        w, j = max(widths)
        left, right = list(b), list(b)
        left[j] = Interval(b[j].lo, mid[j])
        right[j] = Interval(mid[j], b[j].hi)
        for part in (left, right):
            heapq.heappush(self.heap, (-float(w), self.counter, part))
            self.counter += 1
        return None


def _branch_and_bound(prog, box, lower, lower_strict, upper, upper_strict, active, labels,
                      max_boxes, max_seconds, candidates, t0, refined=None) -> BoundProof:
    bounds = (lower, lower_strict, upper, upper_strict)
    final, undefined = _try_candidates(prog, box, candidates, bounds, labels, t0)
    if final is not None:
        return final
    s = _BnB(prog, box, bounds, active, labels, t0, refined)
    s.undefined = undefined
    while s.heap:
        if s.boxes >= max_boxes or time.perf_counter() - t0 > max_seconds:
            return _budget_result(prog, s.heap, labels, s.boxes, max_boxes, max_seconds, t0)
        item = heapq.heappop(s.heap)
        s.boxes += 1
        try:
            out = s.step(item[2])
        except EnclosureBudget:  # the deadline passed inside this box's enclosure
            heapq.heappush(s.heap, item)
            return _budget_result(prog, s.heap, labels, s.boxes, max_boxes, max_seconds, t0)
        if out is not None:
            return out
    if s.undefined is not None:
        s.undefined.boxes, s.undefined.seconds = s.boxes, time.perf_counter() - t0
        return s.undefined
    return BoundProof("proved", s.boxes, time.perf_counter() - t0, s.hull,
                      reason=f"every one of the resolved boxes is enclosed in the required "
                             f"range ({s.boxes} boxes evaluated)")
