"""The LeRobot v3.0 layout: schema, metadata, stats, and that pandas/pyarrow read it unchanged."""

import json

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from corkit.benchmarks.datasets import synthetic_episodes
from corkit.datasets import lerobot as fmt
from corkit.datasets import load, open_catalog
from corkit.errors import CorkitError


def write(root, name, episodes, obs_dim, act_dim, env_id="bench", fps=50):
    with open_catalog(root).writer(name, env_id=env_id, obs_dim=obs_dim, act_dim=act_dim, fps=fps) as w:
        for ep in episodes:
            w.add_episode(ep)
    return load(name, root)


def test_layout_and_info_json_follow_lerobot_v30(tmp_path):
    ds = write(tmp_path, "d", synthetic_episodes(3, 7, 4, 2), 4, 2)
    for rel in ("meta/info.json", "meta/stats.json", "meta/tasks.parquet",
                "meta/episodes/chunk-000/file-000.parquet", "data/chunk-000/file-000.parquet"):
        assert (ds.path / rel).is_file(), rel
    info = json.loads((ds.path / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0"
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] is None and info["chunks_size"] == 1000 and info["fps"] == 50
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (3, 21, 2)
    assert info["splits"] == {"train": "0:3"}
    assert info["features"]["observation.state"] == {"dtype": "float32", "shape": [4], "names": None}
    assert info["features"]["next.done"]["dtype"] == "bool"
    assert list(info["features"])[-5:] == ["timestamp", "frame_index", "episode_index", "index", "task_index"]


def test_frame_columns_types_and_index_columns(tmp_path):
    eps = synthetic_episodes(2, 5, 3, 1)
    ds = write(tmp_path, "d", eps, 3, 1, fps=10)
    schema = pq.read_schema(ds.path / "data/chunk-000/file-000.parquet")
    assert schema.field("observation.state").type == pa.list_(pa.float32(), 3)
    # a 1-dim vector is a plain column: lerobot maps shape (1,) to a scalar datasets.Value
    assert schema.field("action").type == pa.float32()
    assert schema.field("next.done").type == pa.bool_()
    t = ds.frames().to_pydict()
    assert t["frame_index"] == [0, 1, 2, 3, 4] * 2
    assert t["episode_index"] == [0] * 5 + [1] * 5
    assert t["index"] == list(range(10))
    assert t["next.done"] == [False] * 4 + [True] + [False] * 4 + [True]
    np.testing.assert_array_equal(t["timestamp"], np.float32([0, .1, .2, .3, .4] * 2))
    np.testing.assert_array_equal(ds.states(), np.concatenate([e.states for e in eps]))
    assert ds.actions().shape == (10, 1) and ds.actions().dtype == np.float32


def test_pandas_and_pyarrow_read_the_files_directly(tmp_path):
    eps = synthetic_episodes(4, 6, 3, 2)
    ds = write(tmp_path, "d", eps, 3, 2)
    df = pd.read_parquet(ds.path / "data")  # the whole data folder, as a user would
    assert len(df) == 24
    np.testing.assert_array_equal(np.stack(df["observation.state"].to_numpy()),
                                  np.concatenate([e.states for e in eps]))
    tasks = pd.read_parquet(ds.path / "meta/tasks.parquet")  # lerobot: index = task string
    assert list(tasks.index) == ["reward_expert", "safe_expert"]
    assert tasks.loc["safe_expert", "task_index"] == 1
    table = pq.read_table(ds.path / "meta/episodes/chunk-000/file-000.parquet")
    for col in ("episode_index", "tasks", "length", "data/chunk_index", "data/file_index",
                "dataset_from_index", "dataset_to_index", "meta/episodes/chunk_index",
                "meta/episodes/file_index", "stats/observation.state/mean"):
        assert col in table.column_names, col
    assert table.column("tasks").to_pylist() == [["reward_expert"], ["safe_expert"]] * 2
    frames_task = ds.frames(["task_index"]).column(0).to_pylist()
    assert frames_task == [0] * 6 + [1] * 6 + [0] * 6 + [1] * 6


def test_episode_metadata_matches_the_frames(tmp_path):
    eps = synthetic_episodes(3, 9, 2, 2)
    ds = write(tmp_path, "d", eps, 2, 2)
    e = ds.episodes
    assert list(e.columns[:12]) == ["episode_index", "length", "expert", "env_id", "policy_id",
                                    "policy_hash", "controller", "seed", "return", "cost",
                                    "violations", "success"]
    frames = ds.frames().to_pandas()
    for i, ep in enumerate(eps):
        rows = frames[frames.episode_index == i]
        assert e["return"][i] == np.sum(rows["next.reward"].to_numpy(), dtype=np.float64)
        assert e["cost"][i] == pytest.approx(float(np.sum(ep.costs, dtype=np.float64)), rel=1e-12)
        assert e["violations"][i] == int(ep.violations.sum())
        assert e["seed"][i] == ep.seed and e["controller"][i] == "synthetic"
        np.testing.assert_array_equal(e["final_observation"][i], ep.final_state)
    assert list(e["dataset_from_index"]) == [0, 9, 18] and list(e["dataset_to_index"]) == [9, 18, 27]


def test_stats_json_equals_numpy_over_all_frames_across_versions(tmp_path):
    eps = synthetic_episodes(5, 11, 3, 2, seed=3)
    write(tmp_path, "d", eps[:2], 3, 2)
    ds = write(tmp_path, "d", eps[2:], 3, 2)  # v2: stats pooled from v1's per-episode stats
    stats = json.loads((ds.path / "meta/stats.json").read_text())
    states = np.concatenate([e.states for e in eps]).astype(np.float64)
    st = stats["observation.state"]
    np.testing.assert_allclose(st["mean"], states.mean(0), rtol=1e-12)
    np.testing.assert_allclose(st["std"], states.std(0), rtol=1e-10)
    np.testing.assert_array_equal(st["min"], states.min(0))
    np.testing.assert_array_equal(st["max"], states.max(0))
    assert st["count"] == [55]
    idx = stats["index"]
    assert idx["min"] == [0] and idx["max"] == [54] and idx["mean"] == pytest.approx([27.0])
    assert stats["next.done"]["mean"] == pytest.approx([5 / 55])


@pytest.mark.parametrize("field", ["states", "actions", "rewards", "costs"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_values_are_rejected_naming_the_episode(tmp_path, field, bad):
    eps = synthetic_episodes(3, 5, 2, 2)
    getattr(eps[2], field).reshape(-1)[3] = bad
    with pytest.raises(CorkitError, match=r"episode 2 .*(NaN|inf).*nothing written"):
        write(tmp_path, "d", eps, 2, 2)
    assert open_catalog(tmp_path).versions("d") == []
    assert not (tmp_path / "d").exists()  # a name without a version leaves no folder, lock included


def test_wrong_shapes_are_rejected(tmp_path):
    ep = synthetic_episodes(1, 5, 2, 2)[0]
    with pytest.raises(CorkitError, match=r"observation.state has shape \(5, 2\), expected \(5, 3\)"):
        write(tmp_path, "d", [ep], 3, 2)
    with pytest.raises(CorkitError, match="unknown expert kind 'teacher'"):
        fmt.expert_task("teacher")
    assert fmt.expert_task("safe") == "safe_expert"
