"""A version's manifest (``meta/corkit.json``): per-file sizes and sha256, and the content hash.

The manifest is the trust anchor of a version: every other file is checked against it when it
is read (:func:`check_bytes`, :class:`corkit.datasets.api.Dataset`), and the manifest itself
is checked on reading (:func:`read_manifest`): well-formed entries, and ``content_hash`` equal
to the hash of the file entries it lists — a flipped byte in a file hash, in a size or in the
content hash makes the version refuse to open. Fields the hash does not cover (``created``,
``name``, ``env_id`` …) are provenance notes only; the numbers corkit presents come from the
hashed files (``meta/info.json``, ``meta/episodes``, the data files).
"""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path
from typing import Any

from corkit.datasets import lerobot as fmt
from corkit.errors import CorkitError

_SHA256 = re.compile(r"^[0-9a-f]{64}$")
HASH_BLOCK = 8 << 20  # bytes hashed per step when a file is verified


def content_hash(files: dict[str, dict[str, Any]]) -> str:
    """sha256 over the sorted ``path sha256`` lines of a version's files."""
    lines = "".join(f"{rel} {files[rel]['sha256']}\n" for rel in sorted(files))
    return hashlib.sha256(lines.encode()).hexdigest()


def _schema_problem(manifest: Any) -> str | None:
    if not isinstance(manifest, dict):
        return "not a JSON object"
    files = manifest.get("files")
    if not isinstance(files, dict) or not files:
        return "no file entries"
    for rel, meta in files.items():
        if not (isinstance(meta, dict) and isinstance(meta.get("sha256"), str) and _SHA256.match(meta["sha256"])
                and isinstance(meta.get("size"), int) and not isinstance(meta["size"], bool) and meta["size"] >= 0):
            return f"a malformed entry for {rel!r}"
    if not isinstance(manifest.get("content_hash"), str):
        return "no content_hash"
    for key in ("obs_dim", "act_dim", "total_episodes", "total_frames"):
        if key in manifest and (not isinstance(manifest[key], int) or isinstance(manifest[key], bool)):
            return f"a non-integer {key}"
    return None


def read_manifest(version_dir: Path) -> dict[str, Any]:
    """The manifest of a version, checked: well-formed, and its content hash matches the file
    hashes it lists (one-line :class:`CorkitError` otherwise)."""
    path = Path(version_dir) / fmt.MANIFEST_PATH
    try:
        manifest = json.loads(path.read_bytes().decode("utf-8"))
    except FileNotFoundError:
        raise CorkitError(f"{version_dir}: {fmt.MANIFEST_PATH} is missing; not a corkit dataset version") from None
    except (ValueError, UnicodeDecodeError) as exc:  # JSONDecodeError is a ValueError
        raise CorkitError(f"{path} is corrupt ({str(exc).splitlines()[0]}); restore it or delete the "
                          f"version") from None
    except OSError as exc:
        raise CorkitError(f"cannot read {path} ({exc.strerror or exc})") from None
    problem = _schema_problem(manifest)
    if problem is not None:
        raise CorkitError(f"{path} is corrupt ({problem}); restore it or delete the version")
    if content_hash(manifest["files"]) != manifest["content_hash"]:
        raise CorkitError(f"{path} is corrupt (its content_hash does not match the file hashes it "
                          f"lists); restore it or delete the version")
    return manifest


def entry(manifest: dict[str, Any], rel: str, where: str) -> dict[str, Any]:
    """The manifest entry of file ``rel`` (a file the manifest does not list cannot be trusted)."""
    meta = manifest["files"].get(rel)
    if meta is None:
        raise CorkitError(f"{where}: {rel} is not in {fmt.MANIFEST_PATH}; the version is damaged "
                          f"(see `corkit datasets validate`)")
    return meta


def corrupt(where: str, rel: str, what: str, ref: str | None = None) -> CorkitError:
    hint = f"`corkit datasets validate {ref}`" if ref else "`corkit datasets validate`"
    return CorkitError(f"{where}: file {rel} {what}; restore the version from a copy or delete it "
                       f"(details: {hint})")


def check_bytes(data: Any, meta: dict[str, Any], *, where: str, rel: str, ref: str | None = None) -> None:
    """``data`` (bytes or any buffer) must have the entry's size and sha256."""
    view = memoryview(data).cast("B")
    if view.nbytes != meta["size"]:
        raise corrupt(where, rel, f"is truncated or changed (size {view.nbytes}, expected {meta['size']})", ref)
    h = hashlib.sha256()
    for lo in range(0, view.nbytes, HASH_BLOCK):
        h.update(view[lo:lo + HASH_BLOCK])
    if h.hexdigest() != meta["sha256"]:
        raise corrupt(where, rel, "is corrupt (its sha256 differs from the manifest)", ref)
