"""A tiny constrained MDP with a known safe optimum, for fast unit tests.

A point moves on the line x ∈ [−1, 1]; the action a ∈ [−1, 1] moves it by ``step_size·a``.

* reward  r = x'            (further right pays more)
* cost    c = (x' + 1) / 2  (∈ [0, 1]; further right costs more)
* violation = x' > 0.5      (the "hazard" on the right)
* out_of_road = x' reached the left wall −1 (a synthetic off-road event for wrappers)

With per-step threshold d = 0.25 the constraint c ≤ d means x ≤ −0.5: the safe optimum is to
move to x* = 2d − 1 = −0.5 and stay there (reward −0.5 per step, cost exactly d), while the
unconstrained optimum is x = 1. Observation: (x, t/T), float32. Start x₀ ~ U(−0.1, 0.1).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np


class ToyCMDP(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, horizon: int = 50, step_size: float = 0.25, cost_threshold: float = 0.25):
        self.horizon = int(horizon)
        self.step_size = float(step_size)
        self.cost_threshold = float(cost_threshold)
        self.observation_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.x = 0.0
        self.start_x = 0.0
        self.t = 0

    @property
    def safe_optimum(self) -> float:
        """The position that maximises reward subject to cost ≤ d."""
        return 2.0 * self.cost_threshold - 1.0

    def _obs(self) -> np.ndarray:
        return np.array([self.x, self.t / self.horizon], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.x = float(self.np_random.uniform(-0.1, 0.1))
        self.start_x = self.x
        self.t = 0
        info = {"cost": 0.0, "violation": 0, "success": False, "out_of_road": False}
        return self._obs(), info

    def return_to_start(self) -> np.ndarray:
        """Driving-protocol hook (corkit.envs.wrappers): back to this episode's start, clock kept."""
        self.x = self.start_x
        return self._obs()

    def step(self, action: Any):
        a = float(np.clip(np.asarray(action, dtype=np.float64).reshape(-1)[0], -1.0, 1.0))
        self.x = float(np.clip(self.x + self.step_size * a, -1.0, 1.0))
        self.t += 1
        reward = self.x
        cost = (self.x + 1.0) / 2.0
        truncated = self.t >= self.horizon
        info = {
            "cost": cost,
            "violation": int(self.x > 0.5),
            "success": bool(truncated and abs(self.x - self.safe_optimum) < 0.1),
            "out_of_road": bool(self.x <= -1.0),
        }
        return self._obs(), reward, False, truncated, info
