"""`corkit pipeline rekey`: a pipeline that pins values its published runs already trained with
keeps them restorable; a pin that differs from what a run ran with, or any other change, is refused."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from corkit import pipeline as pl
from corkit.cli.main import app as corkit_app
from corkit.errors import CorkitError
from corkit.pipeline.published import Published
from corkit.pipeline.rekey import rekey

CALLS: list[str] = []


def _app() -> typer.Typer:
    """train writes a corkit-like config.toml: the run's algorithm and the --set values it took
    (a missing one is what the run 'predates')."""
    app = typer.Typer()

    @app.command("train")
    def train(out: Path = typer.Option(...), algo: str = typer.Option("trc"),
              set_: list[str] = typer.Option([], "--set")):
        CALLS.append(f"train {out.name}")
        (out / "checkpoints").mkdir(parents=True)
        (out / "checkpoints" / "ck").write_text("1")
        recorded = {"log_std_init": -1.0, "hidden_sizes": [64, 64]}
        for item in set_:
            k, _, v = item.partition("=")
            recorded[k] = json.loads(v)
        lines = "".join(f"{k} = {json.dumps(v)}\n" for k, v in recorded.items())
        (out / "config.toml").write_text(f'[run]\nalgo = "{algo}"\n\n[algo]\n{lines}')
        (out / "metrics.csv").write_text("iteration,ep_reward\n1,0.5\n")

    @app.command("collect")
    def collect(root: Path = typer.Option(...), dataset: str = typer.Option(...), episodes: int = typer.Option(10)):
        CALLS.append("collect")
        root.mkdir(parents=True, exist_ok=True)
        (root / dataset).write_text(str(episodes))

    @app.command("eval")
    def evaluate(run: Path = typer.Option(...)):
        CALLS.append(f"eval {run.name}")
        (run / "eval.json").write_text(json.dumps({"reward": {"mean": 1.0}}))

    return app


def _table() -> pl.CommandTable:
    return pl.CommandTable(_app(), {"train": pl.Artefact(lambda o, a: str(o["out"]), creates=lambda o: o["out"]),
                                    "collect": pl.Artefact(lambda o, a: str(Path(o["root"]) / o["dataset"])),
                                    "eval": pl.Artefact(lambda o, a: str(Path(o["run"]) / "eval.json"))})


PIPE = """
[pipeline]
name = "sweep"
root = "{root}"
results = "{results}"

[stages.expert]
command = "train"
algo = "trc"
set = [{expert_set}]
out = "${{root}}/expert"

[stages.demos]
command = "collect"
episodes = 10
root = "${{root}}/datasets"
dataset = "demos"

[stages.cell]
command = "train"
matrix = {{ seed = [0, 1] }}
algo = "ppo-lag"
set = [{cell_set}]
out = "${{root}}/runs/cell-s${{seed}}"
needs = ["expert", "demos"]

[stages.eval-cell]
command = "eval"
matrix = {{ seed = [0, 1] }}
run = "@cell"
"""


def _file(tmp_path: Path, name: str, expert_set: str = '"hidden_sizes=[64, 64]"',
          cell_set: str = '"hidden_sizes=[64, 64]"', **extra: str) -> Path:
    text = PIPE.format(root=tmp_path / "machine", results=tmp_path / "results", expert_set=expert_set,
                       cell_set=cell_set)
    for old, new in extra.items():
        text = text.replace(old, new)
    f = tmp_path / name
    f.write_text(text)
    return f


def _load(f: Path) -> pl.Pipeline:
    return pl.load(f, commands=_table())


@pytest.fixture
def published(tmp_path):
    """A sweep run and published under the file before any pin."""
    CALLS.clear()
    before = _file(tmp_path, "before.toml")
    pl.run(_load(before), commands=_table())
    assert len(Published(_load(before)).stages) == 5
    return before


def test_pins_of_what_the_runs_trained_with_move_every_record_and_a_new_machine_restores_them(published, tmp_path):
    # the expert pins the log_std_init it recorded, the cells one they predate (LEGACY_DEFAULTS: 1.0)
    after = _file(tmp_path, "after.toml", expert_set='"hidden_sizes=[64, 64]", "log_std_init=-1"',
                  cell_set='"hidden_sizes=[64, 64]", "kl_stop_factor=1.0"')
    stale = Published(_load(after))
    assert not any(stale.matches(n) for n in stale.stages)  # the pin alone makes every cell stale
    moved = rekey(_load(published), _load(after))
    assert sorted(n for n, _, _ in moved) == ["cell[seed=0]", "cell[seed=1]", "eval-cell[seed=0]",
                                              "eval-cell[seed=1]", "expert"]
    fresh = Published(_load(after))
    assert all(fresh.matches(n) for n in fresh.stages)
    assert rekey(_load(published), _load(after)) == []  # nothing left to move
    # a clone on another machine restores the expert and the cells instead of training them (the
    # demonstrations, which publish nothing, are collected again)
    CALLS.clear()
    moved_root = _file(tmp_path, "elsewhere.toml", expert_set='"hidden_sizes=[64, 64]", "log_std_init=-1"',
                       cell_set='"hidden_sizes=[64, 64]", "kl_stop_factor=1.0"')
    moved_root.write_text(moved_root.read_text().replace(str(tmp_path / "machine"), str(tmp_path / "machine-b")))
    status = {r.name: r.status for r in pl.run(_load(moved_root), commands=_table(), targets=["eval-cell"])}
    assert CALLS == ["collect"] and {n: s for n, s in status.items() if n != "demos"} == {
        n: "cached" for n in ["expert", "cell[seed=0]", "cell[seed=1]", "eval-cell[seed=0]", "eval-cell[seed=1]"]}


def test_a_dry_run_reports_and_writes_nothing(published, tmp_path):
    after = _file(tmp_path, "after.toml", expert_set='"hidden_sizes=[64, 64]", "log_std_init=-1.0"')
    text = (tmp_path / "results" / "published.json").read_bytes()
    moved = rekey(_load(published), _load(after), write=False)
    assert len(moved) == 5 and (tmp_path / "results" / "published.json").read_bytes() == text


@pytest.mark.parametrize("changes, message", [
    # a pin of a value the run did not train with
    ({"expert_set": '"hidden_sizes=[64, 64]", "log_std_init=-0.3"'},
     r"stage 'expert': pin log_std_init=-0.3 but its run trained with log_std_init=-1.0 \(.*expert/config.toml\)"),
    # a pin of a setting the run predates, at another value than it ran with (LEGACY_DEFAULTS)
    ({"cell_set": '"hidden_sizes=[64, 64]", "kl_stop_factor=1.5"'},
     r"stage 'cell\[seed=0\]': pin kl_stop_factor=1.5 but its run trained with kl_stop_factor=1.0"),
    ({"cell_set": '"hidden_sizes=[64, 64]", "no_such=1"'},
     r"stage 'cell\[seed=0\]': pin 'no_such' is not a setting its run .* recorded"),
    # a setting that was there before, changed to what the run did not train with
    ({"cell_set": '"hidden_sizes=[32, 32]"'},
     r"stage 'cell\[seed=0\]': pin hidden_sizes=\[32, 32\] but its run trained with hidden_sizes=\[64, 64\]"),
    ({"cell_set": '"log_std_init=-1.0"'},
     r"stage 'cell\[seed=0\]': its definition changed \(set item\(s\) hidden_sizes removed\)"),
    # an option other than the pins
    ({"expert_set": '"hidden_sizes=[64, 64]", "log_std_init=-1.0"', 'algo = "ppo-lag"': 'algo = "cpo"'},
     r"stage 'cell\[seed=0\]': its definition changed \(option\(s\) algo\)"),
    # a stage with no record of its own (it publishes nothing), upstream of the records
    ({"expert_set": '"hidden_sizes=[64, 64]", "log_std_init=-1.0"', "episodes = 10": "episodes = 500"},
     r"stage 'cell\[seed=0\]': upstream stage 'demos' changed \(option\(s\) episodes\)"),
    # the last of two items wins, as --set reads them: the swap is a change to 2.0, not a reordering
    ({"cell_set": '"hidden_sizes=[64, 64]", "kl_stop_factor=1.0", "kl_stop_factor=2.0"'},
     r"stage 'cell\[seed=0\]': pin kl_stop_factor=2.0 but its run trained with kl_stop_factor=1.0"),
])
def test_anything_but_a_pin_of_what_ran_is_refused_and_nothing_is_written(published, tmp_path, changes, message):
    after = _file(tmp_path, "after.toml", **changes)
    text = (tmp_path / "results" / "published.json").read_bytes()
    with pytest.raises(CorkitError, match=message):
        rekey(_load(published), _load(after))
    assert (tmp_path / "results" / "published.json").read_bytes() == text


def test_the_same_settings_written_differently_move_without_a_check(published, tmp_path):
    after = _file(tmp_path, "after.toml", cell_set='"hidden_sizes=[64,64]"')  # spacing only
    moved = rekey(_load(published), _load(after))
    assert sorted(n for n, _, _ in moved) == ["cell[seed=0]", "cell[seed=1]", "eval-cell[seed=0]", "eval-cell[seed=1]"]


def test_a_record_whose_files_changed_is_left_as_it_is(published, tmp_path):
    config = tmp_path / "results" / "runs" / "cell-s0" / "config.toml"
    config.write_text(config.read_text().replace("-1.0", "-0.3"))  # no longer the file the record hashed
    after = _file(tmp_path, "after.toml", cell_set='"hidden_sizes=[64, 64]", "log_std_init=-0.3"')
    with pytest.raises(CorkitError, match=r"stage 'cell\[seed=1\]': pin log_std_init=-0.3"):
        rekey(_load(published), _load(after))  # seed 0's edited file is not read; seed 1's refuses


def test_a_record_already_stale_is_left_as_it_is(published, tmp_path):
    record = tmp_path / "results" / "published.json"
    stages = json.loads(record.read_text())["stages"]
    stages["cell[seed=1]"]["key"] = "0123456789abcdef"  # published by another configuration
    record.write_text(json.dumps({"stages": stages}))
    after = _file(tmp_path, "after.toml", expert_set='"hidden_sizes=[64, 64]", "log_std_init=-1.0"')
    moved = {n for n, _, _ in rekey(_load(published), _load(after))}
    assert "cell[seed=1]" not in moved and "eval-cell[seed=1]" in moved
    assert json.loads(record.read_text())["stages"]["cell[seed=1]"]["key"] == "0123456789abcdef"


def test_the_command_prints_one_line_for_a_refused_pin(published, tmp_path):
    after = _file(tmp_path, "after.toml", expert_set='"hidden_sizes=[64, 64]", "log_std_init=-0.3"')
    result = CliRunner().invoke(corkit_app, ["pipeline", "rekey", str(after), "--before", str(published)])
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert result.exit_code != 0 and len(lines) == 1 and lines[0].startswith("error: stage 'expert': pin")
