"""`fit_store`: statistics equal to brute force, mergeable, held-out separation diagnostics
(against an independent computation; their JSON schema), atomic writes, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import corkit.store
from cor_reference import brute_cor
from corkit.errors import CorkitError
from corkit.store import FitConfig, array_source, fit_store, write_store
from store_helpers import build


def _brute_stats(x):
    x = np.asarray(x, dtype=np.float64)
    mu = x.mean(0)
    return mu, np.mean(np.sum((x - mu) ** 2, axis=1))


def test_fit_statistics_equal_brute_force_and_shards(tmp_path):
    path, _, _ = build(tmp_path, n_reward=12, n_safe=9)
    whole = fit_store(FitConfig(store=path))
    st = corkit.store.open(path)
    assert st.fitted and st.alpha == 3.0 and st.normalize == "none"
    for set_name in ("reward", "safe"):
        mu, msd = _brute_stats(st.states(set_name))
        np.testing.assert_allclose(getattr(st.stats, f"mu_{set_name}"), mu, rtol=1e-13, atol=1e-14)
        assert getattr(st.stats, f"msd_{set_name}") == pytest.approx(msd, rel=1e-12)
    assert whole.msd_reward == st.stats.msd_reward
    # fitting in shards of 7 rows (merged with Chan's update) gives the same numbers
    fit_store(FitConfig(store=path, chunk_rows=7))
    sharded = corkit.store.open(path).stats
    np.testing.assert_allclose(sharded.mu_reward, st.stats.mu_reward, rtol=1e-13, atol=1e-15)
    assert sharded.msd_safe == pytest.approx(st.stats.msd_safe, rel=1e-12)


def test_store_cor_equals_the_paper_formula_over_its_own_sets(tmp_path):
    path, _, _ = build(tmp_path)
    fit_store(FitConfig(store=path, alpha=2.5))
    st = corkit.store.open(path)
    A, B = np.asarray(st.reward_states), np.asarray(st.safe_states)
    queries = np.random.default_rng(0).normal(0, 2, (200, 4)).astype(np.float32)
    for S in (queries, A, B):
        ref = brute_cor(S, A, B, alpha=2.5)
        np.testing.assert_allclose(st.cor(S), ref, rtol=1e-5)
        got_t = st.cor(torch.from_numpy(np.array(S)))
        assert isinstance(got_t, torch.Tensor)
        np.testing.assert_allclose(got_t.numpy(), ref, rtol=1e-5)


def _held_out_reference(st, seed=0, fraction=0.2, kernel=brute_cor):
    """The held-out evaluation redone by hand: same seeded split, the formula by brute force."""
    from corkit.store.separation import split_ranges

    rng = np.random.default_rng(seed)
    fit, held = {}, {}
    for s in ("reward", "safe"):
        lengths = st.episodes[st.episodes["set"] == s]["length"].to_numpy()
        stops = np.cumsum(lengths)     # the rows of each episode, from the lengths alone
        sp = split_ranges(np.stack([stops - lengths, stops], 1), fraction, rng)
        X = np.asarray(st.states(s))
        fit[s], held[s] = X[sp.fit_rows], X[sp.held_out_rows]
    return {s: kernel(held[s], fit["reward"], fit["safe"]) for s in ("reward", "safe")}


def _pairwise_auc(a, b):
    return float(((a[:, None] > b[None, :]) + 0.5 * (a[:, None] == b[None, :])).mean())


def test_held_out_diagnostics_match_an_independent_computation(tmp_path):
    path, _, _ = build(tmp_path, n_reward=10, n_safe=10)
    rep = fit_store(FitConfig(store=path))
    st = corkit.store.open(path)
    ref = _held_out_reference(st)
    sep = rep.separation[0]
    assert sep.kernel == "paper" and len(rep.separation) == 1
    for s in ("reward", "safe"):
        q = sep.quantiles[s]
        assert rep.holdout["split"][s]["evaluated_states"] == len(ref[s])
        assert rep.holdout["split"][s]["held_out_episodes"] == 2
        np.testing.assert_allclose([q["q05"], q["q25"], q["q50"], q["q75"], q["q95"]],
                                   np.quantile(ref[s], [0.05, 0.25, 0.5, 0.75, 0.95]), rtol=1e-5)
        assert q["mean"] == pytest.approx(ref[s].mean(), rel=1e-5)
    assert sep.auc == pytest.approx(_pairwise_auc(ref["reward"], ref["safe"]), abs=1e-9)
    # each set weighs ½ in the spread: brute force, repeat each set's values by the other's size
    # (equal total weights) and take the inverted-CDF quantiles of the pool
    a, b = ref["reward"], ref["safe"]
    pooled = np.quantile(np.r_[np.repeat(a, len(b)), np.repeat(b, len(a))], [0.05, 0.95], method="inverted_cdf")
    assert sep.spread == pytest.approx(pooled[1] - pooled[0], abs=1e-5)
    assert sep.shaping_range["reward"] == pytest.approx(0.1 * sep.spread)
    assert sep.shaping_range["cost"] == pytest.approx(0.01 * sep.spread)
    assert rep.mean_distance == pytest.approx(np.linalg.norm(
        np.asarray(st.reward_states, np.float64).mean(0) - np.asarray(st.safe_states, np.float64).mean(0)))
    saved = json.loads((path / "stats.json").read_text())
    assert saved["diagnostics"]["separation"][0]["auc"] == sep.auc
    assert st.stats.diagnostics["schema"] == "corkit-fit/2"


def test_held_out_episodes_are_their_own_rows_when_batches_hold_several_episodes(tmp_path):
    """A dataset source reads many episodes per batch; the split must still hold out whole,
    distinct episodes (a store whose index offsets are wrong is repaired from the lengths)."""
    from store_helpers import sources

    r, s = sources(n_reward=10, n_safe=10)
    for src in (r, s):
        def one_batch(inner=src.batches):
            yield tuple(np.concatenate(x) for x in zip(*inner()))
        src.batches = one_batch
    path = write_store(tmp_path / "mb", [r], [s])
    rep = fit_store(FitConfig(store=path))
    st = corkit.store.open(path)
    ref = _held_out_reference(st)
    for s_ in ("reward", "safe"):
        assert rep.holdout["split"][s_]["evaluated_states"] == len(ref[s_])
        np.testing.assert_allclose(rep.separation[0].quantiles[s_]["q50"], np.quantile(ref[s_], 0.5), rtol=1e-5)
    assert rep.holdout["episode_index_rebuilt"] is False  # today's store build writes sound offsets


def test_broken_episode_offsets_are_rebuilt_from_the_lengths_or_refused():
    """The repair path of stores built before the offset fix (every episode of a read batch got
    the batch's first row): the ranges come back from the lengths, in index order."""
    import pandas as pd

    from corkit.errors import CorkitError
    from corkit.store.fit import episode_ranges

    class Stub:
        path = "stores/old"

        def __init__(self, starts, stops, lengths):
            self.episodes = pd.DataFrame({"set": "reward", "start": starts, "stop": stops, "length": lengths})

        def states(self, set_name):
            return np.zeros((9, 2), np.float32)

    sound, rebuilt = episode_ranges(Stub([0, 4], [4, 9], [4, 5]), "reward")
    assert sound.tolist() == [[0, 4], [4, 9]] and rebuilt is False
    ranges, rebuilt = episode_ranges(Stub([0, 0, 0], [2, 3, 4], [2, 3, 4]), "reward")
    assert ranges.tolist() == [[0, 2], [2, 5], [5, 9]] and rebuilt is True
    with pytest.raises(CorkitError, match="the reward episode index does not cover the set's 9 states"):
        episode_ranges(Stub([0, 0], [2, 3], [2, 3]), "reward")


def test_a_different_seed_holds_out_different_episodes(tmp_path):
    path, _, _ = build(tmp_path, n_reward=10, n_safe=10)
    a = fit_store(FitConfig(store=path, seed=0)).separation[0].quantiles
    b = fit_store(FitConfig(store=path, seed=0)).separation[0].quantiles
    c = fit_store(FitConfig(store=path, seed=3)).separation[0].quantiles
    assert a == b and a != c


def test_held_out_sample_is_a_stride_beyond_the_cap(tmp_path):
    path, _, _ = build(tmp_path, n_reward=10, n_safe=10)
    rep = fit_store(FitConfig(store=path, holdout_sample=7))
    assert rep.holdout["split"]["reward"]["evaluated_states"] == 7
    full = fit_store(FitConfig(store=path)).holdout["split"]["reward"]
    assert full["evaluated_states"] == full["held_out_states"] > 7


def test_identical_experts_warn_that_the_sets_do_not_separate(tmp_path):
    rng = np.random.default_rng(0)
    eps = [(rng.normal(size=(50, 3)), np.zeros((50, 1))) for _ in range(4)]
    path = write_store(tmp_path / "same", [array_source("a@v1", eps)], [array_source("b@v1", eps)])
    rep = fit_store(FitConfig(store=path))
    assert not rep.separated
    sep = rep.separation[0]
    # the same states in both sets (each split on its own, so the fit parts differ slightly)
    assert abs(sep.auc - 0.5) < 0.1 and sep.spread < 0.02
    assert all(abs(q["q50"] - 0.5) < 0.01 for q in sep.quantiles.values())
    assert "do not separate under the paper kernel: held-out AUC" in rep.warning
    assert "too little to guide" in rep.warning and "--compare" in rep.warning
    assert rep.warning.endswith("or try --normalize standard, or check that the two experts behave differently")
    # Already normalised: the warning does not suggest the option in use.
    rep = fit_store(FitConfig(store=path, normalize="standard", compare=True))
    assert "do not separate" in rep.warning and "--normalize" not in rep.warning
    assert "--compare" not in rep.warning and [s.kernel for s in rep.separation] == ["paper", "knn", "classifier"]


def test_a_kernel_that_ranks_but_barely_varies_is_warned_about(tmp_path):
    """One narrow dimension tells the sets apart, two wide ones do not: the paper formula ranks
    the states perfectly (its log-ratio is linear in the narrow one) but the sets' spread
    (msd ≈ 200) squeezes CoR to 0.5 ± 0.01; a classifier spreads it over (0, 1)."""
    rng = np.random.default_rng(1)
    nuisance = rng.normal(0, 10, (40, 3)) * [0, 1, 1]   # every episode, both sets: equal msd

    def eps(shift):
        return [(nuisance + rng.normal(shift, 0.1, (40, 3)) * [1, 0, 0], np.zeros((40, 1)))
                for _ in range(5)]

    path = write_store(tmp_path / "w", [array_source("a@v1", eps(1.0))], [array_source("b@v1", eps(-1.0))])
    rep = fit_store(FitConfig(store=path, compare=True, epochs=40))
    paper, knn, clf = rep.separation
    assert paper.auc > 0.95 and paper.spread < 0.05 and not paper.separated
    assert len(paper.problems) == 1 and "too little to guide" in paper.problems[0]
    assert clf.separated and clf.spread > 0.9
    assert "The classifier kernel does" in rep.warning and rep.warning.endswith("--kernel classifier")


def test_fit_report_json_schema(tmp_path):
    path, _, _ = build(tmp_path)
    d = json.loads(json.dumps(fit_store(FitConfig(store=path, kernel="knn", k=2, compare=True)).to_dict()))
    assert set(d) == {"schema", "store", "content_hash", "alpha", "normalize", "msd_reward", "msd_safe",
                      "mean_distance", "kernel", "holdout", "lambda_r", "lambda_c", "expert_per_step",
                      "separation", "separated", "warning", "thresholds"}
    assert d["schema"] == "corkit-fit/2" and d["thresholds"] == {"min_auc": 0.75, "min_spread": 0.25}
    assert set(d["kernel"]) == {"name", "params", "files", "info"}
    assert d["kernel"]["params"] == {"k": 2, "index": "flat", "nprobe": None, "ef_search": None}
    assert set(d["holdout"]) == {"fraction", "seed", "sample", "split", "episode_index_rebuilt"}
    for s in ("reward", "safe"):
        assert set(d["holdout"]["split"][s]) == {"unit", "fit_episodes", "held_out_episodes", "fit_states",
                                                 "held_out_states", "evaluated_states"}
        assert set(d["expert_per_step"][s]) == {"reward", "cost"}
    assert [s["kernel"] for s in d["separation"]] == ["knn", "paper", "classifier"]
    for sep in d["separation"]:
        assert set(sep) == {"kernel", "params", "auc", "quantiles", "spread", "shaping_range", "separated",
                            "problems", "fit_seconds"}
        assert set(sep["shaping_range"]) == {"reward", "cost"} and 0 <= sep["auc"] <= 1
        for q in sep["quantiles"].values():
            assert set(q) == {"q05", "q25", "q50", "q75", "q95", "mean", "own_side"}
            assert all(isinstance(v, float) for v in q.values())
        assert isinstance(sep["separated"], bool) and isinstance(sep["problems"], list)
    assert d["separated"] == d["separation"][0]["separated"]


def test_standard_normalisation(tmp_path):
    rng = np.random.default_rng(1)
    scale = np.array([1.0, 100.0, 0.01])
    ra = [(rng.normal(0.5, 1, (60, 3)) * scale, np.zeros((60, 1)))]
    sa = [(rng.normal(-0.5, 1, (60, 3)) * scale, np.zeros((60, 1)))]
    path = write_store(tmp_path / "n", [array_source("a@v1", ra)], [array_source("b@v1", sa)])
    fit_store(FitConfig(store=path, normalize="standard"))
    st = corkit.store.open(path)
    A, B = np.asarray(st.reward_states, np.float64), np.asarray(st.safe_states, np.float64)
    pooled = np.concatenate([A, B])
    m, sd = pooled.mean(0), pooled.std(0)
    np.testing.assert_allclose(st.stats.norm_mean, m, rtol=1e-12)
    np.testing.assert_allclose(st.stats.norm_std, sd, rtol=1e-12)
    S = rng.normal(0, 1.5, (100, 3)).astype(np.float32) * scale.astype(np.float32)
    z = lambda x: (np.asarray(x, np.float64) - m) / sd  # noqa: E731
    np.testing.assert_allclose(st.cor(S), brute_cor(z(S), z(A), z(B)), rtol=1e-5)


def test_fit_bad_input_writes_nothing(tmp_path):
    path, _, _ = build(tmp_path)
    fit_store(FitConfig(store=path))
    before = (path / "stats.json").read_bytes()
    for cfg, msg in [(FitConfig(store=path, alpha=0.0), "alpha must be a finite number > 0"),
                     (FitConfig(store=path, alpha=float("nan")), "alpha"),
                     (FitConfig(store=path, normalize="minmax"), "unknown --normalize 'minmax'"),
                     (FitConfig(store=path, holdout=0.0), "--holdout must be between 0 and 1"),
                     (FitConfig(store=path, lambda_r=-1.0), "--lambda-r must be a finite number >= 0"),
                     (FitConfig(store=tmp_path / "none"), "no store at")]:
        with pytest.raises(CorkitError, match=msg):
            fit_store(cfg)
        assert (path / "stats.json").read_bytes() == before
    assert sorted(p.name for p in path.iterdir() if p.name.startswith(".")) == []


def test_fit_verifies_the_matrices_it_reads(tmp_path):
    path, _, _ = build(tmp_path)
    f = path / "reward_states.npy"
    data = bytearray(f.read_bytes())
    data[200] ^= 0xFF
    # flip a byte and rewrite the fingerprint in the manifest so only a full hash can tell
    f.write_bytes(bytes(data))
    m = json.loads((path / "manifest.json").read_text())
    from corkit.store.layout import content_hash, fingerprint_file

    m["files"]["reward_states.npy"]["fingerprint"] = fingerprint_file(f)
    m["content_hash"] = content_hash(m)
    (path / "manifest.json").write_text(json.dumps(m))
    corkit.store.open(path)
    with pytest.raises(CorkitError, match="reward_states.npy does not match its manifest hash"):
        fit_store(FitConfig(store=path))
    assert not (path / "stats.json").exists()


def test_stale_or_corrupt_stats_are_reported_and_refit_repairs_them(tmp_path):
    path, _, _ = build(tmp_path)
    fit_store(FitConfig(store=path))
    spath = path / "stats.json"
    d = json.loads(spath.read_text())
    d["store_content_hash"] = "f" * 64
    spath.write_text(json.dumps(d))
    with pytest.raises(CorkitError, match="fitted on other store content .* rerun `corkit fit"):
        corkit.store.open(path)
    spath.write_text("{not json")
    with pytest.raises(CorkitError, match="stats.json is corrupt"):
        corkit.store.open(path)
    fit_store(FitConfig(store=path, alpha=5.0))
    assert corkit.store.open(path).alpha == 5.0


def test_cor_wrong_dim_and_nan_through_the_store(tmp_path):
    path, _, _ = build(tmp_path)
    fit_store(FitConfig(store=path))
    st = corkit.store.open(path)
    with pytest.raises(CorkitError, match=r"shape \(N, 4\), got \(3, 5\)"):
        st.cor(np.zeros((3, 5), np.float32))
    x = np.zeros((3, 4), np.float32)
    x[2, 0] = np.nan
    with pytest.raises(CorkitError, match=r"row 2"):
        st.cor(x)
