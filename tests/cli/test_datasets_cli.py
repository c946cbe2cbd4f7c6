"""`corkit datasets list | show | validate | export | import`."""

import json
import os

import numpy as np
import pytest

from corkit.datasets import load
from corkit.datasets.collect import CollectConfig, collect
from corkit.evaluate.experts import evaluate_dataset


@pytest.fixture
def root(tmp_path):
    collect(CollectConfig(expert="reward", env_id="toy-cmdp", episodes=3, dataset="toy",
                          root=tmp_path, controller="greedy"))
    collect(CollectConfig(expert="safe", env_id="toy-cmdp", episodes=2, dataset="toy",
                          root=tmp_path, controller="cautious", seed=10))
    return tmp_path


def _lines(res):
    return [ln for ln in res.output.strip().splitlines() if ln.strip()]


def test_list_json_and_table(cli, root):
    res = cli("datasets", "list", "--root", root, "--json")
    assert res.exit_code == 0, res.output
    rows = json.loads(res.output)
    assert [r["ref"] for r in rows] == ["toy@v1", "toy@v2"]
    assert rows[1]["episodes"] == 5 and rows[1]["frames"] == 250 and rows[1]["obs_dim"] == 2
    assert rows[1]["expert_counts"] == {"reward_expert": 3, "safe_expert": 2}
    assert rows[1]["content_hash"] == load("toy", root).content_hash
    res = cli("datasets", "list", "--root", root)
    assert res.exit_code == 0 and "toy@v2" in res.output and "toy-cmdp" in res.output


def test_list_uses_the_environment_root(cli, root, monkeypatch):
    monkeypatch.setenv("CORKIT_DATASETS", str(root))
    assert [r["ref"] for r in json.loads(cli("datasets", "list", "--json").output)] == ["toy@v1", "toy@v2"]


def test_list_of_an_empty_root_says_how_to_start(cli, tmp_path):
    res = cli("datasets", "list", "--root", tmp_path / "none")
    assert res.exit_code == 0 and "no datasets in" in res.output and "corkit collect" in res.output
    assert json.loads(cli("datasets", "list", "--root", tmp_path / "none", "--json").output) == []


def test_show_per_expert_statistics(cli, root):
    res = cli("datasets", "show", "toy@v2", "--root", root, "--json")
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    e = load("toy@v2", root).episodes
    for kind in ("reward_expert", "safe_expert"):
        g = e[e.expert == kind]
        s = out["experts"][kind]
        assert s["episodes"] == len(g) and s["frames"] == int(g.length.sum())
        assert s["return_mean"] == pytest.approx(g["return"].mean())
        # the sample std (ddof 1), the same number `corkit eval --dataset` reports
        assert s["cost_std"] == pytest.approx(float(np.std(g["cost"], ddof=1)))
        assert s["return_std"] == pytest.approx(evaluate_dataset("toy@v2", root)["experts"][kind]["reward"]["std"])
        assert s["violations_mean"] == pytest.approx(g.violations.mean())
        assert s["success_rate"] == pytest.approx(g.success.mean())
    assert out["experts"]["safe_expert"]["controllers"] == ["cautious"]
    assert list(out["experts"]) == ["reward_expert", "safe_expert"]  # the paper's order, as eval
    res = cli("datasets", "show", "toy", "--root", root)
    assert res.exit_code == 0 and "per expert kind" in res.output
    assert "reward" in res.output and "safe" in res.output and "48." in res.output


def test_unknown_dataset_or_version_is_one_line(cli, root):
    for ref, message in [("nope", "unknown dataset 'nope'"), ("toy@v9", "has no version v9")]:
        res = cli("datasets", "show", ref, "--root", root)
        assert res.exit_code == 2 and len(_lines(res)) == 1 and message in res.output


def test_validate_ok_then_names_the_corrupt_file(cli, root):
    res = cli("datasets", "validate", "toy@v1", "--root", root, "--json")
    assert res.exit_code == 0 and json.loads(res.output)["ok"] is True
    episodes = root / "toy" / "v1" / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    os.chmod(episodes, 0o644)
    with open(episodes, "r+b") as f:
        f.truncate(100)
    res = cli("datasets", "validate", "toy@v1", "--root", root)
    assert res.exit_code == 2 and len(_lines(res)) == 1
    assert "meta/episodes/chunk-000/file-000.parquet is truncated" in res.output
    assert cli("datasets", "validate", "toy@v2", "--root", root).exit_code == 0  # v2 has its own copy


def test_export_import_round_trip(cli, root, tmp_path):
    out = tmp_path / "exports" / "toy.h5"
    res = cli("datasets", "export", "toy@v2", "--format", "hdf5", "--out", out, "--root", root)
    assert res.exit_code == 0 and out.is_file(), res.output
    res = cli("datasets", "import", out, "--dataset", "copy", "--root", root)
    assert res.exit_code == 0 and "copy@v1" in res.output, res.output
    assert load("copy", root).frames().equals(load("toy@v2", root).frames())
    res = cli("datasets", "export", "toy", "--format", "csv", "--out", out, "--root", root)
    assert res.exit_code == 2 and "unknown export format 'csv'" in res.output
    res = cli("datasets", "import", tmp_path / "none.h5", "--dataset", "x", "--root", root)
    assert res.exit_code == 2 and "no such file" in res.output
