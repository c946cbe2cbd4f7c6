"""The jackal-goal speed bench runs on a tiny budget and reports a ratio against raw pybullet."""

from __future__ import annotations

import math

import pytest

from corkit.errors import CorkitError

pytest.importorskip("pybullet")

from corkit.benchmarks.jackal import JackalBenchConfig, JackalBenchResult, run_jackal_bench  # noqa: E402


def test_bench_runs_on_a_tiny_budget():
    seen = []
    res = run_jackal_bench(JackalBenchConfig(steps=60, rounds=2, seed=1), on_progress=seen.append)
    assert isinstance(res, JackalBenchResult)
    assert (res.task, res.steps, res.rounds, res.substeps, res.rays) == ("jackal-goal", 60, 2, 16, 136)
    assert sum(seen) == 2 * 60  # raw and env each ran every step once
    for rate in (res.env_steps_per_s, res.raw_steps_per_s,
                 res.env_steps_per_s_all_rounds, res.raw_steps_per_s_all_rounds):
        assert math.isfinite(rate) and rate > 0
    assert res.ratio == pytest.approx(res.env_steps_per_s / res.raw_steps_per_s)
    assert res.meets_target == (res.ratio >= res.target_ratio) and res.target_ratio == 0.5
    assert res.reset_ms > 0 and "raw pybullet" in res.summary()
    assert res.as_dict()["ratio"] == res.ratio


def test_bench_rejects_empty_budgets():
    with pytest.raises(CorkitError, match="positive"):
        run_jackal_bench(JackalBenchConfig(steps=0))
