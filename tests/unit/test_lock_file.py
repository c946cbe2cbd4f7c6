"""fsio.try_lock_file: the flock recipe under the dataset name lock and the run lock."""

import os

from corkit.fsio import try_lock_file


def _parent(path):
    return lambda: path.parent.mkdir(parents=True, exist_ok=True)


def test_one_holder_at_a_time_and_the_pid_is_written(tmp_path):
    path = tmp_path / "a" / "b" / ".lock"
    fd = try_lock_file(path, _parent(path))
    assert fd is not None and path.read_text() == f"{os.getpid()}\n"
    assert try_lock_file(path, _parent(path)) is None  # another open file description: refused
    os.close(fd)  # released with the descriptor, as on process death
    again = try_lock_file(path, _parent(path))
    assert again is not None
    os.close(again)


def test_a_lock_file_removed_by_its_holder_locks_nothing(tmp_path):
    path = tmp_path / ".lock"
    held = try_lock_file(path, _parent(path))
    path.unlink()  # the holder releases by removing the file, still holding its descriptor
    fresh = try_lock_file(path, _parent(path))
    assert fresh is not None and os.fstat(fresh).st_ino == os.stat(path).st_ino
    assert try_lock_file(path, _parent(path)) is None
    os.close(held)
    os.close(fresh)


def test_a_vanished_folder_is_made_again(tmp_path):
    path = tmp_path / "run" / ".lock"
    calls = []

    def make_parent():  # the first try finds no folder (a holder removed it meanwhile)
        calls.append(1)
        if len(calls) > 1:
            path.parent.mkdir(exist_ok=True)

    fd = try_lock_file(path, make_parent)
    assert fd is not None and len(calls) == 2
    os.close(fd)
