"""Atomic, durable file writes: the one place corkit replaces a file or a directory.

A reader of any corkit artefact (checkpoint, ``eval.json``, report, store manifest, dataset
version, pipeline state, journal) sees the old content or the new one, never a mix, and what
was acknowledged survives a power cut. The recipe, in every writer:

1. write to a temporary file *in the same directory* (a rename across file systems is a copy);
2. flush and ``fsync`` the file, so its bytes are on disk before its name is;
3. ``os.replace`` it onto the target (atomic on POSIX);
4. ``fsync`` the directory, so the rename itself is on disk.

A failure anywhere (an exception, ENOSPC, a kill before step 3) leaves the target untouched
and removes the temporary file where it can.

Result files (``eval.json``, reports) also get the user-facing checks: an output path that
cannot be used (a folder where a file is wanted, an unwritable place) is a user mistake, a
:class:`CorkitError` naming the option, raised before the work that would produce the file.
A leaf module: it imports only :mod:`corkit.errors`.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import tempfile
from pathlib import Path
from typing import IO, Any, Callable, Iterator

from corkit.errors import CorkitError


def _fsync(fd: int) -> None:
    """``os.fsync`` of every file corkit writes: where a full disk or a failing device shows
    up at the latest (the fault tests replace this function to simulate ENOSPC)."""
    os.fsync(fd)


def _named(exc: OSError, path: Path) -> OSError:
    """``exc`` naming ``path`` when it names no file (an fsync or write error names none)."""
    if exc.filename is not None or not exc.errno:
        return exc
    return OSError(exc.errno, exc.strerror or os.strerror(exc.errno), str(path))  # keeps the subclass


def naming(exc: OSError, path: str | os.PathLike) -> OSError:
    """``exc`` naming ``path`` when it names no file, for a writer that catches it itself."""
    return _named(exc, Path(path))


def try_lock_file(path: Path, make_parent: Callable[[], None]) -> int | None:
    """An exclusive, non-blocking ``flock`` on the file at ``path`` (created if absent), with
    this process's pid written into it: the open descriptor, or None when another process holds
    it. The lock goes with the process, so a killed holder never leaves a stale lock.

    ``make_parent`` (re)creates the folder before each try. A holder may remove the lock file —
    or its folder — as it releases: a lock on a removed file locks nothing, so only the file still
    at the path counts, and a vanished folder is made again. Other ``OSError``s propagate."""
    while True:
        make_parent()
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except FileNotFoundError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            return None
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
    except OSError:
        os.close(fd)  # the lock goes with it
        raise
    return fd


def fsync_dir(path: str | os.PathLike) -> None:
    """Make a directory's entries (new names, renames) durable."""
    fd = os.open(os.fspath(path), os.O_RDONLY)
    try:
        _fsync(fd)
    finally:
        os.close(fd)


def _temp_name(path: Path) -> Path:
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    umask = os.umask(0)  # mkstemp makes 0600 files; give the usual mode (0666 less the umask)
    os.umask(umask)
    os.chmod(name, 0o666 & ~umask)
    return Path(name)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path beside ``path`` for writers that want a file name (pyarrow, h5py).

    The caller writes the file there; on a clean exit it is fsynced and renamed onto ``path``.
    """
    path = Path(path)
    tmp = _temp_name(path)
    try:
        yield tmp
        with open(tmp, "rb+") as fh:
            _fsync(fh.fileno())
        replace(tmp, path)
    except OSError as exc:  # a full disk, a read-only place: the error names the target
        raise _named(exc, path) from None
    finally:
        tmp.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "wb", **kwargs: Any) -> Iterator[IO]:
    """``open(path, mode)`` whose content appears at ``path`` only when the block succeeds."""
    if not mode.startswith("w"):
        raise ValueError(f"atomic_open writes a whole file; mode must start with 'w', got {mode!r}")
    with atomic_path(path) as tmp:
        with open(tmp, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            _fsync(fh.fileno())


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    with atomic_open(path, "wb") as fh:
        fh.write(data)


def write_text(path: str | os.PathLike, text: str) -> None:
    write_bytes(path, text.encode("utf-8"))


def write_json(path: str | os.PathLike, payload: Any, **dumps: Any) -> None:
    """``json.dumps(payload, **dumps)`` plus a final newline (default indent 2)."""
    dumps.setdefault("indent", 2)
    write_text(path, json.dumps(payload, **dumps) + "\n")


def write_new(path: str | os.PathLike, data: bytes) -> None:
    """Write and fsync a file inside a directory nobody reads yet (a version being built).

    No rename: the directory itself is renamed into place later with :func:`replace`.
    """
    try:
        with open(path, "wb") as fh:
            fh.write(data)
            fh.flush()
            _fsync(fh.fileno())
    except OSError as exc:
        raise _named(exc, Path(path)) from None


def fsync_tree(root: str | os.PathLike) -> None:
    """fsync every file and directory under ``root`` (before renaming the tree into place)."""
    for directory, _, files in os.walk(root):
        for name in files:
            path = os.path.join(directory, name)
            try:
                with open(path, "rb") as fh:
                    _fsync(fh.fileno())
            except OSError as exc:
                raise _named(exc, Path(path)) from None
        fsync_dir(directory)


def replace(src: str | os.PathLike, dst: str | os.PathLike) -> None:
    """Atomically rename ``src`` onto ``dst`` (a file, or a directory onto a missing or empty
    one) and make the rename durable in both parent directories."""
    src, dst = Path(src), Path(dst)
    os.replace(src, dst)
    fsync_dir(dst.parent)
    if src.parent != dst.parent:
        fsync_dir(src.parent)


# ------------------------------------------------------------------ result files (user-facing)
def os_error_reason(exc: OSError) -> str:
    """The short reason of an OSError for a one-line message: its strerror, else its first line."""
    return os.strerror(exc.errno) if exc.errno else str(exc).splitlines()[0]


# An OSError with one of these errnos is the machine's state, not a bug: a full disk or quota,
# a read-only or unwritable place. The CLI prints it as one line; every other OSError keeps
# its traceback.
USER_ERRNOS = {
    errno.ENOSPC: "free some space or choose another location",
    errno.EDQUOT: "free some space or choose another location",
    errno.EFBIG: "choose another location",
    errno.EROFS: "choose a writable location",
    errno.EACCES: "check the permissions or choose another location",
    errno.EPERM: "check the permissions or choose another location",
}


def os_error_line(exc: OSError) -> str | None:
    """The one line for an OSError a user can fix (see :data:`USER_ERRNOS`), else None.

    Every corkit write goes through this module (temporary file, then rename), so what was
    saved before is intact, and the line says so."""
    advice = USER_ERRNOS.get(exc.errno)
    if advice is None:
        return None
    what = exc.strerror or os.strerror(exc.errno)
    where = f"{exc.filename}: " if exc.filename is not None else ""
    return f"{where}{what} ({errno.errorcode[exc.errno]}); files saved earlier are unchanged; {advice}"


def check_output_file(path: str | os.PathLike, option: str) -> None:
    """Fail early (before any work) when ``path`` cannot be written as a file; creates nothing."""
    path = Path(path)
    if path.is_dir():
        raise CorkitError(f"{option} {path} is a folder; give a file path such as {path / 'eval.json'}")
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise CorkitError(f"cannot write {option} {path}: {parent} is not a writable folder; "
                          f"choose another {option}")


def ensure_output_dir(path: str | os.PathLike, option: str) -> Path:
    """Create the folder ``path`` for results, or fail with one line naming ``option``."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise CorkitError(f"{option} {path} is a file, not a folder; choose another {option}")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CorkitError(f"cannot create {option} folder {path} ({os_error_reason(exc)}); "
                          f"choose another {option}") from None
    return path


def missing_dirs(path: str | os.PathLike) -> list[Path]:
    """The folders that creating ``path`` (a folder) would create, innermost first."""
    missing, path = [], Path(path)
    while not path.exists() and path != path.parent:
        missing.append(path)
        path = path.parent
    return missing


def remove_created_dirs(dirs: list[Path]) -> None:
    """Undo a failed command's output folder: ``dirs`` from :func:`missing_dirs`, taken before
    it was created. The innermost was made for this output, so it goes with what was written
    into it; the folders above go while they are empty."""
    import shutil

    if dirs:
        shutil.rmtree(dirs[0], ignore_errors=True)
    for d in dirs[1:]:
        try:
            d.rmdir()
        except OSError:
            return


def write_result_text(path: str | os.PathLike, text: str) -> None:
    """:func:`write_text` for a result file: creates its folder, one-line errors."""
    path = Path(path)
    if path.is_dir():
        raise CorkitError(f"cannot write {path}: it is a folder; give a file path")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_text(path, text)
    except OSError as exc:  # an unwritable place (or a full disk) is the user's to fix
        line = os_error_line(_named(exc, path))
        raise CorkitError(line or f"cannot write {path} ({os_error_reason(exc)}); choose another location") from None


def write_result_json(path: str | os.PathLike, payload: Any) -> None:
    write_result_text(path, json.dumps(payload, indent=2, allow_nan=False) + "\n")
