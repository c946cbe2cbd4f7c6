"""The trainer's vector env: gymnasium's ``SyncVectorEnv`` (same-step autoreset) without the
per-step merging of every info key.

``SyncVectorEnv.step`` merges each env's whole info dict into batched arrays and masks, one
``_add_info`` call per env and step, and deep-copies the stacked observations; on point-goal1
at 4 envs that is 10–15 µs of a 45 µs env step (docs/scale.md). The collector reads three
numeric keys, so this steps the same envs in the same order, resets an env in the step its
episode ends exactly as ``AutoresetMode.SAME_STEP`` does, and batches only ``info_keys``:
observations, rewards, flags, ``final_obs`` and the listed keys (in ``infos`` and
``infos["final_info"]``, each with its ``_key`` mask) equal ``SyncVectorEnv``'s
(tests/unit/test_vector_env.py).
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

INFO_KEYS = ("cost", "violation", "terminal_violations")


def _batch_infos(infos: Sequence[dict], keys: Sequence[str], n: int) -> dict[str, np.ndarray]:
    """``{key: values, _key: mask}`` for each key present in some env's info (0 where absent)."""
    out: dict[str, np.ndarray] = {}
    for key in keys:
        present = [i for i, info in enumerate(infos) if info is not None and key in info]
        if not present:
            continue
        values, mask = np.zeros(n), np.zeros(n, dtype=bool)
        for i in present:
            values[i] = infos[i][key]
            mask[i] = True
        out[key], out["_" + key] = values, mask
    return out


class SameStepVectorEnv(VectorEnv):
    def __init__(self, env_fns: Sequence[Callable[[], gym.Env]], info_keys: Sequence[str] = INFO_KEYS):
        self.envs = [fn() for fn in env_fns]
        self.num_envs = len(self.envs)
        self.info_keys = tuple(info_keys)
        first = self.envs[0]
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.metadata = {**first.metadata, "autoreset_mode": AutoresetMode.SAME_STEP}
        self._obs_shape = (self.num_envs, *self.single_observation_space.shape)
        self._obs_dtype = self.single_observation_space.dtype

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        seeds = seed if isinstance(seed, list) else (
            [None] * self.num_envs if seed is None else [seed + i for i in range(self.num_envs)])
        obs, infos = np.empty(self._obs_shape, self._obs_dtype), []
        for i, (env, s) in enumerate(zip(self.envs, seeds, strict=True)):
            obs[i], info = env.reset(seed=s, options=options)
            infos.append(info)
        return obs, _batch_infos(infos, self.info_keys, self.num_envs)

    def step(self, actions: np.ndarray):
        n = self.num_envs
        obs = np.empty(self._obs_shape, self._obs_dtype)
        rewards = np.zeros(n)
        terminated, truncated = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        infos: list[dict | None] = [None] * n
        finals: list[dict | None] = [None] * n
        final_obs = None
        for i, env in enumerate(self.envs):
            o, rewards[i], terminated[i], truncated[i], info = env.step(actions[i])
            if terminated[i] or truncated[i]:
                if final_obs is None:
                    final_obs = np.full(n, None, dtype=object)
                final_obs[i], finals[i] = o, info
                o, info = env.reset()  # the reset's info replaces the step's, as in SyncVectorEnv
            obs[i], infos[i] = o, info
        batched = _batch_infos(infos, self.info_keys, n)
        if final_obs is not None:
            done = np.logical_or(terminated, truncated)
            batched["final_obs"], batched["_final_obs"] = final_obs, done
            batched["final_info"], batched["_final_info"] = _batch_infos(finals, self.info_keys, n), done
        return obs, rewards, terminated, truncated, batched

    def close_extras(self, **kwargs: Any) -> None:
        for env in self.envs:
            env.close()
