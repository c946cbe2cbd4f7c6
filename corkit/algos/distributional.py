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

import numpy as np
import torch
from torch import nn

from corkit.algos.nets import mlp


def quantile_fractions(n: int, dtype: torch.dtype = torch.float32, device: torch.device | str | None = None
                       ) -> torch.Tensor:
    """τ_m = (m + ½)/n, m = 0 … n−1."""
    return (torch.arange(n, dtype=dtype, device=device) + 0.5) / n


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
    tau = quantile_fractions(M, torch.float64, pred.device).expand(pred.shape).reshape(B, -1)
    q = pred.reshape(B, -1).double()
    y = targets.detach().double().contiguous()
    prefix = torch.nn.functional.pad(torch.cumsum(y, dim=1), (1, 0))       # S_0 … S_J
    k = torch.searchsorted(y, q.detach().contiguous())                      # #{y_j < q}
    s_k = prefix.gather(1, k)
    total = tau * (prefix[:, -1:] - J * q) - (s_k - k.double() * q)
    return (total.sum() / (q.numel() * J)).to(torch.promote_types(pred.dtype, torch.float32))


class PinballLoss:
    """:func:`quantile_loss` against fixed targets, for a fit of many steps on them.

    A critic fit takes ``value_epochs`` steps on one batch of targets; the loss above sorts
    nothing but, each step, widens the targets to float64, takes their prefix sums, lays out
    the fractions and differentiates the whole formula. Here the targets' part is done once, k
    is found on the float32 values (the same k: float32 → float64 is exact and keeps order),
    and autograd gets the gradient in closed form, (k − τ·J)/(n·J) with the operations its own
    chain rule applies to the formula — the same value and gradient to the bit (tests)."""

    def __init__(self, targets: torch.Tensor, n_values: int, n_quantiles: int):
        y = targets.detach().contiguous()
        self.y, self.J = y, y.shape[1]
        self.prefix = torch.nn.functional.pad(torch.cumsum(y.double(), dim=1), (1, 0))  # S_0 … S_J
        self.total = self.prefix[:, -1:]
        B = y.shape[0]
        self.tau = quantile_fractions(n_quantiles, torch.float64, y.device).expand(
            B, n_values // n_quantiles, n_quantiles).reshape(B, n_values)

    def __call__(self, pred: torch.Tensor) -> torch.Tensor:
        """``pred`` (B, …, M) as :func:`quantile_loss` takes it; the loss, differentiable."""
        B, J = pred.shape[0], self.J
        flat = pred.reshape(B, -1)
        k = torch.searchsorted(self.y, flat.detach().contiguous())        # #{y_j < q}
        q, kd = flat.detach().double(), k.double()
        total = self.tau * (self.total - J * q) - (self.prefix.gather(1, k) - kd * q)
        n = q.numel() * J
        value = (total.sum() / n).to(torch.promote_types(pred.dtype, torch.float32))
        g = 1.0 / n
        return _WithGradient.apply(flat, value, (g * kd - (g * self.tau) * J).to(flat.dtype))


class _WithGradient(torch.autograd.Function):
    """``value``, whose gradient with respect to ``x`` is ``grad`` (given in forward)."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, value: torch.Tensor, grad: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(grad)
        return value.clone()

    @staticmethod
    def backward(ctx, upstream: torch.Tensor):
        grad, = ctx.saved_tensors
        return upstream.to(grad.dtype) * grad, None, None


# ----------------------------------------------------------------------------- projection
def project_quantiles(parts: Sequence[tuple[torch.Tensor, torch.Tensor | float]], n_out: int) -> torch.Tensor:
    """N = ``n_out`` quantiles at (j + ½)/N of a weighted mixture of sample sets.

    ``parts``: (atoms (B, n_i), weight (B,) or a float ≥ 0). Weights need not sum to 1; each
    row's mixture is normalised by its own total (which must be positive).
    """
    B = parts[0][0].shape[0]
    atoms = torch.cat([a for a, _ in parts], dim=1)
    weights = [torch.as_tensor(w, dtype=torch.float64, device=atoms.device).expand(B) for _, w in parts]
    total = torch.stack(weights).sum(0)
    mass = torch.cat([(w / (total * a.shape[1]))[:, None].expand(B, a.shape[1]) for (a, _), w in zip(parts, weights)],
                     dim=1)
    live = mass > 0
    # Zero-mass atoms sort to the end (key +inf) and are never interpolation nodes.
    order = torch.argsort(torch.where(live, atoms, torch.full_like(atoms, math.inf)), dim=1, stable=True)
    atoms, mass = atoms.gather(1, order), mass.gather(1, order)
    mid = torch.cumsum(mass, dim=1) - 0.5 * mass  # dead atoms sit at ≈ 1, beyond every τ_j < 1
    last = live.sum(1, keepdim=True) - 1
    tau = quantile_fractions(n_out, torch.float64, atoms.device).expand(B, n_out).contiguous()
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
    the module docstring for the recursion. Segments of different lengths can share one call:
    join them along T and mark each one's last step in ``dones`` (a cut is a segment end).

    The recursion is sequential in time, so its cost is the number of steps the loop takes
    times the fixed cost of each small torch op (≈ 60 ops a step when written out as above).
    Both are cut without changing a bit of the result:

    * the trace restarts at every cut (Ẑ_t = one_t there, whatever follows), so the runs
      between cuts are independent chains. They are packed back to back into lanes as long as
      the longest chain (:class:`_Lanes`), and the loop runs over one lane instead of the whole
      segment: ≈ half of it for 1,000-step episodes in an 1,800-step window, with about as
      many row-steps as before (a lane is a row);
    * everything that does not depend on Ẑ — the one-step atoms, the weights and their mass
      recursion, each atom's probability mass, the targets at the cuts — is computed for all
      steps before the loop; a step whose atoms all carry mass (both weights > 0, the usual
      case) needs no dead-atom handling, and its projection (:func:`_project_live`) is
      :func:`project_quantiles`' with the same operations in the same order; other steps
      (λ = 1, ρ = 0) go through :func:`project_quantiles` itself.

    The loop runs on the CPU whatever the inputs' device (an accelerator would launch its
    ≈ 30 small kernels a step no faster); the result goes back to that device.
    """
    device = rewards.device
    rewards, next_quantiles, fails, dones, rhos = (x.cpu() for x in (rewards, next_quantiles, fails, dones, rhos))
    B, T = rewards.shape
    K = next_quantiles.shape[-1]
    scale = gamma * (1.0 - fails.to(rewards.dtype))                        # γ(1 − fail_t)
    one_step = (rewards[..., None] + scale[..., None] * next_quantiles).reshape(B * T, K)
    cut = dones.to(torch.bool).clone()
    cut[:, -1] = True
    lanes = _Lanes(cut.reshape(-1).numpy())
    index = torch.from_numpy(lanes.index)
    take = lambda x: x.reshape(B * T, *x.shape[2:])[index]  # noqa: E731  (L, R, …): lane step, lane
    r, s, one = take(rewards), take(scale), one_step[index]
    w_one, w_trace = _lane_weights(take(rhos).double().numpy(), lanes.inner, lam)
    total = w_one + w_trace
    m_one, m_trace = w_one / (total * K), w_trace / (total * n_out)          # each atom's probability
    general = (lanes.inner & ~((m_one > 0) & (m_trace > 0))).any(1)        # steps with dead atoms
    mass = torch.cat([torch.from_numpy(m_one)[..., None].expand(*m_one.shape, K),
                      torch.from_numpy(m_trace)[..., None].expand(*m_trace.shape, n_out)], dim=-1)
    w_one, w_trace = torch.from_numpy(w_one), torch.from_numpy(w_trace)
    # at a cut Ẑ_t is the one-step target alone: all of them in one call (zeros where padding)
    ends = torch.from_numpy(lanes.ends)
    at_cut = torch.zeros(*lanes.index.shape, n_out, dtype=one_step.dtype)
    at_cut[ends] = project_quantiles([(one[ends], 1.0)], n_out)
    has_cut = lanes.ends.any(1)
    tau = quantile_fractions(n_out, torch.float64).expand(lanes.index.shape[1], n_out).contiguous()

    L = lanes.index.shape[0]
    target = at_cut[L - 1]                                                  # every lane ends with a cut
    steps = [target]
    for p in range(L - 2, -1, -1):
        trace = r[p, :, None] + s[p, :, None] * target
        if general[p]:  # cut rows included: a zero-weight trace gives the one-step projection's bits
            target = project_quantiles([(one[p], w_one[p]), (trace, w_trace[p])], n_out)
        else:
            target = _project_live(one[p], trace, mass[p], tau)
            if has_cut[p]:
                target = torch.where(ends[p, :, None], at_cut[p], target)
        steps.append(target)
    padded = torch.stack(steps[::-1])                                       # (L, R, n_out)
    out = torch.empty(B * T, n_out, dtype=rewards.dtype)
    valid = torch.from_numpy(lanes.valid)
    out[index[valid]] = padded[valid].to(rewards.dtype)
    return out.reshape(B, T, n_out).to(device)


class _Lanes:
    """The chains of a flat cut mask (B·T steps, row-major, each row's last step a cut) packed
    into lanes (first fit, longest chain first) of the longest chain's length L.

    ``index`` (L, R): the flat step at lane step p of lane j (chains back to back, the last
    one ending at p = L − 1; padding before the first repeats a valid step); ``valid``: not
    padding; ``ends``: a chain's last step, or padding (the recursion starts again there);
    ``inner``: valid and not an end (the trace goes on from the next lane step)."""

    def __init__(self, cut) -> None:
        ends = np.flatnonzero(cut)  # no chain crosses rows: every row ends with a cut
        starts = np.concatenate([[0], ends[:-1] + 1])
        lengths = ends - starts + 1
        L = int(lengths.max())
        free: list[int] = []                 # room left per lane
        placed = [(0, 0)] * len(ends)        # (lane, first lane step) per chain
        order = np.argsort(-lengths, kind="stable")
        for c in order:
            lane = next((j for j, room in enumerate(free) if room >= lengths[c]), len(free))
            if lane == len(free):
                free.append(L)
            free[lane] -= int(lengths[c])
            placed[c] = (lane, free[lane])  # filled from the end backwards: right-aligned
        R = len(free)
        self.index = np.zeros((L, R), np.int64)
        self.valid = np.zeros((L, R), bool)
        for (lane, first), a, n in zip(placed, starts, lengths):
            self.index[first:first + n, lane] = np.arange(a, a + n)
            self.valid[first:first + n, lane] = True
        for lane in range(R):  # padding repeats the lane's first valid step (finite inputs)
            self.index[:free[lane], lane] = self.index[free[lane], lane]
        self.ends = ~self.valid
        self.ends[self.valid] = cut[self.index[self.valid]]
        self.inner = self.valid & ~self.ends


def _lane_weights(rhos, inner, lam: float):
    """(w_one, w_trace) per lane step, float64 numpy (L, R): the weights of the one-step and
    trace parts and the mass recursion m_t = w_one + w_trace, run backwards along the lanes
    with the operations of the recursion in the module docstring; w_one = 1, w_trace = 0 at
    a cut (which starts the recursion again) and in padding."""
    L, R = rhos.shape
    w_one, w_trace = np.ones((L, R)), np.zeros((L, R))
    mass = np.ones(R)
    for p in range(L - 2, -1, -1):
        wt = np.where(inner[p], lam * rhos[p + 1] * mass, 0.0)
        wo = np.where(inner[p], 1.0 - lam, 1.0)
        wo = np.where(wo + wt > 0, wo, 1.0)  # λ = 1 with ρ = 0: keep the one-step
        w_one[p], w_trace[p] = wo, wt
        mass = wo + wt
    return w_one, w_trace


def _project_live(one: torch.Tensor, trace: torch.Tensor, mass: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
    """:func:`project_quantiles` of [one, trace] when every atom has mass > 0 (``mass`` per
    atom, float64): the same operations, without the dead-atom keys and counts."""
    atoms, order = torch.sort(torch.cat([one, trace], dim=1), dim=1, stable=True)
    mass = mass.gather(1, order)
    mid = torch.cumsum(mass, dim=1) - 0.5 * mass
    idx = torch.searchsorted(mid, tau, right=True)
    lo = (idx - 1).clamp(min=0)
    hi = idx.clamp(max=atoms.shape[1] - 1)
    p_lo, p_hi = mid.gather(1, lo), mid.gather(1, hi)
    inside = hi > lo
    frac = torch.where(inside, (tau - p_lo) / torch.where(inside, p_hi - p_lo, 1.0), 0.0).to(atoms.dtype)
    q_lo, q_hi = atoms.gather(1, lo), atoms.gather(1, hi)
    return q_lo + frac * (q_hi - q_lo)


def retrace_targets(rewards: torch.Tensor, values: torch.Tensor, next_values: torch.Tensor, fails: torch.Tensor,
                    dones: torch.Tensor, rhos: torch.Tensor, gamma: float, lam: float) -> torch.Tensor:
    """OffTRC's truncated-trace value targets G_t on segments (B, T)."""
    not_fail, not_done = 1.0 - fails.to(rewards.dtype), 1.0 - dones.to(rewards.dtype)
    head = rewards + gamma * not_fail * next_values  # the terms without δ, for every step at once
    return _trace_backwards(head, gamma * not_done, lam * rhos, values)


def retrace_variance_targets(costs: torch.Tensor, cost_values: torch.Tensor, next_cost_values: torch.Tensor,
                             var_values: torch.Tensor, next_var_values: torch.Tensor, fails: torch.Tensor,
                             dones: torch.Tensor, rhos: torch.Tensor, gamma: float, lam: float) -> torch.Tensor:
    """OffTRC's targets H_t for the variance of the discounted cost sum (B, T); not clipped
    (the advantage is H − Var; the std critic fits √max(H, 0))."""
    not_fail, not_done = 1.0 - fails.to(costs.dtype), 1.0 - dones.to(costs.dtype)
    head = ((costs + gamma * not_fail * next_cost_values) ** 2 - cost_values**2
            + gamma**2 * not_fail * next_var_values)
    return _trace_backwards(head, gamma**2 * not_done, lam * rhos, var_values)


def _trace_backwards(head: torch.Tensor, carry: torch.Tensor, trace: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
    """out_t = head_t + carry_t·δ_{t+1}, δ_t = trace_t·(out_t − values_t), δ_T = 0, on (B, T).

    Only these two lines depend on the step before, so only they run in the loop over time —
    in numpy, whose ops on a few rows cost a tenth of torch's, with the same IEEE operations in
    the same order as the loop over torch tensors (the same bits, tests)."""
    h, c, r, v = (x.detach().cpu().numpy().T.copy() for x in (head, carry, trace, values))  # (T, B), rows contiguous
    out = np.empty_like(h)
    delta = np.zeros(h.shape[1], dtype=h.dtype)
    for t in range(h.shape[0] - 1, -1, -1):
        out[t] = h[t] + c[t] * delta
        delta = r[t] * (out[t] - v[t])
    return torch.from_numpy(out.T.copy()).to(head.device)
