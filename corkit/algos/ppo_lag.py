"""PPO-Lagrangian (Ray et al. 2019), following the SDAC repository's ``lppo``.

Per iteration: refit the reward and cost critics (20 full-batch epochs), then up to 20
full-batch clipped-ratio actor steps (clip 0.2, Adam 3e-5) on the combined advantage
(Â_R − λ·Â_C)/(1+λ) (both centred, scaled by the std of Â_R), stopping early once the KL from the rollout policy exceeds
``kl_stop_factor``·``target_kl``; finally one step of the log-space multiplier λ on J_C − d/(1−γ), where
J_C = mean(c)/(1−γ) is the rollout's stationary discounted-cost estimate (the same estimate
CPO and TRC constrain; the reference uses the mean cost-critic target, which lags the critic).

Two of the reference's choices were options decided by a learning check (issue 26,
``pipelines/base-defaults.toml``, docs/base-defaults.md): the early stop at KL > 1.5·target is
the default (``kl_stop_factor``; 1.0, corkit's earlier default, stops at the target), while the
reference's standardised combined advantage A_R − λA_C (``advantage_norm = "standardize"``)
raised the training cost, so the default ``"reward_scale"`` (the scale of Â_R, divided by 1 + λ)
stays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from corkit.algos.base import OnPolicyAlgorithm, OnPolicyConfig
from corkit.algos.buffers import Rollout
from corkit.algos.lagrange import LagrangeMultiplier
from corkit.algos.nets import PolicyChange


@dataclass
class PPOLagConfig(OnPolicyConfig):
    n_steps: int = 5000
    actor_lr: float = 3e-5
    critic_lr: float = 3e-4
    epochs: int = 20          # actor steps per iteration (full batch, as the reference)
    value_epochs: int = 20
    clip_ratio: float = 0.2
    target_kl: float = 0.01
    # Stop the actor epochs at KL > factor·target_kl: the reference's 1.5 (issue 26,
    # docs/base-defaults.md: at actor lr 3e-4, where the stop binds, 3 seeds against 1.0: eval
    # reward +0.26, eval cost −9.9, within noise). At the default lr 3e-5 the KL stays under the
    # target (≤ 0.008 in the claim table's runs), so neither value ever stops it there.
    kl_stop_factor: float = 1.5
    # "standardize" is the reference's (A − mean)/std of A_R − λA_C. corkit's scaling stays the
    # default: over 5 seeds (64×64, 1 M steps, docs/base-defaults.md) the reference's raised the
    # training cost by half (+5.6 [1.7, 9.4] an episode) at the same reward (−0.24 [−1.26, 0.79]).
    advantage_norm: str = "reward_scale"
    max_grad_norm: float = 1.0
    multiplier_init: float = 1.0
    multiplier_lr: float = 3e-2

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.advantage_norm not in ADVANTAGE_NORMS:
            raise ValueError(f"unknown advantage_norm '{self.advantage_norm}'; known: {', '.join(ADVANTAGE_NORMS)}")
        if not self.kl_stop_factor > 0:
            raise ValueError(f"kl_stop_factor must be > 0 (got {self.kl_stop_factor})")


ADVANTAGE_NORMS = ("reward_scale", "standardize")


def combine_advantages(adv: np.ndarray, cost_adv: np.ndarray, lam: float, mode: str = "reward_scale") -> np.ndarray:
    """The actor's advantage from the reward and cost advantages at multiplier λ.

    ``reward_scale``: both centred and divided by the reward advantages' std (one common scale
    keeps λ's meaning as the price of cost in reward units), the combination divided by 1 + λ,
    not re-standardised, so its size shrinks where reward and cost pull in opposite directions
    with equal force instead of always taking a full step. ``standardize`` (the reference's
    lppo): A_R − λ·A_C, centred and divided by its own std."""
    if mode == "standardize":
        raw = adv - lam * cost_adv
        return (raw - raw.mean()) / (raw.std() + 1e-8)
    scale = adv.std() + 1e-8
    return ((adv - adv.mean()) - lam * (cost_adv - cost_adv.mean())) / (scale * (1.0 + lam))


class PPOLag(OnPolicyAlgorithm):
    name = "ppo-lag"
    Config = PPOLagConfig

    def __init__(self, obs_dim: int, act_dim: int, config: PPOLagConfig, device: torch.device | str = "cpu"):
        super().__init__(obs_dim, act_dim, config, device)
        self.cost_value = self.add_critic("cost_value")
        self.optimizers["policy"] = torch.optim.Adam(self.policy.parameters(), lr=config.actor_lr)
        self.multiplier = LagrangeMultiplier(config.multiplier_init, config.multiplier_lr)

    def update(self, batch: Rollout) -> dict[str, float]:
        c: PPOLagConfig = self.config
        data = self.tensors(batch)
        obs, actions = data["obs"], data["actions"]
        adv, targets = self.advantages(self.value, batch.rewards, data, batch)
        cost_adv, cost_targets = self.advantages(self.cost_value, batch.costs, data, batch)
        losses = self.fit_critics(obs, {"value": targets, "cost_value": cost_targets})

        lam = self.multiplier.value
        combined = self.tensor(combine_advantages(adv, cost_adv, lam, c.advantage_norm))
        change = PolicyChange(self.policy, obs, actions)
        opt = self.optimizers["policy"]
        actor_steps = 0
        for _ in range(c.epochs):
            ratio, kl_now = change()
            if float(kl_now.detach()) > c.kl_stop_factor * c.target_kl:
                break
            clipped = ratio.clamp(1.0 - c.clip_ratio, 1.0 + c.clip_ratio)
            loss = -torch.minimum(ratio * combined, clipped * combined).mean()
            opt.zero_grad()
            loss.backward()
            if c.max_grad_norm > 0:
                torch.nn.utils.clip_grad_norm_(self.policy.parameters(), c.max_grad_norm)
            opt.step()
            actor_steps += 1
        kl, entropy = change.kl_and_entropy()

        cost_estimate = float(batch.costs.mean()) / (1.0 - c.gamma)
        new_lam = self.multiplier.update(cost_estimate, c.limit)
        self.finish_update(batch)
        return {"kl": kl, "entropy": entropy, "value_loss": losses["value"], "cost_value_loss": losses["cost_value"],
                "multiplier": new_lam, "multiplier_used": lam, "cost_estimate": cost_estimate,
                "actor_steps": float(actor_steps), "actor_loss": float(loss.detach()) if actor_steps else float("nan")}

    def extra_state(self) -> dict:
        return {"multiplier": self.multiplier.state_dict()}

    def load_extra_state(self, state: dict) -> None:
        self.multiplier.load_state_dict(state["multiplier"])
