"""A forked helper process that imports the Lemma 2 SDP's modules while ``fsmc verify``
runs the other checks (issue 21 item 3).

Most of the time of ``fsmc verify`` on the paper's examples went into importing cvxpy;
the SDPs are now formulated directly for Clarabel (:mod:`verification.lmi`), and what is
left to overlap is the import of scipy.sparse and Clarabel (about 0.16 s of CPU) and the
SDPs themselves. Measured interleaved on the two shared cores (ten runs each), the
helper still paid at a light load (wall median 0.625 s against 0.739 s in one process,
the same CPU time) but not on oversubscribed cores (load 3.3: 2.37 s against 1.96 s), so
it is kept, and ``FSMC_HELPER=0`` turns it off. :meth:`Helper.start` forks the command at
its start (:func:`fsmc_cli._entry.run`, before even the argument parser is imported),
while it is still a single-threaded process that has imported neither numpy nor CasADi
(so the fork copies nothing that could be in an inconsistent state), and the child
imports the given modules at once (this module imports only the standard library, so
that the fork comes early). The parent computes the inputs of the job and hands it over
(:meth:`Helper.submit`), goes on with the other checks, then collects the result
(:meth:`Helper.result`). ``fsmc verify``'s job is the SDP stage of Lemma 2
(:func:`verification._lemma2_stages`); the parent does the exact certificates.

Robustness:

* the job is a picklable ``fn(*args)`` run by the same code in the child; its result
  comes back pickled (doubles unchanged), so it is the result the parent would have
  computed. When anything goes wrong with the helper (it could not be started, the child
  died or was killed, the result does not unpickle), :meth:`Helper.result` runs the job
  in the parent instead: the outcome never depends on the helper;
* the job and its result go through two anonymous files (``memfd``, else unlinked
  temporary files: no pipe buffer to fill, so no dead lock); a one-byte pipe says "go"
  and the child's exit says "done";
* signals: the child restores the default SIGINT / SIGTERM actions (a Ctrl-C, sent to
  the whole foreground process group, ends it at once and quietly); the parent waits in
  ``os.waitpid``, which a signal interrupts (KeyboardInterrupt or ``Terminated`` as
  anywhere else), and :meth:`Helper.close` kills and reaps the child in every case
  (call it in a ``finally``); a child whose parent was killed (SIGKILL) finds the "go"
  pipe at EOF and exits, or ends after its job. The child's stdout is /dev/null (a
  pipe reader sees EOF when the parent exits); its stderr is the parent's (a warning of
  the job is printed as in-process);
* the helper is used only where it pays and is safe: a POSIX ``fork``, two cores or
  more, one thread, the modules not imported yet (i.e. a fresh ``fsmc`` process);
  ``FSMC_HELPER=0`` turns it off (the same results, the job then runs in-process). On a
  machine whose cores are busy with other work the overlap gains little and the helper
  costs the CPU time of its second numpy import.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import pickle
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from typing import Any

__all__ = ["Helper", "VERIFY_IMPORTS"]

#: What the helper process of ``fsmc verify`` imports at once (the Lemma 2 SDP's stack:
#: Clarabel and scipy.sparse, no cvxpy).
VERIFY_IMPORTS = ("scipy.sparse", "clarabel", "verification.lmi", "verification.polynomials")

#: The environment variable that turns the helper off (``FSMC_HELPER=0``).
ENV = "FSMC_HELPER"


def _temp_fd() -> int:
    """An anonymous file (memfd), else a private (0600) temporary file already unlinked:
    its descriptor."""
    if hasattr(os, "memfd_create"):
        with contextlib.suppress(OSError):
            return os.memfd_create("fsmc-helper", os.MFD_CLOEXEC)
    import tempfile

    fd, path = tempfile.mkstemp(prefix="fsmc-helper-")
    os.unlink(path)
    return fd


def _cores() -> int:
    """How many cores this process may run on (the helper pays only with two or more)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _read_all(fd: int) -> bytes:
    """The whole content of the file ``fd`` (from offset 0, whatever its offset)."""
    size = os.fstat(fd).st_size
    parts, off = [], 0
    while off < size:
        chunk = os.pread(fd, size - off, off)
        if not chunk:
            break
        parts.append(chunk)
        off += len(chunk)
    return b"".join(parts)


def _write_all(fd: int, data: bytes) -> None:
    """Write ``data`` into the file ``fd`` from offset 0."""
    view, off = memoryview(data), 0
    while off < len(data):
        off += os.pwrite(fd, view[off:], off)


def _child(modules: Sequence[str], go: int, job: int, out: int) -> None:
    """The helper process: import ``modules``, wait for the job, run it, write its result,
    exit (never returns)."""
    code = 1
    try:
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, 1)
        os.close(null)
        for name in modules:
            importlib.import_module(name)
        if os.read(go, 1) == b"1":
            fn, args = pickle.loads(_read_all(job))
            _write_all(out, pickle.dumps(fn(*args), protocol=pickle.HIGHEST_PROTOCOL))
            code = 0
    except BaseException:       # the parent then runs the job itself
        code = 1
    finally:
        try:
            sys.stderr.flush()
        finally:
            os._exit(code)


class Helper:
    """A forked process that imports ``modules`` and then runs one job for the parent.

    Use ``helper = Helper.start(("clarabel",))`` (None when not used), ``submit``,
    ``result`` and, in a ``finally``, ``close``.
    """

    def __init__(self, pid: int, go: int, job: int, out: int) -> None:
        self._pid: int | None = pid
        self._go: int | None = go
        self._job, self._out = job, out
        self._call: tuple[Callable[..., Any], tuple[Any, ...]] | None = None
        self._status: int | None = None

    @classmethod
    def start(cls, modules: Sequence[str]) -> Helper | None:
        """Fork the helper, which imports ``modules`` at once; None when it would not pay or
        might not be safe (no ``os.fork``, fewer than two cores for this process, more
        than one thread, the modules already imported, ``FSMC_HELPER=0``) or when the
        fork fails."""
        if os.environ.get(ENV, "1") == "0" or not hasattr(os, "fork") or _cores() < 2 or \
                threading.active_count() != 1 or any(m in sys.modules for m in modules):
            return None
        fds: list[int] = []
        try:
            fds += [_temp_fd(), _temp_fd()]
            fds += os.pipe()
            for stream in (sys.stdout, sys.stderr):
                if stream is not None:
                    stream.flush()  # nothing buffered is written twice
            pid = os.fork()
        except OSError:
            for fd in fds:
                os.close(fd)
            return None
        job, out, go_r, go_w = fds
        if pid == 0:
            os.close(go_w)
            _child(tuple(modules), go_r, job, out)
        os.close(go_r)
        return cls(pid, go_w, job, out)

    @property
    def pid(self) -> int | None:
        """The child's pid while it is not reaped."""
        return self._pid

    def submit(self, fn: Callable[..., Any], *args: Any) -> None:
        """Hand the job ``fn(*args)`` to the helper (once); ``fn`` and ``args`` must pickle
        (``fn`` a module-level function)."""
        if self._call is not None:
            raise RuntimeError("the helper runs one job")
        self._call = (fn, args)
        try:
            _write_all(self._job, pickle.dumps((fn, args), protocol=pickle.HIGHEST_PROTOCOL))
            os.write(self._go, b"1")
        except (OSError, pickle.PicklingError, TypeError, AttributeError):
            self._kill()            # result() runs the job here
        finally:
            self._close_go()

    def result(self) -> Any:
        """The job's result: from the helper when it delivered one, else computed here."""
        if self._call is None:
            raise RuntimeError("no job was submitted")
        fn, args = self._call
        if self._pid is not None:
            _, status = os.waitpid(self._pid, 0)     # a signal interrupts the wait
            self._pid, self._status = None, status
        if self._status is not None and os.WIFEXITED(self._status) and \
                os.WEXITSTATUS(self._status) == 0:
            try:
                return pickle.loads(_read_all(self._out))
            except Exception:       # a damaged result: compute it here
                pass
        return fn(*args)

    def _close_go(self) -> None:
        if self._go is not None:
            os.close(self._go)
            self._go = None

    def _kill(self) -> None:
        """Kill and reap the child (if it still runs)."""
        if self._pid is None:
            return
        with contextlib.suppress(ProcessLookupError):
            os.kill(self._pid, signal.SIGKILL)
        with contextlib.suppress(ChildProcessError):
            os.waitpid(self._pid, 0)
        self._pid, self._status = None, None

    def close(self) -> None:
        """Stop the child (killed if it still runs) and free the files; idempotent."""
        self._close_go()
        self._kill()
        for name in ("_job", "_out"):
            fd = getattr(self, name)
            if fd is not None:
                os.close(fd)
                setattr(self, name, None)
