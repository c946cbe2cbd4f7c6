"""D4RL/DSRL HDF5 export and import: layout, exact round trips, foreign files, bad files."""

import h5py
import numpy as np
import pytest

from corkit.datasets import load, open_catalog
from corkit.datasets.collect import CollectConfig, collect
from corkit.datasets.hdf5 import DSRL_KEYS, export_hdf5, import_hdf5
from corkit.errors import CorkitError


@pytest.fixture
def toy(tmp_path):
    collect(CollectConfig(expert="reward", env_id="toy-cmdp", episodes=3, dataset="toy",
                          root=tmp_path, controller="greedy", max_steps=20))
    return collect(CollectConfig(expert="safe", env_id="toy-cmdp", episodes=2, dataset="toy",
                                 root=tmp_path, controller="cautious", seed=50))


def test_export_has_the_dsrl_layout(toy, tmp_path):
    path = export_hdf5(toy, tmp_path / "toy.h5")
    with h5py.File(path) as f:
        assert set(DSRL_KEYS) <= set(f)
        obs, nxt = f["observations"][()], f["next_observations"][()]
        n = toy.num_frames
        assert obs.shape == (n, 2) and f["actions"].shape == (n, 1) and f["rewards"].shape == (n,)
        assert obs.dtype == np.float32 and f["terminals"].dtype == bool
        ends = toy.episodes.dataset_to_index.to_numpy() - 1
        assert list(np.flatnonzero(f["timeouts"][()])) == list(ends)  # all episodes truncated
        assert not f["terminals"][()].any()
        inside = np.setdiff1d(np.arange(n), ends)
        np.testing.assert_array_equal(nxt[inside], obs[inside + 1])
        np.testing.assert_array_equal(nxt[ends], np.stack(toy.episodes.final_observation))
        np.testing.assert_array_equal(f["costs"][()], toy.frames(["cost"]).column(0).to_numpy())
        assert f.attrs["env_id"] == "toy-cmdp" and f.attrs["source_ref"] == "toy@v2"
    assert not list(tmp_path.glob(".toy.h5*"))  # the temporary file is gone


def test_export_to_a_bad_place_is_a_one_line_error(toy, tmp_path):
    with pytest.raises(CorkitError, match=r"is a directory; give a file path such as .*toy.h5"):
        export_hdf5(toy, tmp_path)
    (tmp_path / "file").write_text("x")
    with pytest.raises(CorkitError, match=r"cannot write .*file/sub/toy.h5: .*choose another --out"):
        export_hdf5(toy, tmp_path / "file" / "sub" / "toy.h5")  # a parent that is a file


def test_round_trip_is_exact(toy, tmp_path):
    path = export_hdf5(toy, tmp_path / "toy.h5")
    back = import_hdf5(path, "again", root=tmp_path)
    assert back.ref == "again@v1"
    assert back.frames().equals(toy.frames())  # every column, every frame, bit for bit
    cols = [c for c in toy.episodes.columns if c not in ("data/file_index",)]
    a, b = toy.episodes[cols], back.episodes[cols]
    for c in cols:
        assert [np.asarray(x).tolist() for x in a[c]] == [np.asarray(x).tolist() for x in b[c]], c
    # a single-file source re-imports to byte-identical files: the same content hash
    v1 = load("toy@v1", tmp_path)
    again = import_hdf5(export_hdf5(v1, tmp_path / "v1.h5"), "v1copy", root=tmp_path)
    assert again.content_hash == v1.content_hash


def test_foreign_dsrl_file_without_corkit_metadata(tmp_path):
    rng = np.random.default_rng(0)
    n = 12
    obs = rng.standard_normal((n + 1, 2)).astype(np.float32)
    observations, next_obs = obs[:-1].copy(), obs[1:].copy()
    next_obs[4] = 9.0  # episode 1 ends at row 4 (timeout); row 5 starts elsewhere
    timeouts = np.zeros(n, bool)
    timeouts[4] = True
    terminals = np.zeros(n, bool)
    terminals[8] = True  # episode 2 terminates at row 8; rows 9-11 are an unfinished tail
    observations[9] = next_obs[8] + 1
    costs = np.array([0, 1, 0, 0, 1, 0, 0, 0, 1, 0, 0, 1], np.float32)
    path = tmp_path / "dsrl.h5"
    with h5py.File(path, "w") as f:
        for k, v in dict(observations=observations, next_observations=next_obs,
                         actions=rng.uniform(-1, 1, (n, 1)).astype(np.float32),
                         rewards=rng.standard_normal(n).astype(np.float32), costs=costs,
                         terminals=terminals, timeouts=timeouts).items():
            f.create_dataset(k, data=v)
    with pytest.raises(CorkitError, match="does not say which env"):
        import_hdf5(path, "ext", root=tmp_path)
    with pytest.raises(CorkitError, match="no corkit metadata; pass --expert"):
        import_hdf5(path, "ext", root=tmp_path, env_id="toy-cmdp")
    ds = import_hdf5(path, "ext", root=tmp_path, env_id="toy-cmdp", expert="safe")
    e = ds.episodes
    assert list(e.length) == [5, 4, 3]
    assert list(e.terminated) == [False, True, False] and list(e.truncated) == [True, False, True]
    assert list(e.violations) == [2, 1, 1] and set(e.expert) == {"safe_expert"}
    np.testing.assert_array_equal(e.final_observation[0], next_obs[4])
    np.testing.assert_array_equal(ds.states(), observations)


def test_bad_files_are_one_line_errors_and_write_nothing(toy, tmp_path, monkeypatch):
    (tmp_path / "junk.h5").write_bytes(b"not an hdf5 file at all")
    with pytest.raises(CorkitError, match=r"cannot read .*junk.h5 as HDF5"):
        import_hdf5(tmp_path / "junk.h5", "x", root=tmp_path, env_id="toy-cmdp", expert="safe")
    good = export_hdf5(toy, tmp_path / "toy.h5")
    raw = good.read_bytes()
    (tmp_path / "cut.h5").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(CorkitError, match=r"cut.h5"):
        import_hdf5(tmp_path / "cut.h5", "x", root=tmp_path)
    from corkit.envs import EnvSpec, registry

    wide = EnvSpec(id="toy-wide", entry_point="corkit.envs.toy:ToyCMDP", obs_dim=3, act_dim=1,
                   cost_threshold=0.25, max_episode_steps=50, source="test", family="toy")
    monkeypatch.setitem(registry._REGISTRY, "toy-wide", wide)
    with pytest.raises(CorkitError, match=r"holds 2-dim observations .* env 'toy-wide' has 3 and 1"):
        import_hdf5(good, "x", root=tmp_path, env_id="toy-wide")
    with h5py.File(tmp_path / "missing.h5", "w") as f:
        f.create_dataset("observations", data=np.zeros((3, 2), np.float32))
    with pytest.raises(CorkitError, match="missing next_observations, actions"):
        import_hdf5(tmp_path / "missing.h5", "x", root=tmp_path, env_id="toy-cmdp")
    with h5py.File(good, "r+") as f:
        f["rewards"][1] = np.nan
    # corkit's own export records the sha256 of its arrays: an edited value is refused as such
    with pytest.raises(CorkitError, match=r"toy.h5 is corrupt: its arrays do not match the content_sha256"):
        import_hdf5(good, "x", root=tmp_path)
    with h5py.File(good, "r+") as f:
        del f.attrs["content_sha256"]  # from here on: a file from elsewhere, without a hash
    with pytest.raises(CorkitError, match=r"episode 0 of toy.h5 .*next.reward is nan at frame 1"):
        import_hdf5(good, "x", root=tmp_path)
    with h5py.File(good, "r+") as f:
        f["rewards"][1] = 0.0
        f["observations"][23, 1] = np.nan  # a NaN state (rows 20-39 are episode 1)
    with pytest.raises(CorkitError, match=r"episode 1 of toy.h5 .*observation.state is nan at frame 3"):
        import_hdf5(good, "x", root=tmp_path)  # not "split into 6 episodes": the NaN is named
    assert open_catalog(tmp_path).versions("x") == []
