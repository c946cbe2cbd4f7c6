"""Streaming store build: demonstration sources → ``stores/NAME/`` (see :mod:`.layout`).

Episode metadata is filtered first, which fixes how many rows each set gets; the ``.npy`` headers
are then written up front and the rows streamed batch by batch into them (and into a running
sha256), so memory stays at one batch whatever the dataset size. Everything is written into a
temporary directory beside the target and moved into place with ``os.replace`` at the end: a
failed build leaves nothing behind (not even the folders above ``--out`` it created) and never
harms an existing store. Dataset sources are checked against their manifests in the same pass
that streams them (:class:`corkit.datasets.api.Dataset`): a corrupt file stops the build.
"""

from __future__ import annotations

import hashlib
import io
import math
import os
import shutil
import tempfile
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import pandas as pd

from corkit import __version__, fsio
from corkit.errors import CorkitError
from corkit.store import layout
from corkit.store.sources import EpisodeSource, dataset_source
from corkit.store.store import EPISODE_COLUMNS

FILTER_KINDS = ("success", "min-return", "max-cost", "max-violations")
OnRows = Callable[[int, int], None]  # (rows just written, total rows of the build)


@dataclass(frozen=True)
class EpisodeFilter:
    """``success`` | ``min-return=X`` | ``max-cost=Y`` | ``max-violations=N`` on episode metadata."""

    kind: str
    value: float | None = None

    @classmethod
    def parse(cls, text: str) -> "EpisodeFilter":
        name, eq, raw = text.strip().partition("=")
        if name not in FILTER_KINDS:
            raise CorkitError(f"unknown filter {text!r}; use success, min-return=X, max-cost=Y "
                              f"or max-violations=N")
        if name == "success":
            if eq:
                raise CorkitError(f"filter 'success' takes no value, got {text!r}")
            return cls(name)
        try:
            value = float(raw)
        except ValueError:
            raise CorkitError(f"filter {text!r} needs a number, as in {name}=1.5") from None
        if not math.isfinite(value):
            raise CorkitError(f"filter {text!r} needs a finite number")
        return cls(name, value)

    def keep(self, episodes: pd.DataFrame) -> np.ndarray:
        if self.kind == "success":
            return episodes["success"].fillna(False).astype(bool).to_numpy()
        col = {"min-return": "return", "max-cost": "cost", "max-violations": "violations"}[self.kind]
        v = pd.to_numeric(episodes[col], errors="coerce").to_numpy(dtype=np.float64)
        # episodes without the value (NaN) fail the filter
        return v >= self.value if self.kind == "min-return" else v <= self.value

    def __str__(self) -> str:
        return self.kind if self.value is None else f"{self.kind}={self.value:g}"


@dataclass
class BuildConfig:
    """``corkit store build`` options. Dataset refs are ``NAME@V``; ``filters`` apply to both
    sets, ``reward_filters`` / ``safe_filters`` to one; human datasets join the reward set."""

    out: Path
    reward: Sequence[str] = ()
    safe: Sequence[str] = ()
    human: Sequence[str] = ()
    filters: Sequence[str] = ()
    reward_filters: Sequence[str] = ()
    safe_filters: Sequence[str] = ()
    root: Path | None = None
    force: bool = False


def build_store(cfg: BuildConfig, on_rows: OnRows | None = None) -> Path:
    """Build a store from datasets (``corkit.datasets``); returns the store path."""
    if not cfg.reward:
        raise CorkitError("store build needs at least one --reward dataset (NAME@V)")
    if not cfg.safe:
        raise CorkitError("store build needs at least one --safe dataset (NAME@V)")
    reward = [dataset_source(r, cfg.root, kind="reward") for r in cfg.reward]
    reward += [dataset_source(r, cfg.root, kind="human") for r in cfg.human]
    safe = [dataset_source(r, cfg.root, kind="safe") for r in cfg.safe]
    return write_store(cfg.out, reward, safe,
                       reward_filters=[*cfg.filters, *cfg.reward_filters],
                       safe_filters=[*cfg.filters, *cfg.safe_filters], force=cfg.force,
                       on_rows=on_rows)


@dataclass
class _Plan:
    source: EpisodeSource
    kept: pd.DataFrame  # metadata rows of the kept episodes, in episode_index order

    @property
    def rows(self) -> int:
        return int(self.kept["length"].sum())


class _NpyWriter:
    """Writes a float32 ``(n, width)`` .npy sequentially, hashing the exact bytes written."""

    def __init__(self, path: Path, n: int, width: int) -> None:
        header = io.BytesIO()
        np.lib.format.write_array_header_1_0(
            header, {"descr": np.lib.format.dtype_to_descr(np.dtype("<f4")),
                     "fortran_order": False, "shape": (n, width)})
        self.sha = hashlib.sha256(header.getvalue())
        self.file = open(path, "wb")  # noqa: SIM115 - closed in close()
        self.file.write(header.getvalue())
        self.path, self.n, self.width, self.written = path, n, width, 0

    def write(self, rows: np.ndarray) -> None:
        a = np.ascontiguousarray(rows, dtype="<f4")
        self.file.write(a.data)
        self.sha.update(a.data)
        self.written += len(a)

    def close(self) -> str:
        self.file.close()
        return self.sha.hexdigest()


def _check_compatible(sources: list[tuple[str, EpisodeSource]]) -> tuple[str, int, int]:
    set0, first = sources[0]
    for set_name, src in sources[1:]:
        for what, a, b in (("env", first.env_id, src.env_id), ("observation dim", first.obs_dim,
                                                                 src.obs_dim),
                           ("action dim", first.act_dim, src.act_dim)):
            if a != b:
                raise CorkitError(f"{set_name} dataset {src.ref} has {what} {b!r} but {set0} "
                                  f"dataset {first.ref} has {a!r}; a store's datasets must come "
                                  f"from the same env")
    return first.env_id, int(first.obs_dim), int(first.act_dim)


def _plan(set_name: str, sources: list[EpisodeSource], filters: list[EpisodeFilter]) -> list[_Plan]:
    plans = []
    for src in sources:
        eps = src.episodes
        for col in ("episode_index", "length"):
            if col not in eps:
                raise CorkitError(f"dataset {src.ref}: episode metadata lacks {col!r}")
        if eps["episode_index"].duplicated().any():
            raise CorkitError(f"dataset {src.ref}: duplicate episode_index in its metadata")
        keep = np.ones(len(eps), dtype=bool)
        for f in filters:
            col = {"success": "success", "min-return": "return", "max-cost": "cost",
                   "max-violations": "violations"}[f.kind]
            if col not in eps:
                raise CorkitError(f"filter {f} needs episode {col!r}, which dataset {src.ref} "
                                  f"does not record")
            keep &= f.keep(eps)
        keep &= eps["length"].to_numpy() > 0
        plans.append(_Plan(src, eps[keep].sort_values("episode_index").reset_index(drop=True)))
    if sum(p.rows for p in plans) == 0:
        detail = ", ".join(f"{p.source.ref}: {len(p.kept)}/{len(p.source.episodes)} episodes"
                           for p in plans)
        shown = " and ".join(map(str, filters)) or "none"
        # no square brackets in messages: the CLI prints them through rich markup
        raise CorkitError(f"the {set_name} set is empty after filters {shown} ({detail}); "
                          f"loosen --filter or pick other datasets")
    return plans


def _stream_set(set_name: str, plans: list[_Plan], tmp: Path, obs_dim: int, act_dim: int,
                on_rows: OnRows | None, total: int) -> tuple[list[dict], dict[str, str], int]:
    n = sum(p.rows for p in plans)
    ws = _NpyWriter(tmp / layout.matrix_file(set_name, "states"), n, obs_dim)
    wa = _NpyWriter(tmp / layout.matrix_file(set_name, "actions"), n, act_dim)
    records: list[dict] = []
    try:
        for plan in plans:
            records += _stream_source(set_name, plan, ws, wa, on_rows, total)
        if ws.written != n:
            raise CorkitError(f"{set_name} set: wrote {ws.written} rows, metadata promised {n}")
    finally:
        hashes = {layout.matrix_file(set_name, "states"): ws.close(),
                  layout.matrix_file(set_name, "actions"): wa.close()}
    return records, hashes, n


def _stream_source(set_name: str, plan: _Plan, ws: _NpyWriter, wa: _NpyWriter,
                   on_rows: OnRows | None, total: int) -> list[dict]:
    src = plan.source
    meta = plan.kept.set_index("episode_index")
    lengths = meta["length"].astype(np.int64).to_dict()
    kept_ids = np.asarray(sorted(lengths), dtype=np.int64)
    seen: dict[int, list[int]] = {}  # episode → [start row in the set matrix, frames so far]
    current = None
    for ep, s, a in src.batches():
        ep = np.asarray(ep, dtype=np.int64)
        if s.ndim != 2 or s.shape[1] != src.obs_dim or a.shape != (len(s), src.act_dim) \
                or ep.shape != (len(s),):
            raise CorkitError(f"dataset {src.ref}: batch shapes {ep.shape}, {s.shape}, {a.shape} "
                              f"do not match obs_dim {src.obs_dim}, act_dim {src.act_dim}")
        mask = np.isin(ep, kept_ids)
        if not mask.any():
            continue
        ep, s, a = ep[mask], s[mask], a[mask]
        for arr, what in ((s, "observation.state"), (a, "action")):
            bad = ~np.isfinite(arr).all(axis=1)
            if bad.any():
                raise CorkitError(f"dataset {src.ref}: {what} of episode {ep[bad][0]} contains "
                                  f"NaN/inf; fix or filter that episode")
        starts = np.flatnonzero(np.r_[True, ep[1:] != ep[:-1]])
        for lo, hi in zip(starts, np.r_[starts[1:], len(ep)]):
            e = int(ep[lo])
            if e != current:
                if e in seen:
                    raise CorkitError(f"dataset {src.ref}: frames of episode {e} are not "
                                      f"contiguous; the store needs episode-ordered frames")
                seen[e] = [ws.written + int(lo), 0]  # its first row in the set matrix
                current = e
            seen[e][1] += int(hi - lo)
            if seen[e][1] > lengths[e]:
                raise CorkitError(f"dataset {src.ref}: episode {e} has more frames than its "
                                  f"metadata length {lengths[e]}")
        if ws.written + len(s) > ws.n:
            raise CorkitError(f"dataset {src.ref}: more frames than the episode metadata says")
        ws.write(s)
        wa.write(a)
        if on_rows is not None:
            on_rows(len(s), total)
    records = []
    for e, row in meta.iterrows():
        start, frames = seen.get(int(e), [ws.written, 0])
        if frames != int(row["length"]):
            raise CorkitError(f"dataset {src.ref}: episode {e} has {frames} frames, its "
                              f"metadata says {int(row['length'])}")
        records.append({"set": set_name, "source": src.ref, "source_hash": src.content_hash,
                        "source_kind": src.kind, "expert": str(row.get("expert", "") or ""),
                        "source_episode": int(e), "start": start,
                        "stop": start + frames, "length": frames,
                        "return": float(row.get("return", np.nan)),
                        "cost": float(row.get("cost", np.nan)),
                        "violations": int(row.get("violations", 0) or 0),
                        "success": bool(row.get("success", False))})
    records.sort(key=lambda r: r["start"])
    return records


def _new_parents(out: Path) -> list[Path]:
    """The folders above ``out`` that creating it will create (innermost first)."""
    made, parent = [], out.parent
    while not parent.exists() and parent != parent.parent:
        made.append(parent)
        parent = parent.parent
    return made


def _prepare_out(out: Path, force: bool) -> None:
    if out.exists():
        if not out.is_dir():
            raise CorkitError(f"{out} exists and is not a directory; choose another --out")
        is_store = (out / layout.MANIFEST).is_file()
        if any(out.iterdir()) and not force:
            raise CorkitError(f"{out} already exists; pass --force to replace it")
        if any(out.iterdir()) and not is_store:
            raise CorkitError(f"{out} is a non-empty directory that is not a corkit store; "
                              f"refusing to replace it")
    above = out.parent
    while not above.exists() and above != above.parent:
        above = above.parent
    if not above.is_dir():
        raise CorkitError(f"cannot create the store at {out}: {above} is a file; choose another --out")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CorkitError(f"cannot create the store at {out} ({fsio.os_error_reason(exc)}); choose another --out") from None


def write_store(out: str | Path, reward: Sequence[EpisodeSource], safe: Sequence[EpisodeSource],
                *, reward_filters: Sequence[str] = (), safe_filters: Sequence[str] = (),
                force: bool = False, on_rows: OnRows | None = None) -> Path:
    """Build a store from sources (the internal interface; :func:`build_store` wraps datasets)."""
    out = Path(out)
    if not reward or not safe:
        raise CorkitError("a store needs at least one reward and one safe source")
    env_id, obs_dim, act_dim = _check_compatible([("reward", s) for s in reward] +
                                                 [("safe", s) for s in safe])
    filters = {"reward": [EpisodeFilter.parse(f) for f in reward_filters],
               "safe": [EpisodeFilter.parse(f) for f in safe_filters]}
    plans = {"reward": _plan("reward", list(reward), filters["reward"]),
             "safe": _plan("safe", list(safe), filters["safe"])}
    new_parents = _new_parents(out)
    _prepare_out(out, force)
    total = sum(p.rows for ps in plans.values() for p in ps)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.build-", dir=out.parent))
    except OSError as exc:
        _remove_empty(new_parents)
        raise CorkitError(f"cannot create the store at {out} ({fsio.os_error_reason(exc)}); choose another --out") from None
    try:
        records, hashes, sets = [], {}, {}
        for set_name in layout.SETS:
            recs, h, n = _stream_set(set_name, plans[set_name], tmp, obs_dim, act_dim, on_rows, total)
            records += recs
            hashes.update(h)
            sets[set_name] = {
                "states": layout.matrix_file(set_name, "states"),
                "actions": layout.matrix_file(set_name, "actions"),
                "n_states": n, "n_episodes": len(recs),
                "filters": [str(f) for f in filters[set_name]],
                "sources": [{"ref": p.source.ref, "content_hash": p.source.content_hash,
                             "kind": p.source.kind, "episodes_total": len(p.source.episodes),
                             "episodes_kept": len(p.kept), "frames": p.rows}
                            for p in plans[set_name]],
            }
        episodes = pd.DataFrame.from_records(records, columns=EPISODE_COLUMNS)
        episodes.to_parquet(tmp / layout.EPISODES, index=False)
        files = {name: layout.file_entry(tmp / name, hashes.get(name)) for name in layout.data_files()}
        manifest = {"format": layout.STORE_FORMAT, "created_by": f"corkit {__version__}",
                    "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                    "env_id": env_id, "obs_dim": obs_dim, "act_dim": act_dim,
                    "sets": sets, "files": files}
        manifest["content_hash"] = layout.content_hash(manifest)
        layout.write_json_atomic(tmp / layout.MANIFEST, manifest)
        _move_into_place(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        _remove_empty(new_parents)  # a failed build leaves no folder it created
        raise
    return out


def _remove_empty(folders: list[Path]) -> None:
    for folder in folders:  # innermost first; stops at the first that holds something
        try:
            folder.rmdir()
        except OSError:
            break


def _move_into_place(tmp: Path, out: Path) -> None:
    """Rename the finished build over ``out``; an old store is moved aside, then removed."""
    fsio.fsync_tree(tmp)
    if out.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
        fsio.replace(out, old / "store")
        try:
            fsio.replace(tmp, out)
        except BaseException:
            fsio.replace(old / "store", out)
            raise
        shutil.rmtree(old, ignore_errors=True)
    else:
        fsio.replace(tmp, out)
