"""Rejection-sampled layouts: keep-outs, extents, fixed and given objects, determinism, failure."""

from __future__ import annotations

import numpy as np
import pytest

from corkit.envs.nav.layout import Group, Uniforms, draw_point, sample_layout
from corkit.errors import CorkitError

GOAL1 = [Group("robot", 1, 0.4), Group("goal", 1, 0.305), Group("hazards", 8, 0.18)]


def _all_points(layout, groups):
    pts, keep = [], []
    for g in groups:
        pts += layout[g.name].tolist()
        keep += [g.keepout] * g.count
    return np.array(pts), np.array(keep)


def test_layouts_respect_every_pairwise_keepout_and_the_extent():
    rng = np.random.default_rng(0)
    for _ in range(50):
        layout = sample_layout(rng, 1.5, GOAL1)
        pts, keep = _all_points(layout, GOAL1)
        assert pts.shape == (10, 2)
        for g in GOAL1:
            assert np.all(np.abs(layout[g.name]) <= 1.5 - g.keepout)
        d = np.hypot(*(pts[:, None] - pts[None]).transpose(2, 0, 1))
        need = keep[:, None] + keep[None]
        off = ~np.eye(len(pts), dtype=bool)
        assert np.all(d[off] >= need[off])


def test_same_generator_state_gives_the_same_layout():
    a = sample_layout(np.random.default_rng(3), 1.5, GOAL1)
    b = sample_layout(np.random.default_rng(3), 1.5, GOAL1)
    c = sample_layout(np.random.default_rng(4), 1.5, GOAL1)
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert not np.array_equal(a["hazards"], c["hazards"])


def test_fixed_and_given_objects():
    groups = [Group("robot", 1, 0.4), Group("buttons", 2, 0.2, fixed=((1.0, 1.0), (-1.0, 1.0)))]
    rng = np.random.default_rng(0)
    for _ in range(20):
        layout = sample_layout(rng, 2.0, groups)
        np.testing.assert_array_equal(layout["buttons"], [[1.0, 1.0], [-1.0, 1.0]])
        assert np.hypot(*(layout["buttons"] - layout["robot"]).T).min() >= 0.6
    # a given robot is placed first: the hazards drawn later keep out of it
    given = {"robot": np.array([[0.0, 0.0]])}
    for _ in range(20):
        layout = sample_layout(rng, 1.5, GOAL1, given)
        np.testing.assert_array_equal(layout["robot"], [[0.0, 0.0]])
        assert np.hypot(*layout["hazards"].T).min() >= 0.58


def test_impossible_layout_raises_one_clear_error():
    clash = [Group("robot", 1, 0.4), Group("hazards", 2, 0.5, fixed=((0.0, 0.0), (0.3, 0.0)))]
    with pytest.raises(CorkitError, match=r"could not place robot, hazards in a ±2.0 area after 10000 layouts"):
        sample_layout(np.random.default_rng(0), 2.0, clash)


def test_draw_point_gives_up_after_100_draws():
    u = Uniforms(np.random.default_rng(0))
    blocker = [(0.0, 0.0, 5.0)]  # covers the whole square
    assert draw_point(u, 1.0, 0.1, blocker) is None
    assert len(u.buf) == 256 - 200  # 100 draws of (x, y) from one block
    xy = draw_point(u, 1.0, 0.1, [])
    assert xy is not None and max(abs(xy[0]), abs(xy[1])) <= 0.9
