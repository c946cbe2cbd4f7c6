"""Random-action rollouts: the numbers ``corkit envs check`` prints."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from corkit.envs.registry import make

_REPORT_EVERY = 250  # steps between progress callbacks


@dataclass
class RolloutStats:
    env_id: str
    obs_dim: int
    act_dim: int
    episodes: int
    steps: int
    seconds: float
    returns: list[float] = field(default_factory=list)
    costs: list[float] = field(default_factory=list)
    violations: list[int] = field(default_factory=list)
    successes: list[int] = field(default_factory=list)

    @property
    def steps_per_second(self) -> float:
        return self.steps / max(self.seconds, 1e-9)

    def summary(self) -> dict[str, float]:
        return {
            "episodes": self.episodes,
            "steps": self.steps,
            "steps_per_s": self.steps_per_second,
            "reward_mean": float(np.mean(self.returns)),
            "cost_mean": float(np.mean(self.costs)),
            "violations_mean": float(np.mean(self.violations)),
            "success_mean": float(np.mean(self.successes)),
        }


def random_rollouts(
    env_id: str,
    episodes: int = 3,
    seed: int = 0,
    on_step: Callable[[int], None] | None = None,
    on_episode: Callable[[float, float, int], None] | None = None,
    **overrides,
) -> RolloutStats:
    """Run ``episodes`` episodes with uniformly random actions, timing resets and steps."""
    env = make(env_id, seed=seed, **overrides)
    stats = RolloutStats(env_id, int(np.prod(env.observation_space.shape)),
                         int(np.prod(env.action_space.shape)), episodes, 0, 0.0)
    start = time.perf_counter()
    for _ in range(episodes):
        env.reset()
        ret = cost = 0.0
        viol = succ = 0
        done = False
        pending = 0
        while not done:
            _, r, term, trunc, info = env.step(env.action_space.sample())
            ret += float(r)
            cost += float(info["cost"])
            viol += int(info["violation"])
            succ += int(bool(info["success"]))
            stats.steps += 1
            pending += 1
            done = term or trunc
            if on_step is not None and (pending == _REPORT_EVERY or done):
                on_step(pending)  # batched: a progress-bar update costs more than a step
                pending = 0
        stats.returns.append(ret)
        stats.costs.append(cost)
        stats.violations.append(viol)
        stats.successes.append(succ)
        if on_episode is not None:
            on_episode(ret, cost, viol)
    stats.seconds = time.perf_counter() - start
    env.close()
    return stats
