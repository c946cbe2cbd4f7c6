"""The numbers ``corkit datasets list`` and ``show`` print (plain dicts, JSON-ready)."""

from __future__ import annotations

from typing import Any

import numpy as np

from corkit.datasets.api import Dataset
from corkit.datasets.catalog import Catalog
from corkit.datasets.lerobot import expert_sort_key



def _std(values: Any) -> float | None:
    """Sample std (ddof = 1) as `corkit eval` reports it; None for a single episode."""
    x = np.asarray(values, dtype=np.float64)
    return float(x.std(ddof=1)) if x.size > 1 else None


def catalog_rows(catalog: Catalog) -> list[dict[str, Any]]:
    """One row per version: ref, episodes, frames, expert kinds with counts, env, dims."""
    rows = []
    for name in catalog.names():
        for version in catalog.versions(name):
            ds = Dataset(catalog.path(name, version), name=name, version=version)
            counts = ds.episodes["expert"].value_counts()
            counts = counts[sorted(counts.index, key=expert_sort_key)]
            rows.append({
                "ref": ds.ref, "name": name, "version": version,
                "episodes": ds.num_episodes, "frames": ds.num_frames,
                "experts": ", ".join(f"{k} ({v})" for k, v in counts.items()),
                "expert_counts": {k: int(v) for k, v in counts.items()},
                "env_id": ds.env_id, "obs_dim": ds.obs_dim, "act_dim": ds.act_dim,
                "created": ds.manifest.get("created", ""), "content_hash": ds.content_hash,
            })
    return rows


def describe(ds: Dataset) -> dict[str, Any]:
    """Identity of a version plus return/cost/violations/success statistics per expert kind."""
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
        "content_hash": ds.content_hash, "path": str(ds.path), "experts": experts,
    }
