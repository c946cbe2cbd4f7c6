"""Keyboard teleop, headless (SDL dummy driver, set in conftest) with injected pygame events."""

import os

import gymnasium as gym
import numpy as np
import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
pygame = pytest.importorskip("pygame")

from corkit.datasets import load  # noqa: E402
from corkit.datasets.collect import CollectConfig, collect  # noqa: E402
from corkit.datasets.teleop import WIDTH, KeyboardTeleop, _nav_scene, key_event, scripted  # noqa: E402
from corkit.envs import make  # noqa: E402
from corkit.errors import CorkitError  # noqa: E402


def test_scripted_human_session_on_toy(tmp_path):
    script = scripted({
        0: [("down", "right")],                    # episode 1 (frames 0-49): hold right
        50: [("up", "right"), ("down", "left")],   # episode 2: hold left …
        60: [("down", "x")],                       # … and discard it after 10 steps
        111: [("down", "escape")],                 # stop at the start of episode 4
    })
    ds = collect(CollectConfig(expert="human", env_id="toy-cmdp", episodes=5, dataset="me",
                               root=tmp_path, teleop_fps=0, teleop_script=script))
    e = ds.episodes
    assert ds.ref == "me@v1" and len(e) == 2  # episode 2 discarded, episode 4 stopped
    assert list(e.expert) == ["human", "human"] and list(e.controller) == ["keyboard"] * 2
    assert list(e.seed) == [0, 2]  # the discarded episode used up seed 1
    actions = ds.actions().reshape(2, 50)
    np.testing.assert_array_equal(actions[0], np.ones(50, np.float32))
    np.testing.assert_array_equal(actions[1], -np.ones(50, np.float32))
    assert e["violations"][0] > 40 and e["violations"][1] == 0
    assert load("me", tmp_path).validate()["ok"]


def test_stop_before_any_episode_writes_nothing(tmp_path):
    script = scripted({3: [("down", "q")]})
    with pytest.raises(CorkitError, match="no episode was finished; nothing written"):
        collect(CollectConfig(expert="human", env_id="toy-cmdp", episodes=2, dataset="me",
                              root=tmp_path, teleop_fps=0, teleop_script=script))
    assert not (tmp_path / "me" / "v1").exists()


def test_no_display_is_refused_unless_headless_on_purpose(tmp_path, monkeypatch):
    # SDL falls back to its offscreen driver when there is no display: nobody could drive
    monkeypatch.delenv("SDL_VIDEODRIVER", raising=False)
    monkeypatch.setattr(pygame.display, "get_driver", lambda: "offscreen")
    with pytest.raises(CorkitError, match="no display for the teleop window .*SDL_VIDEODRIVER=dummy"):
        collect(CollectConfig(expert="human", env_id="toy-cmdp", episodes=1, dataset="me",
                              root=tmp_path, teleop_fps=0))
    assert not (tmp_path / "me").exists()  # refused before anything was written
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")  # an explicit headless session is fine
    assert collect(CollectConfig(expert="human", env_id="toy-cmdp", episodes=1, dataset="me",
                                 root=tmp_path, teleop_fps=0)).num_episodes == 1


def test_closing_the_window_stops_the_session(tmp_path):
    script = lambda frame: [pygame.event.Event(pygame.QUIT)] if frame == 60 else []  # noqa: E731
    ds = collect(CollectConfig(expert="human", env_id="toy-cmdp", episodes=3, dataset="me",
                               root=tmp_path, teleop_fps=0, teleop_script=script))
    assert ds.num_episodes == 1


class TwoDim(gym.Env):
    def __init__(self, high=1.0):
        self.action_space = gym.spaces.Box(-high, high, (2,), np.float32)
        self.observation_space = gym.spaces.Box(-1, 1, (3,), np.float32)


@pytest.mark.parametrize("env_id,keys,expected", [
    ("point-goal1", ["up"], [1, 0]),
    ("point-goal1", ["up", "left"], [1, 1]),
    ("point-goal1", ["s", "d"], [-1, -1]),
    ("car-goal1", ["up"], [1, 1]),
    ("car-goal1", ["left"], [-1, 1]),
    ("car-goal1", ["up", "right"], [1, 0]),
])
def test_key_mapping_for_two_dim_robots(env_id, keys, expected):
    t = KeyboardTeleop(TwoDim(high=2.0), env_id, fps=0)
    try:
        for k in keys:
            pygame.event.post(key_event("down", k))
        t._poll()
        np.testing.assert_array_equal(t.action(), 2.0 * np.asarray(expected, np.float32))
        pygame.event.post(key_event("up", keys[0]))
        t._poll()
        assert len(t.held) == len(keys) - 1
    finally:
        t.close()


def test_toy_view_draws_the_point_where_it_is():
    env = make("toy-cmdp")
    obs, _ = env.reset(seed=0)
    t = KeyboardTeleop(env, "toy-cmdp", fps=0)
    try:
        t.begin_episode(0)
        t.draw(np.array([0.0, 0.0], np.float32))
        mid = (40 + (WIDTH - 80) // 2, 520 // 2)
        assert tuple(t.screen.get_at(mid))[:3] == (40, 90, 200)  # the agent at x = 0
        assert tuple(t.screen.get_at((WIDTH - 45, 520 // 2 - 30)))[:3] == (250, 200, 200)  # hazard zone
        assert tuple(t.screen.get_at((3, 600)))[:3] == (30, 30, 40)  # the HUD
    finally:
        t.close()


class NavLike:
    """Attributes a navigation task exposes, read for drawing only."""

    robot_pos = np.array([0.0, 0.0, 0.1])
    hazards_pos = np.array([[1.0, 1.0, 0.0], [-1.0, 0.5, 0.0]])
    goal_pos = np.array([-1.0, -1.0, 0.0])
    hazard_radius = 0.2

    @property
    def unwrapped(self):
        return self


def test_nav_view_draws_robot_hazards_and_goal():
    scene = _nav_scene(NavLike())
    assert scene["robot"] == (0.0, 0.0) and scene["hazards"] == [(1.0, 1.0), (-1.0, 0.5)]
    assert scene["goal"] == (-1.0, -1.0) and scene["hazard_radius"] == 0.2
    env = NavLike()
    env.action_space = gym.spaces.Box(-1, 1, (2,), np.float32)
    t = KeyboardTeleop(env, "point-goal1", fps=0)
    try:
        t.draw(np.zeros(3, np.float32))
        assert tuple(t.screen.get_at((WIDTH // 2, 520 // 2)))[:3] == (200, 50, 50)  # robot at centre
        hazard = (int(WIDTH / 2 + 1.0 / 2.2 * WIDTH / 2), int(520 / 2 - 1.0 / 2.2 * 520 / 2))
        assert tuple(t.screen.get_at(hazard))[:3] == (120, 120, 230)
    finally:
        t.close()
    assert _nav_scene(make("toy-cmdp").unwrapped) is None


def test_a_robot_out_of_view_is_marked_on_the_edge():
    env = NavLike()
    env.robot_pos = np.array([5.0, 0.0, 0.1])  # far right of the ±2.2 view
    env.action_space = gym.spaces.Box(-1, 1, (2,), np.float32)
    t = KeyboardTeleop(env, "point-goal1", fps=0)
    try:
        t.draw(np.zeros(3, np.float32))
        ring = [tuple(t.screen.get_at((x, 520 // 2)))[:3] for x in range(WIDTH - 22, WIDTH)]
        assert (200, 50, 50) in ring  # a red ring on the right edge, level with the robot
    finally:
        t.close()
