"""The driving protocol on toy-cmdp: off road → back to the start, the step count goes on."""

import math

import gymnasium as gym
import numpy as np
import pytest

from corkit import envs
from corkit.envs.registry import EnvSpec
from corkit.envs.toy import ToyCMDP
from corkit.envs.wrappers import ReturnToStartOnOffRoad
from corkit.errors import CorkitError
from corkit.envs import episode_seed
from corkit.evaluate import evaluate_policy

LEFT = np.array([-1.0], dtype=np.float32)


def steps_to_wall(x0: float, step_size: float = 0.25) -> int:
    """Steps of full left thrust from x0 until x reaches the left wall −1."""
    return math.ceil((x0 + 1.0) / step_size - 1e-9)


def test_off_road_returns_to_start_and_clock_continues():
    env = ReturnToStartOnOffRoad(envs.make("toy-cmdp"))
    obs, info = env.reset(seed=11)
    x0 = float(obs[0])
    k = steps_to_wall(x0)
    assert info["off_road_events"] == 0 and k in (4, 5)
    events, length, done = 0, 0, False
    while not done:
        obs, r, term, trunc, info = env.step(LEFT)
        length += 1
        done = term or trunc
        if length % k == 0:  # the k-th push reaches the wall
            events += 1
            assert info["out_of_road"] and info["returned_to_start"]
            assert r == -1.0  # the off-road step keeps its reward (x' = −1) …
            assert obs[0] == pytest.approx(x0)  # … but the agent is back at the start
        else:
            assert not info["returned_to_start"] and obs[0] > -1.0
        assert obs[1] == pytest.approx(length / 50)  # the episode clock never restarts
        assert info["off_road_events"] == events and info["episode_step"] == length
    assert length == 50 and trunc and not term
    assert events == 50 // k and env.off_road_events == events
    env.reset(seed=12)
    assert env.off_road_events == 0 and env.episode_step == 0


def test_without_the_wrapper_the_agent_stays_at_the_wall():
    env = envs.make("toy-cmdp")
    env.reset(seed=11)
    flags = [env.step(LEFT)[-1]["out_of_road"] for _ in range(50)]
    k = flags.index(True) + 1
    assert all(flags[k - 1:])  # stuck off road for the rest of the episode


def test_terminal_off_road_step_is_continued():
    class EndsOffRoad(gym.Wrapper):  # an env that would end the episode when leaving the road
        def step(self, action):
            obs, r, term, trunc, info = self.env.step(action)
            return obs, r, term or info["out_of_road"], trunc, info

    env = ReturnToStartOnOffRoad(EndsOffRoad(ToyCMDP()))
    env.reset(seed=0)
    ends = [env.step(LEFT)[2] for _ in range(20)]
    assert not any(ends) and env.off_road_events >= 4


def test_env_without_hook_is_refused():
    class NoHook(ToyCMDP):
        return_to_start = None

    with pytest.raises(CorkitError, match="no return_to_start\\(\\) hook"):
        ReturnToStartOnOffRoad(NoHook())


def test_evaluation_counts_off_road_events(monkeypatch):
    monkeypatch.setitem(envs.registry._REGISTRY, "toy-driving", EnvSpec(
        "toy-driving", lambda **kw: ReturnToStartOnOffRoad(ToyCMDP(**kw)), 2, 1, 0.25, 50, "test", "toy"))

    class Left:
        env_id, obs_dim, act_dim, policy_id, content_hash = "toy-driving", 2, 1, "left", "-"

        def act(self, obs, deterministic=True):
            return np.full((len(obs), 1), -1.0, np.float32)

    res = evaluate_policy(Left(), "toy-driving", episodes=4, seed=9, num_envs=2)
    for ep in res.rows:
        x0 = float(ToyCMDP().reset(seed=episode_seed(9, ep.episode))[0][0])
        assert ep.length == 50 and ep.out_of_road == 50 // steps_to_wall(x0)
    assert res.summary["out_of_road"]["mean"] == np.mean([e.out_of_road for e in res.rows])
