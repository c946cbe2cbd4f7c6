"""Train a tiny real run on toy-cmdp, evaluate its checkpoint, report it: the whole path."""

import json

import pytest

from corkit.errors import CorkitError
from corkit.evaluate import EvalConfig, run_eval
from corkit.reporting import ReportConfig, build_report

import corkit.training as train_mod


@pytest.fixture(scope="module")
def tiny_runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    small = {"n_steps": 100, "hidden_sizes": [16, 16], "epochs": 2, "value_epochs": 2}
    for seed in (0, 1):
        train_mod.train(train_mod.TrainConfig(algo="ppo-lag", env_id="toy-cmdp", steps=200, seed=seed,
                                              out=str(root / f"ppo-{seed}"), tensorboard=False,
                                              algo_overrides=small))
    return root


def test_eval_of_a_real_checkpoint_is_deterministic_under_a_seed(tiny_runs):
    run = tiny_runs / "ppo-0"
    a = run_eval(EvalConfig(run=run, episodes=4, seed=3, num_envs=2, write_run_file=False)).payload
    b = run_eval(EvalConfig(run=run, episodes=4, seed=3, num_envs=2, write_run_file=False)).payload
    c = run_eval(EvalConfig(run=run, episodes=4, seed=4, num_envs=2, write_run_file=False)).payload
    assert a["per_episode"] == b["per_episode"] and a["per_episode"] != c["per_episode"]
    assert a["checkpoint"].endswith("iter-000002.pt") and a["policy_id"].endswith("@step200")
    s1 = run_eval(EvalConfig(run=run, episodes=4, seed=3, num_envs=2, deterministic=False,
                             write_run_file=False)).payload
    s2 = run_eval(EvalConfig(run=run, episodes=4, seed=3, num_envs=2, deterministic=False,
                             write_run_file=False)).payload
    assert s1["per_episode"] == s2["per_episode"] != a["per_episode"]


def test_checkpoint_on_a_task_with_another_obs_dim(tiny_runs):
    ckpt = tiny_runs / "ppo-0" / "checkpoints" / "iter-000002.pt"
    with pytest.raises(CorkitError, match="expects 2-dim observations but task 'point-goal1' gives 24"):
        run_eval(EvalConfig(checkpoint=ckpt, env="point-goal1", episodes=1))


def test_eval_then_report(tiny_runs, tmp_path):
    for seed in (0, 1):
        run_eval(EvalConfig(run=tiny_runs / f"ppo-{seed}", episodes=3, seed=0))
    rep = build_report(ReportConfig(runs=[tiny_runs], out=tmp_path / "rep", plots=False))
    (row,) = rep.tables[0].rows
    assert row.label == "PPO-Lag" and row.n == 2 and row.source == "eval" and row.seeds == [0, 1]
    evals = [json.loads((tiny_runs / f"ppo-{s}" / "eval.json").read_text()) for s in (0, 1)]
    assert row.cells["reward"]["mean"] == pytest.approx(sum(e["reward"]["mean"] for e in evals) / 2)
    assert row.cells["total_cv"]["mean"] is not None and "score" in [c.key for c in rep.tables[0].columns]


def test_eval_of_a_collected_dataset(tmp_path):
    from corkit.datasets import collect
    for expert, controller in (("reward", "greedy"), ("safe", "cautious")):
        collect.collect(collect.CollectConfig(expert=expert, env_id="toy-cmdp", episodes=3, dataset="toy",
                                              root=tmp_path, controller=controller, seed=1))
    out = run_eval(EvalConfig(dataset="toy@v2", datasets_root=tmp_path))
    payload = out.payload
    assert list(payload["experts"]) == ["reward_expert", "safe_expert"] and payload["episodes"] == 6
    greedy, cautious = payload["experts"]["reward_expert"], payload["experts"]["safe_expert"]
    # the greedy controller drives into the hazard; the cautious one sits at the safe optimum
    assert greedy["reward"]["mean"] > cautious["reward"]["mean"]
    assert greedy["violations"]["mean"] > 0 == cautious["violations"]["mean"]
    assert cautious["cost"]["mean"] == pytest.approx(12.5, abs=1.0)  # ≈ d·T
    assert cautious["success_rate"]["mean"] == 1.0
    rows = [r for r in payload["per_episode"] if r["expert"] == "reward_expert"]
    assert greedy["score"]["mean"] == pytest.approx(sum(r["reward"] - 5 * r["cost"] for r in rows) / 3)
