"""Store build wired to corkit.datasets datasets (written here with the datasets' own writer)."""

from __future__ import annotations

import numpy as np
import pytest

import corkit.store
from cor_reference import brute_cor
from corkit.datasets import load
from corkit.errors import CorkitError, UnknownIdError
from corkit.store import BuildConfig, FitConfig, build_store, fit_store
from store_helpers import make_dataset


@pytest.fixture
def root(tmp_path):
    r = tmp_path / "datasets"
    make_dataset(r, "rew", shift=0.7, seed=1)
    make_dataset(r, "safe", shift=-0.7, n=5, length=20, expert="safe_expert", seed=2)
    make_dataset(r, "human", shift=0.2, n=2, length=15, expert="human", seed=3)
    return r


def test_build_from_datasets_with_filter_and_human(tmp_path, root):
    out = build_store(BuildConfig(out=tmp_path / "stores" / "s", reward=["rew@v1"], safe=["safe@v1"],
                                  human=["human@v1"], filters=["success"], root=root))
    st = corkit.store.open(out)
    rew, safe, human = (load(r, root=root) for r in ("rew@v1", "safe@v1", "human@v1"))

    def kept(ds):
        e = ds.episodes
        return ds.states()[np.repeat(e["success"].to_numpy(), e["length"].to_numpy())]

    np.testing.assert_array_equal(st.reward_states, np.concatenate([kept(rew), kept(human)]))
    np.testing.assert_array_equal(st.safe_states, kept(safe))
    e = st.episodes
    assert set(e["source"]) == {"rew@v1", "safe@v1", "human@v1"}
    assert set(e.loc[e["source"] == "human@v1", "source_kind"]) == {"human"}
    assert set(e.loc[e["source"] == "human@v1", "set"]) == {"reward"}
    assert set(e.loc[e["source"] == "rew@v1", "source_hash"]) == {rew.content_hash}
    np.testing.assert_array_equal(e.loc[e["source"] == "rew@v1", "source_episode"], [0, 2, 4])
    np.testing.assert_allclose(e.loc[e["source"] == "rew@v1", "return"],
                               rew.episodes.set_index("episode_index").loc[[0, 2, 4], "return"])
    assert set(e.loc[e["source"] == "safe@v1", "expert"]) == {"safe_expert"}
    rep = fit_store(FitConfig(store=out))
    st = corkit.store.open(out)
    A, B = np.asarray(st.reward_states), np.asarray(st.safe_states)
    np.testing.assert_allclose(st.cor(B), brute_cor(B, A, B), rtol=1e-5)
    assert rep.content_hash == st.content_hash and rep.kernel["name"] == "paper"


def test_actions_of_datasets_are_kept(tmp_path, root):
    out = build_store(BuildConfig(out=tmp_path / "s", reward=["rew@v1"], safe=["safe@v1"], root=root,
                                  safe_filters=["max-cost=0"]))
    st = corkit.store.open(out)
    np.testing.assert_array_equal(st.reward_actions, load("rew@v1", root=root).actions())
    safe = load("safe@v1", root=root)
    keep = np.repeat(safe.episodes["cost"].to_numpy() <= 0, safe.episodes["length"].to_numpy())
    np.testing.assert_array_equal(st.safe_actions, safe.actions()[keep])


def test_unknown_dataset_and_mismatched_env(tmp_path, root):
    with pytest.raises(UnknownIdError, match="unknown dataset 'nope'"):
        build_store(BuildConfig(out=tmp_path / "s", reward=["nope@v1"], safe=["safe@v1"], root=root))
    make_dataset(root, "other", shift=0.0, env_id="point-goal")
    with pytest.raises(CorkitError, match="safe dataset other@v1 has env 'point-goal' but reward dataset rew@v1"):
        build_store(BuildConfig(out=tmp_path / "s", reward=["rew@v1"], safe=["other@v1"], root=root))
    make_dataset(root, "wide", shift=0.0, dim=5)
    with pytest.raises(CorkitError, match="observation dim 5"):
        build_store(BuildConfig(out=tmp_path / "s", reward=["rew@v1"], safe=["wide@v1"], root=root))
    with pytest.raises(CorkitError, match="reward set is empty"):
        build_store(BuildConfig(out=tmp_path / "s", reward=["rew@v1"], safe=["safe@v1"], root=root,
                                reward_filters=["min-return=1e6"]))
    assert not (tmp_path / "s").exists()
