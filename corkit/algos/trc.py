"""TRC — Trust Region CVaR (Kim & Oh 2022), the paper's safe expert.

The constraint is on CVaR_α of the discounted cost sum under a Gaussian approximation:
CVaR_α ≈ mean + σ_unit·std with σ_unit = φ(Φ⁻¹(α))/α (α = 1 gives σ_unit = 0, i.e. CPO). Both
moments are estimated from the stationary distribution of the rollout:

* mean ≈ mean(c)/(1−γ) + mean(ratio · Â_C)/(1−γ),
* var  ≈ mean(Var targets) + mean(ratio · Â_Var)/(1−γ²),

where Â_Var comes from :func:`corkit.algos.buffers.variance_gae` ((γλ)² traces) and the
variance critic is a softplus std network (Var = std²) fitted to sqrt(Var targets). The step
is CPO's closed form on this surrogate, with line search ×0.8 under max KL.

Known behaviour, kept as in the reference code: the variance targets are clipped at 0. While
the cost critic is still inaccurate, many raw targets are negative and the clipping biases the
variance upwards. On point-goal1 after 0.6–1 M steps (64×64 nets), 56–61 % of the targets of a
20-episode batch were clipped, and σ_unit·std alone was 2–3× the limit. So TRC stays in its
recovery case for most of a 1 M-step run (``benchmarks/learning_check.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import NormalDist

import torch

from corkit.algos.base import OnPolicyAlgorithm, TrustRegionConfig, standardize
from corkit.algos.buffers import Rollout, variance_gae


def sigma_unit(alpha: float) -> float:
    """φ(Φ⁻¹(α))/α: the CVaR_α of a standard normal, in standard deviations above the mean."""
    if not 0.0 < alpha <= 1.0:
        raise ValueError(f"CVaR risk level α must lie in (0, 1], got {alpha}")
    if alpha == 1.0:
        return 0.0
    n = NormalDist()
    return n.pdf(n.inv_cdf(alpha)) / alpha


@dataclass
class TRCConfig(TrustRegionConfig):
    risk: float = 0.125  # α, the CVaR level (TRC code default); --risk on the CLI
    # Starting std e^−0.3 ≈ 0.74 on the [−1, 1] box, as the TRC/OffTRC references start (issue 26,
    # docs/base-defaults.md: at 64×64 and 1 M steps, 3 seeds, eval reward 4.95 against 2.75 at
    # −1.0 and training cost 46.6 against 58.0, within noise; not shown worse, so the reference's).
    # Runs written before keep the −1.0 their config.toml records.
    log_std_init: float = -0.3


class TRC(OnPolicyAlgorithm):
    name = "trc"
    Config = TRCConfig

    def __init__(self, obs_dim: int, act_dim: int, config: TRCConfig, device: torch.device | str = "cpu"):
        super().__init__(obs_dim, act_dim, config, device)
        self.sigma_unit = sigma_unit(config.risk)
        self.cost_value = self.add_critic("cost_value")
        self.cost_std = self.add_critic("cost_std", positive=True)

    def update(self, batch: Rollout) -> dict[str, float]:
        gamma = self.config.gamma
        data = self.tensors(batch)
        adv, targets = self.advantages(self.value, batch.rewards, data, batch)
        cost_adv, cost_targets = self.advantages(self.cost_value, batch.costs, data, batch)
        vc, nvc = self.values(self.cost_value, data["obs"], data["next_obs"], batch.costs.shape)
        sd, nsd = self.values(self.cost_std, data["obs"], data["next_obs"], batch.costs.shape)
        var_adv, var_targets = variance_gae(batch.costs, vc, nvc, sd**2, nsd**2, batch.terminated,
                                            batch.dones, gamma, self.config.gae_lambda)
        var_adv, var_targets = var_adv.reshape(-1), var_targets.reshape(-1)

        cost_adv_t = self.tensor(cost_adv - cost_adv.mean())
        var_adv_t = self.tensor(var_adv - var_adv.mean())
        cost_mean = float(batch.costs.mean()) / (1.0 - gamma)
        var_mean = float(var_targets.mean())

        def cost_surrogate(ratio: torch.Tensor) -> torch.Tensor:
            mean = cost_mean + (ratio * cost_adv_t).mean() / (1.0 - gamma)
            var = var_mean + (ratio * var_adv_t).mean() / (1.0 - gamma**2)
            return mean + self.sigma_unit * torch.sqrt(torch.clamp(var, min=1e-8))

        stats = self.trust_region_step(data["obs"], data["actions"],
                                       self.tensor(standardize(adv)), cost_surrogate)
        stats["multiplier"] = stats["nu"]
        stats["cost_estimate"] = cost_mean
        stats["cost_std_estimate"] = math.sqrt(max(var_mean, 0.0))
        losses = self.fit_critics(data["obs"], {"value": targets, "cost_value": cost_targets,
                                                "cost_std": var_targets**0.5})
        stats.update({f"{name}_loss": loss for name, loss in losses.items()})
        self.finish_update(batch)
        return stats
