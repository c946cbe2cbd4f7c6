"""Checkpoints and resume: interrupted runs (exception and real kill -9), NaN stops, corrupt files."""

import csv
import os
import signal
import subprocess
import sys
import time

import pytest
import torch

from corkit import envs
from corkit.envs.registry import EnvSpec
from corkit.envs.toy import ToyCMDP
from corkit.errors import CorkitError
from corkit.training import CorConfig, resume, train
from corkit.training import checkpoint as ckpt
from corkit.training import metrics as metrics_mod
from corkit.training import shaping
from tests.unit.test_trainer import FakeStore, rows, tiny


def series(run_dir):
    return [[x[c] for c in metrics_mod.COLUMNS if c not in metrics_mod.TIMING_COLUMNS] for x in rows(run_dir)]


class Interrupt(Exception):
    pass


def interrupt_after(iteration):
    def callback(row):
        if row["iteration"] == iteration:
            raise Interrupt

    return callback


@pytest.mark.parametrize("algo", ["trc", "ppo-lag"])
def test_resume_after_an_interruption_continues_the_exact_series(tmp_path, algo):
    # 2 envs × 50 steps = one toy episode per env per iteration: checkpoints on episode boundaries.
    reference = train(tiny(tmp_path, algo=algo, name="ref", steps=600, checkpoint_every=2))
    config = tiny(tmp_path, algo=algo, name="cut", steps=600, checkpoint_every=2)
    with pytest.raises(Interrupt):
        train(config, callback=interrupt_after(5))  # rows 1–5 written, newest checkpoint at 4
    assert len(rows(tmp_path / "cut")) == 5
    seen = []
    resume(tmp_path / "cut", callback=lambda row: seen.append(row["iteration"]))
    assert seen == [5, 6]  # continues after the checkpoint: row 5 is redone, not duplicated
    assert [int(x["iteration"]) for x in rows(tmp_path / "cut")] == [1, 2, 3, 4, 5, 6]
    assert series(tmp_path / "cut") == series(reference)
    assert float(rows(tmp_path / "cut")[-1]["time_s"]) > 0


def test_resume_keeps_the_rows_of_a_metrics_file_with_fewer_columns(tmp_path):
    """A run written before a column was added resumes with every row kept, new cells nan."""
    run = train(tiny(tmp_path, algo="trc", steps=300, checkpoint_every=3))
    old_columns = [c for c in metrics_mod.COLUMNS if c not in ("cost_surrogate", "cost_std_estimate")]
    before = rows(run)
    with open(run / "metrics.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(old_columns)
        writer.writerows([[x[c] for c in old_columns] for x in before])
    resume(run, steps=400)
    after = rows(run)
    assert list(after[0]) == list(metrics_mod.COLUMNS)
    assert [int(x["iteration"]) for x in after] == [1, 2, 3, 4]
    for old, new in zip(before, after[:3]):
        assert [new[c] for c in old_columns] == [old[c] for c in old_columns]
        assert new["cost_surrogate"] == "nan" and new["cost_std_estimate"] == "nan"
    assert after[3]["cost_surrogate"] != "nan"


def test_resume_can_extend_the_budget_and_is_a_no_op_when_done(tmp_path):
    run = train(tiny(tmp_path, steps=200))
    resume(run)  # already at its steps: nothing to do
    assert len(rows(run)) == 2
    resume(run, steps=400)
    assert [int(x["iteration"]) for x in rows(run)] == [1, 2, 3, 4]
    assert "steps = 400" in (run / "config.toml").read_text()


def kill_training(run, train_args: list[str], checkpoints: int, timeout: float = 60.0) -> None:
    """Start ``corkit train … --out run`` in a subprocess and ``kill -9`` it once it has written
    ``checkpoints`` checkpoints and more metric rows than that."""
    cmd = [sys.executable, "-m", "corkit.cli.main", "train", "--steps", "1000000", "--out", str(run),
           "--checkpoint-every", "1", "--no-tensorboard", "--threads", "1", *train_args]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            cwd=os.path.dirname(os.path.dirname(os.path.dirname(__file__))))
    try:
        deadline = time.time() + timeout
        while time.time() < deadline:
            if (len(ckpt.list_checkpoints(run)) >= checkpoints and (run / "metrics.csv").exists()
                    and len(rows(run)) > checkpoints):
                break
            if proc.poll() is not None:
                pytest.fail(f"training exited early: {proc.stderr.read().decode()[-500:]}")
            time.sleep(0.01)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    assert proc.returncode == -signal.SIGKILL


def test_kill_minus_nine_then_resume(tmp_path):
    """A real ``kill -9`` of ``corkit train`` at an arbitrary moment, then ``--resume``."""
    run = tmp_path / "killed"
    kill_training(run, ["--algo", "ppo-lag", "--env", "toy-cmdp", "--num-envs", "2", "--set", "n_steps=100",
                        "--set", "hidden_sizes=[16, 16]", "--set", "value_epochs=3"], checkpoints=2)
    last = ckpt.list_checkpoints(run)[-1][0]
    target = (last + 2) * 100
    resume(run, steps=target)
    ref = train(tiny(tmp_path, name="ref", steps=target))
    assert [int(x["iteration"]) for x in rows(run)] == list(range(1, last + 3))
    assert series(run) == series(ref)
    assert not list((run / "checkpoints").glob(".*.tmp"))


def test_corrupt_or_missing_checkpoint_on_resume(tmp_path):
    run = train(tiny(tmp_path, steps=300))
    newest = ckpt.list_checkpoints(run)[-1][1]
    newest.write_bytes(newest.read_bytes()[:100])  # truncated
    with pytest.raises(CorkitError, match=r"iter-000003\.pt' is corrupt .*delete it to fall back"):
        resume(run, steps=400)
    newest.unlink()
    resume(run, steps=400)  # falls back to iteration 2 and redoes 3
    assert [int(x["iteration"]) for x in rows(run)] == [1, 2, 3, 4]
    with pytest.raises(CorkitError, match="does not exist"):
        resume(tmp_path / "nothing")
    empty = tmp_path / "no-ckpt"
    train(tiny(tmp_path, name="no-ckpt", steps=100))
    for _, p in ckpt.list_checkpoints(empty):
        p.unlink()
    with pytest.raises(CorkitError, match="no checkpoint"):
        resume(empty)


def test_resume_refuses_a_changed_store(tmp_path, monkeypatch):
    monkeypatch.setattr(shaping, "open_store", lambda path: FakeStore())
    run = train(tiny(tmp_path, steps=200, cor=CorConfig(enabled=True, store="stores/x")))
    monkeypatch.setattr(shaping, "open_store", lambda path: FakeStore(content_hash="cd" * 32))
    with pytest.raises(CorkitError, match="changed since the run started"):
        resume(run, steps=300)


class NanAfter(ToyCMDP):
    """The toy CMDP whose reward turns NaN after ``after`` steps."""

    def __init__(self, after=180, **kw):
        super().__init__(**kw)
        self.after, self.count = after, 0

    def step(self, action):
        obs, r, term, trunc, info = super().step(action)
        self.count += 1
        return obs, (float("nan") if self.count > self.after else r), term, trunc, info


def test_nan_in_the_rollout_stops_and_keeps_the_last_good_checkpoint(tmp_path, monkeypatch):
    spec = EnvSpec(id="toy-nan", entry_point=NanAfter, obs_dim=2, act_dim=1, cost_threshold=0.25,
                   max_episode_steps=50, source="test", family="toy")
    monkeypatch.setitem(envs.registry._REGISTRY, "toy-nan", spec)
    config = tiny(tmp_path, steps=1000, num_envs=1)
    config.env_id = "toy-nan"
    with pytest.raises(CorkitError, match="non-finite rewards in the rollout of iteration 2"):
        train(config)
    assert [it for it, _ in ckpt.list_checkpoints(tmp_path / "run")] == [1]
    assert len(rows(tmp_path / "run")) == 1
    ckpt.load(ckpt.list_checkpoints(tmp_path / "run")[-1][1])  # intact


def test_nan_in_a_loss_stops_with_a_clear_message(tmp_path, monkeypatch):
    from corkit.algos.ppo_lag import PPOLag

    real_update = PPOLag.update

    def poisoned(self, batch):
        stats = real_update(self, batch)
        if float(self.normalizer.count) > 200:  # third iteration
            with torch.no_grad():
                next(self.value.parameters()).fill_(float("nan"))
            stats["value_loss"] = float("nan")
        return stats

    monkeypatch.setattr(PPOLag, "update", poisoned)
    with pytest.raises(CorkitError, match=r"NaN/inf in value_loss, value parameters at iteration 3.*"
                                          r"last good checkpoint: .*iter-000002\.pt"):
        train(tiny(tmp_path, steps=500))
    found = ckpt.list_checkpoints(tmp_path / "run")
    assert [it for it, _ in found] == [1, 2]
    state = ckpt.load(found[-1][1])["state"]
    assert all(torch.isfinite(v).all() for v in state["nets"]["value"].values())
