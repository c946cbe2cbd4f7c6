"""Rollout buffer and advantage estimators against hand computations."""

import numpy as np
import pytest

from corkit.algos.buffers import Rollout, RolloutBuffer, gae, variance_gae


def test_gae_matches_hand_computation_with_truncation_and_termination():
    gamma, lam = 0.9, 0.5
    # env 0: three ordinary steps; the last bootstraps from V(next) (rollout end).
    # env 1: truncated at t=1 (bootstrap from V(final obs) = 4, trace cut), terminated at t=2.
    rewards = np.array([[1.0, 1.0], [2.0, 1.0], [3.0, 1.0]])
    values = np.array([[0.5, 1.0], [1.0, 1.0], [1.5, 1.0]])
    next_values = np.array([[1.0, 1.0], [1.5, 4.0], [2.0, 7.0]])
    terminated = np.array([[False, False], [False, False], [False, True]])
    dones = np.array([[False, False], [False, True], [False, True]])
    adv, targets = gae(rewards, values, next_values, terminated, dones, gamma, lam)
    # env 0: δ = 1.4, 2.35, 3.3;  A2 = 3.3, A1 = 2.35 + 0.45·3.3, A0 = 1.4 + 0.45·A1
    a1 = 2.35 + 0.45 * 3.3
    expected0 = [1.4 + 0.45 * a1, a1, 3.3]
    # env 1: δ0 = 1 + 0.9·1 − 1 = 0.9, δ1 = 1 + 0.9·4 − 1 = 3.6 (cut), δ2 = 1 − 1 = 0 (terminal)
    expected1 = [0.9 + 0.45 * 3.6, 3.6, 0.0]
    np.testing.assert_allclose(adv[:, 0], expected0, rtol=1e-12)
    np.testing.assert_allclose(adv[:, 1], expected1, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(targets, adv + values)


def test_gae_with_lambda_one_is_the_discounted_return_minus_value():
    rng = np.random.default_rng(0)
    r = rng.normal(size=(6, 1))
    v = rng.normal(size=(6, 1))
    next_v = np.vstack([v[1:], [[123.0]]])  # the terminal step must ignore its bootstrap
    adv, _ = gae(r, v, next_v, np.array([[False]] * 5 + [[True]]), np.array([[False]] * 5 + [[True]]),
                 0.95, 1.0)
    returns = [sum(0.95 ** k * r[t + k, 0] for k in range(6 - t)) for t in range(6)]
    np.testing.assert_allclose(adv[:, 0], np.array(returns) - v[:, 0], rtol=1e-12)


def test_variance_gae_matches_hand_computation():
    gamma, lam = 0.9, 0.5
    costs = np.array([[1.0], [2.0]])
    v, nv = np.array([[2.0], [1.5]]), np.array([[1.5], [0.5]])
    var, nvar = np.array([[0.3], [0.2]]), np.array([[0.2], [0.1]])
    no = np.zeros((2, 1), bool)
    adv, targets = variance_gae(costs, v, nv, var, nvar, no, no, gamma, lam)
    d0 = (1 + 0.9 * 1.5) ** 2 - 2.0**2 + 0.81 * 0.2 - 0.3
    d1 = (2 + 0.9 * 0.5) ** 2 - 1.5**2 + 0.81 * 0.1 - 0.2
    np.testing.assert_allclose(adv[:, 0], [d0 + (gamma * lam) ** 2 * d1, d1], rtol=1e-12)
    np.testing.assert_allclose(targets[:, 0], [0.3 + d0 + 0.2025 * d1, 0.2 + d1], rtol=1e-12)
    # A terminal last step drops both bootstraps.
    term = np.array([[False], [True]])
    adv_t, _ = variance_gae(costs, v, nv, var, nvar, term, term, gamma, lam)
    assert adv_t[1, 0] == pytest.approx(2.0**2 - 1.5**2 - 0.2)


def test_variance_gae_is_zero_for_a_deterministic_chain_with_exact_critics():
    gamma, T = 0.9, 8
    c = np.linspace(0.1, 0.8, T)[:, None]
    v = np.zeros((T + 1, 1))  # exact values of the finite chain (terminal after T)
    for t in range(T - 1, -1, -1):
        v[t] = c[t] + gamma * v[t + 1]
    term = np.zeros((T, 1), bool)
    term[-1] = True
    adv, targets = variance_gae(c, v[:-1], v[1:], np.zeros((T, 1)), np.zeros((T, 1)), term, term, gamma, 0.97)
    np.testing.assert_allclose(adv, 0.0, atol=1e-12)
    np.testing.assert_allclose(targets, 0.0, atol=1e-12)


def test_variance_targets_are_never_negative():
    rng = np.random.default_rng(1)
    shape = (20, 3)
    adv, targets = variance_gae(rng.random(shape), rng.random(shape) * 5, rng.random(shape) * 5,
                                rng.random(shape) * 0.01, rng.random(shape) * 0.01,
                                np.zeros(shape, bool), np.zeros(shape, bool), 0.99, 0.97)
    assert (adv < 0).any() and (targets >= 0).all()


def _fill(buffer: RolloutBuffer, offset: float = 0.0) -> None:
    for t in range(buffer.T):
        obs = np.full((buffer.N, 2), t + offset, np.float32)
        buffer.add(obs, np.full((buffer.N, 1), -t, np.float32), np.arange(buffer.N) + t, np.ones(buffer.N),
                   np.zeros(buffer.N, bool), np.array([t == buffer.T - 1] * buffer.N), obs + 1)


def test_rollout_buffer_shapes_order_and_limits():
    buf = RolloutBuffer(4, 3, obs_dim=2, act_dim=1)
    with pytest.raises(RuntimeError, match="holds 0 of 4"):
        buf.rollout()
    _fill(buf)
    with pytest.raises(RuntimeError, match="full"):
        buf.add(*([None] * 7))
    ro = buf.rollout()
    assert ro.obs.shape == (4, 3, 2) and ro.rewards.shape == (4, 3) and ro.num_steps == 12
    assert ro.rewards[2, 1] == 3.0 and ro.next_obs[3, 0, 0] == 4.0
    assert ro.flat("obs").shape == (12, 2) and ro.flat("rewards").shape == (12,)
    buf.reset()
    assert buf.pos == 0 and not buf.full


def test_rollout_dataclass_flat_keeps_trailing_dims():
    ro = Rollout(*(np.zeros(s) for s in [(2, 3, 4), (2, 3, 1), (2, 3), (2, 3), (2, 3), (2, 3), (2, 3, 4)]))
    assert ro.flat("actions").shape == (6, 1)


def test_variance_gae_bootstraps_on_truncation_and_cuts_the_trace():
    """A truncated step (done, not terminated) keeps both bootstraps — V_C and Var of the final
    observation — while its (γλ)² trace does not reach into the next episode."""
    gamma, lam = 0.9, 0.5
    costs = np.array([[1.0], [2.0], [0.5]])
    v, nv = np.array([[2.0], [1.5], [1.0]]), np.array([[1.5], [3.0], [0.8]])
    var, nvar = np.array([[0.3], [0.2], [0.4]]), np.array([[0.2], [0.6], [0.1]])
    terminated = np.zeros((3, 1), bool)
    dones = np.array([[False], [True], [False]])  # truncated at t = 1
    adv, _ = variance_gae(costs, v, nv, var, nvar, terminated, dones, gamma, lam)
    d0 = (1 + 0.9 * 1.5) ** 2 - 2.0**2 + 0.81 * 0.2 - 0.3
    d1 = (2 + 0.9 * 3.0) ** 2 - 1.5**2 + 0.81 * 0.6 - 0.2   # final-obs bootstraps kept
    d2 = (0.5 + 0.9 * 0.8) ** 2 - 1.0**2 + 0.81 * 0.1 - 0.4
    np.testing.assert_allclose(adv[:, 0], [d0 + 0.2025 * d1, d1, d2], rtol=1e-12)
    # Terminated at t = 1 instead: no bootstrap there, the same cut.
    adv_t, _ = variance_gae(costs, v, nv, var, nvar, dones, dones, gamma, lam)
    d1_t = 2.0**2 - 1.5**2 - 0.2
    np.testing.assert_allclose(adv_t[:, 0], [d0 + 0.2025 * d1_t, d1_t, d2], rtol=1e-12)


def test_rollout_buffer_stacks_explore_extras_per_step():
    buf = RolloutBuffer(n_steps_per_env=3, num_envs=2, obs_dim=1, act_dim=1)
    z = np.zeros((2, 1), np.float32)
    for t in range(3):
        extras = {"logp": np.array([t, -t], np.float64), "u": np.full((2, 1), t, np.float32)}
        buf.add(z, z, np.zeros(2), np.zeros(2), np.zeros(2, bool), np.zeros(2, bool), z, extras)
    r = buf.rollout()
    np.testing.assert_array_equal(r.extras["logp"], [[0, 0], [1, -1], [2, -2]])
    assert r.extras["u"].shape == (3, 2, 1) and r.extras["u"].dtype == np.float32
    buf.extras["logp"][0, 0] = 99.0  # the rollout holds copies
    assert r.extras["logp"][0, 0] == 0.0
