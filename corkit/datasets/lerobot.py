"""The on-disk format of one dataset version: a LeRobot v3.0 directory written with pyarrow.

Layout (paths and keys as lerobot 0.4.4's ``LeRobotDatasetMetadata`` / ``LeRobotDataset`` read
them; lerobot itself is not a dependency)::

    meta/info.json                          codebase_version "v3.0", fps, features, totals, paths
    meta/stats.json                         min/max/mean/std/count of every numeric feature
    meta/tasks.parquet                      index = task string (the expert kind), column task_index
    meta/episodes/chunk-000/file-000.parquet  one row per episode (lerobot's columns + corkit's)
    meta/corkit.json                        corkit's manifest: sha256 of every file, content hash
    data/chunk-000/file-NNN.parquet         the frames; one or more files
    README.md                               dataset card (Hub YAML; HF ``datasets`` pointed at data/): card.py

Frame columns: ``observation.state`` and ``action`` (fixed_size_list<float32> — or a plain
float32 column when the dimension is 1, because lerobot maps shape ``(1,)`` to a scalar
``Value``), ``next.reward`` float32, ``next.done`` bool, ``cost`` float32, ``violation`` int64,
then lerobot's index columns ``timestamp`` (frame_index / fps), ``frame_index``,
``episode_index``, ``index`` (global frame index) and ``task_index``.

Episode rows carry lerobot's ``episode_index, tasks, length, data/chunk_index, data/file_index,
dataset_from_index, dataset_to_index, meta/episodes/chunk_index, meta/episodes/file_index`` and
per-episode ``stats/<feature>/<stat>`` columns, plus corkit's provenance: ``expert, env_id,
policy_id, policy_hash, controller, seed, return, cost, violations, success, terminated,
truncated, final_observation`` (the observation after the last step, so that D4RL/DSRL
``next_observations`` can be rebuilt exactly).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np
import pyarrow as pa

from corkit import fsio
from corkit.errors import CorkitError

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000  # files per chunk directory (lerobot's DEFAULT_CHUNK_SIZE)
DATA_FILE_SIZE_MB = 100  # a data file is closed once it would grow past this
VIDEO_FILE_SIZE_MB = 200
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
MANIFEST_PATH = "meta/corkit.json"
README_PATH = "README.md"
COMPRESSION = "snappy"

# CLI/--expert spelling → the LeRobot task string stored in the dataset.
EXPERT_KINDS = {"reward": "reward_expert", "safe": "safe_expert", "human": "human"}


def expert_label(kind: Any) -> str:
    """The CLI's spelling of an expert kind: ``reward_expert`` → ``reward`` (the files keep the
    LeRobot task strings; tables, plots and ``--expert`` use the short names)."""
    kind = str(kind)
    for short, task in EXPERT_KINDS.items():
        if kind == task:
            return short
    return kind


def expert_sort_key(kind: Any) -> tuple[int, str]:
    """Expert kinds in the paper's order (reward expert, safe expert, human), then the rest."""
    order = list(EXPERT_KINDS.values())
    kind = str(kind)
    return (order.index(kind) if kind in order else len(order)), kind

INDEX_FEATURES = ("timestamp", "frame_index", "episode_index", "index", "task_index")
STAT_NAMES = ("min", "max", "mean", "std", "count")


def expert_task(kind: str) -> str:
    """``reward`` / ``reward_expert`` → ``reward_expert`` (the task string), or a clear error."""
    if kind in EXPERT_KINDS.values():
        return kind
    if kind in EXPERT_KINDS:
        return EXPERT_KINDS[kind]
    raise CorkitError(f"unknown expert kind '{kind}'; use one of: {', '.join(EXPERT_KINDS)}")


def features(obs_dim: int, act_dim: int) -> dict[str, dict[str, Any]]:
    """LeRobot ``features`` for a state-only dataset, in column order."""
    scalar = [1]
    return {
        "observation.state": {"dtype": "float32", "shape": [obs_dim], "names": None},
        "action": {"dtype": "float32", "shape": [act_dim], "names": None},
        "next.reward": {"dtype": "float32", "shape": scalar, "names": None},
        "next.done": {"dtype": "bool", "shape": scalar, "names": None},
        "cost": {"dtype": "float32", "shape": scalar, "names": None},
        "violation": {"dtype": "int64", "shape": scalar, "names": None},
        "timestamp": {"dtype": "float32", "shape": scalar, "names": None},
        "frame_index": {"dtype": "int64", "shape": scalar, "names": None},
        "episode_index": {"dtype": "int64", "shape": scalar, "names": None},
        "index": {"dtype": "int64", "shape": scalar, "names": None},
        "task_index": {"dtype": "int64", "shape": scalar, "names": None},
    }


def _arrow_type(ft: Mapping[str, Any]) -> pa.DataType:
    base = pa.from_numpy_dtype(np.dtype(ft["dtype"]))
    shape = list(ft["shape"])
    # lerobot: shape (1,) → datasets.Value (a scalar column); (n,) → Sequence(length=n)
    return base if shape == [1] else pa.list_(base, shape[0])


def data_schema(feats: Mapping[str, Mapping[str, Any]]) -> pa.Schema:
    return pa.schema([pa.field(k, _arrow_type(ft)) for k, ft in feats.items()])


def vector_column(values: np.ndarray, dim: int) -> pa.Array:
    """A (T, dim) float32 array as a fixed_size_list column (a plain column when dim is 1)."""
    values = np.ascontiguousarray(values, dtype=np.float32).reshape(-1, dim)
    if dim == 1:
        return pa.array(values.reshape(-1))
    return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), dim)


def column_to_numpy(col: pa.ChunkedArray | pa.Array, dim: int | None = None) -> np.ndarray:
    """A column back to numpy; vector columns become (N, dim). Zero-copy for a single chunk."""
    if isinstance(col, pa.ChunkedArray):
        chunks = col.chunks
        if not chunks:
            return np.zeros((0,) if dim is None else (0, dim), np.float32)
        arrays = [column_to_numpy(c, dim) for c in chunks]
        return arrays[0] if len(arrays) == 1 else np.concatenate(arrays)
    if pa.types.is_fixed_size_list(col.type):
        width = col.type.list_size
        flat = col.flatten()  # respects the array's offset
        return flat.to_numpy(zero_copy_only=False).reshape(-1, width)
    out = col.to_numpy(zero_copy_only=False)
    return out.reshape(-1, 1) if dim == 1 else out


# ------------------------------------------------------------------------------- episodes


@dataclass
class Episode:
    """One finished episode as collected, before it gets its place in a dataset.

    ``states[t]`` is the observation the action ``actions[t]`` was taken in; ``rewards[t]``,
    ``costs[t]`` and ``violations[t]`` are what that step returned; ``final_state`` is the
    observation after the last step (terminal or truncated).
    """

    states: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    costs: np.ndarray
    violations: np.ndarray
    final_state: np.ndarray
    terminated: bool
    truncated: bool
    success: bool
    expert: str  # task string: reward_expert / safe_expert / human
    env_id: str
    seed: int = -1
    controller: str = ""
    policy_id: str = ""
    policy_hash: str = ""

    @property
    def length(self) -> int:
        return int(len(self.rewards))


def check_episode(ep: Episode, obs_dim: int, act_dim: int, label: str) -> None:
    """Reject wrong shapes and NaN/inf values with one line naming the episode (``label``)."""
    n = ep.length
    if n == 0:
        raise CorkitError(f"{label} has no steps; nothing written")
    shapes = {
        "observation.state": (ep.states, (n, obs_dim)),
        "action": (ep.actions, (n, act_dim)),
        "next.reward": (ep.rewards, (n,)),
        "cost": (ep.costs, (n,)),
        "violation": (ep.violations, (n,)),
        "final observation": (ep.final_state, (obs_dim,)),
    }
    for what, (arr, shape) in shapes.items():
        arr = np.asarray(arr)
        if arr.shape != shape:
            raise CorkitError(f"{label}: {what} has shape {arr.shape}, expected {shape}; nothing written")
        if arr.dtype.kind == "f" and not np.isfinite(arr).all():
            bad = np.argwhere(~np.isfinite(arr))[0]
            frame = int(bad[0]) if arr.ndim else 0
            value = arr[tuple(bad)] if arr.ndim else arr
            where = "" if what == "final observation" else f" at frame {frame}"
            raise CorkitError(f"{label}: {what} is {value}{where} (NaN/inf is not allowed); nothing written")
    if np.any(np.asarray(ep.costs) < 0):
        raise CorkitError(f"{label}: negative cost (costs must be ≥ 0); nothing written")
    if ep.expert not in EXPERT_KINDS.values():
        raise CorkitError(f"{label}: unknown expert kind '{ep.expert}'")


def frame_table(ep: Episode, obs_dim: int, act_dim: int, *, episode_index: int, start_index: int,
                task_index: int, fps: int) -> pa.Table:
    """The episode's frames as a table with exactly the columns of :func:`data_schema`."""
    n = ep.length
    frame_index = np.arange(n, dtype=np.int64)
    done = np.zeros(n, dtype=bool)
    done[-1] = True  # an episode is stored only once it ended (terminated or truncated)
    cols = {
        "observation.state": vector_column(ep.states, obs_dim),
        "action": vector_column(ep.actions, act_dim),
        "next.reward": pa.array(np.asarray(ep.rewards, dtype=np.float32)),
        "next.done": pa.array(done),
        "cost": pa.array(np.asarray(ep.costs, dtype=np.float32)),
        "violation": pa.array(np.asarray(ep.violations, dtype=np.int64)),
        "timestamp": pa.array((frame_index / fps).astype(np.float32)),
        "frame_index": pa.array(frame_index),
        "episode_index": pa.array(np.full(n, episode_index, dtype=np.int64)),
        "index": pa.array(start_index + frame_index),
        "task_index": pa.array(np.full(n, task_index, dtype=np.int64)),
    }
    return pa.Table.from_pydict(cols, schema=data_schema(features(obs_dim, act_dim)))


def episode_meta(ep: Episode) -> dict[str, Any]:
    """The episode's provenance as JSON-able values (journaled beside its frames)."""
    return {
        "expert": ep.expert, "env_id": ep.env_id, "policy_id": ep.policy_id,
        "policy_hash": ep.policy_hash, "controller": ep.controller, "seed": int(ep.seed),
        "success": bool(ep.success), "terminated": bool(ep.terminated),
        "truncated": bool(ep.truncated),
        # float32 → Python float is exact, and JSON keeps every digit of a float64
        "final_observation": np.asarray(ep.final_state, np.float32).astype(np.float64).tolist(),
    }


# ---------------------------------------------------------------------------------- stats


def table_stats(table: pa.Table, feats: Mapping[str, Mapping[str, Any]]) -> dict[str, dict[str, np.ndarray]]:
    """min/max/mean/std/count per feature over a frame table (lerobot's per-episode stats)."""
    out = {}
    for key, ft in feats.items():
        x = column_to_numpy(table.column(key), int(ft["shape"][0]))
        x = x.reshape(len(x), -1)
        if x.dtype == np.bool_:
            x = x.view(np.uint8)
        out[key] = {
            "min": x.min(axis=0).astype(np.float64), "max": x.max(axis=0).astype(np.float64),
            "mean": x.mean(axis=0, dtype=np.float64), "std": x.std(axis=0, dtype=np.float64),
            "count": np.array([len(x)], dtype=np.int64),
        }
    return out


def aggregate_stats(parts: Iterable[Mapping[str, Mapping[str, np.ndarray]]]) -> dict[str, dict[str, np.ndarray]]:
    """Exact pooled stats from per-episode stats: count-weighted mean, pooled variance."""
    parts = list(parts)
    if not parts:
        return {}
    out = {}
    for key in parts[0]:
        n = np.array([float(p[key]["count"][0]) for p in parts])
        means = np.stack([np.asarray(p[key]["mean"], np.float64) for p in parts])
        stds = np.stack([np.asarray(p[key]["std"], np.float64) for p in parts])
        total = n.sum()
        mean = (n[:, None] * means).sum(axis=0) / total
        var = (n[:, None] * (stds**2 + (means - mean) ** 2)).sum(axis=0) / total
        out[key] = {
            "min": np.min(np.stack([p[key]["min"] for p in parts]), axis=0),
            "max": np.max(np.stack([p[key]["max"] for p in parts]), axis=0),
            "mean": mean,
            "std": np.sqrt(np.maximum(var, 0.0)),
            "count": np.array([int(total)], dtype=np.int64),
        }
    return out


def stats_to_json(stats: Mapping[str, Mapping[str, np.ndarray]]) -> dict[str, dict[str, list]]:
    return {k: {s: np.asarray(v).tolist() for s, v in st.items()} for k, st in stats.items()}


def stats_columns(stats: Mapping[str, Mapping[str, np.ndarray]]) -> dict[str, list]:
    """Per-episode stats as lerobot's flattened ``stats/<feature>/<stat>`` episode columns."""
    return {f"stats/{k}/{s}": np.asarray(v).tolist() for k, st in stats.items() for s, v in st.items()}


def stats_from_row(row: Mapping[str, Any], feats: Iterable[str]) -> dict[str, dict[str, np.ndarray]]:
    return {k: {s: np.asarray(row[f"stats/{k}/{s}"]) for s in STAT_NAMES} for k in feats}


# ------------------------------------------------------------------------- episode table


def episodes_schema(obs_dim: int, feats: Iterable[str]) -> pa.Schema:
    fields = [
        ("episode_index", pa.int64()), ("tasks", pa.list_(pa.string())), ("length", pa.int64()),
        ("data/chunk_index", pa.int64()), ("data/file_index", pa.int64()),
        ("dataset_from_index", pa.int64()), ("dataset_to_index", pa.int64()),
        ("meta/episodes/chunk_index", pa.int64()), ("meta/episodes/file_index", pa.int64()),
        ("expert", pa.string()), ("env_id", pa.string()), ("policy_id", pa.string()),
        ("policy_hash", pa.string()), ("controller", pa.string()), ("seed", pa.int64()),
        ("return", pa.float64()), ("cost", pa.float64()), ("violations", pa.int64()),
        ("success", pa.bool_()), ("terminated", pa.bool_()), ("truncated", pa.bool_()),
        ("final_observation", pa.list_(pa.float32(), obs_dim)),
    ]
    for k in feats:
        for s in STAT_NAMES:
            fields.append((f"stats/{k}/{s}", pa.list_(pa.int64() if s == "count" else pa.float64())))
    return pa.schema(fields)


def episodes_table(rows: list[dict[str, Any]], obs_dim: int, feats: Iterable[str]) -> pa.Table:
    schema = episodes_schema(obs_dim, list(feats))
    cols = {name: [r[name] for r in rows] for name in schema.names}
    cols["final_observation"] = [np.asarray(v, np.float32).tolist() for v in cols["final_observation"]]
    return pa.Table.from_pydict(cols, schema=schema)


def episode_row(meta: Mapping[str, Any], table: pa.Table, *, episode_index: int, from_index: int,
                chunk_index: int, file_index: int,
                stats: Mapping[str, Mapping[str, np.ndarray]]) -> dict[str, Any]:
    """One episodes-parquet row: lerobot's bookkeeping, corkit's provenance and the sums
    (float64 sums of the stored float32 values, so they can be recomputed from the frames)."""
    n = table.num_rows
    return {
        "episode_index": episode_index, "tasks": [meta["expert"]], "length": n,
        "data/chunk_index": chunk_index, "data/file_index": file_index,
        "dataset_from_index": from_index, "dataset_to_index": from_index + n,
        "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
        "expert": meta["expert"], "env_id": meta["env_id"], "policy_id": meta["policy_id"],
        "policy_hash": meta["policy_hash"], "controller": meta["controller"],
        "seed": int(meta["seed"]),
        "return": float(np.sum(column_to_numpy(table.column("next.reward")), dtype=np.float64)),
        "cost": float(np.sum(column_to_numpy(table.column("cost")), dtype=np.float64)),
        "violations": int(np.sum(column_to_numpy(table.column("violation")))),
        "success": bool(meta["success"]), "terminated": bool(meta["terminated"]),
        "truncated": bool(meta["truncated"]),
        "final_observation": np.asarray(meta["final_observation"], np.float32),
        **stats_columns(stats),
    }


# ------------------------------------------------------------------------------ info.json


def info_dict(*, fps: int, feats: dict, total_episodes: int, total_frames: int, total_tasks: int,
              robot_type: str | None) -> dict[str, Any]:
    return {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": robot_type,
        "total_episodes": total_episodes,
        "total_frames": total_frames,
        "total_tasks": total_tasks,
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": DATA_FILE_SIZE_MB,
        "video_files_size_in_mb": VIDEO_FILE_SIZE_MB,
        "fps": int(fps),
        "splits": {"train": f"0:{total_episodes}"},
        "data_path": DATA_PATH,
        "video_path": None,
        "features": feats,
    }


def next_file(chunk_index: int, file_index: int) -> tuple[int, int]:
    """The file after (chunk, file), rolling into a new chunk after CHUNKS_SIZE files."""
    if file_index == CHUNKS_SIZE - 1:
        return chunk_index + 1, 0
    return chunk_index, file_index + 1


def write_bytes(path: Path, data: bytes) -> None:
    """Write and fsync a file (inside a version's temporary directory, renamed later)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fsio.write_new(path, data)


def write_json(path: Path, payload: Any) -> None:
    write_bytes(path, (json.dumps(payload, indent=4, ensure_ascii=False) + "\n").encode())


def check_data_schema(schema: pa.Schema, feats: Mapping[str, Mapping[str, Any]]) -> str | None:
    """What is wrong with a data file's schema, or None when it matches ``feats`` exactly."""
    expected = data_schema(feats)
    if schema.names != expected.names:
        return f"columns {schema.names} differ from the features {expected.names}"
    for f_got, f_want in zip(schema, expected):
        if not f_got.type.equals(f_want.type):
            return f"column '{f_got.name}' has type {f_got.type}, expected {f_want.type}"
    return None
