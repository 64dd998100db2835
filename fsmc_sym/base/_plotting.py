"""Matplotlib figures of simulation results (no pyplot: nothing is ever shown)."""

from __future__ import annotations

from pathlib import Path

from matplotlib.figure import Figure

from fsmc_sym.base._escape import mathtext
from fsmc_sym.base._io import atomic_write_bytes

_KINDS = {
    "outputs": ("Outputs against reference", "y"),
    "errors": ("Tracking errors e = y - ybar", "e"),
    "sliding": ("Sliding variables", "S"),
    "inputs": ("Control inputs", "u"),
    "adaptive": ("DFLS output ghat and |Theta|", "ghat"),
}


def plot_result(res, ax=None, kind: str = "outputs") -> Figure:
    """Draw one kind of signal of a SimulationResult; returns the Figure."""
    if kind not in _KINDS:
        raise ValueError(f"kind must be one of {', '.join(_KINDS)}, got {kind!r}")
    title, field = _KINDS[kind]
    m = res.m
    if ax is None:
        fig = Figure(figsize=(7.0, 2.3 * m + 0.6), layout="constrained")
        axes = [fig.add_subplot(m, 1, i + 1) for i in range(m)]
        fig.suptitle(f"{mathtext(res.design_name)}: {title}")
    else:
        fig = ax.figure
        axes = [ax] * m
        ax.set_title(f"{mathtext(res.design_name)}: {title}")
    t = res.t
    for i, a in enumerate(axes):
        if kind == "outputs":
            a.plot(t, res.y[:, i], label=f"y{i + 1}")
            a.plot(t, res.ybar[:, i], "--", label=f"ybar{i + 1}")
        elif kind == "adaptive":
            a.plot(t, res.ghat[:, i], label=f"ghat{i + 1}")
            a.plot(t, res.theta_norm[:, i], ":", label=f"|Theta{i + 1}|")
        else:
            a.plot(t, getattr(res, field)[:, i], drawstyle="steps-post",
                   label=f"{field}{i + 1}")
        if res.diverged and res.n_steps:
            a.axvline(t[-1], color="red", lw=0.8, ls=":")
            a.text(t[-1], a.get_ylim()[1], f" diverged at k={res.diverged_at}", color="red",
                   va="top", fontsize=8)
        a.set_ylabel(f"{field}{i + 1}" if ax is None else field)
        a.grid(True, alpha=0.3)
        a.legend(loc="best", fontsize=8)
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
