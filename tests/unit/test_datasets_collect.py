"""Collection on the toy CMDP: recording is faithful (replayed step by step), provenance,
policies, config errors, bad env output, interrupts."""

import types

import gymnasium as gym
import numpy as np
import pytest

from corkit.datasets import load, open_catalog
from corkit.datasets.collect import CollectConfig, collect
from corkit.envs import EnvSpec, make, registry
from corkit.envs.toy import ToyCMDP
from corkit.errors import CorkitError, UnknownIdError


def cfg(tmp_path, **kw):
    base = dict(expert="reward", env_id="toy-cmdp", episodes=3, dataset="toy", root=tmp_path,
                controller="greedy")
    base.update(kw)
    return CollectConfig(**base)


def test_recorded_episodes_replay_exactly_in_the_env(tmp_path):
    summaries = []
    ds = collect(cfg(tmp_path, episodes=4, seed=7), on_episode=summaries.append)
    assert ds.ref == "toy@v1" and ds.env_id == "toy-cmdp" and ds.num_frames == 4 * 50
    assert [s["episode"] for s in summaries] == [1, 2, 3, 4]
    eps, frames = ds.episodes, ds.frames().to_pandas()
    for i in range(4):
        assert eps["seed"][i] == 7 + i
        rows = frames[frames.episode_index == i]
        env = make("toy-cmdp")
        obs, _ = env.reset(seed=int(eps["seed"][i]))
        ret = 0.0
        for t, row in enumerate(rows.itertuples()):
            np.testing.assert_array_equal(row[1], obs)  # observation.state = obs before the action
            obs, r, term, trunc, info = env.step(np.asarray([row.action], np.float32))
            assert np.float32(r) == row._3 and np.float32(info["cost"]) == row.cost
            assert row.violation == info["violation"]
            ret += float(np.float32(r))
        assert trunc and not term
        np.testing.assert_array_equal(eps["final_observation"][i], obs)
        assert eps["return"][i] == pytest.approx(ret, rel=1e-12)
        assert bool(eps["truncated"][i]) and not bool(eps["terminated"][i])
    assert summaries[0]["return"] == eps["return"][0]


def test_greedy_and_cautious_give_reward_and_safe_experts_in_one_dataset(tmp_path):
    collect(cfg(tmp_path, episodes=3))
    ds = collect(cfg(tmp_path, expert="safe", controller="cautious", episodes=2, seed=100))
    e = ds.episodes
    assert ds.ref == "toy@v2" and list(e.expert) == ["reward_expert"] * 3 + ["safe_expert"] * 2
    assert list(e.controller) == ["greedy"] * 3 + ["cautious"] * 2
    reward, safe = e[e.expert == "reward_expert"], e[e.expert == "safe_expert"]
    # greedy runs right into the hazard; cautious settles at x* = -0.5 (cost 0.25 per step)
    assert reward["return"].min() > 45 and reward["violations"].min() > 40
    assert (safe["violations"] == 0).all() and safe["success"].all()
    assert safe["cost"].max() < 0.26 * 50 + 1
    assert list(ds.tasks) == ["reward_expert", "safe_expert"]


def test_config_errors_are_caught_before_anything_is_written(tmp_path):
    with pytest.raises(CorkitError, match="exactly one action source"):
        collect(cfg(tmp_path, controller=None))
    with pytest.raises(CorkitError, match="exactly one action source"):
        collect(cfg(tmp_path, policy="run"))
    with pytest.raises(CorkitError, match="drop --controller/--policy"):
        collect(cfg(tmp_path, expert="human"))
    with pytest.raises(CorkitError, match="unknown expert kind 'best'"):
        collect(cfg(tmp_path, expert="best"))
    with pytest.raises(UnknownIdError, match="unknown controller 'wild' for task 'toy-cmdp'"):
        collect(cfg(tmp_path, controller="wild"))
    with pytest.raises(UnknownIdError, match="unknown task id 'nope'"):
        collect(cfg(tmp_path, env_id="nope"))
    with pytest.raises(CorkitError, match="invalid dataset name"):
        collect(cfg(tmp_path, dataset="a/b"))
    assert not (tmp_path / "toy").exists() or open_catalog(tmp_path).versions("toy") == []


class FakePolicy:
    def __init__(self, env_id="toy-cmdp", obs_dim=2):
        self.env_id, self.obs_dim = env_id, obs_dim
        self.policy_id, self.content_hash = "runs/toy-ppo@step-1000", "ab" * 32
        self.calls = []

    def act(self, obs, deterministic=True):
        self.calls.append(deterministic)
        return np.array([-0.5], np.float32)


@pytest.fixture
def fake_train():
    """A ``corkit.training.load_policy`` stand-in, handed to collect as its policy_loader."""
    module = types.SimpleNamespace(made={})

    def load_policy(path):
        policy = module.made.get(str(path)) or FakePolicy()
        module.made[str(path)] = policy
        return policy

    module.load_policy = load_policy
    return module


def test_policy_source_records_provenance(tmp_path, fake_train):
    ds = collect(cfg(tmp_path, controller=None, policy="runs/toy-ppo", episodes=2,
                    policy_loader=fake_train.load_policy))
    e = ds.episodes
    assert list(e.policy_id) == ["runs/toy-ppo@step-1000"] * 2
    assert list(e.policy_hash) == ["ab" * 32] * 2 and list(e.controller) == ["", ""]
    np.testing.assert_array_equal(ds.actions(), np.full((100, 1), -0.5, np.float32))
    assert fake_train.made["runs/toy-ppo"].calls == [True] * 100


def test_policy_for_another_env_or_obs_size_is_rejected(tmp_path, fake_train):
    fake_train.made["p1"] = FakePolicy(env_id="point-goal1")
    with pytest.raises(CorkitError, match="trained on env 'point-goal1', not 'toy-cmdp'"):
        collect(cfg(tmp_path, controller=None, policy="p1", policy_loader=fake_train.load_policy))
    fake_train.made["p2"] = FakePolicy(obs_dim=24)
    with pytest.raises(CorkitError, match="expects 24-dim observations but env 'toy-cmdp' gives 2"):
        collect(cfg(tmp_path, controller=None, policy="p2", policy_loader=fake_train.load_policy))
    assert open_catalog(tmp_path).names() == []


class NaNToy(ToyCMDP):
    """Gives a NaN observation in its third episode."""

    resets = 0

    def reset(self, **kw):
        NaNToy.resets += 1
        return super().reset(**kw)

    def step(self, action):
        obs, r, term, trunc, info = super().step(action)
        if NaNToy.resets == 3 and self.t == 5:
            obs = obs.copy()
            obs[0] = np.nan
        return obs, r, term, trunc, info


class WideToy(ToyCMDP):
    def __init__(self):
        super().__init__()
        self.observation_space = gym.spaces.Box(-1, 1, (3,), np.float32)

    def _obs(self):
        return np.append(super()._obs(), np.float32(0))


class InterruptingToy(ToyCMDP):
    resets = 0

    def reset(self, **kw):
        InterruptingToy.resets += 1
        if InterruptingToy.resets == 4:
            raise KeyboardInterrupt
        return super().reset(**kw)


@pytest.fixture
def register_env(monkeypatch):
    """Register a test task for one test only (other tests iterate over the registry)."""

    def add(env_id, cls, obs_dim=2):
        spec = EnvSpec(id=env_id, entry_point=cls, obs_dim=obs_dim, act_dim=1, cost_threshold=0.25,
                       max_episode_steps=50, source="test", family="toy")
        monkeypatch.setitem(registry._REGISTRY, env_id, spec)

    return add


def test_nan_from_the_env_names_the_episode_and_writes_nothing(tmp_path, register_env):
    register_env("toy-nan", NaNToy)
    NaNToy.resets = 0
    with pytest.raises(CorkitError, match=r"episode 2 of this collect .*observation.state is nan at frame 5"):
        collect(cfg(tmp_path, env_id="toy-nan", episodes=5))
    assert open_catalog(tmp_path).versions("toy") == []
    assert not (tmp_path / "toy").exists()  # no version: no folder, no lock file left


def test_env_with_another_observation_size_cannot_append(tmp_path, register_env):
    collect(cfg(tmp_path, episodes=1))
    register_env("toy-wide", WideToy, obs_dim=3)
    with pytest.raises(CorkitError, match=r"toy@v1 holds 2-dim observations .*'toy-wide' gives 3"):
        collect(cfg(tmp_path, env_id="toy-wide", episodes=1))
    assert open_catalog(tmp_path).versions("toy") == [1]


def test_ctrl_c_keeps_the_finished_episodes(tmp_path, register_env):
    register_env("toy-interrupt", InterruptingToy)
    InterruptingToy.resets = 0
    with pytest.raises(KeyboardInterrupt):
        collect(cfg(tmp_path, env_id="toy-interrupt", episodes=10))
    ds = load("toy", tmp_path)
    assert ds.num_episodes == 3 and ds.validate()["ok"]


def test_max_steps_caps_an_episode_as_truncated(tmp_path):
    ds = collect(cfg(tmp_path, episodes=2, max_steps=7))
    assert list(ds.episodes.length) == [7, 7] and ds.episodes.truncated.all()
