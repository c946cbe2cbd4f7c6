"""Content hashes: every artefact (dataset file, store matrix, checkpoint) is named by sha256."""

from __future__ import annotations

import hashlib
from pathlib import Path


def sha256_file(path: str | Path, bufsize: int = 1 << 22) -> str:
    """Hex sha256 of a file, read in ``bufsize`` blocks (memory stays bounded)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(bufsize):
            h.update(chunk)
    return h.hexdigest()
