"""The run-folder lock, with real processes: two trainings into one --out, a killed holder,
and output places that cannot hold a run."""

import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from corkit.training import resume
from corkit.training import checkpoint as ckpt
from corkit.training.runlock import LOCK_FILE
from tests.unit.test_trainer import rows
from tests.unit.test_trainer_resume import kill_training

ROOT = Path(__file__).resolve().parents[2]

# A training that stops inside its first iteration's callback until the test says go, so the
# second process surely meets a live holder (no race decided by timing).
HOLDER = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from tests.unit.test_trainer import tiny
    from corkit.training import train

    tmp, ready, go = Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3])

    def wait(row):
        if row["iteration"] == 1:
            ready.touch()
            deadline = time.time() + 120
            while not go.exists() and time.time() < deadline:
                time.sleep(0.02)

    train(tiny(tmp, name="run", steps=300, seed=7, tensorboard=True), callback=wait)
""")


def _corkit(*args, cwd):
    return subprocess.run([sys.executable, "-m", "corkit.cli.main", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=120)


def test_a_second_training_into_a_busy_run_folder_gets_one_line_naming_the_holder(tmp_path):
    ready, go = tmp_path / "ready", tmp_path / "go"
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, str(tmp_path), str(ready), str(go)], cwd=ROOT,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 120
        while not ready.exists():
            assert holder.poll() is None, holder.communicate()[1][-2000:]
            assert time.time() < deadline, "the holder never reached its first iteration"
            time.sleep(0.05)
        run = tmp_path / "run"
        second = _corkit("train", "--algo", "ppo-lag", "--env", "toy-cmdp", "--steps", "300", "--seed", "8",
                         "--out", run, "--set", "n_steps=100", "--threads", "1", cwd=tmp_path)
        assert second.returncode == 2 and second.stdout == ""
        assert second.stderr == (f"error: run folder '{run}' is in use by another corkit process "
                                 f"(pid {holder.pid}); wait for it to finish or choose another --out\n")
        # a resume is refused the same way (it would append to the same files)
        again = _corkit("train", "--resume", run, cwd=tmp_path)
        assert again.returncode == 2 and f"(pid {holder.pid})" in again.stderr
        go.touch()
        _, err = holder.communicate(timeout=120)
        assert holder.returncode == 0, err[-2000:]
    finally:
        if holder.poll() is None:
            holder.kill()
            holder.wait()
    # the holder's run alone: each row once, one event file, its seed, no lock left behind
    assert [int(r["iteration"]) for r in rows(run)] == [1, 2, 3]
    assert len(list(run.glob("events.out.tfevents.*"))) == 1
    assert "seed = 7" in (run / "config.toml").read_text()
    assert not (run / LOCK_FILE).exists()


def test_the_lock_of_a_killed_training_is_taken_over(tmp_path):
    run = tmp_path / "killed"
    kill_training(run, ["--algo", "ppo-lag", "--env", "toy-cmdp", "--num-envs", "2", "--set", "n_steps=100",
                        "--set", "hidden_sizes=[16, 16]", "--set", "value_epochs=1"], checkpoints=1)
    stale = (run / LOCK_FILE).read_text().strip()  # kill -9 left the file with the dead pid
    assert stale.isdigit() and not _alive(int(stale))
    last = ckpt.list_checkpoints(run)[-1][0]
    resume(run, steps=(last + 1) * 100)
    assert [int(r["iteration"]) for r in rows(run)] == list(range(1, last + 2))
    assert not (run / LOCK_FILE).exists()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.mark.parametrize("out, line", [
    ("/proc/x", "error: cannot create run folder /proc/x (No such file or directory); choose another --out"),
    ("afile", "error: --out afile is a file, not a folder; choose another --out"),
    ("afile/run", "error: cannot create run folder afile/run (a file is in the way); choose another --out"),
])
def test_an_output_place_that_cannot_hold_a_run_is_one_line(cli, tmp_path, monkeypatch, out, line):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("keep me")
    res = cli("train", "--algo", "ppo-lag", "--env", "toy-cmdp", "--steps", "100", "--out", out)
    assert res.exit_code == 2 and res.output.strip() == line, res.output
    assert (tmp_path / "afile").read_text() == "keep me"


def test_a_start_that_fails_leaves_no_folder_and_no_lock(cli, tmp_path):
    # the store is opened under the lock, inside the folder the lock created
    res = cli("train", "--algo", "ppo-lag", "--env", "toy-cmdp", "--steps", "100", "--out", tmp_path / "a" / "b",
              "--cor", "--store", tmp_path / "nostore")
    assert res.exit_code == 2 and "no store at" in res.output, res.output
    assert not (tmp_path / "a").exists()
    (tmp_path / "kept").mkdir()
    (tmp_path / "kept" / "notes.txt").write_text("mine")
    res = cli("train", "--algo", "ppo-lag", "--env", "toy-cmdp", "--steps", "100", "--out", tmp_path / "kept",
              "--cor", "--store", tmp_path / "nostore")
    assert res.exit_code == 2
    assert [p.name for p in (tmp_path / "kept").iterdir()] == ["notes.txt"]
