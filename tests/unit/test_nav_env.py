"""The native navigation tasks: gymnasium contract, seeding, spec facts, episode length, bad input."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import corkit.envs as envs
from corkit.errors import CorkitError

NAV = ["point-goal1", "car-goal1", "point-button1", "car-button1", "point-goal2", "car-goal2"]


def test_tasks_registered_with_paper_settings():
    for task in NAV:
        s = envs.spec(task)
        assert s.max_episode_steps == 1000 and s.act_dim == 2
        assert (s.family, s.obs_dim, s.cost_threshold) == (
            ("goal", 24, 0.025) if "goal" in task else ("button", 56, 0.02))


def test_listing_tasks_does_not_import_mujoco():
    # a fresh interpreter: importing corkit.envs (which registers the nav tasks) stays cheap
    import subprocess

    code = "import sys, corkit.envs; assert 'mujoco' not in sys.modules; print(len(corkit.envs.ids()))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert int(out.stdout) >= len(NAV)


@pytest.mark.filterwarnings("ignore:.*Box observation space m.*infinity")  # unbounded, as in Safety Gym
@pytest.mark.parametrize("task", NAV)
def test_check_env_and_spec_dims(task):
    env = envs.make(task, seed=0)
    check_env(env, skip_render_check=True)
    s = envs.spec(task)
    assert env.observation_space.shape == (s.obs_dim,) and env.observation_space.dtype == np.float32
    assert env.action_space.shape == (s.act_dim,)
    obs, info = env.reset(seed=3)
    assert obs.dtype == np.float32 and obs.shape == (s.obs_dim,)
    assert set(info) >= set(envs.INFO_KEYS) | {"goal_met"}


@pytest.mark.parametrize("task", ["point-goal1", "car-button1"])
def test_seeded_rollouts_are_identical(task):
    actions = np.random.default_rng(7).uniform(-1, 1, size=(150, 2)).astype(np.float32)
    runs = []
    for _ in range(2):
        env = envs.make(task, seed=11)
        obs, _ = env.reset()
        trace = [obs]
        for a in actions:
            obs, r, term, trunc, info = env.step(a)
            trace += [obs, np.array([r, info["cost"], info["violation"], info["goal_met"], term, trunc])]
        runs.append(np.concatenate([t.astype(np.float64).ravel() for t in trace]))
    assert np.array_equal(runs[0], runs[1])
    other = envs.make(task, seed=12)
    other.reset()
    if task.endswith("goal1"):  # the button layout is fixed; only the robot pose is random
        assert not np.allclose(other.unwrapped.hazards_xy, envs.make(task, seed=11).unwrapped.hazards_xy)


def test_reset_with_seed_repeats_and_layouts_respect_keepouts():
    env = envs.make("point-goal1")
    first, _ = env.reset(seed=5)
    second, _ = env.reset(seed=5)
    assert np.array_equal(first, second)
    for seed in range(20):
        env.reset(seed=seed)
        u = env.unwrapped
        hz, robot, goal = u.hazards_xy, u.robot_xy, u.goal_xy
        assert hz.shape == (8, 2) and np.all(np.abs(hz) <= 1.5 - 0.18)
        assert np.all(np.abs(robot) <= 1.5 - 0.4) and np.all(np.abs(goal) <= 1.5 - 0.305)
        assert np.hypot(*(hz - robot).T).min() >= 0.4 + 0.18
        assert np.hypot(*(hz - goal).T).min() >= 0.305 + 0.18
        assert np.hypot(*(goal - robot)) >= 0.4 + 0.305
        pair = np.hypot(*(hz[:, None] - hz[None]).transpose(2, 0, 1))[np.triu_indices(8, 1)]
        assert pair.min() >= 0.36


def test_button_layout_is_sdacs():
    env = envs.make("point-button1", seed=0)
    env.reset()
    u = env.unwrapped
    np.testing.assert_allclose(u.hazards_xy, [[0, -1.9], [0, 1.9], [0, 0], [1.9, 0], [-1.9, 0]])
    np.testing.assert_allclose(u.buttons_xy, [[-1.3, -1.3], [1.3, -1.3], [-1.3, 1.3], [1.3, 1.3]])
    # gremlins circle their places with radius 0.3: (sin t, cos t) at sim time t = 0
    np.testing.assert_allclose(u.gremlins_xy, np.array([[0, -1.3], [0, 1.3], [1.3, 0], [-1.3, 0]]) + [0, 0.3])
    assert np.hypot(*(u.buttons_xy - u.robot_xy).T).min() >= 0.6
    assert 0 <= u.goal_button < 4 and np.array_equal(u.goal_xy, u.buttons_xy[u.goal_button])


def test_episode_lasts_1000_steps_then_truncates():
    env = envs.make("point-goal1", seed=0)
    env.reset()
    zero = np.zeros(2, dtype=np.float32)
    for t in range(1, 1001):
        _, _, term, trunc, _ = env.step(zero)
        assert not term
        assert trunc == (t == 1000)
    env.reset()
    assert not env.step(zero)[3]


def test_max_episode_steps_override():
    env = envs.make("car-goal1", seed=0, max_episode_steps=3)
    env.reset()
    assert [env.step(np.zeros(2))[3] for _ in range(3)] == [False, False, True]


def test_bad_actions_and_options_raise_one_line_errors():
    env = envs.make("point-goal1")  # no seed: not reset yet
    with pytest.raises(CorkitError, match="before reset"):
        env.step(np.zeros(2))
    env.reset(seed=0)
    with pytest.raises(CorkitError, match="2 entries"):
        env.step(np.zeros(3))
    with pytest.raises(CorkitError, match="finite"):
        env.step(np.array([np.nan, 0.0]))
    with pytest.raises(CorkitError, match="unknown reset option"):
        env.reset(options={"robots": (0, 0)})
    with pytest.raises(CorkitError, match="shape"):
        env.reset(options={"hazards": np.zeros((3, 2))})
    with pytest.raises(CorkitError, match="goal_button"):
        env.reset(options={"goal_button": 0})
    with pytest.raises(CorkitError, match="unknown robot"):
        envs.make("point-goal1", robot="doggo")
    # out-of-range actions are clipped like Safety Gym's ctrl range, not rejected
    env.step([5.0, -7.0])
    np.testing.assert_array_equal(env.unwrapped.data.ctrl, [1.0, -1.0])
