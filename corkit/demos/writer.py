"""Staging and committing a new dataset version (the design is in :mod:`corkit.demos.catalog`).

``DatasetWriter`` holds the name's lock for its whole life. ``add_episode`` checks an episode
(shapes, NaN/inf) and journals it as one complete parquet file; ``commit`` turns the journal
into ``vK``: it hard-links the previous version's data files, streams the journaled episodes
into new data file(s) with their global indices, rewrites the metadata, hashes every file,
and renames the finished directory into place. Used as a context manager it commits on a
normal exit and on interrupts or env/policy failures (what finished is kept), and discards
everything when a :class:`CorkitError` (bad input) ends the block.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from corkit import __version__
from corkit.demos import format as fmt
from corkit.demos.catalog import JOURNAL_PREFIX, TMP_PREFIX, Catalog, NameLock, format_ref
from corkit.errors import CorkitError
from corkit.hashing import sha256_file

_EPISODE_META_KEY = b"corkit.episode"
_ROW_GROUP_BYTES = 64 << 20  # big row groups read fastest; bounded so commits stay memory-bounded
_DATA_FILE = re.compile(r"^data/chunk-(\d+)/file-(\d+)\.parquet$")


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


class DatasetWriter:
    """Stages episodes for the next version of one dataset name (see module docstring)."""

    def __init__(self, catalog: Catalog, name: str, *, env_id: str, obs_dim: int, act_dim: int,
                 fps: int, source: str = "", fresh: bool = False):
        self.catalog, self.name = catalog, name
        self.env_id, self.obs_dim, self.act_dim, self.fps = env_id, int(obs_dim), int(act_dim), int(fps)
        self.directory = catalog.root / name
        self.lock = NameLock(self.directory, name).acquire()
        try:
            recover_orphans(catalog, name)  # a crashed writer's episodes become a version first
            base = catalog._committed_versions(name)
            self.base_version = base[-1] if base else None
            self.base_episodes = self.base_frames = 0
            if self.base_version is not None:
                info = json.loads((catalog.path(name, self.base_version) / fmt.INFO_PATH).read_text())
                self._check_base(info)
                if fresh:  # the next version holds only the new episodes (a pipeline's rerun)
                    self.base_version = None
                else:
                    self.base_episodes, self.base_frames = info["total_episodes"], info["total_frames"]
            self.token = f"{time.time_ns():x}-{os.getpid()}"
            self.journal = self.directory / f"{JOURNAL_PREFIX}{self.token}"
            (self.journal / "episodes").mkdir(parents=True)
            spec = {"name": name, "env_id": env_id, "obs_dim": self.obs_dim, "act_dim": self.act_dim,
                    "fps": self.fps, "base_version": self.base_version, "source": source,
                    "fresh": bool(fresh)}
            fmt.write_json(self.journal / "journal.json.partial", spec)
            os.replace(self.journal / "journal.json.partial", self.journal / "journal.json")
        except BaseException:
            self.lock.release()
            raise
        self.count = 0
        self.frames = 0
        self.closed = False
        self.version: int | None = None  # set by commit()

    def _check_base(self, info: dict[str, Any]) -> None:
        ref = format_ref(self.name, self.base_version)
        feats = info["features"]
        have_obs, have_act = feats["observation.state"]["shape"][0], feats["action"]["shape"][0]
        base_env = info.get("robot_type")
        if have_obs != self.obs_dim or have_act != self.act_dim:
            raise CorkitError(
                f"dataset {ref} holds {have_obs}-dim observations and {have_act}-dim actions "
                f"(env {base_env}) but env '{self.env_id}' gives {self.obs_dim} and {self.act_dim}; "
                "collect into another --dataset name"
            )
        if base_env and base_env != self.env_id:
            raise CorkitError(f"dataset {ref} was collected on env '{base_env}', not '{self.env_id}'; "
                              "collect into another --dataset name")

    # ------------------------------------------------------------------------ staging
    def add_episode(self, ep: fmt.Episode, label: str | None = None) -> dict[str, Any]:
        """Check and journal one finished episode; returns its return/cost/violations/length."""
        if self.closed:
            raise RuntimeError("writer is closed")
        index = self.base_episodes + self.count
        label = label or f"episode {self.count} of this write (episode_index {index})"
        fmt.check_episode(ep, self.obs_dim, self.act_dim, label)
        if ep.env_id != self.env_id:
            raise CorkitError(f"{label} comes from env '{ep.env_id}', not '{self.env_id}'; nothing written")
        table = fmt.frame_table(ep, self.obs_dim, self.act_dim, episode_index=index,
                                start_index=self.base_frames + self.frames, task_index=0, fps=self.fps)
        meta = fmt.episode_meta(ep)
        table = table.replace_schema_metadata({_EPISODE_META_KEY: json.dumps(meta).encode()})
        final = self.journal / "episodes" / f"{self.count:08d}.arrow"
        tmp = final.with_suffix(".partial")
        # Arrow IPC, uncompressed: journaling costs a memcpy, and the commit reads it memory-mapped
        with pa.OSFile(str(tmp), "wb") as sink, pa.ipc.new_file(sink, table.schema) as ipc:
            ipc.write_table(table)
        os.replace(tmp, final)  # a journal entry is complete or absent, never half-written
        self.count += 1
        self.frames += ep.length
        row = fmt.episode_row(meta, table, episode_index=index, from_index=0, chunk_index=0,
                              file_index=0, stats={})
        return {k: row[k] for k in ("episode_index", "length", "return", "cost", "violations", "success")}

    def commit(self) -> int | None:
        """Publish the journaled episodes as the next version; None when there were none."""
        if self.closed:
            raise RuntimeError("writer is closed")
        try:
            self.version = commit_journal(self.catalog, self.name, self.journal)
            return self.version
        finally:
            self._close()

    def abort(self) -> None:
        """Drop everything staged; nothing is written."""
        if not self.closed:
            shutil.rmtree(self.journal, ignore_errors=True)
            self._close()

    def _close(self) -> None:
        self.closed = True
        self.lock.release()

    def __enter__(self) -> "DatasetWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if self.closed:
            return
        if exc_type is not None and issubclass(exc_type, CorkitError):
            self.abort()
        else:  # normal end, Ctrl-C, or an env/policy failure: keep the finished episodes
            self.commit()


# ------------------------------------------------------------------------------- commit


def _link_or_copy(src: Path, dst: Path) -> str:
    dst.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.link(src, dst)
        return "hardlink"
    except OSError:  # no hard links on this filesystem: fall back to a copy
        shutil.copy2(src, dst)
        return "copy"


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _tasks_table(tasks: list[str]) -> pa.Table:
    # lerobot reads this with pandas: the task strings are the index, task_index the column
    df = pd.DataFrame({"task_index": np.arange(len(tasks), dtype=np.int64)}, index=pd.Index(tasks))
    return pa.Table.from_pandas(df, preserve_index=True)


class _DataFiles:
    """Streams episode tables into data/chunk-XXX/file-YYY.parquet, rolling at the size limit."""

    def __init__(self, root: Path, schema: pa.Schema, first: tuple[int, int]):
        self.root, self.schema = root, schema
        self.chunk, self.file = first
        self.writer: pq.ParquetWriter | None = None
        self.bytes = 0
        self.pending: list[pa.Table] = []
        self.pending_rows = self.pending_bytes = 0
        self.written: list[str] = []

    def place(self, table: pa.Table) -> tuple[int, int]:
        """Choose the file for this episode (a new one once the current would grow too big)."""
        if self.writer is not None and self.bytes + table.nbytes > fmt.DATA_FILE_SIZE_MB * 2**20:
            self.close_file()
            self.chunk, self.file = fmt.next_file(self.chunk, self.file)
        if self.writer is None:
            rel = fmt.DATA_PATH.format(chunk_index=self.chunk, file_index=self.file)
            (self.root / rel).parent.mkdir(parents=True, exist_ok=True)
            self.writer = pq.ParquetWriter(self.root / rel, self.schema, compression=fmt.COMPRESSION,
                                           use_dictionary=False)
            self.written.append(rel)
        self.pending.append(table)
        self.pending_rows += table.num_rows
        self.pending_bytes += table.nbytes
        self.bytes += table.nbytes
        if self.pending_bytes >= _ROW_GROUP_BYTES:
            self.flush()
        return self.chunk, self.file

    def flush(self) -> None:
        if self.pending:
            self.writer.write_table(pa.concat_tables(self.pending), row_group_size=max(self.pending_rows, 1))
            self.pending, self.pending_rows, self.pending_bytes = [], 0, 0

    def close_file(self) -> None:
        if self.writer is not None:
            self.flush()
            self.writer.close()
            self.writer = None
            self.bytes = 0


def commit_journal(catalog: Catalog, name: str, journal: Path) -> int | None:
    """Build ``vK`` from a journal (caller holds the lock); returns K, or None if it was empty."""
    directory = catalog.root / name
    entries = []
    for path in sorted((journal / "episodes").glob("*.arrow")):
        try:  # only the newest entry can be damaged (a power cut); skip what cannot be read
            with pa.memory_map(str(path)) as src:
                t = pa.ipc.open_file(src).read_all()
            entries.append((t.replace_schema_metadata(None), json.loads(t.schema.metadata[_EPISODE_META_KEY])))
        except Exception:  # noqa: BLE001 - an unreadable journal entry is dropped, not fatal
            continue
    if not entries:
        shutil.rmtree(journal, ignore_errors=True)
        return None
    spec = json.loads((journal / "journal.json").read_text())
    obs_dim, act_dim, fps = spec["obs_dim"], spec["act_dim"], spec["fps"]
    feats = fmt.features(obs_dim, act_dim)
    schema = fmt.data_schema(feats)

    versions = catalog._committed_versions(name)
    base_version = versions[-1] if versions and not spec.get("fresh") else None
    version = (versions[-1] if versions else 0) + 1
    tmp = directory / f"{TMP_PREFIX}v{version}-{journal.name[len(JOURNAL_PREFIX):]}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)

    files: dict[str, dict[str, Any]] = {}
    sharing = "none"
    base_rows: pa.Table | None = None
    tasks: list[str] = []
    first = (0, 0)
    n_episodes = n_frames = 0
    if base_version is not None:
        base = catalog.path(name, base_version)
        base_manifest = read_manifest(base)
        info = json.loads((base / fmt.INFO_PATH).read_text())
        n_episodes, n_frames = info["total_episodes"], info["total_frames"]
        tasks = list(pd.read_parquet(base / fmt.TASKS_PATH).index)
        base_rows = pq.read_table(sorted((base / "meta" / "episodes").glob("*/*.parquet")))
        last = (0, -1)
        for rel, meta in sorted(base_manifest["files"].items()):
            if rel.startswith("data/"):
                sharing = _link_or_copy(base / rel, tmp / rel)
                files[rel] = {**meta, "shared_from": meta.get("shared_from", f"v{base_version}")}
                m = _DATA_FILE.match(rel)
                if m:
                    last = max(last, (int(m.group(1)), int(m.group(2))))
        first = fmt.next_file(*last) if last[1] >= 0 else (0, 0)

    data = _DataFiles(tmp, schema, first)
    rows, new_stats = [], []
    first_new_episode = n_episodes
    for t, meta in entries:
        if meta["expert"] not in tasks:
            tasks.append(meta["expert"])
        n = t.num_rows
        t = t.set_column(t.schema.get_field_index("episode_index"), "episode_index",
                         pa.array(np.full(n, n_episodes, np.int64)))
        t = t.set_column(t.schema.get_field_index("index"), "index",
                         pa.array(np.arange(n_frames, n_frames + n, dtype=np.int64)))
        t = t.set_column(t.schema.get_field_index("task_index"), "task_index",
                         pa.array(np.full(n, tasks.index(meta["expert"]), np.int64)))
        chunk, file = data.place(t)
        stats = fmt.table_stats(t, feats)
        new_stats.append(stats)
        rows.append(fmt.episode_row(meta, t, episode_index=n_episodes, from_index=n_frames,
                                    chunk_index=chunk, file_index=file, stats=stats))
        n_episodes += 1
        n_frames += n
    data.close_file()

    new_rows = fmt.episodes_table(rows, obs_dim, feats)
    all_rows = new_rows if base_rows is None else pa.concat_tables([base_rows, new_rows])
    old_stats = [] if base_rows is None else [
        fmt.stats_from_row(r, feats) for r in base_rows.select(
            [c for c in base_rows.column_names if c.startswith("stats/")]).to_pylist()]
    stats = fmt.aggregate_stats(old_stats + new_stats)

    episodes_file = tmp / fmt.EPISODES_PATH.format(chunk_index=0, file_index=0)
    episodes_file.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(all_rows, episodes_file, compression=fmt.COMPRESSION)
    pq.write_table(_tasks_table(tasks), tmp / fmt.TASKS_PATH, compression=fmt.COMPRESSION)
    fmt.write_json(tmp / fmt.STATS_PATH, fmt.stats_to_json(stats))
    fmt.write_json(tmp / fmt.INFO_PATH, fmt.info_dict(
        fps=fps, feats=feats, total_episodes=n_episodes, total_frames=n_frames,
        total_tasks=len(tasks), robot_type=spec["env_id"]))
    fmt.write_bytes(tmp / fmt.README_PATH, fmt.README.encode())

    for p in sorted(tmp.rglob("*")):
        rel = p.relative_to(tmp).as_posix()
        if p.is_file() and rel not in files:
            files[rel] = {"sha256": sha256_file(p), "size": p.stat().st_size}
    manifest = {
        "format": "corkit-dataset/1",
        "name": name, "version": version, "parent": base_version,
        "env_id": spec["env_id"], "obs_dim": obs_dim, "act_dim": act_dim, "fps": fps,
        "total_episodes": n_episodes, "total_frames": n_frames,
        "new_episodes": [first_new_episode, n_episodes],
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "corkit_version": __version__, "source": spec.get("source", ""),
        "journal": journal.name[len(JOURNAL_PREFIX):], "sharing": sharing,
        "content_hash": content_hash(files), "files": files,
    }
    fmt.write_json(tmp / fmt.MANIFEST_PATH, manifest)
    for p in tmp.rglob("*"):
        if p.is_file():
            os.chmod(p, 0o444)  # immutable by convention; shared inodes are protected too
    for d in sorted({p.parent for p in tmp.rglob("*")} | {tmp}, reverse=True):
        _fsync_dir(d)
    os.replace(tmp, catalog.path(name, version))  # the commit point
    _fsync_dir(directory)
    shutil.rmtree(journal, ignore_errors=True)
    return version


def recover_orphans(catalog: Catalog, name: str) -> list[int]:
    """Commit the journals of dead writers of NAME (caller holds the lock)."""
    directory = catalog.root / name
    if not directory.is_dir():
        return []
    catalog.remove_stale_temporaries(name)
    made = []
    for journal in sorted(p for p in directory.iterdir() if p.name.startswith(JOURNAL_PREFIX)):
        token = journal.name[len(JOURNAL_PREFIX):]
        versions = catalog._committed_versions(name)
        if versions:
            try:
                if read_manifest(catalog.path(name, versions[-1])).get("journal") == token:
                    shutil.rmtree(journal, ignore_errors=True)  # died after its commit point
                    continue
            except CorkitError:
                pass
        try:
            json.loads((journal / "journal.json").read_text())
        except (OSError, ValueError):
            shutil.rmtree(journal, ignore_errors=True)  # died before its first episode
            continue
        version = commit_journal(catalog, name, journal)
        if version is not None:
            made.append(version)
    return made
