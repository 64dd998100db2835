"""Safe file handling: reading design files, checking output paths, temporaries.

* :func:`read_design_text` reads a design file only if it is a regular file of
  at most :data:`fsmc_sym.base.limits.MAX_FILE_BYTES`, decoded as strict UTF-8, with
  a message that says what the file is otherwise (UTF-8 with a byte-order
  mark, UTF-16, binary, or a byte that is not UTF-8 with its line and column);
* :func:`check_output_dir` / :func:`check_output_file` check, before any work,
  that an output can be written there (creating the missing folders, which
  :func:`remove_created` removes again when the command fails);
* :func:`make_temp_dir` makes temporaries named after the process (:func:`pid_tag`)
  and marked as fsmc's (:data:`TEMP_MARKER`); :func:`remove_stale` removes those of
  processes that no longer run (killed runs) -- only marked ones, never by name alone;
* :class:`OutputDir` is the one output-folder rule of every subcommand: a folder is
  used only if new, empty, or holding only what the same subcommand recorded in its
  marker (:data:`OUT_MARKER`), unless ``--force``; ``/``, ``$HOME`` and system folders
  never (:func:`check_not_protected`); inside it every write and delete is relative to
  the folder's descriptor and never follows a symbolic link (:func:`write_at`), and only
  recorded entries are deleted;
* :func:`private_dir` makes or checks an owner-only folder (the build cache);
* :func:`file_mode` is the mode a new file gets under the process umask.

Every problem is a :class:`~fsmc_sym.base.errors.DesignError` (the design file) or
:class:`~fsmc_sym.base.errors.PathError` (an output), both ``ValueError``, whose
message names the path, what was expected and what was found.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import stat
import tempfile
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
    "make_temp_dir",
    "mark_temp_dir",
    "unmark_temp_dir",
    "OutputDir",
    "OUT_MARKER",
    "check_not_protected",
    "private_dir",
    "write_at",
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


#: The marker file inside every temporary folder fsmc makes: its content is the folder's
#: own name. Only folders holding it are ever removed as stale (never by name alone).
TEMP_MARKER = ".fsmc-temp"


def make_temp_dir(parent: str | os.PathLike[str], prefix: str, kind: str = "") -> Path:
    """A new temporary folder ``<prefix>p<pid>-<kind>XXXX`` in ``parent``, marked as fsmc's.

    The marker (:data:`TEMP_MARKER`) is what :func:`remove_stale` checks before it
    removes the folder of a killed run: a user's folder of a similar name is never
    touched.
    """
    tmp = Path(tempfile.mkdtemp(prefix=f"{prefix}{pid_tag()}{kind}", dir=parent))
    try:
        fd = os.open(tmp / TEMP_MARKER, os.O_WRONLY | os.O_CREAT | os.O_EXCL | _NOFOLLOW,
                     0o600)
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(tmp.name)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return tmp


def mark_temp_dir(folder: str | os.PathLike[str]) -> None:
    """Mark an existing folder of this process (e.g. an old output renamed away before it
    is deleted) as a temporary of fsmc, so that a later run may remove it if this one is
    killed first."""
    f = Path(folder)
    fd = os.open(f / TEMP_MARKER, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | _NOFOLLOW, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as fh:
        fh.write(f.name)


def unmark_temp_dir(folder: str | os.PathLike[str]) -> None:
    """Remove the temp marker of a finished temporary folder about to become an output."""
    with contextlib.suppress(FileNotFoundError):
        os.unlink(Path(folder) / TEMP_MARKER)


def _is_own_temp(folder: Path, name: str) -> bool:
    """True when ``folder/name`` is a real folder holding fsmc's temp marker naming it
    (or the output marker of an fsmc output folder renamed away by this tool)."""
    try:
        st = os.lstat(folder / name)
        if not stat.S_ISDIR(st.st_mode):
            return False
        fd = os.open(folder / name / TEMP_MARKER, os.O_RDONLY | _NOFOLLOW)
    except OSError:
        return False
    with os.fdopen(fd, "rb") as fh:
        return fh.read(300) == name.encode("utf-8", "surrogateescape")


def remove_stale(folder: str | os.PathLike[str], prefix: str) -> list[str]:
    """Remove the temporary folders ``<prefix>p<pid>-*`` of killed processes.

    A folder is removed only when its process is gone *and* it holds the marker
    that :func:`make_temp_dir` wrote into it, naming it: entries are never removed
    by their name alone (a user's ``rep.old-backup/`` stays). Returns the names
    removed.
    """
    root = Path(folder)
    removed: list[str] = []
    try:
        names = os.listdir(root)
    except OSError:
        return removed
    for name in names:
        if not name.startswith(prefix):
            continue
        m = _PID_RE.match(name, len(prefix))
        if m is None or _alive(int(m.group(1))) or not _is_own_temp(root, name):
            continue
        shutil.rmtree(root / name, ignore_errors=True)
        removed.append(name)
    return removed


@contextlib.contextmanager
def staged_dir(out: str | os.PathLike[str] | OutputDir) -> Iterator[Path]:
    """A temporary folder inside ``out`` whose files are moved into ``out`` at the end.

    The files written into it appear in ``out`` together when the block succeeds
    (each keeps the mode of the file it replaces); when the block fails or is
    interrupted nothing is moved and the temporary folder is removed. Stale
    temporaries of killed runs are removed first. With an :class:`OutputDir`
    every file is recorded in its marker before it is moved in, and moved by
    ``dir_fd``-relative renames (a symbolic link in the folder is replaced, never
    followed).
    """
    od = out if isinstance(out, OutputDir) else None
    root = od.path if od is not None else Path(out)
    remove_stale(root, ".fsmc-tmp-")
    tmp = make_temp_dir(root, ".fsmc-tmp-", "stage-")
    try:
        yield tmp
        names = sorted(n for n in os.listdir(tmp) if n != TEMP_MARKER)
        if od is not None:
            od.record(*names)
        for name in names:
            _install_file(tmp, root, name, od)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _install_file(tmp: Path, root: Path, name: str, od: OutputDir | None) -> None:
    """Move ``tmp/name`` to ``root/name`` (keeping the mode of the file it replaces)."""
    if od is None:
        target = root / name
        if target.is_dir() and not target.is_symlink():
            raise PathError(f"cannot write {str(target)!r}: it is a folder")
        os.chmod(tmp / name, file_mode(target) if target.is_file() and not target.is_symlink()
                 else file_mode())
        os.replace(tmp / name, target)
        return
    try:
        st = os.stat(name, dir_fd=od.fd, follow_symlinks=False)
    except FileNotFoundError:
        st = None
    if st is not None and stat.S_ISDIR(st.st_mode):
        raise PathError(f"cannot write {str(root / name)!r}: it is a folder")
    os.chmod(tmp / name, stat.S_IMODE(st.st_mode) if st is not None and
             stat.S_ISREG(st.st_mode) else file_mode())
    src_fd = os.open(tmp, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.replace(name, name, src_dir_fd=src_fd, dst_dir_fd=od.fd)
    finally:
        os.close(src_fd)


# ---------------------------------------------------------------------------
# One output-folder rule for every subcommand
# ---------------------------------------------------------------------------

#: The marker of an fsmc output folder: which command wrote it and every entry it wrote.
OUT_MARKER = ".fsmc-written.json"
_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
_CLOEXEC = getattr(os, "O_CLOEXEC", 0)
#: Folders never used as an output folder, even with --force (and every parent of $HOME).
SYSTEM_FOLDERS = ("/", "/bin", "/boot", "/dev", "/etc", "/home", "/lib", "/lib32", "/lib64",
                  "/opt", "/proc", "/root", "/run", "/sbin", "/srv", "/sys", "/tmp", "/usr",
                  "/usr/bin", "/usr/lib", "/usr/local", "/usr/share", "/var", "/var/tmp",
                  "/mnt", "/media")


def private_dir(path: str | os.PathLike[str], what: str = "the cache") -> Path:
    """A folder only this user can use: created atomically with mode 0700 if missing
    (its parents too), else checked: a real folder, not a link, owned by this user, not
    readable or writable by anyone else. Checked on every call.

    Raises
    ------
    PathError
        Naming the folder, what was expected and what was found (e.g. a folder planted
        by another user, or mode 0777).
    """
    p = Path(path)
    if not p.is_absolute():
        p = Path.cwd() / p
    with contextlib.suppress(FileExistsError):
        p.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    try:
        os.mkdir(p, 0o700)            # atomic: either we made it, or it exists
        os.chmod(p, 0o700, follow_symlinks=False)
    except FileExistsError:
        pass
    except OSError as exc:
        raise PathError(f"{what}: cannot create the private folder {str(p)!r}: "
                        f"{exc.strerror}") from exc
    st = os.lstat(p)
    uid = os.getuid()
    if stat.S_ISLNK(st.st_mode) or not stat.S_ISDIR(st.st_mode):
        raise PathError(f"{what}: {str(p)!r} must be a folder owned by you, got "
                        f"{'a symbolic link' if stat.S_ISLNK(st.st_mode) else _kind(st.st_mode)}"
                        f"; remove it")
    if st.st_uid != uid or stat.S_IMODE(st.st_mode) & 0o077:
        raise PathError(f"{what}: {str(p)!r} must be owned by you (uid {uid}) with mode 0700, "
                        f"got owner uid {st.st_uid} and mode {stat.S_IMODE(st.st_mode):04o}; "
                        f"someone else may have planted it: remove it (or chmod 700 it if it "
                        f"is yours)")
    return p


def check_not_protected(path: str | os.PathLike[str], what: str = "--out") -> None:
    """Refuse ``/``, ``$HOME`` (and its parents), the temporary root and system folders.

    Raises
    ------
    PathError
        Even with ``--force``: these folders hold files of others.
    """
    real = os.path.realpath(path)
    protected = {os.path.realpath(p) for p in SYSTEM_FOLDERS}
    protected.add(os.path.realpath(tempfile.gettempdir()))
    home = os.path.expanduser("~")
    if home and home != "~":
        h = os.path.realpath(home)
        while True:
            protected.add(h)
            if os.path.dirname(h) == h:
                break
            h = os.path.dirname(h)
    if real in protected:
        raise PathError(f"{what}: refusing {str(path)!r} (resolves to {real!r}): an output "
                        f"folder must not be /, $HOME, the temporary root or a system folder, "
                        f"even with --force; give a new folder such as out/run1")


class OutputDir:
    """An output folder claimed by one fsmc command (see :meth:`claim`).

    Attributes
    ----------
    path : pathlib.Path
    fd : int
        The folder opened once; every operation inside is relative to it and never
        follows a symbolic link.
    command : str
    entries : set of str
        The entries recorded in :data:`OUT_MARKER` (written by this command).
    created : list of pathlib.Path
        The folders created for it (removed again if the command fails).
    """

    def __init__(self, path: Path, fd: int, command: str, entries: set[str],
                 created: list[Path]) -> None:
        self.path, self.fd, self.command = path, fd, command
        self.entries, self.created = set(entries), created
        self._root: OutputDir = self
        self._marked = _has_marker(fd)
        self._tmp: Path | None = None
        self._tmp_fd: int | None = None

    def temp_fd(self) -> int:
        """A private temporary folder inside the output folder (marked as fsmc's, so that
        a later run removes it after a SIGKILL); removed by :meth:`close`."""
        root = self._root
        if root._tmp_fd is None:
            remove_stale(root.path, ".fsmc-tmp-")
            root._tmp = make_temp_dir(root.path, ".fsmc-tmp-", "out-")
            root._tmp_fd = os.open(root._tmp, os.O_RDONLY | os.O_DIRECTORY | _NOFOLLOW)
        return root._tmp_fd

    @classmethod
    def claim(cls, path: str | os.PathLike[str], command: str, *, force: bool = False,
              what: str = "--out", legacy: set[str] | None = None,
              can_force: bool = True) -> OutputDir:
        """Check ``path`` before any work and open it for ``command``.

        Accepted: a missing or empty folder; a folder whose :data:`OUT_MARKER` says
        ``command`` wrote it and lists every entry present; anything else only with
        ``force`` (its files may then be overwritten, but only recorded entries are ever
        deleted). ``legacy``: entry names an older version of the command wrote, accepted
        without a marker. ``/``, ``$HOME`` and system folders are refused always.

        Raises
        ------
        PathError
            Naming the folder, the entry the tool did not write, or the tampered marker.
        """
        check_not_protected(path, what)
        created = check_output_dir(path, what)
        folder = Path(path)
        try:
            fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY | _CLOEXEC)
        except OSError as exc:
            remove_created(created)
            raise PathError(f"{what}: cannot open the folder {str(folder)!r}: "
                            f"{exc.strerror}") from exc
        try:
            entries = _check_owner(folder, fd, command, force, what, legacy, can_force)
        except BaseException:
            os.close(fd)
            remove_created(created)
            raise
        return cls(folder, fd, command, entries, created)

    def record(self, *names: str) -> None:
        """Add entries to the marker *before* they are written (a killed run leaves a
        marker that still covers them)."""
        for n in names:
            if not n or "/" in n or n in (".", "..", OUT_MARKER):
                raise PathError(f"refusing to write {n!r} in {str(self.path)!r}: not a plain "
                                f"entry name")
        if set(names) <= self.entries and self._marked:
            return
        self.entries |= set(names)
        self._marked = True
        body = json.dumps({"tool": "fsmc", "command": self.command,
                           "entries": sorted(self.entries)}, indent=1) + "\n"
        write_at(self.fd, OUT_MARKER, body.encode("utf-8"), str(self.path), self.temp_fd())

    def write_bytes(self, name: str, data: bytes) -> Path:
        """Write ``data`` to the entry ``name`` atomically (recorded first)."""
        self.record(name)
        write_at(self.fd, name, data, str(self.path), self.temp_fd())
        return self.path / name

    def write_text(self, name: str, text: str) -> Path:
        """:meth:`write_bytes` of UTF-8 text."""
        return self.write_bytes(name, text.encode("utf-8"))

    def subdir(self, name: str) -> OutputDir:
        """The sub-folder ``name`` (recorded, created if missing; a symbolic link or a
        file there is refused). Entries inside it are its own (its own marker)."""
        self.record(name)
        with contextlib.suppress(FileExistsError):
            os.mkdir(name, 0o777, dir_fd=self.fd)
        try:
            fd = os.open(name, os.O_RDONLY | os.O_DIRECTORY | _NOFOLLOW | _CLOEXEC,
                         dir_fd=self.fd)
        except OSError as exc:
            raise PathError(f"{str(self.path / name)!r} must be a folder written by fsmc "
                            f"(not a symbolic link or a file): {exc.strerror}") from exc
        sub = OutputDir(self.path / name, fd, self.command, set(), [])
        sub._root = self._root
        sub.entries = _marker_entries(sub.path, fd, self.command)
        return sub

    def remove(self, name: str) -> bool:
        """Remove the entry ``name`` if (and only if) it is recorded; never follows a link."""
        if name not in self.entries:
            return False
        try:
            st = os.stat(name, dir_fd=self.fd, follow_symlinks=False)
        except FileNotFoundError:
            return False
        if stat.S_ISDIR(st.st_mode):
            sub = self.subdir(name)
            try:
                for n in list(sub.entries):
                    sub.remove(n)
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(OUT_MARKER, dir_fd=sub.fd)
            finally:
                sub.close()
            with contextlib.suppress(OSError):
                os.rmdir(name, dir_fd=self.fd)
        else:
            os.unlink(name, dir_fd=self.fd)
        return True

    def refuse_links(self, names: tuple[str, ...] | list[str]) -> None:
        """Refuse (PathError naming it) any of ``names`` that is a symbolic link: the
        command writes them by path."""
        for n in names:
            with contextlib.suppress(FileNotFoundError):
                st = os.stat(n, dir_fd=self.fd, follow_symlinks=False)
                if stat.S_ISLNK(st.st_mode):
                    raise PathError(f"{str(self.path / n)!r} is a symbolic link (to "
                                    f"{os.readlink(n, dir_fd=self.fd)!r}); fsmc never "
                                    f"writes through a link: remove it")

    def discard_if_unused(self) -> None:
        """After a failed command: when this call created the folder and wrote nothing
        but the marker into it, remove the marker (the empty folder then goes too)."""
        if self.fd < 0 or not self.created or self.names():
            return
        with contextlib.suppress(OSError):
            os.unlink(OUT_MARKER, dir_fd=self.fd)

    def names(self) -> list[str]:
        """The entries present (the marker excluded)."""
        return sorted(n for n in os.listdir(self.fd)
                      if n != OUT_MARKER and not _is_own_temp(self.path, n))

    def close(self) -> None:
        """Close the folder's descriptor (and remove the temporary folder of the root)."""
        if self._tmp_fd is not None:
            os.close(self._tmp_fd)
            self._tmp_fd = None
            shutil.rmtree(self._tmp, ignore_errors=True)
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1

    def __enter__(self) -> OutputDir:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_at(dir_fd: int, name: str, data: bytes, shown: str = "",
             tmp_fd: int | None = None) -> None:
    """Write ``name`` in the folder ``dir_fd`` atomically: a new file (O_EXCL, O_NOFOLLOW)
    in the temporary folder ``tmp_fd`` (default ``dir_fd``) renamed over it, so a
    symbolic link there is replaced, never followed."""
    try:
        st = os.stat(name, dir_fd=dir_fd, follow_symlinks=False)
        if stat.S_ISDIR(st.st_mode):
            raise PathError(f"cannot write {os.path.join(shown, name)!r}: it is a folder")
        mode = stat.S_IMODE(st.st_mode) if stat.S_ISREG(st.st_mode) else file_mode()
    except FileNotFoundError:
        mode = file_mode()
    src = dir_fd if tmp_fd is None else tmp_fd
    tmp = f".fsmc-tmp-{pid_tag()}{os.urandom(6).hex()}"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | _NOFOLLOW | _CLOEXEC, 0o600,
                 dir_fd=src)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fchmod(fh.fileno(), mode)
        os.replace(tmp, name, src_dir_fd=src, dst_dir_fd=dir_fd)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp, dir_fd=src)
        raise


def _has_marker(fd: int) -> bool:
    try:
        return stat.S_ISREG(os.stat(OUT_MARKER, dir_fd=fd, follow_symlinks=False).st_mode)
    except OSError:
        return False


def _read_marker(folder: Path, fd: int) -> dict | None:
    """The parsed marker of a folder, None if there is none.

    Raises
    ------
    PathError
        A marker that is a link, not a regular file, too large or not fsmc's JSON.
    """
    shown = str(folder / OUT_MARKER)
    try:
        mfd = os.open(OUT_MARKER, os.O_RDONLY | _NOFOLLOW | _CLOEXEC
                      | getattr(os, "O_NONBLOCK", 0), dir_fd=fd)
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise PathError(f"{shown!r} is not a regular file written by fsmc (a symbolic link?): "
                        f"{exc.strerror}; remove it or use another folder") from exc
    with os.fdopen(mfd, "rb") as fh:
        mode = os.fstat(fh.fileno()).st_mode
        if not stat.S_ISREG(mode):
            raise PathError(f"{shown!r} must be a regular file, got {_kind(mode)}")
        data = fh.read(1 << 25)
    try:
        doc = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise PathError(f"{shown!r} was changed: expected fsmc's JSON record of the files it "
                        f"wrote, found text that does not parse ({exc})") from None
    ok = (isinstance(doc, dict) and doc.get("tool") == "fsmc"
          and isinstance(doc.get("command"), str) and isinstance(doc.get("entries"), list)
          and all(isinstance(e, str) and e and "/" not in e and e not in (".", "..")
                  for e in doc["entries"]))
    if not ok:
        raise PathError(f"{shown!r} was changed: expected {{tool: fsmc, command, entries: "
                        f"[names]}}, found {str(doc)[:120]!r}")
    return doc


def _marker_entries(folder: Path, fd: int, command: str) -> set[str]:
    doc = _read_marker(folder, fd)
    return set(doc["entries"]) if doc is not None and doc["command"] == command else set()


def _check_owner(folder: Path, fd: int, command: str, force: bool, what: str,
                 legacy: set[str] | None, can_force: bool = True) -> set[str]:
    """The recorded entries of ``folder`` for ``command`` (see :meth:`OutputDir.claim`)."""
    doc = _read_marker(folder, fd)
    present = sorted(n for n in os.listdir(fd)
                     if n != OUT_MARKER and not _is_own_temp(folder, n))
    hint = ("; use an empty or new folder" + (", or --force to write into it anyway"
                                              if can_force else ""))
    if doc is not None and doc["command"] != command:
        if present and not force:
            raise PathError(f"{what}: {str(folder)!r} holds the output of 'fsmc "
                            f"{doc['command']}', not of 'fsmc {command}' ({OUT_MARKER}){hint}")
        return set()
    recorded = set(doc["entries"]) if doc is not None else set(legacy or ())
    foreign = [n for n in present if n not in recorded]
    if foreign and not force:
        shown = ", ".join(foreign[:5]) + (", ..." if len(foreign) > 5 else "")
        raise PathError(f"{what}: {str(folder)!r} is not empty and holds files fsmc {command} "
                        f"did not write ({shown}){hint}")
    return recorded if doc is not None else set(legacy or ()) & set(present)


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
