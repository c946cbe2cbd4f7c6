"""Quantile loss, projection, distributional λ-targets and Retrace targets against brute force."""

import itertools
import math
from statistics import NormalDist

import numpy as np
import pytest
import torch

from corkit.algos import distributional as D

pytestmark = pytest.mark.usefixtures("torch_one_thread")


# ----------------------------------------------------------------------------- pinball loss
def pairwise_loss(pred, targets):
    """The reference's form: every (prediction, target) pair, mean of δ·(τ − 1[δ < 0])."""
    M = pred.shape[-1]
    tau = D.quantile_fractions(M, pred.dtype)
    delta = targets.reshape(targets.shape[0], *([1] * (pred.dim() - 1)), -1) - pred.unsqueeze(-1)
    return (delta * (tau[:, None] - (delta.detach() < 0).to(pred.dtype))).mean()


def test_quantile_loss_matches_a_hand_computation():
    pred = torch.tensor([[[0.0, 1.0]]])          # τ = 0.25, 0.75
    targets = torch.tensor([[-1.0, 0.5, 2.0]])
    # q=0, τ=¼: 0.75 + 0.125 + 0.5;  q=1, τ=¾: 0.5 + 0.125 + 0.75  → 2.75 over 6 pairs
    assert float(D.quantile_loss(pred, targets)) == pytest.approx(2.75 / 6, rel=1e-7)


def test_quantile_loss_equals_the_pairwise_form_in_value_and_gradient():
    torch.manual_seed(0)
    pred = torch.randn(64, 2, 25, requires_grad=True)
    targets = torch.randn(64, 50) * 2
    targets[:3, :10] = pred.detach()[:3, 0, :10]  # exact ties: δ = 0 contributes nothing either way
    targets = torch.sort(targets, dim=1).values
    fast, slow = D.quantile_loss(pred, targets), pairwise_loss(pred, targets)
    g_fast, = torch.autograd.grad(fast, pred)
    g_slow, = torch.autograd.grad(slow, pred)
    assert float(fast.detach()) == pytest.approx(float(slow.detach()), rel=1e-6)
    torch.testing.assert_close(g_fast, g_slow, rtol=1e-5, atol=1e-9)


def test_minimising_the_quantile_loss_finds_the_target_quantiles():
    gen = torch.Generator().manual_seed(0)
    samples = torch.sort(torch.rand(1, 400, generator=gen) * 4 - 1, dim=1).values  # ~U(−1, 3)
    q = torch.zeros(1, 1, 5, requires_grad=True)
    opt = torch.optim.Adam([q], lr=0.02)
    for _ in range(1500):
        opt.zero_grad()
        D.quantile_loss(q, samples).backward()
        opt.step()
    expected = torch.quantile(samples[0], D.quantile_fractions(5))
    torch.testing.assert_close(q.detach()[0, 0], expected, atol=0.05, rtol=0)


# ----------------------------------------------------------------------------- projection
def test_projection_of_equal_mass_quantiles_onto_their_own_grid_is_the_identity():
    x = torch.sort(torch.randn(7, 50), dim=1).values
    torch.testing.assert_close(D.project_quantiles([(x, 1.0)], 50), x)
    # a zero-weight part changes nothing
    torch.testing.assert_close(D.project_quantiles([(x, 1.0), (torch.randn(7, 50) * 9, 0.0)], 50), x)


def test_projection_preserves_a_known_mixtures_quantiles():
    """A 0.3/0.7 mixture of N(−2, 1) and N(2, 0.5²), each given by 2,000 quantiles: the 50
    projected quantiles are the mixture's, found by bisection on its exact CDF."""
    n = NormalDist()
    fr = D.quantile_fractions(2000, torch.float64).numpy()
    a = torch.tensor([[-2 + n.inv_cdf(p) for p in fr]], dtype=torch.float64)
    b = torch.tensor([[2 + 0.5 * n.inv_cdf(p) for p in fr]], dtype=torch.float64)
    out = D.project_quantiles([(b, torch.tensor([0.7])), (a, torch.tensor([0.3]))], 50)[0]

    def cdf(x):
        return 0.3 * n.cdf(x + 2) + 0.7 * n.cdf((x - 2) / 0.5)

    def inverse(p, lo=-10.0, hi=10.0):
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if cdf(mid) < p else (lo, mid)
        return lo

    expected = [inverse(float(p)) for p in D.quantile_fractions(50, torch.float64)]
    np.testing.assert_allclose(out.numpy(), expected, atol=0.02)


def np_projection(parts, n_out):
    """A per-row reference: drop empty atoms, interpolate through mid-probabilities."""
    atoms = np.concatenate([a for a, _ in parts])
    total = sum(w for _, w in parts)
    mass = np.concatenate([np.full(len(a), w / (total * len(a))) for a, w in parts])
    keep = mass > 0
    atoms, mass = atoms[keep], mass[keep]
    order = np.argsort(atoms, kind="stable")
    atoms, mass = atoms[order], mass[order]
    mid = np.cumsum(mass) - mass / 2
    return np.interp((np.arange(n_out) + 0.5) / n_out, mid, atoms)


def test_projection_matches_a_per_row_reference_with_row_weights():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(6, 50)), rng.normal(size=(6, 50)) + 1
    wa, wb = rng.uniform(0, 1, 6), rng.uniform(0, 2, 6)
    wb[2] = 0.0
    out = D.project_quantiles([(torch.tensor(a), torch.tensor(wa)), (torch.tensor(b), torch.tensor(wb))], 50)
    for i in range(6):
        np.testing.assert_allclose(out[i].numpy(), np_projection([(a[i], wa[i]), (b[i], wb[i])], 50),
                                   rtol=1e-12, atol=1e-12)


# ----------------------------------------------------------------------------- λ-targets
def brute_force_lambda_quantiles(t, rewards, dirac_next, fails, dones, rhos, gamma, lam, n_out):
    """Enumerate the n-step returns from step t (Dirac Z′ per step), weight them as the λ-return
    with per-decision ρ, and read the mixture's exact quantiles at (j + ½)/n_out."""
    T = len(rewards)
    horizon = next(k for k in range(t, T) if dones[k] or k == T - 1) - t + 1
    values, weights = [], []
    for n in range(1, horizon + 1):
        g, disc = 0.0, 1.0
        for i in range(n):
            g += disc * rewards[t + i]
            disc *= gamma * (1.0 - fails[t + i])
        g += disc * dirac_next[t + n - 1]
        prod_rho = math.prod(rhos[t + 1:t + n])
        w = (lam ** (n - 1) if n == horizon else (1 - lam) * lam ** (n - 1)) * prod_rho
        values.append(g)
        weights.append(w)
    order = np.argsort(values)
    v, w = np.array(values)[order], np.array(weights)[order] / sum(weights)
    cdf = np.cumsum(w)
    return np.array([v[np.searchsorted(cdf, (j + 0.5) / n_out - 1e-12)] for j in range(n_out)])


@pytest.mark.parametrize("case", [
    # (lam, n_out, rhos, dones, fails): weights chosen so that every intermediate mixture is
    # exactly representable by n_out equal atoms (then projecting step by step loses nothing)
    (0.5, 4, [1.0, 1.0, 1.0], [0, 0, 0], [0, 0, 0]),
    (0.5, 8, [0.7, 1.5, 1 / 3], [0, 0, 0], [0, 0, 0]),
    (0.5, 4, [1.0, 1.0, 1.0], [0, 1, 0], [0, 1, 0]),    # terminal at t=1: t=0 sees a 2-step horizon
    (0.5, 4, [1.0, 1.0, 1.0], [0, 1, 0], [0, 0, 0]),    # time limit at t=1: bootstraps from Z′_1
    (0.0, 4, [1.0, 2.0, 0.5], [0, 0, 0], [0, 0, 1]),    # λ = 0: one-step targets
    (1.0, 4, [1.0, 1.0, 1.0], [0, 0, 0], [0, 0, 0]),    # λ = 1: the full (bootstrapped) return
])
def test_lambda_target_on_a_three_step_chain_matches_brute_force_enumeration(case):
    lam, n_out, rhos, dones, fails = case
    gamma = 0.9
    rng = np.random.default_rng(0)
    for _ in range(20):  # random rewards and next-state values: every ordering of the atoms
        rewards = rng.normal(size=3)
        dirac = rng.normal(size=3) * 3
        z_next = torch.tensor(np.repeat(dirac[None, :, None], n_out, axis=2))  # K = n_out copies
        out = D.distributional_lambda_targets(torch.tensor(rewards)[None], z_next, torch.tensor(fails)[None],
                                              torch.tensor(dones)[None], torch.tensor(rhos)[None], gamma, lam,
                                              n_out)
        for t in range(3):
            expected = brute_force_lambda_quantiles(t, rewards, dirac, fails, dones, rhos, gamma, lam, n_out)
            np.testing.assert_allclose(out[0, t].numpy(), expected, rtol=1e-9, atol=1e-9)


def loop_lambda_targets(rewards, z_next, fails, dones, rhos, gamma, lam, n_out):
    """The recursion written per segment and per step with the numpy projection."""
    B, T = rewards.shape
    out = np.zeros((B, T, n_out))
    for b in range(B):
        target = mass = None
        for t in reversed(range(T)):
            one = rewards[b, t] + gamma * (1 - fails[b, t]) * z_next[b, t]
            if t == T - 1 or dones[b, t]:
                target, mass = np_projection([(one, 1.0)], n_out), 1.0
            else:
                trace = rewards[b, t] + gamma * (1 - fails[b, t]) * target
                w = lam * rhos[b, t + 1] * mass
                target, mass = np_projection([(one, 1 - lam), (trace, w)], n_out), 1 - lam + w
            out[b, t] = target
    return out


def test_batched_lambda_targets_equal_a_per_segment_loop():
    rng = np.random.default_rng(2)
    B, T, K, N = 5, 40, 12, 10
    rewards = rng.normal(size=(B, T))
    z_next = np.sort(rng.normal(size=(B, T, K)) * 2, axis=2)
    dones = rng.uniform(size=(B, T)) < 0.1
    fails = dones & (rng.uniform(size=(B, T)) < 0.5)
    rhos = D.truncated_ratios(torch.tensor(rng.normal(size=(B, T))), torch.zeros(B, T), 1.5).numpy()
    out = D.distributional_lambda_targets(*(torch.tensor(x) for x in (rewards, z_next, fails, dones, rhos)),
                                          0.95, 0.9, N)
    np.testing.assert_allclose(out.numpy(), loop_lambda_targets(rewards, z_next, fails, dones, rhos, 0.95, 0.9, N),
                               rtol=1e-10, atol=1e-10)
    assert torch.all(out[..., 1:] >= out[..., :-1])  # sorted quantiles


def test_truncated_ratios_clip_where_they_should():
    logp_pi = torch.tensor([0.0, math.log(0.5), math.log(3.0), math.log(100.0), math.log(250.0), 1e4, -1e4])
    rho = D.truncated_ratios(logp_pi, torch.zeros(7), clip=100.0)
    torch.testing.assert_close(rho, torch.tensor([1.0, 0.5, 3.0, 100.0, 100.0, 100.0, 0.0]))
    torch.testing.assert_close(D.truncated_ratios(logp_pi, torch.zeros(7), clip=1.0),
                               torch.tensor([1.0, 0.5, 1.0, 1.0, 1.0, 1.0, 0.0]))
    assert torch.isfinite(rho).all()


def test_a_zero_ratio_cuts_the_trace():
    """ρ_{t+1} = 0: the target at t is its one-step target, whatever follows."""
    z = torch.zeros(1, 3, 4)
    r = torch.tensor([[1.0, 5.0, 7.0]])
    no = torch.zeros(1, 3)
    out = D.distributional_lambda_targets(r, z, no, no, torch.tensor([[1.0, 0.0, 1.0]]), 0.9, 0.8, 4)
    torch.testing.assert_close(out[0, 0], torch.full((4,), 1.0))


# ----------------------------------------------------------------------------- Retrace
def loop_retrace(r, v, nv, f, d, rho, gamma, lam):
    out = np.zeros_like(r)
    for b in range(r.shape[0]):
        delta = 0.0
        for t in reversed(range(r.shape[1])):
            out[b, t] = r[b, t] + gamma * (1 - f[b, t]) * nv[b, t] + gamma * (1 - d[b, t]) * delta
            delta = lam * rho[b, t] * (out[b, t] - v[b, t])
    return out


def loop_variance(c, vc, nvc, var, nvar, f, d, rho, gamma, lam):
    out = np.zeros_like(c)
    for b in range(c.shape[0]):
        delta = 0.0
        for t in reversed(range(c.shape[1])):
            out[b, t] = ((c[b, t] + gamma * (1 - f[b, t]) * nvc[b, t]) ** 2 - vc[b, t] ** 2
                         + gamma**2 * (1 - f[b, t]) * nvar[b, t] + gamma**2 * (1 - d[b, t]) * delta)
            delta = lam * rho[b, t] * (out[b, t] - var[b, t])
    return out


def test_retrace_targets_match_a_brute_force_loop():
    rng = np.random.default_rng(3)
    B, T = 4, 30
    r, v, nv, var, nvar = (rng.normal(size=(B, T)) for _ in range(5))
    var, nvar = var**2, nvar**2
    d = rng.uniform(size=(B, T)) < 0.15
    f = d & (rng.uniform(size=(B, T)) < 0.5)
    rho = np.clip(np.exp(rng.normal(size=(B, T))), 0, 1)
    t = lambda x: torch.tensor(x, dtype=torch.float64)  # noqa: E731
    np.testing.assert_allclose(D.retrace_targets(t(r), t(v), t(nv), t(f), t(d), t(rho), 0.97, 0.9).numpy(),
                               loop_retrace(r, v, nv, f, d, rho, 0.97, 0.9), rtol=1e-12)
    np.testing.assert_allclose(
        D.retrace_variance_targets(t(r), t(v), t(nv), t(var), t(nvar), t(f), t(d), t(rho), 0.97, 0.9).numpy(),
        loop_variance(r, v, nv, var, nvar, f, d, rho, 0.97, 0.9), rtol=1e-12)


def test_retrace_with_full_traces_and_consistent_values_is_the_discounted_return():
    gamma, T = 0.9, 6
    r = torch.arange(1.0, T + 1, dtype=torch.float64)[None]
    v = torch.randn(1, T, dtype=torch.float64)
    nv = torch.cat([v[:, 1:], torch.tensor([[2.0]], dtype=torch.float64)], 1)  # V(s′_t) = V(s_{t+1})
    no, ones = torch.zeros(1, T), torch.ones(1, T, dtype=torch.float64)
    g = D.retrace_targets(r, v, nv, no, no, ones, gamma, 1.0)[0]
    expected = [sum(gamma**k * r[0, t + k] for k in range(T - t)) + gamma ** (T - t) * 2.0 for t in range(T)]
    np.testing.assert_allclose(g.numpy(), expected, rtol=1e-12)
    # λ = 0 gives one-step TD targets
    np.testing.assert_allclose(D.retrace_targets(r, v, nv, no, no, ones, gamma, 0.0).numpy(), (r + gamma * nv).numpy())


def test_variance_targets_vanish_for_a_deterministic_chain_with_exact_critics():
    gamma, T = 0.9, 8
    c = torch.linspace(0.1, 0.8, T, dtype=torch.float64)[None]
    vc = torch.zeros(1, T + 1, dtype=torch.float64)
    for t in reversed(range(T)):
        vc[0, t] = c[0, t] + gamma * vc[0, t + 1]
    term = torch.zeros(1, T)
    term[0, -1] = 1
    zeros = torch.zeros(1, T, dtype=torch.float64)
    for lam, rho in itertools.product([0.0, 0.97], [0.3, 1.0]):
        h = D.retrace_variance_targets(c, vc[:, :-1], vc[:, 1:], zeros, zeros, term, term,
                                       torch.full((1, T), rho, dtype=torch.float64), gamma, lam)
        np.testing.assert_allclose(h.numpy(), 0.0, atol=1e-12)


def test_quantile_critics_shape_and_small_init():
    torch.manual_seed(0)
    q = D.QuantileCritics(3, 2, (16, 16), n_critics=2, n_quantiles=5)
    out = q(torch.randn(7, 3), torch.randn(7, 2))
    assert out.shape == (7, 2, 5) and out.abs().max() < 0.1
    assert not torch.equal(out[:, 0], out[:, 1])  # independent critics


def stepwise_lambda_targets(rewards, next_quantiles, fails, dones, rhos, gamma, lam, n_out):
    """The recursion as corkit ran it before the chain layout (verbatim): one projection per
    step over the whole segment. The fast version must give the same bits."""
    B, T = rewards.shape
    not_fail = 1.0 - fails.to(rewards.dtype)
    cut = dones.to(torch.bool).clone()
    cut[:, -1] = True
    out = torch.empty(B, T, n_out, dtype=rewards.dtype)
    target, mass = None, None
    for t in range(T - 1, -1, -1):
        scale = (gamma * not_fail[:, t])[:, None]
        one_step = rewards[:, t, None] + scale * next_quantiles[:, t]
        if target is None:
            target, mass = D.project_quantiles([(one_step, 1.0)], n_out), torch.ones(B, dtype=torch.float64)
        else:
            trace = rewards[:, t, None] + scale * target
            w_trace = torch.where(cut[:, t], 0.0, lam * rhos[:, t + 1].double() * mass)
            w_one = torch.where(cut[:, t], 1.0, torch.full((B,), 1.0 - lam, dtype=torch.float64))
            w_one = torch.where(w_one + w_trace > 0, w_one, 1.0)
            target = D.project_quantiles([(one_step, w_one), (trace, w_trace)], n_out)
            mass = w_one + w_trace
        out[:, t] = target
    return out


def sdac_like_segments(seed, B=6, T=300, K=50, episode=70, dtype=torch.float32):
    """Float32 segments as SDAC hands them over: sorted next-state quantiles, episode ends at
    staggered times, some terminals, ratios up to the clip and a few exact zeros."""
    g = torch.Generator().manual_seed(seed)
    rewards = torch.randn(B, T, generator=g, dtype=dtype) * 0.1
    z = torch.sort(torch.randn(B, T, K, generator=g, dtype=dtype), dim=-1).values
    phase = torch.randint(0, episode, (B, 1), generator=g)
    dones = (torch.arange(T)[None, :] + phase) % episode == episode - 1
    fails = dones & (torch.rand(B, T, generator=g) < 0.5)
    rhos = D.truncated_ratios(torch.randn(B, T, generator=g, dtype=dtype) * 2, torch.zeros(B, T, dtype=dtype), 100.0)
    rhos[torch.rand(B, T, generator=g) < 0.01] = 0.0   # ρ = 0: steps through the general projection
    return rewards, z, fails, dones, rhos


@pytest.mark.parametrize("lam", [0.97, 0.5, 1.0, 0.0])
def test_chain_layout_gives_the_stepwise_recursions_bits(lam):
    for seed in range(3):
        args = sdac_like_segments(seed)
        fast = D.distributional_lambda_targets(*args, 0.99, lam, 50)
        assert torch.equal(fast, stepwise_lambda_targets(*args, 0.99, lam, 50))
    # float64 rows without any episode end (one chain per row), and a single step
    args = sdac_like_segments(7, B=3, T=40, K=12, episode=10**6, dtype=torch.float64)
    assert torch.equal(D.distributional_lambda_targets(*args, 0.9, lam, 8), stepwise_lambda_targets(*args, 0.9, lam, 8))
    one = tuple(a[:, :1] for a in args)
    assert torch.equal(D.distributional_lambda_targets(*one, 0.9, lam, 8), stepwise_lambda_targets(*one, 0.9, lam, 8))


def test_segments_joined_along_time_with_a_cut_at_each_seam_equal_separate_calls():
    a, b = sdac_like_segments(1, T=40), sdac_like_segments(2, T=260)
    joined = [torch.cat([x, y], dim=1) for x, y in zip(a, b)]
    joined[3] = joined[3].clone()
    joined[3][:, 39] = True  # the first segment's last step
    out = D.distributional_lambda_targets(*joined, 0.99, 0.97, 50)
    assert torch.equal(out[:, :40], D.distributional_lambda_targets(*a, 0.99, 0.97, 50))
    assert torch.equal(out[:, 40:], D.distributional_lambda_targets(*b, 0.99, 0.97, 50))


def stepwise_retrace(rewards, values, next_values, fails, dones, rhos, gamma, lam):
    """retrace_targets as corkit ran it before its loop moved to numpy (verbatim)."""
    not_fail, not_done = 1.0 - fails.to(rewards.dtype), 1.0 - dones.to(rewards.dtype)
    out = torch.empty_like(rewards)
    delta = torch.zeros(rewards.shape[0], dtype=rewards.dtype)
    for t in range(rewards.shape[1] - 1, -1, -1):
        g = rewards[:, t] + gamma * not_fail[:, t] * next_values[:, t] + gamma * not_done[:, t] * delta
        delta = lam * rhos[:, t] * (g - values[:, t])
        out[:, t] = g
    return out


def stepwise_variance(costs, cost_values, next_cost_values, var_values, next_var_values, fails, dones, rhos, gamma,
                      lam):
    """retrace_variance_targets as corkit ran it before (verbatim)."""
    not_fail, not_done = 1.0 - fails.to(costs.dtype), 1.0 - dones.to(costs.dtype)
    out = torch.empty_like(costs)
    delta = torch.zeros(costs.shape[0], dtype=costs.dtype)
    for t in range(costs.shape[1] - 1, -1, -1):
        h = ((costs[:, t] + gamma * not_fail[:, t] * next_cost_values[:, t]) ** 2 - cost_values[:, t] ** 2
             + gamma**2 * not_fail[:, t] * next_var_values[:, t] + gamma**2 * not_done[:, t] * delta)
        delta = lam * rhos[:, t] * (h - var_values[:, t])
        out[:, t] = h
    return out


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_retrace_targets_are_the_stepwise_loops_bits(dtype):
    g = torch.Generator().manual_seed(5)
    B, T = 10, 400
    r, v, nv, var, nvar = (torch.randn(B, T, generator=g, dtype=dtype) for _ in range(5))
    var, nvar = var**2, nvar**2
    d = torch.rand(B, T, generator=g) < 0.02
    f = d & (torch.rand(B, T, generator=g) < 0.5)
    rho = torch.rand(B, T, generator=g, dtype=dtype)
    assert torch.equal(D.retrace_targets(r, v, nv, f, d, rho, 0.99, 0.97), stepwise_retrace(r, v, nv, f, d, rho, 0.99, 0.97))
    assert torch.equal(D.retrace_variance_targets(r, v, nv, var, nvar, f, d, rho, 0.99, 0.97),
                       stepwise_variance(r, v, nv, var, nvar, f, d, rho, 0.99, 0.97))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_pinball_loss_is_the_quantile_loss_to_the_bit_in_value_and_gradient(dtype):
    g = torch.Generator().manual_seed(3)
    pred = torch.randn(300, 2, 25, generator=g, dtype=dtype, requires_grad=True)
    targets = torch.randn(300, 50, generator=g) * 2
    targets[:4, :10] = pred.detach()[:4, 0, :10].float()  # exact ties
    targets = torch.sort(targets, dim=1).values
    loss = D.PinballLoss(targets, 50, 25)
    for step in range(3):  # the same object serves every step of a fit
        with torch.no_grad():
            pred.add_(0.1 * step)
        slow, fast = D.quantile_loss(pred, targets), loss(pred)
        g_slow, = torch.autograd.grad(slow, pred)
        g_fast, = torch.autograd.grad(fast, pred)
        assert fast.dtype == slow.dtype and torch.equal(fast, slow) and torch.equal(g_fast, g_slow)
    # a view of another layout (the stack's (critic, state, quantile) outputs transposed)
    out = pred.detach().transpose(0, 1).contiguous().requires_grad_()
    fast = loss(out.transpose(0, 1))
    g_fast, = torch.autograd.grad(fast, out)
    g_slow, = torch.autograd.grad(D.quantile_loss(pred, targets), pred)
    assert torch.equal(g_fast.transpose(0, 1), g_slow)
