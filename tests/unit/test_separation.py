"""Separation measures: AUC by ranks against hand computations and pairwise counting, weighted
quantiles, the seeded episode split, and the thresholds that drive fit's warning."""

from __future__ import annotations

import numpy as np
import pytest

from corkit.errors import CorkitError
from corkit.store.separation import (MIN_AUC, MIN_SPREAD, average_ranks, roc_auc, separation,
                                     split_ranges, stride_sample, weighted_quantiles)


def _pairwise_auc(a, b):
    """P(a > b) + ½ P(a = b) over every pair (the definition, O(n_a n_b))."""
    a, b = np.asarray(a, float)[:, None], np.asarray(b, float)[None, :]
    return float(((a > b) + 0.5 * (a == b)).mean())


def test_average_ranks_by_hand():
    np.testing.assert_array_equal(average_ranks([3, 1, 4, 1, 5]), [3, 1.5, 4, 1.5, 5])
    np.testing.assert_array_equal(average_ranks([2, 2, 2]), [2, 2, 2])
    np.testing.assert_array_equal(average_ranks([0.5]), [1])


def test_auc_by_hand():
    # pairs (pos > neg): 0.9 beats 3, 0.8 beats 3, 0.4 beats 0.1 and ties 0.4 → 7.5 of 9
    assert roc_auc([0.9, 0.8, 0.4], [0.5, 0.4, 0.1]) == pytest.approx(7.5 / 9, abs=1e-15)
    # ranks of the pooled [0.9 0.8 0.4 | 0.5 0.4 0.1]: 6 5 2.5 | 4 2.5 1 → R_A = 13.5,
    # U = 13.5 − 3·4/2 = 7.5
    assert roc_auc([1, 2], [3, 4]) == 0.0
    assert roc_auc([3, 4], [1, 2]) == 1.0
    assert roc_auc([0.5] * 4, [0.5] * 7) == 0.5


def test_auc_equals_pairwise_counting_with_ties():
    rng = np.random.default_rng(0)
    for n_a, n_b in ((1, 1), (7, 3), (50, 80), (300, 200)):
        a = np.round(rng.normal(0.3, 1, n_a), 1)   # rounding makes many ties
        b = np.round(rng.normal(0.0, 1, n_b), 1)
        assert roc_auc(a, b) == pytest.approx(_pairwise_auc(a, b), abs=1e-12)


def test_auc_bad_input():
    with pytest.raises(CorkitError, match="at least one score"):
        roc_auc([], [1.0])
    with pytest.raises(CorkitError, match="NaN"):
        roc_auc([np.nan], [1.0])


def test_weighted_quantiles():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=101), rng.normal(2, 1, size=101)
    qs = (0.05, 0.25, 0.5, 0.75, 0.95)
    np.testing.assert_array_equal(weighted_quantiles([a, b], qs),
                                  np.quantile(np.r_[a, b], qs, method="inverted_cdf"))
    # unequal sizes: each sample weighs ½ — CDF 0.25, 0.5 | 0.625, 0.75, 0.875, 1
    np.testing.assert_array_equal(weighted_quantiles([[0, 1], [10, 11, 12, 13]], (0.05, 0.25, 0.5, 0.51, 0.95)),
                                  [0, 0, 1, 10, 13])


def test_split_is_seeded_disjoint_and_whole_episodes():
    ranges = np.array([[0, 10], [10, 25], [25, 30], [30, 50], [50, 51], [51, 60]])
    a = split_ranges(ranges, 0.3, np.random.default_rng(7))
    b = split_ranges(ranges, 0.3, np.random.default_rng(7))
    np.testing.assert_array_equal(a.held_out, b.held_out)
    assert a.unit == "episodes" and len(a.held_out) == 2 and len(a.fit) == 4
    rows = np.sort(np.r_[a.fit_rows, a.held_out_rows])
    np.testing.assert_array_equal(rows, np.arange(60))
    assert {tuple(r) for r in a.held_out} <= {tuple(r) for r in ranges}
    assert a.to_dict()["held_out_states"] == len(a.held_out_rows)
    others = {tuple(map(tuple, split_ranges(ranges, 0.3, np.random.default_rng(s)).held_out))
              for s in range(20)}
    assert len(others) > 1  # the seed matters
    # at least one episode each side, whatever the fraction
    assert len(split_ranges(ranges[:2], 0.01, np.random.default_rng(0)).held_out) == 1
    assert len(split_ranges(ranges[:2], 0.99, np.random.default_rng(0)).fit) == 1


def test_one_episode_set_holds_out_its_last_rows():
    s = split_ranges(np.array([[0, 10]]), 0.2, np.random.default_rng(0))
    assert s.unit == "rows"
    np.testing.assert_array_equal(s.fit_rows, np.arange(8))
    np.testing.assert_array_equal(s.held_out_rows, [8, 9])
    s = split_ranges(np.array([[0, 2]]), 0.2, np.random.default_rng(0))
    np.testing.assert_array_equal(s.held_out_rows, [1])
    with pytest.raises(CorkitError, match="at least two states"):
        split_ranges(np.array([[0, 1]]), 0.2, np.random.default_rng(0))
    with pytest.raises(CorkitError, match="--holdout"):
        split_ranges(np.array([[0, 10]]), 1.0, np.random.default_rng(0))


def test_stride_sample():
    rows = np.arange(100, 200)
    np.testing.assert_array_equal(stride_sample(rows, 1000), rows)
    s = stride_sample(rows, 11)
    assert len(s) == 11 and s[0] == 100 and s[-1] == 199


def test_separation_thresholds_and_shaping_range():
    rng = np.random.default_rng(2)
    # ranks perfectly but spans little: the paper kernel's failure mode
    narrow = separation("paper", {}, 0.47 + 0.01 * rng.random(500), 0.44 + 0.01 * rng.random(500), 0.1, 0.01)
    assert narrow.auc == 1.0 and narrow.spread < MIN_SPREAD and not narrow.separated
    assert len(narrow.problems) == 1 and "too little to guide" in narrow.problems[0]
    assert narrow.shaping_range == {"reward": pytest.approx(0.1 * narrow.spread),
                                    "cost": pytest.approx(0.01 * narrow.spread)}
    # wide but unranked
    mixed = separation("knn", {"k": 3}, rng.random(500), rng.random(500), 0.1, 0.01)
    assert mixed.auc < MIN_AUC and mixed.spread > MIN_SPREAD and not mixed.separated
    assert "held-out AUC" in mixed.problems[0]
    good = separation("classifier", {}, 0.6 + 0.4 * rng.random(500), 0.4 * rng.random(500), 0.1, 0.01)
    assert good.separated and good.problems == [] and good.auc == 1.0
    q = good.quantiles["reward"]
    assert set(q) == {"q05", "q25", "q50", "q75", "q95", "mean", "own_side"} and q["own_side"] == 1.0
    assert q["q05"] <= q["q25"] <= q["q50"] <= q["q75"] <= q["q95"]
