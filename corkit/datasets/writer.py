"""Staging and committing a new dataset version (the design is in :mod:`corkit.datasets.catalog`).

``DatasetWriter`` holds the name's lock for its whole life. ``add_episode`` checks an episode
(shapes, NaN/inf) and journals it as one complete parquet file; ``commit`` turns the journal
into ``vK``: it hard-links the previous version's data files, streams the journaled episodes
into new data file(s) with their global indices, rewrites the metadata, hashes every file,
and renames the finished directory into place. Used as a context manager it commits on a
normal exit and on interrupts or env/policy failures (what finished is kept), and discards
everything when a :class:`CorkitError` (bad input) ends the block.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from corkit import __version__, fsio
from corkit.datasets import card
from corkit.datasets import lerobot as fmt
from corkit.datasets.manifest import content_hash, read_manifest
from corkit.datasets.refs import (JOURNAL_PREFIX, LOCK_FILE, TMP_PREFIX, NameLock, committed_versions,
                                  format_ref, remove_stale_temporaries, version_path)
from corkit.errors import CorkitError
from corkit.hashing import sha256_file

_EPISODE_META_KEY = b"corkit.episode"
_ROW_GROUP_BYTES = 64 << 20  # big row groups read fastest; bounded so commits stay memory-bounded
_DATA_FILE = re.compile(r"^data/chunk-(\d+)/file-(\d+)\.parquet$")


class DatasetWriter:
    """Stages episodes for the next version of one dataset name (see module docstring)."""

    def __init__(self, root: Path, name: str, *, env_id: str, obs_dim: int, act_dim: int,
                 fps: int, source: str = "", fresh: bool = False):
        self.name = name
        self.env_id, self.obs_dim, self.act_dim, self.fps = env_id, int(obs_dim), int(act_dim), int(fps)
        self.directory = Path(root) / name
        self.lock = NameLock(self.directory, name).acquire()
        try:
            recover_orphans(self.directory)  # a crashed writer's episodes become a version first
            base = committed_versions(self.directory)
            self.base_version = base[-1] if base else None
            self.base_episodes = self.base_frames = 0
            if self.base_version is not None:
                info = self._base_info(fresh)
                if info is not None:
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
            fsio.write_json(self.journal / "journal.json", spec, indent=4, ensure_ascii=False)
            fsio.fsync_dir(self.directory)  # the journal folder itself survives a power cut
        except BaseException:
            journal = getattr(self, "journal", None)
            if journal is not None:  # e.g. a full disk while writing journal.json
                shutil.rmtree(journal, ignore_errors=True)
            self._release(remove_if_unused=True)
            raise
        self.count = 0
        self.frames = 0
        self.closed = False
        self.version: int | None = None  # set by commit()

    def _base_info(self, fresh: bool) -> dict[str, Any] | None:
        """info.json of the version the next one extends, after checking every file of it (a
        new version must not inherit corrupt frames); with ``fresh`` a damaged latest version
        does not matter (None: nothing to compare with)."""
        from corkit.datasets.api import Dataset

        ref = format_ref(self.name, self.base_version)
        try:
            base = Dataset(version_path(self.directory, self.base_version), name=self.name,
                           version=self.base_version)
            if not fresh:
                base.verify()
        except CorkitError as exc:
            if fresh:
                return None
            raise CorkitError(f"cannot add to dataset '{self.name}': its latest version {ref} is damaged "
                              f"({exc}); collect with --fresh or into another --dataset name") from None
        return base.info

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
        # Arrow IPC, uncompressed: journaling costs a memcpy, and the commit reads it memory-mapped.
        # Atomic and fsynced: a journal entry is complete or absent, even after a power cut.
        with fsio.atomic_path(final) as tmp:
            with pa.OSFile(str(tmp), "wb") as sink, pa.ipc.new_file(sink, table.schema) as ipc:
                ipc.write_table(table)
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
            self.version = commit_journal(self.directory, self.journal)
            return self.version
        finally:
            self._close()

    def abort(self) -> None:
        """Drop everything staged; nothing is written (a name that has no version yet leaves
        no folder behind)."""
        if not self.closed:
            shutil.rmtree(self.journal, ignore_errors=True)
            self.closed = True
            self._release(remove_if_unused=True)

    def _close(self) -> None:
        self.closed = True
        self.lock.release()

    def _release(self, remove_if_unused: bool = False) -> None:
        """Release the lock; with ``remove_if_unused``, a name folder that holds nothing but
        its lock file (no version, no journal) is removed first, while the lock is held."""
        if remove_if_unused and self.lock.held:
            try:
                left = {p.name for p in self.directory.iterdir()} - {LOCK_FILE}
                if not left:
                    (self.directory / LOCK_FILE).unlink()
                    self.lock.release()
                    self.directory.rmdir()
                    return
            except OSError:
                pass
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




@dataclass
class _Base:
    """What version K+1 inherits from version K (nothing for a first or ``fresh`` version)."""

    version: int | None = None
    files: dict[str, dict[str, Any]] = field(default_factory=dict)
    rows: pa.Table | None = None  # meta/episodes rows of K
    tasks: list[str] = field(default_factory=list)
    episodes: int = 0
    frames: int = 0
    first_file: tuple[int, int] = (0, 0)  # where K+1's own data files start
    sharing: str = "none"


def commit_journal(directory: Path, journal: Path) -> int | None:
    """Build ``vK`` of the name folder ``directory`` from a journal (caller holds the lock);
    returns K, or None when the journal held no readable episode."""
    entries = _read_journal(journal)
    if not entries:
        shutil.rmtree(journal, ignore_errors=True)
        return None
    spec = json.loads((journal / "journal.json").read_text())
    versions = committed_versions(directory)
    version = (versions[-1] if versions else 0) + 1
    tmp = directory / f"{TMP_PREFIX}v{version}-{journal.name[len(JOURNAL_PREFIX):]}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)

    feats = fmt.features(spec["obs_dim"], spec["act_dim"])
    base_version = versions[-1] if versions and not spec.get("fresh") else None
    base = _share_base(directory, base_version, tmp)
    rows, new_stats = _write_episodes(tmp, entries, base, feats)
    n_episodes, n_frames = base.episodes + len(entries), base.frames + sum(t.num_rows for t, _ in entries)
    _write_meta(tmp, spec, feats, base, rows, new_stats, n_episodes, n_frames)
    # the dataset card is written from the finished metadata and hashed like every other file
    fmt.write_bytes(tmp / fmt.README_PATH, card.render(tmp, corkit_version=__version__).encode())
    files = _hash_files(tmp, base.files)
    manifest = {
        "format": "corkit-dataset/1",
        "name": directory.name, "version": version, "parent": base.version,
        "env_id": spec["env_id"], "obs_dim": spec["obs_dim"], "act_dim": spec["act_dim"],
        "fps": spec["fps"], "total_episodes": n_episodes, "total_frames": n_frames,
        "new_episodes": [base.episodes, n_episodes],
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "corkit_version": __version__, "source": spec.get("source", ""),
        "journal": journal.name[len(JOURNAL_PREFIX):], "sharing": base.sharing,
        "content_hash": content_hash(files), "files": files,
    }
    fmt.write_json(tmp / fmt.MANIFEST_PATH, manifest)
    _publish(tmp, version_path(directory, version))
    shutil.rmtree(journal, ignore_errors=True)
    return version


def _read_journal(journal: Path) -> list[tuple[pa.Table, dict[str, Any]]]:
    """The journaled episodes in order, each as (frame table, episode metadata)."""
    entries = []
    for path in sorted((journal / "episodes").glob("*.arrow")):
        try:  # only the newest entry can be damaged (a crash mid-write); skip what cannot be read
            with pa.memory_map(str(path)) as src:
                t = pa.ipc.open_file(src).read_all()
            entries.append((t.replace_schema_metadata(None), json.loads(t.schema.metadata[_EPISODE_META_KEY])))
        except Exception:  # noqa: BLE001 - an unreadable journal entry is dropped, not fatal
            continue
    return entries


def _share_base(directory: Path, base_version: int | None, tmp: Path) -> _Base:
    """Hard-link (or copy) version K's data files into ``tmp`` and read its metadata — every
    file of K checked against K's manifest first (:class:`corkit.datasets.api.Dataset`)."""
    if base_version is None:
        return _Base()
    from corkit.datasets.api import Dataset

    src = version_path(directory, base_version)
    ds = Dataset(src, name=directory.name, version=base_version)
    ds.verify()
    info = ds.info
    rows = [ds._read(p) for p in ds._listed("meta/episodes/")]
    base = _Base(version=base_version, episodes=info["total_episodes"], frames=info["total_frames"],
                 tasks=list(ds.tasks), rows=pa.concat_tables(rows) if len(rows) > 1 else rows[0])
    last = (0, -1)
    for rel, meta in sorted(ds.manifest["files"].items()):
        if rel.startswith("data/"):
            base.sharing = _link_or_copy(src / rel, tmp / rel)
            base.files[rel] = {**meta, "shared_from": meta.get("shared_from", f"v{base_version}")}
            m = _DATA_FILE.match(rel)
            if m:
                last = max(last, (int(m.group(1)), int(m.group(2))))
    base.first_file = fmt.next_file(*last) if last[1] >= 0 else (0, 0)
    return base


def _write_episodes(tmp: Path, entries, base: _Base, feats) -> tuple[list[dict], list[dict]]:
    """Stream the new episodes into data files with their global indices; their meta rows."""
    data = _DataFiles(tmp, fmt.data_schema(feats), base.first_file)
    rows, new_stats = [], []
    tasks = base.tasks
    episode, frame = base.episodes, base.frames
    for t, meta in entries:
        if meta["expert"] not in tasks:
            tasks.append(meta["expert"])
        n = t.num_rows
        for column, values in (("episode_index", np.full(n, episode, np.int64)),
                               ("index", np.arange(frame, frame + n, dtype=np.int64)),
                               ("task_index", np.full(n, tasks.index(meta["expert"]), np.int64))):
            t = t.set_column(t.schema.get_field_index(column), column, pa.array(values))
        chunk, file = data.place(t)
        stats = fmt.table_stats(t, feats)
        new_stats.append(stats)
        rows.append(fmt.episode_row(meta, t, episode_index=episode, from_index=frame,
                                    chunk_index=chunk, file_index=file, stats=stats))
        episode += 1
        frame += n
    data.close_file()
    return rows, new_stats


def _write_meta(tmp: Path, spec, feats, base: _Base, rows, new_stats, n_episodes: int, n_frames: int) -> None:
    """meta/episodes, tasks, stats and info (all rewritten: they cover every episode)."""
    new_rows = fmt.episodes_table(rows, spec["obs_dim"], feats)
    all_rows = new_rows if base.rows is None else pa.concat_tables([base.rows, new_rows])
    old_stats = [] if base.rows is None else [
        fmt.stats_from_row(r, feats) for r in base.rows.select(
            [c for c in base.rows.column_names if c.startswith("stats/")]).to_pylist()]
    episodes_file = tmp / fmt.EPISODES_PATH.format(chunk_index=0, file_index=0)
    episodes_file.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(all_rows, episodes_file, compression=fmt.COMPRESSION)
    pq.write_table(_tasks_table(base.tasks), tmp / fmt.TASKS_PATH, compression=fmt.COMPRESSION)
    fmt.write_json(tmp / fmt.STATS_PATH, fmt.stats_to_json(fmt.aggregate_stats(old_stats + new_stats)))
    fmt.write_json(tmp / fmt.INFO_PATH, fmt.info_dict(
        fps=spec["fps"], feats=feats, total_episodes=n_episodes, total_frames=n_frames,
        total_tasks=len(base.tasks), robot_type=spec["env_id"]))


def _hash_files(tmp: Path, shared: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Size and sha256 of every file written into ``tmp`` (shared files keep their record)."""
    files = dict(shared)
    for p in sorted(tmp.rglob("*")):
        rel = p.relative_to(tmp).as_posix()
        if p.is_file() and rel not in files:
            files[rel] = {"sha256": sha256_file(p), "size": p.stat().st_size}
    return files


def _publish(tmp: Path, dest: Path) -> None:
    """Make the finished version read-only and durable, then rename it into place."""
    for p in tmp.rglob("*"):
        if p.is_file():
            os.chmod(p, 0o444)  # immutable by convention; shared inodes are protected too
    fsio.fsync_tree(tmp)
    fsio.replace(tmp, dest)  # the commit point


def recover_orphans(directory: Path) -> list[int]:
    """Commit the journals of dead writers of the name folder ``directory`` (caller holds the lock)."""
    if not directory.is_dir():
        return []
    remove_stale_temporaries(directory)
    made = []
    for journal in sorted(p for p in directory.iterdir() if p.name.startswith(JOURNAL_PREFIX)):
        token = journal.name[len(JOURNAL_PREFIX):]
        versions = committed_versions(directory)
        if versions:
            try:
                if read_manifest(version_path(directory, versions[-1])).get("journal") == token:
                    shutil.rmtree(journal, ignore_errors=True)  # died after its commit point
                    continue
            except CorkitError:
                pass
        try:
            json.loads((journal / "journal.json").read_text())
        except (OSError, ValueError):
            shutil.rmtree(journal, ignore_errors=True)  # died before its first episode
            continue
        version = commit_journal(directory, journal)
        if version is not None:
            made.append(version)
    return made
