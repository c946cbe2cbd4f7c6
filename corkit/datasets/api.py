"""Reading a dataset version: ``load("NAME@v2")`` → :class:`Dataset`.

Everything is read lazily with pyarrow (memory-mapped parquet): ``episodes`` is a small pandas
DataFrame, ``states()`` one float32 array (zero-copy from arrow when a file holds a single
row group), ``iter_batches()`` streams bounded record batches for data larger than memory.
A file that cannot be read raises a one-line :class:`CorkitError` naming it.

Integrity: the manifest (``meta/corkit.json``) is checked on opening (:mod:`.manifest`), and
every other file against its manifest entry when it is first read — the parquet files through
their memory map, hashed in the same pass that the parse reads them. Which files make up the
version comes from the manifest too, so a missing data file is an error, not fewer frames.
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
from corkit.datasets.manifest import check_bytes, corrupt, entry, read_manifest
from corkit.datasets.refs import format_ref
from corkit.errors import CorkitError

_EMPTY_SHA256 = "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"
EPISODE_COLUMNS = (
    "episode_index", "length", "expert", "env_id", "policy_id", "policy_hash", "controller",
    "seed", "return", "cost", "violations", "success", "terminated", "truncated",
    "dataset_from_index", "dataset_to_index", "data/chunk_index", "data/file_index",
    "final_observation",
)


class Dataset:
    """One immutable dataset version (a LeRobot v3.0 directory).

    Every file is checked against the version's manifest as it is read (size and sha256, each
    file once per instance): a flipped or truncated byte is a one-line :class:`CorkitError`
    naming the file, never wrong numbers. ``verify()`` checks every file at once.
    """

    def __init__(self, path: str | os.PathLike, *, name: str | None = None, version: int | None = None):
        self.path = Path(path)
        self._verified: set[str] = set()
        if not (self.path / fmt.INFO_PATH).is_file() and not (self.path / fmt.MANIFEST_PATH).is_file():
            raise CorkitError(f"{self.path} is not a dataset version ({fmt.INFO_PATH} is missing)")
        self.manifest = read_manifest(self.path)
        # a catalog passes the name and version of the folder; the manifest's own (not hashed)
        # are the fallback for a version opened by its path
        self.name: str = name or str(self.manifest.get("name") or self.path.parent.name)
        recorded = self.manifest.get("version")
        self.version: int = int(version or (recorded if isinstance(recorded, int) else 0))
        raw = self._verified_bytes(fmt.INFO_PATH)
        try:
            info = json.loads(raw.decode("utf-8"))
            feats = info["features"]
            for key in ("observation.state", "action"):
                int(feats[key]["shape"][0])
            for key in ("total_episodes", "total_frames", "fps"):
                int(info[key])
        except (ValueError, UnicodeDecodeError, KeyError, TypeError, IndexError) as exc:
            # the bytes match the manifest, so the version was written this way: not corkit's
            raise CorkitError(f"{self.path / fmt.INFO_PATH} is not a corkit info.json "
                              f"({type(exc).__name__}: {exc}); run `corkit datasets validate {self.ref}`") from None
        self.info: dict[str, Any] = info

    def __repr__(self) -> str:
        return (f"Dataset({self.ref}, env={self.env_id}, episodes={self.num_episodes}, "
                f"frames={self.num_frames}, obs_dim={self.obs_dim})")

    # --------------------------------------------------------------------- identity
    @property
    def ref(self) -> str:
        return format_ref(self.name, self.version)

    @property
    def env_id(self) -> str:
        # info.json is hashed (the manifest's own env_id is not): it is the task of record
        return self.info.get("robot_type") or self.manifest.get("env_id") or ""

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
        try:
            raw = json.loads(self._verified_bytes(fmt.STATS_PATH).decode("utf-8"))
        except (ValueError, UnicodeDecodeError) as exc:
            raise CorkitError(f"{self.path / fmt.STATS_PATH} is not readable JSON ({exc})") from None
        return {k: {s: np.asarray(v) for s, v in st.items()} for k, st in raw.items()}

    @cached_property
    def tasks(self) -> list[str]:
        return list(self._read(self.path / fmt.TASKS_PATH).to_pandas().index)

    # ------------------------------------------------------------------- integrity
    def _rel(self, path: Path) -> str:
        return path.relative_to(self.path).as_posix() if path.is_relative_to(self.path) else str(path)

    def _listed(self, prefix: str) -> list[Path]:
        """The manifest's parquet files under ``prefix`` (a file gone from disk is an error
        when it is read, not a silently shorter dataset)."""
        return [self.path / rel for rel in sorted(self.manifest["files"])
                if rel.startswith(prefix) and rel.endswith(".parquet")]

    def _verified_bytes(self, rel: str) -> bytes:
        """A small file's bytes, checked against the manifest."""
        meta = entry(self.manifest, rel, str(self.path))
        try:
            data = (self.path / rel).read_bytes()
        except FileNotFoundError:
            raise corrupt(str(self.path), rel, "is missing", self.ref) from None
        except OSError as exc:
            raise CorkitError(f"cannot read {self.path / rel} ({exc.strerror or exc})") from None
        check_bytes(data, meta, where=self.ref, rel=rel, ref=self.ref)
        self._verified.add(rel)
        return data

    def _source(self, path: Path) -> Any:
        """What pyarrow reads ``path`` from: the memory map itself, hashed against the manifest
        on the first read (one pass over the bytes the parse reads anyway, no copy)."""
        rel = self._rel(path)
        meta = entry(self.manifest, rel, self.ref)
        try:
            size = path.stat().st_size
        except FileNotFoundError:
            raise corrupt(self.ref, rel, "is missing", self.ref) from None
        if size != meta["size"]:
            raise corrupt(self.ref, rel, f"is truncated or changed (size {size}, expected {meta['size']})", self.ref)
        if size == 0:
            return pa.BufferReader(b"")
        mm = pa.memory_map(str(path), "r")
        if rel not in self._verified:
            check_bytes(mm.read_buffer(), meta, where=self.ref, rel=rel, ref=self.ref)
            mm.seek(0)
            self._verified.add(rel)
        return mm

    def verify(self, cache: dict | None = None) -> dict[str, Any]:
        """Check every file of the manifest (size and sha256); returns ``{files, bytes}``.

        ``cache`` (optional) maps a file's (device, inode, size, mtime) to its checked sha256,
        so that files hard-linked between versions are hashed once per listing."""
        total = 0
        for rel, meta in sorted(self.manifest["files"].items()):
            p = self.path / rel
            try:
                st = p.stat()
            except FileNotFoundError:
                raise corrupt(self.ref, rel, "is missing", self.ref) from None
            key = (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)
            if rel not in self._verified and not (cache is not None and cache.get(key) == meta["sha256"]):
                if st.st_size != meta["size"]:
                    raise corrupt(self.ref, rel, f"is truncated or changed (size {st.st_size}, expected "
                                                 f"{meta['size']})", self.ref)
                if st.st_size:
                    with pa.memory_map(str(p), "r") as mm:
                        check_bytes(mm.read_buffer(), meta, where=self.ref, rel=rel, ref=self.ref)
                elif meta["sha256"] != _EMPTY_SHA256:
                    raise corrupt(self.ref, rel, "is empty", self.ref)
                self._verified.add(rel)
            if cache is not None:
                cache[key] = meta["sha256"]
            total += st.st_size
        return {"files": len(self.manifest["files"]), "bytes": total}

    # ---------------------------------------------------------------------- reading
    @property
    def data_files(self) -> list[Path]:
        return self._listed("data/")

    def _read(self, path: Path, *, reader=None, **kwargs):
        try:
            return (reader or pq.read_table)(self._source(path), **kwargs)
        except (pa.ArrowException, OSError, ValueError, KeyError, TypeError) as exc:
            rel = self._rel(path)
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise CorkitError(f"cannot read {rel} of {self.ref}: {first}; "
                              f"run `corkit datasets validate {self.ref}`") from None

    @cached_property
    def episodes(self) -> pd.DataFrame:
        """One row per episode: provenance, return, cost sum, violations, success, length."""
        files = self._listed("meta/episodes/")
        if not files:
            raise CorkitError(f"{self.ref} has no episode metadata under meta/episodes/")
        tables = [self._read(p) for p in files]
        try:
            table = pa.concat_tables(tables) if len(tables) > 1 else tables[0]
        except pa.ArrowException as exc:
            raise CorkitError(f"{self.ref}: meta/episodes files disagree ({exc})") from None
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
            pf = self._read(path, reader=pq.ParquetFile)
            try:
                yield from pf.iter_batches(batch_size=batch_size, columns=list(columns))
            except (pa.ArrowException, OSError, ValueError) as exc:
                raise CorkitError(f"cannot read {self._rel(path)} of {self.ref}: "
                                  f"{str(exc).strip().splitlines()[0]}") from None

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


def _read_parquet(source: Any, columns: list[str] | None = None) -> pa.Table:
    # ParquetFile.read skips the dataset-discovery layer of pq.read_table: faster for one file
    return pq.ParquetFile(source).read(columns=columns)
