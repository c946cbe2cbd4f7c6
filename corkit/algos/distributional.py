"""Distributional critics and off-policy λ-targets for SDAC and OffTRC (pure, batched torch).

**Quantile critics.** A critic represents the return distribution Z(s, a) by M quantiles
q_0 ≤ … ≤ q_{M−1} at the fractions τ_m = (m + ½)/M (:func:`quantile_fractions`); SDAC runs K
such critics side by side (:class:`QuantileCritics`, K = 2, M = 25) and pools their K·M
values as one sample set.

**Pinball loss.** For a target distribution given by samples y_1 … y_J, the τ-quantile
minimises E_j ρ_τ(y_j − q) with ρ_τ(δ) = δ·(τ − 1[δ < 0]). The reference code forms every
(prediction, target) pair, a (B, K, M, J) tensor (10,000 × 2 × 25 × 50 = 25 M entries per
loss). With the targets sorted, k = #{j: y_j < q} and S_k = y_1 + … + y_k (prefix sums), the
sum over pairs collapses to

    Σ_j ρ_τ(y_j − q) = τ·(S_J − J·q) − (S_k − k·q),        ∂/∂q = k − τ·J,

so :func:`quantile_loss` needs one ``searchsorted`` per prediction (k is piecewise constant
in q, so autograd through the formula with k held fixed gives the exact gradient a.e.).

**Projection.** A mixture of sample sets — parts P_i with weights w_i, each atom of part i
carrying probability w_i / (n_i·Σw) — is turned back into N quantiles by
:func:`project_quantiles`: sort the atoms, place atom k at the middle of its probability
interval, p_k = F(k) − mass_k/2, and read the piecewise-linear interpolant through the points
(p_k, atom_k) at τ_j = (j + ½)/N, constant beyond the first and last atom (the rule of the
SDAC reference's C++ ``projection``). Atoms of zero mass are ignored. If the input already is
N equal-mass quantiles at those fractions the projection returns them unchanged.

**Distributional TD(λ) target** (:func:`distributional_lambda_targets`). On a contiguous
segment t = 0 … T−1 the λ-return distribution of (s_t, a_t) mixes n-step return
distributions; written backwards,

    one_t   = r_t + γ(1 − fail_t)·Z′_t                  (Z′_t: quantiles of Z(s′_t, a′), a′ ~ π)
    trace_t = r_t + γ(1 − fail_t)·Ẑ_{t+1}
    Ẑ_t     = Project{ one_t with weight (1 − λ),  trace_t with weight λ·ρ_{t+1}·m_{t+1} }
    m_t     = (1 − λ) + λ·ρ_{t+1}·m_{t+1}               (the mixture's total weight)

where ρ_{t+1} = min(π/μ, c̄) at the next action (the action a_t itself is the critic's input
and needs no correction). Where the trace cannot go on — the segment's last step, or an
episode end (done_t: terminal or time limit) — every n-step return from t equals one_t, so
Ẑ_t = one_t with m_t = 1. Unrolled, Ẑ_t mixes the n-step returns with weights proportional to
(1 − λ)λ^{n−1}·Πρ for n below the horizon and λ^{n−1}·Πρ for the last: with ρ ≡ 1 it is the
usual λ-return. (The reference gives the step of an episode end the mass 1 − λ instead of
1, which under-weights the returns that reach an episode end; corkit treats an episode end
exactly like the end of a segment.)

**Retrace-style scalar targets** for OffTRC (:func:`retrace_targets`,
:func:`retrace_variance_targets`), with ρ_t = min(π/μ, 1) at the step's own action because
their critics are state values:

    G_t = r_t + γ(1 − fail_t)·V(s′_t) + γ(1 − done_t)·δ_{t+1},      δ_t = λ·ρ_t·(G_t − V(s_t)),

and for the variance of the discounted cost sum, with S = V_c² + Var the second moment,

    H_t = (c_t + γ(1 − fail_t)V_c(s′_t))² − V_c(s_t)² + γ²(1 − fail_t)·Var(s′_t)
          + γ²(1 − done_t)·δ_{t+1},                            δ_t = λ·ρ_t·(H_t − Var(s_t)).

All targets loop over time only; every operation is batched over the segments.
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import nn

from corkit.algos.nets import mlp


def quantile_fractions(n: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """τ_m = (m + ½)/n, m = 0 … n−1."""
    return (torch.arange(n, dtype=dtype) + 0.5) / n


def truncated_ratios(logp_pi: torch.Tensor, logp_mu: torch.Tensor, clip: float) -> torch.Tensor:
    """ρ = min(π/μ, clip) from log-probabilities (computed without overflow)."""
    return torch.exp(torch.clamp(logp_pi - logp_mu, max=math.log(clip)))


# ----------------------------------------------------------------------------- critics
class QuantileCritics(nn.Module):
    """K independent MLPs (s, a) → M quantiles; output shaped (B, K, M).

    Weights and biases start N(0, ``init_std``) as in the SDAC reference (near-zero outputs).
    ``positive`` puts a softplus on the outputs.
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int] = (512, 512), activation: str = "relu",
                 n_critics: int = 2, n_quantiles: int = 25, init_std: float = 0.01):
        super().__init__()
        self.n_critics, self.n_quantiles = int(n_critics), int(n_quantiles)
        self.critics = nn.ModuleList(mlp(obs_dim + act_dim, hidden, n_quantiles, activation)
                                     for _ in range(self.n_critics))
        for p in self.parameters():
            nn.init.normal_(p, 0.0, init_std)

    def forward(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        x = torch.cat([obs, actions], -1)
        return torch.stack([c(x) for c in self.critics], dim=-2)


# ----------------------------------------------------------------------------- loss
def quantile_loss(pred: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """Mean pinball loss over every (predicted quantile, target sample) pair.

    ``pred`` (B, …, M): quantiles at τ_m = (m + ½)/M (any number of critic axes between);
    ``targets`` (B, J): samples of the target distribution, **sorted ascending** per row.
    Equals ``mean(δ·(τ − 1[δ < 0]))`` over δ = y_j − q_m (see the module docstring).
    """
    B, M, J = pred.shape[0], pred.shape[-1], targets.shape[-1]
    tau = quantile_fractions(M, torch.float64).expand(pred.shape).reshape(B, -1)
    q = pred.reshape(B, -1).double()
    y = targets.detach().double().contiguous()
    prefix = torch.nn.functional.pad(torch.cumsum(y, dim=1), (1, 0))       # S_0 … S_J
    k = torch.searchsorted(y, q.detach().contiguous())                      # #{y_j < q}
    s_k = prefix.gather(1, k)
    total = tau * (prefix[:, -1:] - J * q) - (s_k - k.double() * q)
    return (total.sum() / (q.numel() * J)).to(torch.promote_types(pred.dtype, torch.float32))


# ----------------------------------------------------------------------------- projection
def project_quantiles(parts: Sequence[tuple[torch.Tensor, torch.Tensor | float]], n_out: int) -> torch.Tensor:
    """N = ``n_out`` quantiles at (j + ½)/N of a weighted mixture of sample sets.

    ``parts``: (atoms (B, n_i), weight (B,) or a float ≥ 0). Weights need not sum to 1; each
    row's mixture is normalised by its own total (which must be positive).
    """
    B = parts[0][0].shape[0]
    atoms = torch.cat([a for a, _ in parts], dim=1)
    weights = [torch.as_tensor(w, dtype=torch.float64).expand(B) for _, w in parts]
    total = torch.stack(weights).sum(0)
    mass = torch.cat([(w / (total * a.shape[1]))[:, None].expand(B, a.shape[1]) for (a, _), w in zip(parts, weights)],
                     dim=1)
    live = mass > 0
    # Zero-mass atoms sort to the end (key +inf) and are never interpolation nodes.
    order = torch.argsort(torch.where(live, atoms, torch.full_like(atoms, math.inf)), dim=1, stable=True)
    atoms, mass = atoms.gather(1, order), mass.gather(1, order)
    mid = torch.cumsum(mass, dim=1) - 0.5 * mass  # dead atoms sit at ≈ 1, beyond every τ_j < 1
    last = live.sum(1, keepdim=True) - 1
    tau = quantile_fractions(n_out, torch.float64).expand(B, n_out).contiguous()
    idx = torch.searchsorted(mid.contiguous(), tau, right=True)             # #{p_k ≤ τ}
    lo = (idx - 1).clamp(min=0)
    hi = torch.minimum(idx, last)
    p_lo, p_hi = mid.gather(1, lo), mid.gather(1, hi)
    frac = torch.where(hi > lo, (tau - p_lo) / torch.where(hi > lo, p_hi - p_lo, 1.0), 0.0).to(atoms.dtype)
    q_lo, q_hi = atoms.gather(1, lo), atoms.gather(1, hi)
    return q_lo + frac * (q_hi - q_lo)


# ----------------------------------------------------------------------------- targets
def distributional_lambda_targets(rewards: torch.Tensor, next_quantiles: torch.Tensor, fails: torch.Tensor,
                                  dones: torch.Tensor, rhos: torch.Tensor, gamma: float, lam: float,
                                  n_out: int) -> torch.Tensor:
    """SDAC's distributional TD(λ) targets on segments; returns (B, T, n_out), sorted per step.

    ``rewards``, ``fails``, ``dones``, ``rhos``: (B, T), ρ_t = truncated π/μ of step t's
    action; ``next_quantiles``: (B, T, K) samples of Z(s′_t, a′ ~ π), sorted per step. See
    the module docstring for the recursion.
    """
    B, T = rewards.shape
    not_fail = 1.0 - fails.to(rewards.dtype)
    cut = dones.to(torch.bool).clone()
    cut[:, -1] = True
    out = torch.empty(B, T, n_out, dtype=rewards.dtype)
    target, mass = None, None
    for t in range(T - 1, -1, -1):
        scale = (gamma * not_fail[:, t])[:, None]
        one_step = rewards[:, t, None] + scale * next_quantiles[:, t]
        if target is None:  # the segment's last step
            target, mass = project_quantiles([(one_step, 1.0)], n_out), torch.ones(B, dtype=torch.float64)
        else:
            trace = rewards[:, t, None] + scale * target
            w_trace = torch.where(cut[:, t], 0.0, lam * rhos[:, t + 1].double() * mass)
            w_one = torch.where(cut[:, t], 1.0, torch.full((B,), 1.0 - lam, dtype=torch.float64))
            w_one = torch.where(w_one + w_trace > 0, w_one, 1.0)  # λ = 1 with ρ = 0: keep the one-step
            target = project_quantiles([(one_step, w_one), (trace, w_trace)], n_out)
            mass = w_one + w_trace
        out[:, t] = target
    return out


def retrace_targets(rewards: torch.Tensor, values: torch.Tensor, next_values: torch.Tensor, fails: torch.Tensor,
                    dones: torch.Tensor, rhos: torch.Tensor, gamma: float, lam: float) -> torch.Tensor:
    """OffTRC's truncated-trace value targets G_t on segments (B, T)."""
    not_fail, not_done = 1.0 - fails.to(rewards.dtype), 1.0 - dones.to(rewards.dtype)
    out = torch.empty_like(rewards)
    delta = torch.zeros(rewards.shape[0], dtype=rewards.dtype)
    for t in range(rewards.shape[1] - 1, -1, -1):
        g = rewards[:, t] + gamma * not_fail[:, t] * next_values[:, t] + gamma * not_done[:, t] * delta
        delta = lam * rhos[:, t] * (g - values[:, t])
        out[:, t] = g
    return out


def retrace_variance_targets(costs: torch.Tensor, cost_values: torch.Tensor, next_cost_values: torch.Tensor,
                             var_values: torch.Tensor, next_var_values: torch.Tensor, fails: torch.Tensor,
                             dones: torch.Tensor, rhos: torch.Tensor, gamma: float, lam: float) -> torch.Tensor:
    """OffTRC's targets H_t for the variance of the discounted cost sum (B, T); not clipped
    (the advantage is H − Var; the std critic fits √max(H, 0))."""
    not_fail, not_done = 1.0 - fails.to(costs.dtype), 1.0 - dones.to(costs.dtype)
    out = torch.empty_like(costs)
    delta = torch.zeros(costs.shape[0], dtype=costs.dtype)
    for t in range(costs.shape[1] - 1, -1, -1):
        h = ((costs[:, t] + gamma * not_fail[:, t] * next_cost_values[:, t]) ** 2 - cost_values[:, t] ** 2
             + gamma**2 * not_fail[:, t] * next_var_values[:, t] + gamma**2 * not_done[:, t] * delta)
        delta = lam * rhos[:, t] * (h - var_values[:, t])
        out[:, t] = h
    return out
