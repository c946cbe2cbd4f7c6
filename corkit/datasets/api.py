"""Reading a dataset version: ``load("NAME@v2")`` → :class:`Dataset`.

Everything is read lazily with pyarrow (memory-mapped parquet): ``episodes`` is a small pandas
DataFrame, ``states()`` one float32 array (zero-copy from arrow when a file holds a single
row group), ``iter_batches()`` streams bounded record batches for data larger than memory.
A file that cannot be read raises a one-line :class:`CorkitError` naming it.
"""

from __future__ import annotations

import json
import os
from functools import cached_property
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from corkit.datasets import lerobot as fmt
from corkit.datasets.manifest import read_manifest
from corkit.datasets.refs import format_ref
from corkit.errors import CorkitError

EPISODE_COLUMNS = (
    "episode_index", "length", "expert", "env_id", "policy_id", "policy_hash", "controller",
    "seed", "return", "cost", "violations", "success", "terminated", "truncated",
    "dataset_from_index", "dataset_to_index", "data/chunk_index", "data/file_index",
    "final_observation",
)


class Dataset:
    """One immutable dataset version (a LeRobot v3.0 directory)."""

    def __init__(self, path: str | os.PathLike, *, name: str | None = None, version: int | None = None):
        self.path = Path(path)
        try:
            self.info: dict[str, Any] = json.loads((self.path / fmt.INFO_PATH).read_text())
        except FileNotFoundError:
            raise CorkitError(f"{self.path} is not a dataset version ({fmt.INFO_PATH} is missing)") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise CorkitError(f"{self.path / fmt.INFO_PATH} is corrupt ({exc}); "
                              "run `corkit datasets validate`") from None
        self.manifest = read_manifest(self.path)
        self.name: str = name or self.manifest["name"]
        self.version: int = int(version or self.manifest["version"])

    def __repr__(self) -> str:
        return (f"Dataset({self.ref}, env={self.env_id}, episodes={self.num_episodes}, "
                f"frames={self.num_frames}, obs_dim={self.obs_dim})")

    # --------------------------------------------------------------------- identity
    @property
    def ref(self) -> str:
        return format_ref(self.name, self.version)

    @property
    def env_id(self) -> str:
        return self.manifest.get("env_id") or self.info.get("robot_type") or ""

    @property
    def obs_dim(self) -> int:
        return int(self.info["features"]["observation.state"]["shape"][0])

    @property
    def act_dim(self) -> int:
        return int(self.info["features"]["action"]["shape"][0])

    @property
    def fps(self) -> int:
        return int(self.info["fps"])

    @property
    def content_hash(self) -> str:
        return self.manifest["content_hash"]

    @property
    def num_episodes(self) -> int:
        return int(self.info["total_episodes"])

    @property
    def num_frames(self) -> int:
        return int(self.info["total_frames"])

    def __len__(self) -> int:
        return self.num_frames

    @property
    def features(self) -> dict[str, dict[str, Any]]:
        return self.info["features"]

    @cached_property
    def stats(self) -> dict[str, dict[str, np.ndarray]]:
        raw = json.loads((self.path / fmt.STATS_PATH).read_text())
        return {k: {s: np.asarray(v) for s, v in st.items()} for k, st in raw.items()}

    @cached_property
    def tasks(self) -> list[str]:
        return list(self._read(self.path / fmt.TASKS_PATH, reader=pd.read_parquet).index)

    # ---------------------------------------------------------------------- reading
    @property
    def data_files(self) -> list[Path]:
        return sorted(self.path.glob("data/*/*.parquet"))

    def _read(self, path: Path, *, reader=None, **kwargs):
        try:
            return (reader or pq.read_table)(path, **kwargs)
        except (pa.ArrowException, OSError, ValueError) as exc:
            rel = path.relative_to(self.path).as_posix() if path.is_relative_to(self.path) else path
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise CorkitError(f"cannot read {rel} of {self.ref}: {first}; "
                              f"run `corkit datasets validate {self.ref}`") from None

    @cached_property
    def episodes(self) -> pd.DataFrame:
        """One row per episode: provenance, return, cost sum, violations, success, length."""
        files = sorted(self.path.glob("meta/episodes/*/*.parquet"))
        if not files:
            raise CorkitError(f"{self.ref} has no episode metadata under meta/episodes/")
        tables = [self._read(p) for p in files]
        table = pa.concat_tables(tables) if len(tables) > 1 else tables[0]
        keep = [c for c in EPISODE_COLUMNS if c in table.column_names]
        return table.select(keep).to_pandas()

    def frames(self, columns: Sequence[str] | None = None) -> pa.Table:
        """All frames as one pyarrow Table (``.to_pandas()`` for a DataFrame)."""
        cols = list(columns) if columns is not None else None
        if cols is not None:
            unknown = [c for c in cols if c not in self.features]
            if unknown:
                raise CorkitError(f"{self.ref} has no column(s) {unknown}; columns: {list(self.features)}")
        tables = [self._read(p, reader=_read_parquet, columns=cols) for p in self.data_files]
        if not tables:
            return fmt.data_schema(self.features).empty_table()
        return pa.concat_tables(tables) if len(tables) > 1 else tables[0]

    def column(self, name: str) -> np.ndarray:
        """One frame column as numpy; vector features as (N, dim)."""
        dim = int(self.features[name]["shape"][0]) if name in self.features else None
        return fmt.column_to_numpy(self.frames([name]).column(name), dim)

    def states(self) -> np.ndarray:
        """All observations, float32 (N, obs_dim)."""
        return self.column("observation.state")

    def actions(self) -> np.ndarray:
        """All actions, float32 (N, act_dim)."""
        return self.column("action")

    def iter_batches(self, columns: Sequence[str] = ("episode_index", "observation.state"),
                     batch_size: int = 65536) -> Iterator[pa.RecordBatch]:
        """Stream frames file by file in batches of at most ``batch_size`` rows."""
        for path in self.data_files:
            pf = self._read(path, reader=pq.ParquetFile, memory_map=True)
            yield from pf.iter_batches(batch_size=batch_size, columns=list(columns))

    def to_torch(self) -> dict[str, Any]:
        """Every frame column as a torch tensor (vectors (N, dim), scalars (N,))."""
        import torch

        table = self.frames()
        out = {}
        for name, ft in self.features.items():
            vector = name in ("observation.state", "action")
            arr = fmt.column_to_numpy(table.column(name), int(ft["shape"][0]) if vector else None)
            out[name] = torch.from_numpy(np.ascontiguousarray(arr))
        return out

    def validate(self) -> dict[str, Any]:
        from corkit.datasets.validate import validate_version

        return validate_version(self.path, ref=self.ref)


def _read_parquet(path: Path, columns: list[str] | None = None) -> pa.Table:
    # ParquetFile.read skips the dataset-discovery layer of pq.read_table: faster for one file
    return pq.ParquetFile(path, memory_map=True).read(columns=columns)
