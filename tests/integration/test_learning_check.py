"""The learning-check script end to end on the toy CMDP: every run, the table, reuse, parallelism."""

from __future__ import annotations

import importlib.util
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

import corkit.datasets
from corkit.training import metrics as metrics_mod

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "learning_check.py"
ROWS = [("trpo", "no"), ("trc", "no"), ("trc", "yes"), ("cpo", "no"), ("ppo-lag", "no"), ("ppo-lag", "yes")]


def _script():
    spec = importlib.util.spec_from_file_location("learning_check", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _table(text: str) -> dict[tuple[str, str], list[str]]:
    rows = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 10 and (cells[0], cells[1]) in ROWS:
            rows[(cells[0], cells[1])] = cells[2:]
    return rows


def _args(out: Path, jobs: int) -> list[str]:
    return ["--env", "toy-cmdp", "--steps", "2000", "--seeds", "0", "--tiny", "--eval-episodes", "2",
            "--demo-episodes", "2", "--jobs", str(jobs), "--out", str(out)]


@pytest.fixture(scope="module")
def serial_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("lc") / "serial"
    code = _script().main(_args(out, jobs=1))
    return out, code


def test_every_run_is_trained_and_tabled(serial_run):
    out, code = serial_run
    assert code in (0, 1)  # 1: a check failed, which a 2000-step toy run may well do
    rows = _table((out / "learning_check.md").read_text())
    assert sorted(rows) == sorted(ROWS)
    for algo, cor in ROWS:
        run = out / f"{algo}{'-cor' if cor == 'yes' else ''}-s0"
        last = metrics_mod.read(run / "metrics.csv")[-1]
        assert int(last["env_steps"]) >= 2000
        # One seed: each cell is the plain value; the total-CV cell is metrics.csv's last count.
        assert rows[(algo, cor)][0] == "1"
        assert rows[(algo, cor)][-1] == f"{float(last['total_violations']):.0f}"
    assert (out / "store" / "stats.json").exists()
    # The store went through corkit's pipeline: one dataset per expert run, then store build.
    manifest = json.loads((out / "store" / "manifest.json").read_text())
    refs = {name: [src["ref"] for src in entry["sources"]] for name, entry in manifest["sets"].items()}
    assert refs == {"reward": ["reward-expert-trpo-s0@v1"], "safe": ["safe-expert-trc-s0@v1"]}
    assert manifest["sets"]["reward"]["n_episodes"] == 2
    assert corkit.datasets.load("safe-expert-trc-s0@v1", root=out / "datasets").num_episodes == 2
    text = (out / "learning_check.md").read_text()
    assert re.search(r"\| TRPO return clearly positive \(> 1\) \| (yes|NO) \|", text)


def test_table_only_tabulates_the_finished_runs_and_names_the_rest(serial_run, tmp_path):
    out, _ = serial_run
    full = _table((out / "learning_check.md").read_text())
    md = tmp_path / "partial.md"
    # Seed 1 was never trained: a table over seeds 0 and 1 holds seed 0's runs and lists seed 1's.
    args = _args(out, jobs=1)
    args[args.index("--seeds") + 1:args.index("--seeds") + 2] = ["0", "1"]
    _script().main([*args, "--table-only", "--markdown", str(md)])
    text = md.read_text()
    assert _table(text) == full
    assert "Not finished, so not in the table: trpo-s1, trc-s1, cpo-s1, ppo-lag-s1, ppo-lag-cor-s1, trc-cor-s1." in text
    assert "Evaluation time:" in text


def test_finished_runs_are_reused(serial_run):
    out, _ = serial_run
    checkpoints = sorted((out / "trc-s0" / "checkpoints").iterdir())
    stamps = [p.stat().st_mtime_ns for p in checkpoints]
    before = _table((out / "learning_check.md").read_text())
    _script().main(_args(out, jobs=1))
    assert [p.stat().st_mtime_ns for p in sorted((out / "trc-s0" / "checkpoints").iterdir())] == stamps
    assert _table((out / "learning_check.md").read_text()) == before


def test_parallel_jobs_give_the_serial_numbers(serial_run, tmp_path):
    """Worker processes (spawned, as a user runs the script) reproduce the serial run exactly."""
    out, _ = serial_run
    done = subprocess.run([sys.executable, str(SCRIPT), *_args(tmp_path / "parallel", jobs=2)],
                          capture_output=True, text=True, timeout=600, check=False)
    assert done.returncode in (0, 1), done.stderr[-2000:]
    assert _table((tmp_path / "parallel" / "learning_check.md").read_text()) == \
        _table((out / "learning_check.md").read_text())


def test_set_overrides_go_to_every_owner_or_to_the_named_algorithm():
    lc = _script()
    items = ["trc.n_steps=20000", "n_steps=4000", "risk=0.5"]
    assert lc.overrides_for("trc", items) == {"n_steps": 20000, "risk": 0.5}  # the specific form wins
    assert lc.overrides_for("cpo", items) == {"n_steps": 4000}                # risk is TRC's alone
    with pytest.raises(SystemExit, match="no such hyperparameter for trc"):
        lc.overrides_for("trc", ["trc.nsteps=1"])
    with pytest.raises(SystemExit, match="the cost limit is --cost-limit"):
        lc.overrides_for("trc", ["trc.cost_limit=0.02"])
    with pytest.raises(SystemExit, match="unknown algorithm 'sac'"):
        lc.main(["--set", "sac.n_steps=1", "--out", "/nonexistent/never-written"])


def test_algos_restricts_the_check_and_its_cor_runs(serial_run, tmp_path):
    out, _ = serial_run
    sub = tmp_path / "sub"
    args = _args(sub, jobs=1)
    code = _script().main([*args, "--algos", "trc", "cpo", "trc-cor", "--store", str(out / "store")])
    text = (sub / "learning_check.md").read_text()
    assert sorted(_table(text)) == [("cpo", "no"), ("trc", "no"), ("trc", "yes")]
    assert sorted(p.name for p in sub.iterdir() if p.is_dir()) == ["cpo-s0", "trc-cor-s0", "trc-s0"]
    assert "| TRPO return clearly positive (> 1) | not run | — |" in text
    # Exit status reflects only the checks that ran.
    passed = [row.split("|")[2].strip() for row in text.splitlines() if row.startswith("| TRC evaluation")
              or row.startswith("| CPO evaluation")]
    assert code == (0 if passed == ["yes", "yes"] else 1)
    # Same seed, config and store as the full check: the same numbers.
    full = _table((out / "learning_check.md").read_text())
    assert all(_table(text)[key] == full[key] for key in _table(text))


def test_cor_runs_without_their_experts_need_a_store(tmp_path):
    with pytest.raises(SystemExit, match="the CoR runs need a store: pass --store"):
        _script().main([*_args(tmp_path / "x", jobs=1), "--algos", "trc", "trc-cor"])
    assert not (tmp_path / "x").exists()  # refused before anything trained


def test_a_single_variant_trained_at_another_cost_limit(tmp_path):
    tight = tmp_path / "tight"
    _script().main([*_args(tight, jobs=1), "--algos", "trc", "--cost-limit", "0.01"])
    assert sorted(p.name for p in tight.iterdir() if p.is_dir()) == ["trc-s0"]
    assert "cost_limit = 0.01" in (tight / "trc-s0" / "config.toml").read_text()
    assert "per-step threshold d = 0.01" in (tight / "learning_check.md").read_text()
