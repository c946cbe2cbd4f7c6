"""corkit's tasks as Gymnasium ids, checked by Gymnasium's own checkers (no training).

Every task: ``check_env`` on the env ``gymnasium.make`` builds, then a few steps through the
``PassiveEnvChecker`` that ``make`` wraps it in; each may warn only that an observation bound is
infinite (the Safety Gym lidar/velocity observations are unbounded, as in Safety-Gymnasium).
One task also through ``gymnasium.make_vec``.
"""

import re
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import corkit.envs as envs
from corkit.envs.gym_ids import gym_id, task_id

# the only warnings Gymnasium's checkers may give a corkit task
ALLOWED = re.compile(r"A Box observation space (minimum|maximum) value is -?infinity")


def _task(env_id: str):
    s = envs.spec(env_id)
    if s.missing():  # an optional extra (metadrive): skipped, not failed
        pytest.skip(f"{env_id} needs {', '.join(s.missing())}, which is not installed")
    return s


def _unexpected(caught) -> list[str]:
    return [str(w.message) for w in caught if not ALLOWED.search(str(w.message))]


def test_every_task_has_a_gymnasium_id_with_its_episode_length():
    assert gym_id("point-goal1") == "corkit/PointGoal1-v0"
    assert gym_id("toy-cmdp") == "corkit/ToyCMDP-v0" and gym_id("metadrive-safe") == "corkit/MetaDriveSafe-v0"
    for s in envs.specs():
        spec = gym.spec(gym_id(s.id))
        assert (spec.namespace, spec.max_episode_steps, task_id(spec.id)) == ("corkit", s.max_episode_steps, s.id)
    assert task_id("CartPole-v1") is None


@pytest.mark.parametrize("env_id", envs.ids())
def test_gymnasium_checkers_pass_on_every_task(env_id):
    s = _task(env_id)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = gym.make(gym_id(env_id))
        assert env.spec.max_episode_steps == s.max_episode_steps
        check_env(env.unwrapped, skip_render_check=True)
        env.close()
        env = gym.make(gym_id(env_id))  # a fresh one: the passive checker looks at its first calls
        obs, info = env.reset(seed=3)
        assert obs.shape == (s.obs_dim,) and obs.dtype == np.float32
        assert {"cost", "violation", "success"} <= set(info) and info["cost"] == 0.0
        env.action_space.seed(3)
        for _ in range(3):
            obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
            assert {"cost", "violation", "success"} <= set(info) and info["cost"] >= 0.0
        env.close()
    assert not _unexpected(caught), _unexpected(caught)


def test_gymnasium_make_is_corkit_make():
    """Same factory, same seeding: the Gymnasium id steps exactly like the corkit task."""
    ours = envs.make("point-goal1")
    theirs = gym.make("corkit/PointGoal1-v0")
    a = np.random.default_rng(0).uniform(-1, 1, size=(50, 2)).astype(np.float32)
    o1, _ = ours.reset(seed=11)
    o2, _ = theirs.reset(seed=11)
    np.testing.assert_array_equal(o1, o2)
    for act in a:
        s1, s2 = ours.step(act), theirs.step(act)
        np.testing.assert_array_equal(s1[0], s2[0])
        assert s1[1:4] == s2[1:4] and s1[4]["cost"] == s2[4]["cost"]
    # keyword arguments replace the task's constructor arguments, as corkit.envs.make overrides do
    car = gym.make("corkit/PointGoal1-v0", robot="car")
    assert car.unwrapped.robot.name == "car" and car.unwrapped.spec_id == "point-goal1"


def test_make_vec_steps_a_task_with_same_step_autoreset():
    vec = gym.make_vec("corkit/ToyCMDP-v0", num_envs=3, vectorization_mode="sync")
    obs, infos = vec.reset(seed=0)
    assert obs.shape == (3, 2) and obs.dtype == np.float32 and infos["cost"].tolist() == [0.0, 0.0, 0.0]
    ends = 0
    for t in range(60):  # toy-cmdp's episodes last 50 steps
        obs, rewards, terminated, truncated, infos = vec.step(np.full((3, 1), 0.5, np.float32))
        assert rewards.shape == (3,) and infos["cost"].shape == (3,)
        ends += int(truncated.sum())
        if t == 49:
            assert truncated.all()
    assert ends == 3
    vec.close()
    # a vector of a physics task: spaces batched, the SafeEnv info keys batched
    vec = gym.make_vec("corkit/PointGoal1-v0", num_envs=2, vectorization_mode="sync")
    obs, _ = vec.reset(seed=1)
    assert obs.shape == (2, 24)
    _, _, _, _, infos = vec.step(vec.action_space.sample())
    assert {"cost", "violation", "success"} <= set(infos) and infos["cost"].shape == (2,)
    vec.close()
