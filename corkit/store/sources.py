"""Inputs of a store build: an :class:`EpisodeSource` per demonstration dataset.

The builder only needs episode metadata (to filter and to size the matrices up front) and a
re-iterable stream of ``(episode_index, states, actions)`` batches in episode order. Datasets
(``corkit.datasets``) are adapted by :func:`dataset_source`; :func:`array_source` wraps in-memory
arrays (tests, notebooks, benchmarks).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np
import pandas as pd

from corkit.errors import CorkitError

Batch = tuple[np.ndarray, np.ndarray, np.ndarray]  # episode_index (n,), states (n, d), actions (n, a)
META_COLUMNS = ("episode_index", "length", "return", "cost", "violations", "success")


@dataclass
class EpisodeSource:
    """One demonstration source. ``episodes`` has one row per episode with at least
    ``episode_index`` and ``length`` (plus ``return``, ``cost``, ``violations``, ``success`` for
    filters and the store's episode index; missing ones read as NaN / False)."""

    ref: str
    content_hash: str
    env_id: str
    obs_dim: int
    act_dim: int
    episodes: pd.DataFrame
    batches: Callable[[], Iterator[Batch]]
    kind: str = ""  # expert kind for the record: reward_expert / safe_expert / human


def array_source(ref: str, episodes: Sequence[tuple[Any, Any] | tuple[Any, Any, dict]], *,
                 env_id: str = "arrays", kind: str = "", batch_rows: int = 4096) -> EpisodeSource:
    """A source from in-memory episodes: each ``(states, actions[, meta])`` with ``meta`` keys
    among return / cost / violations / success. The content hash is the sha256 of the arrays."""
    if not episodes:
        raise CorkitError(f"source {ref} has no episodes")
    states, actions, rows = [], [], []
    h = hashlib.sha256(ref.encode())
    for i, ep in enumerate(episodes):
        s = np.ascontiguousarray(ep[0], dtype=np.float32)
        a = np.ascontiguousarray(ep[1], dtype=np.float32)
        meta = dict(ep[2]) if len(ep) > 2 else {}
        if s.ndim != 2 or a.ndim != 2 or len(s) != len(a):
            raise CorkitError(f"source {ref} episode {i}: states {s.shape} and actions {a.shape} "
                              f"must be 2-D with the same number of rows")
        states.append(s)
        actions.append(a)
        h.update(s.tobytes())
        h.update(a.tobytes())
        rows.append({"episode_index": i, "length": len(s),
                     "return": float(meta.get("return", np.nan)),
                     "cost": float(meta.get("cost", np.nan)),
                     "violations": int(meta.get("violations", 0)),
                     "success": bool(meta.get("success", False))})
    dims = {s.shape[1] for s in states}
    adims = {a.shape[1] for a in actions}
    if len(dims) != 1 or len(adims) != 1:
        raise CorkitError(f"source {ref}: episodes differ in state dims {sorted(dims)} or action "
                          f"dims {sorted(adims)}")

    def batches() -> Iterator[Batch]:
        for i, (s, a) in enumerate(zip(states, actions)):
            for lo in range(0, len(s), batch_rows):
                hi = min(lo + batch_rows, len(s))
                yield np.full(hi - lo, i, dtype=np.int64), s[lo:hi], a[lo:hi]

    return EpisodeSource(ref, h.hexdigest(), env_id, dims.pop(), adims.pop(), pd.DataFrame(rows),
                         batches, kind)


def _fixed_list_to_numpy(column: Any, width: int, what: str) -> np.ndarray:
    import pyarrow as pa

    if isinstance(column, pa.ChunkedArray):
        column = column.combine_chunks()
    if column.null_count:
        raise CorkitError(f"{what} has missing values")
    if width == 0:
        return np.zeros((len(column), 0), dtype=np.float32)
    if pa.types.is_fixed_size_list(column.type):
        if column.type.list_size != width:
            raise CorkitError(f"{what} has vectors of {column.type.list_size} values, the "
                              f"dataset info says {width}")
        flat = column.flatten()  # flatten (not .values) respects a sliced array's offset
        return flat.to_numpy(zero_copy_only=False).reshape(len(column), width)
    if width != 1:  # LeRobot stores 1-dim vectors as plain columns
        raise CorkitError(f"{what} is a scalar column but the dataset info says {width} values")
    return column.to_numpy(zero_copy_only=False).reshape(-1, 1)


def dataset_source(ref: str, root: str | Path | None = None, kind: str = "") -> EpisodeSource:
    """Adapt a ``corkit.datasets`` dataset ``NAME@V`` (UnknownIdError if it does not exist)."""
    from corkit.datasets import load  # pyarrow and pandas: only when a dataset is read

    ds = load(ref, root=root)
    eps = ds.episodes.copy()
    for col in ("return", "cost"):
        if col not in eps:
            eps[col] = np.nan
    if "violations" not in eps:
        eps["violations"] = 0
    if "success" not in eps:
        eps["success"] = False
    obs_dim, act_dim = int(ds.obs_dim), int(ds.act_dim)
    full_ref = getattr(ds, "ref", None) or ref

    def batches() -> Iterator[Batch]:
        for rb in ds.iter_batches(columns=("episode_index", "observation.state", "action"),
                                  batch_size=65536):
            ep = rb.column("episode_index").to_numpy(zero_copy_only=False).astype(np.int64)
            s = _fixed_list_to_numpy(rb.column("observation.state"), obs_dim,
                                     f"dataset {full_ref} observation.state")
            a = _fixed_list_to_numpy(rb.column("action"), act_dim, f"dataset {full_ref} action")
            yield ep, s, a

    return EpisodeSource(full_ref, str(ds.content_hash), str(ds.env_id), obs_dim, act_dim, eps,
                         batches, kind)
