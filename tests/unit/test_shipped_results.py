"""The committed sweep results still match the shipped pipeline: a clone restores every
published cell instead of retraining it (a change to a pipeline file that alters a cell's
configuration, even by accident in a rewrite, shows here)."""

import csv
import dataclasses
import json
import tomllib
from pathlib import Path

import pytest

from corkit import pipeline as pl
from corkit.cli.main import command_table
from corkit.pipeline.published import portable_keys
from corkit.pipeline.rekey import same_setting
from corkit.pipeline.stage import as_list

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("name, cells", [("claim-table", 60), ("base-defaults", 60)])
def test_every_published_cell_has_its_pipeline_key(name, cells):
    results = REPO / "results" / name
    record = json.loads((results / "published.json").read_text())["stages"]
    pipe = pl.load(REPO / "pipelines" / f"{name}.toml", commands=command_table(),
                   variables={"results": str(results)})
    keys = portable_keys(pipe)
    assert len(record) >= cells  # what was committed when this test was written (more is fine)
    stale = {stage: entry["key"] for stage, entry in record.items() if keys.get(stage) != entry["key"]}
    assert not stale, f"published cells the pipeline would retrain: {sorted(stale)}"


def _rerun_settings(stage, algo: str, cost_limit: float) -> dict:
    """The algorithm settings a rerun of ``stage`` would train with today: its ``set`` items
    over the algorithm's current defaults, as `corkit train` resolves them."""
    from corkit.training.config import TrainConfig, algo_config, parse_overrides

    o = stage.options
    config = TrainConfig(algo=algo, env_id=o["env"], steps=int(o["steps"]), out="unused",
                         risk=None if o.get("risk") is None else float(o["risk"]),
                         algo_overrides=parse_overrides([str(x) for x in as_list(o.get("set", []))]))
    return dataclasses.asdict(algo_config(config, cost_limit))


@pytest.mark.parametrize("name, cells", [("claim-table", 70), ("base-defaults", 30)])
def test_a_rerun_of_every_published_cell_trains_with_the_settings_it_recorded(name, cells):
    """A default that moved is pinned wherever a published run trained at the old value, so a
    rerun of the shipped file trains each cell as it was trained. One setting is exempt where it
    provably cannot act: PPO-Lag's early stop (kl_stop_factor, 1.0 → 1.5) breaks off the actor
    epochs only when the KL before a step exceeds factor × target, which leaves the logged KL of
    the update above the target; a run whose logged KL never exceeded min(old, new) × target
    trains identically at either factor."""
    from corkit.training.config import legacy_defaults

    results = REPO / "results" / name
    record = json.loads((results / "published.json").read_text())["stages"]
    pipe = pl.load(REPO / "pipelines" / f"{name}.toml", commands=command_table(),
                   variables={"results": str(results)})
    checked, wrong = 0, []
    for stage_name, entry in record.items():
        stage = pipe.stages[stage_name]
        if stage.command != "train":
            continue
        run = results / entry["output"]
        recorded = tomllib.loads((run / "config.toml").read_text())
        algo = recorded["run"]["algo"]
        ran = {**legacy_defaults(algo), **recorded["algo"]}
        rerun = _rerun_settings(stage, algo, recorded["run"]["cost_limit"])
        for key in sorted(rerun.keys() | ran.keys()):
            if key in ran and key in rerun and same_setting(ran[key], rerun[key]):
                continue
            if key == "kl_stop_factor" and key in ran:
                with open(run / "metrics.csv") as fh:
                    kl = max(float(r["kl"]) for r in csv.DictReader(fh) if r["kl"] not in ("", "nan"))
                if kl <= min(ran[key], rerun[key]) * rerun["target_kl"]:
                    continue
            wrong.append(f"{stage_name}: {key} ran {ran.get(key, '(absent)')!r}, a rerun {rerun.get(key, '(absent)')!r}")
        checked += 1
    assert checked >= cells
    assert not wrong, "\n".join(wrong)
