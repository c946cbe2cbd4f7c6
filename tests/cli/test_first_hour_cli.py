"""What a newcomer meets in the first hour: a bound on evaluations that would run for days,
no silent no-op training, the keys --set takes, cost defined against CV, and a damaged store
named by the same hash everywhere."""

import json

import pytest
from cli_helpers import one_error_line

from corkit.reporting.format import COST_VS_CV
from tests.cli.test_eval_cli import ToyPolicy


@pytest.fixture
def toy_run(tmp_path, monkeypatch):
    run = tmp_path / "runs" / "toy"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "iter-000001.pt").write_bytes(b"x")
    monkeypatch.setattr("corkit.evaluate.policy.load_policy", lambda path: ToyPolicy())
    return run


def test_eval_bounds_the_episodes_and_defines_cost_against_cv(cli, toy_run):
    line = one_error_line(cli("eval", "--run", toy_run, "--episodes", "100000000"))
    assert line == ("error: --episodes 100,000,000 is more than the 100,000 corkit runs (already hours of "
                    "rollouts on a 1000-step task); the paper's tables use 100")
    assert not (toy_run / "eval.json").exists()
    res = cli("eval", "--run", toy_run, "--episodes", "2", "--num-envs", "1")
    assert res.exit_code == 0 and COST_VS_CV in " ".join(res.output.split()), res.output
    assert "eval toy-cmdp:" not in res.output  # a short piped eval prints no progress lines


def test_a_long_piped_eval_prints_progress_lines(cli, toy_run, monkeypatch):
    from corkit.cli import eval as eval_cli

    monkeypatch.setattr(eval_cli._PipedProgress, "FIRST_S", 0.0)
    monkeypatch.setattr(eval_cli._PipedProgress, "EVERY_S", 3600.0)
    res = cli("eval", "--run", toy_run, "--episodes", "4", "--num-envs", "2", "--no-save")
    assert res.exit_code == 0, res.output
    progress = [ln for ln in res.output.splitlines() if ln.startswith("eval toy-cmdp:")]
    assert progress == ["eval toy-cmdp: 2 of at most 200 env steps (1%) in 0 s"]


TINY = ["--set", "n_steps=100", "--set", "hidden_sizes=[16, 16]", "--no-tensorboard", "--threads", "1",
        "--num-envs", "1"]


def test_lambda_options_without_cor_are_refused_not_written(cli, tmp_path):
    out = tmp_path / "r"
    for args, flags in ((["--lambda-r", "0.5"], "--lambda-r is"),
                        (["--lambda-c", "0.5", "--lambda-fraction", "0.3"], "--lambda-c/--lambda-fraction are")):
        line = one_error_line(cli("train", "--algo", "ppo-lag", "--env", "toy-cmdp", "--steps", "100",
                                  "--out", out, *args))
        assert line == f"error: {flags} only used with --cor; add --cor to shape with CoR"
    assert not out.exists()
    for cor in ([], ["--cor", "--store", tmp_path / "s"]):  # a bad value is said first, either way
        line = one_error_line(cli("train", "--algo", "ppo-lag", "--env", "toy-cmdp", "--steps", "100", *cor,
                                  "--lambda-r", "nan", "--out", out))
        assert line == "error: --lambda-r must be a finite number ≥ 0 or auto (got nan)"
    assert not out.exists()


def test_set_help_lists_the_algorithms_keys(cli):
    res = cli("train", "--algo", "sdac", "--set", "help")
    assert res.exit_code == 0, res.output
    rows = {ln.split("│")[1].strip(): ln.split("│")[2].strip() for ln in res.output.splitlines() if ln.count("│") == 3}
    assert rows["warmup_steps"] == "10000" and "cost_limit" not in rows and "key" not in rows
    assert "the cost limit is a run option: --cost-limit" in res.output
    import typer

    from corkit.cli.main import app

    option = next(p for p in typer.main.get_command(app).commands["train"].params if "--set" in p.opts)
    assert option.help.endswith("`--algo A --set help` lists A's keys with their defaults.")
    line = one_error_line(cli("train", "--set", "help"))
    assert line.startswith("error: --set help lists an algorithm's hyperparameters: add --algo (one of bc-sac")


def test_a_run_inside_the_warm_up_warns_first_and_says_no_update_happened(cli, tmp_path):
    res = cli("train", "--algo", "sdac", "--env", "toy-cmdp", "--steps", "300", "--out", tmp_path / "sd",
              "--set", "warmup_steps=1000", "--set", "batch_size=100", *TINY)
    assert res.exit_code == 0, res.output
    lines = [" ".join(ln.split()) for ln in res.output.splitlines()]
    assert lines[0] == ("warning: sdac learns only after 1,000 env steps of random actions (warmup_steps); this "
                        "run's 300 end before its first update: give more --steps or --set warmup_steps=N")
    assert ("no update happened: all 300 env steps were warm-up (random actions), so the policy is untrained "
            "and its statistics are nan") in lines
    # past the warm-up: neither line
    res = cli("train", "--algo", "sdac", "--env", "toy-cmdp", "--steps", "300", "--out", tmp_path / "sd2",
              "--set", "warmup_steps=100", "--set", "batch_size=100", *TINY)
    assert res.exit_code == 0 and "warm-up" not in res.output and "warning" not in res.output, res.output
    assert "ep_cost = the task's per-step cost summed over an episode" in " ".join(res.output.split())


def test_a_damaged_store_file_is_named_by_the_same_hashes_everywhere(cli, tmp_path):
    from tests.unit.store_helpers import build

    build(tmp_path, name="st", dim=2)
    store = tmp_path / "st"
    assert cli("fit", "--store", store).exit_code == 0
    states = store / "reward_states.npy"
    data = bytearray(states.read_bytes())
    data[len(data) // 2] ^= 1  # one flipped bit in the matrix (the sampled fingerprint sees it)
    states.write_bytes(bytes(data))
    entry = json.loads((store / "manifest.json").read_text())["files"]["reward_states.npy"]
    from corkit.store.layout import sha256_file

    expected = (f"error: store {store}: reward_states.npy does not match its manifest hash (expected "
                f"{entry['sha256'][:12]}…, found {sha256_file(states)[:12]}…); rebuild it with `corkit store build`")
    assert one_error_line(cli("store", "show", store)) == expected
    assert one_error_line(cli("fit", "--store", store)) == expected
    assert one_error_line(cli("train", "--algo", "ppo-lag", "--env", "toy-cmdp", "--steps", "100", "--cor",
                              "--store", store, "--out", tmp_path / "r", *TINY)) == expected
