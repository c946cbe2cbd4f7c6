"""Small expert sources and stores for the store tests (generated, never downloaded)."""

from __future__ import annotations

import numpy as np

from corkit.store import array_source, write_store


def episodes(rng, n, dim, act_dim=2, shift=0.0, length=(5, 40)):
    """n episodes of random states around ``shift`` with varied metadata."""
    out = []
    for i in range(n):
        L = int(rng.integers(*length))
        out.append((rng.normal(shift, 1.0, (L, dim)), rng.normal(0, 1, (L, act_dim)),
                    {"return": float(10 * i), "cost": float(i % 4), "violations": i % 3,
                     "success": i % 2 == 0}))
    return out


def sources(seed=0, dim=4, n_reward=8, n_safe=6, env_id="toy-cmdp"):
    rng = np.random.default_rng(seed)
    r = array_source("reward-demos@v1", episodes(rng, n_reward, dim, shift=0.6), env_id=env_id,
                     kind="reward")
    s = array_source("safe-demos@v1", episodes(rng, n_safe, dim, shift=-0.6), env_id=env_id,
                     kind="safe")
    return r, s


def build(tmp_path, name="st", seed=0, **kw):
    r, s = sources(seed, **{k: kw.pop(k) for k in list(kw) if k in ("dim", "n_reward", "n_safe")})
    return write_store(tmp_path / name, [r], [s], **kw), r, s


def kept_rows(source, keep):
    """States and actions of the kept episodes of an array source, concatenated in order."""
    eps = list(source.batches())
    ids = np.concatenate([e for e, _, _ in eps])
    S = np.concatenate([s for _, s, _ in eps])
    A = np.concatenate([a for _, _, a in eps])
    mask = np.isin(ids, np.flatnonzero(keep))
    return S[mask], A[mask]


def make_dataset(root, name, *, shift, n=6, length=30, dim=3, act_dim=2, env_id="toy-cmdp",
                 expert="reward_expert", seed=0, nan_episode=None):
    """Write NAME@v1 with corkit.datasets (rewards i per step, cost i % 2 per step, success on even i)."""
    from corkit.datasets import open_catalog
    from corkit.datasets.lerobot import Episode

    rng = np.random.default_rng(seed)
    with open_catalog(root).writer(name, env_id=env_id, obs_dim=dim, act_dim=act_dim, fps=10) as w:
        for i in range(n):
            states = rng.normal(shift, 1.0, (length, dim)).astype(np.float32)
            w.add_episode(Episode(
                states=states, actions=rng.normal(0, 1, (length, act_dim)).astype(np.float32),
                rewards=np.full(length, float(i), np.float32), costs=np.full(length, float(i % 2), np.float32),
                violations=np.zeros(length, np.int64), final_state=np.zeros(dim, np.float32),
                terminated=False, truncated=True, success=i % 2 == 0, expert=expert, env_id=env_id))
    return f"{name}@v1"
