"""A version's manifest (``meta/corkit.json``): per-file sizes and sha256, and the content hash."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from corkit.datasets import lerobot as fmt
from corkit.errors import CorkitError


def content_hash(files: dict[str, dict[str, Any]]) -> str:
    """sha256 over the sorted ``path sha256`` lines of a version's files."""
    lines = "".join(f"{rel} {files[rel]['sha256']}\n" for rel in sorted(files))
    return hashlib.sha256(lines.encode()).hexdigest()


def read_manifest(version_dir: Path) -> dict[str, Any]:
    path = version_dir / fmt.MANIFEST_PATH
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise CorkitError(f"{version_dir}: {fmt.MANIFEST_PATH} is missing; not a corkit dataset version") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CorkitError(f"{path} is corrupt ({exc}); restore it or delete the version") from None
