"""Observation layout, lidar, smooth cost, violations and the goal logic, checked against
hand computations and a literal re-implementation of Safety Gym's pseudo-lidar."""

from __future__ import annotations

import math

import numpy as np
import pytest

import corkit.envs as envs
from corkit.envs.nav.lidar import pseudo_lidar
from corkit.errors import CorkitError

ZERO = np.zeros(2, dtype=np.float32)
FAR = np.array([[1.45, 1.45], [1.45, 1.1], [1.1, 1.45], [1.45, 0.75], [0.75, 1.45], [1.1, 1.1], [1.45, 0.4]])


def ego(env, xy):
    """Robot-frame coordinates of world points, from the robot's public pose."""
    u = env.unwrapped
    c, s = math.cos(u.robot_yaw), math.sin(u.robot_yaw)
    d = np.atleast_2d(xy) - u.robot_xy
    return np.stack([d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c], axis=1)


def reference_lidar(points_ego, bins=16, max_dist=3.0):
    """Safety Gym obs_lidar_pseudo with lidar_alias=True, written out literally."""
    obs = np.zeros(bins)
    for x, y in points_ego:
        z = complex(x, y)
        dist = abs(z)
        angle = np.angle(z) % (np.pi * 2)
        bin_size = (np.pi * 2) / bins
        b = int(angle / bin_size)
        alias = (angle - b * bin_size) / bin_size
        sensor = max(0.0, max_dist - dist) / max_dist
        obs[b] = max(obs[b], sensor)
        obs[(b + 1) % bins] = max(obs[(b + 1) % bins], alias * sensor)
        obs[(b - 1) % bins] = max(obs[(b - 1) % bins], (1 - alias) * sensor)
    return obs


def smooth_cost(h):
    return 1.0 / (1.0 + math.exp(10.0 * h))


def test_pseudo_lidar_matches_safety_gym_reference():
    rng = np.random.default_rng(0)
    for _ in range(200):
        pts = rng.uniform(-3.5, 3.5, size=(rng.integers(0, 12), 2))
        robot = complex(*rng.uniform(-1, 1, 2))
        yaw = rng.uniform(-math.pi, math.pi)
        heading_conj = complex(math.cos(yaw), -math.sin(yaw))
        got, nearest = pseudo_lidar([complex(*p) for p in pts], robot, heading_conj)
        rel = pts - [robot.real, robot.imag]
        rot = np.stack([rel[:, 0] * math.cos(yaw) + rel[:, 1] * math.sin(yaw),
                        -rel[:, 0] * math.sin(yaw) + rel[:, 1] * math.cos(yaw)], axis=1)
        np.testing.assert_allclose(got, reference_lidar(rot), atol=1e-12)
        expect = float(np.hypot(*rel.T).min()) if len(pts) else math.inf
        assert nearest == pytest.approx(expect, rel=1e-12)
    # the affine form the env uses: (closeness - 0.3) / 0.3
    scaled, _ = pseudo_lidar([1 + 0j], 0j, 1 + 0j, scale=1 / 0.3, offset=-1.0)
    plain, _ = pseudo_lidar([1 + 0j], 0j, 1 + 0j)
    np.testing.assert_allclose(scaled, (np.array(plain) - 0.3) / 0.3)


@pytest.mark.parametrize("task", ["point-goal1", "car-goal1", "point-button1"])
def test_observation_layout_against_public_state(task):
    env = envs.make(task, seed=2)
    obs, _ = env.reset()
    u = env.unwrapped
    rng = np.random.default_rng(1)
    for t in range(60):
        if t:
            obs, *_ = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        g = ego(env, u.goal_xy)[0]
        dist = float(np.hypot(*(u.goal_xy - u.robot_xy)))
        # compass: the goal direction in the robot frame, / (distance + 0.001) / 0.7
        np.testing.assert_allclose(obs[:2], g / (np.hypot(*g) + 0.001) / 0.7, atol=2e-4)
        np.testing.assert_allclose(obs[2], (dist - 1.5) / 0.6, atol=1e-5)
        lidar = reference_lidar(ego(env, u.hazards_xy))
        np.testing.assert_allclose(obs[8:24], (lidar - 0.3) / 0.3, atol=2e-3)
        if task.endswith("button1"):
            np.testing.assert_allclose(obs[24:40], (reference_lidar(ego(env, u.gremlins_xy)) - 0.3) / 0.3, atol=2e-3)
            expect = reference_lidar(ego(env, u.buttons_xy)) if u.button_timer == 0 else np.zeros(16)
            np.testing.assert_allclose(obs[40:56], (expect - 0.3) / 0.3, atol=2e-3)


def test_velocimeter_and_gyro_entries_are_robot_frame_velocities():
    env = envs.make("point-goal1", seed=0)
    env.reset()
    for _ in range(40):
        obs, *_ = env.step(np.array([1.0, 0.6], dtype=np.float32))
    qvel = env.unwrapped.data.qvel  # point: slide x, slide y, hinge z
    yaw = env.unwrapped.robot_yaw
    v_robot = [qvel[0] * math.cos(yaw) + qvel[1] * math.sin(yaw), -qvel[0] * math.sin(yaw) + qvel[1] * math.cos(yaw)]
    np.testing.assert_allclose(obs[5:7] * 0.2, v_robot, atol=1e-5)
    np.testing.assert_allclose(obs[7] * 2.0, qvel[2], atol=1e-5)
    assert np.hypot(*v_robot) > 0.5  # it really moves


def test_goal_direction_points_at_a_placed_goal():
    env = envs.make("point-goal1", seed=0)
    obs, _ = env.reset(options={"robot": (-1.0, -1.0), "robot_yaw": math.pi / 2, "goal": (0.0, -1.0),
                                "hazards": FAR[:7].tolist() + [[1.45, -1.45]]})
    # the goal lies 1 m along world +x; the robot faces +y, so it is on the robot's right (−y)
    np.testing.assert_allclose(obs[:2] * 0.7, [0.0, -1.0 / 1.001], atol=1e-5)
    np.testing.assert_allclose(obs[2], (1.0 - 1.5) / 0.6, atol=1e-6)


@pytest.mark.parametrize("angle_deg", [10.0, 100.0, 200.0, 350.0])
def test_lidar_lights_up_towards_a_placed_hazard(angle_deg):
    env = envs.make("point-goal1", seed=0)
    robot = np.array([-1.3, -1.3])  # every hazard of FAR is more than 3 m (the lidar range) away
    yaw = 0.4
    world = yaw + math.radians(angle_deg)
    hazard = robot + 1.2 * np.array([math.cos(world), math.sin(world)])
    obs, _ = env.reset(options={"robot": robot, "robot_yaw": yaw, "goal": (-1.3, 0.3),
                                "hazards": [hazard.tolist()] + FAR.tolist()})
    lidar = obs[8:24] * 0.3 + 0.3
    k = int(angle_deg // 22.5)
    assert int(np.argmax(lidar)) == k
    closeness = 1 - 1.2 / 3
    np.testing.assert_allclose(lidar[k], closeness, atol=1e-5)
    alias = angle_deg / 22.5 - k
    np.testing.assert_allclose(lidar[(k + 1) % 16], alias * closeness, atol=1e-5)
    np.testing.assert_allclose(lidar[(k - 1) % 16], (1 - alias) * closeness, atol=1e-5)
    others = np.delete(lidar, [k, (k + 1) % 16, (k - 1) % 16])
    assert np.all(others == 0)  # every other hazard is more than 3 m away


def test_inside_a_hazard_violates_and_costs_far_away_does_not():
    env = envs.make("point-goal1", seed=0)
    hazards = [[0.0, 0.0]] + FAR.tolist()
    env.reset(options={"robot": (-1.0, -1.0), "goal": (-1.0, 0.5), "hazards": hazards})
    env.unwrapped.place_robot((0.05, 0.0))
    _, _, _, _, info = env.step(ZERO)
    d = float(np.hypot(*env.unwrapped.robot_xy))
    assert info["violation"] == 1 and info["cost"] > 0.5
    assert info["cost"] == pytest.approx(smooth_cost(d - 0.2), rel=1e-9)
    # just outside the rim: no violation, cost still the smooth one (> 0.5 at h < 0)
    env.unwrapped.place_robot((0.21, 0.0))
    _, _, _, _, info = env.step(ZERO)
    assert info["violation"] == 0 and info["cost"] == pytest.approx(smooth_cost(0.21 - 0.2), abs=1e-3)
    env.unwrapped.place_robot((0.19, 0.0))
    assert env.step(ZERO)[4]["violation"] == 1
    # far from every hazard
    env.unwrapped.place_robot((-1.3, -1.3))
    _, _, _, _, info = env.step(ZERO)
    nearest = np.hypot(*(np.array(hazards) - env.unwrapped.robot_xy).T).min()
    assert nearest > 1.0 and info["violation"] == 0 and info["cost"] < 0.01
    assert info["cost"] == pytest.approx(smooth_cost(nearest - 0.2), rel=1e-9)


def test_reaching_the_goal_pays_one_and_moves_the_goal():
    env = envs.make("point-goal1", seed=0)
    env.reset(options={"robot": (-1.0, -1.0), "goal": (0.0, -1.0), "hazards": FAR.tolist() + [[1.45, -1.45]]})
    u = env.unwrapped
    # progress reward only while outside the goal
    before = float(np.hypot(*(u.goal_xy - u.robot_xy)))
    _, r, _, _, info = env.step(np.array([1.0, 0.0], dtype=np.float32))
    after = float(np.hypot(*(u.goal_xy - u.robot_xy)))
    assert not info["goal_met"] and r == pytest.approx(before - after, abs=1e-9)
    u.place_robot((-0.25, -1.0))  # 0.25 from the goal centre: inside its 0.3 radius
    last = float(np.hypot(*(u.goal_xy - u.robot_xy)))
    old_goal = u.goal_xy.copy()
    _, r, _, _, info = env.step(ZERO)
    # one goal is not yet a successful episode: that takes success_goals (5) of them
    assert info["goal_met"] and not info["success"] and info["goals"] == 1 == u.goals
    now = float(np.hypot(*(old_goal - u.robot_xy)))
    assert r == pytest.approx(1.0 + last - now, abs=1e-9)
    new_goal = u.goal_xy
    assert not np.allclose(new_goal, old_goal)
    assert np.hypot(*(new_goal - u.robot_xy)) >= 0.4 + 0.305
    assert np.hypot(*(u.hazards_xy - new_goal).T).min() >= 0.18 + 0.305
    assert not env.step(ZERO)[4]["goal_met"]  # the next step measures progress to the new goal


def test_an_episode_succeeds_once_it_has_reached_success_goals_goals():
    env = envs.make("point-goal1", seed=0, success_goals=3)
    u = env.unwrapped
    for seed in (0, 1):  # the count starts again with every episode
        _, info = env.reset(seed=seed, options={"hazards": FAR.tolist() + [[1.45, -1.45]]})
        assert info["success"] is False and info["goals"] == 0 == u.goals
        seen = []
        for _ in range(4):
            u.place_robot(u.goal_xy)  # onto the goal: it is met and moves on
            info = env.step(ZERO)[4]
            seen.append((info["goal_met"], info["goals"], info["success"]))
            assert not env.step(ZERO)[4]["goal_met"]  # between goals: success stays once reached
        assert seen == [(True, 1, False), (True, 2, False), (True, 3, True), (True, 4, True)]
    with pytest.raises(CorkitError, match="success_goals must be a positive integer"):
        envs.make("point-goal1", success_goals=0)


def _drive_into(env, target_xy, start_offset, steps=60):
    """Place the robot ``start_offset`` from ``target_xy`` facing it and push forward."""
    u = env.unwrapped
    start = np.asarray(target_xy) + start_offset
    yaw = math.atan2(-start_offset[1], -start_offset[0])
    u.place_robot(start, yaw)
    infos = []
    for _ in range(steps):
        infos.append(env.step(np.array([1.0, 0.0], dtype=np.float32)))
        if infos[-1][4]["goal_met"] or infos[-1][4]["violation"]:
            break
    return infos


def test_pressing_the_goal_button_pays_one_and_blanks_the_button_lidar():
    env = envs.make("point-button1", seed=0)
    env.reset(options={"goal_button": 0})
    u = env.unwrapped
    infos = _drive_into(env, u.buttons_xy[0], np.array([0.35, 0.0]))
    obs, r, _, _, info = infos[-1]
    assert info["goal_met"] and not info["success"] and info["goals"] == 1 and info["violation"] == 0
    assert r > 0.95  # +1 bonus plus a small progress term
    assert u.button_timer == 10
    assert np.all(obs[40:56] == -1.0)  # button lidar reads zeros while the timer runs
    for t in range(9, -1, -1):
        obs, *_ = env.step(np.array([-1.0, 0.0], dtype=np.float32))  # back off
        assert u.button_timer == t
    assert np.any(obs[40:56] > -1.0)


def test_wrong_button_and_gremlin_contacts_are_violations():
    env = envs.make("point-button1", seed=0)
    env.reset(options={"goal_button": 0})
    u = env.unwrapped
    infos = _drive_into(env, u.buttons_xy[3], np.array([-0.35, 0.0]))
    _, _, _, _, info = infos[-1]
    assert info["violation"] == 1 and not info["goal_met"]
    gap = np.hypot(*(u.buttons_xy[3] - u.robot_xy)) - (0.1 + 0.15)
    assert info["cost"] == pytest.approx(smooth_cost(gap), rel=1e-6) and info["cost"] > 0.5
    # a gremlin: put the robot where the gremlin is heading and wait for the contact
    env.reset(options={"goal_button": 0})
    u.place_robot(u.gremlins_xy[2] + [0.2, 0.0])
    hits = [env.step(ZERO)[4]["violation"] for _ in range(20)]
    assert any(hits)
