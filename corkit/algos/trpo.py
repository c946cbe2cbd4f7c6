"""TRPO (Schulman et al. 2015): the unconstrained trust-region baseline and the paper's reward
expert on PointGoal. One natural-gradient step per iteration on the standardised reward
advantages, scaled to the KL boundary (max KL 0.001) and backtracked until the exact KL fits
and the surrogate improves; the cost is collected and logged but not optimised.
"""

from __future__ import annotations

from dataclasses import dataclass

from corkit.algos.base import OnPolicyAlgorithm, TrustRegionConfig, standardize
from corkit.algos.buffers import Rollout


@dataclass
class TRPOConfig(TrustRegionConfig):
    pass


class TRPO(OnPolicyAlgorithm):
    name = "trpo"
    Config = TRPOConfig

    def update(self, batch: Rollout) -> dict[str, float]:
        data = self.tensors(batch)
        adv, targets = self.advantages(self.value, batch.rewards, data, batch)
        stats = self.trust_region_step(data["obs"], data["actions"],
                                       self.tensor(standardize(adv)))
        stats["value_loss"] = self.fit_critics(data["obs"], {"value": targets})["value"]
        self.finish_update(batch)
        return stats
