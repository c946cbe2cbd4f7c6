"""Store build (from in-memory sources) and open: layout, filters, integrity, bad input."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

import corkit.store
from corkit.errors import CorkitError
from corkit.store import array_source, write_store
from corkit.store.layout import fingerprint_file
from store_helpers import build, kept_rows, sources


def _siblings(tmp_path):
    return sorted(p.name for p in tmp_path.iterdir())


def test_build_and_open_round_trip(tmp_path):
    path, r, s = build(tmp_path)
    st = corkit.store.open(path)
    assert (st.env_id, st.dim, st.act_dim, st.fitted, st.alpha) == ("toy-cmdp", 4, 2, False, None)
    for src, states, actions in ((r, st.reward_states, st.reward_actions),
                                 (s, st.safe_states, st.safe_actions)):
        S, A = kept_rows(src, np.ones(len(src.episodes), bool))
        np.testing.assert_array_equal(states, S.astype(np.float32))
        np.testing.assert_array_equal(actions, A.astype(np.float32))
        assert states.dtype == np.float32 and states.flags.c_contiguous
    eps = st.episodes
    assert list(eps["set"]) == ["reward"] * 8 + ["safe"] * 6
    for set_name, src in (("reward", r), ("safe", s)):
        e = eps[eps["set"] == set_name].reset_index(drop=True)
        np.testing.assert_array_equal(e["length"], src.episodes["length"])
        np.testing.assert_array_equal(e["start"], np.r_[0, np.cumsum(e["length"])[:-1]])
        np.testing.assert_array_equal(e["stop"] - e["start"], e["length"])
        np.testing.assert_array_equal(e["return"], src.episodes["return"])
        np.testing.assert_array_equal(e["success"], src.episodes["success"])
        assert set(e["source"]) == {src.ref} and set(e["source_hash"]) == {src.content_hash}
    m = st.manifest
    assert m["sets"]["reward"]["n_states"] == len(st.reward_states)
    assert m["sets"]["safe"]["sources"][0]["ref"] == "safe-demos@v1"
    assert _siblings(tmp_path) == ["st"]  # no temporary directory left behind


def test_matrices_are_read_only_memmaps_and_open_does_not_read_them(tmp_path):
    rng = np.random.default_rng(0)
    big = [(rng.normal(size=(20_000, 50)), np.zeros((20_000, 1)))]   # 4 MB of states per set
    path = write_store(tmp_path / "big", [array_source("a@v1", big)], [array_source("b@v1", big)])
    io_path = "/proc/self/io"
    if not os.path.exists(io_path):
        pytest.skip("needs /proc/self/io")

    def rchar():
        with open(io_path) as f:
            return int(next(line for line in f if line.startswith("rchar")).split()[1])

    before = rchar()
    st = corkit.store.open(path)
    read = rchar() - before
    matrix_bytes = 2 * st.reward_states.nbytes
    assert isinstance(st.reward_states, np.memmap) and isinstance(st.safe_states, np.memmap)
    assert st.reward_states.filename and st.reward_states.mode == "r"
    # headers, manifest, episode index and sampled fingerprints only (~200 KiB per matrix)
    assert read < 0.15 * matrix_bytes, (read, matrix_bytes)
    with pytest.raises(ValueError):
        st.reward_states[0, 0] = 1.0


def test_build_is_deterministic(tmp_path):
    a, _, _ = build(tmp_path, "one")
    b, _, _ = build(tmp_path, "two")
    ma, mb = corkit.store.open(a).manifest, corkit.store.open(b).manifest
    assert ma["content_hash"] == mb["content_hash"] and ma["files"] == mb["files"]
    c, _, _ = build(tmp_path, "three", seed=1)
    assert corkit.store.open(c).content_hash != ma["content_hash"]


@pytest.mark.parametrize("filters,expect", [
    (["success"], lambda m: m["success"]),
    (["min-return=30"], lambda m: m["return"] >= 30),
    (["max-cost=1"], lambda m: m["cost"] <= 1),
    (["max-violations=0"], lambda m: m["violations"] <= 0),
    (["success", "min-return=25", "max-cost=2"],
     lambda m: m["success"] & (m["return"] >= 25) & (m["cost"] <= 2)),
])
def test_filters_keep_the_right_episodes(tmp_path, filters, expect):
    r, s = sources()
    path = write_store(tmp_path / "f", [r], [s], reward_filters=filters)
    st = corkit.store.open(path)
    keep = expect(r.episodes).to_numpy()
    S, A = kept_rows(r, keep)
    np.testing.assert_array_equal(st.reward_states, S.astype(np.float32))
    np.testing.assert_array_equal(st.reward_actions, A.astype(np.float32))
    e = st.episodes[st.episodes["set"] == "reward"]
    np.testing.assert_array_equal(e["source_episode"], np.flatnonzero(keep))
    assert len(st.safe_states) == s.episodes["length"].sum()  # the safe set is unfiltered
    assert st.manifest["sets"]["reward"]["filters"] == filters and st.manifest["sets"]["safe"]["filters"] == []


def test_several_sources_per_set(tmp_path):
    r, s = sources(0)
    r2, _ = sources(1)
    r2.ref = "human-demos@v3"
    path = write_store(tmp_path / "m", [r, r2], [s])
    st = corkit.store.open(path)
    S1, _ = kept_rows(r, np.ones(8, bool))
    S2, _ = kept_rows(r2, np.ones(8, bool))
    np.testing.assert_array_equal(st.reward_states, np.concatenate([S1, S2]).astype(np.float32))
    assert list(st.episodes.query("set == 'reward'")["source"].unique()) == ["reward-demos@v1", "human-demos@v3"]


def _expect_error(tmp_path, match, *args, **kw):
    with pytest.raises(CorkitError, match=match) as exc:
        write_store(tmp_path / "bad", *args, **kw)
    assert "\n" not in str(exc.value)
    assert not (tmp_path / "bad").exists() and not any(p.name.startswith(".bad") for p in tmp_path.iterdir())


def test_empty_set_after_filtering(tmp_path):
    r, s = sources()
    _expect_error(tmp_path, r"the safe set is empty after filters min-return=1000 "
                            r"\(safe-demos@v1: 0/6 episodes\)", [r], [s], safe_filters=["min-return=1000"])


def test_different_envs_or_dims_are_refused(tmp_path):
    r, s = sources()
    other_env, _ = sources(env_id="point-goal")
    _expect_error(tmp_path, r"safe dataset reward-demos@v1 has env 'point-goal' but reward dataset "
                            r"reward-demos@v1 has 'toy-cmdp'", [r], [other_env])
    wide, _ = sources(dim=5)
    _expect_error(tmp_path, "observation dim 5 .* has 4", [r], [wide])
    rng = np.random.default_rng(0)
    acts = array_source("acts@v1", [(rng.normal(size=(5, 4)), np.zeros((5, 3)))], env_id="toy-cmdp")
    _expect_error(tmp_path, "action dim 3", [r], [acts])


def test_nan_states_are_refused_naming_the_episode(tmp_path):
    r, s = sources()
    eps = [(np.ones((4, 4)), np.zeros((4, 2))), (np.ones((4, 4)), np.zeros((4, 2)))]
    eps[1][0][2, 3] = np.nan
    _expect_error(tmp_path, r"dataset nan@v1: observation.state of episode 1 contains NaN/inf",
                  [r], [array_source("nan@v1", eps, env_id="toy-cmdp")])
    eps[1][0][2, 3] = 0.0
    eps[0][1][0, 0] = np.inf
    _expect_error(tmp_path, "action of episode 0 contains NaN/inf",
                  [r], [array_source("nan@v1", eps, env_id="toy-cmdp")])


def test_metadata_that_disagrees_with_the_frames_is_refused(tmp_path):
    r, s = sources()
    s.episodes.loc[2, "length"] += 1
    _expect_error(tmp_path, "episode 2 has .* frames, its metadata says", [r], [s])


def test_bad_filters(tmp_path):
    r, s = sources()
    for f, msg in [("fast", "unknown filter 'fast'"), ("min-return=abc", "needs a number"),
                   ("success=1", "takes no value"), ("max-cost=nan", "finite")]:
        _expect_error(tmp_path, msg, [r], [s], reward_filters=[f])


def test_existing_output_needs_force_and_is_replaced_safely(tmp_path):
    path, _, _ = build(tmp_path)
    old_hash = corkit.store.open(path).content_hash
    r, s = sources(seed=5)
    with pytest.raises(CorkitError, match="already exists; pass --force"):
        write_store(path, [r], [s])
    assert corkit.store.open(path).content_hash == old_hash
    write_store(path, [r], [s], force=True)
    assert corkit.store.open(path).content_hash != old_hash
    assert _siblings(tmp_path) == ["st"]
    other = tmp_path / "notastore"
    other.mkdir()
    (other / "precious.txt").write_text("keep me")
    with pytest.raises(CorkitError, match="not a corkit store; refusing"):
        write_store(other, [r], [s], force=True)
    assert (other / "precious.txt").read_text() == "keep me"


# ---------------------------------------------------------------------------------- open


def test_open_missing_or_not_a_store(tmp_path):
    with pytest.raises(CorkitError, match="no store at .*corkit store build"):
        corkit.store.open(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(CorkitError, match="not a corkit store"):
        corkit.store.open(tmp_path / "empty")


def test_corrupt_or_edited_manifest(tmp_path):
    path, _, _ = build(tmp_path)
    mpath = path / "manifest.json"
    good = mpath.read_text()
    mpath.write_text(good[:40])
    with pytest.raises(CorkitError, match="manifest.json is corrupt"):
        corkit.store.open(path)
    m = json.loads(good)
    m["files"]["reward_states.npy"]["sha256"] = "0" * 64
    mpath.write_text(json.dumps(m))
    with pytest.raises(CorkitError, match="content_hash does not match the file hashes"):
        corkit.store.open(path)
    m = json.loads(good)
    m["format"] = "corkit-store/99"
    mpath.write_text(json.dumps(m))
    with pytest.raises(CorkitError, match="unknown store format"):
        corkit.store.open(path)


def test_matrix_that_does_not_match_the_manifest(tmp_path):
    path, _, _ = build(tmp_path)
    f = path / "safe_states.npy"
    data = bytearray(f.read_bytes())
    # same size, different values (another build's matrix): the sampled fingerprint catches it
    f.write_bytes(bytes(data[:128]) + bytes(len(data) - 128))
    with pytest.raises(CorkitError, match=r"safe_states.npy does not match its manifest hash"):
        corkit.store.open(path)
    f.write_bytes(bytes(data[:-4]))
    with pytest.raises(CorkitError, match="safe_states.npy has .* bytes, manifest says"):
        corkit.store.open(path)
    f.unlink()
    with pytest.raises(CorkitError, match="safe_states.npy is missing"):
        corkit.store.open(path)


def test_full_verification_catches_a_single_flipped_byte(tmp_path):
    rng = np.random.default_rng(0)
    eps = [(rng.normal(size=(5000, 40)), np.zeros((5000, 1)))]
    path = write_store(tmp_path / "v", [array_source("a@v1", eps)], [array_source("b@v1", eps)])
    f = path / "reward_states.npy"
    fp = fingerprint_file(f)
    with open(f, "r+b") as fh:  # a byte that the sampled fingerprint does not cover
        for off in range(70_000, f.stat().st_size, 997):
            fh.seek(off)
            b = fh.read(1)
            fh.seek(off)
            fh.write(bytes([b[0] ^ 1]))
            fh.flush()
            if fingerprint_file(f) == fp:
                break
            fh.seek(off)
            fh.write(b)
    corkit.store.open(path)  # quick open: sizes, headers, fingerprints
    with pytest.raises(CorkitError, match="reward_states.npy does not match its manifest hash"):
        corkit.store.open(path, verify=True)


def test_episode_index_tampering_is_detected(tmp_path):
    path, _, _ = build(tmp_path)
    import pandas as pd

    e = pd.read_parquet(path / "episodes.parquet")
    e.loc[0, "return"] = 1e9
    e.to_parquet(path / "episodes.parquet", index=False)
    with pytest.raises(CorkitError, match="episodes.parquet (has .* bytes|does not match)"):
        corkit.store.open(path)


def test_cor_on_unfitted_store_says_to_run_fit(tmp_path):
    path, _, _ = build(tmp_path)
    st = corkit.store.open(path)
    with pytest.raises(CorkitError, match=r"no CoR statistics yet; run `corkit fit --store .*st`"):
        st.cor(np.zeros((2, 4), np.float32))


def test_build_streams_with_bounded_memory(tmp_path):
    """~48 MB of states (two sets) generated batch by batch: the build's peak allocation stays near a batch."""
    import tracemalloc

    import pandas as pd

    from corkit.store import EpisodeSource

    n_eps, length, dim = 25, 4000, 60

    def lazy(seed):
        meta = pd.DataFrame({"episode_index": range(n_eps), "length": length, "return": 0.0,
                             "cost": 0.0, "violations": 0, "success": True})

        def batches():
            rng = np.random.default_rng(seed)
            for e in range(n_eps):
                for lo in range(0, length, 1000):
                    yield (np.full(1000, e), rng.standard_normal((1000, dim), dtype=np.float32),
                           np.zeros((1000, 1), np.float32))

        return EpisodeSource(f"lazy{seed}@v1", f"h{seed}", "toy", dim, 1, meta, batches)

    tracemalloc.start()
    try:
        path = write_store(tmp_path / "lazy", [lazy(0)], [lazy(1)])
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    st = corkit.store.open(path)
    total = st.reward_states.nbytes + st.safe_states.nbytes
    assert total > 45e6 and peak < 8e6, (total, peak)
    first = next(lazy(0).batches())[1]
    np.testing.assert_array_equal(st.reward_states[:1000], first)
