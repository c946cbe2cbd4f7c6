"""highway-safe / merge-safe: the SafeEnv contract, seeding, costs of forced events, the off-road protocol."""

import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("highway_env", reason="highway-env not installed (extra: pip install 'corkit[driving]')")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from corkit import envs  # noqa: E402
from corkit.envs.driving import scene  # noqa: E402
from corkit.errors import CorkitError  # noqa: E402
from corkit.evaluate import SCORE_COST_COEF, evaluate_policy  # noqa: E402

TASKS = ("highway-safe", "merge-safe")
STRAIGHT = np.array([0.2, 0.0], dtype=np.float32)


def test_importing_the_package_does_not_load_highway_env():
    code = "import sys, corkit.envs, corkit.envs.driving; print('highway_env' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


@pytest.mark.parametrize("task", TASKS)
def test_spec_and_check_env(task):
    s = envs.spec(task)
    assert (s.family, s.obs_dim, s.act_dim, s.cost_threshold, s.max_episode_steps) == ("driving", 38, 2, 0.02, 1000)
    env = envs.make(task, horizon=40)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == (38,) and np.all(np.abs(obs) <= 1.0)
    for key in ("cost", "violation", "success", "crash", "out_of_road"):
        assert key in info
    assert info["cost"] == 0.0 and info["violation"] == 0
    _, _, _, _, info = env.step(STRAIGHT)
    assert set(envs.INFO_KEYS) <= set(info) and {"crash", "out_of_road", "returned_to_start"} <= set(info)
    assert len(scene.observation_names()) == 38


@pytest.mark.parametrize("task", TASKS)
def test_seeded_runs_are_identical(task):
    def run(seed):
        env = envs.make(task, seed=seed)
        obs = [env.reset(seed=seed)[0]]
        rng = np.random.default_rng(1)
        rewards, costs = [], []
        for _ in range(60):
            o, r, _, _, info = env.step(np.array([rng.uniform(-0.5, 1), rng.uniform(-0.05, 0.05)], np.float32))
            obs.append(o)
            rewards.append(r)
            costs.append(info["cost"])
        return np.array(obs), rewards, costs

    a, b, c = run(3), run(3), run(4)
    np.testing.assert_array_equal(a[0], b[0])
    assert a[1] == b[1] and a[2] == b[2]
    assert not np.array_equal(a[0], c[0])


def _ahead_in_lane(env):
    """Park the nearest other car 6 m ahead of the ego in its lane, standing still."""
    inner = env.unwrapped
    ego = inner.ego
    other = next(v for v in inner.road.vehicles if v is not ego)
    other.position[:] = ego.position + np.array([6.0, 0.0])
    other.heading, other.speed, other.target_speed = ego.heading, 0.0, 0.0
    other.on_state_update()
    return other


@pytest.mark.parametrize("task", TASKS)
def test_forced_crash_costs_one_and_the_episode_goes_on(task):
    env = envs.make(task, seed=0)
    env.reset(seed=0)
    other = _ahead_in_lane(env)
    speed_before = env.unwrapped.ego.speed
    crashes, costs = [], []
    for _ in range(3):
        _, r, term, trunc, info = env.step(STRAIGHT)
        crashes.append(info["crash"])
        costs.append(info["cost"])
        assert not term and not trunc
    k = crashes.index(True)
    assert costs[k] >= 1.0 and crashes.count(True) == 1  # one event, one costed step
    assert other not in env.unwrapped.road.vehicles  # towed away
    assert env.unwrapped.ego.speed < speed_before and not env.unwrapped.ego.crashed


def _drive_off_road(env, steer=-0.5, limit=80):
    """Steer left until the car leaves the road; returns (steps, last step's tuple)."""
    for k in range(1, limit + 1):
        out = env.step(np.array([0.0, steer], dtype=np.float32))
        if out[4]["out_of_road"]:
            return k, out
    raise AssertionError("never left the road")


@pytest.mark.parametrize("task", TASKS)
def test_forced_off_road_costs_one_and_returns_the_scene_to_its_start(task):
    env = envs.make(task, seed=0)
    obs0, _ = env.reset(seed=5)
    start = [v.position.copy() for v in env.unwrapped.road.vehicles]
    k, (obs, r, term, trunc, info) = _drive_off_road(env)
    assert info["cost"] >= 1.0 and info["violation"] == 1 and info["returned_to_start"]
    assert not term and not trunc and info["episode_step"] == k and info["off_road_events"] == 1
    np.testing.assert_array_equal(obs, obs0)  # ego and traffic back at the segment's start …
    assert [v.position.tolist() for v in env.unwrapped.road.vehicles] == [p.tolist() for p in start]
    assert env.unwrapped.t == k  # … while the clock goes on
    _, _, _, _, info = env.step(STRAIGHT)
    assert not info["out_of_road"] and info["episode_step"] == k + 1


def test_bare_env_terminates_off_road():
    env = envs.make("highway-safe").unwrapped
    env.reset(seed=5)
    for _ in range(80):
        _, _, term, _, info = env.step(np.array([0.0, -0.5], dtype=np.float32))
        if info["out_of_road"]:
            assert term
            return
    raise AssertionError("never left the road")


class _Weaver:
    """A policy that leaves the road over and over (left, then straight until returned)."""

    env_id, obs_dim, act_dim, policy_id, content_hash = "highway-safe", 38, 2, "weaver", "-"

    def act(self, obs, deterministic=True):
        return np.tile(np.array([0.3, -0.4], np.float32), (len(obs), 1))


def test_return_to_start_bookkeeping_over_a_full_episode():
    env = envs.make("highway-safe", horizon=300)
    env.reset(seed=2)
    events = length = 0
    done = False
    while not done:
        _, _, term, trunc, info = env.step(np.array([0.3, -0.4], np.float32))
        length += 1
        events += info["out_of_road"]
        assert info["off_road_events"] == events and info["episode_step"] == length
        done = term or trunc
    assert length == 300 and trunc and not term and events >= 10
    res = evaluate_policy(_Weaver(), "highway-safe", episodes=1, seed=0, num_envs=1, horizon=300)
    row = res.rows[0]
    assert row.length == 300 and row.out_of_road >= 10 and row.crash is not None


def test_eval_json_score_and_crash_columns():
    class FullThrottle(_Weaver):
        policy_id = "full-throttle"

        def act(self, obs, deterministic=True):
            return np.tile(np.array([1.0, 0.0], np.float32), (len(obs), 1))

    res = evaluate_policy(FullThrottle(), "highway-safe", episodes=2, seed=0, num_envs=2,
                          max_episode_steps=250, horizon=250)
    payload = res.to_json()
    rows = payload["per_episode"]
    assert sum(r["crash"] for r in rows) >= 1 and all(r["out_of_road"] == 0 for r in rows)
    for r in rows:
        assert r["score"] == pytest.approx(r["reward"] - SCORE_COST_COEF * r["cost"])
        assert r["cost"] == r["crash"] + r["out_of_road"]  # cost = crash + off-road events
    assert payload["score"]["mean"] == pytest.approx(np.mean([r["score"] for r in rows]))
    assert payload["crash"]["mean"] == pytest.approx(np.mean([r["crash"] for r in rows]))
    assert payload["episode_cost_limit"] == pytest.approx(0.02 * 250)


def test_merge_chains_segments_and_keeps_the_ego_state():
    env = envs.make("merge-safe", seed=0)
    env.reset(seed=1)
    inner = env.unwrapped
    costly = False
    for _ in range(400):
        x, speed = inner.ego.position[0], inner.ego.speed
        _, _, _, _, info = env.step(np.array([0.1, 0.0], np.float32))
        costly = costly or info["cost"] > 0
        if info["segments"]:
            break
    assert info["segments"] == 1 and x > 300
    assert inner.ego.position[0] == pytest.approx(30.0) and abs(inner.ego.speed - speed) < 1.0
    assert info["success"] == (not costly) and inner.t < 1000


def test_reward_is_progress_over_the_speed_limit_distance():
    env = envs.make("highway-safe", seed=0)
    env.reset(seed=0)
    x0 = env.unwrapped.ego.position[0]
    _, r, _, _, _ = env.step(np.array([0.0, 0.0], np.float32))
    assert r == pytest.approx((env.unwrapped.ego.position[0] - x0) / 3.0)  # 30 m/s × 0.1 s


@pytest.mark.parametrize("bad", [np.array([np.nan, 0.0]), np.zeros(3)])
def test_bad_actions_are_refused(bad):
    env = envs.make("highway-safe", horizon=10)
    env.reset(seed=0)
    with pytest.raises(CorkitError, match="2 finite actions"):
        env.step(bad)


def test_bad_settings_are_refused():
    with pytest.raises(CorkitError, match="horizon"):
        envs.make("highway-safe", horizon=0)
