"""`corkit bench cor` for the knn and classifier kernels: references agree, ratios are formed,
and the share of a PPO-Lag iteration is computed from one timed in the same run."""

from __future__ import annotations

import numpy as np
import pytest

from corkit.benchmarks.cor import CorBenchConfig, brute_force_knn_cor, run_cor_bench


def test_brute_force_knn_with_every_state_is_the_paper_formula():
    from cor_reference import brute_cor

    rng = np.random.default_rng(0)
    A, B, q = rng.normal(size=(40, 3)), rng.normal(1, 1, size=(30, 3)), rng.normal(size=(10, 3))
    np.testing.assert_allclose(brute_force_knn_cor(q, A, B, 3.0, None), brute_cor(q, A, B), rtol=1e-12)
    np.testing.assert_allclose(brute_force_knn_cor(q, A, B, 3.0, 40), brute_cor(q, A, B), rtol=1e-12)
    # K = 1: Δ is the distance to the nearest state
    da = np.sqrt(((q[:, None] - A[None]) ** 2).sum(-1)).min(1)
    db = np.sqrt(((q[:, None] - B[None]) ** 2).sum(-1)).min(1)
    t = lambda d: (1 + d / 3.0) ** -2.0  # noqa: E731
    np.testing.assert_allclose(brute_force_knn_cor(q, A, B, 3.0, 1), t(da) / (t(da) + t(db)), rtol=1e-12)


@pytest.mark.parametrize("index", ["flat", "hnsw"])
def test_knn_bench_agrees_with_brute_force(index):
    r = run_cor_bench(CorBenchConfig(kernel="knn", index=index, states=400, expert=2000, dim=6, brute=6,
                                     repeats=1, ppo=False))
    assert r["max_abs_err_vs_reference"] < (1e-6 if index == "flat" else 0.05)
    assert r["recall"] == 1.0 if index == "flat" else r["recall"] >= 0.9
    assert r["states_per_s"] > 0 and r["speedup_vs_reference"] > 0
    assert r["kernel_record"]["params"]["index"] == index and r["held_out_auc"] is not None


def test_classifier_bench_and_the_ppo_share(torch_one_thread, monkeypatch):
    monkeypatch.setattr("corkit.store.classifier.MIN_STEPS", 40)
    r = run_cor_bench(CorBenchConfig(kernel="classifier", hidden=(8,), states=2000, expert=2000, dim=6,
                                     brute=4, repeats=1, ppo=True, ppo_steps=64))
    assert r["max_abs_err_vs_reference"] < 1e-5
    assert r["ratio_vs_paper"] > 0 and r["torch_states_per_s"] > 0
    p = r["ppo_lag"]
    assert p["n_steps"] == 64 and p["iteration_without_cor_s"] > 0
    assert p["share"] == pytest.approx(p["cor_s"] / (p["iteration_without_cor_s"] + p["cor_s"]))
    assert p["meets_target"] == (p["share"] < 0.05)
