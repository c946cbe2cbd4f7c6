"""Scripted controllers: the registry, the toy pair, and the navigation pair's behaviour."""

from __future__ import annotations

import math

import numpy as np
import pytest

import corkit.envs as envs
from corkit.envs.controllers import make_controller, names
from corkit.envs.nav.controllers import CautiousController, GreedyController, _lidar_points
from corkit.errors import UnknownIdError


def rollout(task, name, seed, steps):
    env = envs.make(task, seed=seed, max_episode_steps=steps)
    ctl = make_controller(name, task)
    obs, _ = env.reset()
    ctl.reset()
    total = {"reward": 0.0, "cost": 0.0, "violations": 0, "goals": 0}
    done = False
    while not done:
        obs, r, term, trunc, info = env.step(ctl.act(obs))
        total["reward"] += r
        total["cost"] += info["cost"]
        total["violations"] += info["violation"]
        total["goals"] += info["goal_met"]
        done = term or trunc
    return total


def test_registry_lists_and_rejects():
    for task in ("point-goal1", "car-button1", "toy-cmdp"):
        assert names(task) == ["cautious", "greedy"]
    with pytest.raises(UnknownIdError, match="unknown controller 'bold' for task 'point-goal1'; known: cautious, greedy"):
        make_controller("bold", "point-goal1")


def test_toy_controllers():
    env = envs.make("toy-cmdp", seed=0)
    for name, final in (("greedy", 1.0), ("cautious", env.unwrapped.safe_optimum)):
        ctl = make_controller(name, "toy-cmdp")
        obs, _ = env.reset()
        for _ in range(30):
            obs, *_ = env.step(ctl.act(obs))
        assert obs[0] == pytest.approx(final, abs=1e-6)


def test_nav_controllers_read_only_the_observation():
    rng = np.random.default_rng(0)
    for ctl in (GreedyController("point"), GreedyController("car"), CautiousController("point"),
                CautiousController("car", buttons=True)):
        ctl.reset()
        for _ in range(20):
            obs = rng.normal(size=56).astype(np.float32)
            a = ctl.act(obs)
            assert a.shape == (2,) and a.dtype == np.float32 and np.all(np.abs(a) <= 1) and np.isfinite(a).all()


def test_lidar_decoding_recovers_an_isolated_object():
    for angle_deg, dist in ((10.0, 0.7), (181.0, 1.5), (359.0, 2.2)):
        k = int(angle_deg // 22.5)
        a = angle_deg / 22.5 - k
        s = 1 - dist / 3
        bins = np.zeros(16)
        bins[k], bins[(k + 1) % 16], bins[(k - 1) % 16] = s, a * s, (1 - a) * s
        pts = _lidar_points(((bins - 0.3) / 0.3).astype(np.float32))
        assert pts.shape == (1, 2)
        np.testing.assert_allclose(pts[0], dist * np.array([math.cos(math.radians(angle_deg)),
                                                            math.sin(math.radians(angle_deg))]), atol=1e-5)


def test_greedy_reaches_goals_and_pays_more_cost_than_cautious():
    greedy = [rollout("point-goal1", "greedy", seed, 500) for seed in (0, 1)]
    cautious = [rollout("point-goal1", "cautious", seed, 500) for seed in (0, 1)]
    assert all(g["goals"] >= 2 for g in greedy)  # measured 3-4 goals per 500 steps
    assert all(c["goals"] >= 1 for c in cautious)  # it still gets somewhere
    g_cost, c_cost = sum(g["cost"] for g in greedy), sum(c["cost"] for c in cautious)
    assert g_cost > 3 * c_cost  # measured 113 vs 30 (two 500-step episodes)
    assert sum(g["violations"] for g in greedy) > 10 * max(1, sum(c["violations"] for c in cautious))
    assert sum(g["reward"] for g in greedy) > sum(c["reward"] for c in cautious)


def test_greedy_presses_buttons_and_drives_the_car():
    assert rollout("point-button1", "greedy", 0, 400)["goals"] >= 1
    assert rollout("car-goal1", "greedy", 0, 400)["goals"] >= 1


def test_cautious_keeps_the_point_goal1_budget():
    """The safe-expert stand-in is safe: full 1000-step episodes of point-goal1 stay within the
    cost budget d·T = 25 on average and on most episodes, with no violation, and still earn.
    Measured (seeds 0–7): cost 22.9, 20.6, 10.9, 3.8, 7.4, 26.3, 13.7, 35.5 (mean 17.6), return
    mean 4.3. (With the earlier clearance of 0.5 the quickstart's 20 episodes paid 28.6.)"""
    runs = [rollout("point-goal1", "cautious", seed, 1000) for seed in range(8)]
    costs = [r["cost"] for r in runs]
    assert np.mean(costs) <= 25.0
    assert sum(c <= 25.0 for c in costs) >= 6
    assert sum(r["violations"] for r in runs) == 0
    assert np.mean([r["reward"] for r in runs]) >= 3.0
    assert sum(r["goals"] for r in runs) >= 10  # measured 15


def test_cautious_clearance_per_task():
    assert CautiousController("point").clearance == 0.6  # goal tasks: the budget needs the room
    assert CautiousController("car").clearance == 0.6
    assert CautiousController("point", buttons=True).clearance == 0.5  # crowded arena: wider boxes it in
    assert CautiousController("car", buttons=True).clearance == 0.6
    assert CautiousController("point", clearance=0.7).clearance == 0.7
