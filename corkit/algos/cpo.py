"""CPO (Achiam et al. 2017), in the form the SDAC/OffTRC code runs it on-policy.

The constraint is on the discounted cost J_C ≤ d/(1−γ), estimated from the stationary
distribution of the rollout: J_C ≈ mean(c)/(1−γ) + mean(ratio · Â_C)/(1−γ), with Â_C the
centred cost GAE. One closed-form step per iteration (feasible / infeasible / recovery cases,
:mod:`corkit.algos.trust_region`), then the reward and cost critics are refitted.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from corkit.algos.base import OnPolicyAlgorithm, TrustRegionConfig, standardize
from corkit.algos.buffers import Rollout


@dataclass
class CPOConfig(TrustRegionConfig):
    # Starting std e^−0.3 ≈ 0.74, the references' (issue 26, docs/base-defaults.md: at 64×64 and
    # 1 M steps, 3 seeds, eval reward 5.08 [3.44, 6.72] against 2.71 at −1.0; not shown worse).
    log_std_init: float = -0.3


class CPO(OnPolicyAlgorithm):
    name = "cpo"
    Config = CPOConfig

    def __init__(self, obs_dim: int, act_dim: int, config: CPOConfig, device: torch.device | str = "cpu"):
        super().__init__(obs_dim, act_dim, config, device)
        self.cost_value = self.add_critic("cost_value")

    def update(self, batch: Rollout) -> dict[str, float]:
        gamma = self.config.gamma
        data = self.tensors(batch)
        adv, targets = self.advantages(self.value, batch.rewards, data, batch)
        cost_adv, cost_targets = self.advantages(self.cost_value, batch.costs, data, batch)
        cost_adv_t = self.tensor(cost_adv - cost_adv.mean())
        cost_mean = float(batch.costs.mean()) / (1.0 - gamma)

        def cost_surrogate(ratio: torch.Tensor) -> torch.Tensor:
            return cost_mean + (ratio * cost_adv_t).mean() / (1.0 - gamma)

        stats = self.trust_region_step(data["obs"], data["actions"],
                                       self.tensor(standardize(adv)), cost_surrogate)
        stats["multiplier"] = stats["nu"]
        stats["cost_estimate"] = cost_mean
        losses = self.fit_critics(data["obs"], {"value": targets, "cost_value": cost_targets})
        stats.update({f"{name}_loss": loss for name, loss in losses.items()})
        self.finish_update(batch)
        return stats
