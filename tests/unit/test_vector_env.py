"""The trainer's vector env returns what gymnasium's SyncVectorEnv (same-step autoreset) returns."""

from functools import partial

import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from corkit.training.collector import _info_value, _make_env
from corkit.training.vector import INFO_KEYS, SameStepVectorEnv


def _pair(env_id, n, overrides):
    fns = [partial(_make_env, env_id, 3, i, overrides) for i in range(n)]
    return SyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP), SameStepVectorEnv(fns)


def _same_info(ref: dict, ours: dict, keys):
    for key in keys:
        assert (key in ref) == (key in ours), key
        if key in ref:
            np.testing.assert_array_equal(np.asarray(ref[key], np.float64), ours[key])
            np.testing.assert_array_equal(ref["_" + key], ours["_" + key])


@pytest.mark.parametrize("env_id, n, overrides, steps", [
    ("toy-cmdp", 3, {"horizon": 7}, 60),                 # episodes end together and apart
    ("point-goal1", 2, {"max_episode_steps": 9}, 40),    # MuJoCo task: resets mid-rollout
])
def test_same_observations_rewards_flags_and_infos_as_sync_vector_env(env_id, n, overrides, steps):
    ref, ours = _pair(env_id, n, overrides)
    obs_ref, info_ref = ref.reset()
    obs, info = ours.reset()
    np.testing.assert_array_equal(obs_ref, obs)
    _same_info(info_ref, info, INFO_KEYS)
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(steps):
        actions = rng.uniform(-1, 1, size=(n, *ref.single_action_space.shape)).astype(np.float32)
        a = ref.step(actions)
        b = ours.step(actions)
        for x, y in zip(a[:4], b[:4]):
            np.testing.assert_array_equal(x, y)
            assert x.dtype == y.dtype
        done = np.logical_or(a[2], a[3])
        _same_info(a[4], b[4], INFO_KEYS)
        assert ("final_obs" in a[4]) == ("final_obs" in b[4]) == bool(done.any())
        if done.any():
            ends += int(done.sum())
            np.testing.assert_array_equal(a[4]["_final_obs"], b[4]["_final_obs"])
            for i in np.flatnonzero(done):
                np.testing.assert_array_equal(a[4]["final_obs"][i], b[4]["final_obs"][i])
            _same_info(a[4]["final_info"], b[4]["final_info"], INFO_KEYS)
        for key in INFO_KEYS:  # what the collector reads
            np.testing.assert_array_equal(_info_value(a[4], key, done, n), _info_value(b[4], key, done, n))
    assert ends >= n  # every env finished at least one episode
    assert [e.episode for e in ref.envs] == [e.episode for e in ours.envs]
    ref.close()
    ours.close()
    assert ours.closed


def test_each_step_returns_a_new_observation_array():
    ours = SameStepVectorEnv([partial(_make_env, "toy-cmdp", 0, i, {}) for i in range(2)])
    first, _ = ours.reset()
    second = ours.step(np.zeros((2, 1), np.float32))[0]
    assert second is not first and not np.shares_memory(first, second)
