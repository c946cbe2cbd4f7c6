"""On-disk layout of an expert state store, hashing and atomic writes.

::

    stores/NAME/
      manifest.json         written once by `store build`: env, dims, sets, sources, filters,
                            per-file sha256 + size + sampled fingerprint, content_hash
      reward_states.npy     float32 (N_reward, obs_dim), C order: opens with np.load(mmap_mode="r")
      reward_actions.npy    float32 (N_reward, act_dim)
      safe_states.npy       float32 (N_safe, obs_dim)
      safe_actions.npy      float32 (N_safe, act_dim)
      episodes.parquet      one row per kept episode: set, source, offsets, return, cost, …
      stats.json            written (atomically) by `corkit fit`; names the content_hash it fits

``content_hash`` is the sha256 of the canonical JSON of the data-defining manifest fields
(format, env, dims, and every data file's sha256): equal inputs give equal hashes, and the
manifest cannot be edited without changing it. Opening a store checks sizes, ``.npy`` headers,
the full hash of the small files and a *sampled fingerprint* of each matrix (its size plus
sha256 of 64 KiB at each end and 16 evenly spaced 4 KiB blocks): cheap, so that training can open
stores without reading the matrices; ``verify=True`` (``store show --verify``, and every
``fit``) re-hashes everything.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from corkit import fsio
from corkit.errors import CorkitError
from corkit.hashing import sha256_file  # noqa: F401  (used as layout.sha256_file too)

STORE_FORMAT = "corkit-store/1"
SETS = ("reward", "safe")
MANIFEST = "manifest.json"
STATS = "stats.json"
EPISODES = "episodes.parquet"
MATRIX_KINDS = ("states", "actions")
_EDGE = 64 * 1024
_BLOCK = 4096
_BLOCKS = 16


def matrix_file(set_name: str, kind: str) -> str:
    return f"{set_name}_{kind}.npy"


def data_files() -> list[str]:
    return [matrix_file(s, k) for s in SETS for k in MATRIX_KINDS] + [EPISODES]


def fingerprint_file(path: Path) -> str:
    """sha256 over the size and a fixed sample of blocks (reads < 200 KiB of any file)."""
    size = path.stat().st_size
    h = hashlib.sha256(str(size).encode())
    fd = os.open(path, os.O_RDONLY)
    try:
        if size <= 2 * _EDGE + _BLOCKS * _BLOCK:
            h.update(os.pread(fd, size, 0))
        else:
            h.update(os.pread(fd, _EDGE, 0))
            step = (size - 2 * _EDGE) // (_BLOCKS + 1)
            for i in range(1, _BLOCKS + 1):
                h.update(os.pread(fd, _BLOCK, _EDGE + i * step))
            h.update(os.pread(fd, _EDGE, size - _EDGE))
    finally:
        os.close(fd)
    return h.hexdigest()


def file_entry(path: Path, sha256: str | None = None) -> dict[str, Any]:
    return {"bytes": path.stat().st_size, "sha256": sha256 or sha256_file(path),
            "fingerprint": fingerprint_file(path)}


def content_hash(manifest: dict[str, Any]) -> str:
    """Hash of what defines the store's data (not timestamps, not the fitted statistics)."""
    core = {
        "format": manifest["format"],
        "env_id": manifest["env_id"],
        "obs_dim": manifest["obs_dim"],
        "act_dim": manifest["act_dim"],
        "files": {name: manifest["files"][name]["sha256"] for name in sorted(manifest["files"])},
    }
    return hashlib.sha256(json.dumps(core, sort_keys=True).encode()).hexdigest()


def npy_header(path: Path) -> tuple[tuple[int, ...], np.dtype, bool, int]:
    """(shape, dtype, fortran_order, data offset) of a .npy file, reading only its header."""
    with open(path, "rb") as f:
        try:
            version = np.lib.format.read_magic(f)
            if version == (1, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
            elif version == (2, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
            else:
                raise ValueError(f"unsupported .npy version {version}")
        except (ValueError, OSError, SyntaxError) as exc:
            raise CorkitError(f"{path} is not a valid .npy file ({exc}); rebuild the store "
                              f"with `corkit store build`") from None
        return tuple(shape), np.dtype(dtype), bool(fortran), f.tell()


def write_json_atomic(path: Path, payload: Any) -> None:
    """The store's JSON files (manifest, fit record): atomic and durable (:mod:`corkit.fsio`)."""
    fsio.write_json(path, payload, indent=1, sort_keys=True)
