"""Dataset names, refs (``NAME@vK``), the datasets root, per-name locks and version folders.

The lowest module of :mod:`corkit.datasets`: the writer, the catalog and the loaders all find
versions and take locks through it (the design is in :mod:`corkit.datasets.catalog`).
"""

from __future__ import annotations

import fcntl
import os
import re
import shutil
from pathlib import Path

from corkit.errors import CorkitError, UnknownIdError
from corkit.fsio import try_lock_file

ENV_ROOT = "CORKIT_DATASETS"
DEFAULT_ROOT = "datasets"
LOCK_FILE = ".lock"
JOURNAL_PREFIX = ".incoming-"
TMP_PREFIX = ".tmp-"
NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")
VERSION_DIR = re.compile(r"^v([1-9][0-9]*)$")
_REF = re.compile(r"^(?P<name>[^@]+)(?:@v?(?P<version>[0-9]+))?$")


def resolve_root(root: str | os.PathLike | None = None) -> Path:
    """``root`` if given, else ``$CORKIT_DATASETS``, else ``./datasets``."""
    if root is not None and str(root) != "":
        return Path(root).expanduser()
    return Path(os.environ.get(ENV_ROOT) or DEFAULT_ROOT).expanduser()


def check_name(name: str) -> str:
    if not NAME_PATTERN.match(name or ""):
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
        self._fd = try_lock_file(self.path, lambda: self.path.parent.mkdir(parents=True, exist_ok=True))
        return self._fd is not None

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


def version_path(directory: Path, version: int) -> Path:
    """``ROOT/NAME/vK`` for the name folder ``ROOT/NAME``."""
    return directory / f"v{version}"


def committed_versions(directory: Path) -> list[int]:
    """The committed versions in the name folder ``directory`` (no recovery, no lock).

    A version is committed by renaming its finished folder into place, so a ``vK`` folder with
    its info or its manifest is a version — a damaged one if the other is gone: it is listed
    (and reported as damaged by the readers), never silently skipped or numbered over."""
    if not directory.is_dir():
        return []
    out = []
    for p in directory.iterdir():
        m = VERSION_DIR.match(p.name)
        if m and ((p / "meta" / "info.json").is_file() or (p / "meta" / "corkit.json").is_file()):
            out.append(int(m.group(1)))
    return sorted(out)


def remove_stale_temporaries(directory: Path) -> None:
    """Delete half-built version folders left by a crash during a commit (lock held)."""
    for p in directory.iterdir():
        if p.name.startswith(TMP_PREFIX):
            shutil.rmtree(p, ignore_errors=True)
