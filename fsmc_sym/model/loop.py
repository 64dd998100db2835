"""The closed loop: plant (1) + reference model (2) + controller (15), (17).

One closed-loop step maps the stacked state ``w = [x; xr; z]`` (plant state,
reference state, adaptive state) and the step index k to ``w_next`` and a
record of step k::

    rec_k = [y_k, ybar_k, e_k, S_k, u_k, ghat_k]   (each m long)

The norm of each Theta_i(k) is computed from the stored states after the
rollout (it is not needed by the loop, and a 3^n-long dot product per
subsystem and step is the costliest part of a large step).

The N-step rollout is the step's ``mapaccum`` and runs on the CasADi virtual
machine (or, through :mod:`fsmc_sym.codegen.generator`, as compiled C). A run that
diverges is a result: it stops at the first step whose state or record is
non-finite or exceeds ``simulation.divergence_threshold``, says which, and
keeps what was computed before.
"""

from __future__ import annotations

import io
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from fsmc_sym.base._io import atomic_write_bytes, atomic_write_text
from fsmc_sym.base._signals import (
    call_interruptibly,
    cancelled,
    raise_if_cancelled,
)
from fsmc_sym.design.schema import Design
from fsmc_sym.model.controller import (
    adaptive_layout,
    adaptive_size,
    controller_expressions,
    graph_type,
    initial_adaptive_state,
)

__all__ = [
    "RECORD_FIELDS",
    "closed_loop_step",
    "closed_loop_rollout",
    "initial_state",
    "simulate",
    "vm_rollout",
    "SimulationResult",
]

#: Names of the per-step record blocks, in order (each m long).
RECORD_FIELDS = ("y", "ybar", "e", "S", "u", "ghat")


def initial_state(design: Design) -> np.ndarray:
    """w(0) = [x0; xr0; z0]."""
    return np.concatenate([design.simulation.x0, design.simulation.xr0,
                           initial_adaptive_state(design)]).astype(float)


def state_size(design: Design) -> int:
    """Length of w = [x; xr; z]."""
    return 2 * design.n + adaptive_size(design)


def closed_loop_step(design: Design, sym: type | None = None) -> ca.Function:
    """``step(w, k) -> (w_next, rec)``: one closed-loop step."""
    sym = sym or graph_type(design)
    n = design.n
    w, k = sym.sym("w", state_size(design)), sym.sym("k")
    x, xr, z = w[:n], w[n:2 * n], w[2 * n:]
    ex = controller_expressions(design, x, xr, z, k)
    plant = design.plant
    x_next = plant.shift(x, plant.next_outputs(x, ex["u"]))
    w_next = ca.vertcat(x_next, ex["xr_next"], ex["z_next"])
    rec = ca.vertcat(plant.outputs(x), plant.outputs(xr), ex["e"], ex["S"], ex["u"],
                     ex["ghat"])
    return ca.Function(f"{design.codegen.prefix}_step", [w, k], [w_next, rec],
                       ["w", "k"], ["w_next", "rec"])


def closed_loop_rollout(design: Design, steps: int | None = None,
                        step: ca.Function | None = None) -> ca.Function:
    """``rollout(w0, k0) -> (W, REC)`` over N steps (``mapaccum`` of the step).

    ``W[:, j]`` is the state after step ``k0 + j`` and ``REC[:, j]`` the record
    of step ``k0 + j``.
    """
    N = design.steps if steps is None else int(steps)
    step = step or closed_loop_step(design)
    acc = step.mapaccum(f"{design.codegen.prefix}_acc", N)
    w0, k0 = ca.MX.sym("w0", step.size1_in(0)), ca.MX.sym("k0")
    ks = k0 + ca.DM(np.arange(N, dtype=float)).T
    W, R = acc(w0, ks)
    return ca.Function(f"{design.codegen.prefix}_rollout", [w0, k0], [W, R],
                       ["w0", "k0"], ["W", "REC"])


@dataclass
class SimulationResult:
    """Closed-loop trajectory with named arrays (rows are steps).

    Attributes
    ----------
    k, t : numpy.ndarray (N,)
        Step index and time t = k Ts.
    y, ybar, e, S, u, ghat, theta_norm : numpy.ndarray (N, m)
        Outputs, reference outputs, errors e = y - ybar, sliding variables,
        control inputs, DFLS outputs ghat and the norm of each Theta_i.
    states : numpy.ndarray (N + 1, len(w))
        The stacked state w = [x; xr; z] before each kept step and after the
        last one.
    diverged : bool
        Whether the run stopped early.
    diverged_at : int or None
        First step whose state or record was non-finite or exceeded the
        threshold (records are kept up to the step before).
    reason : str
        Why it stopped, or ``"completed"``.
    r : numpy.ndarray (N, m) or None
        The reference signals r_i(k) of the model (2) at the kept steps (for
        the figures; the model's DC gain is not one, so ybar need not reach r).
    output_names, output_units, input_names, input_units : tuple of str
        The plant's names and units of y_i and u_i (empty: ``y1``, ``u1``, no
        unit), used on the figures' axes.
    """

    design_name: str
    Ts: float
    k: np.ndarray
    t: np.ndarray
    y: np.ndarray
    ybar: np.ndarray
    e: np.ndarray
    S: np.ndarray
    u: np.ndarray
    ghat: np.ndarray
    theta_norm: np.ndarray
    states: np.ndarray
    steps_requested: int
    diverged: bool = False
    diverged_at: int | None = None
    reason: str = "completed"
    backend: str = "vm"
    elapsed_s: float = 0.0
    metadata: dict = field(default_factory=dict)
    r: np.ndarray | None = None
    output_names: tuple[str, ...] = ()
    output_units: tuple[str, ...] = ()
    input_names: tuple[str, ...] = ()
    input_units: tuple[str, ...] = ()

    @property
    def m(self) -> int:
        """Number of subsystems."""
        return self.y.shape[1]

    @property
    def n_steps(self) -> int:
        """Number of kept steps."""
        return self.k.shape[0]

    def summary(self) -> dict:
        """Final |e|, max |u|, and divergence, as a dict."""
        def last(a: np.ndarray) -> list[float]:
            return np.abs(a[-1]).tolist() if len(a) else [float("nan")] * self.m

        return {
            "design": self.design_name,
            "backend": self.backend,
            "steps_requested": self.steps_requested,
            "steps_kept": self.n_steps,
            "final_abs_e": last(self.e),
            "final_abs_S": last(self.S),
            "max_abs_u": (np.max(np.abs(self.u), axis=0).tolist() if self.n_steps
                          else [float("nan")] * self.m),
            "diverged": self.diverged,
            "diverged_at": self.diverged_at,
            "reason": self.reason,
            "elapsed_s": self.elapsed_s,
        }

    def summary_text(self) -> str:
        """The summary as a few human-readable lines."""
        s = self.summary()
        def fmt(v: list[float]) -> str:
            return "[" + ", ".join(f"{x:.4g}" for x in v) + "]"

        lines = [f"design {s['design']} ({s['backend']} backend): "
                 f"{s['steps_kept']}/{s['steps_requested']} steps in {s['elapsed_s']:.3f} s",
                 f"  final |e| = {fmt(s['final_abs_e'])}   final |S| = {fmt(s['final_abs_S'])}",
                 f"  max |u|   = {fmt(s['max_abs_u'])}"]
        if self.diverged:
            lines.append(f"  DIVERGED at step {self.diverged_at}: {self.reason}")
        else:
            lines.append("  did not diverge")
        return "\n".join(lines)

    # -- saving ------------------------------------------------------------
    def columns(self) -> tuple[list[str], np.ndarray]:
        """CSV header and the data matrix (``k,t,y1..,ybar1..,e1..,S1..,u1..,ghat1..``)."""
        names = ["k", "t"]
        blocks = [self.k[:, None].astype(float), self.t[:, None]]
        for f in ("y", "ybar", "e", "S", "u", "ghat"):
            names += [f"{f}{i + 1}" for i in range(self.m)]
            blocks.append(getattr(self, f))
        return names, np.hstack(blocks)

    def to_csv(self, path: str | Path) -> Path:
        """Write the trajectory as CSV (atomically); returns the path."""
        names, data = self.columns()
        buf = io.StringIO()
        buf.write(",".join(names) + "\n")
        for row in data:
            buf.write(f"{int(row[0])}," + ",".join(f"{v:.17g}" for v in row[1:]) + "\n")
        return atomic_write_text(path, buf.getvalue())

    def to_npz(self, path: str | Path) -> Path:
        """Write every array and the divergence info as NPZ (atomically)."""
        buf = io.BytesIO()
        np.savez(buf, k=self.k, t=self.t, y=self.y, ybar=self.ybar, e=self.e, S=self.S,
                 u=self.u, ghat=self.ghat, theta_norm=self.theta_norm, states=self.states,
                 diverged=self.diverged, diverged_at=-1 if self.diverged_at is None
                 else self.diverged_at, Ts=self.Ts)
        return atomic_write_bytes(path, buf.getvalue())

    # -- plotting ----------------------------------------------------------
    def plot(self, ax=None, kind: str = "outputs"):
        """Plot one kind of signal; returns the matplotlib Figure.

        Parameters
        ----------
        ax : matplotlib Axes, optional
            Draw every subsystem on this axes; by default a new Figure with one
            axes per subsystem (not registered with pyplot: nothing is shown).
        kind : {"outputs", "sliding", "inputs", "adaptive", "errors"}
            Outputs against reference, sliding variables, control inputs,
            ghat and |Theta|, or tracking errors.
        """
        from fsmc_sym.base._plotting import plot_result

        return plot_result(self, ax=ax, kind=kind)

    def save_figures(self, out_dir: str | Path, formats: Sequence[str] = ("png", "svg"),
                     kinds: Sequence[str] = ("outputs", "sliding", "inputs", "adaptive")
                     ) -> list[Path]:
        """Save each kind of figure in each format into ``out_dir``."""
        from fsmc_sym.base._plotting import save_figure

        out = []
        for kind in kinds:
            fig = self.plot(kind=kind)
            for fmt in formats:
                out.append(save_figure(fig, Path(out_dir) / f"{kind}.{fmt}"))
        return out


def _first_bad(W: np.ndarray, R: np.ndarray, threshold: float) -> tuple[int | None, str]:
    """First step index k whose state w_k or record rec_k is bad."""
    N = R.shape[1]
    bad_rec = ~np.all(np.isfinite(R) & (np.abs(R) <= threshold), axis=0)
    bad_w = ~np.all(np.isfinite(W) & (np.abs(W) <= threshold), axis=0)  # w_{k+1}
    bad = bad_rec.copy()
    bad[1:] |= bad_w[:-1]
    idx = np.flatnonzero(bad)
    if idx.size:
        k = int(idx[0])
        cols = R[:, k] if bad_rec[k] else W[:, k - 1]
        what = "non-finite" if not np.all(np.isfinite(cols)) else f"|value| > {threshold:g}"
        return k, f"{what} {'record' if bad_rec[k] else 'state'} at step {k}"
    if not np.all(np.isfinite(W[:, N - 1]) & (np.abs(W[:, N - 1]) <= threshold)):
        return N, f"non-finite or exploding state after the last step {N - 1}"
    return None, "completed"


def result_from_arrays(design: Design, w0: np.ndarray, W: np.ndarray, R: np.ndarray,
                       k0: int = 0, backend: str = "vm", elapsed: float = 0.0,
                       steps_requested: int | None = None) -> SimulationResult:
    """Build a :class:`SimulationResult` from rollout outputs (truncated at divergence).

    ``steps_requested`` defaults to the number of computed steps (a rollout
    that stopped early after a diverging chunk computed fewer).
    """
    m = design.m
    N = R.shape[1]
    bad, reason = _first_bad(W, R, design.simulation.divergence_threshold)
    keep = N if bad is None else min(bad, N)
    states = np.hstack([w0[:, None], W[:, :keep]]).T
    ks = np.arange(k0, k0 + keep)
    blocks = {f: R[j * m:(j + 1) * m, :keep].T.copy() for j, f in enumerate(RECORD_FIELDS)}
    blocks["theta_norm"] = theta_norms(design, states[:keep])
    plant = design.plant
    return SimulationResult(
        design_name=design.name, Ts=design.Ts, k=ks, t=ks * design.Ts, states=states,
        steps_requested=N if steps_requested is None else int(steps_requested),
        diverged=bad is not None, diverged_at=bad, reason=reason,
        backend=backend, elapsed_s=elapsed, r=_reference_values(design, ks),
        output_names=plant.output_names, output_units=plant.output_units,
        input_names=plant.input_names, input_units=plant.input_units, **blocks,
    )


def _reference_values(design: Design, ks: np.ndarray) -> np.ndarray | None:
    """r_i(k) of the reference model (2) at the steps ``ks`` (rows), for the figures.

    None if a signal cannot be evaluated numerically (a Python expression that
    does not accept CasADi numbers): the figures then leave r out.
    """
    if ks.size == 0:
        return np.zeros((0, design.m))
    k = ca.DM(ks.astype(float)).T
    try:
        cols = [np.asarray(ca.DM(s.reference.expr(k, design.Ts))).ravel()
                for s in design.subsystems]
    except (RuntimeError, TypeError, ValueError):
        return None
    out = np.column_stack([np.broadcast_to(c, ks.shape) for c in cols])
    return out.astype(float)


def theta_norms(design: Design, states: np.ndarray) -> np.ndarray:
    """|Theta_i| (2-norm) of each subsystem for each row of stacked states w."""
    z0 = 2 * design.n
    with np.errstate(all="ignore"):     # |Theta| of entries near 1e308 is inf, not a warning
        cols = [np.linalg.norm(states[:, z0 + off + 1:z0 + off + 1 + M], axis=1)
                for off, M in adaptive_layout(design)]
    return np.column_stack(cols) if cols else np.zeros((states.shape[0], 0))


RolloutFn = Callable[[np.ndarray, float], tuple[np.ndarray, np.ndarray]]

#: Steps per VM rollout call: long runs are simulated in chunks of this many
#: steps (building a mapaccum over 10^5 steps is slow), and a chunk that
#: diverges ends the run early.
VM_CHUNK = 2000
#: At most this many state values (chunk x len(w)) per VM rollout call: the mapaccum
#: materializes its chunk of states, and at n = 10 (295 245 state values) a chunk of 160
#: steps grew past 9.8 GB of memory (``fsmc simulate bench/designs/chain_n10.toml --steps
#: 160``, stopped), while 40 steps took 1.3 GB (issue 21). The numbers do not depend on it.
VM_CHUNK_VALUES = 3_000_000


def vm_rollout(design: Design, N: int | None = None, *, chunk: int = VM_CHUNK) -> RolloutFn:
    """A VM rollout ``(w0, k0) -> (W, REC)`` over N steps (default ``design.steps``).

    Evaluated in chunks of at most ``chunk`` steps, stopping after the chunk in
    which the run diverged (or at a signal). Building a ``mapaccum`` costs time
    proportional to its length, so short horizons run faster with a smaller
    chunk; a chunk holds at most :data:`VM_CHUNK_VALUES` state values (memory);
    the numbers do not depend on it (the same step graph in the same order).
    """
    N = design.steps if N is None else N
    step = closed_loop_step(design)
    chunk = max(1, min(chunk, VM_CHUNK_VALUES // step.size1_in(0)))
    cache: dict[int, ca.Function] = {}
    thr = design.simulation.divergence_threshold

    def rollout(w: np.ndarray, k0: float) -> tuple[np.ndarray, np.ndarray]:
        Ws, Rs, done = [], [], 0
        while done < N and not cancelled():
            size = min(chunk, N - done)
            if size not in cache:
                cache[size] = closed_loop_rollout(design, size, step=step)
            W, R = (np.asarray(v) for v in cache[size](w, k0 + done))
            Ws.append(W)
            Rs.append(R)
            done += size
            w = W[:, -1]
            if not (np.all(np.isfinite(W)) and np.all(np.abs(W) <= thr)):
                break  # diverged inside this chunk: result_from_arrays truncates
        if not Ws:    # stopped (signal) before the first chunk; the caller has raised
            return np.zeros((w.size, 0)), np.zeros((6 * design.m, 0))
        return np.hstack(Ws), np.hstack(Rs)

    return rollout


def simulate(design: Design, steps: int | None = None, *,
             rollout: RolloutFn | None = None, backend: str = "vm",
             w0: np.ndarray | None = None) -> SimulationResult:
    """Simulate the closed loop for ``steps`` (default: the design's) steps.

    Parameters
    ----------
    design : Design
    steps : int, optional
        Horizon N (default ``design.steps``).
    rollout : callable, optional
        ``rollout(w0, k0) -> (W, REC)``; default the CasADi VM rollout (in
        chunks of ``VM_CHUNK`` steps, stopping after a chunk that diverged).
        :func:`fsmc_sym.codegen.generator.simulate_c` passes the compiled C one.
    backend : str
        Label stored in the result.
    w0 : numpy.ndarray, optional
        Initial stacked state (default from the design).

    Returns
    -------
    SimulationResult
    """
    N = design.steps if steps is None else int(steps)
    if N < 1:
        raise ValueError(f"steps must be >= 1, got {N}")
    if rollout is None:
        rollout = vm_rollout(design, N)
    w0 = initial_state(design) if w0 is None else np.asarray(w0, dtype=float)
    def run() -> tuple[np.ndarray, np.ndarray]:
        with np.errstate(all="ignore"):
            return rollout(w0, 0.0)

    t0 = time.perf_counter()
    W, R = call_interruptibly(run)     # Ctrl-C / SIGTERM are seen at once (_signals)
    raise_if_cancelled()               # a rollout cut short by a signal is no result
    elapsed = time.perf_counter() - t0
    return result_from_arrays(design, w0, np.asarray(W), np.asarray(R), 0, backend, elapsed,
                              steps_requested=N)
