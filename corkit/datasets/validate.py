"""``corkit datasets validate``: re-hash every file of a version and check its schema.

Checks, in order: every file in the manifest exists with its recorded size and sha256, no
unlisted files, the content hash matches the file hashes, info.json is LeRobot v3.0 with
corkit's features, every data file is readable parquet with exactly those columns, the frame
and episode counts agree with info.json, and each episode's frames are where its
``dataset_from_index`` / ``dataset_to_index`` say. All problems are gathered; the error names
the first (with the file) and how many more there are.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow.parquet as pq

from corkit.datasets import lerobot as fmt
from corkit.datasets.manifest import content_hash, read_manifest
from corkit.hashing import sha256_file
from corkit.errors import CorkitError


def validate_version(path: Path, *, ref: str) -> dict[str, Any]:
    """Return a summary when the version is sound; raise one-line CorkitError otherwise."""
    try:
        problems = _check(Path(path))
    except CorkitError as exc:  # the manifest itself is missing or corrupt
        raise CorkitError(f"{ref} is invalid: {exc}") from None
    if problems:
        more = f" (and {len(problems) - 1} more problem(s))" if len(problems) > 1 else ""
        raise CorkitError(f"{ref} is invalid: {problems[0]}{more}")
    manifest = read_manifest(path)
    return {
        "ref": ref, "files": len(manifest["files"]) + 1,
        "bytes": sum(m["size"] for m in manifest["files"].values()),
        "episodes": manifest["total_episodes"], "frames": manifest["total_frames"],
        "content_hash": manifest["content_hash"], "ok": True,
    }


def _check(path: Path) -> list[str]:
    manifest = read_manifest(path)
    files = manifest.get("files", {})
    problems: list[str] = []
    for rel, meta in sorted(files.items()):
        p = path / rel
        if not p.is_file():
            problems.append(f"file {rel} is missing")
        elif p.stat().st_size != meta["size"]:
            problems.append(f"file {rel} is truncated or changed (size {p.stat().st_size}, "
                            f"expected {meta['size']})")
        elif sha256_file(p) != meta["sha256"]:
            problems.append(f"file {rel} is corrupt (sha256 differs from the manifest)")
    on_disk = {p.relative_to(path).as_posix() for p in path.rglob("*") if p.is_file()}
    for rel in sorted(on_disk - set(files) - {fmt.MANIFEST_PATH}):
        problems.append(f"unexpected file {rel} (not in the manifest)")
    if content_hash(files) != manifest.get("content_hash"):
        problems.append(f"{fmt.MANIFEST_PATH}: content_hash does not match the file hashes")
    if problems:
        return problems  # the schema checks below would only repeat these
    return _check_schema(path, manifest)


def _check_schema(path: Path, manifest: dict[str, Any]) -> list[str]:
    problems: list[str] = []
    info = json.loads((path / fmt.INFO_PATH).read_text())
    if info.get("codebase_version") != fmt.CODEBASE_VERSION:
        problems.append(f"{fmt.INFO_PATH}: codebase_version {info.get('codebase_version')!r}, "
                        f"expected {fmt.CODEBASE_VERSION!r}")
    obs_dim, act_dim = manifest["obs_dim"], manifest["act_dim"]
    feats = fmt.features(obs_dim, act_dim)
    if info.get("features") != feats:
        problems.append(f"{fmt.INFO_PATH}: features differ from a {obs_dim}-dim state / "
                        f"{act_dim}-dim action dataset")
        return problems
    frames = 0
    episode_index, index = [], []
    for p in sorted(path.glob("data/*/*.parquet")):
        rel = p.relative_to(path).as_posix()
        try:
            pf = pq.ParquetFile(p)
        except Exception as exc:  # noqa: BLE001 - any parquet failure is reported with the file
            problems.append(f"file {rel} is not readable parquet ({exc})")
            continue
        bad = fmt.check_data_schema(pf.schema_arrow, feats)
        if bad:
            problems.append(f"file {rel}: {bad}")
            continue
        frames += pf.metadata.num_rows
        cols = pf.read(columns=["episode_index", "index"])
        episode_index.append(cols.column("episode_index").to_numpy())
        index.append(cols.column("index").to_numpy())
    if frames != info["total_frames"]:
        problems.append(f"data files hold {frames} frames, {fmt.INFO_PATH} says {info['total_frames']}")
    if problems:
        return problems
    ep_files = sorted(path.glob("meta/episodes/*/*.parquet"))
    episodes = pd.concat([pd.read_parquet(p) for p in ep_files]) if ep_files else pd.DataFrame()
    n = len(episodes)
    if n != info["total_episodes"]:
        problems.append(f"meta/episodes has {n} episodes, {fmt.INFO_PATH} says {info['total_episodes']}")
        return problems
    if not np.array_equal(episodes["episode_index"].to_numpy(), np.arange(n)):
        problems.append("meta/episodes: episode_index is not 0, 1, … in order")
    ends = np.cumsum(episodes["length"].to_numpy())
    starts = ends - episodes["length"].to_numpy()
    if not (np.array_equal(episodes["dataset_from_index"].to_numpy(), starts)
            and np.array_equal(episodes["dataset_to_index"].to_numpy(), ends)):
        problems.append("meta/episodes: dataset_from_index/dataset_to_index do not follow the lengths")
    ep_col = np.concatenate(episode_index) if episode_index else np.zeros(0, np.int64)
    idx_col = np.concatenate(index) if index else np.zeros(0, np.int64)
    if not np.array_equal(idx_col, np.arange(frames)):
        problems.append("data: the global 'index' column is not 0, 1, … in file order")
    if not np.array_equal(ep_col, np.repeat(np.arange(n), episodes["length"].to_numpy())):
        problems.append("data: frames' episode_index do not match the episodes' lengths")
    tasks = pd.read_parquet(path / fmt.TASKS_PATH)
    experts = set(episodes["expert"])
    if not experts <= set(tasks.index) or len(tasks) != info["total_tasks"]:
        problems.append(f"{fmt.TASKS_PATH}: tasks {list(tasks.index)} do not cover the experts {sorted(experts)}")
    return problems

