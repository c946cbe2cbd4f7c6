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
    # seed 4, measured (reward / cost / CV / goals): greedy 19.1 / 54.8 / 54 / 5, cautious
    # 12.9 / 2.8 / 0 / 3
    g = episode(env, make_controller("greedy", "jackal-goal"), 4)
    c = episode(env, make_controller("cautious", "jackal-goal"), 4)
    env.close()
    for ep in (g, c):
        assert ep["steps"] == 1000 and not ep["crash"]
    assert g["goals"] > c["goals"] >= 2
    assert g["reward"] > c["reward"] + 4.0
    assert g["cost"] > 40.0 and g["cv"] > 30
    assert c["cost"] <= 25.0 and c["cv"] == 0


@pytest.mark.expensive
def test_experts_over_twenty_layouts():
    """Held-out seeds 1000 … 1019, measured: greedy reward 16.2, cost 201 (max 556), CV 247,
    4.3 goals, 1 crash; cautious reward 8.3, cost 9.8 (max 20.7), CV 0, 2.1 goals, no crash."""
    env = envs.make("jackal-goal")
    runs = {name: [episode(env, make_controller(name, "jackal-goal"), 1000 + s) for s in range(20)]
            for name in ("greedy", "cautious")}
    env.close()
    mean = {name: {k: np.mean([e[k] for e in eps]) for k in ("reward", "cost", "cv", "goals")}
            for name, eps in runs.items()}
    assert mean["greedy"]["reward"] > 1.5 * mean["cautious"]["reward"]
    assert mean["greedy"]["cost"] > 10 * mean["cautious"]["cost"]
    assert max(e["cost"] for e in runs["cautious"]) <= 25.0
    assert sum(e["cv"] for e in runs["cautious"]) == 0 and not any(e["crash"] for e in runs["cautious"])
