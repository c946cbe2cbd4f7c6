"""``corkit pipeline run --executor ray``: parity with the local executor, a killed worker's cell
resumes, failures on a worker, bad input — against a real local Ray (``ray.init(num_cpus=2)``)."""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from corkit import pipeline as pl
from corkit.cli.main import app
from corkit.cli.main import command_table
from corkit.errors import CorkitError
from corkit.training import metrics as metrics_mod

HAVE_RAY = importlib.util.find_spec("ray") is not None
needs_ray = pytest.mark.skipif(not HAVE_RAY, reason="Ray is not installed (pip install 'corkit[ray]'); "
                                                    "the Ray executor tests need a real local Ray")
COMMANDS = command_table()

HEAD = """
[pipeline]
name = "toy"
root = "out"

[vars]
env = "toy-cmdp"
"""

DEMOS = """
[stages.reward-demos]
command = "collect"
expert = "reward"
env = "${env}"
controller = "greedy"
episodes = 3
dataset = "reward"
root = "${root}/datasets"
fresh = true

[stages.safe-demos]
command = "collect"
expert = "safe"
env = "${env}"
controller = "cautious"
episodes = 3
dataset = "safe"
root = "${root}/datasets"
fresh = true

[stages.store]
command = "store build"
reward = "@reward-demos"
safe = "@safe-demos"
root = "${root}/datasets"
out = "${root}/stores/experts"

[stages.fit]
command = "fit"
store = "@store"

[stages.agent]
command = "train"
matrix = { algo = ["ppo-lag", "cpo"], seed = [0] }
algo = "${algo}"
env = "${env}"
seed = "${seed}"
steps = 400
set = ["hidden_sizes=[16, 16]", "n_steps=200", "value_epochs=2"]
tensorboard = false
cor = true
store = "@fit"
threads = 1
out = "${root}/runs/${algo}-s${seed}"

[stages.eval]
command = "eval"
matrix = { algo = ["ppo-lag", "cpo"], seed = [0] }
run = "@agent"
episodes = 2
"""

# 50-step toy episodes, 200 steps per iteration on one env: every checkpoint falls on an episode
# boundary, so a resumed run equals an uninterrupted one.
LONG = """
[stages.long]
command = "train"
algo = "ppo-lag"
env = "${env}"
steps = {steps}
set = ["hidden_sizes=[16, 16]", "n_steps=200", "value_epochs=4", "epochs=4"]
tensorboard = false
checkpoint_every = 1
threads = 1
out = "${root}/runs/long"
"""

FAILING = """
[stages.agent]
command = "train"
matrix = { limit = ["0.25", "-1.0"] }
algo = "ppo-lag"
env = "${env}"
steps = 200
cost_limit = "${limit}"
set = ["hidden_sizes=[8]", "n_steps=100", "value_epochs=1", "epochs=1"]
tensorboard = false
threads = 1
out = "${root}/runs/limit-${limit}"

[stages.eval]
command = "eval"
matrix = { limit = ["0.25", "-1.0"] }
run = "@agent"
episodes = 1
"""


@pytest.fixture(scope="module")
def ray_local():
    if not HAVE_RAY:
        pytest.skip("Ray is not installed (pip install 'corkit[ray]')")
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def _write(folder: Path, body: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    f = folder / "p.toml"
    f.write_text(HEAD + body)
    return f


def _run(folder: Path, monkeypatch, executor=None, **kw):
    monkeypatch.chdir(folder)  # root = "out" is relative: both executors see the same config text
    pipe = pl.load(folder / "p.toml", commands=COMMANDS)
    return pl.run(pipe, commands=COMMANDS, executor=executor, **kw)


def _state(folder: Path) -> dict:
    return json.loads((folder / "out" / pl.STATE_FILE).read_text())["stages"]


def _metrics(run_dir: Path) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in metrics_mod.TIMING_COLUMNS}
            for r in metrics_mod.read(run_dir / "metrics.csv")]


@needs_ray
def test_ray_and_local_give_the_same_artefacts_and_share_the_cache(ray_local, tmp_path, monkeypatch):
    _write(tmp_path / "local", DEMOS)
    _write(tmp_path / "ray", DEMOS)
    here = _run(tmp_path / "local", monkeypatch)
    there = _run(tmp_path / "ray", monkeypatch, executor=pl.executor("ray"))
    assert {r.name: r.status for r in here} == {r.name: r.status for r in there}
    assert {r.status for r in there} == {"done"}
    local, remote = _state(tmp_path / "local"), _state(tmp_path / "ray")
    assert sorted(local) == sorted(remote)
    for name in local:  # same keys, outputs and content fingerprints, stage by stage
        assert {k: local[name][k] for k in ("key", "output", "fingerprint")} == \
            {k: remote[name][k] for k in ("key", "output", "fingerprint")}, name
    for run in ("ppo-lag-s0", "cpo-s0"):
        assert _metrics(tmp_path / "local/out/runs" / run) == _metrics(tmp_path / "ray/out/runs" / run)
    assert (tmp_path / "ray/out/.pipeline/logs/agent[algo=cpo,seed=0].log").read_text().startswith("$ corkit train")
    # What Ray ran is cached for the local executor (and the other way round): one state file.
    again = _run(tmp_path / "ray", monkeypatch)
    assert {r.status for r in again} == {"cached"}
    again = _run(tmp_path / "local", monkeypatch, executor=pl.executor("ray"))
    assert {r.status for r in again} == {"cached"}


def _training_pid(metrics: Path, timeout: float = 60.0) -> int:
    """The process that has ``metrics`` open (the Ray worker training the cell)."""
    psutil = pytest.importorskip("psutil", reason="psutil finds the worker process to kill")

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for proc in psutil.process_iter(["pid"]):
            try:
                if any(Path(f.path) == metrics for f in proc.open_files()):
                    return proc.pid
            except (psutil.Error, OSError):
                continue
        time.sleep(0.05)
    raise AssertionError(f"no process has {metrics} open")


def _kill_after(run_dir: Path, checkpoint: int, killed: list) -> threading.Thread:
    def watch():
        target = run_dir / "checkpoints" / f"iter-{checkpoint:06d}.pt"
        deadline = time.monotonic() + 120
        while not target.exists() and time.monotonic() < deadline:
            time.sleep(0.02)
        pid = _training_pid((run_dir / "metrics.csv").resolve())
        os.kill(pid, signal.SIGKILL)
        killed.append(pid)

    t = threading.Thread(target=watch, daemon=True)
    t.start()
    return t


@needs_ray
def test_a_killed_worker_cell_reruns_and_resumes_from_its_checkpoint(ray_local, tmp_path, monkeypatch):
    steps = 6000  # 30 iterations; the worker is killed after the 3rd checkpoint
    ref = _run(_write(tmp_path / "ref", LONG.replace("{steps}", str(steps))).parent, monkeypatch)
    assert ref[0].status == "done"
    folder = _write(tmp_path / "killed", LONG.replace("{steps}", str(steps))).parent
    killed: list[int] = []
    watcher = _kill_after(folder / "out/runs/long", 3, killed)
    res = _run(folder, monkeypatch, executor=pl.executor("ray"))
    watcher.join(5)
    assert killed, "the worker was never killed"
    assert res[0].status == "done" and "resumed" in res[0].message
    assert "--resume" in _state(folder)["long"]["command"]
    rows = metrics_mod.read(folder / "out/runs/long/metrics.csv")
    assert [int(r["iteration"]) for r in rows] == list(range(1, 31))
    # episodes end on checkpoints: the resumed cell computed exactly the uninterrupted numbers
    assert _metrics(folder / "out/runs/long") == _metrics(tmp_path / "ref/out/runs/long")
    assert _state(folder)["long"]["fingerprint"] == _state(tmp_path / "ref")["long"]["fingerprint"]


@needs_ray
def test_a_failing_cell_reports_stage_and_error_and_the_others_stay_cached(ray_local, tmp_path, monkeypatch):
    folder = _write(tmp_path / "fail", FAILING)
    with pytest.raises(CorkitError) as err:
        _run(folder.parent, monkeypatch, executor=pl.executor("ray"))
    text = str(err.value)
    assert "stage 'agent[limit=-1.0]' failed" in text
    assert "--cost-limit must be a finite number" in text  # the command's own error line, from the worker
    state = _state(folder.parent)
    assert "key" in state["agent[limit=0.25]"] and "key" in state["eval[limit=0.25]"]  # finished: cached
    assert set(state["agent[limit=-1.0]"]) == {"started"} and "eval[limit=-1.0]" not in state
    # fixed, the rerun runs only the failed cell and what depends on it
    folder.write_text(folder.read_text().replace('"-1.0"]', '"0.5"]'))
    res = {r.name: r.status for r in _run(folder.parent, monkeypatch, executor=pl.executor("ray"))}
    assert res == {"agent[limit=0.25]": "cached", "agent[limit=0.5]": "done",
                   "eval[limit=0.25]": "cached", "eval[limit=0.5]": "done"}


@needs_ray
def test_an_unreachable_address_fails_in_one_line_before_any_stage(ray_local, tmp_path, monkeypatch):
    f = _write(tmp_path / "addr", DEMOS)
    monkeypatch.chdir(f.parent)
    result = CliRunner().invoke(app, ["pipeline", "run", str(f), "--executor", "ray", "--address", "127.0.0.1:1"])
    assert result.exit_code == 2
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: cannot reach the Ray cluster at --address 127.0.0.1:1")
    assert not (f.parent / "out").exists()  # nothing started


@needs_ray
def test_cpus_per_cell_beyond_the_cluster_is_refused(ray_local, tmp_path, monkeypatch):
    f = _write(tmp_path / "cpus", DEMOS)
    with pytest.raises(CorkitError, match="--cpus-per-cell 3 is more than the cluster's 2 CPUs"):
        _run(f.parent, monkeypatch, executor=pl.executor("ray", cpus_per_cell=3))
    with pytest.raises(CorkitError, match="--cpus-per-cell must be positive"):
        pl.executor("ray", cpus_per_cell=0)


def test_executor_ray_without_ray_names_the_extra(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError, as when absent
    f = _write(tmp_path / "noray", DEMOS)
    monkeypatch.chdir(f.parent)
    result = CliRunner().invoke(app, ["pipeline", "run", str(f), "--executor", "ray"])
    assert result.exit_code == 2
    assert "error: --executor ray needs Ray" in result.output and "pip install 'corkit[ray]'" in result.output
    assert not (f.parent / "out").exists()
    with pytest.raises(CorkitError, match="--address names a Ray cluster; use it with --executor ray"):
        pl.executor("local", address="auto")


@needs_ray
@pytest.mark.expensive
def test_killing_the_driver_then_rerunning_continues(ray_local, tmp_path, monkeypatch):
    """A driver joined to a running Ray is killed mid-cell; the rerun resumes the cell."""
    steps = 8000
    ref_dir = _write(tmp_path / "ref", LONG.replace("{steps}", str(steps))).parent
    _run(ref_dir, monkeypatch)
    f = _write(tmp_path / "driver", LONG.replace("{steps}", str(steps)))
    address = ray_local.get_runtime_context().gcs_address
    driver = subprocess.Popen([sys.executable, "-m", "corkit.cli.main", "pipeline", "run", str(f), "--executor",
                               "ray", "--address", address], cwd=f.parent, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    target = f.parent / "out/runs/long/checkpoints/iter-000003.pt"
    deadline = time.monotonic() + 120
    while not target.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    driver.send_signal(signal.SIGKILL)
    driver.wait(30)
    assert set(_state(f.parent)["long"]) == {"started"}
    psutil = pytest.importorskip("psutil", reason="psutil tells when Ray has stopped the orphaned cell")

    metrics = (f.parent / "out/runs/long/metrics.csv").resolve()
    deadline = time.monotonic() + 60  # Ray stops the dead driver's task
    while time.monotonic() < deadline and any(
            any(Path(x.path) == metrics for x in _safe_open_files(p)) for p in psutil.process_iter()):
        time.sleep(0.2)
    res = _run(f.parent, monkeypatch, executor=pl.executor("ray"))
    assert res[0].status == "done" and "resuming the interrupted attempt" in res[0].message
    assert _metrics(f.parent / "out/runs/long") == _metrics(ref_dir / "out/runs/long")


def _safe_open_files(proc):
    try:
        return proc.open_files()
    except Exception:
        return []


def test_short_stages_are_submitted_before_trainings():
    """Ray runs queued tasks first come, first served: the driver hands it evaluations (and every
    other short stage) before trainings, so a finished cell is evaluated at once."""
    from corkit.pipeline.ray_executor import submission_order
    from corkit.pipeline.runner import Job
    from corkit.pipeline.stage import Stage

    jobs = [Job(n, Stage(n, c, {}), {}, [], "k", [], "out", []) for n, c in (
        ("a", "train"), ("b", "train"), ("eval-a", "eval"), ("fit", "fit"), ("c", "train"), ("report", "report"))]
    assert [j.name for j in submission_order(jobs)] == ["eval-a", "fit", "report", "a", "b", "c"]
    assert [j.name for j in submission_order([jobs[4], jobs[0]])] == ["c", "a"]  # trains keep their order
