"""Rigorous arb-ball evaluation of a CasADi SX step, with forward-mode interval derivatives.

Used by :mod:`verification.certificate` (the closed-loop certificate). The
instruction list of an SX :class:`casadi.Function` is evaluated on python-flint
``arb`` balls (a ball contains the real value of every node for every input in
the input balls):

* a constant ``c`` of the graph is the ball containing both the double ``c``
  and the shortest decimal that round-trips it (equations.md section 10: the
  proof covers both readings);
* a comparison is 1, 0, or *undecided* (the ball [0, 1]); ``if_else_zero``
  with an undecided condition is the hull of 0 and its value, ``sign`` of a
  ball containing 0 (but not equal to 0) is [-1, 1]: value enclosures stay
  rigorous;
* with ``tangents`` (forward mode, one list of seeds per input entry) each node
  also carries enclosures of its directional derivatives. They enclose the
  Clarke generalized derivative of every locally Lipschitz primitive
  (``fabs`` at 0: [-1, 1] dx; ``fmax``/``fmin`` at a tie: the hull of both
  tangents); a primitive that is not Lipschitz on the balls (``sign``,
  ``floor``, ``if_else_zero`` with an undecided condition, a fractional power
  or ``sqrt`` at 0) raises :class:`NonSmoothError` naming it. Hence the
  derivative enclosure is valid for the mean-value inclusion of Clarke's
  theorem (see docs/certificate.md).
"""

from __future__ import annotations

from collections.abc import Sequence
from fractions import Fraction

import casadi as ca

__all__ = ["ArbProgram", "NonSmoothError", "EnclosureLost", "const_ball", "const_reading",
           "flint_module", "sq_up", "norm2_up"]


class NonSmoothError(ArithmeticError):
    """A non-Lipschitz primitive is active (or undecided) on the balls of a derivative pass."""


class EnclosureLost(ArithmeticError):
    """An enclosure became non-finite (overflow, division by a ball containing 0, ...)."""


def flint_module():
    """The python-flint module (imported lazily: it is only needed by the certificate)."""
    import flint

    return flint


def const_ball(c: float):
    """The arb ball containing the double ``c`` and ``Fraction(repr(c))``."""
    fl = flint_module()
    a = fl.arb(c)
    q = Fraction(repr(float(c)))
    b = fl.arb(fl.fmpq(q.numerator, q.denominator))
    return a.union(b)


def const_reading(c: float, reading: str):
    """The constant ``c`` in one reading: ``"double"``, ``"decimal"`` or ``"ball"`` (both)."""
    fl = flint_module()
    if reading == "double":
        return fl.arb(float(c))
    if reading == "decimal":
        q = Fraction(repr(float(c)))
        return fl.arb(fl.fmpq(q.numerator, q.denominator))
    return const_ball(c)


def sq_up(x):
    """An exact upper bound of x^2 (x an arb ball, possibly containing 0)."""
    u = abs(x).upper()
    return (u * u).upper()


def norm2_up(xs) -> object:
    """An exact upper bound of the Euclidean norm of a sequence of balls."""
    fl = flint_module()
    return sum((sq_up(x) for x in xs), fl.arb(0)).upper().sqrt().upper()


def _undecided():
    fl = flint_module()
    return fl.arb(0.5, 0.5)


def _cmp_lt(a, b):
    fl = flint_module()
    if a < b:
        return fl.arb(1)
    if a >= b:
        return fl.arb(0)
    return _undecided()


def _cmp_le(a, b):
    fl = flint_module()
    if a <= b:
        return fl.arb(1)
    if a > b:
        return fl.arb(0)
    return _undecided()


def _is_one(c) -> bool:
    return c.is_exact() and c == 1


def _is_zero(c) -> bool:
    return c.is_exact() and c == 0


def _sign(x):
    fl = flint_module()
    if x > 0:
        return fl.arb(1)
    if x < 0:
        return fl.arb(-1)
    if _is_zero(x):
        return fl.arb(0)
    return fl.arb(0, 1)


def _pow_value(x, p):
    """x^p for a constant exponent ball p."""
    fl = flint_module()
    if p.is_exact() and p.is_integer():
        k = int(p.unique_fmpz())
        return x ** k
    if x > 0:
        return x ** p
    if p > 0 and x >= 0:  # x contains 0: x^p on [0, hi] is [0, hi^p]
        hi = x.upper()
        return fl.arb(0).union(hi ** p if hi > 0 else fl.arb(0))
    raise EnclosureLost(f"x^{p.mid()} of a ball not > 0 ({x.str(5)})")


class ArbProgram:
    """The instruction list of an SX Function, evaluated on arb balls.

    Parameters
    ----------
    fn : casadi.Function
        An SX Function (MX Functions are expanded).
    reading : {"ball", "double", "decimal"}
        How a graph constant is read: the ball containing both (default), the
        double exactly, or its shortest decimal exactly (equations.md section 10).
    """

    def __init__(self, fn: ca.Function, reading: str = "ball") -> None:
        if not fn.is_a("SXFunction"):
            fn = fn.expand()
        self.fn = fn
        self.offsets = [0]
        for j in range(fn.n_in()):
            self.offsets.append(self.offsets[-1] + fn.nnz_in(j))
        self.out_offsets = [0]
        for j in range(fn.n_out()):
            self.out_offsets.append(self.out_offsets[-1] + fn.nnz_out(j))
        self.code = []
        for k in range(fn.n_instructions()):
            op = fn.instruction_id(k)
            const = (const_reading(float(fn.instruction_constant(k)), reading)
                     if op == ca.OP_CONST else None)
            self.code.append((op, tuple(fn.instruction_input(k)),
                              tuple(fn.instruction_output(k)), const))

    @property
    def n_in(self) -> int:
        """Total number of input entries."""
        return self.offsets[-1]

    @property
    def n_out(self) -> int:
        """Total number of output entries (all outputs concatenated)."""
        return self.out_offsets[-1]

    def run(self, inputs: Sequence, tangents: Sequence | None = None,
            ties: Sequence[int] | None = None):
        """Evaluate on balls.

        Parameters
        ----------
        inputs : sequence of arb
            One ball per input entry (inputs concatenated).
        tangents : sequence of (list of arb or None), optional
            Seeds per input entry (all lists of the same length d; None = 0).
        ties : sequence of {0, 1}, optional
            Selection at the undecided ``fmax``/``fmin`` ties, in the order they occur:
            the tangent of the first (0) or second (1) argument instead of the hull of
            both. One choice per tie gives the Jacobian of one smooth selection of the
            piecewise-smooth step; the hull over all 2^t choices encloses the Clarke
            Jacobian (Scholtes 2012, Prop. 4.1.1; docs/certificate.md section 5). The
            number of ties met is left in ``self.last_ties``.

        Returns
        -------
        (values, tangents)
            Lists over the concatenated output entries; tangents None without seeds.

        Raises
        ------
        EnclosureLost, NonSmoothError
        """
        fl = flint_module()
        zero = fl.arb(0)
        w: dict[int, object] = {}
        dw: dict[int, object] = {}
        fwd = tangents is not None
        out = [zero] * self.n_out
        dout = [None] * self.n_out if fwd else None
        n_ties = 0
        for op, ins, outs, const in self.code:
            if op == ca.OP_CONST:
                w[outs[0]] = const
                if fwd:
                    dw[outs[0]] = None
                continue
            if op == ca.OP_INPUT:
                idx = self.offsets[ins[0]] + ins[1]
                w[outs[0]] = inputs[idx]
                if fwd:
                    dw[outs[0]] = tangents[idx]
                continue
            if op == ca.OP_OUTPUT:
                idx = self.out_offsets[outs[0]] + outs[1]
                out[idx] = w[ins[0]]
                if fwd:
                    dout[idx] = dw[ins[0]]
                continue
            a = w[ins[0]]
            b = w[ins[1]] if len(ins) >= 2 else None
            w[outs[0]] = _value(op, a, b)
            if fwd:
                db_ = dw[ins[1]] if len(ins) >= 2 else None
                if op in (ca.OP_FMAX, ca.OP_FMIN) and not (a > b or b > a):
                    if ties is not None and n_ties < len(ties):
                        dw[outs[0]] = db_ if ties[n_ties] else dw[ins[0]]
                        n_ties += 1
                        continue
                    n_ties += 1
                dw[outs[0]] = _tangent(op, a, b, w[outs[0]], dw[ins[0]], db_)
        self.last_ties = n_ties
        for v in out:
            if not v.is_finite():
                raise EnclosureLost("an output enclosure is not finite")
        return out, dout


def _value(op: int, a, b):
    if op == ca.OP_ADD:
        return a + b
    if op == ca.OP_SUB:
        return a - b
    if op == ca.OP_MUL:
        return a * b
    if op == ca.OP_DIV:
        return a / b
    if op == ca.OP_NEG:
        return -a
    if op == ca.OP_SQ:
        return a * a if not (a.lower() < 0 < a.upper()) else (a * a).nonnegative_part()
    if op == ca.OP_TWICE:
        return 2 * a
    if op == ca.OP_INV:
        return 1 / a
    if op == ca.OP_ASSIGN:
        return a
    if op == ca.OP_EXP:
        return a.exp()
    if op == ca.OP_COS:
        return a.cos()
    if op == ca.OP_SIN:
        return a.sin()
    if op == ca.OP_TANH:
        return a.tanh()
    if op == ca.OP_ATAN:
        return a.atan()
    if op == ca.OP_SQRT:
        return a.sqrt() if a > 0 else a.nonnegative_part().sqrt()
    if op == ca.OP_LOG:
        return a.log()
    if op == ca.OP_FABS:
        return abs(a)
    if op == ca.OP_SIGN:
        return _sign(a)
    if op in (ca.OP_CONSTPOW, ca.OP_POW):
        return _pow_value(a, b)
    if op == ca.OP_FMAX:
        return a.max(b)
    if op == ca.OP_FMIN:
        return a.min(b)
    if op == ca.OP_LT:
        return _cmp_lt(a, b)
    if op == ca.OP_LE:
        return _cmp_le(a, b)
    if op == ca.OP_NOT:
        return 1 - a
    if op == ca.OP_IF_ELSE_ZERO:
        if _is_one(a):
            return b
        if _is_zero(a):
            return 0 * b
        return b.union(0)
    raise EnclosureLost(f"operation {_op_name(op)} is not supported by the arb evaluator")


def _scale(d, f):
    return None if d is None else [f * x for x in d]


def _lin(da, db, fa, fb):
    """fa * da + fb * db (either tangent may be None)."""
    if da is None and db is None:
        return None
    if da is None:
        return [fb * y for y in db]
    if db is None:
        return [fa * x for x in da]
    return [fa * x + fb * y for x, y in zip(da, db, strict=True)]


def _hull(da, db):
    fl = flint_module()
    if da is None and db is None:
        return None
    n = len(da if da is not None else db)
    da = da or [fl.arb(0)] * n
    db = db or [fl.arb(0)] * n
    return [x.union(y) for x, y in zip(da, db, strict=True)]


def _tangent(op: int, a, b, val, da, db):
    fl = flint_module()
    if da is None and db is None:
        return None
    if op == ca.OP_ADD:
        return _lin(da, db, 1, 1)
    if op == ca.OP_SUB:
        return _lin(da, db, 1, -1)
    if op == ca.OP_MUL:
        return _lin(da, db, b, a)
    if op == ca.OP_DIV:
        return _lin(da, db, 1 / b, -a / (b * b))
    if op == ca.OP_NEG:
        return _scale(da, -1)
    if op == ca.OP_SQ:
        return _scale(da, 2 * a)
    if op == ca.OP_TWICE:
        return _scale(da, 2)
    if op == ca.OP_INV:
        return _scale(da, -1 / (a * a))
    if op == ca.OP_ASSIGN:
        return da
    if op == ca.OP_EXP:
        return _scale(da, val)
    if op == ca.OP_COS:
        return _scale(da, -a.sin())
    if op == ca.OP_SIN:
        return _scale(da, a.cos())
    if op == ca.OP_TANH:
        return _scale(da, 1 - val * val)
    if op == ca.OP_ATAN:
        return _scale(da, 1 / (1 + a * a))
    if op == ca.OP_SQRT:
        if not a > 0:
            raise NonSmoothError(f"sqrt at a ball not > 0 ({a.str(5)})")
        return _scale(da, 1 / (2 * val))
    if op == ca.OP_LOG:
        return _scale(da, 1 / a)
    if op == ca.OP_FABS:
        return _scale(da, _sign(a) if (a > 0 or a < 0) else fl.arb(0, 1))
    if op in (ca.OP_CONSTPOW, ca.OP_POW):
        if db is not None:
            raise NonSmoothError("x^y with a variable exponent")
        if b.is_exact() and b.is_integer():
            k = int(b.unique_fmpz())
            return _scale(da, k * a ** (k - 1)) if k != 0 else None
        if not a > 0:
            raise NonSmoothError(f"x^{b.mid()} at a ball not > 0 ({a.str(5)}): not Lipschitz")
        return _scale(da, b * a ** (b - 1))
    if op in (ca.OP_FMAX, ca.OP_FMIN):
        first = (a > b) if op == ca.OP_FMAX else (a < b)
        second = (b > a) if op == ca.OP_FMAX else (b < a)
        if first:
            return da
        if second:
            return db
        return _hull(da, db)
    if op in (ca.OP_LT, ca.OP_LE):
        if not (_is_one(val) or _is_zero(val)):  # a step of the seeded inputs: a jump
            raise NonSmoothError("a comparison of the seeded inputs is undecided on the balls "
                                 "(a switching surface crosses them)")
        return None
    if op == ca.OP_NOT:
        return None
    if op == ca.OP_IF_ELSE_ZERO:
        if _is_one(a):
            return db
        if _is_zero(a):
            return None
        raise NonSmoothError("if_else with an undecided condition (a switching surface "
                             "crosses the balls)")
    if op == ca.OP_SIGN:
        if a > 0 or a < 0:
            return None
        raise NonSmoothError(f"sign of a ball containing 0 ({a.str(5)})")
    raise NonSmoothError(f"no derivative rule for {_op_name(op)}")


def _op_name(op: int) -> str:
    for k in dir(ca):
        if k.startswith("OP_") and getattr(ca, k) == op:
            return k
    return f"op {op}"
