"""``corkit bench train``: the training rate against the raw env rate, per algorithm."""

import pytest

from cli_helpers import json_output, one_error_line


@pytest.mark.parametrize("algo, sets, warmup", [
    ("ppo-lag", ["n_steps=200", "value_epochs=2"], 0),
    ("sdac", ["n_steps=200", "warmup_steps=400", "batch_size=400", "replay_size=2000", "value_epochs=2"], 1),
])
def test_bench_train_reports_ratios_and_phases(cli, algo, sets, warmup):
    args = ["bench", "train", "--algo", algo, "--env", "toy-cmdp", "--steps", "800", "--raw-steps", "500",
            "--hidden", "16", "--threads", "1", "--num-envs", "2", "--json"]
    r = json_output(cli(*args, *[x for s in sets for x in ("--set", s)]))
    assert r["algo"] == algo and r["env"] == "toy-cmdp"
    assert r["warmup_iterations"] == warmup and r["iterations"] == 4 - warmup
    assert r["train_steps"] == 200 * r["iterations"]
    assert r["train_steps_per_s"] > 0 and r["raw_env_steps_per_s"] > 0
    assert r["train_vs_raw"] == pytest.approx(r["train_steps_per_s"] / r["raw_env_steps_per_s"])
    assert r["train_vs_trainer_env"] == pytest.approx(r["train_steps_per_s"] / r["trainer_env_steps_per_s"])
    assert r["trainer_env_steps_per_s"] == max(r["trainer_env_bursts_steps_per_s"])
    assert len(r["raw_bursts_steps_per_s"]) == len(r["trainer_env_bursts_steps_per_s"]) == 1 + 4  # before training and after each iteration
    assert 0 < r["update_share"] < 1 and 0 <= r["cor_share"] < 1
    update = r["targets_share"] + r["critics_share"] + r["policy_step_share"]
    assert min(r["targets_share"], r["critics_share"], r["policy_step_share"]) > 0
    if algo == "sdac":
        assert update <= r["update_share"] + 1e-9  # timed parts of the update
    else:  # the on-policy policy step is the update's rest: the phases add up to it
        assert update == pytest.approx(r["update_share"], rel=1e-6)
    rollout = r["env_share"] + r["act_share"] + r["cor_share"] + r["bookkeeping_share"]
    assert r["env_share"] > 0 and r["act_share"] > 0
    assert rollout == pytest.approx(1 - r["update_share"], rel=1e-6)  # the rollout's parts add up


def test_bench_train_unknown_algorithm(cli):
    assert "unknown algorithm 'nope'" in one_error_line(cli("bench", "train", "--algo", "nope"))
