"""Streaming float64 CoR statistics: brute-force equality, mergeability, serialisation."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from corkit.errors import CorkitError
from corkit.store.stats import CorStats, SetStats, merge_all, stream_stats


def _brute(x):
    x = np.asarray(x, dtype=np.float64)
    mu = x.mean(0)
    return mu, np.mean([np.sum((r - mu) ** 2) for r in x])


@pytest.mark.parametrize("n,dim,offset", [(1, 1, 0.0), (2, 3, 0.0), (500, 60, 0.0), (300, 4, 1e4)])
def test_from_array_equals_brute_force(n, dim, offset):
    x = np.random.default_rng(n).normal(offset, 2.0, (n, dim)).astype(np.float32)
    s = SetStats.from_array(x)
    mu, msd = _brute(x)
    assert s.count == n
    np.testing.assert_allclose(s.mean, mu, rtol=1e-13, atol=1e-12)
    assert s.msd == pytest.approx(msd, rel=1e-12, abs=1e-300)
    # the closed form the whole method rests on: mean_x ||s − x||² = ||s − μ||² + msd
    q = np.random.default_rng(1).normal(offset, 3.0, dim)
    direct = np.mean(np.sum((x.astype(np.float64) - q) ** 2, axis=1))
    assert np.sum((q - s.mean) ** 2) + s.msd == pytest.approx(direct, rel=1e-9)


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 400), st.integers(1, 6), st.lists(st.integers(0, 400), max_size=8),
       st.floats(-1e3, 1e3))
def test_shards_merge_to_the_whole(n, dim, cuts, offset):
    x = np.random.default_rng(n * 7 + dim).normal(offset, 1.5, (n, dim))
    edges = sorted({0, n, *[c for c in cuts if c <= n]})
    parts = [SetStats.from_array(x[a:b]) for a, b in zip(edges[:-1], edges[1:])]
    whole = SetStats.from_array(x)
    seq = parts[0]
    for p in parts[1:]:
        seq = seq.merge(p)
    for merged in (seq, merge_all(parts), merge_all(parts[::-1])):
        assert merged.count == whole.count
        np.testing.assert_allclose(merged.mean, whole.mean, rtol=1e-12, atol=1e-12 * (1 + abs(offset)))
        np.testing.assert_allclose(merged.m2, whole.m2, rtol=1e-10, atol=1e-9)


def test_empty_and_one_row_shards():
    x = np.arange(12.0).reshape(4, 3)
    e = SetStats.empty(3)
    s = SetStats.from_array(x)
    assert e.merge(s) is s and s.merge(e) is s
    one = merge_all([SetStats.from_array(r[None]) for r in x])
    np.testing.assert_allclose(one.m2, s.m2, rtol=1e-14)
    assert SetStats.from_array(np.zeros((0, 3))).count == 0 and e.msd == 0.0
    with pytest.raises(CorkitError, match="dim 3 and 2"):
        s.merge(SetStats.empty(2))
    with pytest.raises(CorkitError, match="2-D"):
        SetStats.from_array(np.zeros(3))
    with pytest.raises(CorkitError, match="no statistics"):
        merge_all([])


def test_stream_stats_over_chunks_equals_whole():
    x = np.random.default_rng(3).normal(5, 2, (1001, 7)).astype(np.float32)
    whole = SetStats.from_array(x)
    for chunk in (1, 10, 333, 5000):
        s = stream_stats(x, chunk_rows=chunk)
        np.testing.assert_allclose(s.mean, whole.mean, rtol=1e-13)
        np.testing.assert_allclose(s.m2, whole.m2, rtol=1e-11)


def _cor_stats(normalize="none"):
    rng = np.random.default_rng(4)
    a = SetStats.from_array(rng.normal(1, 2, (50, 5)))
    b = SetStats.from_array(rng.normal(-1, 0.5, (40, 5)))
    return CorStats(3.0, normalize, a, b, "abc", {"note": 1})


def test_cor_stats_json_round_trip_is_exact():
    s = _cor_stats("standard")
    back = CorStats.from_dict(json.loads(json.dumps(s.to_dict())))
    assert back.alpha == s.alpha and back.normalize == "standard" and back.diagnostics == {"note": 1}
    for x, y in ((back.reward, s.reward), (back.safe, s.safe)):
        assert x.count == y.count
        np.testing.assert_array_equal(x.mean, y.mean)
        np.testing.assert_array_equal(x.m2, y.m2)
    np.testing.assert_array_equal(back.params().scale, s.params().scale)


def test_standard_normalisation_params():
    s = _cor_stats("standard")
    pooled = s.reward.merge(s.safe)
    np.testing.assert_allclose(s.norm_std, np.sqrt(pooled.m2 / pooled.count), rtol=1e-14)
    p = s.params()
    np.testing.assert_allclose(p.scale, 1 / s.norm_std)
    assert p.msd_reward == pytest.approx(np.sum(s.reward.m2 / s.norm_std ** 2) / s.reward.count)
    none = _cor_stats("none").params()
    assert none.scale is None and none.msd_reward == pytest.approx(s.reward.m2.sum() / 50)


def test_constant_dimension_is_left_unscaled():
    x = np.random.default_rng(5).normal(size=(30, 3))
    x[:, 1] = 7.0
    s = SetStats.from_array(x)
    cs = CorStats(3.0, "standard", s, s, "h")
    assert cs.norm_std[1] == 1.0 and np.isfinite(cs.params().scale).all()


def test_bad_cor_stats():
    a = SetStats.from_array(np.ones((3, 2)))
    with pytest.raises(CorkitError, match="normalize"):
        CorStats(3.0, "minmax", a, a, "h")
    with pytest.raises(CorkitError, match="alpha"):
        CorStats(-1.0, "none", a, a, "h")
    with pytest.raises(CorkitError, match="at least one state"):
        CorStats(3.0, "none", a, SetStats.empty(2), "h")
    good = CorStats(3.0, "none", a, a, "h").to_dict()
    for mutate, msg in [(lambda d: d.update(format="x"), "unknown stats format"),
                        (lambda d: d["sets"].pop("safe"), "corrupt"),
                        (lambda d: d["sets"]["reward"].update(mean=[1.0]), "corrupt"),
                        (lambda d: d["sets"]["reward"].update(m2=[-1.0, 1.0]), "corrupt")]:
        d = json.loads(json.dumps(good))
        mutate(d)
        with pytest.raises(CorkitError, match=msg):
            CorStats.from_dict(d)
