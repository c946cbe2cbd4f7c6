"""`corkit bench critics`: both paths time the same fits; one critic is never stacked, so its two
fits are the same bits; stacked fits end within rounding of the one-by-one ones."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from corkit.benchmarks.critics import CriticBenchConfig, run_critic_bench
from corkit.cli.main import app


def test_the_bench_times_both_paths_on_the_same_fits(torch_one_thread):
    r = run_critic_bench(CriticBenchConfig(critics=(1, 3), samples=(16, 0), batch=64, obs_dim=3, hidden=8,
                                           steps=5, repeats=1))
    assert [(row["critics"], row["sample"]) for row in r["rows"]] == [(1, 16), (1, 64), (3, 16), (3, 64)]
    for row in r["rows"]:
        assert row["one_by_one_ms"] > 0 and row["stacked_ms"] > 0
        assert row["speedup"] == pytest.approx(row["one_by_one_ms"] / row["stacked_ms"])
        if row["critics"] == 1:
            assert row["max_weight_gap"] == 0.0  # nothing to stack: the one-by-one fit itself
        else:
            assert row["max_weight_gap"] < 1e-5


def test_the_cli_prints_json_and_rejects_a_bad_list(torch_one_thread):
    runner = CliRunner()
    out = runner.invoke(app, ["bench", "critics", "--critics", "2", "--samples", "8", "--batch", "32",
                              "--obs-dim", "2", "--hidden", "4", "--steps", "2", "--repeats", "1", "--json"])
    assert out.exit_code == 0, out.output
    assert json.loads(out.output)["rows"][0]["critics"] == 2
    bad = runner.invoke(app, ["bench", "critics", "--critics", "two"])
    assert bad.exit_code != 0 and "--critics 'two': give comma-separated integers ≥ 1" in bad.output
