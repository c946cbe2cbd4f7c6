"""The committed sweep results still match the shipped pipeline: a clone restores every
published cell instead of retraining it (a change to a pipeline file that alters a cell's
configuration, even by accident in a rewrite, shows here)."""

import json
from pathlib import Path

import pytest

from corkit import pipeline as pl
from corkit.cli.main import command_table
from corkit.pipeline.published import portable_keys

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
