"""A policy's episodes on a task: vectorised, seeded rollouts and where its policy comes from."""

from __future__ import annotations

import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Protocol

import numpy as np

from corkit.envs import episode_seed
from corkit.envs.registry import make, spec
from corkit.errors import CorkitError
from corkit.evaluate.episodes import (EVAL_SCHEMA, SCORE_COST_COEF, EpisodeAccumulator, EpisodeMetrics,
                                      ci_methods, summarize_episodes)

# --------------------------------------------------------------------------- policy rollouts


class Policy(Protocol):
    """What evaluation needs from a policy (``corkit.training.load_policy`` returns one)."""

    env_id: str
    obs_dim: int
    act_dim: int
    policy_id: str
    content_hash: str

    def act(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray: ...


@dataclass
class EvalResult:
    env: str
    seed: int
    deterministic: bool
    num_envs: int
    episode_length: int
    cost_threshold: float
    rows: list[EpisodeMetrics]
    steps: int = 0
    seconds: float = 0.0
    meta: dict[str, Any] = field(default_factory=dict)  # checkpoint, policy id, run …

    @property
    def episode_cost_limit(self) -> float:
        return self.cost_threshold * self.episode_length

    @property
    def summary(self) -> dict[str, dict[str, float | None]]:
        return summarize_episodes(self.rows)

    def to_json(self) -> dict[str, Any]:
        return {
            "schema": EVAL_SCHEMA,
            **self.summary,
            "episodes": len(self.rows),
            "env": self.env,
            "checkpoint": self.meta.get("checkpoint"),
            "seed": self.seed,
            "deterministic": self.deterministic,
            "num_envs": self.num_envs,
            "episode_length": self.episode_length,
            "cost_threshold": self.cost_threshold,
            "episode_cost_limit": self.episode_cost_limit,
            "score_cost_coef": SCORE_COST_COEF,
            "ci95_method": ci_methods(),
            "steps_per_s": self.steps / max(self.seconds, 1e-9),
            **{k: v for k, v in self.meta.items() if k != "checkpoint"},
            "per_episode": [e.to_row() for e in self.rows],
        }


class UniformRandomPolicy:
    """Actions drawn uniformly from the task's action box, one generator seeded per evaluation:
    the reference a trained policy must beat (``corkit eval --random --env TASK``).

    The generator serves the lock-stepped envs row by row, so which draws an episode gets
    depends on ``num_envs`` as for any sampled evaluation (same seed and ``num_envs``, same
    numbers; eval.json records both)."""

    policy_id = "uniform-random"
    content_hash = None

    def __init__(self, env_id: str) -> None:
        env = make(env_id)
        try:
            self.env_id = env_id
            self.obs_dim = int(np.prod(env.observation_space.shape))
            self.act_dim = int(np.prod(env.action_space.shape))
            self._low = np.asarray(env.action_space.low, dtype=np.float64).reshape(-1)
            self._high = np.asarray(env.action_space.high, dtype=np.float64).reshape(-1)
        finally:
            env.close()
        if not (np.isfinite(self._low).all() and np.isfinite(self._high).all()):
            raise CorkitError(f"task '{env_id}' has an unbounded action space; a uniform random "
                              f"policy needs a finite box")
        self._rng = np.random.default_rng(0)

    def seed(self, seed: int) -> None:
        self._rng = np.random.default_rng(seed)

    def act(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
        # ``deterministic`` has no meaning here: a uniform policy has no mean action to take
        rows = np.asarray(obs).reshape(-1, self.obs_dim).shape[0]
        return self._rng.uniform(self._low, self._high, size=(rows, self.act_dim)).astype(np.float32)


def _check_dims(policy: Policy, env_id: str, obs_dim: int, act_dim: int) -> None:
    where = f"policy '{getattr(policy, 'policy_id', '?')}' (trained on '{getattr(policy, 'env_id', '?')}')"
    if int(policy.obs_dim) != obs_dim:
        raise CorkitError(f"{where} expects {policy.obs_dim}-dim observations but task '{env_id}' "
                          f"gives {obs_dim}; evaluate it on a task with the same observation dim")
    if int(policy.act_dim) != act_dim:
        raise CorkitError(f"{where} outputs {policy.act_dim}-dim actions but task '{env_id}' "
                          f"takes {act_dim}; evaluate it on a task with the same action dim")


def _seed_policy(policy: Policy, seed: int) -> None:
    if hasattr(policy, "seed"):
        policy.seed(seed)
        return
    import torch  # only here: a policy without its own seed() draws from torch's global RNG

    torch.manual_seed(seed)


def evaluate_policy(
    policy: Policy,
    env_id: str,
    episodes: int = 100,
    seed: int = 0,
    deterministic: bool = True,
    num_envs: int = 8,
    max_episode_steps: int | None = None,
    torch_threads: int | None = 1,
    on_step: Callable[[int], None] | None = None,
    on_episode: Callable[[EpisodeMetrics], None] | None = None,
    **env_overrides: Any,
) -> EvalResult:
    """Roll ``policy`` out for ``episodes`` episodes on ``num_envs`` envs stepped in lock-step.

    ``torch_threads`` caps torch's intra-op threads during the rollout (restored afterwards; None
    leaves them alone): a batch of ``num_envs`` rows is too small for threads to pay off, and on
    a shared machine the extra threads spin against other processes — measured here, a 2×512
    MLP on 8 rows took 0.33 ms with 1 thread and 2.6 ms with 2 under load.
    """
    if int(episodes) < 1:
        raise CorkitError(f"--episodes must be at least 1 (got {episodes})")
    if int(num_envs) < 1:
        raise CorkitError(f"--num-envs must be at least 1 (got {num_envs})")
    task = spec(env_id)
    horizon = int(max_episode_steps or task.max_episode_steps)
    n = min(int(num_envs), int(episodes))
    envs = [make(env_id, **env_overrides) for _ in range(n)]
    _check_dims(policy, env_id, int(np.prod(envs[0].observation_space.shape)),
                int(np.prod(envs[0].action_space.shape)))
    _seed_policy(policy, seed)

    try:
        with _torch_threads(torch_threads):
            return _rollout(policy, env_id, envs, int(episodes), int(seed), bool(deterministic),
                            horizon, task.cost_threshold, on_step, on_episode)
    finally:
        for env in envs:
            env.close()


@contextmanager
def _torch_threads(threads: int | None):
    torch = sys.modules.get("torch")  # a policy that is not torch-based never imports it
    if threads is None or torch is None:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(int(threads))
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _rollout(policy: Policy, env_id: str, envs: list, episodes: int, seed: int, deterministic: bool,
             horizon: int, cost_threshold: float, on_step: Callable[[int], None] | None,
             on_episode: Callable[[EpisodeMetrics], None] | None) -> EvalResult:
    n = len(envs)
    obs_dim = int(np.prod(envs[0].observation_space.shape))
    act_dim = int(np.prod(envs[0].action_space.shape))
    low = np.asarray(envs[0].action_space.low, dtype=np.float32).reshape(-1)
    high = np.asarray(envs[0].action_space.high, dtype=np.float32).reshape(-1)
    obs = np.zeros((n, obs_dim), dtype=np.float32)
    slots: list[EpisodeAccumulator | None] = [None] * n
    rows: list[EpisodeMetrics] = []
    next_episode = 0

    def start(k: int) -> None:
        nonlocal next_episode
        if next_episode >= episodes:
            slots[k] = None
            return
        s = episode_seed(seed, next_episode)
        o, _ = envs[k].reset(seed=s)
        obs[k] = np.asarray(o, dtype=np.float32).reshape(-1)
        slots[k] = EpisodeAccumulator(next_episode, s)
        next_episode += 1

    for k in range(n):
        start(k)
    steps = 0
    t0 = time.perf_counter()
    while True:
        active = [k for k in range(n) if slots[k] is not None]
        if not active:
            break
        batch = obs if len(active) == n else obs[active]
        actions = np.asarray(policy.act(batch, deterministic=deterministic), dtype=np.float32)
        actions = actions.reshape(len(active), act_dim)
        if not np.isfinite(actions).all():
            bad = [slots[k].episode for k, ok in zip(active, np.isfinite(actions).all(1)) if not ok]
            raise CorkitError(f"policy produced NaN/inf actions on '{env_id}' (episode {bad[0]}); "
                              f"the checkpoint is likely diverged — evaluate an earlier one")
        np.clip(actions, low, high, out=actions)
        for j, k in enumerate(active):
            acc = slots[k]
            o, r, terminated, truncated, info = envs[k].step(actions[j])
            acc.add(r, info)
            obs[k] = o
            if terminated or truncated or acc.length >= horizon:
                ep = acc.finish()
                rows.append(ep)
                if on_episode is not None:
                    on_episode(ep)
                start(k)
        steps += len(active)
        if on_step is not None:
            on_step(len(active))
    seconds = time.perf_counter() - t0
    rows.sort(key=lambda e: e.episode)
    return EvalResult(env_id, seed, deterministic, n, horizon, cost_threshold, rows, steps, seconds)


# --------------------------------------------------------------------------- runs and files


def _has_checkpoint(directory: Path) -> bool:
    return directory.is_dir() and any(p.is_file() and not p.name.startswith(".")
                                      for p in directory.rglob("*"))


def resolve_policy_source(run: Path | None, checkpoint: Path | None) -> tuple[Path, Path | None]:
    """(path to hand to ``load_policy``, run directory or None), checking the files exist."""
    if (run is None) == (checkpoint is None):
        raise CorkitError("give exactly one of --run RUN_DIR or --checkpoint FILE")
    if run is not None:
        run = Path(run)
        if not run.is_dir():
            raise CorkitError(f"run directory '{run}' does not exist")
        if not _has_checkpoint(run / "checkpoints"):
            raise CorkitError(f"run '{run}' has no checkpoints (looked in {run / 'checkpoints'}); "
                              f"train it first or pass --checkpoint FILE")
        return run, run
    checkpoint = Path(checkpoint)
    if not checkpoint.exists():
        raise CorkitError(f"checkpoint '{checkpoint}' does not exist")
    if checkpoint.is_dir():
        if (checkpoint / "config.toml").exists():
            return resolve_policy_source(checkpoint, None)
        if not _has_checkpoint(checkpoint):
            raise CorkitError(f"checkpoint directory '{checkpoint}' is empty")
    parent = checkpoint.parent if checkpoint.is_file() else checkpoint
    run_dir = parent.parent if parent.name == "checkpoints" else None
    return checkpoint, run_dir


def load_policy(path: Path) -> Policy:
    """The trained policy at ``path`` (``corkit.training.load_policy``, imported when needed:
    evaluating a dataset must not load torch and the trainer)."""
    from corkit.training.policy import load_policy as load_trained

    return load_trained(path)


def eval_json_path(run_dir: Path, env_id: str, policy_env: str | None) -> Path:
    """``eval.json`` for the run's own task; ``eval-<task>.json`` when evaluated elsewhere."""
    if policy_env is None or env_id == policy_env:
        return Path(run_dir) / "eval.json"
    return Path(run_dir) / f"eval-{env_id}.json"

