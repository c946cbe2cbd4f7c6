"""SDAC — Safe Distributional Actor-Critic (Kim, Lee & Oh, NeurIPS 2023), the paper's base learner.

Per update (every ``n_steps`` collected steps, after ``warmup_steps`` of random actions):

1. **Batch.** Per env the newest n_steps/N transitions and one random contiguous window,
   batch_size (10,000) in all, from the per-env replay.
2. **Targets** (no gradients). For every segment, ρ_t = min(π(u_t|s_t)/μ(u_t|s_t), c̄) with the
   current policy π and the stored behaviour log-probability; next-state quantiles of both
   critics at a′ ~ π(s′) (K·M = 50 values, sorted); the distributional TD(λ) target projected
   to N = 50 quantiles (:func:`corkit.algos.distributional.distributional_lambda_targets`),
   for the reward and the cost critic in one batched backward pass.
3. **Critics.** ``value_epochs`` (20) full-batch Adam steps of each quantile critic
   (2 × 25 quantiles over (s, a), no target networks) on the pinball loss; with
   ``stack_critics`` the four MLPs of both critics take each step as one stacked network
   (:meth:`corkit.algos.squashed.SquashedCore.fit_stacked`), each with its own loss, clipping
   and Adam.
4. **Policy.** A tanh-Gaussian, moved by one closed-form trust-region step with a fixed
   reparameterisation noise ε (drawn once per update, kept through the line search):

       objective = [mean Q_r(s, tanh(μ + εσ)) + α·H − γ·mean Q_r(s, tanh(μ_old + εσ_old))]/(1 − γ)
                   (+ w·mean log π(a_D|s_D) with demonstrations)
       cost      = [CVaR(π) − γ·CVaR(π_old)]/(1 − γ),   CVaR = m + σ_unit·sqrt(E[Z²] − m²)

   where the moments m, E[Z²] pool the cost critics' quantiles over states, critics and
   quantiles at the reparameterised action, σ_unit = φ(Φ⁻¹(α))/α (0 at the paper's α = 1, when
   the surrogate is the mean), H = −mean log π(tanh u|s) at u = μ + εσ. Both surrogates equal
   the π_old values at θ_old, so the constraint is cost ≤ d/(1 − γ) and its slack
   c = CVaR(π_old) − d/(1 − γ). The line search accepts KL ≤ ``kl_tolerance``·max_kl (1.5).

The reward expectation over quantiles is their mean. Differences from the reference: an
episode end weighs its one-step target as a segment end does (see
:mod:`corkit.algos.distributional`); the line search gives up after ``max_backtracks``
(15) trials instead of looping until it accepts; adaptive entropy is not implemented
(``entropy_coef`` is a fixed α, 0 as on Safety Gym).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from corkit.algos.buffers import Rollout
from corkit.algos.distributional import (PinballLoss, QuantileCritics, distributional_lambda_targets,
                                         truncated_ratios)
from corkit.algos.nets import gaussian_kl
from corkit.algos.offpolicy import HoldsCore, require
from corkit.algos.squashed import SquashedCore, SquashedTrustRegionConfig, noise, tanh_log_prob
from corkit.algos.trc import sigma_unit

_EPS = 1e-8


def cvar_surrogate(quantiles: torch.Tensor, sigma: float) -> torch.Tensor:
    """m + σ_unit·sqrt(E[Z²] − m²) with moments pooled over every value of ``quantiles``."""
    m = quantiles.mean()
    if sigma == 0.0:
        return m
    return m + sigma * torch.sqrt(torch.clamp((quantiles**2).mean() - m**2, min=_EPS))


@dataclass
class SDACConfig(SquashedTrustRegionConfig):
    warmup_steps: int = 10_000
    n_critics: int = 2
    n_quantiles: int = 25
    n_target_quantiles: int = 50
    trace_clip: float = 100.0       # c̄ of ρ = min(π/μ, c̄)
    kl_tolerance: float = 1.5       # line search accepts KL ≤ kl_tolerance · max_kl
    entropy_coef: float = 0.0       # α of the entropy bonus (fixed)
    risk: float = 1.0

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("n_critics", "n_quantiles", "n_target_quantiles"):
            require(getattr(self, name) >= 1, f"{name} must be at least 1 (got {getattr(self, name)})")
        require(math.isfinite(self.trace_clip) and self.trace_clip > 0,
                f"trace_clip must be a finite number > 0 (got {self.trace_clip})")
        require(math.isfinite(self.kl_tolerance) and self.kl_tolerance >= 1.0,
                f"kl_tolerance must be ≥ 1 (got {self.kl_tolerance})")
        require(math.isfinite(self.entropy_coef) and self.entropy_coef >= 0,
                f"entropy_coef must be a finite number ≥ 0 (got {self.entropy_coef})")


class SDAC(HoldsCore):  # collection, acting, the seam, phase times: its core's
    name = "sdac"
    Config = SDACConfig
    STATS = ("kl", "entropy", "multiplier", "value_loss", "cost_value_loss", "cost_estimate", "case",
             "line_search_beta", "cost_surrogate", "cost_std_estimate", "objective", "step_accepted",
             "bc_log_likelihood")

    EXTRAS = {"u": (-1,), "logp": ()}  # stored per step beside the transition (-1: act_dim)
    accepts_demonstrations = True   # SDAC-TRPO / SDAC-TRC: + w·E_D[log π(a|s)]

    def __init__(self, obs_dim: int, act_dim: int, config: SDACConfig, device: torch.device | str = "cpu"):
        self.obs_dim, self.act_dim, self.config = int(obs_dim), int(act_dim), config
        c = config
        self.core = SquashedCore(self.name, obs_dim, act_dim, c, self.EXTRAS, device)
        self.policy, self.normalizer = self.core.policy, self.core.normalizer
        self.nets = self.core.nets  # policy, normalizer and the critics registered below
        self.sigma_unit = sigma_unit(c.risk)

        def critics() -> QuantileCritics:
            return QuantileCritics(obs_dim, act_dim, c.hidden_sizes, c.activation, c.n_critics, c.n_quantiles,
                                   c.init_std)

        self.reward_critic = self.core.add_net("reward_critic", critics(), c.critic_lr)
        self.cost_critic = self.core.add_net("cost_critic", critics(), c.critic_lr)

    # ----------------------------------------------------------------- the contract (corkit.algos.contract)
    def set_demonstrations(self, states: np.ndarray, actions: np.ndarray, weight: float) -> None:
        self.core.set_demonstrations(states, actions, weight)

    def update(self, rollout: Rollout) -> dict[str, float]:
        return self.core.update(rollout, self.learn, self.STATS)

    def state_dict(self) -> dict:
        return self.core.state_dict()

    def load_state_dict(self, state: dict) -> None:
        self.core.load_state_dict(state)

    # ----------------------------------------------------------------- targets
    @torch.no_grad()
    def targets(self) -> dict[str, torch.Tensor]:
        """The batch, flat: normalised obs, actions, and reward/cost target quantiles (B, N).

        The networks run segment by segment (the generator's draws and every product as
        before); the λ-recursion runs once for all segments, reward and cost rows, joined
        along time with a cut at each segment's last step — the same targets to the bit
        (tests), in one loop over the longest run between cuts."""
        c = self.config
        segments = self.core.draw_segments()
        parts: dict[str, list[torch.Tensor]] = {k: [] for k in ("z_next", "rho", "dones")}
        for seg in segments:
            n, length = seg["rewards"].shape
            flat = lambda x: x.reshape(n * length, *x.shape[2:])  # noqa: E731
            obs, next_obs = flat(seg["obs"]), flat(seg["next_obs"])
            parts["rho"].append(truncated_ratios(tanh_log_prob(*self.policy(obs), flat(seg["u"])), flat(seg["logp"]),
                                                 c.trace_clip).reshape(n, length))
            next_actions = torch.tanh(self.policy.behaviour(next_obs, self.core.generator)["u"])
            parts["z_next"].append(torch.cat([critic(next_obs, next_actions).reshape(n, length, -1).sort(dim=-1).values
                                              for critic in (self.reward_critic, self.cost_critic)]))
            dones = seg["dones"].clone()
            dones[:, -1] = True  # the segment ends here
            parts["dones"].append(dones)
        joined = lambda key: torch.cat([seg[key] for seg in segments], dim=1)  # noqa: E731
        both = lambda x: torch.cat([x, x])  # noqa: E731  reward rows, then cost rows
        targets = distributional_lambda_targets(
            torch.cat([joined("rewards"), joined("costs")]), torch.cat(parts["z_next"], dim=1),
            both(joined("terminated")), both(torch.cat(parts["dones"], dim=1)), both(torch.cat(parts["rho"], dim=1)),
            c.gamma, c.td_lambda, c.n_target_quantiles)
        out: dict[str, list[torch.Tensor]] = {"obs": [], "actions": [], "reward_targets": [], "cost_targets": []}
        start = 0
        for seg in segments:  # flat, segment after segment, as the batch has always been laid out
            n, length = seg["rewards"].shape
            block = targets[:, start:start + length].reshape(2, n * length, -1)
            start += length
            out["obs"].append(seg["obs"].reshape(n * length, -1))
            out["actions"].append(seg["actions"].reshape(n * length, -1))
            out["reward_targets"].append(block[0])
            out["cost_targets"].append(block[1])
        return {k: torch.cat(v) for k, v in out.items()}

    # ----------------------------------------------------------------- update
    def learn(self) -> dict[str, float]:
        c = self.config
        t0 = self.core.clock()
        batch = self.targets()
        t1 = self.core.clock()
        obs, actions = batch["obs"], batch["actions"]
        value_loss, cost_value_loss = self.fit_critics(obs, actions, batch)
        t2 = self.core.clock()
        stats = self.improve_policy(obs)
        t3 = self.core.clock()
        stats.update(value_loss=value_loss, cost_value_loss=cost_value_loss)
        self.core.phase_s.update(targets_s=t1 - t0, critics_s=t2 - t1, policy_s=t3 - t2)
        return stats

    def fit_critics(self, obs: torch.Tensor, actions: torch.Tensor, batch: dict[str, torch.Tensor]
                    ) -> tuple[float, float]:
        """``value_epochs`` pinball-loss steps of the reward and the cost critic (stacked with
        ``stack_critics``); their losses before the first."""
        c = self.config
        losses = {name: PinballLoss(batch[key], c.n_critics * c.n_quantiles, c.n_quantiles)
                  for name, key in (("reward_critic", "reward_targets"), ("cost_critic", "cost_targets"))}
        # the stack's outputs are (critic, state, quantile); the loss reads (state, critic, quantile)
        stacked = self.core.fit_stacked(torch.cat([obs, actions], dim=-1), {
            name: (list(self.nets[name].critics), lambda out, loss=loss: loss(out.transpose(0, 1)))
            for name, loss in losses.items()})
        if stacked is not None:
            return stacked["reward_critic"], stacked["cost_critic"]
        return tuple(self.core.fit(name, lambda name=name, loss=loss: loss(self.nets[name](obs, actions)))
                     for name, loss in losses.items())

    def improve_policy(self, obs: torch.Tensor) -> dict[str, float]:
        c = self.config
        gamma = c.gamma
        with torch.no_grad():
            old_mean, old_log_std = self.policy(obs)
            eps = noise(old_mean.shape, old_mean, self.core.generator)
        old_std = old_log_std.exp()
        imitation = self.core.imitation_term()
        # The π_old terms are the first evaluation's own values (same ε, same parameters), so
        # they are taken from it rather than computed by an extra pass through both critics.
        old: dict[str, torch.Tensor] = {}

        def surrogates():
            mean, log_std = self.policy(obs)
            u = mean + eps * log_std.exp()
            a = torch.tanh(u)
            reward = self.reward_critic(obs, a).mean()
            cost_z = self.cost_critic(obs, a)
            cvar = cvar_surrogate(cost_z, self.sigma_unit)
            if not old:
                old.update(reward=reward.detach(), cvar=cvar.detach(), cost_z=cost_z.detach())
            objective = reward - gamma * old["reward"]
            if c.entropy_coef > 0:
                objective = objective - c.entropy_coef * tanh_log_prob(mean, log_std, u).mean()
            objective = objective / (1 - gamma)
            if imitation is not None:
                objective = objective + imitation()
            cost = (cvar - gamma * old["cvar"]) / (1 - gamma)
            return objective, cost, gaussian_kl(old_mean, old_std, mean, log_std.exp())

        stats = self.core.policy_step(surrogates, c.max_kl, c.kl_tolerance * c.max_kl, obs, old_mean, old_std)
        with torch.no_grad():
            mean, log_std = self.policy(obs)
            entropy = float(-tanh_log_prob(mean, log_std, mean + eps * log_std.exp()).mean())
            bc = float(imitation()) / self.core.demos.weight if imitation is not None else math.nan
        z = old["cost_z"]
        m = float(z.mean())
        stats.update(entropy=entropy, cost_estimate=m,
                     cost_std_estimate=math.sqrt(max(float((z**2).mean()) - m * m, 0.0)), bc_log_likelihood=bc)
        return stats
