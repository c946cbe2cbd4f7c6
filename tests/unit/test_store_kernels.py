"""The knn kernel against a brute-force numpy reference (K = set size is the paper's formula),
the approximate indexes' recall, the index files in the store, and the paper kernel unchanged."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import corkit.store
from cor_reference import brute_cor
from corkit.cor import CorEvaluator, CorParams
from corkit.errors import CorkitError
from corkit.hashing import sha256_file
from corkit.store import FitConfig, array_source, fit_store, write_store
from store_helpers import build


def brute_knn_cor(states, reward, safe, k, alpha=3.0, scale=None):
    """Δ_X = sqrt(mean of the K smallest ||(s − x)·w||² over x ∈ X), then the paper's ratio."""
    s = np.asarray(states, np.float64)
    w = 1.0 if scale is None else np.asarray(scale, np.float64)
    deltas = []
    for S in (np.asarray(reward, np.float64), np.asarray(safe, np.float64)):
        d2 = (((s[:, None, :] - S[None, :, :]) * w) ** 2).sum(-1)
        deltas.append(np.sqrt(np.sort(d2, axis=1)[:, :k].mean(1)))
    ta = (1 + deltas[0] / alpha) ** (-(alpha + 1) / 2)
    tb = (1 + deltas[1] / alpha) ** (-(alpha + 1) / 2)
    return ta / (ta + tb)


def _store(tmp_path, name="s", n_eps=(6, 5), length=30, dim=4, seed=0, scale=None):
    rng = np.random.default_rng(seed)
    w = np.ones(dim) if scale is None else np.asarray(scale)

    def eps(n, shift):
        return [(rng.normal(shift, 1.0, (length, dim)) * w, np.zeros((length, 1))) for _ in range(n)]

    return write_store(tmp_path / name, [array_source("a@v1", eps(n_eps[0], 0.5))],
                       [array_source("b@v1", eps(n_eps[1], -0.5))])


@pytest.mark.parametrize("k", [1, 3, 7])
@pytest.mark.parametrize("normalize", ["none", "standard"])
def test_knn_equals_brute_force(tmp_path, k, normalize):
    path = _store(tmp_path, scale=[1.0, 10.0, 0.1, 1.0])
    rep = fit_store(FitConfig(store=path, kernel="knn", k=k, alpha=2.5, normalize=normalize))
    assert rep.kernel["name"] == "knn" and rep.kernel["params"]["k"] == k
    st = corkit.store.open(path)
    A, B = np.asarray(st.reward_states), np.asarray(st.safe_states)
    scale = None if normalize == "none" else 1.0 / st.stats.norm_std
    q = np.random.default_rng(1).normal(0, 1.5, (150, 4)).astype(np.float32) * np.float32([1, 10, 0.1, 1])
    for S in (q, A[:40], B[:40]):
        np.testing.assert_allclose(st.cor(S), brute_knn_cor(S, A, B, k, 2.5, scale), rtol=2e-6, atol=1e-7)
    got = st.cor(torch.from_numpy(q))
    assert isinstance(got, torch.Tensor) and got.dtype == torch.float32
    np.testing.assert_array_equal(got.numpy(), st.cor(q))


def test_knn_with_k_equal_to_the_set_size_is_the_papers_formula(tmp_path):
    path = _store(tmp_path, n_eps=(4, 4), length=25)   # 100 states each
    fit_store(FitConfig(store=path, kernel="knn", k=100))
    st = corkit.store.open(path)
    A, B = np.asarray(st.reward_states), np.asarray(st.safe_states)
    q = np.random.default_rng(2).normal(0, 2, (200, 4)).astype(np.float32)
    ref = brute_cor(q, A, B)
    np.testing.assert_allclose(st.cor(q), ref, rtol=2e-6)
    np.testing.assert_allclose(st.cor(q), st.evaluator(q), rtol=2e-6)  # the closed form


def test_rows_an_approximate_index_cannot_fill_are_searched_exactly(tmp_path):
    path = _store(tmp_path, n_eps=(8, 8), length=25)   # 200 states: 5 IVF lists of ~40
    fit_store(FitConfig(store=path, kernel="knn", index="ivf", nprobe=1, k=60))
    st = corkit.store.open(path)
    A, B = np.asarray(st.reward_states), np.asarray(st.safe_states)
    q = np.random.default_rng(6).normal(0, 1, (30, 4)).astype(np.float32)
    np.testing.assert_allclose(st.cor(q), brute_knn_cor(q, A, B, 60), rtol=2e-6)


def _trajectories(rng, n_eps, length, dim, latent, shift):
    """Expert-like states: smooth walks in a low-dimensional latent space, embedded in dim."""
    emb = np.random.default_rng(99).normal(size=(latent, dim)) / np.sqrt(latent)
    out = []
    for _ in range(n_eps):
        z = np.cumsum(rng.normal(0, 0.1, (length, latent)), 0) + rng.normal(shift, 1, latent)
        out.append((np.tanh(z) @ emb * 3 + 0.05 * rng.normal(size=(length, dim)), np.zeros((length, 1))))
    return out


@pytest.mark.parametrize("index", ["hnsw", "ivf"])
def test_approximate_index_recall_at_its_defaults(tmp_path, index):
    rng = np.random.default_rng(3)
    path = write_store(tmp_path / index,
                       [array_source("a@v1", _trajectories(rng, 12, 500, 24, 6, 0.3))],
                       [array_source("b@v1", _trajectories(rng, 12, 500, 24, 6, -0.3))])
    rep = fit_store(FitConfig(store=path, kernel="knn", index=index, holdout_sample=500))
    info = rep.kernel["info"]
    assert info["recall"] >= 0.95, info
    assert info["exact"] is False and info["recall_queries"] == 1000
    assert set(info["search"]) == ({"ef_search"} if index == "hnsw" else {"nprobe"})
    st = corkit.store.open(path)
    q = np.asarray(st.safe_states[::97])
    from corkit.store import knn
    from corkit.store.kernels import space_of

    space = space_of(st.stats, "knn")
    flat = {s: knn.build_index(st.states(s), space, "flat") for s in ("reward", "safe")}
    ref = knn.KnnKernel(flat, {"reward": st.reward_states, "safe": st.safe_states}, space, 16, 3.0)
    err = np.abs(st.cor(q) - ref(q))
    assert np.quantile(err, 0.95) < 1e-2 and err.max() < 0.1  # only where it misses neighbours


def test_index_files_are_content_addressed_recorded_and_replaced(tmp_path):
    path, _, _ = build(tmp_path)
    fit_store(FitConfig(store=path, kernel="knn", k=2))
    saved = json.loads((path / "stats.json").read_text())
    assert saved["format"] == "corkit-stats/2"
    files = saved["kernel"]["files"]
    assert set(files) == {"reward", "safe"}
    for set_name, f in files.items():
        p = path / f["name"]
        assert p.name.startswith(f"knn-{set_name}-") and p.suffix == ".faiss"
        assert f["sha256"] == sha256_file(p) and f["bytes"] == p.stat().st_size
        assert p.name[len(f"knn-{set_name}-"):-len(".faiss")] == f["sha256"][:16]
    import faiss

    idx = faiss.read_index(str(path / files["reward"]["name"]))
    assert type(idx).__name__ == "IndexFlatL2" and idx.ntotal == len(corkit.store.open(path).reward_states)
    assert not [p for p in path.iterdir() if p.name.startswith(".")]  # no temp files left
    fit_store(FitConfig(store=path))  # back to the paper kernel: the index files go
    assert not list(path.glob("*.faiss"))
    assert corkit.store.open(path).kernel_name == "paper"


def test_paper_kernel_is_bit_identical_to_the_closed_form(tmp_path):
    path, _, _ = build(tmp_path)
    for normalize in ("none", "standard"):
        fit_store(FitConfig(store=path, normalize=normalize))
        st = corkit.store.open(path)
        s = st.stats
        params = s.params()
        # the evaluator corkit used before kernels: CorEvaluator on the float64 statistics
        before = CorEvaluator(CorParams(params.mu_reward, params.msd_reward, params.mu_safe,
                                        params.msd_safe, 3.0, params.scale))
        q = np.random.default_rng(4).normal(0, 3, (5000, 4)).astype(np.float32)
        assert st.kernel is st.evaluator and st.kernel_name == "paper"
        np.testing.assert_array_equal(st.cor(q), before(q))
        assert st.stats.kernel == {"name": "paper", "params": {}, "files": {}, "info": {}}


def test_format_1_stats_read_as_the_paper_kernel(tmp_path):
    path, _, _ = build(tmp_path)
    fit_store(FitConfig(store=path))
    d = json.loads((path / "stats.json").read_text())
    q = np.random.default_rng(5).normal(size=(50, 4)).astype(np.float32)
    want = corkit.store.open(path).cor(q)
    d["format"] = "corkit-stats/1"
    d.pop("kernel")
    (path / "stats.json").write_text(json.dumps(d))
    st = corkit.store.open(path)
    assert st.kernel_name == "paper"
    np.testing.assert_array_equal(st.cor(q), want)


def test_kernel_mismatch_missing_and_corrupt_index_are_one_line(tmp_path):
    path, _, _ = build(tmp_path)
    fit_store(FitConfig(store=path, kernel="knn", k=3))
    st = corkit.store.open(path, kernel="knn")
    with pytest.raises(CorkitError, match=r"fitted for the 'knn' CoR kernel, not 'paper'; refit it "
                                          r"with `corkit fit --store .* --kernel paper`"):
        corkit.store.open(path, kernel="paper")
    with pytest.raises(CorkitError, match="unknown --kernel 'gp'; known kernels: paper, knn, classifier"):
        st.require_kernel("gp")
    f = path / st.stats.kernel["files"]["safe"]["name"]
    data = bytearray(f.read_bytes())
    data[-5] ^= 0xFF                        # same size: found when the index is loaded
    f.write_bytes(bytes(data))
    st = corkit.store.open(path)
    with pytest.raises(CorkitError, match="does not match its record in stats.json .* rerun `corkit fit"):
        st.cor(np.zeros((2, 4), np.float32))
    with pytest.raises(CorkitError, match="does not match its record"):
        corkit.store.open(path, verify=True)
    f.write_bytes(bytes(data[:100]))        # truncated: found at open
    with pytest.raises(CorkitError, match=r"knn-safe-.*\.faiss \(knn kernel\) has 100 bytes"):
        corkit.store.open(path)
    f.unlink()
    with pytest.raises(CorkitError, match=r"\(knn kernel\) is missing; rerun `corkit fit --store .* --kernel knn`"):
        corkit.store.open(path)
    fit_store(FitConfig(store=path, kernel="knn", k=3))   # a refit repairs it
    corkit.store.open(path, verify=True).cor(np.zeros((2, 4), np.float32))


def test_unreadable_index_with_a_matching_record_is_one_line(tmp_path):
    path, _, _ = build(tmp_path)
    fit_store(FitConfig(store=path, kernel="knn", k=3))
    d = json.loads((path / "stats.json").read_text())
    f = path / d["kernel"]["files"]["reward"]["name"]
    f.write_bytes(b"not an index at all")
    d["kernel"]["files"]["reward"].update(bytes=f.stat().st_size, sha256=sha256_file(f))
    (path / "stats.json").write_text(json.dumps(d))
    with pytest.raises(CorkitError, match="is unreadable .* rerun `corkit fit"):
        corkit.store.open(path).cor(np.zeros((1, 4), np.float32))


def test_knn_bad_input(tmp_path):
    path, _, _ = build(tmp_path)
    n_r = len(corkit.store.open(path).reward_states)
    n_s = len(corkit.store.open(path).safe_states)
    for cfg, msg in [(dict(kernel="kde"), "unknown --kernel 'kde'; known kernels: paper, knn, classifier"),
                     (dict(kernel="knn", k=0), "--k must be an integer >= 1, got 0"),
                     (dict(kernel="knn", k=n_r + n_s), rf"--k {n_r + n_s} is above the size of the "
                                                       rf"(reward|safe) set .* choose 1 <= K <= {min(n_r, n_s)}"),
                     (dict(kernel="knn", index="lsh"), "unknown --index 'lsh'; known indexes: flat, hnsw, ivf"),
                     (dict(kernel="knn", index="ivf", nprobe=0), "--nprobe must be an integer >= 1")]:
        with pytest.raises(CorkitError, match=msg):
            fit_store(FitConfig(store=path, **cfg))
    assert not (path / "stats.json").exists() and not list(path.glob("*.faiss"))
    fit_store(FitConfig(store=path, kernel="knn", k=2))
    st = corkit.store.open(path)
    x = np.zeros((5000, 4), np.float32)
    x[4500, 1] = np.nan
    with pytest.raises(CorkitError, match=r"NaN/inf \(row 4500\)"):
        st.cor(x)
    with pytest.raises(CorkitError, match=r"shape \(N, 4\), got \(4,\)"):
        st.cor(np.zeros(4, np.float32))
    assert st.cor(np.zeros((0, 4), np.float32)).shape == (0,)


def test_cli_defaults_are_the_library_defaults():
    import inspect

    from corkit.cli.fit import fit_command
    from corkit.store.kernels import DEFAULT_EPOCHS, DEFAULT_HIDDEN, DEFAULT_K, parse_hidden

    p = inspect.signature(fit_command).parameters
    assert p["k"].default == DEFAULT_K and p["epochs"].default == DEFAULT_EPOCHS
    assert parse_hidden(p["hidden"].default) == DEFAULT_HIDDEN and p["kernel"].default == "paper"
    assert parse_hidden("none") == () and parse_hidden("32, 8") == (32, 8)
    with pytest.raises(CorkitError, match="--hidden must be"):
        parse_hidden("wide")
