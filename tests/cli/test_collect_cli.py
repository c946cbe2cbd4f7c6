"""`corkit collect`: options, output, one-line errors, and kill -9 / concurrent-writer safety."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np

from corkit.datasets import Catalog, load


def _json(output: str) -> dict:
    return json.loads(output[output.index("{"):])


def test_collect_json_summary_and_next_version(cli, tmp_path):
    res = cli("collect", "--expert", "reward", "--env", "toy-cmdp", "-n", "3", "--dataset", "toy",
              "--controller", "greedy", "--root", tmp_path, "--json")
    assert res.exit_code == 0, res.output
    assert res.stdout.startswith("{")  # pipeable: no progress bar or blank line before the JSON
    out = _json(res.output)
    assert out["dataset"] == "toy@v1" and out["new_episodes"] == 3 and out["new_frames"] == 150
    ds = load("toy@v1", tmp_path)
    assert out["return_mean"] == ds.episodes["return"].mean() and out["content_hash"] == ds.content_hash
    res = cli("collect", "--expert", "safe", "--env", "toy-cmdp", "-n", "2", "--dataset", "toy",
              "--controller", "cautious", "--root", tmp_path, "--json")
    out = _json(res.output)
    assert out["dataset"] == "toy@v2" and out["total_episodes"] == 5 and out["violations_mean"] == 0


def test_fresh_collect_starts_a_version_without_earlier_episodes(cli, tmp_path):
    for controller in ("greedy", "cautious"):
        res = cli("collect", "--expert", "reward", "--env", "toy-cmdp", "-n", "2", "--dataset", "toy",
                  "--controller", controller, "--root", tmp_path, "--fresh", "--json")
        assert res.exit_code == 0, res.output
    v1, v2 = load("toy@v1", tmp_path), load("toy@v2", tmp_path)
    assert len(v1.episodes) == 2 and len(v2.episodes) == 2
    assert list(v2.episodes["controller"]) == ["cautious", "cautious"]
    assert list(v2.episodes["episode_index"]) == [0, 1] and v2.states().shape == (100, 2)
    assert v1.content_hash != v2.content_hash
    # v1 is untouched and still validates
    assert list(load("toy@v1", tmp_path).episodes["controller"]) == ["greedy", "greedy"]
    res = cli("datasets", "validate", "toy@v2", "--root", tmp_path)
    assert res.exit_code == 0, res.output


def test_collect_table_and_progress(cli, tmp_path):
    res = cli("collect", "--expert", "reward", "--env", "toy-cmdp", "-n", "2", "--dataset", "toy",
              "--controller", "greedy", "--root", tmp_path)
    assert res.exit_code == 0, res.output
    assert "ep 2: R " in res.output and " CV " in res.output and "collected toy@v1" in res.output


def test_collect_errors_are_one_line(cli, tmp_path):
    cases = [
        (["--env", "nope", "--controller", "greedy"], "unknown task id 'nope'"),
        (["--env", "toy-cmdp"], "needs exactly one action source"),
        (["--env", "toy-cmdp", "--controller", "wild"], "unknown controller 'wild'"),
        (["--env", "toy-cmdp", "--controller", "greedy", "--policy", "x"], "exactly one action source"),
    ]
    for extra, message in cases:
        res = cli("collect", "--expert", "reward", "-n", "2", "--dataset", "toy", "--root", tmp_path, *extra)
        lines = [ln for ln in res.output.strip().splitlines() if ln.strip()]
        assert res.exit_code == 2 and len(lines) == 1 and message in lines[0], res.output
        assert "Traceback" not in res.output and res.stdout == ""  # the error line only, on stderr
    (tmp_path / "afile").write_text("x")
    res = cli("collect", "--expert", "reward", "-n", "1", "--dataset", "toy", "--env", "toy-cmdp",
              "--controller", "greedy", "--root", tmp_path / "afile")
    assert res.exit_code == 2 and "datasets root" in res.output and "is a file, not a folder" in res.output
    res = cli("collect", "--expert", "reward", "--env", "toy-cmdp", "-n", "0", "--dataset", "toy")
    assert res.exit_code == 2
    assert not (tmp_path / "toy" / "v1").exists()


def test_kill_9_mid_collect_loses_nothing_and_a_second_writer_is_refused(cli, tmp_path):
    res = cli("collect", "--expert", "reward", "--env", "toy-cmdp", "-n", "3", "--dataset", "toy",
              "--controller", "greedy", "--root", tmp_path)
    assert res.exit_code == 0, res.output
    v1 = load("toy@v1", tmp_path)
    v1_hash, v1_states = v1.content_hash, v1.states()

    cmd = [sys.executable, "-m", "corkit.cli.main", "collect", "--expert", "safe", "--env", "toy-cmdp",
           "-n", "1000000", "--dataset", "toy", "--controller", "cautious", "--root", str(tmp_path)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.time() + 90
        journal = []
        while time.time() < deadline and len(journal) < 5:
            assert proc.poll() is None, proc.stderr.read().decode()
            journal = list((tmp_path / "toy").glob(".incoming-*/episodes/*.arrow"))
            time.sleep(0.05)
        assert len(journal) >= 5, "the collect did not get going"
        # a second collect into the same name fails at once, naming the holder
        res = cli("collect", "--expert", "reward", "--env", "toy-cmdp", "-n", "1", "--dataset", "toy",
                  "--controller", "greedy", "--root", tmp_path)
        assert res.exit_code == 2
        assert f"being written by another corkit process (pid {proc.pid})" in res.output
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL

    # nothing half-written is visible; the earlier version is intact
    assert Catalog(tmp_path, recover=False).versions("toy") == [1]
    assert sorted(p.name for p in (tmp_path / "toy").iterdir() if not p.name.startswith(".")) == ["v1"]
    # the next command that opens the dataset commits the finished episodes as v2
    res = cli("datasets", "list", "--root", tmp_path, "--json")
    assert res.exit_code == 0, res.output
    rows = {r["ref"]: r for r in json.loads(res.output)}
    assert set(rows) == {"toy@v1", "toy@v2"}
    v2 = load("toy@v2", tmp_path)
    assert v2.num_episodes >= 3 + 5 and rows["toy@v2"]["expert_counts"]["reward_expert"] == 3
    assert v2.validate()["ok"] and set(v2.episodes.expert[3:]) == {"safe_expert"}
    assert list(v2.episodes.seed[3:8]) == [0, 1, 2, 3, 4]
    np.testing.assert_array_equal(v2.states()[:150], v1_states)
    assert load("toy@v1", tmp_path).validate()["content_hash"] == v1_hash
    assert not [p for p in (tmp_path / "toy").iterdir() if p.name.startswith((".incoming", ".tmp"))]
    assert os.stat(v1.path / "data/chunk-000/file-000.parquet").st_nlink == 2
