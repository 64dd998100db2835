"""Safe file handling: reading design files, checking output paths, temporaries.

* :func:`read_design_text` reads a design file only if it is a regular file of
  at most :data:`fsmc_sym.base.limits.MAX_FILE_BYTES`, decoded as strict UTF-8, with
  a message that says what the file is otherwise (UTF-8 with a byte-order
  mark, UTF-16, binary, or a byte that is not UTF-8 with its line and column);
* :func:`check_output_dir` / :func:`check_output_file` check, before any work,
  that an output can be written there (creating the missing folders, which
  :func:`remove_created` removes again when the command fails);
* :func:`pid_tag`, :func:`remove_stale` name temporaries after the process that
  made them and remove those of processes that no longer run (killed runs);
* :func:`file_mode` is the mode a new file gets under the process umask.

Every problem is a :class:`~fsmc_sym.base.errors.DesignError` (the design file) or
:class:`~fsmc_sym.base.errors.PathError` (an output), both ``ValueError``, whose
message names the path, what was expected and what was found.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import stat
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

from fsmc_sym.base.errors import DesignError, PathError
from fsmc_sym.base.limits import MAX_FILE_BYTES

__all__ = [
    "read_design_text",
    "check_output_dir",
    "check_output_file",
    "remove_created",
    "staged_dir",
    "pid_tag",
    "remove_stale",
    "umask",
    "file_mode",
]


# ---------------------------------------------------------------------------
# Reading
# ---------------------------------------------------------------------------

def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a named pipe"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def read_design_text(path: str | os.PathLike[str]) -> str:
    """The text of a design file, refusing anything that is not a small UTF-8 file.

    Raises
    ------
    DesignError
        Missing or unreadable file, not a regular file (folder, device, pipe such as
        ``/dev/zero``), larger than ``MAX_FILE_BYTES``, or not UTF-8.
    """
    p = str(path)
    try:
        st = os.stat(p)
    except OSError as exc:
        raise DesignError(f"cannot read design file {p!r}: {exc.strerror}") from exc
    if not stat.S_ISREG(st.st_mode):
        raise DesignError(f"design file {p!r} must be a regular file, got {_kind(st.st_mode)}")
    if st.st_size > MAX_FILE_BYTES:
        raise DesignError(f"design file {p!r} is {st.st_size} bytes; the limit is "
                          f"{MAX_FILE_BYTES} bytes (MAX_FILE_BYTES)")
    try:
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise DesignError(f"cannot read design file {p!r}: {exc.strerror}") from exc
    with os.fdopen(fd, "rb") as fh:
        st = os.fstat(fh.fileno())
        if not stat.S_ISREG(st.st_mode):  # replaced between stat and open
            raise DesignError(f"design file {p!r} must be a regular file, got "
                              f"{_kind(st.st_mode)}")
        data = fh.read(MAX_FILE_BYTES + 1)
    if len(data) > MAX_FILE_BYTES:
        raise DesignError(f"design file {p!r} is larger than the limit of {MAX_FILE_BYTES} "
                          f"bytes (MAX_FILE_BYTES)")
    return decode_design_bytes(data, p)


def decode_design_bytes(data: bytes, where: str) -> str:
    """Strict UTF-8 decoding with a message naming the encoding problem."""
    if data.startswith(b"\xef\xbb\xbf"):
        raise DesignError(f"design file {where!r} starts with a UTF-8 byte-order mark (BOM); "
                          f"TOML files are UTF-8 without BOM: save it as 'UTF-8' (not "
                          f"'UTF-8 with BOM')")
    if data.startswith((b"\xff\xfe", b"\xfe\xff")) or (
            len(data) >= 4 and (data[1::2][:8].count(0) >= 4 or data[0::2][:8].count(0) >= 4)
            and b"\x00" in data[:8]):
        raise DesignError(f"design file {where!r} is UTF-16 encoded; TOML files must be "
                          f"UTF-8: convert it (e.g. iconv -f UTF-16 -t UTF-8)")
    if b"\x00" in data:
        raise DesignError(f"design file {where!r} is binary (it contains NUL bytes at offset "
                          f"{data.index(0)}); expected a UTF-8 TOML text file")
    try:
        return data.decode("utf-8", errors="strict")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        col = exc.start - (data.rfind(b"\n", 0, exc.start) + 1) + 1
        byte = data[exc.start]
        hint = (" (Latin-1 or Windows-1252 text? convert it with iconv -f latin1 -t UTF-8)"
                if 0x80 <= byte <= 0xff else "")
        raise DesignError(f"design file {where!r} is not UTF-8: byte 0x{byte:02x} at line "
                          f"{line}, column {col} cannot be decoded{hint}") from exc


# ---------------------------------------------------------------------------
# Output paths
# ---------------------------------------------------------------------------

def _probe(folder: Path, what: str, shown: str) -> None:
    """Create and remove a file in ``folder``: the only sure test that it is writable."""
    try:
        fd, tmp = tempfile.mkstemp(prefix=".fsmc-probe-", dir=folder)
    except OSError as exc:
        raise PathError(f"{what}: cannot write into {shown!r}: "
                          f"{exc.strerror or exc}") from exc
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(tmp)


def _make_dirs(folder: Path, what: str) -> list[Path]:
    """Create ``folder`` and its missing parents; return the folders created (outermost first)."""
    missing: list[Path] = []
    cur = folder
    while not cur.exists() and not cur.is_symlink():
        missing.append(cur)
        if cur.parent == cur:
            break
        cur = cur.parent
    if cur.exists() and not cur.is_dir():
        raise PathError(f"{what}: {str(folder)!r} cannot be created: {str(cur)!r} is a file, "
                          f"not a folder")
    created: list[Path] = []
    for d in reversed(missing):
        try:
            d.mkdir()
        except FileExistsError:
            if not d.is_dir():
                remove_created(created)
                raise PathError(f"{what}: {str(d)!r} exists and is not a folder") from None
            continue
        except OSError as exc:
            remove_created(created)
            raise PathError(f"{what}: cannot create the folder {str(d)!r}: "
                              f"{exc.strerror or exc}") from exc
        created.append(d)
    return created


def check_output_dir(path: str | os.PathLike[str], what: str = "--out") -> list[Path]:
    """Check, before any work, that ``path`` is (or can be made) a writable folder.

    Missing folders are created; they are returned so that a failing command can
    remove them again (:func:`remove_created`).

    Raises
    ------
    PathError
        ``path`` is an existing file, a parent is a file, or it cannot be written.
    """
    folder = Path(path)
    if folder.is_symlink() and not folder.exists():
        raise PathError(f"{what}: {str(folder)!r} is a dangling symbolic link")
    if folder.exists() and not folder.is_dir():
        raise PathError(f"{what} must be a folder, got the existing file {str(folder)!r}")
    created = _make_dirs(folder, what)
    try:
        _probe(folder, what, str(folder))
    except PathError:
        remove_created(created)
        raise
    return created


def check_output_file(path: str | os.PathLike[str], what: str = "--json") -> list[Path]:
    """Check, before any work, that the file ``path`` can be written.

    Raises
    ------
    PathError
        ``path`` is a folder (or another non-regular file), or its folder cannot be
        written.
    """
    p = Path(path)
    if p.is_dir():
        raise PathError(f"{what} must be a file name, got the folder {str(p)!r}")
    if p.exists() and not p.is_file():
        raise PathError(f"{what} must be a regular file, got {str(p)!r}")
    if p.name in ("", ".", ".."):
        raise PathError(f"{what} must be a file name, got {str(p)!r}")
    for up in p.parents:                  # the first existing folder on the way up
        if up.exists() or up.is_symlink():
            if not up.is_dir():
                raise PathError(f"{what}: cannot write {str(p)!r}: {str(up)!r} is a file, "
                                f"not a folder")
            break
    return check_output_dir(p.parent if str(p.parent) else Path("."), what)


def remove_created(created: list[Path]) -> None:
    """Remove the folders of :func:`check_output_dir` again, innermost first, if empty."""
    for d in reversed(created):
        with contextlib.suppress(OSError):
            d.rmdir()


# ---------------------------------------------------------------------------
# Temporaries of this process, stale ones of killed processes
# ---------------------------------------------------------------------------

def pid_tag() -> str:
    """``p<pid>-``: put into temporary names so that later runs can tell stale ones."""
    return f"p{os.getpid()}-"


_PID_RE = re.compile(r"p(\d+)-")


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale(folder: str | os.PathLike[str], prefix: str, *,
                 untagged_age_s: float = 3600.0) -> list[str]:
    """Remove the entries ``<prefix>p<pid>-*`` of ``folder`` whose process is gone.

    Entries ``<prefix>*`` without a process tag (older versions) are removed when
    older than ``untagged_age_s``. Returns the names removed.
    """
    root = Path(folder)
    removed: list[str] = []
    try:
        entries = list(root.iterdir())
    except OSError:
        return removed
    now = time.time()
    for e in entries:
        name = e.name
        if not name.startswith(prefix):
            continue
        m = _PID_RE.match(name, len(prefix))
        try:
            if m is not None:
                if _alive(int(m.group(1))):
                    continue
            elif now - e.lstat().st_mtime < untagged_age_s:
                continue
            if e.is_dir() and not e.is_symlink():
                shutil.rmtree(e, ignore_errors=True)
            else:
                e.unlink()
        except OSError:
            continue
        removed.append(name)
    return removed


@contextlib.contextmanager
def staged_dir(out: str | os.PathLike[str]) -> Iterator[Path]:
    """A temporary folder inside ``out`` whose files are moved into ``out`` at the end.

    The files written into it appear in ``out`` together when the block succeeds
    (each keeps the mode of the file it replaces); when the block fails or is
    interrupted nothing is moved and the temporary folder is removed. Stale
    temporaries of killed runs are removed first.
    """
    root = Path(out)
    remove_stale(root, ".fsmc-tmp-")
    tmp = Path(tempfile.mkdtemp(prefix=f".fsmc-tmp-{pid_tag()}stage-", dir=root))
    try:
        yield tmp
        for p in sorted(tmp.iterdir()):
            target = root / p.name
            if target.is_dir() and not target.is_symlink():
                raise PathError(f"cannot write {str(target)!r}: it is a folder")
            os.chmod(p, file_mode(target) if target.is_file() and not target.is_symlink()
                     else file_mode())
            os.replace(p, target)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


# ---------------------------------------------------------------------------
# Modes
# ---------------------------------------------------------------------------

def umask() -> int:
    """The process umask (read without changing it where the system allows)."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def file_mode(existing: str | os.PathLike[str] | None = None) -> int:
    """Mode for a written file: that of the file it replaces, else ``0o666 & ~umask``."""
    if existing is not None:
        with contextlib.suppress(OSError):
            st = os.stat(existing)
            if stat.S_ISREG(st.st_mode):
                return stat.S_IMODE(st.st_mode)
    return 0o666 & ~umask()
