"""Env wrappers shared by tasks.

:class:`ReturnToStartOnOffRoad` is the driving protocol of the paper (§V-C): when the vehicle
leaves the road it is put back at the episode's start while the episode's step count goes on,
so every episode lasts the task's full length and an off-road event costs time, not the episode.

The wrapper is generic: it watches an info flag (``out_of_road`` by default, as the SafeEnv
contract names it) and, when the flag is set, calls the base env's documented hook

    ``env.unwrapped.return_to_start() -> observation``

which must move the agent back to the state it had right after the last ``reset`` *without*
touching the episode clock (step counter, truncation), and return the new observation. A task
that supports the protocol implements the hook (``corkit.envs.toy.ToyCMDP`` does; driving
adapters will). Re-resetting the inner env instead would restart its clock and draw a new start,
which is why the hook is required rather than emulated.

Semantics of an off-road step under the wrapper: its reward, cost and info are those the env
reported for the step (``info["out_of_road"]`` stays true, so evaluation counts the event once);
the returned observation is the start observation; ``terminated`` is cleared, because leaving
the road no longer ends the episode; ``info`` gains ``returned_to_start`` (this step) and
``off_road_events`` (running count in this episode) and ``episode_step``. Wrap the base env
directly (the hook's observation bypasses any observation wrapper below this one).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from corkit.errors import CorkitError


class ReturnToStartOnOffRoad(gym.Wrapper):
    """On ``info[flag]`` return to the episode's start; the step count continues (paper §V-C)."""

    def __init__(self, env: gym.Env, flag: str = "out_of_road"):
        super().__init__(env)
        if not callable(getattr(env.unwrapped, "return_to_start", None)):
            name = getattr(env, "spec_id", type(env.unwrapped).__name__)
            raise CorkitError(f"task '{name}' has no return_to_start() hook, which the driving "
                              f"protocol needs; see corkit.envs.wrappers for the contract")
        self.flag = flag
        self.off_road_events = 0
        self.episode_step = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.off_road_events = 0
        self.episode_step = 0
        return obs, {**info, "returned_to_start": False, "off_road_events": 0, "episode_step": 0}

    def step(self, action: Any):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.episode_step += 1
        returned = bool(info.get(self.flag, False))
        if returned:
            self.off_road_events += 1
            obs = self.env.unwrapped.return_to_start()
            terminated = False  # leaving the road costs time, not the episode
        info = {**info, "returned_to_start": returned, "off_road_events": self.off_road_events,
                "episode_step": self.episode_step}
        return obs, reward, terminated, truncated, info
