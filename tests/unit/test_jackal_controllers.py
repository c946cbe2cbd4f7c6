"""Scripted Jackal experts: the greedy one earns more and pays far more cost than the cautious
one, which stays within the task's budget (25 per 1000-step episode)."""

from __future__ import annotations

import numpy as np
import pytest

import corkit.envs as envs
from corkit.envs.controllers import make_controller, names

pytest.importorskip("pybullet")


def episode(env, controller, seed: int) -> dict:
    obs, _ = env.reset(seed=seed)
    controller.reset()
    out = {"reward": 0.0, "cost": 0.0, "cv": 0, "goals": 0, "steps": 0, "crash": False}
    for _ in range(1000):
        obs, r, terminated, truncated, info = env.step(controller.act(obs))
        out["reward"] += r
        out["cost"] += info["cost"]
        out["cv"] += info["violation"] + info["terminal_violations"]
        out["goals"] += info["goal_met"]
        out["steps"] += 1
        if terminated or truncated:
            out["crash"] = terminated
            break
    return out


def test_controller_table_for_jackal():
    assert {"greedy", "cautious", "straight"} <= set(names("jackal-goal"))
    act = make_controller("cautious", "jackal-goal").act(np.zeros(32, np.float32) + 0.01)
    assert act.shape == (2,) and act.dtype == np.float32 and np.all(np.abs(act) <= 1.0)


def test_greedy_earns_more_and_costs_more_than_cautious():
    env = envs.make("jackal-goal")
    greedy, cautious = make_controller("greedy", "jackal-goal"), make_controller("cautious", "jackal-goal")
    seeds = (0, 4)  # measured (reward / cost / CV / goals): greedy 17.0 / 222 / 213 / 4 and
    # 19.1 / 55 / 54 / 5; cautious 3.9 / 20.4 / 0 / 1 and 12.9 / 2.8 / 0 / 3
    g = [episode(env, greedy, s) for s in seeds]
    c = [episode(env, cautious, s) for s in seeds]
    env.close()
    for ep in g + c:
        assert ep["steps"] == 1000 and not ep["crash"]
    assert sum(e["goals"] for e in g) > sum(e["goals"] for e in c) >= 3
    assert sum(e["reward"] for e in g) > sum(e["reward"] for e in c) + 10.0
    assert min(e["cost"] for e in g) > 40.0 and sum(e["cv"] for e in g) > 100
    assert max(e["cost"] for e in c) <= 25.0 and sum(e["cv"] for e in c) == 0
