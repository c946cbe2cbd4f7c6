"""``corkit bench eval``: vectorised evaluation throughput against the env's raw speed.

Reference (timed in the same run): one env stepped with uniformly random actions, resets
included, for whole episodes — the speed no evaluation of that task can beat per process.
Measured: :func:`corkit.evaluate.evaluate_policy` with ``num_envs`` envs and a randomly
initialised policy of the trainer (2×512 ReLU Gaussian MLP with observation normaliser, the
paper's navigation size), deterministic actions. The time is split into the policy's batched
forward passes (timed around ``act``), the env steps (the reference's time per step × steps)
and the rest: the Python bookkeeping of evaluation, which should be a small share.

Task: ``point-goal1`` when registered, else ``toy-cmdp``. The load average is reported because
the machine is shared.
"""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass
from typing import Any, Callable

import numpy as np

from corkit.envs.registry import ids, make, spec
from corkit.evaluate import evaluate_policy


@dataclass
class EvalBenchConfig:
    env: str | None = None  # None → point-goal1 if registered, else toy-cmdp
    episodes: int = 8
    num_envs: int = 8
    raw_episodes: int = 4
    hidden: int = 512
    seed: int = 0
    torch_threads: int | None = 1  # evaluation's default; None leaves torch's setting alone


class RandomInitPolicy:
    """The trainer's policy network, freshly initialised (no checkpoint needed)."""

    policy_id = "random-init"
    content_hash = "-"

    def __init__(self, env_id: str, obs_dim: int, act_dim: int, hidden: int, seed: int):
        import torch

        from corkit.algos.nets import GaussianPolicy, ObsNormalizer

        torch.manual_seed(seed)
        self.env_id, self.obs_dim, self.act_dim = env_id, obs_dim, act_dim
        self._net = GaussianPolicy(obs_dim, act_dim, (hidden, hidden)).eval()
        self._norm = ObsNormalizer(obs_dim)
        self._torch = torch
        self.act_seconds = 0.0
        self.calls = 0

    def act(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
        t0 = time.perf_counter()
        with self._torch.no_grad():
            x = self._torch.from_numpy(np.asarray(obs, dtype=np.float32).reshape(-1, self.obs_dim))
            mean, _ = self._net(self._norm(x))
            out = mean.numpy()
        self.act_seconds += time.perf_counter() - t0
        self.calls += 1
        return out


def raw_random_steps(env_id: str, episodes: int, seed: int) -> tuple[int, float]:
    """(steps, seconds) of ``episodes`` whole random-action episodes on one env."""
    env = make(env_id, seed=seed)
    horizon = spec(env_id).max_episode_steps
    steps = 0
    t0 = time.perf_counter()
    for i in range(episodes):
        env.reset(seed=seed + i)
        for _ in range(horizon):
            _, _, terminated, truncated, _ = env.step(env.action_space.sample())
            steps += 1
            if terminated or truncated:
                break
    seconds = time.perf_counter() - t0
    env.close()
    return steps, seconds


def run_eval_bench(cfg: EvalBenchConfig, on_phase: Callable[[str], None] | None = None) -> dict[str, Any]:
    import torch

    env_id = cfg.env or ("point-goal1" if "point-goal1" in ids() else "toy-cmdp")
    s = spec(env_id)
    load_before = os.getloadavg()[0]
    if on_phase:
        on_phase(f"raw random actions on {env_id}")
    raw_steps, raw_s = raw_random_steps(env_id, cfg.raw_episodes, cfg.seed)
    raw_sps = raw_steps / raw_s
    policy = RandomInitPolicy(env_id, s.obs_dim, s.act_dim, cfg.hidden, cfg.seed)
    if on_phase:
        on_phase(f"evaluation: {cfg.episodes} episodes on {cfg.num_envs} envs")
    threads_default = torch.get_num_threads()
    result = evaluate_policy(policy, env_id, cfg.episodes, cfg.seed, True, cfg.num_envs,
                             torch_threads=cfg.torch_threads)
    eval_sps = result.steps / result.seconds
    env_share = min(1.0, (result.steps / raw_sps) / result.seconds)
    policy_share = policy.act_seconds / result.seconds
    return {
        "config": {**asdict(cfg), "env": env_id},
        "env": env_id,
        "episode_length": s.max_episode_steps,
        "raw_steps": raw_steps,
        "raw_seconds": raw_s,
        "raw_steps_per_s": raw_sps,
        "eval_steps": result.steps,
        "eval_seconds": result.seconds,
        "eval_steps_per_s": eval_sps,
        "ratio_eval_vs_raw": eval_sps / raw_sps,
        "policy_calls": policy.calls,
        "policy_share": policy_share,
        "env_share_estimate": env_share,
        "overhead_share_estimate": max(0.0, 1.0 - policy_share - env_share),
        "policy_us_per_env_step": 1e6 * policy.act_seconds / result.steps,
        "torch_threads": cfg.torch_threads or threads_default,
        "load_avg_before": load_before,
        "load_avg_after": os.getloadavg()[0],
        "cpu_count": os.cpu_count(),
    }
