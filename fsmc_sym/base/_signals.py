"""Prompt, clean stops on Ctrl-C (SIGINT) and SIGTERM.

* :func:`handle_signals` (used by the ``fsmc`` command line) turns SIGTERM into a
  :class:`Terminated` exception, so that ``finally`` blocks and ``except
  BaseException`` clean-ups run (temporary folders of reports and builds are
  removed) exactly as for Ctrl-C's :class:`KeyboardInterrupt`. SIGINT is handled
  even when it was ignored at start (background jobs of a shell), so that an
  explicit ``kill -INT`` stops the command. A second signal
  while the first is being handled ends the process at once (``os._exit``).
* :func:`call_interruptibly` runs a long computation (a CasADi rollout, a
  compiled C rollout through ctypes; both release the GIL) in a worker thread
  while the main thread waits, so the main thread sees a signal at once instead
  of after the computation. The worker is told to stop (:func:`cancelled`) and
  stops at its next check (between rollout chunks).
* :func:`deferred_signals` holds a signal back while native code that catches it
  runs (IPOPT through CasADi turns a KeyboardInterrupt raised in its callbacks
  into a warning and a normal return): the flag is set at once, the exception is
  raised when the block ends.

Exit codes of the command line: 130 after SIGINT, 143 after SIGTERM.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

__all__ = ["Terminated", "handle_signals", "call_interruptibly", "cancelled",
           "deferred_signals", "raise_if_cancelled", "EXIT_SIGINT",
           "EXIT_SIGTERM"]

EXIT_SIGINT = 128 + signal.SIGINT
EXIT_SIGTERM = 128 + signal.SIGTERM

T = TypeVar("T")


class Terminated(BaseException):
    """Raised in the main thread when the process receives SIGTERM."""

    def __init__(self, signum: int = signal.SIGTERM) -> None:
        super().__init__(f"terminated by signal {signal.Signals(signum).name}")
        self.signum = signum


_state = threading.local()
_cancel = threading.Event()
_received: list[int] = []
_deferring: list[bool] = []          # non-empty inside deferred_signals (main thread)


def cancelled() -> bool:
    """Whether a stop was requested (checked by long computations between chunks)."""
    ev = getattr(_state, "cancel", None)
    return _cancel.is_set() or (ev is not None and ev.is_set())


def raise_if_cancelled() -> None:
    """Raise KeyboardInterrupt (or :class:`Terminated`) when a stop was requested: for a
    computation that returned early because of :func:`cancelled`, so that its partial
    result is never taken for a finished one."""
    if cancelled():
        _raise_for(_received[0] if _received else signal.SIGINT)


def _handler(signum: int, frame: Any) -> None:
    _cancel.set()
    _received.append(signum)
    if len(_received) > 1:            # second signal: the clean-up itself hangs
        os._exit(128 + signum)
    if _deferring:                    # raised when deferred_signals ends
        return
    _raise_for(signum)


def _raise_for(signum: int) -> None:
    if signum == signal.SIGINT:
        raise KeyboardInterrupt
    raise Terminated(signum)


@contextlib.contextmanager
def deferred_signals() -> Iterator[None]:
    """Hold SIGINT/SIGTERM back for the block (in the main thread, under
    :func:`handle_signals`); raise KeyboardInterrupt or :class:`Terminated` after it.

    For native code that would swallow the exception (CasADi's IPOPT interface
    prints ``KeyboardInterruptException`` and returns normally): the signal is
    recorded at once (:func:`cancelled` is true), the block runs to its end, and
    the exception comes out of the ``with`` statement. A second signal still ends
    the process at once.
    """
    main = threading.current_thread() is threading.main_thread()
    if not main:
        yield
        return
    seen = len(_received)
    _deferring.append(True)
    try:
        yield
    finally:
        _deferring.pop()
    if len(_received) > seen and not _deferring:
        _raise_for(_received[seen])


@contextlib.contextmanager
def handle_signals() -> Iterator[None]:
    """Install the SIGINT/SIGTERM handlers for the duration (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        # also when ignored: a shell starts background jobs with SIGINT ignored, and a
        # `kill -INT` sent to one must still stop it (SIGHUP, which nohup ignores, is kept)
        old[sig] = signal.getsignal(sig)
        signal.signal(sig, _handler)
    _cancel.clear()
    _received.clear()
    try:
        yield
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
        _cancel.clear()           # a later call in this process starts afresh


def _raise_lost_signal() -> None:
    """Raise the exception of a received signal whose exception was lost.

    The handler raises KeyboardInterrupt (or :class:`Terminated`) wherever the main
    thread is; inside a Python callback of a C extension it can be swallowed (CasADi's
    SWIG type checks, e.g. ``DM_from_csc`` during ``ca.plus`` while a graph is built),
    and only :func:`cancelled` remembers it. Raised here instead of running on.
    """
    if _cancel.is_set() and _received:
        if _received[0] == signal.SIGINT:
            raise KeyboardInterrupt
        raise Terminated(_received[0])


def call_interruptibly(fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
    """``fn(*args, **kwargs)`` in a worker thread, the main thread waiting for it.

    The main thread stays responsive to signals: KeyboardInterrupt (or
    :class:`Terminated`) is raised here at once, the worker is asked to stop
    (:func:`cancelled` becomes true) and, being a daemon thread, never delays the
    exit of the process. Called from another thread it simply calls ``fn``.
    """
    if threading.current_thread() is not threading.main_thread() or \
            getattr(_state, "inside", False):
        return fn(*args, **kwargs)
    _raise_lost_signal()
    box: dict[str, Any] = {}
    stop = threading.Event()

    def run() -> None:
        _state.inside = True
        _state.cancel = stop
        try:
            box["value"] = fn(*args, **kwargs)
        except BaseException as exc:  # re-raised in the caller's thread
            box["error"] = exc

    worker = threading.Thread(target=run, name="fsmc-worker", daemon=True)
    worker.start()
    try:
        while worker.is_alive():
            worker.join(0.05)
    except BaseException:
        stop.set()
        raise
    _raise_lost_signal()
    if "error" in box:
        raise box["error"]
    return box["value"]
