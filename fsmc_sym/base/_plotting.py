"""Matplotlib figures of simulation results (no pyplot: nothing is ever shown).

One panel per subsystem i: the outputs y_i with the reference model's ybar_i
(2) and its signal r_i(k), the tracking errors e_i, the sliding variables S_i
(3)-(7), the control inputs u_i (15), or the DFLS output ghat_i with
|Theta_i| (17). Axes carry the plant's names and units (the arm: ``q1 [rad]``,
``tau1 [N m]``). On a run that diverged, the step at which it diverged is
marked (inside the panel), and a panel whose values span more than
:data:`SYMLOG_RANGE` switches to a symmetric-log scale, stated in the panel.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.transforms import blended_transform_factory

from fsmc_sym.base._escape import mathtext
from fsmc_sym.base._io import atomic_write_bytes

#: A diverged run's panel goes symlog when max |v| exceeds this many times the median |v|.
SYMLOG_RANGE = 1e2

_KINDS = {
    "outputs": ("Outputs y against the reference model ybar and its signal r", "y"),
    "errors": ("Tracking errors e = y - ybar", "e"),
    "sliding": ("Sliding variables S = C e", "S"),
    "inputs": ("Control inputs", "u"),
    "adaptive": ("DFLS output ghat and |Theta|", "ghat"),
}


def _name(res, kind: str, i: int) -> tuple[str, str]:
    """Name and unit of signal i of a panel (the plant's, else y1 / u1 / ...)."""
    if kind == "inputs":
        names, units, default = res.input_names, res.input_units, f"u{i + 1}"
    elif kind == "adaptive":
        return f"ghat{i + 1}", ""
    else:
        names, units, default = res.output_names, res.output_units, f"y{i + 1}"
    name = names[i] if i < len(names) else default
    unit = units[i] if i < len(units) else ""
    if kind == "errors":
        name = f"e{i + 1} = {name} - ybar{i + 1}"
    elif kind == "sliding":
        name = f"S{i + 1}"
    return name, unit


def _ylabel(name: str, unit: str) -> str:
    return f"{name} [{unit}]" if unit else name


def _draw(a, res, kind: str, i: int, name: str) -> list[np.ndarray]:
    """Draw panel i's lines; returns the arrays drawn (for the scale)."""
    t = res.t
    if kind == "outputs":
        ys = name if res.output_names else f"y{i + 1}"
        drawn = [res.y[:, i], res.ybar[:, i]]
        a.plot(t, res.y[:, i], label=mathtext(ys))
        a.plot(t, res.ybar[:, i], "--", label=f"ybar{i + 1} (reference model)")
        if res.r is not None and res.r.shape[0] == t.shape[0]:
            a.plot(t, res.r[:, i], ":", color="0.35", label=f"r{i + 1}(k)")
            drawn.append(res.r[:, i])
        return drawn
    if kind == "adaptive":
        a.plot(t, res.ghat[:, i], label=f"ghat{i + 1}")
        a.plot(t, res.theta_norm[:, i], ":", label=f"|Theta{i + 1}|")
        return [res.ghat[:, i], res.theta_norm[:, i]]
    v = getattr(res, _KINDS[kind][1])[:, i]
    a.plot(t, v, drawstyle="steps-post", label=mathtext(name.split(" = ")[0]))
    return [v]


def symlog_threshold(values: list[np.ndarray]) -> float | None:
    """The linear range of a symlog view, or None when a linear scale reads well.

    The view is symlog when the largest finite |v| exceeds :data:`SYMLOG_RANGE`
    times the median of the nonzero |v| (a reference at 0 does not count); it is linear
    within +- that median (at least 1e-6 of the largest, so that the log part spans at
    most six decades), rounded up to a power of ten (clean ticks).
    """
    v = np.abs(np.concatenate([np.ravel(x) for x in values])) if values else np.zeros(0)
    v = v[np.isfinite(v) & (v > 0)]
    if v.size < 2:
        return None
    big, med = float(v.max()), float(np.median(v))
    if big <= SYMLOG_RANGE * med:
        return None
    return float(10.0 ** np.ceil(np.log10(max(med, 1e-6 * big))))


def _symlog_base(values: list[np.ndarray], linthresh: float) -> float:
    """A tick base for the log part: at most about four labelled decades per side."""
    v = np.abs(np.concatenate([np.ravel(x) for x in values]))
    big = float(np.max(v[np.isfinite(v)], initial=linthresh))
    decades = max(np.log10(max(big, linthresh) / linthresh), 1.0)
    return float(10.0 ** max(1, int(np.ceil(decades / 4))))


def _mark_divergence(a, res) -> None:
    """The divergence marker at t = k_div Ts, its label inside the panel."""
    k0 = int(res.k[0]) if res.n_steps else 0
    t_div = (k0 + res.diverged_at) * res.Ts
    a.axvline(t_div, color="red", lw=0.9, ls=":")
    lo, _ = a.get_xlim()
    a.set_xlim(min(lo, res.t[0] if res.n_steps else 0.0), t_div + 0.02 * max(t_div, res.Ts))
    a.text(t_div, 0.97, f"diverged at k={res.diverged_at} ", color="red", ha="right",
           va="top", fontsize=8, transform=blended_transform_factory(a.transData, a.transAxes),
           bbox={"facecolor": "white", "edgecolor": "none", "alpha": 0.8, "pad": 1})


def _finish_panel(a, res, drawn: list[np.ndarray], ylabel: str) -> None:
    """Scale (symlog on a diverged run with a wide range), marker, label, grid, legend."""
    lt = symlog_threshold(drawn) if res.diverged else None
    if lt is not None:
        a.set_yscale("symlog", linthresh=lt, base=_symlog_base(drawn, lt))
        a.text(0.01, 0.03, f"symlog scale: linear within +-{lt:g}", transform=a.transAxes,
               fontsize=7, color="0.3", va="bottom")
    if res.diverged and res.diverged_at is not None:
        _mark_divergence(a, res)
    a.set_ylabel(mathtext(ylabel))
    a.grid(True, alpha=0.3)
    a.legend(loc="best", fontsize=7)


def plot_result(res, ax=None, kind: str = "outputs") -> Figure:
    """Draw one kind of signal of a SimulationResult; returns the Figure.

    Parameters
    ----------
    res : SimulationResult
    ax : matplotlib Axes, optional
        Draw every subsystem on this axes (default: one panel per subsystem).
    kind : {"outputs", "errors", "sliding", "inputs", "adaptive"}
        See :data:`_KINDS`.
    """
    if kind not in _KINDS:
        raise ValueError(f"kind must be one of {', '.join(_KINDS)}, got {kind!r}")
    title = _KINDS[kind][0]
    m = res.m
    if ax is None:
        fig = Figure(figsize=(7.0, 2.3 * m + 0.6), layout="constrained")
        axes = [fig.add_subplot(m, 1, i + 1) for i in range(m)]
        fig.suptitle(f"{mathtext(res.design_name)}: {title}")
    else:
        fig = ax.figure
        axes = [ax] * m
        ax.set_title(f"{mathtext(res.design_name)}: {title}")
    drawn_all: list[np.ndarray] = []
    for i, a in enumerate(axes):
        name, unit = _name(res, kind, i)
        drawn = _draw(a, res, kind, i, name)
        drawn_all += drawn
        if ax is None:
            _finish_panel(a, res, drawn, _ylabel(name, unit))
    if ax is not None:
        unit = _name(res, kind, 0)[1]
        _finish_panel(ax, res, drawn_all, _ylabel(_KINDS[kind][1], unit))
    axes[-1].set_xlabel("t [s]")
    if not res.n_steps:
        axes[0].text(0.5, 0.5, "no finite step", transform=axes[0].transAxes, ha="center")
    return fig


def figure_bytes(fig: Figure, fmt: str) -> bytes:
    """The figure rendered as ``fmt`` (png at 110 dpi; svg without a date)."""
    import io

    buf = io.BytesIO()
    kw = {"metadata": {"Date": None}} if fmt == "svg" else {"dpi": 110}
    fig.savefig(buf, format=fmt, **kw)
    return buf.getvalue()


def save_figure(fig: Figure, path: str | Path) -> Path:
    """Save a figure atomically; the format follows the suffix."""
    path = Path(path)
    return atomic_write_bytes(path, figure_bytes(fig, path.suffix.lstrip(".")))
