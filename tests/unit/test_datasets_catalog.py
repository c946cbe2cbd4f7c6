"""Versions, refs, sharing without copying, locks, validation, crash recovery, reading API."""

import json
import os

import numpy as np
import pytest

from corkit.benchmarks.datasets import synthetic_episodes
from corkit.datasets import Catalog, load, open_catalog, parse_ref, resolve_root
from corkit.datasets import writer as writer_mod
from corkit.errors import CorkitError, UnknownIdError


def write(root, name, episodes, obs_dim=3, act_dim=2, env_id="bench"):
    with open_catalog(root).writer(name, env_id=env_id, obs_dim=obs_dim, act_dim=act_dim, fps=50) as w:
        for ep in episodes:
            w.add_episode(ep)
    return load(f"{name}@v{w.version}", root)


def test_parse_ref():
    assert parse_ref("demos@v2") == ("demos", 2)
    assert parse_ref("demos@3") == ("demos", 3)
    assert parse_ref("demos") == ("demos", None)
    for bad in ("demos@vx", "@v1", "a/b", "demos@v0", ""):
        with pytest.raises(CorkitError):
            parse_ref(bad)


def test_root_resolution(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("CORKIT_DATASETS", raising=False)
    assert resolve_root() == resolve_root(None) == type(tmp_path)("datasets")
    monkeypatch.setenv("CORKIT_DATASETS", str(tmp_path / "env-root"))
    assert resolve_root() == tmp_path / "env-root"
    assert resolve_root(tmp_path / "explicit") == tmp_path / "explicit"
    write(None, "d", synthetic_episodes(1, 3, 3, 2))  # lands in $CORKIT_DATASETS
    assert (tmp_path / "env-root" / "d" / "v1").is_dir()


def test_new_version_shares_old_files_and_old_version_is_unchanged(tmp_path):
    eps = synthetic_episodes(5, 20, 3, 2)
    v1 = write(tmp_path, "d", eps[:3])
    v1_hash = v1.content_hash
    v1_file = v1.path / "data/chunk-000/file-000.parquet"
    v2 = write(tmp_path, "d", eps[3:])
    assert (v1.version, v2.version) == (1, 2)
    shared = v2.path / "data/chunk-000/file-000.parquet"
    assert os.stat(shared).st_ino == os.stat(v1_file).st_ino  # a hard link: no bytes copied
    assert os.stat(v1_file).st_nlink == 2
    assert (v2.path / "data/chunk-000/file-001.parquet").is_file()  # only the new episodes
    assert v2.manifest["files"]["data/chunk-000/file-000.parquet"]["shared_from"] == "v1"
    assert v2.manifest["sharing"] == "hardlink" and v2.manifest["parent"] == 1
    assert load("d@v1", tmp_path).content_hash == v1_hash and v1.validate()["ok"]
    assert v2.num_episodes == 5 and list(v2.episodes.episode_index) == [0, 1, 2, 3, 4]
    np.testing.assert_array_equal(v2.states(), np.concatenate([e.states for e in eps]))
    np.testing.assert_array_equal(load("d", tmp_path).states(), v2.states())  # NAME = latest
    assert not os.access(v1_file, os.W_OK) or os.geteuid() == 0  # files are read-only


def test_without_hard_links_the_shared_files_are_copied(tmp_path, monkeypatch):
    eps = synthetic_episodes(3, 8, 3, 2)
    v1 = write(tmp_path, "d", eps[:2])

    def no_links(src, dst):
        raise OSError(1, "Operation not permitted")

    monkeypatch.setattr(writer_mod.os, "link", no_links)
    v2 = write(tmp_path, "d", eps[2:])
    rel = "data/chunk-000/file-000.parquet"
    assert v2.manifest["sharing"] == "copy"
    assert os.stat(v2.path / rel).st_ino != os.stat(v1.path / rel).st_ino
    assert (v2.path / rel).read_bytes() == (v1.path / rel).read_bytes() and v2.validate()["ok"]


def test_content_hash_is_a_function_of_the_data(tmp_path):
    a = write(tmp_path, "a", synthetic_episodes(2, 10, 3, 2, seed=1))
    b = write(tmp_path, "b", synthetic_episodes(2, 10, 3, 2, seed=1))
    c = write(tmp_path, "c", synthetic_episodes(2, 10, 3, 2, seed=2))
    assert a.content_hash == b.content_hash != c.content_hash
    files = a.manifest["files"]
    lines = "".join(f"{k} {files[k]['sha256']}\n" for k in sorted(files))
    import hashlib

    assert a.content_hash == hashlib.sha256(lines.encode()).hexdigest()
    assert files["meta/info.json"]["sha256"] == writer_mod.sha256_file(a.path / "meta/info.json")


def test_unknown_name_and_version(tmp_path):
    write(tmp_path, "d", synthetic_episodes(1, 3, 3, 2))
    with pytest.raises(UnknownIdError, match=r"unknown dataset 'nope' in .*known: d"):
        load("nope", tmp_path)
    with pytest.raises(UnknownIdError, match=r"dataset 'd' has no version v7; versions: v1"):
        load("d@v7", tmp_path)


def test_second_writer_fails_clearly_while_the_first_holds_the_lock(tmp_path):
    cat = open_catalog(tmp_path)
    w = cat.writer("d", env_id="bench", obs_dim=3, act_dim=2, fps=50)
    with pytest.raises(CorkitError, match=rf"being written by another corkit process \(pid {os.getpid()}\)"):
        cat.writer("d", env_id="bench", obs_dim=3, act_dim=2, fps=50)
    w.add_episode(synthetic_episodes(1, 3, 3, 2)[0])
    assert cat.names() == []  # a live writer's journal is not recovered or shown
    w.commit()
    with cat.writer("d", env_id="bench", obs_dim=3, act_dim=2, fps=50) as w2:
        w2.add_episode(synthetic_episodes(1, 3, 3, 2)[0])
    assert cat.versions("d") == [1, 2]


def test_appending_with_other_dims_or_env_is_rejected_and_writes_nothing(tmp_path):
    write(tmp_path, "d", synthetic_episodes(2, 4, 3, 2))
    with pytest.raises(CorkitError, match=r"d@v1 holds 3-dim observations .* gives 5"):
        write(tmp_path, "d", synthetic_episodes(1, 4, 5, 2), obs_dim=5)
    with pytest.raises(CorkitError, match=r"collected on env 'bench', not 'other'"):
        write(tmp_path, "d", synthetic_episodes(1, 4, 3, 2, env_id="other"), env_id="other")
    assert open_catalog(tmp_path).versions("d") == [1]
    assert sorted(p.name for p in (tmp_path / "d").iterdir()) == [".lock", "v1"]


def test_validate_names_corrupt_truncated_and_unexpected_files(tmp_path):
    ds = write(tmp_path, "d", synthetic_episodes(3, 30, 3, 2))
    report = ds.validate()
    assert report["ok"] and report["episodes"] == 3 and report["frames"] == 90
    data = ds.path / "data/chunk-000/file-000.parquet"
    os.chmod(data, 0o644)
    raw = bytearray(data.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    data.write_bytes(bytes(raw))
    with pytest.raises(CorkitError, match=r"d@v1 is invalid: file data/chunk-000/file-000.parquet is corrupt"):
        ds.validate()
    data.write_bytes(bytes(raw[: len(raw) // 3]))
    with pytest.raises(CorkitError, match=r"file data/chunk-000/file-000.parquet is truncated"):
        ds.validate()
    # reading a truncated parquet file is one clear line naming the file, not a traceback
    with pytest.raises(CorkitError, match=r"d@v1: file data/chunk-000/file-000.parquet is truncated or "
                                          r"changed \(size \d+, expected \d+\)"):
        ds.states()
    # a flipped byte that keeps the size: the frames are refused, never returned wrong
    data.write_bytes(bytes(raw))
    with pytest.raises(CorkitError, match=r"d@v1: file data/chunk-000/file-000.parquet is corrupt "
                                          r"\(its sha256 differs from the manifest\)"):
        type(ds)(ds.path).states()
    (ds.path / "extra.txt").write_text("x")
    with pytest.raises(CorkitError, match=r"\(and 1 more problem\(s\)\)"):
        ds.validate()


def test_validate_checks_the_schema_even_when_hashes_agree(tmp_path):
    ds = write(tmp_path, "d", synthetic_episodes(2, 5, 3, 2))
    info_path = ds.path / "meta/info.json"
    info = json.loads(info_path.read_text())
    info["total_frames"] = 11
    os.chmod(info_path, 0o644)
    info_path.write_text(json.dumps(info))
    manifest_path = ds.path / "meta/corkit.json"
    manifest = json.loads(manifest_path.read_text())  # re-seal the manifest around the edit
    manifest["files"]["meta/info.json"] = {"sha256": writer_mod.sha256_file(info_path),
                                           "size": info_path.stat().st_size}
    manifest["content_hash"] = writer_mod.content_hash(manifest["files"])
    os.chmod(manifest_path, 0o644)
    manifest_path.write_text(json.dumps(manifest))
    with pytest.raises(CorkitError, match=r"data files hold 10 frames, meta/info.json says 11"):
        load("d", tmp_path).validate()


def test_orphaned_journal_is_committed_by_the_next_reader(tmp_path):
    write(tmp_path, "d", synthetic_episodes(2, 5, 3, 2))
    w = open_catalog(tmp_path).writer("d", env_id="bench", obs_dim=3, act_dim=2, fps=50)
    eps = synthetic_episodes(3, 5, 3, 2, seed=9)
    for ep in eps:
        w.add_episode(ep)
    w.lock.release()  # the writer "dies": its lock is gone, its journal stays
    assert Catalog(tmp_path, recover=False).versions("d") == [1]  # nothing half-visible
    assert open_catalog(tmp_path).names() == ["d"]  # a plain listing recovers it
    v2 = load("d", tmp_path)
    assert v2.version == 2 and v2.num_episodes == 5 and v2.validate()["ok"]
    np.testing.assert_array_equal(v2.states()[10:], np.concatenate([e.states for e in eps]))
    assert not [p for p in (tmp_path / "d").iterdir() if p.name.startswith(".incoming")]


def test_crash_inside_commit_leaves_no_version_and_is_recovered(tmp_path, monkeypatch):
    write(tmp_path, "d", synthetic_episodes(1, 5, 3, 2))
    real_replace = os.replace

    def crash(src, dst):
        if str(dst).endswith("/v2"):
            raise SystemExit("power cut at the commit point")
        return real_replace(src, dst)

    monkeypatch.setattr(writer_mod.os, "replace", crash)
    with pytest.raises(SystemExit):
        with open_catalog(tmp_path).writer("d", env_id="bench", obs_dim=3, act_dim=2, fps=50) as w:
            w.add_episode(synthetic_episodes(1, 5, 3, 2, seed=4)[0])
    names = sorted(p.name for p in (tmp_path / "d").iterdir())
    assert names[0].startswith(".incoming-") and names[2].startswith(".tmp-v2") and "v2" not in names
    monkeypatch.setattr(writer_mod.os, "replace", real_replace)
    assert open_catalog(tmp_path).versions("d") == [1, 2]
    assert sorted(p.name for p in (tmp_path / "d").iterdir()) == [".lock", "v1", "v2"]
    assert load("d", tmp_path).validate()["episodes"] == 2


def test_journal_of_a_writer_that_died_after_its_commit_point_is_not_committed_twice(tmp_path):
    ds = write(tmp_path, "d", synthetic_episodes(1, 5, 3, 2))
    stale = tmp_path / "d" / f".incoming-{ds.manifest['journal']}"
    (stale / "episodes").mkdir(parents=True)
    (stale / "journal.json").write_text("{}")
    assert open_catalog(tmp_path).versions("d") == [1] and not stale.exists()


def test_journal_killed_before_its_first_episode_is_dropped(tmp_path):
    write(tmp_path, "d", synthetic_episodes(1, 5, 3, 2))
    for i, text in enumerate(["", '{"name": "d", "env'], start=1):  # no / half-written journal.json
        (tmp_path / "d" / f".incoming-dead{i}" / "episodes").mkdir(parents=True)
        if text:
            (tmp_path / "d" / f".incoming-dead{i}" / "journal.json").write_text(text)
    assert open_catalog(tmp_path).versions("d") == [1]
    assert sorted(p.name for p in (tmp_path / "d").iterdir()) == [".lock", "v1"]


def test_iter_batches_and_to_torch(tmp_path):
    eps = synthetic_episodes(4, 25, 3, 2)
    ds = write(tmp_path, "d", eps[:2])
    ds = write(tmp_path, "d", eps[2:])
    batches = list(ds.iter_batches(batch_size=16))
    assert all(b.num_rows <= 16 for b in batches) and sum(b.num_rows for b in batches) == 100
    assert batches[0].schema.names == ["episode_index", "observation.state"]
    from corkit.datasets.lerobot import column_to_numpy

    streamed = np.concatenate([column_to_numpy(b.column(1), 3) for b in batches])
    np.testing.assert_array_equal(streamed, ds.states())
    t = ds.to_torch()
    assert tuple(t["observation.state"].shape) == (100, 3) and tuple(t["action"].shape) == (100, 2)
    assert tuple(t["next.reward"].shape) == (100,) and str(t["observation.state"].dtype) == "torch.float32"
    np.testing.assert_array_equal(t["episode_index"].numpy(), np.repeat(np.arange(4), 25))
