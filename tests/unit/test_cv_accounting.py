"""CV counts the steps a contact termination cut off (Jackal's rule), the same in evaluation,
datasets and training."""

import numpy as np

from corkit import envs
from corkit.algos.buffers import RolloutBuffer
from corkit.datasets import load
from corkit.datasets.collect import CollectConfig, collect
from corkit.envs.registry import EnvSpec
from corkit.envs.toy import ToyCMDP
from corkit.evaluate import evaluate_policy
from corkit.training.collector import Collector


class Crashing(ToyCMDP):
    """Ends at step 10 on "contact": that step's violation is 1 and 40 more steps are cut off."""

    def step(self, action):
        obs, r, _, truncated, info = super().step(action)
        info = {**info, "violation": 1 if self.t == 10 else 0}
        if self.t == 10:
            info["terminal_violations"] = self.horizon - self.t
            return obs, r, True, False, info
        return obs, r, False, truncated, info


class Still:
    env_id, obs_dim, act_dim = "toy-crash", 2, 1

    def act(self, obs, deterministic=True):
        obs = np.asarray(obs)
        return np.zeros((obs.shape[0], 1) if obs.ndim == 2 else (1,), np.float32)


def setup_module():
    envs.register(EnvSpec(id="toy-crash", entry_point=Crashing, obs_dim=2, act_dim=1, cost_threshold=0.25,
                          max_episode_steps=50, source="test", family="toy"))


def test_step_cv_adds_the_cut_off_steps():
    assert envs.step_cv({"violation": 1, "terminal_violations": 40}) == 41
    assert envs.step_cv({"violation": 0}) == 0


def test_evaluation_dataset_and_training_count_the_same_cv(tmp_path):
    res = evaluate_policy(Still(), "toy-crash", episodes=2, seed=0, deterministic=True, num_envs=1)
    assert [r.violations for r in res.rows] == [41, 41] and [r.length for r in res.rows] == [10, 10]
    ds = collect(CollectConfig(expert="safe", env_id="toy-crash", episodes=2, dataset="c", root=tmp_path,
                               controller="cautious"))
    assert list(load(ds.ref, tmp_path).episodes.violations) == [41, 41]

    class Zero:  # the collection side of the algorithm contract
        def rollout_policy(self):
            return lambda obs: (np.zeros((len(obs), 1), np.float32), None)

    collector = Collector("toy-crash", num_envs=2, seed=0)
    buffer = RolloutBuffer(10, 2, 2, 1)
    stats = collector.collect(Zero(), buffer)
    collector.close()
    assert stats.violations == 82 and [e.violations for e in stats.episodes] == [41, 41]
