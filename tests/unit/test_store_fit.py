"""`fit_store`: statistics equal to brute force, mergeable, diagnostics, atomic writes, bad input."""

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


def test_diagnostics_match_an_independent_computation(tmp_path):
    path, _, _ = build(tmp_path, n_reward=10, n_safe=10)
    rep = fit_store(FitConfig(store=path))
    st = corkit.store.open(path)
    A, B = np.asarray(st.reward_states), np.asarray(st.safe_states)
    for d, S, own in zip(rep.sets, (A, B), (lambda c: c > 0.5, lambda c: c < 0.5)):
        c = brute_cor(S, A, B)
        assert d.n_states == len(S) == d.n_quantile
        assert d.mean == pytest.approx(c.mean(), rel=1e-6)
        np.testing.assert_allclose([d.q05, d.q50, d.q95], np.quantile(c, [0.05, 0.5, 0.95]), rtol=1e-6)
        assert d.own_side == pytest.approx(own(c).mean())
    assert rep.separated and rep.warning is None
    assert rep.mean_distance == pytest.approx(np.linalg.norm(A.mean(0, dtype=np.float64) - B.mean(0, dtype=np.float64)))
    saved = json.loads((path / "stats.json").read_text())
    assert saved["diagnostics"]["sets"][0]["mean"] == rep.sets[0].mean
    assert st.stats.diagnostics["separated"] is True


def test_quantiles_from_a_stride_sample_beyond_the_cap(tmp_path):
    path, _, _ = build(tmp_path)
    rep = fit_store(FitConfig(store=path, quantile_sample=10))
    st = corkit.store.open(path)
    n = len(st.reward_states)
    stride = -(-n // 10)
    c = st.cor(st.reward_states)
    d = rep.sets[0]
    assert d.n_quantile == len(c[::stride])
    np.testing.assert_allclose([d.q05, d.q50, d.q95], np.quantile(c[::stride].astype(np.float64), [0.05, 0.5, 0.95]))
    assert d.mean == pytest.approx(c.mean(dtype=np.float64), rel=1e-6)  # the mean is over all states


def test_identical_experts_warn_that_the_sets_do_not_separate(tmp_path):
    rng = np.random.default_rng(0)
    eps = [(rng.normal(size=(50, 3)), np.zeros((50, 1))) for _ in range(4)]
    path = write_store(tmp_path / "same", [array_source("a@v1", eps)], [array_source("b@v1", eps)])
    rep = fit_store(FitConfig(store=path))
    assert not rep.separated
    assert "do not separate" in rep.warning and "reward 0.0%" in rep.warning
    assert rep.warning.endswith("or try --normalize standard")
    assert all(d.q05 == d.q95 == d.mean == 0.5 for d in rep.sets)
    # Already normalised: the warning does not suggest the option in use.
    rep = fit_store(FitConfig(store=path, normalize="standard"))
    assert "do not separate" in rep.warning and "--normalize" not in rep.warning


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
