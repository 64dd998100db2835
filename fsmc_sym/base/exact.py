"""Exact number semantics for verification (equations.md section 10).

A number in a design file means the decimal written there: ``k2 = 1.55`` is
155/100, not the nearest double. A constant inside a CasADi graph (and a float
given to the Python API) means the shortest decimal that round-trips its
double, ``Fraction(repr(x))``: ``1.1 + 0.3`` is then 14/10 exactly. Checks of
kind proof decide on these rationals; simulation and the generated C keep
running on the nearest doubles.

:func:`exact_numbers` reads a TOML text a second time with
``parse_float=decimal.Decimal`` and returns an :class:`ExactNumbers` mapping
from field path (the paths of the design's error messages, subsystems numbered
from 1, list entries from 0: ``"subsystems[1].k2"``, ``"subsystems[2].C[0]"``,
``"verification.omega_lower[3]"``) to the exact :class:`~fractions.Fraction`.
:func:`exact_value` looks a field up and falls back to ``Fraction(repr(x))`` of
the float the design holds -- also when the design was changed after loading
(``dataclasses.replace``), so a stale decimal is never used.
"""

from __future__ import annotations

import decimal
import math
import numbers
import tomllib
from collections.abc import Iterator, Mapping
from fractions import Fraction
from typing import Any

__all__ = ["CONVENTION", "ExactNumbers", "check_numbers", "exact_numbers",
           "exact_of_double", "exact_of_table", "exact_singular", "floats_of_table", "to_exact",
           "exact_value"]


#: The number convention, stated once in reports.
CONVENTION = ("numbers of kind proof are exact rationals: a design-file number is the decimal "
              "written there; a float from the Python API or a constant of a CasADi graph is "
              "the shortest decimal that round-trips its double (Fraction(repr(x))); "
              "simulation and C run on the nearest doubles")


def exact_of_double(x: float) -> Fraction:
    """The shortest decimal that round-trips the double ``x``, as a Fraction.

    Raises
    ------
    ValueError
        If ``x`` is not finite.
    """
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"exact_of_double: {x!r} is not a finite number")
    return Fraction(repr(x))


def to_exact(x: Any) -> Fraction:
    """An exact rational of a number: Fraction/int/Decimal as is, a float by its repr.

    Raises
    ------
    ValueError
        If ``x`` is not a finite real number.
    """
    if isinstance(x, bool):
        raise ValueError(f"to_exact: expected a number, got {x!r}")
    if isinstance(x, Fraction):
        return x
    if isinstance(x, numbers.Integral):
        return Fraction(int(x))
    if isinstance(x, decimal.Decimal):
        if not x.is_finite():
            raise ValueError(f"to_exact: {x!r} is not finite")
        return Fraction(x)
    if isinstance(x, numbers.Rational):
        return Fraction(x.numerator, x.denominator)
    try:
        return exact_of_double(float(x))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"to_exact: expected a finite real number, got {x!r}") from exc


class ExactNumbers(Mapping[str, Fraction]):
    """A read-only mapping ``field path -> exact Fraction`` of a design file."""

    __slots__ = ("_data",)

    def __init__(self, data: Mapping[str, Fraction] | None = None) -> None:
        self._data = dict(data or {})

    def __getitem__(self, key: str) -> Fraction:
        return self._data[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._data)

    def __len__(self) -> int:
        return len(self._data)

    def __repr__(self) -> str:
        return f"ExactNumbers({len(self._data)} numbers)"


def _walk(obj: Any, path: str, out: dict[str, Fraction]) -> None:
    if isinstance(obj, bool):
        return
    if isinstance(obj, (int, decimal.Decimal)):
        if isinstance(obj, decimal.Decimal) and not obj.is_finite():
            return
        out[path] = Fraction(obj)
        return
    if isinstance(obj, Mapping):
        for k, v in obj.items():
            _walk(v, f"{path}.{k}" if path else str(k), out)
        return
    if isinstance(obj, list):
        one_based = path == "subsystems"
        for j, v in enumerate(obj):
            _walk(v, f"{path}[{j + 1 if one_based else j}]", out)


def check_numbers(obj: Any, path: str = "") -> None:
    """Bound every number of a parsed design table before any exact rational is made.

    A decimal may have at most ``MAX_DECIMAL_DIGITS`` significant digits and a leading
    exponent within +-``MAX_DECIMAL_EXPONENT`` (``eps_h = 1e-999999999`` would otherwise
    be the Fraction 1/10^999999999); an integer must fit in 64 bits (TOML's range).

    Raises
    ------
    DesignError
        Naming the field, the limit and the number (shortened).
    """
    from fsmc_sym.base import limits
    from fsmc_sym.base.errors import DesignError

    stack: list[tuple[Any, str]] = [(obj, path)]
    while stack:
        cur, where = stack.pop()
        if isinstance(cur, decimal.Decimal) and cur.is_finite() and cur != 0:
            t = cur.as_tuple()
            digits = len(t.digits)
            lead = cur.adjusted()
            if abs(lead) > limits.MAX_DECIMAL_EXPONENT or digits > limits.MAX_DECIMAL_DIGITS:
                shown = str(cur) if digits < 30 else f"{''.join(map(str, t.digits[:20]))}...E{lead}"
                raise DesignError(
                    f"{where or 'number'}: a number must have at most "
                    f"{limits.MAX_DECIMAL_DIGITS} significant digits and a decimal exponent "
                    f"within +-{limits.MAX_DECIMAL_EXPONENT} (MAX_DECIMAL_DIGITS, "
                    f"MAX_DECIMAL_EXPONENT), got {shown} ({digits} digits, exponent {lead})")
        elif isinstance(cur, int) and not isinstance(cur, bool) and \
                cur.bit_length() > limits.MAX_INT_BITS:
            raise DesignError(f"{where or 'number'}: an integer must be within the 64-bit range "
                              f"of TOML (|i| < 2^63, MAX_INT_BITS), got one of "
                              f"{len(str(abs(cur)))} digits")
        elif isinstance(cur, Mapping):
            stack.extend((v, f"{where}.{k}" if where else str(k)) for k, v in cur.items())
        elif isinstance(cur, list):
            one = where == "subsystems"
            stack.extend((v, f"{where}[{j + 1 if one else j}]") for j, v in enumerate(cur))


def exact_numbers(text: str) -> ExactNumbers:
    """The exact decimals of every number in a TOML design text.

    Parameters
    ----------
    text : str
        The TOML text (already known to parse).

    Returns
    -------
    ExactNumbers
        Empty when the text does not parse (the caller reports that error).
    """
    try:
        raw = tomllib.loads(text, parse_float=decimal.Decimal)
    except (tomllib.TOMLDecodeError, decimal.InvalidOperation):
        return ExactNumbers()
    return exact_of_table(raw)


def exact_of_table(raw: Mapping[str, Any]) -> ExactNumbers:
    """The exact decimals of a design table parsed with ``parse_float=decimal.Decimal``
    (bounded first by :func:`check_numbers`)."""
    check_numbers(raw)
    out: dict[str, Fraction] = {}
    _walk(raw, "", out)
    return ExactNumbers(out)


def floats_of_table(obj: Any) -> Any:
    """The same table with every Decimal as its nearest double.

    ``float(Decimal(s))`` is the correctly rounded double of the decimal ``s``
    (``inf`` and ``nan`` included), which is what ``tomllib`` gives without
    ``parse_float``: one parse serves both the floats and the exact view.
    """
    if isinstance(obj, decimal.Decimal):
        return float(obj)
    if isinstance(obj, Mapping):
        return {k: floats_of_table(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [floats_of_table(v) for v in obj]
    return obj


def _resolve(design: Any, path: str) -> Any:
    """The value the design holds at ``path`` (``subsystems[i]`` 1-based, lists 0-based)."""
    obj = design
    for part in path.split("."):
        name, _, rest = part.partition("[")
        if name:
            obj = getattr(obj, name)
        idx = [int(s) for s in rest.replace("]", "").split("[") if s] if rest else []
        for n, j in enumerate(idx):
            if name == "subsystems" and n == 0:
                j -= 1
            obj = obj[j]
    return obj


def exact_value(design: Any, path: str, value: Any = None) -> Fraction:
    """The exact rational of one design field.

    Parameters
    ----------
    design : fsmc_sym.Design
    path : str
        Field path, e.g. ``"subsystems[1].k2"`` or ``"subsystems[1].G[2][3]"``.
    value : float, optional
        The float in use (default: read from the design at ``path``).

    Returns
    -------
    Fraction
        The design file's decimal when it rounds to the float in use, else
        ``Fraction(repr(value))``.
    """
    if value is None:
        value = _resolve(design, path)
    if hasattr(value, "shape") and getattr(value, "shape", None) == ():
        value = float(value)
    exact = getattr(design, "exact", None)
    if exact is not None and path in exact:
        q = exact[path]
        try:
            if float(q) == float(value):
                return q
        except (TypeError, ValueError, OverflowError):
            pass
    return to_exact(value)


def exact_singular(rows: list[list[Any]]) -> bool:
    """Whether a square matrix is exactly singular (Gaussian elimination over the rationals).

    Entries are converted with :func:`to_exact` (a float as the shortest decimal of its
    double). A float rank test would refuse a valid ``G`` with ``lambda_min = 1e-17``.
    """
    A = [[to_exact(v) for v in row] for row in rows]
    n = len(A)
    for k in range(n):
        piv = next((i for i in range(k, n) if A[i][k] != 0), None)
        if piv is None:
            return True
        A[k], A[piv] = A[piv], A[k]
        for i in range(k + 1, n):
            if A[i][k] != 0:
                f = A[i][k] / A[k][k]
                A[i] = [a - f * b for a, b in zip(A[i], A[k], strict=True)]
    return False
