"""bench driving on a tiny budget: rates, the ratio against raw highway-env, a profile summary."""

import pytest

pytest.importorskip("highway_env", reason="highway-env not installed (extra: pip install 'corkit[driving]')")

from corkit.benchmarks.driving import DrivingBenchConfig, format_driving_bench, run_driving_bench  # noqa: E402
from corkit.errors import CorkitError  # noqa: E402


def test_tiny_bench_reports_ratio_and_profile():
    res = run_driving_bench(DrivingBenchConfig(steps=40, rounds=2, profile_steps=20, tasks=["merge-safe"],
                                               context=False))
    assert set(res["ratios"]) == {"merge-safe"} and res["ratios"]["merge-safe"] > 0
    envs_timed = [r["env"] for r in res["rows"]]
    assert envs_timed == ["raw highway-env (merge-safe config)", "merge-safe"]
    for shares in res["profiles"].values():
        assert sum(shares.values()) == pytest.approx(1.0, abs=0.02) and all(v >= 0 for v in shares.values())
    assert any("IDM" in k for k in res["profiles"]["merge-safe"])
    text = format_driving_bench(res)
    assert "ratio" in text and "where the time goes: merge-safe" in text


@pytest.mark.parametrize("cfg, match", [
    (DrivingBenchConfig(steps=0), "positive"),
    (DrivingBenchConfig(steps=10, tasks=["point-goal1"]), "highway-env tasks"),
])
def test_bad_settings(cfg, match):
    with pytest.raises(CorkitError, match=match):
        run_driving_bench(cfg)
