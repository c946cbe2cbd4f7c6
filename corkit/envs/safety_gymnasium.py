"""The Safety-Gymnasium step API for corkit's tasks, for OmniSafe, SafePO and friends.

Safety-Gymnasium's envs return six values from ``step`` — ``obs, reward, cost, terminated,
truncated, info`` — and the safe-RL libraries written against it (OmniSafe, SafePO) call
``safety_gymnasium.make(id, autoreset=False)`` for one env and ``safety_gymnasium.vector.make(id,
num_envs)`` for several. This module is a drop-in for those two calls on corkit's tasks
(the native MuJoCo Safety Gym tasks, ≈ 70× faster than Safety-Gymnasium, with the original
dynamics; Safety-Gymnasium itself no longer installs on Python 3.11)::

    from corkit.envs import safety_gymnasium as sg

    env = sg.make("corkit/PointGoal1-v0")          # or the corkit id "point-goal1"
    obs, info = env.reset(seed=0)
    obs, reward, cost, terminated, truncated, info = env.step(env.action_space.sample())
    env.spec.max_episode_steps                      # 1000, where OmniSafe reads the episode length

    vec = sg.make_vec("corkit/PointGoal1-v0", num_envs=4)   # like safety_gymnasium.vector.make
    obs, rewards, costs, terminated, truncated, infos = vec.step(vec.action_space.sample())

Semantics, as Safety-Gymnasium's:

* ``cost`` is the task's ``info["cost"]`` (the SafeEnv cost, a float ≥ 0), which stays in
  ``info`` with ``violation`` and ``success``;
* :func:`make` returns the env ``gymnasium.make`` builds (``TimeLimit`` at the task's length,
  the ``PassiveEnvChecker``), so ``env.spec`` is set; with ``autoreset=True`` an episode that
  ends is reset in the same ``step``: the returned observation is the new episode's first,
  and the last one and its info are ``info["final_observation"]`` / ``info["final_info"]``;
* :func:`make_vec` steps its envs in turn (like ``SafetySyncVectorEnv``) with that same-step
  reset; ``infos`` is batched the Gymnasium 0.28 way that code written for Safety-Gymnasium
  indexes: ``infos[key]`` an array over envs with its mask ``infos["_" + key]``, and
  ``infos["final_observation"]`` an object array holding ``None`` for envs that did not end.

FSRL and other libraries that read the cost from ``info["cost"]`` of Gymnasium's five values
need no wrapper: ``gymnasium.make("corkit/PointGoal1-v0")`` is already that.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector.utils import batch_space

from corkit.envs.gym_ids import gym_id
from corkit.errors import UnknownIdError


def _gymnasium_id(env_id: str) -> str:
    gid = env_id if env_id in gym.registry else gym_id(env_id)
    if gid not in gym.registry or not gid.startswith("corkit/"):
        raise UnknownIdError(f"unknown task '{env_id}': give a corkit task id (point-goal1) or its "
                             f"Gymnasium id (corkit/PointGoal1-v0)")
    return gid


class SafetyGymnasiumStep(gym.Wrapper):
    """``step`` → ``obs, reward, cost, terminated, truncated, info`` (cost = ``info["cost"]``)."""

    def __init__(self, env: gym.Env, autoreset: bool = False):
        super().__init__(env)
        self.autoreset = bool(autoreset)

    def step(self, action: Any):  # type: ignore[override]  # six values, as Safety-Gymnasium's
        obs, reward, terminated, truncated, info = self.env.step(action)
        cost = float(info["cost"])
        if self.autoreset and (terminated or truncated):
            final_obs, final_info = obs, info
            obs, info = self.env.reset()
            info = {**info, "final_observation": final_obs, "final_info": final_info}
        return obs, reward, cost, terminated, truncated, info


def make(env_id: str, autoreset: bool = False, **kwargs: Any) -> SafetyGymnasiumStep:
    """One task with the six-value step (``safety_gymnasium.make``); ``kwargs`` go to the task."""
    return SafetyGymnasiumStep(gym.make(_gymnasium_id(env_id), **kwargs), autoreset=autoreset)


def _add_info(infos: dict[str, Any], info: dict[str, Any], i: int, n: int) -> dict[str, Any]:
    """Gymnasium 0.28's batching of one env's info into ``infos`` (values + ``_key`` masks)."""
    for key, value in info.items():
        if key not in infos:
            if isinstance(value, (bool, np.bool_)):
                infos[key] = np.zeros(n, dtype=bool)
            elif isinstance(value, (int, np.integer)):
                infos[key] = np.zeros(n, dtype=np.int64)
            elif isinstance(value, (float, np.floating)):
                infos[key] = np.zeros(n, dtype=np.float64)
            else:
                infos[key] = np.full(n, None, dtype=object)
            infos["_" + key] = np.zeros(n, dtype=bool)
        infos[key][i] = value
        infos["_" + key][i] = True
    return infos


class SafetySyncVectorEnv:
    """``num_envs`` copies of a task stepped in turn, six values batched (see the module doc)."""

    def __init__(self, env_id: str, num_envs: int, **kwargs: Any):
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be at least 1 (got {num_envs})")
        # Gymnasium's passive checker on the first copy only, as safety_gymnasium.vector.make does
        self.envs = [make(env_id, autoreset=False, disable_env_checker=i > 0, **kwargs)
                     for i in range(int(num_envs))]
        self.num_envs = len(self.envs)
        first = self.envs[0]
        self.spec = first.spec
        self.metadata = first.metadata
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        """Seeds ``seed + i`` for env ``i`` (or one seed per env in a list), as Gymnasium's."""
        seeds = seed if isinstance(seed, list) else (
            [None] * self.num_envs if seed is None else [seed + i for i in range(self.num_envs)])
        obs, infos = [], {}
        for i, (env, s) in enumerate(zip(self.envs, seeds, strict=True)):
            o, info = env.reset(seed=s, options=options)
            obs.append(o)
            infos = _add_info(infos, info, i, self.num_envs)
        return np.stack(obs), infos

    def step(self, actions: np.ndarray):
        n = self.num_envs
        obs = []
        rewards, costs = np.zeros(n), np.zeros(n)
        terminated, truncated = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        infos: dict[str, Any] = {}
        for i, (env, action) in enumerate(zip(self.envs, actions, strict=True)):
            o, rewards[i], costs[i], terminated[i], truncated[i], info = env.step(action)
            if terminated[i] or truncated[i]:  # same-step reset, as SafetySyncVectorEnv
                final_obs, final_info = o, info
                o, info = env.reset()
                info = {**info, "final_observation": final_obs, "final_info": final_info}
            obs.append(o)
            infos = _add_info(infos, info, i, n)
        return np.stack(obs), rewards, costs, terminated, truncated, infos

    def close(self) -> None:
        for env in self.envs:
            env.close()


def make_vec(env_id: str, num_envs: int = 1, **kwargs: Any) -> SafetySyncVectorEnv:
    """Several copies with batched six-value steps (``safety_gymnasium.vector.make``)."""
    return SafetySyncVectorEnv(env_id, num_envs, **kwargs)
