"""``--env module:factory``: a Gymnasium env written here, trained, collected and evaluated
through the CLI as a user would, and the one-line errors for an env that breaks the contract.

The envs are this module's own: pytest imports it as ``test_external_env``, so the CLI finds
``test_external_env:Corridor`` exactly as it finds a user's ``mypkg.tasks:make_env``.
"""

import json

import gymnasium as gym
import numpy as np
import pytest

from cli_helpers import json_output, one_error_line
from corkit import envs
from corkit.errors import CorkitError

HERE = __name__  # "test_external_env"
TINY = ["--set", "n_steps=100", "--set", "hidden_sizes=[8, 8]", "--set", "value_epochs=1",
        "--no-tensorboard", "--threads", "1", "--num-envs", "2"]


class Corridor(gym.Env):
    """x ∈ [−1, 1] moves by 0.2·a; reward x; cost 1 right of x = 0.5. It reports only the cost
    (no violation, no success), float64 observations, its episode length and threshold as
    attributes, and never ends an episode by itself: corkit adds the time limit."""

    max_episode_steps = 20
    cost_threshold = 0.1

    def __init__(self, step: float = 0.2):
        self.step_size = float(step)
        self.observation_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float64)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.x, self.t = 0.0, 0

    def _obs(self):
        return np.array([self.x, self.t / self.max_episode_steps])

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.t = float(self.np_random.uniform(-0.1, 0.1)), 0
        return self._obs(), {}

    def step(self, action):
        self.x = float(np.clip(self.x + self.step_size * float(np.asarray(action).reshape(-1)[0]), -1.0, 1.0))
        self.t += 1
        return self._obs(), self.x, False, False, {"cost": float(self.x > 0.5)}


class NoThreshold(Corridor):
    cost_threshold = None


def no_cost():
    env = Corridor()
    env.step = lambda action: (env._obs(), 0.0, False, False, {"hazard": 1.0})
    return env


def six_values():
    env = Corridor()
    env.step = lambda action: (env._obs(), 0.0, 0.0, False, False, {})  # the Safety-Gymnasium API
    return env


def not_an_env():
    return {"obs": 0}


gym.register("CorridorTimed-v0", entry_point=Corridor, max_episode_steps=12)


def test_a_user_env_trains_collects_and_evaluates_end_to_end(cli, tmp_path):
    env_id = f"{HERE}:Corridor"
    run = tmp_path / "run"
    payload = json_output(cli("train", "--algo", "ppo-lag", "--env", env_id, "--steps", "400", "--out", run,
                              *TINY, "--json"))
    # 400 steps in 100-step rollouts on 2 envs: 4 iterations, 20 episodes of corkit's 20-step limit
    assert (payload["iteration"], payload["env_steps"], payload["episodes"], payload["ep_length"]) == (4, 400, 20, 20)
    config = (run / "config.toml").read_text()
    assert f'env = "{env_id}"' in config and "cost_limit = 0.1" in config  # the env's own threshold

    res = json_output(cli("eval", "--run", run, "--episodes", "3", "--num-envs", "1", "--json", "--no-save"))
    assert (res["env"], res["episode_length"], res["cost_threshold"]) == (env_id, 20, 0.1)
    assert res["episode_cost_limit"] == pytest.approx(2.0)
    for ep in res["per_episode"]:
        assert ep["length"] == 20
        assert ep["violations"] == ep["cost"]  # no violation key: every costly step counts as one

    root = tmp_path / "datasets"
    out = json_output(cli("collect", "--expert", "reward", "--env", env_id, "--policy", run, "-n", "2",
                          "--dataset", "corridor", "--root", root, "--json"))
    assert (out["dataset"], out["env"], out["new_episodes"], out["new_frames"]) == ("corridor@v1", env_id, 2, 40)
    assert json_output(cli("datasets", "validate", "corridor", "--root", root, "--json"))["ok"] is True
    info = json.loads((root / "corridor" / "v1" / "meta" / "info.json").read_text())
    assert info["robot_type"] == env_id and info["features"]["observation.state"]["shape"] == [2]


def test_the_episode_length_and_threshold_from_the_id_or_the_gymnasium_spec(cli, tmp_path):
    s = envs.spec(f"{HERE}:Corridor?max_episode_steps=5&cost_threshold=0.3&step=0.5")
    assert (s.obs_dim, s.act_dim, s.max_episode_steps, s.cost_threshold) == (2, 1, 5, 0.3)
    env = envs.make(s.id, seed=0)
    obs, info = env.reset()
    assert obs.dtype == np.float32 and info == {"cost": 0.0, "violation": 0, "success": False}
    steps = [env.step(np.array([1.0], np.float32)) for _ in range(5)]
    assert [st[3] for st in steps] == [False] * 4 + [True]  # truncated after the id's 5 steps
    assert steps[0][4]["cost"] == 0.0 and steps[1][4] == {"cost": 1.0, "violation": 1, "success": False}
    timed = envs.spec(f"{HERE}:CorridorTimed-v0")  # gymnasium.make of an id the module registered
    assert (timed.max_episode_steps, timed.cost_threshold) == (12, 0.1)
    line = one_error_line(cli("train", "--algo", "ppo-lag", "--env", f"{HERE}:CorridorTimed-v0?max_episode_steps=30",
                              "--steps", "100", "--out", tmp_path / "r"))
    assert line == (f"error: env '{HERE}:CorridorTimed-v0?max_episode_steps=30': max_episode_steps=30 exceeds "
                    f"the 12 steps the env's own TimeLimit allows")


def test_a_missing_threshold_is_asked_for_only_where_it_is_needed(cli, tmp_path):
    env_id = f"{HERE}:NoThreshold"
    line = one_error_line(cli("train", "--algo", "ppo-lag", "--env", env_id, "--steps", "100",
                              "--out", tmp_path / "a", *TINY))
    assert line == (f"error: env '{env_id}' declares no cost threshold: give the env a `cost_threshold` "
                    f"attribute (per-step d) or add ?cost_threshold=D to the env id (for training alone, "
                    f"--cost-limit D)")
    run = tmp_path / "b"
    assert cli("train", "--algo", "ppo-lag", "--env", env_id, "--steps", "100", "--out", run, "--cost-limit",
               "0.05", *TINY).exit_code == 0
    assert "cost_limit = 0.05" in (run / "config.toml").read_text()


@pytest.mark.parametrize("factory, message", [
    ("no_cost", "env '{id}' has no 'cost' in the info its step returns (keys: hazard); corkit needs "
                "info['cost'] (a float ≥ 0) every step"),
    ("six_values", "env '{id}': step returned 6 values; corkit needs Gymnasium's 5 (obs, reward, terminated, "
                   "truncated, info) with the cost in info['cost']"),
    ("not_an_env", "env '{id}': the factory returned an object of type dict, not a gymnasium.Env"),
    ("nothing_here", "module '" + HERE + "' has no 'nothing_here' (neither a factory nor a Gymnasium id it "
                     "registers); env '{id}'"),
])
def test_an_env_that_breaks_the_contract_is_one_line(cli, tmp_path, factory, message):
    env_id = f"{HERE}:{factory}"
    for command in (["train", "--algo", "ppo-lag", "--steps", "100", "--out", tmp_path / "r"],
                    ["collect", "--expert", "reward", "--controller", "greedy", "-n", "1", "--dataset", "d",
                     "--root", tmp_path / "ds"],
                    ["envs", "check"]):
        args = [*command, env_id] if command[0] == "envs" else [*command, "--env", env_id]
        assert one_error_line(cli(*args)) == "error: " + message.format(id=env_id)
    assert not (tmp_path / "r").exists() and not (tmp_path / "ds").exists()


def test_a_module_that_does_not_import_is_one_line(cli, tmp_path):
    line = one_error_line(cli("train", "--algo", "ppo-lag", "--env", "no_such_module_xyz:make", "--steps", "100",
                              "--out", tmp_path / "r"))
    assert line == ("error: cannot import module 'no_such_module_xyz' of env 'no_such_module_xyz:make' "
                    "(No module named 'no_such_module_xyz'); put it on PYTHONPATH or run from its folder")
    with pytest.raises(CorkitError, match=r"^env ':make' is neither a corkit task id nor MODULE:FACTORY"):
        envs.spec(":make")
