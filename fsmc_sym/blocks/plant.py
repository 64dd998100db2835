"""Plants of the class (1) as CasADi Functions, and the built-in plants.

A plant has m subsystems with relative degrees r_i (n = r_1 + ... + r_m)::

    y_{i,k+r_i} = f_i(x_k, u_{i,k}) + d_i(x_k)                       (1)

with the state layout of equations.md section 1::

    x_k = [y_{1,k}, ..., y_{1,k+r_1-1}, y_{2,k}, ..., y_{m,k+r_m-1}]

Built-ins:

* ``paper_numerical`` -- the numerical example (21) of Sec. 5.1; option
  ``root = "cbrt"`` (default, real cube root of y_{2,k+1}) or ``"cube"``
  (the alternative reading y_{2,k+1}^3).
* ``two_link_arm`` -- the two-link arm (22) of Sec. 5.2; option
  ``discretization = "paper"`` (the paper's (23), default), ``"euler"`` (the
  consistent q_{k+2} = 2 q_{k+1} - q_k + Ts^2 M^-1 (T - C)) or ``"rk4"``
  (fixed-step RK4 of (22) from q_{k+1} with velocity (q_{k+1} - q_k)/Ts).
* ``chain`` -- a scalable test plant of ``subsystems`` chained subsystems of
  relative degree ``order`` (n = subsystems * order fuzzy inputs).

A user plant is any function ``make(Ts, **options) -> Plant``, named in a
design file as ``module = "package.module:function"``.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca

from fsmc_sym.base.errors import PlantError

__all__ = [
    "Plant",
    "BUILTIN_PLANTS",
    "make_plant",
    "load_user_plant",
    "paper_numerical",
    "two_link_arm",
    "chain",
]


@dataclass(frozen=True)
class Plant:
    """A discrete plant of the class (1).

    Attributes
    ----------
    name : str
        Name of the plant (used in generated code and reports).
    r : tuple of int
        Relative degree of each subsystem.
    f : casadi.Function
        ``f(x, u) -> m`` outputs: the f_i of (1), stacked.
    d : casadi.Function
        ``d(x) -> m`` outputs: the d_i of (1), stacked.
    description : str
        One line describing the model and the reading chosen.
    options : dict
        The options the plant was built with.
    output_names, input_names : tuple of str
        Names of y_i and u_i for figures and tables (e.g. ``q1``, ``tau1``);
        empty: ``y1``, ``u1``, ...
    output_units, input_units : tuple of str
        Their units (e.g. ``rad``, ``N m``); empty: none given.
    """

    name: str
    r: tuple[int, ...]
    f: ca.Function
    d: ca.Function
    description: str = ""
    options: Mapping[str, Any] = field(default_factory=dict)
    output_names: tuple[str, ...] = ()
    output_units: tuple[str, ...] = ()
    input_names: tuple[str, ...] = ()
    input_units: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        r = tuple(int(v) for v in self.r)
        if not r or any(v < 1 for v in r):
            raise PlantError(f"plant {self.name!r}: relative degrees r must be >= 1, got {self.r}")
        object.__setattr__(self, "r", r)
        n, m = sum(r), len(r)
        for fn, ins, label in ((self.f, [(n, 1), (m, 1)], "f(x, u)"), (self.d, [(n, 1)], "d(x)")):
            if not isinstance(fn, ca.Function):
                raise PlantError(f"plant {self.name!r}: {label} must be a casadi.Function, "
                                 f"got {type(fn).__name__}")
            if fn.n_in() != len(ins) or fn.n_out() != 1:
                raise PlantError(f"plant {self.name!r}: {label} must have {len(ins)} input(s) and "
                                 f"1 output, got {fn.n_in()} and {fn.n_out()}")
            for j, shape in enumerate(ins):
                if fn.size_in(j) != shape:
                    raise PlantError(f"plant {self.name!r}: input {j} of {label} must be "
                                     f"{shape[0]}x1 (n={n}, m={m}), got {fn.size_in(j)}")
            if fn.size_out(0) != (m, 1):
                raise PlantError(f"plant {self.name!r}: {label} must return {m}x1, "
                                 f"got {fn.size_out(0)}")

    @classmethod
    def from_expressions(cls, name: str, r: Sequence[int], x, u, f, d=None,
                         description: str = "", options: Mapping[str, Any] | None = None,
                         **labels: tuple[str, ...]) -> Plant:
        """Build a plant from CasADi symbols and expressions.

        Parameters
        ----------
        name : str
            Plant name.
        r : sequence of int
            Relative degrees.
        x, u : casadi.SX
            State (n) and input (m) symbols.
        f : casadi.SX
            The m expressions f_i(x, u).
        d : casadi.SX, optional
            The m expressions d_i(x) (default zero).
        **labels : tuple of str
            ``output_names``, ``output_units``, ``input_names``, ``input_units``
            (see :class:`Plant`).

        Examples
        --------
        >>> import casadi as ca
        >>> x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
        >>> P = Plant.from_expressions("toy", [2], x, u, f=0.5 * x[1] + u[0])
        >>> P.n, P.m
        (2, 1)
        """
        m = len(tuple(r))
        d = ca.SX.zeros(m, 1) if d is None else d
        # options given as SX symbols (campaign builds, fsmc_sym.design.params) stay free variables
        opts = {"allow_free": True} if any(_symbolic(v) for v in (options or {}).values()) \
            else {}
        ffun = ca.Function(f"{name}_f", [x, u], [ca.vertcat(f)], ["x", "u"], ["f"], opts)
        dfun = ca.Function(f"{name}_d", [x], [ca.vertcat(d)], ["x"], ["d"], opts)
        return cls(name, tuple(r), ffun, dfun, description, dict(options or {}),
                   **{k: tuple(v) for k, v in labels.items()})

    @property
    def m(self) -> int:
        """Number of subsystems (inputs and outputs)."""
        return len(self.r)

    @property
    def n(self) -> int:
        """State dimension n = sum(r)."""
        return sum(self.r)

    @property
    def offsets(self) -> tuple[int, ...]:
        """Index in x of the first element (y_{i,k}) of each block."""
        out, acc = [], 0
        for ri in self.r:
            out.append(acc)
            acc += ri
        return tuple(out)

    def blocks(self, x) -> list:
        """Split a state-like vector into its m blocks."""
        return [x[o:o + ri] for o, ri in zip(self.offsets, self.r, strict=True)]

    def outputs(self, x):
        """The m current outputs y_{i,k} of a state-like vector."""
        return ca.vertcat(*[x[o] for o in self.offsets])

    def next_outputs(self, x, u):
        """The m new outputs y_{i,k+r_i} = f_i + d_i."""
        return self.f(x, u) + self.d(x)

    def shift(self, x, new):
        """Shift each block of ``x`` by one step, appending ``new[i]`` to block i."""
        parts = []
        for i, b in enumerate(self.blocks(x)):
            if b.shape[0] > 1:
                parts.append(b[1:])
            parts.append(new[i])
        return ca.vertcat(*parts)

    def step_function(self) -> ca.Function:
        """``step(x, u) -> x_next``: one plant step in the state layout."""
        x = ca.SX.sym("x", self.n)
        u = ca.SX.sym("u", self.m)
        xn = self.shift(x, self.next_outputs(x, u))
        return ca.Function(f"{self.name}_step", [x, u], [xn], ["x", "u"], ["x_next"])


# ---------------------------------------------------------------------------
# Built-in plants
# ---------------------------------------------------------------------------

def _check_options(plant: str, options: Mapping[str, Any], allowed: Mapping[str, Any]) -> dict:
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise PlantError(f"plant {plant!r} has no option {unknown[0]!r}; "
                         f"allowed: {', '.join(sorted(allowed)) or 'none'}")
    out = dict(allowed)
    out.update(options)
    return out


def _choice(plant: str, key: str, value: Any, choices: Sequence[str]) -> str:
    if value not in choices:
        raise PlantError(f"plant {plant!r}: option {key} must be one of "
                         f"{', '.join(map(repr, choices))}, got {value!r}")
    return value


def _symbolic(value: Any) -> bool:
    """A CasADi SX scalar: a campaign build varies this option (fsmc_sym.design.params)."""
    return isinstance(value, ca.SX) and value.is_scalar()


def _finite(plant: str, key: str, value: Any) -> float:
    if _symbolic(value):
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise PlantError(f"plant {plant!r}: option {key} must be a finite number, got {value!r}")
    return float(value)


def _positive(plant: str, key: str, value: Any) -> float:
    if _symbolic(value):
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or value <= 0:
        raise PlantError(f"plant {plant!r}: option {key} must be a finite number > 0, "
                         f"got {value!r}")
    return float(value)


def real_cbrt(v):
    """Real cube root sign(v) |v|^(1/3) as a CasADi expression."""
    return ca.sign(v) * ca.fabs(v) ** (1.0 / 3.0)


def paper_numerical(Ts: float = 0.1, **options: Any) -> Plant:
    """The numerical example (21) of the paper's Sec. 5.1.

    ::

        y_{1,k+2} = y_{1,k+1}^2 + (1.1 + 0.3 cos(2 y_{2,k})) u_{1,k}
        y_{2,k+2} = y_{2,k} + y_{1,k+1} + R(y_{2,k+1}) + 1.3 u_{2,k} + 0.3 cos(4 pi y_{1,k})

    with ``R`` the real cube root (``root="cbrt"``, default) or the cube
    (``root="cube"``); d = [0, 0.3 cos(4 pi y_{1,k})]. ``Ts`` is unused (the
    model is given in discrete time).
    """
    opts = _check_options("paper_numerical", options, {"root": "cbrt"})
    root = _choice("paper_numerical", "root", opts["root"], ("cbrt", "cube"))
    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u", 2)
    y1k, y1k1, y2k, y2k1 = x[0], x[1], x[2], x[3]
    rterm = real_cbrt(y2k1) if root == "cbrt" else y2k1 ** 3
    f1 = y1k1 ** 2 + (1.1 + 0.3 * ca.cos(2 * y2k)) * u[0]
    f2 = y2k + y1k1 + rterm + 1.3 * u[1]
    d = ca.vertcat(0, 0.3 * ca.cos(4 * ca.pi * y1k))
    desc = ("Sec. 5.1 numerical example (21), "
            + ("real cube root of y_{2,k+1}" if root == "cbrt" else "cube y_{2,k+1}^3 reading"))
    return Plant.from_expressions("paper_numerical", (2, 2), x, u, ca.vertcat(f1, f2), d,
                                  desc, {"root": root})


def _arm_matrices(q2, p1: float, p2: float, p3: float):
    c2 = ca.cos(q2)
    m11 = p1 + 2 * p3 * c2
    m12 = p2 + p3 * c2
    m22 = p2
    return m11, m12, m22


def _arm_accel(q, v, T, p1: float, p2: float, p3: float):
    """M(q)^-1 (T - C(q, v)) of the continuous model (22)."""
    m11, m12, m22 = _arm_matrices(q[1], p1, p2, p3)
    s2 = ca.sin(q[1])
    c1 = -2 * p3 * v[0] * v[1] * s2 - p3 * v[1] ** 2 * s2
    c2 = p3 * v[0] ** 2 * s2
    b1, b2 = T[0] - c1, T[1] - c2
    det = m11 * m22 - m12 * m12
    return ca.vertcat((m22 * b1 - m12 * b2) / det, (-m12 * b1 + m11 * b2) / det)


def two_link_arm(Ts: float = 0.01, **options: Any) -> Plant:
    """The two-link robot arm (22) of the paper's Sec. 5.2.

    State ``x = [q1_k, q1_{k+1}, q2_k, q2_{k+1}]``, input the torques T_k.

    Options
    -------
    discretization : {"paper", "euler", "rk4"}
        ``"paper"``: the paper's (23) ``q_{k+2} = q_{k+1} + Ts M(q_k)^-1 [T - C]``
        with ``C = p3 sin(q_{2,k}) [-2 dq1 dq2 - dq2^2, dq1^2] / Ts^2``,
        ``dq = q_{k+1} - q_k``. ``"euler"``: the consistent
        ``q_{k+2} = 2 q_{k+1} - q_k + Ts^2 M(q_k)^-1 [T - C]``. ``"rk4"``:
        fixed-step RK4 of (22) over one period from ``q_{k+1}`` with velocity
        ``(q_{k+1} - q_k) / Ts`` and the torque held.
    p1, p2, p3 : float
        Inertia parameters (default 2.91, 0.12, 0.18).
    rk4_substeps : int
        RK4 steps per period (default 1).

    Notes
    -----
    f_1 depends on both torques through M^-1, so this plant is outside the
    class (1); the structure check reports the coupling.
    """
    opts = _check_options("two_link_arm", options, {
        "discretization": "paper", "p1": 2.91, "p2": 0.12, "p3": 0.18, "rk4_substeps": 1})
    disc = _choice("two_link_arm", "discretization", opts["discretization"],
                   ("paper", "euler", "rk4"))
    p1, p2, p3 = (_positive("two_link_arm", k, opts[k]) for k in ("p1", "p2", "p3"))
    nsub = opts["rk4_substeps"]
    if isinstance(nsub, bool) or not isinstance(nsub, int) or nsub < 1:
        raise PlantError(f"plant 'two_link_arm': option rk4_substeps must be an integer >= 1, "
                         f"got {nsub!r}")
    Ts = _positive("two_link_arm", "Ts", Ts)
    x = ca.SX.sym("x", 4)
    T = ca.SX.sym("u", 2)
    q0 = ca.vertcat(x[0], x[2])
    q1 = ca.vertcat(x[1], x[3])
    if disc in ("paper", "euler"):
        acc = _arm_accel(q0, (q1 - q0) / Ts, T, p1, p2, p3)
        qn = q1 + Ts * acc if disc == "paper" else 2 * q1 - q0 + Ts ** 2 * acc
    else:
        h = Ts / nsub
        q, v = q1, (q1 - q0) / Ts
        for _ in range(nsub):
            k1q, k1v = v, _arm_accel(q, v, T, p1, p2, p3)
            k2q, k2v = v + h / 2 * k1v, _arm_accel(q + h / 2 * k1q, v + h / 2 * k1v, T, p1, p2, p3)
            k3q, k3v = v + h / 2 * k2v, _arm_accel(q + h / 2 * k2q, v + h / 2 * k2v, T, p1, p2, p3)
            k4q, k4v = v + h * k3v, _arm_accel(q + h * k3q, v + h * k3v, T, p1, p2, p3)
            q = q + h / 6 * (k1q + 2 * k2q + 2 * k3q + k4q)
            v = v + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        qn = q
    desc = {"paper": "two-link arm (22), the paper's discretization (23)",
            "euler": "two-link arm (22), consistent Euler discretization",
            "rk4": f"two-link arm (22), RK4 with {nsub} substep(s) per period"}[disc]
    return Plant.from_expressions("two_link_arm", (2, 2), x, T, qn, None, desc,
                                  {"discretization": disc, "p1": p1, "p2": p2, "p3": p3,
                                   "rk4_substeps": nsub},
                                  output_names=("q1", "q2"), output_units=("rad", "rad"),
                                  input_names=("tau1", "tau2"), input_units=("N m", "N m"))


def chain(Ts: float = 0.1, **options: Any) -> Plant:
    """A scalable test plant of chained subsystems (for code-size scaling).

    Subsystem i (relative degree ``order``) is::

        y_{i,k+r} = 0.5 tanh(y_{i,k+r-1}) + coupling sin(y_{i-1,k})
                    + (1 + 0.25 / (1 + y_{i,k}^2)) u_{i,k}
        d_i = 0.05 cos(y_{i,k})

    (y_{0,k} is y_{m,k}: the chain closes). n = subsystems * order.
    """
    opts = _check_options("chain", options, {"subsystems": 2, "order": 2, "coupling": 0.2})
    m, r = opts["subsystems"], opts["order"]
    for key, val in (("subsystems", m), ("order", r)):
        if isinstance(val, bool) or not isinstance(val, int) or val < 1:
            raise PlantError(f"plant 'chain': option {key} must be an integer >= 1, got {val!r}")
    coupling = _finite("chain", "coupling", opts["coupling"])
    n = m * r
    x = ca.SX.sym("x", n)
    u = ca.SX.sym("u", m)
    f, d = [], []
    for i in range(m):
        o = i * r
        prev = ((i - 1) % m) * r
        f.append(0.5 * ca.tanh(x[o + r - 1]) + coupling * ca.sin(x[prev])
                 + (1 + 0.25 / (1 + x[o] ** 2)) * u[i])
        d.append(0.05 * ca.cos(x[o]))
    return Plant.from_expressions("chain", (r,) * m, x, u, ca.vertcat(*f), ca.vertcat(*d),
                                  f"chain of {m} subsystems of relative degree {r} (n={n})",
                                  {"subsystems": m, "order": r, "coupling": coupling})


#: Built-in plant constructors by name: ``make(Ts, **options) -> Plant``.
BUILTIN_PLANTS: dict[str, Callable[..., Plant]] = {
    "paper_numerical": paper_numerical,
    "two_link_arm": two_link_arm,
    "chain": chain,
}


def split_user_plant_name(spec: Any) -> tuple[str, str]:
    """``"package.module:function"`` -> ``(module, function)``, checked, nothing imported."""
    if not isinstance(spec, str) or spec.count(":") != 1:
        raise PlantError(f"a user plant must be named 'package.module:function', got {spec!r}")
    mod_name, fn_name = spec.split(":")
    if not all(part.isidentifier() for part in mod_name.split(".")) or not fn_name.isidentifier():
        raise PlantError(f"a user plant must be named 'package.module:function' with Python "
                         f"identifiers, got {spec!r}")
    return mod_name, fn_name


def load_user_plant(spec: str) -> Callable[..., Plant]:
    """Import a user plant constructor named ``"package.module:function"``.

    The module is imported by name (found via ``sys.path``, i.e. PYTHONPATH and the
    installed packages); no string is evaluated. Importing and calling it runs
    the user's code.
    """
    mod_name, fn_name = split_user_plant_name(spec)
    try:
        module = importlib.import_module(mod_name)
    except ImportError as exc:
        raise PlantError(f"cannot import module {mod_name!r} of user plant {spec!r}: "
                         f"{exc} (a user plant module is found via PYTHONPATH)") from exc
    except (Exception, SystemExit) as exc:
        raise PlantError(f"importing module {mod_name!r} of user plant {spec!r} failed: "
                         f"{type(exc).__name__}: {exc}") from exc
    fn = getattr(module, fn_name, None)
    if not callable(fn):
        raise PlantError(f"module {mod_name!r} has no callable {fn_name!r} (user plant {spec!r})")
    return fn


def make_plant(name: str | None = None, module: str | None = None, Ts: float = 0.1,
               options: Mapping[str, Any] | None = None) -> Plant:
    """Build a built-in plant by ``name`` or a user plant by ``module``.

    Raises
    ------
    PlantError
        Unknown name, bad option, or a user constructor not returning a Plant.
    """
    options = dict(options or {})
    if (name is None) == (module is None):
        raise PlantError("give exactly one of a built-in plant name or a user plant module")
    if name is not None:
        if name not in BUILTIN_PLANTS:
            raise PlantError(f"unknown built-in plant {name!r}; built-ins: "
                             f"{', '.join(sorted(BUILTIN_PLANTS))}")
        return BUILTIN_PLANTS[name](Ts, **options)
    fn = load_user_plant(module)
    try:
        plant = fn(Ts, **options)
    except TypeError as exc:
        raise PlantError(f"user plant {module!r} rejected its arguments (Ts, **options): {exc}") \
            from exc
    except (Exception, SystemExit) as exc:
        raise PlantError(f"user plant {module!r} failed: {type(exc).__name__}: {exc}") from exc
    if not isinstance(plant, Plant):
        raise PlantError(f"user plant {module!r} must return fsmc_sym.Plant, "
                         f"got {type(plant).__name__}")
    return plant
