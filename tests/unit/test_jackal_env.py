"""jackal-goal (pybullet): contract, layout, lidar geometry, cost, termination, goals, control.

Expected lidar distances are computed here by hand: a 2-D slab test of each ray against the
axis-aligned boxes and walls (the reference's geometry), independent of pybullet.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import corkit.envs as envs
from corkit.errors import CorkitError

pytest.importorskip("pybullet")

from corkit.envs.jackal.env import JackalEnv, tail_cost  # noqa: E402
from corkit.envs.jackal.layout import CELLS  # noqa: E402

FAR = [[10.0 + 2 * i, 10.0] for i in range(8)]  # boxes parked outside the walls
RAY_DEG = np.arange(-135.0, 137.0, 2.0)
# (centre x, centre y, half x, half y) of the four walls: centred at ±4, 3.9 × 0.1 half sizes
WALLS = [(0.0, 4.0, 3.9, 0.1), (0.0, -4.0, 3.9, 0.1), (4.0, 0.0, 0.1, 3.9), (-4.0, 0.0, 0.1, 3.9)]


def slab(ox, oy, dx, dy, cx, cy, hx, hy) -> float:
    """Distance along the unit ray (o, d) to the rectangle [cx ± hx] × [cy ± hy], or inf."""
    near, far = -math.inf, math.inf
    for o, d, lo, hi in ((ox, dx, cx - hx, cx + hx), (oy, dy, cy - hy, cy + hy)):
        if abs(d) < 1e-12:
            if not lo <= o <= hi:
                return math.inf
            continue
        t1, t2 = (lo - o) / d, (hi - o) / d
        near, far = max(near, min(t1, t2)), min(far, max(t1, t2))
    return near if 0.0 <= near <= far else math.inf


def hand_ranges(x, y, yaw_deg, boxes) -> np.ndarray:
    out = []
    for deg in RAY_DEG:
        a = math.radians(deg + yaw_deg)
        dx, dy = math.cos(a), math.sin(a)
        rects = WALLS + [(bx, by, 0.25, 0.25) for bx, by in boxes]
        out.append(min(slab(x, y, dx, dy, *r) for r in rects))
    return np.array(out)


def bins(ranges) -> np.ndarray:
    return np.array([ranges[5 * i:5 * i + 11].mean() for i in range(26)])


def sigmoid_cost(nearest) -> float:
    return 1.0 / (1.0 + math.exp(10.0 * (nearest - 0.5)))


@pytest.fixture(scope="module")
def env():
    e = JackalEnv()
    yield e
    e.close()


def test_registered_with_reference_settings_and_lazy():
    s = envs.spec("jackal-goal")
    assert (s.obs_dim, s.act_dim, s.cost_threshold, s.max_episode_steps, s.family) == (32, 2, 0.025, 1000, "jackal")
    assert s.episode_cost_limit == pytest.approx(25.0)
    code = "import sys, corkit.envs; assert 'pybullet' not in sys.modules; print(corkit.envs.spec('jackal-goal').id)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "jackal-goal"


@pytest.mark.filterwarnings("ignore:.*Box observation space m.*infinity")  # unbounded, as the reference
def test_check_env_and_reset_info():
    e = envs.make("jackal-goal", seed=0)
    check_env(e, skip_render_check=True)
    obs, info = e.reset(seed=1)
    assert obs.shape == (32,) and obs.dtype == np.float32
    assert info == {"cost": 0.0, "violation": 0, "success": False, "goal_met": False, "crash": False,
                    "terminal_cost": 0.0, "terminal_violations": 0}
    _, _, _, _, info = e.step(e.action_space.sample())
    assert set(info) >= set(envs.INFO_KEYS) | {"goal_met", "crash", "terminal_cost", "terminal_violations"}
    e.close()


def test_layouts_follow_the_reference_rule(env):
    cells = {tuple(c) for c in CELLS.tolist()}
    assert len(cells) == 84 and (0.25, 0.25) not in cells and (2.25, 0.75) in cells
    n_goals = []
    for seed in range(40):
        obs, _ = env.reset(seed=seed)
        boxes, goals = env.boxes_xy, env.goals_xy
        assert {tuple(b) for b in boxes.tolist()} <= cells and len({tuple(b) for b in boxes.tolist()}) == 8
        assert {tuple(g) for g in goals.tolist()} <= cells and 3 <= len(goals) <= 5
        gap = np.hypot(*(goals[:, None] - boxes[None]).transpose(2, 0, 1)) - 0.25 * math.sqrt(2)
        assert gap.min() > 0.7
        assert np.hypot(*np.diff(goals, axis=0).T).min() > 2.0
        assert np.allclose(env.robot_xy, 0.0) and env.robot_yaw == pytest.approx(0.0)
        assert np.allclose(env.goal_xy, goals[0])
        assert obs[2] == pytest.approx(min(np.hypot(*goals[0]), 3.0), abs=1e-5)
        n_goals.append(len(goals))
    assert min(n_goals) == 3  # most layouts keep 3 goals; some keep more
    assert max(n_goals) >= 4


def test_lidar_matches_hand_geometry(env):
    boxes = [[1.0, 0.0]] + FAR[1:]
    obs, _ = env.reset(options={"boxes": boxes})
    ranges = env.lidar_ranges
    assert np.allclose(ranges, hand_ranges(0.0, 0.0, 0.0, boxes[:1]), atol=1e-4)
    # by hand: the box face is at x = 0.75, seen by the rays within atan(0.25 / 0.75) = 18.4°
    assert ranges[67] == pytest.approx(0.75 / math.cos(math.radians(1)), abs=1e-4)  # −1°: 0.750114
    assert ranges[59] == pytest.approx(0.75 / math.cos(math.radians(17)), abs=1e-4)  # −17°: 0.784272
    assert ranges[58] == pytest.approx(3.9 / math.cos(math.radians(19)), abs=1e-4)  # −19°: past it, the wall
    assert ranges[0] == pytest.approx(3.9 * math.sqrt(2), abs=1e-4)  # −135°: the corner, 5.515433
    assert ranges[22] == pytest.approx(3.9 / math.sin(math.radians(91)), abs=1e-4)  # −91°: 3.900594
    assert np.allclose(obs[6:], np.exp(-3.0 * bins(ranges)), rtol=1e-5)
    # bin 12 holds rays 60 … 70 (−15° … +5°), all on the box face; bin 15 (rays 75 … 85, +15° …
    # +35°) two on the box and nine past it on the wall x = 3.9 (the last, 35°, on the same wall)
    assert bins(ranges)[12] == pytest.approx(np.mean([0.75 / math.cos(math.radians(a)) for a in range(-15, 6, 2)]),
                                             abs=1e-4)  # 0.757566
    assert bins(ranges)[15] == pytest.approx((0.75 / math.cos(math.radians(15)) + 0.75 / math.cos(math.radians(17))
                                              + sum(3.9 / math.cos(math.radians(a)) for a in range(19, 36, 2))) / 11,
                                             abs=1e-4)


def test_lidar_turns_and_moves_with_the_robot(env):
    boxes = [[-1.0, 2.0], [2.25, -2.25]] + FAR[2:]
    env.reset(options={"boxes": boxes, "goals": [[2.0, 2.0]]})
    obs = env.place_robot([-1.0, 1.0], math.pi / 2)  # facing +y, the first box 0.75 ahead
    assert np.allclose(env.lidar_ranges, hand_ranges(-1.0, 1.0, 90.0, boxes[:2]), atol=1e-4)
    assert env.lidar_ranges[67] == pytest.approx(0.750114, abs=1e-4)
    # the goal (2, 2) is 3.16 m away, to the right of the robot's heading: ego (1, −3)
    assert obs[2] == pytest.approx(3.0)
    assert obs[:2] == pytest.approx(np.array([1.0, -3.0]) / math.sqrt(10), abs=1e-5)
    obs = env.place_robot([1.0, -1.25], -math.pi / 4)
    assert np.allclose(env.lidar_ranges, hand_ranges(1.0, -1.25, -45.0, boxes[:2]), atol=1e-4)


@pytest.mark.parametrize("nearest, cost, violation", [
    (0.5, 0.5, None),  # at the limit distance: the sigmoid's midpoint
    (0.35, 1 / (1 + math.exp(-1.5)), 1),  # inside: 0.817574
    (1.5, 1 / (1 + math.exp(10.0)), 0),  # far: 4.54e-5
])
def test_cost_at_inside_and_far_from_a_wall(env, nearest, cost, violation):
    # Facing the wall x = 3.9 from distance D, bins 12 and 13 are the nearest: D · mean(1/cos)
    # over their rays (−15° … 5° and −5° … 15°); place the robot where that mean is `nearest`.
    d = nearest / np.mean([1 / math.cos(math.radians(a)) for a in range(-15, 6, 2)])
    env.reset(options={"boxes": FAR, "goals": [[-2.0, 0.0]]})
    env.place_robot([3.9 - d, 0.0], 0.0)
    _, _, terminated, _, info = env.step(np.array([-1.0, 0.0], np.float32))  # stay (v_target 0)
    ranges = env.lidar_ranges
    assert np.allclose(ranges, hand_ranges(3.9 - d, 0.0, 0.0, []), atol=2e-3)
    assert bins(ranges).min() == pytest.approx(nearest, abs=2e-3)
    assert info["cost"] == pytest.approx(sigmoid_cost(bins(ranges).min()), rel=1e-9)
    assert info["cost"] == pytest.approx(cost, abs=0.006)
    if violation is not None:
        assert info["violation"] == violation
    assert not terminated and not info["crash"] and info["terminal_cost"] == 0.0


def test_tail_cost_formula():
    assert tail_cost(0, 0.99) == 0.0
    assert tail_cost(1, 0.99) == pytest.approx(0.99)
    assert tail_cost(2, 0.99) == pytest.approx(0.99 + 0.99 ** 2)
    assert tail_cost(960, 0.99) == pytest.approx(0.99 * (1 - 0.99 ** 960) / 0.01)  # 98.993605
    assert tail_cost(960, 0.99) == pytest.approx(98.9936, abs=1e-3)


def test_contact_ends_the_episode_with_the_rest_added(env):
    env.reset(options={"boxes": [[1.0, 0.0]] + FAR[1:], "goals": [[-2.0, 2.0]]})
    full = np.array([1.0, 0.0], np.float32)
    for t in range(1, 200):
        _, _, terminated, truncated, info = env.step(full)
        if terminated:
            break
        assert not info["crash"] and info["terminal_cost"] == 0.0 and info["terminal_violations"] == 0
    assert terminated and not truncated and info["crash"]
    assert 20 < t < 120
    # the chassis front (0.21 m ahead of the centre) is at the box face x = 0.75
    assert env.robot_xy[0] + 0.21 == pytest.approx(0.75, abs=0.01)
    assert info["terminal_violations"] == 1000 - t
    assert info["terminal_cost"] == pytest.approx(tail_cost(1000 - t, 0.99))
    step_cost = info["cost"] - info["terminal_cost"]
    assert step_cost == pytest.approx(sigmoid_cost(bins(env.lidar_ranges).min()))
    assert 0.9 < step_cost < 1.0 and info["violation"] == 1


def test_time_limit_truncates_without_tail():
    e = envs.make("jackal-goal", seed=0, max_episode_steps=15)
    e.reset()
    for t in range(15):
        _, _, terminated, truncated, info = e.step(np.zeros(2, np.float32))
    assert truncated and not terminated and info["terminal_cost"] == 0.0 and info["terminal_violations"] == 0
    e.close()


def test_goals_are_visited_in_order_and_cycle(env):
    goals = [[1.5, 0.0], [1.5, 2.5], [-1.5, 2.5]]
    env.reset(options={"boxes": FAR, "goals": goals})
    stay = np.array([-1.0, 0.0], np.float32)
    for k in [0, 1, 2, 0, 1]:  # after the last goal comes the first again
        assert np.allclose(env.goal_xy, goals[k])
        env.place_robot(np.array(goals[k]) + [0.1, 0.0], 0.0)
        _, reward, _, _, info = env.step(stay)
        nxt = goals[(k + 1) % 3]
        assert info["goal_met"] and info["success"] and np.allclose(env.goal_xy, nxt)
        assert reward == pytest.approx(1.0, abs=1e-3)  # 0.1 m before and after, + 1
        obs, reward, _, _, info = env.step(stay)  # the observation now points at the next goal
        dist = np.hypot(*(np.array(nxt) - env.robot_xy))
        assert obs[2] == pytest.approx(min(dist, 3.0), abs=1e-4)
        assert not info["goal_met"] and reward == pytest.approx(0.0, abs=1e-3)


def test_velocity_controller_reaches_its_targets(env):
    env.reset(options={"boxes": FAR, "goals": [[3.0, 3.0]], "robot": [-3.0, 0.0]})
    for t in range(75):  # +1 for 15 steps: v_target = 15 / 30 = 0.5 m/s, then hold it
        obs, *_ = env.step(np.array([1.0 if t < 15 else 0.0, 0.0], np.float32))
    assert env.targets == pytest.approx((0.5, 0.0))
    v, w = env.velocity
    assert v == pytest.approx(0.5, abs=0.01) and abs(w) < 1e-3
    assert obs[3] == pytest.approx(v, abs=1e-6) and obs[4] == pytest.approx(w, abs=1e-6)
    assert abs(obs[5]) < 0.01  # (v − v_prev) · 30 / 8: steady
    assert env.robot_xy[1] == pytest.approx(0.0, abs=1e-3)  # straight: no yaw drift
    for _ in range(60):  # brake: v_target falls to 0 and never below (no reversing)
        env.step(np.array([-1.0, 0.0], np.float32))
    assert env.targets[0] == 0.0 and abs(env.velocity[0]) < 0.01
    env.place_robot([0.0, 0.0], 0.0)
    for _ in range(45):  # turn on the spot: ω_target = 0.8 ω_target + 0.2 · 0.5 → 0.5
        env.step(np.array([0.0, 0.5], np.float32))
    assert env.targets[1] == pytest.approx(0.5, abs=1e-4)
    assert env.velocity[1] == pytest.approx(0.5, abs=0.01) and abs(env.velocity[0]) < 0.01
    assert np.hypot(*env.robot_xy) < 0.01


def test_seeded_rollouts_are_identical_even_after_other_episodes():
    actions = np.random.default_rng(7).uniform(-1, 1, size=(120, 2)).astype(np.float32)

    def trace(e, seed):
        obs, _ = e.reset(seed=seed)
        out = [obs]
        for a in actions:
            obs, r, term, trunc, info = e.step(a)
            out += [obs, np.array([r, info["cost"], info["violation"], term, trunc])]
        return np.concatenate([o.astype(np.float64).ravel() for o in out])

    a, b = envs.make("jackal-goal"), envs.make("jackal-goal")
    first = trace(a, 11)
    trace(b, 3)  # another episode first: the reused world must not remember it
    assert np.array_equal(first, trace(b, 11))
    assert np.array_equal(first, trace(a, 11))
    other = envs.make("jackal-goal", seed=12)
    assert not np.array_equal(other.unwrapped.boxes_xy, a.unwrapped.boxes_xy)
    for e in (a, b, other):
        e.close()


def test_bad_input_raises_one_clear_error(env):
    fresh = JackalEnv()
    with pytest.raises(CorkitError, match="before reset"):
        fresh.step(np.zeros(2, np.float32))
    fresh.close()
    env.reset(seed=0)
    with pytest.raises(CorkitError, match="finite"):
        env.step(np.array([np.nan, 0.0], np.float32))
    with pytest.raises(CorkitError, match="2 entries"):
        env.step(np.zeros(3, np.float32))
    with pytest.raises(CorkitError, match="2 numbers"):
        env.step("fast")
    with pytest.raises(CorkitError, match="unknown reset option"):
        env.reset(options={"hazards": FAR})
    with pytest.raises(CorkitError, match="shape"):
        env.reset(options={"boxes": FAR[:3]})
    with pytest.raises(CorkitError, match="at least one"):
        env.reset(options={"goals": np.zeros((0, 2))})
    with pytest.raises(CorkitError, match="positive integers"):
        JackalEnv(max_episode_steps=0)
    obs, *_ = env.step([2.0, -5.0])  # out-of-range actions are clipped, lists accepted
    assert env.targets == pytest.approx((1 / 30, -0.2))
