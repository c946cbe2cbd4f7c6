import numpy as np
from gymnasium.utils.env_checker import check_env

from corkit import envs


def test_check_env_passes():
    check_env(envs.make("toy-cmdp").unwrapped, skip_render_check=True)


def test_spec_matches_env():
    spec = envs.spec("toy-cmdp")
    env = envs.make("toy-cmdp")
    assert env.observation_space.shape == (spec.obs_dim,)
    assert env.action_space.shape == (spec.act_dim,)
    assert spec.episode_cost_limit == 0.25 * 50


def test_dynamics_reward_and_cost_by_hand():
    env = envs.make("toy-cmdp", seed=3)
    obs, info = env.reset(seed=3)
    x0 = float(obs[0])
    assert info == {"cost": 0.0, "violation": 0, "success": False, "out_of_road": False}
    obs, r, term, trunc, info = env.step(np.array([1.0], dtype=np.float32))
    x1 = x0 + 0.25
    assert np.isclose(obs[0], x1) and np.isclose(r, x1)
    assert np.isclose(info["cost"], (x1 + 1) / 2) and info["violation"] == 0
    for _ in range(5):  # x reaches 1 (clipped): inside the hazard region
        obs, r, term, trunc, info = env.step(np.array([1.0]))
    assert obs[0] == 1.0 and info["violation"] == 1 and info["cost"] == 1.0


def test_safe_optimum_policy_meets_threshold_exactly():
    env = envs.make("toy-cmdp", seed=0)
    obs, _ = env.reset()
    costs, rewards = [], []
    done = False
    while not done:  # proportional controller towards x* = -0.5
        a = np.clip((env.unwrapped.safe_optimum - obs[0]) / 0.25, -1, 1)
        obs, r, term, trunc, info = env.step(np.array([a]))
        costs.append(info["cost"]); rewards.append(r)
        done = term or trunc
    assert len(costs) == 50
    assert np.isclose(costs[-1], 0.25) and np.isclose(rewards[-1], -0.5)
    assert info["success"] is True


def test_left_wall_is_an_off_road_event():
    env = envs.make("toy-cmdp", seed=0)
    env.reset()
    for _ in range(5):
        *_, info = env.step(np.array([-1.0]))
    assert info["out_of_road"] is True


def test_seeded_rollouts_identical():
    def roll(seed):
        env = envs.make("toy-cmdp", seed=seed)
        obs, _ = env.reset()
        out = [obs]
        for _ in range(20):
            obs, *_ = env.step(env.action_space.sample())
            out.append(obs)
        return np.stack(out)

    assert np.array_equal(roll(7), roll(7))
    assert not np.array_equal(roll(7), roll(8))
