"""`corkit eval` as a user runs it (the policy loader is replaced by a fake toy policy)."""

import json

import numpy as np
import pandas as pd
import pytest
from cli_helpers import one_error_line


class ToyPolicy:
    env_id, obs_dim, act_dim, policy_id, content_hash = "toy-cmdp", 2, 1, "fake", "abc"

    def act(self, obs, deterministic=True):
        return np.clip((-0.5 - np.atleast_2d(obs)[:, :1]) / 0.25, -1, 1).astype(np.float32)


@pytest.fixture
def run_dir(tmp_path, monkeypatch):
    run = tmp_path / "runs" / "toy"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "iter-000001.pt").write_bytes(b"x")
    monkeypatch.setattr("corkit.evaluate.policy.load_policy", lambda path: ToyPolicy())
    return run


def test_eval_run_prints_table_and_writes_eval_json(cli, run_dir):
    res = cli("eval", "--run", run_dir, "--episodes", "6", "--num-envs", "3", "--seed", "1")
    assert res.exit_code == 0, res.output
    assert "Cost (≤ 12.5)" in res.output and "Score" in res.output and "95% CI" in res.output
    payload = json.loads((run_dir / "eval.json").read_text())
    assert payload["episodes"] == 6 and payload["seed"] == 1 and payload["num_envs"] == 3
    cost = np.mean([r["cost"] for r in payload["per_episode"]])
    assert payload["cost"]["mean"] == pytest.approx(cost)
    assert f"{cost:.4g}" in res.output  # the table shows what eval.json holds


def test_eval_json_to_stdout_is_deterministic(cli, run_dir):
    a = cli("eval", "--run", run_dir, "-n", "3", "--json", "--no-save")
    b = cli("eval", "--run", run_dir, "-n", "3", "--json", "--num-envs", "1", "--no-save")
    assert a.exit_code == 0 and b.exit_code == 0, a.output + b.output
    assert a.stdout.startswith("{")  # no blank line from the (hidden) progress bar
    pa, pb = json.loads(a.output), json.loads(b.output)
    assert pa["per_episode"] == pb["per_episode"] and not (run_dir / "eval.json").exists()


def test_eval_random_policy_on_a_task(cli, tmp_path):
    res = cli("eval", "--random", "--env", "toy-cmdp", "-n", "4", "--seed", "3", "--out", tmp_path / "r.json")
    assert res.exit_code == 0, res.output
    assert "random on toy-cmdp (4 episodes × 50 steps, stochastic, seed 3)" in res.output
    payload = json.loads((tmp_path / "r.json").read_text())
    assert payload["policy_id"] == "uniform-random" and payload["episodes"] == 4
    assert "--random needs --env TASK" in one_error_line(cli("eval", "--random"))


def test_eval_bad_inputs(cli, run_dir, tmp_path):
    assert "--episodes must be at least 1 (got 0)" in one_error_line(cli("eval", "--run", run_dir, "--episodes", "0"))
    (tmp_path / "bare" / "checkpoints").mkdir(parents=True)
    assert "has no checkpoints" in one_error_line(cli("eval", "--run", tmp_path / "bare"))
    assert "unknown task id 'nope'" in one_error_line(cli("eval", "--run", run_dir, "--env", "nope"))
    assert "exactly one of" in one_error_line(cli("eval"))
    # an unwritable --out is refused before any episode runs, and nothing is written
    assert "is a folder; give a file path" in one_error_line(cli("eval", "--run", run_dir, "--out", tmp_path))
    (tmp_path / "afile").write_text("x")
    line = one_error_line(cli("eval", "--run", run_dir, "--out", tmp_path / "afile" / "e.json"))
    assert "is not a writable folder; choose another --out" in line
    assert not (run_dir / "eval.json").exists()


def test_eval_checkpoint_with_other_obs_dim(cli, run_dir, monkeypatch):
    class Wide(ToyPolicy):
        obs_dim = 24

    monkeypatch.setattr("corkit.evaluate.policy.load_policy", lambda path: Wide())
    line = one_error_line(cli("eval", "--checkpoint", run_dir / "checkpoints" / "iter-000001.pt", "-n", "1"))
    assert "expects 24-dim observations but task 'toy-cmdp' gives 2" in line


def test_eval_dataset_per_expert_kind(cli, monkeypatch):
    class FakeDataset:
        episodes = pd.DataFrame({
            "expert": ["reward_expert", "safe_expert", "safe_expert"], "env_id": ["toy-cmdp"] * 3,
            "return": [30.0, -20.0, -24.0], "cost": [40.0, 12.0, 13.0], "violations": [25, 0, 1],
            "success": [False, True, True]})

    monkeypatch.setattr("corkit.evaluate.experts.load_dataset", lambda ref, root=None: FakeDataset())
    res = cli("eval", "--dataset", "demo@v1")
    assert res.exit_code == 0, res.output
    assert "Reward expert" in res.output and "Safe expert" in res.output and "-22 ± 2.8" in res.output
    res = cli("eval", "--dataset", "demo@v1", "--json")
    assert json.loads(res.output)["experts"]["reward_expert"]["score"]["mean"] == 30.0 - 5 * 40.0


def test_bench_eval_reports_a_ratio_on_toy(cli):
    res = cli("bench", "eval", "--env", "toy-cmdp", "-n", "2", "--num-envs", "2", "--raw-episodes", "1",
              "--hidden", "8", "--json")
    assert res.exit_code == 0, res.output
    r = json.loads(res.output)
    assert r["env"] == "toy-cmdp" and r["eval_steps"] == 100 and r["raw_steps"] == 50
    assert r["ratio_eval_vs_raw"] == pytest.approx(r["eval_steps_per_s"] / r["raw_steps_per_s"])
    assert r["policy_calls"] == 50 and 0 < r["policy_share"] <= 1
