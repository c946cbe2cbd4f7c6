"""Writing results: one-line errors for places that cannot be written, atomic file writes.

Every result file (``eval.json``, ``report.md``, ``report.json``) is written to a temporary
file in its folder and renamed into place, so an interrupted write never leaves half a file.
An output path that cannot be used (a folder where a file is wanted, a file where a folder is
wanted, an unwritable location) is a user mistake: a :class:`CorkitError` naming the option,
raised before the work that would produce the file where possible.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

from corkit.errors import CorkitError


def _reason(exc: OSError) -> str:
    return os.strerror(exc.errno) if exc.errno else str(exc).splitlines()[0]


def check_output_file(path: Path, option: str) -> None:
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


def ensure_output_dir(path: Path, option: str) -> Path:
    """Create the folder ``path`` for results, or fail with one line naming ``option``."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise CorkitError(f"{option} {path} is a file, not a folder; choose another {option}")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CorkitError(f"cannot create {option} folder {path} ({_reason(exc)}); "
                          f"choose another {option}") from None
    return path


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` via a temporary file in the same directory and a rename."""
    path = Path(path)
    if path.is_dir():
        raise CorkitError(f"cannot write {path}: it is a folder; give a file path")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:  # an unwritable place is the user's to fix, not a traceback
        raise CorkitError(f"cannot write {path} ({_reason(exc)}); choose another location") from None
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; results are ordinary files
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_json(path: Path, payload: Any) -> None:
    atomic_write_text(path, json.dumps(payload, indent=2, allow_nan=False) + "\n")
