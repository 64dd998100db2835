"""Exact expression graphs: read from CasADi SX, differentiated symbolically (private).

The interval proofs of Assumptions 1-2 and of the structure of class (1)
(equations.md sections 1, 8, 10) decide on the expression *as written*: the
constants of the plant's SX graph as the shortest decimals of their doubles
(``Fraction(repr(c))``), carried exactly, never folded in doubles. CasADi's
own ``jacobian`` folds constants in doubles (``0.1 u + 0.7 u`` becomes
``0.7999999999999999``) and gives ``sign``, ``floor`` and ``if_else`` the
derivative 0 even where none exists; this module differentiates the graph
itself.

A :class:`Graph` is a list of :class:`Node` (topologically ordered, hash-consed)
with exact Fraction constants. :meth:`Graph.diff` is forward-mode symbolic
differentiation; it returns ``None`` for a node that does not depend on the
variable (a *structural* zero, a proof of independence). A non-smooth
primitive gets a *guard* node in the derivative, which the interval evaluator
(:mod:`verification.intervals`) raises on when the primitive's kink may lie in
a neighbourhood of the box:

* ``sign(a)``, ``fabs(a)``: ``a`` must exclude 0 strictly;
* ``floor(a)``, ``ceil(a)``: no integer in ``[a]``;
* ``fmin(a, b)``, ``fmax(a, b)``: ``a - b`` must exclude 0 strictly;
* comparisons ``a < b`` etc.: ``a - b`` must exclude 0 strictly;
* ``if_else_zero(c, x)``: the truth of ``c`` must be locally constant.

A guard also carries the derivative of its argument, so that evaluating it
checks that the argument is itself smooth (hence continuous) around the box: a
jump of the argument just outside the box could otherwise cross the kink.

A guard only appears where the argument depends on the variable: ``sign(y)``
is constant in ``u`` whatever ``y``. :func:`is_identically_zero` proves an
expression identically zero by exact polynomial normalization over its
non-polynomial sub-terms (atoms), e.g. ``2 sin(u) cos(u) - 2 cos(u) sin(u)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import casadi as ca

__all__: list[str] = []

#: CasADi operations read into a Graph, by name.
_UNARY = {ca.OP_NEG: "neg", ca.OP_SQ: "sq", ca.OP_TWICE: "twice", ca.OP_INV: "inv",
          ca.OP_FABS: "fabs", ca.OP_SIGN: "sign", ca.OP_ASSIGN: "assign", ca.OP_COS: "cos",
          ca.OP_SIN: "sin", ca.OP_EXP: "exp", ca.OP_LOG: "log", ca.OP_SQRT: "sqrt",
          ca.OP_TANH: "tanh", ca.OP_ATAN: "atan", ca.OP_SINH: "sinh", ca.OP_ASINH: "asinh",
          ca.OP_ERF: "erf", ca.OP_COSH: "cosh", ca.OP_FLOOR: "floor", ca.OP_CEIL: "ceil",
          ca.OP_NOT: "not"}
_BINARY = {ca.OP_ADD: "add", ca.OP_SUB: "sub", ca.OP_MUL: "mul", ca.OP_DIV: "div",
           ca.OP_POW: "pow", ca.OP_CONSTPOW: "pow", ca.OP_FMIN: "fmin", ca.OP_FMAX: "fmax",
           ca.OP_LT: "lt", ca.OP_LE: "le", ca.OP_EQ: "eq", ca.OP_NE: "ne", ca.OP_AND: "and",
           ca.OP_OR: "or", ca.OP_IF_ELSE_ZERO: "if_else_zero"}
#: Operations whose value is a truth value (0 or 1).
BOOLEAN = frozenset({"lt", "le", "eq", "ne", "not", "and", "or"})
#: Guard operations (value 0 where the guarded primitive is smooth, else the evaluator raises).
GUARDS = frozenset({"g_nonzero", "g_nonint"})
#: Cap of the polynomial normal form (terms) before is_identically_zero gives up.
_MAX_TERMS = 4000


class UnsupportedOperation(ValueError):
    """The graph holds an operation this module does not read."""


@dataclass(frozen=True)
class Node:
    """One operation: ``op`` on the nodes ``args``; ``const`` for ``"const"``, ``index`` for
    ``"input"`` (the entry of the concatenated inputs)."""

    op: str
    args: tuple[int, ...] = ()
    const: Fraction | None = None
    index: int | None = None


class Graph:
    """A hash-consed expression DAG with exact constants (see the module docstring)."""

    def __init__(self) -> None:
        self.nodes: list[Node] = []
        self._ids: dict[Node, int] = {}
        self._diff: dict[tuple[int, int], int | None] = {}

    def add(self, op: str, *args: int, const: Fraction | None = None,
            index: int | None = None) -> int:
        """The id of the node ``op(args)`` (an existing one when the same)."""
        node = Node(op, tuple(args), const, index)
        got = self._ids.get(node)
        if got is None:
            got = len(self.nodes)
            self.nodes.append(node)
            self._ids[node] = got
        return got

    def const(self, q: Fraction | int) -> int:
        return self.add("const", const=Fraction(q))

    def is_const(self, k: int, q: Fraction | int | None = None) -> bool:
        n = self.nodes[k]
        return n.op == "const" and (q is None or n.const == q)

    # -- smart constructors (exact constant folding only) -------------------------------
    def plus(self, a: int | None, b: int | None) -> int | None:
        if a is None or self.is_const(a, 0):
            return b
        if b is None or self.is_const(b, 0):
            return a
        return self.add("add", a, b)

    def times(self, a: int, b: int) -> int:
        if self.is_const(a, 1):
            return b
        if self.is_const(b, 1):
            return a
        return self.add("mul", a, b)

    def scaled(self, factor: int, d: int | None) -> int | None:
        """``factor * d`` (None stays None: a structural zero)."""
        return None if d is None else self.times(factor, d)

    def diff(self, k: int, var: int) -> int | None:
        """The node of d(node k)/d(input var), or None when node k does not depend on it."""
        key = (k, var)
        if key not in self._diff:
            for j in range(k + 1):  # forward order: every argument first
                if (j, var) not in self._diff:
                    self._diff[(j, var)] = _diff_node(self, j, var)
        return self._diff[key]

    def depends(self, k: int, var: int) -> bool:
        return self.diff(k, var) is not None

    def inputs_of(self, k: int) -> set[int]:
        """The input entries node k references (structurally, guards included)."""
        seen: set[int] = set()
        out: set[int] = set()
        stack = [k]
        while stack:
            j = stack.pop()
            if j in seen:
                continue
            seen.add(j)
            node = self.nodes[j]
            if node.op == "input":
                out.add(node.index)
            stack.extend(node.args)
        return out


def from_casadi(fn: ca.Function) -> tuple[Graph, list[int]]:
    """Read an SX Function into a Graph; returns the graph and the nodes of output 0.

    Inputs are numbered by their entries concatenated in order; a structural zero of the
    output is the constant 0. Constants are ``Fraction(repr(c))`` (equations.md section 10).

    Raises
    ------
    UnsupportedOperation
        For an operation this module does not read (e.g. ``atan2``).
    """
    g = Graph()
    offsets = [0]
    for j in range(fn.n_in()):
        offsets.append(offsets[-1] + fn.nnz_in(j))
    work: dict[int, int] = {}
    n_out = fn.nnz_out(0)
    out = [g.const(0)] * n_out
    for k in range(fn.n_instructions()):
        op = fn.instruction_id(k)
        ins, outs = list(fn.instruction_input(k)), list(fn.instruction_output(k))
        if op == ca.OP_CONST:
            work[outs[0]] = g.const(Fraction(repr(float(fn.instruction_constant(k)))))
        elif op == ca.OP_INPUT:
            work[outs[0]] = g.add("input", index=offsets[ins[0]] + ins[1])
        elif op == ca.OP_OUTPUT:
            if outs[0] == 0:
                out[outs[1]] = work[ins[0]]
        elif op in _BINARY:
            work[outs[0]] = g.add(_BINARY[op], work[ins[0]], work[ins[1]])
        elif op in _UNARY:
            work[outs[0]] = g.add(_UNARY[op], work[ins[0]])
        else:
            raise UnsupportedOperation(f"operation {_op_name(op)} is not supported by the "
                                       f"exact expression graph (interval proofs)")
    return g, out


def _op_name(op: int) -> str:
    for k in dir(ca):
        if k.startswith("OP_") and getattr(ca, k) == op:
            return k
    return f"op {op}"


def _truth_guard(g: Graph, c: int, var: int) -> int | None:
    """A node that is 0 where the truth of ``c`` is locally constant in ``var`` (else raises)."""
    if not g.depends(c, var):
        return None
    if g.nodes[c].op in BOOLEAN:
        return g.diff(c, var)  # the comparisons' own guards
    return g.add("g_nonzero", c, g.diff(c, var))


def _diff_smooth_unary(g: Graph, k: int, op: str, a: int, da: int) -> int:
    """d op(a) = op'(a) da for the smooth unary operations."""
    if op == "neg":
        return g.add("neg", da)
    if op == "assign":
        return da
    if op == "twice":
        return g.add("twice", da)
    if op == "sq":
        return g.times(g.add("twice", a), da)
    if op == "inv":
        return g.add("neg", g.times(g.add("sq", k), da))
    if op == "exp":
        return g.times(k, da)
    if op == "log":
        return g.add("div", da, a)
    if op == "sqrt":
        return g.add("div", da, g.add("twice", k))
    if op == "sin":
        return g.times(g.add("cos", a), da)
    if op == "cos":
        return g.add("neg", g.times(g.add("sin", a), da))
    if op == "tanh":
        return g.times(g.add("sub", g.const(1), g.add("sq", k)), da)
    if op == "atan":
        return g.add("div", da, g.add("add", g.const(1), g.add("sq", a)))
    if op == "sinh":
        return g.times(g.add("cosh", a), da)
    if op == "cosh":
        return g.times(g.add("sinh", a), da)
    if op == "asinh":
        return g.add("div", da, g.add("sqrt", g.add("add", g.const(1), g.add("sq", a))))
    if op == "erf":
        return g.times(g.add("two_over_sqrt_pi"), g.times(g.add("exp", g.add("neg", g.add(
            "sq", a))), da))
    raise UnsupportedOperation(f"no derivative rule for {op}")


def _diff_unary(g: Graph, k: int, var: int) -> int | None:
    node = g.nodes[k]
    a = node.args[0]
    da = g.diff(a, var)
    if da is None:
        return None
    # a guard carries da too: evaluating it checks that a itself is smooth (so continuous)
    # around the box, else a jump of a could cross the kink just outside the box
    if node.op == "sign":
        return g.add("g_nonzero", a, da)
    if node.op in ("floor", "ceil"):
        return g.add("g_nonint", a, da)
    if node.op == "fabs":
        return g.times(g.add("gsign", a), da)
    if node.op == "not":
        return _truth_guard(g, a, var)
    return _diff_smooth_unary(g, k, node.op, a, da)


def _diff_pow(g: Graph, k: int, a: int, b: int, da: int | None, db: int | None) -> int | None:
    if db is None and g.is_const(b):
        p = g.nodes[b].const
        return g.scaled(g.times(b, g.add("pow", a, g.const(p - 1))), da)
    # d a^b = a^b (db log a + b da / a)
    t1 = None if db is None else g.times(db, g.add("log", a))
    t2 = None if da is None else g.add("div", g.times(b, da), a)
    return g.times(k, g.plus(t1, t2))


def _diff_binary(g: Graph, k: int, var: int) -> int | None:
    node = g.nodes[k]
    a, b = node.args
    da, db = g.diff(a, var), g.diff(b, var)
    op = node.op
    if op == "if_else_zero":
        dx = None if db is None else g.add("if_else_zero", a, db)
        return g.plus(dx, _truth_guard(g, a, var))
    if da is None and db is None:
        return None
    if op == "add":
        return g.plus(da, db)
    if op == "sub":
        if da is None:
            return g.add("neg", db)
        return da if db is None else g.add("sub", da, db)
    if op == "mul":
        return g.plus(None if da is None else g.times(da, b),
                      None if db is None else g.times(a, db))
    if op == "div":
        t1 = None if da is None else g.add("div", da, b)
        t2 = None if db is None else g.add("neg", g.add("div", g.times(k, db), b))
        return g.plus(t1, t2)
    if op == "pow":
        return _diff_pow(g, k, a, b, da, db)
    if op in ("fmin", "fmax"):
        zero = g.const(0)
        da0 = zero if da is None else da
        db0 = zero if db is None else db
        first, second = (da0, db0) if op == "fmin" else (db0, da0)
        # fmin: a - b < 0 -> da, > 0 -> db; the evaluator raises where a - b may be 0
        return g.add("select_neg", g.add("sub", a, b), first, second)
    if op in ("lt", "le", "eq", "ne"):
        zero = g.const(0)
        return g.add("g_nonzero", g.add("sub", a, b), g.add("sub", zero if da is None else da,
                                                             zero if db is None else db))
    if op in ("and", "or"):
        return g.plus(_truth_guard(g, a, var), _truth_guard(g, b, var))
    raise UnsupportedOperation(f"no derivative rule for {op}")


def _diff_node(g: Graph, k: int, var: int) -> int | None:
    node = g.nodes[k]
    if node.op == "input":
        return g.const(1) if node.index == var else None
    if node.op in ("const", "two_over_sqrt_pi", "gsign") or node.op in GUARDS:
        return None  # constant, or constant wherever its guard lets the evaluator through
    if node.op == "select_neg":
        d, x, y = node.args[:3]
        dx, dy, dd = g.diff(x, var), g.diff(y, var), g.diff(d, var)
        if dx is None and dy is None:
            return None
        zero = g.const(0)
        extra = () if dd is None else (dd,)  # the switch d must be smooth around the box
        return g.add("select_neg", d, dx if dx is not None else zero,
                     dy if dy is not None else zero, *extra)
    if len(node.args) == 1:
        return _diff_unary(g, k, var)
    return _diff_binary(g, k, var)


# ---------------------------------------------------------------------------
# identically zero: exact polynomial normal form over atoms
# ---------------------------------------------------------------------------

class _TooLarge(Exception):
    pass


def _poly_mul(p: dict, q: dict) -> dict:
    if len(p) * len(q) > 50 * _MAX_TERMS:
        raise _TooLarge
    out: dict = {}
    for m1, c1 in p.items():
        for m2, c2 in q.items():
            m = tuple(sorted(_merge(m1, m2)))
            out[m] = out.get(m, 0) + c1 * c2
            if len(out) > _MAX_TERMS:
                raise _TooLarge
    return {m: c for m, c in out.items() if c != 0}


def _merge(m1: tuple, m2: tuple) -> list:
    d: dict = dict(m1)
    for atom, e in m2:
        d[atom] = d.get(atom, 0) + e
    return list(d.items())


def _poly_add(p: dict, q: dict, sign: int = 1) -> dict:
    out = dict(p)
    for m, c in q.items():
        out[m] = out.get(m, 0) + sign * c
    return {m: c for m, c in out.items() if c != 0}


def _freeze(p: dict) -> tuple:
    return tuple(sorted(p.items(), key=repr))


def _atom(key: Any) -> dict:
    return {((key, 1),): Fraction(1)}


def _poly_of(g: Graph, k: int, memo: dict[int, dict]) -> dict:
    """The normal form of node k: {monomial: coefficient}, a monomial a sorted tuple of
    (atom, power); atoms are inputs and non-polynomial operations of normalized arguments."""
    if k in memo:
        return memo[k]
    n = g.nodes[k]
    args = [_poly_of(g, a, memo) for a in n.args]
    if n.op == "const":
        p = {(): n.const} if n.const != 0 else {}
    elif n.op == "input":
        p = _atom(("input", n.index))
    elif n.op in ("add", "sub"):
        p = _poly_add(args[0], args[1], 1 if n.op == "add" else -1)
    elif n.op == "neg":
        p = _poly_add({}, args[0], -1)
    elif n.op in ("assign",):
        p = args[0]
    elif n.op == "twice":
        p = _poly_add(args[0], args[0])
    elif n.op == "mul":
        p = _poly_mul(args[0], args[1])
    elif n.op == "sq":
        p = _poly_mul(args[0], args[0])
    elif n.op == "div" and g.is_const(n.args[1]) and g.nodes[n.args[1]].const != 0:
        p = {m: c / g.nodes[n.args[1]].const for m, c in args[0].items()}
    elif n.op == "pow" and g.is_const(n.args[1]) and g.nodes[n.args[1]].const.denominator == 1 \
            and 0 <= g.nodes[n.args[1]].const <= 16:
        p = {(): Fraction(1)}
        for _ in range(int(g.nodes[n.args[1]].const)):
            p = _poly_mul(p, args[0])
    else:
        p = _atom((n.op, n.const, tuple(_freeze(a) for a in args)))
    memo[k] = p
    return p


def is_identically_zero(g: Graph, k: int | None) -> bool:
    """Whether node k is proven identically zero (None, a structural zero, is).

    Exact polynomial normalization with the non-polynomial sub-terms as atoms: a zero
    normal form is an identity of the expression wherever it is defined. A derivative
    holding a guard (a non-smooth primitive of the variable) is never proven zero. False
    means "not proven", not "nonzero".
    """
    if k is None:
        return True
    if any(g.nodes[j].op in _GUARDED for j in _reachable(g, k)):
        # a derivative that is 0 wherever a sign/floor/comparison does not switch says
        # nothing of the jumps: sign(u) - (u < 0) has such a derivative and is not constant
        return False
    try:
        return not _poly_of(g, k, {})
    except _TooLarge:
        return False


#: Nodes that stand for "the derivative where a non-smooth primitive does not switch".
_GUARDED = GUARDS | {"gsign", "select_neg"}


def _reachable(g: Graph, k: int) -> set[int]:
    seen: set[int] = set()
    stack = [k]
    while stack:
        j = stack.pop()
        if j not in seen:
            seen.add(j)
            stack.extend(g.nodes[j].args)
    return seen
