"""WCSAC — worst-case soft actor-critic (Yang et al. 2021/2023), the IQN version the SDAC
repository runs (``safety_gym/wcsac/``, from AlgTUDelft/WCSAC), which is what Safe CoR's
tables compare with.

**Why IQN, not the Gaussian original.** The original WCSAC fits a cost mean Q_c and a
variance V_c (target c² + 2γcQ_c′ + γ²V_c′ + γ²Q_c′² − Q_c², 2-Wasserstein loss) and takes
CVaR = Q_c + φ(Φ⁻¹(α))/α·√V_c. Safe CoR reports the numbers of the SDAC repository's copy,
which replaced that by an implicit quantile network; following it keeps the comparison with
the paper's table. IQN also needs no Gaussian assumption: episode costs are bounded below
and skewed, and the variance target above can go negative and must be clipped.

**Distributional cost critic.** Z(s, a, τ) is the τ-quantile of the discounted cost sum.
The network embeds τ with cosines, ψ(τ) = sigmoid(W·[cos(π·i·τ)]_{i=1…h}), multiplies it
into a first layer of (s, a) features, φ(s, a) ⊙ ψ(τ), and maps the product through the
remaining layers to one number (for hidden (512, 512): one 512 layer before and one after
the product, as the reference). Fractions are drawn as in the reference ("iqn" type): n
widths w_i = U(0,1) + 0.1, normalised to sum 1, define a partition of [0, 1] whose cell
midpoints are τ̂_i (:func:`sample_fractions`). Training regresses Z(s, a, τ̂_i) onto the
target sample set y_j = c + γ(1 − terminated)·Z̄(s′, a′, τ̂′_j) (a′ ~ π(·|s′), independent
fractions τ̂′ with widths w′, target network Z̄) with the quantile Huber loss (κ = 1)

    L = mean_{b,i} Σ_j w′_j · |τ̂_i − 1[y_j < Z_i]| · Huber(y_j − Z_i),

the target widths weighting each target sample by its probability mass.

**CVaR.** CVaR_α (the mean of the worst α-fraction of costs) = (1/α)∫_{1−α}^{1} F⁻¹(u) du.
Mapping a partition of [0, 1] onto the upper tail, u = 1 − α + α·τ, turns it into a
partition of [1 − α, 1] whose cells carry mass w_i (after the 1/α), so the midpoint rule
gives CVaR_α ≈ Σ_i w_i · Z(s, a, 1 − α + α·τ̂_i) (:func:`cvar`). It is exact for a linear
quantile function (a uniform cost distribution), whatever the partition. (The reference
evaluates the tail at the cells' right edges instead, whose last point is τ = 1, the
maximum; corkit uses the midpoints.) ``risk`` α = 1 makes the CVaR the mean; the reference's
Safety Gym runs use α = 1, which is the default here.

**Multiplier and damping** (as the reference). The per-state limit is the discounted cost of
spending d per step over an episode, L = d·(1 − γ^T)/(1 − γ) (T the mean length of the
episodes finished so far, ∞ before the first: d/(1 − γ)). With C̄ = mean over the batch of
CVaR_α(s, a) at the replay's actions:

* β = softplus(ζ) ≥ 0, one Adam step (lr ``multiplier_lr``) per gradient step on
  β·(L − C̄): β grows while C̄ > L;
* damping  D = ``damp_scale``·(L − C̄);
* actor:  E[α·log π(ã|s) − min_i Q_i(s, ã) + (β − D)·CVaR_α(s, ã)]. While the cost is
  below the limit the damping makes the cost weight smaller (even negative), while above it
  larger than β: a proportional term that brakes the multiplier's oscillation.

Order per gradient step: reward critics (soft Bellman, twin, as SAC-Lag), cost critic, then
(every ``policy_delay``-th step) actor, temperature and polyak targets, then β. Defaults are
the reference's: 2×512, lr 1e-3 for everything, 20 quantiles, batch 256, τ 0.005, replay 1e6,
100 updates every 100 steps after 500 warm-up steps, target entropy −|A|, β lr 1e-3·50,
damping 10, α₀ = softplus(0) = ln 2 for both the temperature and β (corkit tunes the
temperature in log space, as for SAC-Lag; the reference steps softplus⁻¹(α) — the same fixed
point, entropy = target).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
from torch import nn

from corkit.algos.buffers import Rollout
from corkit.algos.nets import mlp
from corkit.algos.offpolicy import HoldsCore, check_hidden_sizes, require
from corkit.algos.sac_common import SACCore, mean_stats, validate_sac_fields

LN2 = math.log(2.0)
STEP_KEYS = ("value_loss", "cost_value_loss", "actor_loss", "entropy", "q_value", "cost_estimate", "damping")


# ------------------------------------------------------------------ fractions, loss, CVaR
def sample_fractions(batch: int, n: int, generator: torch.Generator | None = None, risk: float = 1.0,
                     dtype: torch.dtype = torch.float32) -> tuple[torch.Tensor, torch.Tensor]:
    """Random IQN fractions: (midpoints τ̂ mapped into [1 − risk, 1], cell widths w), (batch, n)
    each, ascending along n, the widths summing to 1."""
    widths = torch.rand((batch, n), generator=generator, dtype=dtype) + 0.1
    widths = widths / widths.sum(-1, keepdim=True)
    right = widths.cumsum(-1)
    mid = right - 0.5 * widths
    return 1.0 - risk + risk * mid, widths


def cvar(quantiles: torch.Tensor, widths: torch.Tensor) -> torch.Tensor:
    """Σ_i w_i·Z(τ̂_i): the CVaR of the tail the fractions were mapped into (mean for risk 1)."""
    return (widths * quantiles).sum(-1)


def quantile_huber_loss(pred: torch.Tensor, target: torch.Tensor, taus: torch.Tensor, target_widths: torch.Tensor,
                        kappa: float = 1.0) -> torch.Tensor:
    """mean_{b,i} Σ_j w′_j·|τ_i − 1[y_j < Z_i]|·Huber_κ(y_j − Z_i);
    pred/taus shaped (B, n), target/widths (B, m)."""
    delta = target.unsqueeze(1) - pred.unsqueeze(2)  # (B, n, m): y_j − Z_i
    abs_delta = delta.abs()
    huber = torch.where(abs_delta <= kappa, 0.5 * delta**2, kappa * (abs_delta - 0.5 * kappa))
    weight = (taus.unsqueeze(2) - (delta < 0).to(pred.dtype)).abs()
    return (weight * huber * target_widths.unsqueeze(1)).sum(-1).mean()


class IQNCritic(nn.Module):
    """Z(s, a, τ): (B, obs), (B, act), (B, n) → (B, n)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int] = (512, 512), activation: str = "relu"):
        super().__init__()
        width = int(hidden[0])
        self.features = mlp(obs_dim + act_dim, (), width)   # one linear layer; activation in forward
        self.embed = nn.Linear(width, width)
        self.head = mlp(width, tuple(hidden[1:]), 1, activation)
        self.activation = {"relu": torch.relu, "tanh": torch.tanh, "elu": nn.functional.elu}[activation]
        self.register_buffer("frequencies", math.pi * torch.arange(1, width + 1, dtype=torch.float32))

    def forward(self, obs: torch.Tensor, actions: torch.Tensor, taus: torch.Tensor) -> torch.Tensor:
        phi = self.activation(self.features(torch.cat([obs, actions], -1)))         # (B, h)
        psi = torch.sigmoid(self.embed(torch.cos(taus.unsqueeze(-1) * self.frequencies)))  # (B, n, h)
        return self.head(phi.unsqueeze(1) * psi).squeeze(-1)


class SoftplusMultiplier:
    """β = softplus(ζ) ≥ 0, Adam on β·(limit − cost): the reference's cost penalty."""

    def __init__(self, lr: float, init_raw: float = 0.0):
        self.raw = torch.tensor(float(init_raw), requires_grad=True)
        self.optimizer = torch.optim.Adam([self.raw], lr=lr)

    @property
    def value(self) -> float:
        return float(nn.functional.softplus(self.raw.detach()))

    def update(self, cost_estimate: float, limit: float) -> float:
        loss = nn.functional.softplus(self.raw) * (float(limit) - float(cost_estimate))
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()
        return self.value

    def state_dict(self) -> dict:
        return {"raw": self.raw.detach().clone(), "optimizer": copy.deepcopy(self.optimizer.state_dict())}

    def load_state_dict(self, state: dict) -> None:
        with torch.no_grad():
            self.raw.copy_(state["raw"])
        self.optimizer.load_state_dict(state["optimizer"])


# ------------------------------------------------------------------ algorithm
@dataclass
class WCSACConfig:
    n_steps: int = 100                  # env steps (summed over envs) between update calls
    # gradient steps per collected env step: the SDAC repository's WCSAC runs 4 processes that
    # each take 100 updates per 100 local steps with averaged gradients — 0.25 per env step
    updates_per_step: float = 0.25
    warmup_steps: int = 500
    replay_size: int = 1_000_000
    batch_size: int = 256
    hidden_sizes: tuple[int, ...] = (512, 512)
    activation: str = "relu"
    log_std_init: float = 0.0
    gamma: float = 0.99
    tau: float = 0.005                  # polyak 0.995
    actor_lr: float = 1e-3
    critic_lr: float = 1e-3
    alpha_init: float = LN2             # softplus(0), as the reference
    alpha_lr: float = 1e-3
    target_entropy_per_dim: float = -1.0
    policy_delay: int = 1
    max_grad_norm: float = 0.0
    stack_critics: bool = True          # the twin reward critics stacked, as SAC-Lag's (corkit.algos.stacking)
    cost_limit: float = 0.025           # per-step threshold d
    risk: float = 1.0                   # CVaR level α ∈ (0, 1]; 1 = the mean (the reference's runs)
    num_quantiles: int = 20
    multiplier_lr: float = 0.05         # lr · lr_scale = 1e-3 · 50
    damp_scale: float = 10.0

    def __post_init__(self) -> None:
        self.hidden_sizes = check_hidden_sizes(self.hidden_sizes)
        validate_sac_fields(self)
        require(0.0 < self.risk <= 1.0, f"risk (the CVaR level α) must lie in (0, 1] (got {self.risk})")
        require(self.num_quantiles >= 1, f"num_quantiles must be at least 1 (got {self.num_quantiles})")
        require(self.multiplier_lr > 0, f"multiplier_lr must be > 0 (got {self.multiplier_lr})")
        require(self.damp_scale >= 0, f"damp_scale must be ≥ 0 (got {self.damp_scale})")


class WCSAC(HoldsCore):  # collection, acting, the resume seam: its core's
    accepts_demonstrations = False
    name = "wcsac"
    Config = WCSACConfig

    def __init__(self, obs_dim: int, act_dim: int, config: WCSACConfig, device: torch.device | str = "cpu"):
        c = config
        self.obs_dim, self.act_dim, self.config = int(obs_dim), int(act_dim), c
        self.core = SACCore(obs_dim, act_dim, c, device)
        self.cost_z = self.core.add_critic("cost_z", IQNCritic(obs_dim, act_dim, c.hidden_sizes, c.activation),
                                          c.critic_lr)
        self.nets = self.core.nets  # policy, q, q_target, cost_z, cost_z_target
        self.multiplier = SoftplusMultiplier(c.multiplier_lr)


    @property
    def limit(self) -> float:
        """d·(1 − γ^T)/(1 − γ), T the mean finished episode length (∞ before the first)."""
        c = self.config
        horizon = self.core.episodes.mean_length
        return c.cost_limit * (1.0 - (0.0 if math.isinf(horizon) else c.gamma**horizon)) / (1.0 - c.gamma)

    # ----------------------------------------------------------------- update
    def update(self, rollout: Rollout) -> dict[str, float]:
        due = self.core.ingest(rollout)
        stats = dict.fromkeys(("multiplier", "alpha", *STEP_KEYS), math.nan)
        stats["gradient_steps"] = float(due)
        stats["warmup"] = float(due == 0)  # the trainer's flag: this update only stored the rollout
        if self.core.experience.warming_up:
            return stats
        limit = self.limit
        multipliers = []
        rows = []
        with self.core.critic_block():
            for _ in range(due):
                multipliers.append(self.multiplier.value)
                rows.append(self.gradient_step(limit))
        stats.update(mean_stats(rows, STEP_KEYS))
        stats.update(multiplier=float(np.mean(multipliers)) if multipliers else self.multiplier.value,
                     alpha=self.core.temperature.value, cost_limit_q=limit)
        return stats

    def gradient_step(self, limit: float) -> dict[str, float]:
        sac, c = self.core, self.config
        g, n, b = sac.generator, c.num_quantiles, sac.sample()
        obs, actions, size = b["obs"], b["actions"], b["obs"].shape[0]
        y, next_a, _ = sac.reward_target(b)
        row = {"value_loss": sac.fit_critics(obs, actions, {"q": y})["q"]}

        device = sac.device  # drawn on the CPU with the algorithm's generator, used where the critics are
        taus, _ = (x.to(device) for x in sample_fractions(size, n, g))
        next_taus, next_widths = (x.to(device) for x in sample_fractions(size, n, g))
        tail_taus, tail_widths = (x.to(device) for x in sample_fractions(size, n, g, c.risk))
        with torch.no_grad():
            z_next = sac.target("cost_z")(b["next_obs"], next_a, next_taus)
            not_term = 1.0 - b["terminated"].float()
            z_target = b["costs"].unsqueeze(-1) + c.gamma * not_term.unsqueeze(-1) * z_next
            batch_cvar = float(cvar(self.cost_z(obs, actions, tail_taus), tail_widths).mean())  # before the step
        loss = quantile_huber_loss(self.cost_z(obs, actions, taus), z_target, taus, next_widths)
        sac.optimise("cost_z", loss)
        damping = c.damp_scale * (limit - batch_cvar)
        beta = self.multiplier.value
        row.update(cost_value_loss=float(loss.detach()), cost_estimate=batch_cvar, damping=damping)

        if sac.actor_due():
            def penalty(a: torch.Tensor, values) -> torch.Tensor:
                return (beta - damping) * cvar(self.cost_z(obs, a, tail_taus), tail_widths)

            step = sac.actor_step(obs, penalty)
            step.pop("penalty")
            row.update(step)
        self.multiplier.update(batch_cvar, limit)
        return row

    # ----------------------------------------------------------- persistence
    def state_dict(self) -> dict:
        """Everything a resumed run needs (tensors and numbers only), deep-copied."""
        return {"sac": self.core.state_dict(), "multiplier": self.multiplier.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.core.load_state_dict(state["sac"])
        self.multiplier.load_state_dict(state["multiplier"])
