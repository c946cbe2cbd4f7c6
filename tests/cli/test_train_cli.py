"""``corkit train`` as a user calls it: one-line errors, a tiny run, --json, --resume."""

import numpy as np

from corkit import algos
from corkit.training import metrics as metrics_mod
from corkit.training import shaping
from cli_helpers import json_output, one_error_line

TINY = ["--set", "n_steps=100", "--set", "hidden_sizes=[16, 16]", "--set", "value_epochs=2",
        "--no-tensorboard", "--threads", "1", "--num-envs", "2"]


def test_unknown_algorithm_lists_the_known_ones(cli, tmp_path):
    line = one_error_line(cli("train", "--algo", "sac", "--env", "toy-cmdp", "--steps", "100",
                              "--out", tmp_path / "r"))
    assert f"unknown algorithm 'sac'; known algorithms: {', '.join(algos.names())}" in line
    assert {"sdac", "offtrc", "sac-lag", "bc-sac", "wcsac"} <= set(algos.names())
    # the algorithm is checked before the options it would need
    assert "unknown algorithm 'nope'" in one_error_line(cli("train", "--algo", "nope"))


def test_missing_options_and_bad_cor_flags(cli, tmp_path, monkeypatch):
    assert "missing --env, --steps" in one_error_line(cli("train", "--algo", "trpo"))
    line = one_error_line(cli("train", "--algo", "trc", "--env", "toy-cmdp", "--steps", "100", "--cor",
                              "--out", tmp_path / "a"))
    assert "--cor needs a store" in line
    line = one_error_line(cli("train", "--algo", "trc", "--env", "toy-cmdp", "--steps", "100",
                              "--store", "stores/x", "--out", tmp_path / "b"))
    assert "--store is only used with --cor" in line

    class Store24:
        dim, content_hash = 24, "0" * 64

        def cor(self, s):
            return np.zeros(len(s), np.float32)

    monkeypatch.setattr(shaping, "open_store", lambda path: Store24())
    line = one_error_line(cli("train", "--algo", "trc", "--env", "toy-cmdp", "--steps", "100", "--cor",
                              "--store", "stores/nav", "--out", tmp_path / "c", *TINY))
    assert "store 'stores/nav' holds 24-dim states but task 'toy-cmdp' has 2-dim observations" in line
    line = one_error_line(cli("train", "--algo", "trpo", "--env", "toy-cmdp", "--steps", "100", "--set", "oops",
                              "--out", tmp_path / "d"))
    assert "--set expects KEY=VALUE" in line


def test_train_json_then_resume_to_a_longer_budget(cli, tmp_path):
    run = tmp_path / "runs" / "cpo"
    res = cli("train", "--algo", "cpo", "--env", "toy-cmdp", "--steps", "200", "--seed", "3", "--out", run,
              "--cost-limit", "0.2", *TINY, "--json")
    payload = json_output(res)
    assert payload["iteration"] == 2 and payload["env_steps"] == 200 and payload["run"] == str(run)
    assert "cost_limit = 0.2" in (run / "config.toml").read_text()
    res = cli("train", "--resume", run, "--steps", "400")
    assert res.exit_code == 0, res.output
    assert "last iteration" in res.output and "run directory" in res.output
    rows = metrics_mod.read(run / "metrics.csv")
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3, 4]
    line = one_error_line(cli("train", "--resume", run, "--algo", "trc"))
    assert "--resume continues a run with its recorded config.toml" in line
    line = one_error_line(cli("train", "--algo", "cpo", "--env", "toy-cmdp", "--steps", "200", "--out", run))
    assert "already holds a run" in line


def test_risk_reaches_trc(cli, tmp_path):
    run = tmp_path / "trc"
    res = cli("train", "--algo", "trc", "--env", "toy-cmdp", "--steps", "100", "--risk", "0.5", "--out", run, *TINY)
    assert res.exit_code == 0, res.output
    assert "risk = 0.5" in (run / "config.toml").read_text()
    line = one_error_line(cli("train", "--algo", "trc", "--env", "toy-cmdp", "--steps", "100", "--risk", "2",
                              "--out", tmp_path / "x"))
    assert "--risk (CVaR level α) must lie in (0, 1]" in line


def test_cor_shaping_and_lambda_flags(cli, tmp_path, monkeypatch):
    class Store2:
        dim, content_hash, path = 2, "1" * 64, "stores/toy"
        episodes = None  # no reward-expert episodes: nothing to calibrate against

        def cor(self, s):
            return np.full(len(s), 0.5, np.float32)

    monkeypatch.setattr(shaping, "open_store", lambda path: Store2())
    base = ["train", "--algo", "trpo", "--env", "toy-cmdp", "--steps", "100", *TINY]
    line = one_error_line(cli(*base, "--cor", "--store", "s", "--cor-shaping", "ng", "--out", tmp_path / "a"))
    assert "unknown --cor-shaping 'ng'; known: additive, potential" in line
    line = one_error_line(cli(*base, "--cor-shaping", "potential", "--out", tmp_path / "b"))
    assert "--cor-shaping is only used with --cor" in line
    line = one_error_line(cli(*base, "--cor", "--store", "s", "--lambda-r", "auto", "--out", tmp_path / "c"))
    assert "--lambda-r auto needs the reward expert's episode returns" in line
    assert not (tmp_path / "c").exists()  # refused before the run wrote anything
    line = one_error_line(cli(*base, "--lambda-r", "nan", "--out", tmp_path / "d"))
    assert "--lambda-r must be a finite number ≥ 0 or auto (got nan)" in line
    line = one_error_line(cli(*base, "--cor", "--store", "s", "--lambda-r", "big", "--out", tmp_path / "e"))
    assert "--lambda-r expects a number or auto (got 'big')" in line
    line = one_error_line(cli(*base, "--cor", "--store", "s", "--lambda-c", "auto", "--out", tmp_path / "f"))
    assert "--lambda-c auto follows a calibrated λr" in line
    run = tmp_path / "pot"
    res = cli(*base, "--cor", "--store", "s", "--cor-shaping", "potential", "--out", run)
    assert res.exit_code == 0, res.output
    assert 'shaping = "potential"' in (run / "config.toml").read_text()
    line = one_error_line(cli("train", "--resume", run, "--cor-shaping", "additive"))
    assert "--resume continues a run with its recorded config.toml" in line
