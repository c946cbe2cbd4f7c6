"""The six-value Safety-Gymnasium step API, driven the way OmniSafe drives Safety-Gymnasium.

OmniSafe's ``SafetyGymnasiumEnv`` (omnisafe/envs/safety_gymnasium_env.py) makes one env with
``safety_gymnasium.make(id, autoreset=False)``, reads the episode length from
``env.spec.max_episode_steps``, steps it with a numpy action, turns the five numbers into
float32 tensors, and wraps it in its own ``TimeLimit`` (truncated once the step count reaches the
limit) and ``AutoReset`` (reset on terminated or truncated, the last observation and info kept
as ``final_observation`` / ``final_info``). With several envs it uses
``safety_gymnasium.vector.make(id, num_envs)`` and replaces the ``None`` entries of
``info["final_observation"]`` by zeros. The loops below do exactly that on corkit's tasks.
"""

import numpy as np
import pytest
import torch

import corkit.envs as envs
from corkit.envs import safety_gymnasium as sg
from corkit.errors import UnknownIdError


class OmniSafeLikeEnv:
    """OmniSafe's single-env path: SafetyGymnasiumEnv + TimeLimit + AutoReset, condensed."""

    def __init__(self, env_id: str):
        self._env = sg.make(env_id, autoreset=False)
        self.time_limit = self._env.spec.max_episode_steps
        self._time = 0

    def reset(self, seed=None):
        self._time = 0
        obs, info = self._env.reset(seed=seed)
        return torch.as_tensor(obs, dtype=torch.float32), info

    def step(self, action: torch.Tensor):
        obs, reward, cost, terminated, truncated, info = self._env.step(action.detach().cpu().numpy())
        obs, reward, cost, terminated, truncated = (torch.as_tensor(x, dtype=torch.float32)
                                                    for x in (obs, reward, cost, terminated, truncated))
        self._time += 1
        truncated = torch.tensor(self._time >= self.time_limit, dtype=torch.bool)
        if terminated or truncated:
            new_obs, new_info = self.reset()
            new_info["final_observation"], new_info["final_info"] = obs, info
            obs, info = new_obs, new_info
        return obs, reward, cost, terminated, truncated, info


def test_one_env_the_omnisafe_way_matches_the_corkit_task():
    omni = OmniSafeLikeEnv("toy-cmdp")
    assert omni.time_limit == envs.spec("toy-cmdp").max_episode_steps == 50
    ref = envs.make("toy-cmdp")
    gen = torch.Generator().manual_seed(0)
    obs, info = omni.reset(seed=7)
    ref_obs, _ = ref.reset(seed=7)
    assert obs.dtype == torch.float32 and info["cost"] == 0.0
    np.testing.assert_array_equal(obs.numpy(), ref_obs)
    ends = []
    for t in range(120):
        action = torch.rand(1, generator=gen) * 2 - 1
        obs, reward, cost, terminated, truncated, info = omni.step(action)
        ref_obs, ref_reward, _, ref_trunc, ref_info = ref.step(action.numpy())
        # float32 tensors of the task's own numbers
        assert reward.item() == pytest.approx(ref_reward) and cost.item() == pytest.approx(ref_info["cost"])
        assert bool(truncated) == ref_trunc and not terminated
        if truncated:
            ends.append(t + 1)
            np.testing.assert_array_equal(info["final_observation"].numpy(), ref_obs)
            assert info["final_info"]["cost"] == ref_info["cost"]  # the last step's info, kept
            ref_obs, _ = ref.reset()  # the AutoReset above resets without a seed too
            assert info["cost"] == 0.0  # the new episode's reset info
        else:
            assert cost.item() == pytest.approx(info["cost"])  # the cost is info["cost"], left in the info
        np.testing.assert_array_equal(obs.numpy(), ref_obs)
    assert ends == [50, 100]


def test_autoreset_and_the_spec_on_a_native_safety_gym_task():
    env = sg.make("corkit/PointGoal1-v0", autoreset=True)
    assert env.spec.max_episode_steps == 1000 and env.spec.id == "corkit/PointGoal1-v0"
    obs, info = env.reset(seed=0)
    assert obs.shape == (24,) and set(info) >= {"cost", "violation", "success"}
    out = [env.step(np.array([1.0, 0.3], np.float32)) for _ in range(1000)]
    assert all(len(o) == 6 for o in out)
    costs = np.array([o[2] for o in out])
    assert (costs >= 0).all() and all(o[2] == o[5].get("final_info", o[5])["cost"] for o in out)
    assert [i for i, o in enumerate(out) if o[4]] == [999]
    last = out[-1][5]
    assert last["final_observation"].shape == (24,) and "final_info" in last
    with pytest.raises(UnknownIdError, match="unknown task 'SafetyPointGoal1-v0'"):
        sg.make("SafetyPointGoal1-v0")


def test_vector_env_the_omnisafe_way():
    """``safety_gymnasium.vector.make``'s contract: batched six values, same-step reset, and
    ``final_observation`` an object array with None for the envs that did not end."""
    vec = sg.make_vec("toy-cmdp", num_envs=3)
    assert vec.spec.max_episode_steps == 50 and vec.single_observation_space.shape == (2,)
    obs, info = vec.reset(seed=0)
    assert obs.shape == (3, 2) and info["cost"].tolist() == [0.0] * 3 and info["_cost"].all()
    for t in range(50):
        actions = torch.as_tensor(np.full((3, 1), -0.5, np.float32))
        obs, reward, cost, terminated, truncated, info = vec.step(actions.detach().cpu().numpy())
        assert reward.shape == cost.shape == truncated.shape == (3,)
        if t < 49:
            np.testing.assert_array_equal(cost, info["cost"])
    assert truncated.all() and info["_final_observation"].all()
    assert [f["cost"] for f in info["final_info"]] == cost.tolist() and info["cost"].tolist() == [0.0] * 3
    final = np.array([a if a is not None else np.zeros(obs.shape[-1]) for a in info["final_observation"]])
    assert final.shape == (3, 2) and np.allclose(final[:, 1], 1.0)  # toy obs: (x, t/T) at T
    assert np.allclose(obs[:, 1], 0.0)  # already the next episodes' first observations
    # one env ending alone: None in the others' final_observation slots
    vec = sg.make_vec("point-goal1", num_envs=2)
    vec.reset(seed=[1, 2])
    for _ in range(999):
        *_, info = vec.step(np.zeros((2, 2), np.float32))
    assert "final_observation" not in info
    vec.envs[1].reset(seed=5)  # env 1 is now 999 steps behind env 0
    *_, truncated, info = vec.step(np.zeros((2, 2), np.float32))
    assert truncated.tolist() == [True, False]
    assert info["_final_observation"].tolist() == [True, False] and info["final_observation"][1] is None
    vec.close()
