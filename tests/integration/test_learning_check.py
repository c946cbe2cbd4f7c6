"""The learning checks as a pipeline (pipelines/learning-check.toml) end to end on the toy CMDP:
every run, the experts' datasets and store, the report's tables, reuse, and the script that adds
the sampled-action and training-cost columns."""

from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path

import pytest

import corkit.datasets
from corkit import pipeline as pl
from corkit.cli.main import command_table
from corkit.training import metrics as metrics_mod

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "benchmarks" / "learning_check.py"
PIPELINE = REPO / "pipelines" / "learning-check.toml"
PAPER_ROWS = ["TRPO", "TRC", "TRC+CoR", "CPO", "PPO-Lag", "PPO-Lag+CoR"]


def _script():
    spec = importlib.util.spec_from_file_location("learning_check", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _toy_vars(root: Path) -> dict[str, str]:
    return {"env": "toy-cmdp", "nets": "hidden_sizes=[16, 16]", "batch": "400", "root": str(root)}


def _toy(root: Path) -> list[str]:
    """Every stage on the toy CMDP with 2000-step runs (the smoke command of the pipeline file)."""
    return [a for k, v in _toy_vars(root).items() for a in ("--var", f"{k}={v}")] + ["--scale", "0.002"]


def _rows(text: str) -> dict[str, list[str]]:
    rows = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 9 and cells[1].isdigit():
            rows[cells[0]] = cells[1:]
    return rows


def _section(text: str, target: str) -> str:
    return text.split(f"## {target}")[1].split("\n## ")[0]


@pytest.fixture(scope="module")
def checked(tmp_path_factory):
    root = tmp_path_factory.mktemp("lc") / "lc"
    code = _script().main([*_toy(root), "--target", "report-paper-batch", "--target", "report-d0204"])
    return root, code


def test_every_run_is_trained_and_tabled_by_corkit_report(checked):
    root, code = checked
    assert code in (0, 1)  # 1: a check failed, which a 2000-step toy run may well do
    report = json.loads((root / "report-paper-batch/report.json").read_text())
    rows = {r["label"]: r for r in report["tables"][0]["rows"]}
    assert sorted(rows) == sorted(PAPER_ROWS)
    text = (root / "learning_check.md").read_text()
    table = _rows(_section(text, "report-paper-batch"))
    assert sorted(table) == sorted(PAPER_ROWS)
    for label, row in rows.items():
        assert row["n"] == 3 and row["source"] == "eval"  # evaluated with the mean action, 3 seeds
        totals = [float(metrics_mod.read(Path(run) / "metrics.csv")[-1]["total_violations"]) for run in row["runs"]]
        assert row["total_cv"]["mean"] == pytest.approx(sum(totals) / 3)
        for run in row["runs"]:
            assert int(metrics_mod.read(Path(run) / "metrics.csv")[-1]["env_steps"]) >= 2000
            sampled = json.loads((Path(run) / "eval-sampled.json").read_text())
            assert sampled["deterministic"] is False and json.loads((Path(run) / "eval.json").read_text())[
                "deterministic"] is True
    assert re.search(r"\| TRPO return clearly positive \(> 1\) \| (yes|NO) \|", text)


def test_the_store_comes_from_the_trained_experts_through_datasets(checked):
    root, _ = checked
    manifest = json.loads((root / "store" / "manifest.json").read_text())
    refs = {name: [src["ref"] for src in entry["sources"]] for name, entry in manifest["sets"].items()}
    assert refs == {"reward": ["reward-expert-trpo-s0@v1"], "safe": ["safe-expert-trc-s0@v1"]}
    assert corkit.datasets.load("safe-expert-trc-s0@v1", root=root / "datasets").num_episodes == 1
    assert (root / "store" / "stats.json").exists()
    config = (root / "trc-cor-s0" / "config.toml").read_text()
    assert "enabled = true" in config and str(root / "store") in config


def test_result_3_trains_trc_at_the_tighter_threshold_beside_result_1(checked):
    root, _ = checked
    assert "cost_limit = 0.0204" in (root / "d0204" / "trc-s0" / "config.toml").read_text()
    assert "n_steps = 400" in (root / "n20k" / "trc-s0" / "config.toml").read_text()
    labels = sorted(_rows(_section((root / "learning_check.md").read_text(), "report-d0204")))
    assert labels == sorted(["TRC d=0.0204", "TRC d=0.25", "TRC+CoR d=0.25"])  # the report labels a cost limit d=


def test_a_second_run_reuses_everything(checked):
    root, _ = checked
    checkpoints = sorted((root / "trc-s0" / "checkpoints").iterdir())
    stamps = [p.stat().st_mtime_ns for p in checkpoints]
    before = (root / "learning_check.md").read_text()
    commands = command_table()
    pipe = pl.load(PIPELINE, commands=commands, scale=0.002, variables=_toy_vars(root))
    plan = {r.name: r.status for r in pl.plan(pipe, commands=commands, targets=["report-paper-batch", "report-d0204"])}
    assert set(plan.values()) <= {"cached", "skipped"} and "cached" in plan.values()
    _script().main([*_toy(root), "--target", "report-paper-batch", "--target", "report-d0204"])
    assert [p.stat().st_mtime_ns for p in sorted((root / "trc-s0" / "checkpoints").iterdir())] == stamps
    assert (root / "learning_check.md").read_text() == before


def test_table_only_names_targets_not_run_and_a_bad_target_is_refused(checked, tmp_path, capsys):
    root, _ = checked
    md = tmp_path / "partial.md"
    _script().main([*_toy(root), "--table-only", "--target", "report-paper-batch", "--target", "report-2m",
                    "--markdown", str(md)])
    text = md.read_text()
    assert _rows(_section(text, "report-paper-batch")) == _rows(_section((root / "learning_check.md").read_text(),
                                                                          "report-paper-batch"))
    assert f"not run yet (no {root / 'report-2m' / 'report.json'})" in text
    assert _script().main([*_toy(root), "--target", "agent"]) == 2
    assert "is not a report stage" in capsys.readouterr().err
