"""Hypothesis property tests of CoR: brute-force agreement, symmetry, invariances, α behaviour."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from cor_reference import brute_cor, params_of
from corkit.cor import CorEvaluator, cor_from_deltas

SETTINGS = settings(max_examples=60, deadline=None)
coord = st.floats(-10, 10, width=32)


@st.composite
def problems(draw, elements=coord):
    dim = draw(st.integers(1, 8))
    A = draw(arrays(np.float32, (draw(st.integers(1, 12)), dim), elements=coord))
    B = draw(arrays(np.float32, (draw(st.integers(1, 12)), dim), elements=coord))
    S = draw(arrays(np.float32, (draw(st.integers(1, 12)), dim), elements=elements))
    alpha = draw(st.floats(0.5, 50))
    return A, B, S, alpha


@SETTINGS
@given(problems())
def test_agrees_with_brute_force(p):
    A, B, S, alpha = p
    got = CorEvaluator(params_of(A, B, alpha))(S)
    np.testing.assert_allclose(got, brute_cor(S, A, B, alpha), rtol=1e-5, atol=1e-7)


@SETTINGS
@given(problems())
def test_swapping_the_sets_mirrors_cor(p):
    A, B, S, alpha = p
    ab = CorEvaluator(params_of(A, B, alpha))(S)
    ba = CorEvaluator(params_of(B, A, alpha))(S)
    np.testing.assert_allclose(ab + ba, 1.0, atol=2e-6)


@SETTINGS
@given(problems(), arrays(np.float32, 8, elements=st.floats(-50, 50, width=32)))
def test_translation_invariant(p, shift):
    A, B, S, alpha = p
    t = shift[: A.shape[1]]
    base = brute_cor(S, A, B, alpha)
    moved = CorEvaluator(params_of(A + t, B + t, alpha))(S + t)
    # exact in real arithmetic; float32 rounding of the shifted coordinates is the only change
    np.testing.assert_allclose(moved, base, rtol=1e-4, atol=1e-6)


@SETTINGS
@given(problems(elements=st.floats(width=32, allow_nan=False, allow_infinity=False)))
def test_any_finite_state_gives_a_value_in_0_1(p):
    A, B, S, alpha = p
    got = CorEvaluator(params_of(A, B, alpha))(S)
    assert got.dtype == np.float32 and np.isfinite(got).all()
    assert ((got >= 0) & (got <= 1)).all()


deltas = st.floats(0, 1e6)


@settings(max_examples=300, deadline=None)
@given(deltas, deltas, st.floats(0.01, 100), st.floats(0.01, 100))
def test_alpha_moves_cor_as_documented(da, db, a1, a2):
    lo, hi = sorted((a1, a2))
    c_lo, c_hi = cor_from_deltas(da, db, lo), cor_from_deltas(da, db, hi)
    # the side of 0.5 never depends on α
    assert np.sign(c_lo - 0.5) == np.sign(c_hi - 0.5) or abs(da - db) < 1e-12 * (hi + max(da, db))
    if min(da, db) >= 1:      # distances ≥ 1: larger α is sharper (further from 0.5)
        assert abs(c_hi - 0.5) >= abs(c_lo - 0.5) - 1e-12
    elif max(da, db) <= 1:    # distances ≤ 1: larger α is flatter (closer to 0.5)
        assert abs(c_hi - 0.5) <= abs(c_lo - 0.5) + 1e-12


@settings(max_examples=100, deadline=None)
@given(deltas, deltas, st.floats(0.01, 100))
def test_closer_to_reward_means_above_half(da, db, alpha):
    c = float(cor_from_deltas(da, db, alpha))
    resolvable = abs(da - db) > 1e-12 * (alpha + max(da, db))  # beyond float64 rounding of α + Δ
    if da == db:
        assert c == 0.5
    elif resolvable:
        assert (c > 0.5) == (da < db) and (c < 0.5) == (da > db)
