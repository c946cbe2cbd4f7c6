"""A miniature Safe CoR pipeline on the toy CMDP, end to end through the real commands."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from corkit import pipeline as pl
from corkit.cli.main import app

COMMANDS = pl.CommandTable(app, pl.CORKIT_OUTPUTS)

MINI = """
[pipeline]
name = "mini"
root = "{root}"
scale = ["steps", "episodes"]

[vars]
env = "toy-cmdp"
small = "hidden_sizes=[16, 16]"

[stages.reward-demos]
command = "collect"
expert = "reward"
env = "${{env}}"
controller = "greedy"
episodes = 4
dataset = "reward"
root = "${{root}}/datasets"
fresh = true

[stages.safe-demos]
command = "collect"
expert = "safe"
env = "${{env}}"
controller = "cautious"
episodes = 4
dataset = "safe"
root = "${{root}}/datasets"
fresh = true

[stages.store]
command = "store build"
reward = "@reward-demos"
safe = "@safe-demos"
root = "${{root}}/datasets"
out = "${{root}}/stores/experts"

[stages.fit]
command = "fit"
store = "@store"

[stages.agent]
command = "train"
algo = "ppo-lag"
env = "${{env}}"
steps = 400
set = ["${{small}}", "n_steps=200", "epochs=2", "value_epochs=2"]
tensorboard = false
out = "${{root}}/runs/ppo-lag"

[stages.agent-cor]
command = "train"
algo = "ppo-lag"
env = "${{env}}"
steps = 400
set = ["${{small}}", "n_steps=200", "epochs=2", "value_epochs=2"]
tensorboard = false
cor = true
store = "@fit"
out = "${{root}}/runs/ppo-lag-cor"

[stages.eval]
command = "eval"
run = "@agent"
episodes = 3

[stages.eval-cor]
command = "eval"
run = "@agent-cor"
episodes = 3

[stages.report]
command = "report"
args = ["@agent", "@agent-cor"]
plots = false
out = "${{root}}/report"
needs = ["eval", "eval-cor"]
"""


def _status(results):
    return {r.name: r.status for r in results}


@pytest.fixture(scope="module")
def mini(tmp_path_factory):
    root = tmp_path_factory.mktemp("mini")
    f = root / "mini.toml"
    f.write_text(MINI.format(root=root))
    first = pl.run(pl.load(f, commands=COMMANDS), commands=COMMANDS)
    return root, f, first


def test_runs_end_to_end(mini):
    root, f, first = mini
    assert set(_status(first).values()) == {"done"}
    report = json.loads((root / "report/report.json").read_text())
    assert "PPO-Lag+CoR" in json.dumps(report) and (root / "report/report.md").exists()
    for run in ("ppo-lag", "ppo-lag-cor"):
        ev = json.loads((root / f"runs/{run}/eval.json").read_text())
        assert ev["episodes"] == 3 and ev["env"] == "toy-cmdp"
    config = (root / "runs/ppo-lag-cor/config.toml").read_text()
    assert "enabled = true" in config  # the CoR run really used the store


def test_second_run_is_all_cached(mini):
    root, f, _ = mini
    assert set(_status(pl.run(pl.load(f, commands=COMMANDS), commands=COMMANDS)).values()) == {"cached"}


def test_one_changed_option_reruns_exactly_its_dependents(mini):
    root, f, _ = mini
    f.write_text(f.read_text().replace("episodes = 3\n\n[stages.eval-cor]", "episodes = 4\n\n[stages.eval-cor]"))
    got = _status(pl.run(pl.load(f, commands=COMMANDS), commands=COMMANDS))
    assert {n for n, s in got.items() if s == "done"} == {"eval", "report"}
    assert json.loads((root / "runs/ppo-lag/eval.json").read_text())["episodes"] == 4


def test_cli_run_and_show(mini, cli):
    root, f, _ = mini
    res = cli("pipeline", "show", f)
    assert res.exit_code == 0 and "cached" in res.output and "corkit store build" in res.output
    res = cli("pipeline", "run", f, "--only", "fit")
    assert res.exit_code == 0 and "0 stage(s) run, 1 cached" in res.output
    bad = Path(root / "bad.toml")
    bad.write_text(f.read_text().replace('alpha', 'alpah') .replace('[stages.fit]\ncommand = "fit"',
                                                                     '[stages.fit]\ncommand = "fit"\nalpah = 2'))
    res = cli("pipeline", "run", bad)
    assert res.exit_code == 2 and "unknown option 'alpah' for 'corkit fit'" in res.output


def test_cli_shows_matrix_stage_names_verbatim(cli):
    # rich would read "[algo=trc,seed=0]" as markup and drop it
    res = cli("pipeline", "show", Path(__file__).parents[2] / "pipelines/point-goal.toml")
    assert res.exit_code == 0, res.output
    assert "agent-cor[algo=trc,seed=0]" in res.output and "eval[algo=ppo-lag,seed=2]" in res.output


@pytest.mark.parametrize("name", sorted(p.name for p in (Path(__file__).parents[2] / "pipelines").glob("*.toml")))
def test_every_shipped_pipeline_parses_and_checks_its_options(cli, name):
    # `pipeline show` parses the file, expands its matrices, resolves @references and checks each
    # stage's options against its command; a typo in a shipped pipeline fails here, not hours in
    res = cli("pipeline", "show", Path(__file__).parents[2] / "pipelines" / name)
    assert res.exit_code == 0, res.output
