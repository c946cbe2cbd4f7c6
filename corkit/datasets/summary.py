"""The numbers ``corkit datasets list`` and ``show`` print (plain dicts, JSON-ready)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from corkit.datasets.api import Dataset
from corkit.datasets.catalog import Catalog
from corkit.datasets.lerobot import expert_sort_key
from corkit.datasets.refs import format_ref
from corkit.errors import CorkitError



def _std(values: Any) -> float | None:
    """Sample std (ddof = 1) as `corkit eval` reports it; None for a single episode."""
    x = np.asarray(values, dtype=np.float64)
    return float(x.std(ddof=1)) if x.size > 1 else None


def catalog_rows(catalog: Catalog) -> list[dict[str, Any]]:
    """One row per version: ref, episodes, frames, expert kinds with counts, env, dims.

    Every file of every version is checked against its manifest (a file hard-linked into
    several versions is hashed once). A version that fails — a corrupt, truncated or missing
    file, unreadable metadata — still gets its row, with ``ok`` false, ``problem`` the one-line
    reason and no numbers, so one damaged dataset never hides the others.
    """
    rows = []
    cache: dict = {}
    for name in catalog.names():
        for version in catalog.versions(name):
            try:
                ds = Dataset(catalog.path(name, version), name=name, version=version)
                ds.verify(cache)
                counts = ds.episodes["expert"].value_counts()
            except CorkitError as exc:
                rows.append({"ref": format_ref(name, version), "name": name, "version": version,
                             "ok": False, "problem": str(exc), "episodes": None, "frames": None,
                             "experts": "", "expert_counts": {}, "env_id": None, "obs_dim": None,
                             "act_dim": None, "created": "", "content_hash": None})
                continue
            counts = counts[sorted(counts.index, key=expert_sort_key)]
            rows.append({
                "ref": ds.ref, "name": name, "version": version, "ok": True, "problem": None,
                "episodes": ds.num_episodes, "frames": ds.num_frames,
                "experts": ", ".join(f"{k} ({v})" for k, v in counts.items()),
                "expert_counts": {k: int(v) for k, v in counts.items()},
                "env_id": ds.env_id, "obs_dim": ds.obs_dim, "act_dim": ds.act_dim,
                "created": str(ds.manifest.get("created", "")), "content_hash": ds.content_hash,
            })
    return rows


def describe(ds: Dataset) -> dict[str, Any]:
    """Identity of a version plus return/cost/CV/success statistics per expert kind.

    Every file is checked against the manifest first (:meth:`Dataset.verify`): the numbers of
    a corrupt version are never shown (one-line :class:`CorkitError` naming the file)."""
    checked = ds.verify()
    eps = ds.episodes
    experts = {}
    groups = sorted(eps.groupby("expert", sort=False), key=lambda kg: expert_sort_key(kg[0]))
    for kind, g in groups:
        experts[str(kind)] = {
            "episodes": int(len(g)), "frames": int(g["length"].sum()),
            "return_mean": float(g["return"].mean()), "return_std": _std(g["return"]),
            "cost_mean": float(g["cost"].mean()), "cost_std": _std(g["cost"]),
            "violations_mean": float(g["violations"].mean()),
            "success_rate": float(g["success"].mean()),
            "controllers": sorted({c for c in g["controller"] if c}),
            "policies": sorted({p for p in g["policy_id"] if p}),
        }
    return {
        "ref": ds.ref, "env_id": ds.env_id, "obs_dim": ds.obs_dim, "act_dim": ds.act_dim,
        "fps": ds.fps, "episodes": ds.num_episodes, "frames": ds.num_frames,
        "content_hash": ds.content_hash, "path": str(ds.path), "verified_files": checked["files"],
        "experts": experts,
    }


def other_roots(root: Path, base: Path | None = None) -> list[Path]:
    """Dataset roots a pipeline wrote (``.corkit/*/datasets`` under ``base``, default the
    current folder) that hold datasets, other than ``root``: where an empty listing points."""
    base = Path.cwd() if base is None else Path(base)
    found = []
    for candidate in sorted((base / ".corkit").glob("*/datasets")):
        rel = candidate.relative_to(base) if base == Path.cwd() else candidate
        if candidate.resolve() != Path(root).resolve() and Catalog(candidate, recover=False).names():
            found.append(rel)
    return found
