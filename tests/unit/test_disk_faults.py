"""A full disk while a checkpoint or an exported policy is written: one ``error:`` line, no
temporary file left, what was saved before unchanged. Simulated in-process (the writer raises
ENOSPC part-way), and for real on a 2 MB tmpfs where one can be mounted."""

import contextlib
import errno
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from corkit import fsio
from corkit.export import formats
from corkit.training import checkpoint as ckpt
from corkit.training import resume
from tests.unit.test_trainer import rows

ROOT = Path(__file__).resolve().parents[2]
TINY = ["--algo", "ppo-lag", "--env", "toy-cmdp", "--set", "n_steps=100", "--set", "hidden_sizes=[16, 16]",
        "--set", "value_epochs=1", "--threads", "1", "--num-envs", "1", "--no-tensorboard",
        "--checkpoint-every", "1"]
ENOSPC_LINE = ("error: {path}: No space left on device (ENOSPC); files saved earlier are unchanged; "
               "free some space or choose another location")


class FullAfter:
    """A file whose writes fail with ENOSPC once ``room`` bytes went in, as on a full disk."""

    def __init__(self, fh, room: int):
        self.fh, self.room = fh, room

    def write(self, data) -> int:
        n = len(memoryview(data).cast("B"))
        if n > self.room:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.room -= n
        return self.fh.write(data)

    def __getattr__(self, name):
        return getattr(self.fh, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.fh.close()


def _no_temp_files(folder: Path) -> bool:
    return not [p for p in folder.rglob(".*.tmp")]


def test_a_full_disk_during_a_checkpoint_is_one_line_and_the_run_resumes(cli, tmp_path, monkeypatch):
    real, calls = fsio.atomic_open, []

    @contextlib.contextmanager
    def second_checkpoint_hits_a_full_disk(path, mode="wb", **kw):
        calls.extend([path] if Path(path).suffix == ".pt" else [])
        with real(path, mode, **kw) as fh:
            yield FullAfter(fh, 1000) if Path(path).suffix == ".pt" and len(calls) == 2 else fh

    monkeypatch.setattr(ckpt.fsio, "atomic_open", second_checkpoint_hits_a_full_disk)
    run = tmp_path / "run"
    res = cli("train", *TINY, "--steps", "500", "--out", run)
    assert res.exit_code == 2 and "Traceback" not in res.output, res.output
    assert res.output.strip().splitlines()[-1] == ENOSPC_LINE.format(path=run / "checkpoints" / "iter-000002.pt")
    assert [p.name for p in (run / "checkpoints").iterdir()] == ["iter-000001.pt"] and _no_temp_files(run)
    ckpt.load(run / "checkpoints" / "iter-000001.pt")  # intact
    monkeypatch.setattr(ckpt.fsio, "atomic_open", real)
    resume(run, steps=300)
    assert [int(r["iteration"]) for r in rows(run)] == [1, 2, 3]


@pytest.fixture(scope="module")
def toy_run(tmp_path_factory):
    from typer.testing import CliRunner

    from corkit.cli.main import app

    run = tmp_path_factory.mktemp("faults") / "run"
    res = CliRunner().invoke(app, ["train", *TINY, "--steps", "100", "--out", str(run)])
    assert res.exit_code == 0, res.output
    return run


@pytest.mark.parametrize("fmt", ["onnx", "torchscript"])
def test_a_full_disk_during_an_export_is_one_line_and_the_old_file_stays(cli, toy_run, tmp_path, monkeypatch, fmt):
    out = tmp_path / f"policy.{fmt}"
    out.write_bytes(b"the previous export")

    def full_disk_open(path, mode="r", *args, **kw):
        fh = open(path, mode, *args, **kw)
        return FullAfter(fh, 100) if "w" in mode else fh

    monkeypatch.setattr(formats, "open", full_disk_open, raising=False)
    res = cli("export", "--run", toy_run, "--format", fmt, "--out", out)
    assert res.exit_code == 2 and res.output.strip() == ENOSPC_LINE.format(path=out), res.output
    assert out.read_bytes() == b"the previous export" and sorted(p.name for p in tmp_path.iterdir()) == [out.name]


def test_an_export_into_an_unusable_place_is_one_line(cli, toy_run):
    res = cli("export", "--run", toy_run, "--out", "/proc/x.onnx")
    assert res.exit_code == 2 and res.output.strip() == (
        "error: cannot write --out /proc/x.onnx (No such file or directory); choose another --out"), res.output


# ------------------------------------------------------------------ a real full disk (tmpfs)
def _can_mount_tmpfs() -> bool:
    if shutil.which("unshare") is None:
        return False
    probe = subprocess.run(["unshare", "-m", "sh", "-c", "mount -t tmpfs -o size=64k tmpfs /mnt"],
                           capture_output=True)
    return probe.returncode == 0


FILL = textwrap.dedent("""
    set -e
    mount -t tmpfs -o size=2m tmpfs "$DISK"
    {python} -c "
    import os, sys
    st = os.statvfs(sys.argv[1])
    open(os.path.join(sys.argv[1], 'filler'), 'wb').write(b'x' * (st.f_bavail * st.f_frsize - int(sys.argv[2])))
    " "$DISK" "$LEAVE"
    set +e
    {python} -m corkit.cli.main "$@" > "$LOG/out" 2> "$LOG/err"
    echo $? > "$LOG/rc"
    ls -A "$DISK" "$DISK"/run "$DISK"/run/checkpoints > "$LOG/ls" 2>&1
    true
""")


@pytest.mark.skipif(not _can_mount_tmpfs(), reason="needs unshare -m and a tmpfs mount (root)")
@pytest.mark.parametrize("case", ["checkpoint", "onnx", "torchscript"])
def test_a_real_full_tmpfs(toy_run, tmp_path, case):
    disk, log = tmp_path / "disk", tmp_path / "log"
    disk.mkdir()
    log.mkdir()
    if case == "checkpoint":  # room for two checkpoints (200 kB each: torch writes its 16 kB
        # weight records straight through, past Python's buffer), not three
        args = [*"train --steps 3000 --out".split(), str(disk / "run"), *TINY, "--set", "hidden_sizes=[64, 64]"]
        leave, target = 500_000, None
    else:
        target = disk / f"p.{case}"
        args, leave = ["export", "--run", str(toy_run), "--format", case, "--out", str(target)], 4000
    env = {**os.environ, "DISK": str(disk), "LOG": str(log), "LEAVE": str(leave)}
    subprocess.run(["unshare", "-m", "bash", "-c", FILL.format(python=sys.executable), "fill", *args],
                   cwd=ROOT, env=env, check=True, timeout=300)
    err = (log / "err").read_text()
    assert (log / "rc").read_text().strip() == "2" and "Traceback" not in err, err
    listing = (log / "ls").read_text()
    assert ".tmp" not in listing, listing
    if target is not None:
        assert err == ENOSPC_LINE.format(path=target) + "\n"
    else:
        assert err.startswith("error: ") and err.count("\n") == 1 and "(ENOSPC); files saved earlier" in err
        assert "iter-000001.pt" in listing


# ------------------------------------------------------------------ datasets list, disk full
def test_datasets_list_on_a_full_disk_lists_every_version_and_says_what_is_pending(cli, tmp_path, monkeypatch):
    from corkit.benchmarks.datasets import synthetic_episodes
    from corkit.datasets import open_catalog
    from tests.unit.test_datasets_catalog import write

    write(tmp_path, "d", synthetic_episodes(2, 5, 3, 2))
    write(tmp_path, "e", synthetic_episodes(1, 5, 3, 2))
    w = open_catalog(tmp_path).writer("d", env_id="bench", obs_dim=3, act_dim=2, fps=50)
    for ep in synthetic_episodes(3, 5, 3, 2, seed=9):
        w.add_episode(ep)
    w.lock.release()  # the writer "dies": its journal of 3 episodes waits for the next reader
    real = fsio._fsync

    def full_disk(fd: int) -> None:  # the commit of the journal needs space the disk has not
        if ".tmp-v2" in os.readlink(f"/proc/self/fd/{fd}"):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real(fd)

    monkeypatch.setattr(fsio, "_fsync", full_disk)
    res = cli("datasets", "list", "--root", tmp_path)
    assert res.exit_code == 0, res.output
    assert "d@v1" in res.output and "e@v1" in res.output and "d@v2" not in res.output
    assert " ".join(res.output.split()).endswith(
        "pending: d has 3 finished episode(s) journaled but not yet committed as a version (a collect "
        "still writing, or one that stopped and whose commit failed here, e.g. on a full disk); the next "
        "corkit command that opens d with room to write commits them")
    names = sorted(p.name for p in (tmp_path / "d").iterdir())
    assert [n for n in names if n.startswith(".tmp")] == [] and any(n.startswith(".incoming-") for n in names)
    monkeypatch.setattr(fsio, "_fsync", real)  # space again: the journal becomes d@v2
    res = cli("datasets", "list", "--root", tmp_path)
    assert res.exit_code == 0 and "d@v2" in res.output and "pending" not in res.output, res.output
