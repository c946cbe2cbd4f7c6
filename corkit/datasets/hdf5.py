"""Export to and import from the D4RL / DSRL HDF5 layout.

Top-level datasets, one row per transition (DSRL's names): ``observations`` (N, obs_dim),
``next_observations``, ``actions`` (N, act_dim), ``rewards``, ``costs`` (N,), ``terminals``,
``timeouts`` (N,) bool. An episode's last transition has ``terminals`` (the env terminated) or
``timeouts`` (it was truncated) set; its ``next_observations`` row is the observation after the
last step, which corkit keeps per episode (``final_observation``).

What DSRL has no place for lives in a ``corkit`` group so that the round trip is exact:
``corkit/violations`` (N,) and ``corkit/episodes/<column>`` (per-episode expert, seed, controller,
policy id/hash, success, …), with file attributes ``format``, ``env_id``, ``fps``, ``source_ref``,
``source_content_hash`` and ``content_sha256``: the sha256 of every array the file holds (name,
dtype, shape, bytes; :func:`arrays_sha256`). Importing a file that records it checks it, so a
damaged corkit export is refused instead of imported with different numbers. A DSRL file without that group imports too: episodes are split at
terminals, timeouts and wherever ``next_observations[t] != observations[t+1]``; violations are
taken as ``cost > 0``; ``--env`` and ``--expert`` must then be given.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from corkit.datasets import lerobot as fmt
from corkit.datasets.api import Dataset
from corkit.datasets.catalog import open_catalog
from corkit import fsio
from corkit.errors import CorkitError

FORMAT = "corkit-dsrl/1"
DSRL_KEYS = ("observations", "next_observations", "actions", "rewards", "costs", "terminals", "timeouts")
_EPISODE_KEYS = {  # column → h5 dtype kind
    "expert": "str", "env_id": "str", "policy_id": "str", "policy_hash": "str", "controller": "str",
    "seed": "int", "success": "bool", "terminated": "bool", "truncated": "bool",
}


def to_arrays(ds: Dataset) -> dict[str, np.ndarray]:
    """The dataset as flat DSRL arrays (plus ``violations`` and per-episode ``ends``)."""
    frames = ds.frames()
    obs = fmt.column_to_numpy(frames.column("observation.state"), ds.obs_dim)
    eps = ds.episodes
    ends = eps["dataset_to_index"].to_numpy() - 1
    nxt = np.empty_like(obs)
    nxt[:-1] = obs[1:]
    nxt[ends] = np.stack(eps["final_observation"].to_numpy()).astype(np.float32) if len(eps) else nxt[ends]
    terminals = np.zeros(len(obs), bool)
    timeouts = np.zeros(len(obs), bool)
    terminals[ends] = eps["terminated"].to_numpy()
    timeouts[ends] = ~eps["terminated"].to_numpy()
    return {
        "observations": obs, "next_observations": nxt,
        "actions": fmt.column_to_numpy(frames.column("action"), ds.act_dim),
        "rewards": fmt.column_to_numpy(frames.column("next.reward")).astype(np.float32),
        "costs": fmt.column_to_numpy(frames.column("cost")).astype(np.float32),
        "terminals": terminals, "timeouts": timeouts,
        "violations": fmt.column_to_numpy(frames.column("violation")).astype(np.int64),
    }


def arrays_sha256(arrays: dict[str, np.ndarray]) -> str:
    """sha256 over the arrays in key order: name, dtype, shape and bytes of each."""
    import hashlib

    h = hashlib.sha256()
    for key in sorted(arrays):
        a = np.ascontiguousarray(arrays[key])
        if a.dtype.kind == "O":  # variable-length strings: their UTF-8 bytes, NUL-separated
            data = b"\0".join(v if isinstance(v, bytes) else str(v).encode() for v in a.reshape(-1))
            h.update(f"{key}|str|{a.shape}|".encode() + data)
        else:
            h.update(f"{key}|{a.dtype.str}|{a.shape}|".encode() + a.tobytes())
    return h.hexdigest()


def _file_arrays(arrays: dict[str, np.ndarray], episodes: dict[str, np.ndarray] | None) -> dict[str, np.ndarray]:
    """Every array of a file under its HDF5 path, as hashed by :func:`arrays_sha256`."""
    out = {k: arrays[k] for k in DSRL_KEYS}
    if "violations" in arrays:
        out["corkit/violations"] = arrays["violations"]
    for k, v in (episodes or {}).items():
        out[f"corkit/episodes/{k}"] = v
    return out


def export_hdf5(ds: Dataset, out: str | os.PathLike) -> Path:
    """Write ``ds`` to ``out`` (atomically: a temporary file in the same folder, then rename)."""
    out = Path(out)
    if out.is_dir():
        raise CorkitError(f"--out {out} is a directory; give a file path such as {out / (ds.name + '.h5')}")
    arrays = to_arrays(ds)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        with fsio.atomic_path(out) as tmp:
            _write_hdf5(tmp, ds, arrays)
    except OSError as exc:  # an unwritable place is the user's to fix, not a traceback
        reason = fsio.os_error_reason(exc)
        raise CorkitError(f"cannot write {out}: {reason}; choose another --out") from None
    return out


def _write_hdf5(path: Path, ds: Dataset, arrays: dict[str, np.ndarray]) -> None:
    import h5py

    eps = ds.episodes
    with h5py.File(path, "w") as f:
        for key in DSRL_KEYS:
            f.create_dataset(key, data=arrays[key])
        g = f.create_group("corkit")
        g.create_dataset("violations", data=arrays["violations"])
        ge = g.create_group("episodes")
        for col, kind in _EPISODE_KEYS.items():
            values = eps[col].to_numpy()
            if kind == "str":
                ge.create_dataset(col, data=[str(v) for v in values], dtype=h5py.string_dtype())
            else:
                ge.create_dataset(col, data=values.astype(np.int64 if kind == "int" else bool))
        ge.create_dataset("length", data=eps["length"].to_numpy().astype(np.int64))
        f.flush()
        # hash what a reader will get back (strings come back as bytes)
        written = {k: np.asarray(f[k][()]) for k in DSRL_KEYS}
        written["violations"] = np.asarray(f["corkit/violations"][()])
        episodes = {k: np.asarray(ge[k][()]) for k in ge}
        f.attrs.update({"format": FORMAT, "env_id": ds.env_id, "fps": ds.fps,
                        "source_ref": ds.ref, "source_content_hash": ds.content_hash,
                        "tasks": list(ds.tasks),
                        "content_sha256": arrays_sha256(_file_arrays(written, episodes))})


def _read(path: Path) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray] | None, dict[str, Any]]:
    import h5py

    try:
        f = h5py.File(path, "r")
    except Exception as exc:  # noqa: BLE001 - OSError mostly; a damaged superblock can give others
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise CorkitError(f"cannot read {path} as HDF5 ({first})") from None
    with f:
        try:
            missing = [k for k in DSRL_KEYS if k not in f]
        except Exception as exc:  # noqa: BLE001 - h5py raises many types for a damaged file
            raise CorkitError(f"{path} is corrupt or truncated ({str(exc).splitlines()[0]})") from None
        if missing:
            raise CorkitError(f"{path} is not in the DSRL layout: missing {', '.join(missing)}")
        try:
            arrays = {k: np.asarray(f[k][()]) for k in DSRL_KEYS}
            if "corkit/violations" in f:
                arrays["violations"] = np.asarray(f["corkit/violations"][()])
            episodes = None
            if "corkit/episodes" in f:
                episodes = {k: np.asarray(f["corkit/episodes"][k][()]) for k in f["corkit/episodes"]}
            attrs = {k: f.attrs[k] for k in f.attrs}
        except Exception as exc:  # noqa: BLE001 - h5py raises many types for a damaged file
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise CorkitError(f"{path} is corrupt or truncated ({first})") from None
    recorded = attrs.get("content_sha256")
    if recorded is not None:
        recorded = recorded.decode() if isinstance(recorded, bytes) else str(recorded)
        if arrays_sha256(_file_arrays(arrays, episodes)) != recorded:
            raise CorkitError(f"{path} is corrupt: its arrays do not match the content_sha256 the "
                              f"export recorded; export the dataset again")
    for k, v in {**arrays, **(episodes or {})}.items():
        if v.ndim < 1:
            raise CorkitError(f"{path}: '{k}' is a scalar, not one value per row")
    return arrays, episodes, attrs


def _boundaries(a: dict[str, np.ndarray]) -> np.ndarray:
    """Indices of each episode's last transition."""
    n = len(a["observations"])
    end = a["terminals"].astype(bool) | a["timeouts"].astype(bool)
    jump = np.zeros(n, bool)
    nxt, obs = a["next_observations"][:-1], a["observations"][1:]
    # a NaN state is not an episode boundary: add_episode then rejects it, naming the episode
    jump[:-1] = np.any((nxt != obs) & ~(np.isnan(nxt) | np.isnan(obs)), axis=1)
    end |= jump
    end[-1] = True
    return np.flatnonzero(end)


def import_hdf5(path: str | os.PathLike, dataset: str, *, root: str | os.PathLike | None = None,
                env_id: str | None = None, expert: str | None = None, fps: int | None = None) -> Dataset:
    """Import a DSRL/D4RL HDF5 file as the next version of ``dataset``; nothing is written on error."""
    from corkit.envs import spec

    path = Path(path)
    if not path.is_file():
        raise CorkitError(f"no such file: {path}")
    a, meta, attrs = _read(path)
    recorded_env = attrs.get("env_id")
    if isinstance(recorded_env, bytes):
        recorded_env = recorded_env.decode("utf-8", "replace")
    env_id = env_id or (str(recorded_env) if recorded_env is not None else None)
    if not env_id:
        raise CorkitError(f"{path} does not say which env it comes from; pass --env ID")
    env_spec = spec(env_id)
    obs, act = a["observations"], a["actions"]
    n = len(obs)
    if n == 0 or obs.ndim != 2 or act.ndim != 2:
        raise CorkitError(f"{path}: observations and actions must be non-empty 2-D arrays "
                          f"(got {obs.shape} and {act.shape})")
    for k in DSRL_KEYS:
        if len(a[k]) != n:
            raise CorkitError(f"{path}: '{k}' has {len(a[k])} rows, observations have {n}")
    if obs.shape[1] != env_spec.obs_dim or act.shape[1] != env_spec.act_dim:
        raise CorkitError(f"{path} holds {obs.shape[1]}-dim observations and {act.shape[1]}-dim actions "
                          f"but env '{env_id}' has {env_spec.obs_dim} and {env_spec.act_dim}; pass the right --env")
    ends = _boundaries(a)
    starts = np.concatenate([[0], ends[:-1] + 1])
    if meta is not None and len(meta.get("length", [])) != len(ends):
        raise CorkitError(f"{path}: its corkit/episodes metadata lists {len(meta.get('length', []))} episodes "
                          f"but terminals/timeouts split it into {len(ends)}")
    if meta is not None:
        short = [k for k, v in meta.items() if len(v) != len(ends)]
        if short:
            raise CorkitError(f"{path}: corkit/episodes/{short[0]} has {len(meta[short[0]])} entries for "
                              f"{len(ends)} episodes")
    if "violations" in a and len(a["violations"]) != n:
        raise CorkitError(f"{path}: 'corkit/violations' has {len(a['violations'])} rows, observations have {n}")
    if meta is None and expert is None:
        raise CorkitError(f"{path} has no corkit metadata; pass --expert reward|safe|human")
    violations = a.get("violations")
    if violations is None:
        violations = (a["costs"] > 0).astype(np.int64)  # DSRL's costs are the violation signal
    try:
        fps = int(fps or attrs.get("fps", 10))
    except (TypeError, ValueError):
        raise CorkitError(f"{path}: attribute fps {attrs.get('fps')!r} is not a number") from None
    if fps < 1:
        raise CorkitError(f"{path}: attribute fps must be at least 1 (got {fps})")

    def field(col: str, i: int, default):
        if meta is None or col not in meta:
            return default
        v = meta[col][i]
        return v.decode() if isinstance(v, bytes) else v.item() if hasattr(v, "item") else v

    catalog = open_catalog(root)
    with catalog.writer(dataset, env_id=env_id, obs_dim=obs.shape[1], act_dim=act.shape[1], fps=fps,
                        source=f"import {path.name}") as w:
        for i, (s, e) in enumerate(zip(starts, ends)):
            sl = slice(s, e + 1)
            terminated = bool(a["terminals"][e])
            ep = fmt.Episode(
                states=obs[sl].astype(np.float32), actions=act[sl].astype(np.float32),
                rewards=a["rewards"][sl].astype(np.float32), costs=a["costs"][sl].astype(np.float32),
                violations=np.asarray(violations[sl], np.int64),
                final_state=a["next_observations"][e].astype(np.float32),
                terminated=terminated, truncated=bool(field("truncated", i, not terminated)),
                success=bool(field("success", i, False)),
                expert=fmt.expert_task(expert) if expert else str(field("expert", i, "")),
                env_id=env_id, seed=int(field("seed", i, -1)),
                controller=str(field("controller", i, "")),
                policy_id=str(field("policy_id", i, f"hdf5:{path.name}")),
                policy_hash=str(field("policy_hash", i, "")),
            )
            w.add_episode(ep, label=f"episode {i} of {path.name} (rows {s}..{e})")
    return Dataset(catalog.path(dataset, w.version), name=dataset, version=w.version)
