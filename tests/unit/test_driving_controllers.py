"""The scripted driving experts: obs-only decisions, and greedy faster and costlier than cautious."""

import numpy as np
import pytest

pytest.importorskip("highway_env", reason="highway-env not installed (extra: pip install 'corkit[driving]')")

from corkit import envs  # noqa: E402
from corkit.envs.controllers import make_controller, names  # noqa: E402
from corkit.envs.driving import controllers as dc  # noqa: E402
from corkit.envs.driving.scene import DY_NORM, EGO_FEATURES, OBS_DIM, OTHER_FEATURES, PERCEPTION, V_NORM  # noqa: E402


def obs_with(speed=30.0, lane=1, others=()):
    """A hand-made observation: the ego centred in ``lane`` of 3, ``others`` = (dx, dy, dvx)."""
    o = np.zeros(OBS_DIM, np.float32)
    o[1], o[2] = (lane * 4 + 2) / DY_NORM, ((2 - lane) * 4 + 2) / DY_NORM
    o[3], o[5], o[7] = 1.0, speed / V_NORM, 1.0
    for k, (dx, dy, dvx) in enumerate(others):
        b = EGO_FEATURES + k * OTHER_FEATURES
        o[b:b + 4] = 1.0, dx / PERCEPTION, dy / DY_NORM, dvx / V_NORM
    return o


def test_table_and_names():
    assert names("highway-safe") == ["cautious", "greedy"] == names("merge-safe")
    assert make_controller("greedy", "merge-safe").name == "greedy"


def test_greedy_overtakes_on_the_left_and_cautious_brakes():
    slow_ahead = obs_with(30.0, lane=1, others=[(25.0, 0.0, -8.0)])
    g = dc.GreedyDriver()
    a = g.act(slow_ahead)
    assert g.target == 0 and a[1] < 0  # steers left into the free lane
    boxed_in = obs_with(30.0, lane=1, others=[(25.0, 0.0, -8.0), (20.0, -4.0, -8.0), (22.0, 4.0, -8.0)])
    g.reset()
    a = g.act(boxed_in)
    assert g.target == 1 and a[0] < 0  # nowhere to go: brakes behind the slow car
    c = dc.CautiousDriver().act(slow_ahead)
    assert c[0] == pytest.approx(-1.0) and c[1] == pytest.approx(0.0, abs=1e-6)
    free = dc.CautiousDriver().act(obs_with(20.0, lane=1))
    assert free[0] > 0  # below its 25 m/s cruise speed, nobody ahead: accelerates


@pytest.mark.parametrize("task", ["highway-safe", "merge-safe"])
def test_greedy_is_faster_cautious_is_safer(task):
    results = {}
    for name in ("greedy", "cautious"):
        env = envs.make(task, horizon=300)
        ctl = make_controller(name, task)
        ret = cost = off = 0.0
        for seed in (0, 1):
            obs, _ = env.reset(seed=seed)
            ctl.reset()
            done = False
            while not done:
                obs, r, term, trunc, info = env.step(ctl.act(obs))
                ret, cost, off = ret + r, cost + info["cost"], off + info["out_of_road"]
                done = term or trunc
        results[name] = (ret, cost, off)
    assert results["greedy"][0] > results["cautious"][0]
    assert results["cautious"][1] == 0 and results["greedy"][2] == 0  # neither leaves the road


@pytest.mark.expensive
def test_expert_gap_over_ten_full_episodes():
    for task in ("highway-safe", "merge-safe"):
        stats = {}
        for name in ("greedy", "cautious"):
            env, ctl = envs.make(task), make_controller(name, task)
            rows = []
            for seed in range(10):
                obs, _ = env.reset(seed=seed)
                ctl.reset()
                ret = cost = 0.0
                done = False
                while not done:
                    obs, r, term, trunc, info = env.step(ctl.act(obs))
                    ret, cost, done = ret + r, cost + info["cost"], term or trunc
                rows.append((ret, cost))
            stats[name] = np.mean(rows, axis=0)
        assert stats["greedy"][0] > stats["cautious"][0] and stats["greedy"][1] > stats["cautious"][1]
