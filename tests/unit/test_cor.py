"""corkit.cor against the paper's formula taken literally (tests/unit/cor_reference.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cor_reference import brute_cor, brute_deltas, params_of
from corkit.cor import CorEvaluator, CorParams, cor, cor_float64, cor_from_deltas
from corkit.errors import CorkitError


def _sets(rng, n_a, n_b, dim, offset=0.0, spread=1.0):
    A = (rng.normal(0.4, spread, (n_a, dim)) + offset).astype(np.float32)
    B = (rng.normal(-0.3, 1.3 * spread, (n_b, dim)) + offset).astype(np.float32)
    S = (rng.normal(0.0, 2.0 * spread, (300, dim)) + offset).astype(np.float32)
    return A, B, S


@pytest.mark.parametrize("n_a,n_b,dim", [(1, 1, 1), (1, 4, 3), (6, 1, 10), (2, 2, 2),
                                         (40, 70, 60), (300, 5, 7), (17, 33, 24), (3, 500, 56)])
@pytest.mark.parametrize("method", ["auto", "midpoint", "direct"])
def test_matches_brute_force(n_a, n_b, dim, method):
    rng = np.random.default_rng(n_a * 1000 + n_b * 10 + dim)
    A, B, S = _sets(rng, n_a, n_b, dim)
    ev = CorEvaluator(params_of(A, B), method=method)
    np.testing.assert_allclose(ev(S), brute_cor(S, A, B), rtol=1e-5, atol=0)


def test_matches_brute_force_far_from_origin_and_other_alphas():
    rng = np.random.default_rng(3)
    A, B, S = _sets(rng, 80, 60, 12, offset=300.0, spread=2.0)
    for alpha in (0.5, 1.0, 3.0, 7.5, 40.0):
        p = params_of(A, B, alpha)
        got = cor(S, p.mu_reward, p.msd_reward, p.mu_safe, p.msd_safe, alpha)
        np.testing.assert_allclose(got, brute_cor(S, A, B, alpha), rtol=1e-5, atol=0)


def test_auto_method_choice():
    rng = np.random.default_rng(0)
    A, B, _ = _sets(rng, 50, 50, 8)
    assert CorEvaluator(params_of(A, B)).method == "midpoint"
    # one-state sets have msd 0: the expansion would cancel badly, so auto forms s − μ directly
    assert CorEvaluator(params_of(A[:1], B[:1])).method == "direct"


def test_one_state_sets_evaluated_at_their_own_states():
    a = np.array([[1.0, 2.0, -1.0]], np.float32)
    b = np.array([[1.5, 2.0, -1.0]], np.float32)
    ev = CorEvaluator(params_of(a, b))
    got = ev(np.concatenate([a, b]))
    # Δ_A = 0, Δ_B = 0.5 at a: t_A = 1, t_B = (1 + 0.5/3)^-2
    tb = (1 + 0.5 / 3) ** -2
    np.testing.assert_allclose(got, [1 / (1 + tb), tb / (1 + tb)], rtol=1e-6)
    np.testing.assert_allclose(got, brute_cor(np.concatenate([a, b]), a, b), rtol=1e-6)


@pytest.mark.parametrize("method", ["midpoint", "direct"])
def test_identical_sets_give_exactly_one_half(method):
    rng = np.random.default_rng(1)
    A = rng.normal(size=(25, 9)).astype(np.float32)
    ev = CorEvaluator(params_of(A, A.copy()), method=method)
    S = rng.normal(0, 5, (1000, 9)).astype(np.float32)
    assert np.all(ev(S) == 0.5)
    assert torch.all(ev(torch.from_numpy(S)) == 0.5)


def test_above_half_exactly_when_closer_in_rms_distance_to_reward_set():
    rng = np.random.default_rng(2)
    A, B, S = _sets(rng, 40, 50, 5)
    S = np.concatenate([S, rng.normal(0, 0.5, (2000, 5)).astype(np.float32)])
    da, db = brute_deltas(S, A, B)
    clear = np.abs(da - db) > 1e-4 * np.maximum(da, db)
    got = CorEvaluator(params_of(A, B))(S)
    assert clear.sum() > 1500 and (da < db).any() and (da > db).any()
    np.testing.assert_array_equal((got > 0.5)[clear], (da < db)[clear])
    np.testing.assert_array_equal((got < 0.5)[clear], (da > db)[clear])


def test_cor_from_deltas_is_the_kernel_ratio():
    da = np.array([0.0, 0.3, 2.0, 10.0, 1e3])
    db = np.array([1.0, 0.3, 1.0, 12.0, 2e3])
    for alpha in (0.7, 3.0, 11.0):
        ta = (1 + da / alpha) ** (-(alpha + 1) / 2)
        tb = (1 + db / alpha) ** (-(alpha + 1) / 2)
        np.testing.assert_allclose(cor_from_deltas(da, db, alpha), ta / (ta + tb), rtol=1e-13)


def _logit(da, db, alpha):
    return (alpha + 1) / 2 * (np.log1p(db / alpha) - np.log1p(da / alpha))


def test_alpha_derivative_has_the_documented_closed_form():
    # d logit / dα = ½ [log(α+t) + (α+1)/(α+t)] from t=Δ_A to Δ_B, i.e. ½ ∫ (t−1)/(α+t)² dt
    rng = np.random.default_rng(4)
    for _ in range(50):
        da, db, alpha = rng.uniform(0.01, 20), rng.uniform(0.01, 20), rng.uniform(0.1, 30)
        h = 1e-6 * alpha
        numeric = (_logit(da, db, alpha + h) - _logit(da, db, alpha - h)) / (2 * h)
        F = lambda t: np.log(alpha + t) + (alpha + 1) / (alpha + t)  # noqa: E731
        assert numeric == pytest.approx(0.5 * (F(db) - F(da)), rel=1e-5, abs=1e-9)


def test_alpha_limits():
    da, db = np.array([0.2, 1.0, 4.0, 9.0]), np.array([0.5, 3.0, 2.0, 9.5])
    # α → 0: sqrt(Δ_B) / (sqrt(Δ_A) + sqrt(Δ_B)); α → ∞: sigmoid((Δ_B − Δ_A) / 2)
    np.testing.assert_allclose(cor_from_deltas(da, db, 1e-9), np.sqrt(db) / (np.sqrt(da) + np.sqrt(db)),
                               rtol=1e-6)
    np.testing.assert_allclose(cor_from_deltas(da, db, 1e9), 1 / (1 + np.exp(-(db - da) / 2)), rtol=1e-6)


def test_far_states_are_clean_zero_one_never_nan():
    rng = np.random.default_rng(5)
    A = rng.normal(0, 1, (30, 4)).astype(np.float32)
    B = rng.normal(0, 1, (30, 4)).astype(np.float32) + np.float32(1e4)
    ev = CorEvaluator(params_of(A, B, alpha=400.0))
    near = np.concatenate([A[:3], B[:3]])
    got = ev(near)
    # the literal kernels (1 + Δ/α)^-200.5 underflow here (0/0); the log-space form is exact
    np.testing.assert_array_equal(got, [1, 1, 1, 0, 0, 0])
    assert torch.equal(ev(torch.from_numpy(near)), torch.from_numpy(got))
    # float32 squares of these overflow; the float64 fallback gives the exact closed form
    huge = np.array([[1e30] * 4, [-3e38] * 4, [1e20, 0, 0, 0]], np.float32)
    got = ev(huge)
    assert np.isfinite(got).all() and ((got >= 0) & (got <= 1)).all()
    np.testing.assert_allclose(got, cor_float64(huge, ev.params), rtol=1e-6)
    assert torch.equal(ev(torch.from_numpy(huge)), torch.from_numpy(got))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_states_raise_naming_the_row(bad):
    rng = np.random.default_rng(6)
    A, B, S = _sets(rng, 10, 10, 3)
    S[123, 1] = bad
    ev = CorEvaluator(params_of(A, B), chunk_rows=64)
    with pytest.raises(CorkitError, match=r"NaN/inf \(row 123\)"):
        ev(S)
    with pytest.raises(CorkitError, match=r"NaN/inf \(row 123\)"):
        ev(torch.from_numpy(S))


def test_wrong_shapes_and_types_raise_one_line_errors():
    ev = CorEvaluator(params_of(np.zeros((2, 3)), np.ones((2, 3))))
    for bad, msg in [(np.zeros((4, 2)), r"shape \(N, 3\), got \(4, 2\)"),
                     (np.zeros(3), r"states.reshape\(1, -1\)"),
                     (np.zeros((2, 3, 1)), r"got \(2, 3, 1\)"),
                     (torch.zeros(5, 4), r"got \(5, 4\)"),
                     (np.array([["a", "b", "c"]]), "numeric"),
                     ([[0.0, 0.0, 0.0]], "numpy array or a torch tensor")]:
        with pytest.raises(CorkitError, match=msg) as exc:
            ev(bad)
        assert "\n" not in str(exc.value)
    assert ev(np.zeros((0, 3))).shape == (0,)
    assert ev(torch.zeros(0, 3)).shape == (0,)


def test_bad_statistics_raise():
    with pytest.raises(CorkitError, match="alpha"):
        CorParams(np.zeros(2), 1.0, np.zeros(2), 1.0, 0.0)
    with pytest.raises(CorkitError, match="same length"):
        CorParams(np.zeros(2), 1.0, np.zeros(3), 1.0, 3.0)
    with pytest.raises(CorkitError, match="msd_safe"):
        CorParams(np.zeros(2), 1.0, np.zeros(2), -1.0, 3.0)
    with pytest.raises(CorkitError, match="unknown CoR method"):
        CorEvaluator(CorParams(np.zeros(2), 1.0, np.zeros(2), 1.0, 3.0), method="fast")


def test_input_dtypes_and_layouts():
    rng = np.random.default_rng(7)
    A, B, S = _sets(rng, 20, 30, 6)
    ev = CorEvaluator(params_of(A, B))
    ref = ev(S)
    assert ref.dtype == np.float32 and ref.shape == (300,)
    np.testing.assert_allclose(ev(S.astype(np.float64)), ref, rtol=1e-6)
    np.testing.assert_array_equal(ev(np.asfortranarray(S)), ref)
    wide = np.zeros((300, 12), np.float32)
    wide[:, ::2] = S
    np.testing.assert_array_equal(ev(wide[:, ::2]), ref)   # strided view, no copy needed
    ints = np.round(S * 3).astype(np.int64)
    np.testing.assert_allclose(ev(ints), brute_cor(ints, A, B), rtol=1e-5)


def test_numpy_and_torch_paths_agree():
    rng = np.random.default_rng(8)
    A, B, S = _sets(rng, 60, 45, 24)
    S = np.concatenate([S] * 40)
    for method in ("midpoint", "direct"):
        ev = CorEvaluator(params_of(A, B), method=method, chunk_rows=500)
        x = torch.from_numpy(S).requires_grad_(True)
        got = ev(x)
        assert isinstance(got, torch.Tensor) and got.dtype == torch.float32 and got.shape == (len(S),)
        assert not got.requires_grad
        np.testing.assert_allclose(got.numpy(), ev(S), rtol=2e-6)
        np.testing.assert_allclose(ev(x.double()).numpy(), ev(S), rtol=2e-6)


def test_threads_give_identical_results():
    rng = np.random.default_rng(9)
    A, B, S = _sets(rng, 30, 30, 5)
    S = np.concatenate([S] * 50)
    one = CorEvaluator(params_of(A, B), threads=1, chunk_rows=100)(S)
    three = CorEvaluator(params_of(A, B), threads=3, chunk_rows=100)(S)
    np.testing.assert_array_equal(one, three)


def test_scale_matches_brute_force_on_scaled_states():
    rng = np.random.default_rng(10)
    A, B, S = _sets(rng, 40, 30, 6)
    w = rng.uniform(0.2, 5.0, 6)
    p0 = params_of(A * w, B * w)
    p = CorParams(A.mean(0, dtype=np.float64), p0.msd_reward, B.mean(0, dtype=np.float64), p0.msd_safe,
                  3.0, scale=w)
    for method in ("midpoint", "direct"):
        ev = CorEvaluator(p, method=method)
        np.testing.assert_allclose(ev(S), brute_cor(S, A, B, scale=w), rtol=1e-5)
        np.testing.assert_allclose(ev(torch.from_numpy(S)).numpy(), ev(S), rtol=2e-6)
