"""95 % intervals fit for each quantity (corkit.intervals), against hand computations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from corkit.intervals import (Z95, bootstrap_mean_interval, summarize, t_interval, t_quantile,
                              wilson_interval)


def test_wilson_by_hand():
    z2 = Z95 ** 2
    # 0 of 10: centre = half = (z²/20) / (1 + z²/10), so the interval is [0, 2 · centre]
    assert wilson_interval(0, 10) == pytest.approx((0.0, 2 * (z2 / 20) / (1 + z2 / 10)), abs=1e-12)
    assert wilson_interval(0, 10)[1] == pytest.approx(0.2775328, abs=1e-7)
    # 3 of 10 (the textbook example): [0.1078, 0.6032]
    assert wilson_interval(3, 10) == pytest.approx((0.1077913, 0.6032219), abs=1e-7)
    # 10 of 10 mirrors 0 of 10
    lo, hi = wilson_interval(10, 10)
    assert hi == 1.0 and lo == pytest.approx(1 - 0.2775328, abs=1e-7)
    with pytest.raises(ValueError):
        wilson_interval(4, 3)


def test_the_interval_the_issue_saw_stays_in_range():
    # 3 successes in 10 episodes with a t interval: 0.3 ± 2.262 · 0.483 / √10 = [−0.046, 0.646]
    x = [1, 1, 1, 0, 0, 0, 0, 0, 0, 0]
    assert t_interval(np.array(x))[0] < 0
    s = summarize(x, "rate")
    assert s["ci95"] == pytest.approx(list(wilson_interval(3, 10)))
    assert 0.0 <= s["ci95"][0] < 0.3 < s["ci95"][1] <= 1.0


def test_bootstrap_by_hand():
    # x = (0, 1): resampled means 0, 1/2, 1 with probabilities 1/4, 1/2, 1/4 → [0, 1]
    assert bootstrap_mean_interval([0.0, 1.0]) == (0.0, 1.0)
    # x = (0, 0, 3): the mean is 3K/3 = K with K ~ Binomial(3, 1/3): P(K = 0) = 8/27 ≥ 2.5 %, and
    # P(K ≤ 2) = 26/27 = 0.963 < 97.5 %: the interval is [0, 3]
    assert bootstrap_mean_interval([0.0, 0.0, 3.0]) == (0.0, 3.0)
    # x = nine 0s and one 10: mean = K with K ~ Binomial(10, 0.1): P(K = 0) = 0.349,
    # P(K ≤ 2) = 0.930 < 97.5 % ≤ P(K ≤ 3) = 0.987: the interval is [0, 3], for any seed
    for seed in range(4):
        assert bootstrap_mean_interval([0.0] * 9 + [10.0], seed=seed) == (0.0, 3.0)
    assert bootstrap_mean_interval([4.0, 4.0, 4.0]) == (4.0, 4.0)


def test_bootstrap_is_reproducible_and_near_the_normal_interval_for_large_samples():
    x = np.random.default_rng(3).exponential(2.0, size=400)
    a, b = bootstrap_mean_interval(x), bootstrap_mean_interval(x)
    assert a == b  # seeded
    # for n = 400 the percentile bootstrap ≈ mean ± 1.96 · s · √((n−1)/n) / √n
    half = Z95 * x.std(ddof=0) / math.sqrt(x.size)
    assert a[0] == pytest.approx(x.mean() - half, abs=0.05 * half)
    assert a[1] == pytest.approx(x.mean() + half, abs=0.05 * half)


def test_summaries_never_leave_the_valid_range():
    costs = [0.0] * 18 + [40.0, 60.0]  # skewed, non-negative: t would go below 0
    t_low = t_interval(np.array(costs))[0]
    assert t_low < 0
    s = summarize(costs, "nonneg")
    assert s["ci95"][0] >= 0.0 and s["ci95"][1] <= 60.0 and s["ci_method"] == "nonneg"
    rewards = [1.0, 2.0, 3.0, 4.0]
    half = t_quantile(0.975, 3) * np.std(rewards, ddof=1) / 2
    assert summarize(rewards)["ci95"] == pytest.approx([2.5 - half, 2.5 + half])
    with pytest.raises(ValueError, match="unknown interval kind"):
        summarize(rewards, "exotic")
