"""``corkit bench datasets``: write and read demonstrations through corkit's dataset writer.

Workload (the issue's): 100 episodes × 1000 frames, 40-dim float32 states, 2-dim actions,
rewards, costs, violations. corkit's path is the real one — per-episode checks (NaN/inf,
shapes), the crash-safe journal, the commit (merge, stats, metadata, sha256 of every file,
atomic rename) — and reading is ``Dataset.states()`` (all states into one float32 array).
The reference is a plain ``pyarrow.parquet.write_table`` / ``read_table`` of the same arrays
in one table, measured in the same run. Best of ``repeats`` runs each.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from corkit.datasets import lerobot as fmt
from corkit.datasets.catalog import load
from corkit.datasets.catalog import open_catalog

WRITE_TARGET = 50_000  # frames/s
READ_TARGET = 1_000_000  # frames/s


@dataclass
class BenchResult:
    frames: int
    write_s: float
    read_s: float
    ref_write_s: float
    ref_read_s: float

    @property
    def write_fps(self) -> float:
        return self.frames / self.write_s

    @property
    def read_fps(self) -> float:
        return self.frames / self.read_s

    def rows(self) -> list[tuple]:
        f = self.frames
        return [
            ("write", f / self.write_s, f / self.ref_write_s, self.ref_write_s / self.write_s,
             WRITE_TARGET, f / self.write_s >= WRITE_TARGET),
            ("read states", f / self.read_s, f / self.ref_read_s, self.ref_read_s / self.read_s,
             READ_TARGET, f / self.read_s >= READ_TARGET),
        ]


def synthetic_episodes(n: int, length: int, obs_dim: int, act_dim: int, seed: int = 0,
                       env_id: str = "bench") -> list[fmt.Episode]:
    """Random episodes (alternating reward/safe expert) for benchmarks and tests."""
    rng = np.random.default_rng(seed)
    return [
        fmt.Episode(
            states=rng.standard_normal((length, obs_dim), dtype=np.float32),
            actions=rng.uniform(-1, 1, (length, act_dim)).astype(np.float32),
            rewards=rng.standard_normal(length, dtype=np.float32),
            costs=rng.random(length, dtype=np.float32),
            violations=rng.integers(0, 2, length),
            final_state=rng.standard_normal(obs_dim, dtype=np.float32),
            terminated=False, truncated=True, success=False,
            expert="reward_expert" if i % 2 == 0 else "safe_expert", env_id=env_id, seed=i,
            controller="synthetic",
        )
        for i in range(n)
    ]


def _reference_table(eps: list[fmt.Episode], obs_dim: int, act_dim: int) -> pa.Table:
    states = np.concatenate([e.states for e in eps])
    actions = np.concatenate([e.actions for e in eps])
    ep_index = np.repeat(np.arange(len(eps)), [e.length for e in eps])
    return pa.table({
        "observation.state": fmt.vector_column(states, obs_dim),
        "action": fmt.vector_column(actions, act_dim),
        "next.reward": np.concatenate([e.rewards for e in eps]),
        "cost": np.concatenate([e.costs for e in eps]),
        "violation": np.concatenate([e.violations for e in eps]).astype(np.int64),
        "episode_index": ep_index,
    })


def run(episodes: int = 100, length: int = 1000, obs_dim: int = 40, act_dim: int = 2,
        repeats: int = 3, workdir: str | Path | None = None) -> BenchResult:
    eps = synthetic_episodes(episodes, length, obs_dim, act_dim)
    frames = episodes * length
    base = Path(tempfile.mkdtemp(prefix="corkit-bench-", dir=workdir))
    best = dict(write=np.inf, read=np.inf, ref_write=np.inf, ref_read=np.inf)
    try:
        for r in range(repeats):
            root = base / f"run{r}"
            t0 = time.perf_counter()
            with open_catalog(root).writer("bench", env_id="bench", obs_dim=obs_dim, act_dim=act_dim,
                                           fps=50) as w:
                for ep in eps:
                    w.add_episode(ep)
            best["write"] = min(best["write"], time.perf_counter() - t0)

            t0 = time.perf_counter()
            states = load("bench", root).states()
            best["read"] = min(best["read"], time.perf_counter() - t0)
            assert states.shape == (frames, obs_dim) and states.dtype == np.float32

            t0 = time.perf_counter()
            table = _reference_table(eps, obs_dim, act_dim)
            pq.write_table(table, base / f"ref{r}.parquet", compression=fmt.COMPRESSION)
            best["ref_write"] = min(best["ref_write"], time.perf_counter() - t0)

            t0 = time.perf_counter()
            col = pq.read_table(base / f"ref{r}.parquet", columns=["observation.state"]).column(0)
            ref_states = fmt.column_to_numpy(col, obs_dim)
            best["ref_read"] = min(best["ref_read"], time.perf_counter() - t0)
            assert np.array_equal(ref_states, states)
    finally:
        shutil.rmtree(base, ignore_errors=True)
    return BenchResult(frames, best["write"], best["read"], best["ref_write"], best["ref_read"])
