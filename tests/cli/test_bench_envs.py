"""``corkit bench envs`` and the README's first command on a navigation task (no timing asserts)."""

import corkit.envs as envs

from cli_helpers import json_output


def test_bench_envs_json_rows(cli):
    res = cli("bench", "envs", "--steps", "60", "--tasks", "point-goal1,car-button1", "--rounds", "2",
              "--resets", "2", "--json")
    out = json_output(res)
    rows = {r["task"]: r for r in out["rows"]}
    assert set(rows) == {"raw MuJoCo point (reference)", "raw MuJoCo car (reference)", "point-goal1", "car-button1"}
    for task in ("point-goal1", "car-button1"):
        r = rows[task]
        assert r["steps_per_s"] > 0 and r["reset_ms"] > 0 and r["resets"] == 0  # 60 steps: no episode end
        raw = rows[f"raw MuJoCo {envs.spec(task).kwargs['robot']} (reference)"]
        assert r["ratio_vs_raw"] == r["steps_per_s"] / raw["steps_per_s"]
    assert out["steps"] == 60 and isinstance(out["meets_ratio_target"], bool)


def test_bench_envs_table_counts_resets(cli):
    res = cli("bench", "envs", "--steps", "1001", "--tasks", "point-goal1", "--rounds", "1", "--resets", "1")
    assert res.exit_code == 0, res.output
    assert "point-goal1" in res.output and "raw MuJoCo point" in res.output and "× raw engine" in res.output
    line = next(ln for ln in res.output.splitlines() if "point-goal1" in ln and "│" in ln)
    assert line.split("│")[4].strip() == "1"  # one reset after the 1000-step episode


def test_bench_envs_rejects_non_navigation_tasks(cli):
    res = cli("bench", "envs", "--steps", "10", "--tasks", "toy-cmdp")
    assert res.exit_code == 2 and "navigation tasks" in res.output and "Traceback" not in res.output
    res = cli("bench", "envs", "--steps", "0")
    assert res.exit_code == 2 and "Traceback" not in res.output


def test_envs_check_point_goal1(cli):
    res = cli("envs", "check", "point-goal1", "-n", "1", "--json")
    out = json_output(res)
    assert out["obs_dim"] == 24 and out["act_dim"] == 2 and out["steps"] == 1000


def test_bench_envs_covers_jackal_and_driving_with_their_own_references(cli):
    out = json_output(cli("bench", "envs", "--steps", "60", "--rounds", "1", "--tasks",
                          "jackal-goal,highway-safe", "--json"))
    j = out["jackal"]
    assert j["task"] == "jackal-goal" and j["rays"] == 136 and j["ratio"] > 0
    assert j["ratio"] == j["env_steps_per_s"] / j["raw_steps_per_s"]
    rows = {r["env"]: r for r in out["driving"]["rows"]}
    assert any("highway-safe" in name and "ratio_vs_raw" in r for name, r in rows.items())
