"""Versioned datasets under one root: ``NAME/vK`` directories, refs, locks and crash recovery.

Design
------
``ROOT/NAME/v1``, ``v2``, … are each a complete LeRobot v3.0 directory (see
:mod:`corkit.demos.format`) and are immutable once they exist:

* **Atomic commit.** A version is built in ``ROOT/NAME/.tmp-vK-…`` (same filesystem) and
  renamed into place with ``os.replace``; its files are made read-only. A reader sees either
  no ``vK`` or all of it.
* **Sharing without copying.** Version K+1 of a name *hard-links* version K's data files (same
  inode, no bytes copied) and writes only the new episodes into new data file(s); the small
  metadata files (info, stats, tasks, episodes) are rewritten. Where the filesystem has no hard
  links the files are copied instead, and the manifest says so. Every version therefore stays
  a self-contained LeRobot directory that lerobot, HF ``datasets``, pandas and pyarrow can read.
* **Hashes.** ``meta/corkit.json`` records size and sha256 of every file and
  ``content_hash`` = sha256 over the sorted ``path sha256`` lines: the stable id of the data.
  It contains no timestamps or names, so the same episodes give the same hash.
* **Locks.** Writing a name holds ``ROOT/NAME/.lock`` (``flock``); a second writer fails at
  once with a clear message. The kernel drops the lock when its process dies, even on kill -9.
* **Crash recovery.** A writer journals each finished episode as its own complete file in
  ``ROOT/NAME/.incoming-TOKEN/`` (written to a temporary name, then renamed). The journal is
  committed as the next version when the collect ends, on Ctrl-C, on an error in the env or the
  policy, and — after a kill -9 or a crash — by the next corkit process that opens the name and
  can take its lock (``corkit datasets list`` is enough). Episodes finished before a kill are
  therefore kept, the episode in progress is dropped, and no half-written version is visible.
  Journal files are not fsynced, so a power cut (unlike kill -9) may lose the newest episodes.

Refs: ``NAME@vK`` (or ``NAME@K``) names a version, ``NAME`` the latest. The root is
``--root`` / ``root=``, else ``$CORKIT_DATASETS``, else ``./datasets``.
"""

from __future__ import annotations

import fcntl
import os
import re
import shutil
from pathlib import Path
from typing import TYPE_CHECKING

from corkit.errors import CorkitError, UnknownIdError

if TYPE_CHECKING:  # pragma: no cover
    from corkit.demos.api import Dataset
    from corkit.demos.writer import DatasetWriter

ENV_ROOT = "CORKIT_DATASETS"
DEFAULT_ROOT = "datasets"
LOCK_FILE = ".lock"
JOURNAL_PREFIX = ".incoming-"
TMP_PREFIX = ".tmp-"
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")
_VERSION_DIR = re.compile(r"^v([1-9][0-9]*)$")
_REF = re.compile(r"^(?P<name>[^@]+)(?:@v?(?P<version>[0-9]+))?$")


def resolve_root(root: str | os.PathLike | None = None) -> Path:
    """``root`` if given, else ``$CORKIT_DATASETS``, else ``./datasets``."""
    if root is not None and str(root) != "":
        return Path(root).expanduser()
    return Path(os.environ.get(ENV_ROOT) or DEFAULT_ROOT).expanduser()


def check_name(name: str) -> str:
    if not _NAME.match(name or ""):
        raise CorkitError(
            f"invalid dataset name '{name}': use letters, digits, '.', '_' or '-' "
            "(no '@' or '/'), starting with a letter or digit"
        )
    return name


def parse_ref(ref: str) -> tuple[str, int | None]:
    """``NAME@v2`` → ("NAME", 2); ``NAME`` → ("NAME", None)."""
    m = _REF.match(str(ref).strip())
    if not m:
        raise UnknownIdError(f"invalid dataset ref '{ref}': write NAME or NAME@vK (e.g. demos@v2)")
    version = m.group("version")
    if version is not None and int(version) < 1:
        raise UnknownIdError(f"invalid dataset ref '{ref}': versions start at v1")
    return check_name(m.group("name")), None if version is None else int(version)


def format_ref(name: str, version: int) -> str:
    return f"{name}@v{version}"


class NameLock:
    """An exclusive, non-blocking ``flock`` on ``ROOT/NAME/.lock`` (released on process death)."""

    def __init__(self, directory: Path, name: str):
        self.path = directory / LOCK_FILE
        self.name = name
        self._fd: int | None = None

    def try_acquire(self) -> bool:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            return False
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd
        return True

    def acquire(self) -> "NameLock":
        if not self.try_acquire():
            holder = self.path.read_text().strip() if self.path.exists() else "?"
            raise CorkitError(
                f"dataset '{self.name}' is being written by another corkit process (pid {holder}); "
                "wait for it to finish or write to another --dataset name"
            )
        return self

    def release(self) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def __enter__(self) -> "NameLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


class Catalog:
    """The datasets under one root. Cheap to create; every call looks at the disk afresh."""

    def __init__(self, root: str | os.PathLike | None = None, *, recover: bool = True):
        self.root = resolve_root(root)
        self.recover_orphans = recover

    def __repr__(self) -> str:
        return f"Catalog({str(self.root)!r})"

    # ----------------------------------------------------------------- listing & refs
    def names(self) -> list[str]:
        """Names with at least one committed version (orphaned journals are recovered first)."""
        if not self.root.is_dir():
            return []
        return [p.name for p in sorted(self.root.iterdir())
                if p.is_dir() and _NAME.match(p.name) and self.versions(p.name)]

    def versions(self, name: str) -> list[int]:
        """Committed versions of NAME, after recovering journals of dead writers."""
        directory = self.root / name
        if not directory.is_dir():
            return []
        if self.recover_orphans and any(p.name.startswith(JOURNAL_PREFIX) for p in directory.iterdir()):
            self.recover(name)
        return self._committed_versions(name)

    def _committed_versions(self, name: str) -> list[int]:
        directory = self.root / name
        if not directory.is_dir():
            return []
        out = []
        for p in directory.iterdir():
            m = _VERSION_DIR.match(p.name)
            if m and (p / "meta" / "info.json").is_file():
                out.append(int(m.group(1)))
        return sorted(out)

    def latest(self, name: str) -> int | None:
        versions = self.versions(name)
        return versions[-1] if versions else None

    def resolve(self, ref: str) -> tuple[str, int]:
        """``NAME@vK`` / ``NAME`` → (name, version) of an existing version, else UnknownIdError."""
        name, version = parse_ref(ref)
        versions = self.versions(name)
        if not versions:
            known = ", ".join(self.names()) or "none"
            raise UnknownIdError(
                f"unknown dataset '{name}' in {self.root}; known: {known} (see `corkit datasets list`)"
            )
        if version is None:
            return name, versions[-1]
        if version not in versions:
            listed = ", ".join(f"v{v}" for v in versions)
            raise UnknownIdError(f"dataset '{name}' has no version v{version}; versions: {listed}")
        return name, version

    def path(self, name: str, version: int) -> Path:
        return self.root / name / f"v{version}"

    def load(self, ref: str) -> "Dataset":
        from corkit.demos.api import Dataset

        name, version = self.resolve(ref)
        return Dataset(self.path(name, version), name=name, version=version)

    # ------------------------------------------------------------------------ writing
    def writer(self, name: str, *, env_id: str, obs_dim: int, act_dim: int, fps: int,
               source: str = "", fresh: bool = False) -> "DatasetWriter":
        """Lock NAME and start staging its next version (see :class:`DatasetWriter`); with
        ``fresh`` that version holds only the new episodes."""
        from corkit.demos.writer import DatasetWriter

        check_name(name)
        if self.root.exists() and not self.root.is_dir():
            raise CorkitError(f"datasets root {self.root} is a file, not a folder; pass another "
                              f"--root or set {ENV_ROOT}")
        try:
            return DatasetWriter(self, name, env_id=env_id, obs_dim=obs_dim, act_dim=act_dim,
                                 fps=fps, source=source, fresh=fresh)
        except OSError as exc:  # no lock or journal can be created there: the root is unusable
            reason = os.strerror(exc.errno) if exc.errno else str(exc).splitlines()[0]
            raise CorkitError(f"cannot write dataset '{name}' under {self.root} ({reason}); pass "
                              f"another --root or set {ENV_ROOT}") from None

    def recover(self, name: str) -> list[int]:
        """Commit orphaned journals of NAME (their writer died); returns the new versions.

        Does nothing while another process holds the lock (a live writer) or when the root is
        read-only.
        """
        from corkit.demos.writer import recover_orphans

        lock = NameLock(self.root / name, name)
        try:
            if not lock.try_acquire():
                return []
        except OSError:  # read-only root: nothing can be recovered from here
            return []
        try:
            return recover_orphans(self, name)
        finally:
            lock.release()

    def remove_stale_temporaries(self, name: str) -> None:
        """Delete half-built version directories left by a crash during a commit (lock held)."""
        for p in (self.root / name).iterdir():
            if p.name.startswith(TMP_PREFIX):
                shutil.rmtree(p, ignore_errors=True)


def open_catalog(root: str | os.PathLike | None = None) -> Catalog:
    """The catalog at ``root`` (default: ``$CORKIT_DATASETS`` or ``./datasets``)."""
    return Catalog(root)
