"""OffTRC — Off-Policy Trust Region CVaR (Kim & Oh 2022), as run in the SDAC repository.

TRC's constrained step on replayed data. Per update (every ``n_steps`` collected steps):

1. **Batch.** Per env the newest n_steps/N transitions and one random older window
   (batch_size in all), from the per-env replay; each transition keeps the behaviour policy
   μ that took it (its pre-tanh Gaussian: mean, log-std) and log μ(u|s).
2. **Targets** with Retrace-style truncated traces, ρ_t = min(π(u_t|s_t)/μ(u_t|s_t), 1) at each
   step's own action (the critics are state values V, V_c and the std critic σ, Var = σ²):
   value targets G, cost targets G_c and cost-variance targets H
   (:mod:`corkit.algos.distributional`); advantages A = G − V, A_c = G_c − V_c, A_Var = H − Var.
3. **Policy.** With ratio = π/π_old at the stored u and the per-sample weight ρ (= the clipped
   π_old/μ):

       objective = mean(ratio · (Aρ − mean Aρ) / std Aρ)        (+ w·mean log π(a_D|s_D))
       mean_C    = mean(c_latest)/(1 − γ) + mean(ratio · (A_cρ − mean A_cρ))/(1 − γ)
       var_C     = mean(H⁺_latest)       + mean(ratio · (A_Varρ − mean A_Varρ))/(1 − γ²)
       cost      = mean_C + σ_unit·sqrt(var_C),     σ_unit = φ(Φ⁻¹(α))/α

   where "latest" is the newest n_steps/N transitions of each env and H⁺ = max(H, 0). The
   replay was not drawn from π_old, so the trust region shrinks with the distribution shift
   K = KL(μ‖π_old) (mean over the batch): the step's KL bound ε is the largest with
   ε + sqrt(K·ε) ≤ δ (= max_kl), i.e. ε = δ − (sqrt(K·(δ + K/4)) − K/2) (:func:`shrunk_max_kl`);
   the dual and the line search both use ε.
4. **Critics.** ``value_epochs`` full-batch Adam steps each: ½(V − G)², ½(V_c − G_c)²,
   ½(σ − sqrt(H⁺))² (with ``stack_critics``, off by default here, all three as one stacked
   network a step).

The policy is the tanh-Gaussian of :mod:`corkit.algos.squashed` (the reference: a Gaussian
with a sigmoid mean in a [0, 1] box, clipped actions). Ratios and KLs of squashed Gaussians
equal those of their Gaussians in u, so the estimators are unchanged; actions never need
clipping. Its default initial std e^{−0.3} ≈ 0.74 is the reference's e^{−1} in its [0, 1]
box, mapped onto [−1, 1].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from corkit.algos.distributional import retrace_targets, retrace_variance_targets, truncated_ratios
from corkit.algos.nets import ValueNet, gaussian_kl
from corkit.algos.buffers import Rollout
from corkit.algos.offpolicy import HoldsCore, require
from corkit.algos.squashed import SquashedCore, SquashedTrustRegionConfig, gaussian_log_prob, noise, tanh_log_prob
from corkit.algos.trc import sigma_unit

_EPS = 1e-8


def shrunk_max_kl(max_kl: float, kl_behaviour: float) -> float:
    """The largest ε with ε + sqrt(K·ε) ≤ δ for K = KL(μ‖π_old) ≥ 0 (ε = δ when K = 0)."""
    k = max(float(kl_behaviour), 0.0)
    return max_kl - (math.sqrt(k * (max_kl + 0.25 * k)) - 0.5 * k)


def centred(x: torch.Tensor) -> torch.Tensor:
    return x - x.mean()


@dataclass
class OffTRCConfig(SquashedTrustRegionConfig):
    log_std_init: float = -0.3
    risk: float = 0.25             # Safe CoR's setting for OffTRC (§V-A); the OffTRC code defaults to 0.125
    trace_clip: float = 1.0        # ρ = min(π/μ, trace_clip)
    # One by one, not stacked: OffTRC's three critics fit the whole replay batch each step, where a
    # batched product is arithmetic-bound and slower (64×64, point-goal1, bench train, three
    # alternating pairs, one thread: critics 0.22–0.35 s an update one by one, 0.25–0.45 s
    # stacked); SDAC's four quantile MLPs still gain from stacking (0.58–0.66 s against 0.63–0.72)
    stack_critics: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        require(math.isfinite(self.trace_clip) and self.trace_clip > 0,
                f"trace_clip must be a finite number > 0 (got {self.trace_clip})")


class OffTRC(HoldsCore):  # collection, acting, the seam, phase times: its core's
    name = "offtrc"
    Config = OffTRCConfig
    EXTRAS = {"u": (-1,), "logp": (), "mean": (-1,), "log_std": (-1,)}
    STATS = ("kl", "entropy", "multiplier", "value_loss", "cost_value_loss", "cost_std_loss", "cost_estimate",
             "case", "line_search_beta", "cost_surrogate", "cost_std_estimate", "objective", "step_accepted",
             "kl_behaviour", "max_kl_effective", "bc_log_likelihood")

    accepts_demonstrations = True   # + w·E_D[log π(a|s)]

    def __init__(self, obs_dim: int, act_dim: int, config: OffTRCConfig, device: torch.device | str = "cpu"):
        self.obs_dim, self.act_dim, self.config = int(obs_dim), int(act_dim), config
        c = config
        self.core = SquashedCore(self.name, obs_dim, act_dim, c, self.EXTRAS, device)
        self.policy, self.normalizer = self.core.policy, self.core.normalizer
        self.nets = self.core.nets  # policy, normalizer and the critics registered below
        self.sigma_unit = sigma_unit(c.risk)
        for name in ("value", "cost_value", "cost_std"):
            net = ValueNet(obs_dim, c.hidden_sizes, c.activation, positive=name == "cost_std")
            for p in net.parameters():
                nn.init.normal_(p, 0.0, c.init_std)
            setattr(self, name, self.core.add_net(name, net, c.critic_lr))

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
    def estimates(self) -> dict[str, torch.Tensor]:
        """The flat batch with targets, advantages, truncated ratios and the latest-block means."""
        c = self.config
        out: dict[str, list[torch.Tensor]] = {}
        latest: dict[str, torch.Tensor] = {}
        for i, seg in enumerate(self.core.draw_segments()):
            n, length = seg["rewards"].shape
            flat = lambda x: x.reshape(n * length, *x.shape[2:])  # noqa: E731
            obs, next_obs = flat(seg["obs"]), flat(seg["next_obs"])
            both = torch.cat([obs, next_obs])
            v, vc, sd = (net(both).double().reshape(2, n, length) for net in (self.value, self.cost_value,
                                                                           self.cost_std))
            rho = truncated_ratios(tanh_log_prob(*self.policy(obs), flat(seg["u"])), flat(seg["logp"]),
                                   c.trace_clip).double().reshape(n, length)
            r, cost = seg["rewards"].double(), seg["costs"].double()
            fail, done = seg["terminated"], seg["dones"]
            g = retrace_targets(r, v[0], v[1], fail, done, rho, c.gamma, c.td_lambda)
            g_c = retrace_targets(cost, vc[0], vc[1], fail, done, rho, c.gamma, c.td_lambda)
            h = retrace_variance_targets(cost, vc[0], vc[1], sd[0] ** 2, sd[1] ** 2, fail, done, rho, c.gamma,
                                         c.td_lambda)
            if i == 0:  # the newest n_steps/N of each env: the moments' baseline
                latest = {"cost_mean": cost.mean() / (1 - c.gamma), "var_mean": h.clamp(min=0).mean()}
            per_step = {"obs": obs, "u": flat(seg["u"]), "mean": flat(seg["mean"]), "log_std": flat(seg["log_std"])}
            per_step.update({k: flat(x).float() for k, x in (
                ("rho", rho), ("adv", g - v[0]), ("cost_adv", g_c - vc[0]), ("var_adv", h - sd[0] ** 2),
                ("targets", g), ("cost_targets", g_c), ("var_targets", h.clamp(min=0)))})
            for k, x in per_step.items():
                out.setdefault(k, []).append(x)
        batch = {k: torch.cat(v) for k, v in out.items()}
        batch.update(latest)
        return batch

    # ----------------------------------------------------------------- update
    def learn(self) -> dict[str, float]:
        t0 = self.core.clock()
        batch = self.estimates()
        t1 = self.core.clock()
        stats = self.improve_policy(batch)
        t2 = self.core.clock()
        stats.update(self.fit_critics(batch))
        self.core.phase_s.update(targets_s=t1 - t0, policy_s=t2 - t1, critics_s=self.core.clock() - t2)
        return stats

    def fit_critics(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        """``value_epochs`` steps of ½(V − G)², ½(V_c − G_c)², ½(σ − √H⁺)² (stacked with
        ``stack_critics``); each loss before the first step, by its metrics.csv name."""
        obs = batch["obs"]
        targets = {"value": batch["targets"], "cost_value": batch["cost_targets"],
                   "cost_std": batch["var_targets"].sqrt()}

        def loss(name: str, v: torch.Tensor) -> torch.Tensor:
            return 0.5 * ((v - targets[name]) ** 2).mean()

        def stacked_loss(name: str):  # (1, B, 1) from the stack; the ValueNet's head on it
            positive = self.nets[name].positive
            return lambda out: loss(name, nn.functional.softplus(out[0, :, 0]) if positive else out[0, :, 0])

        first = self.core.fit_stacked(obs, {name: ([self.nets[name].net], stacked_loss(name)) for name in targets})
        if first is None:
            first = {name: self.core.fit(name, lambda name=name: loss(name, self.nets[name](obs))) for name in targets}
        return {"value_loss": first["value"], "cost_value_loss": first["cost_value"],
                "cost_std_loss": first["cost_std"]}

    def improve_policy(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        c = self.config
        obs, u, rho = batch["obs"], batch["u"], batch["rho"]
        with torch.no_grad():
            old_mean, old_log_std = self.policy(obs)
            old_std = old_log_std.exp()
            old_logp = gaussian_log_prob(old_mean, old_log_std, u)
            kl_behaviour = float(gaussian_kl(batch["mean"], batch["log_std"].exp(), old_mean, old_std))
        max_kl = shrunk_max_kl(c.max_kl, kl_behaviour)
        adv = batch["adv"] * rho
        adv = centred(adv) / (adv.std(unbiased=False) + _EPS)
        cost_adv, var_adv = centred(batch["cost_adv"] * rho), centred(batch["var_adv"] * rho)
        cost_mean, var_mean = float(batch["cost_mean"]), float(batch["var_mean"])
        imitation = self.core.imitation_term()

        def surrogates():
            mean, log_std = self.policy(obs)
            ratio = torch.exp(gaussian_log_prob(mean, log_std, u) - old_logp)
            objective = (ratio * adv).mean()
            if imitation is not None:
                objective = objective + imitation()
            mean_c = cost_mean + (ratio * cost_adv).mean() / (1 - c.gamma)
            var_c = var_mean + (ratio * var_adv).mean() / (1 - c.gamma**2)
            cost = mean_c + self.sigma_unit * torch.sqrt(torch.clamp(var_c, min=_EPS))
            return objective, cost, gaussian_kl(old_mean, old_std, mean, log_std.exp())

        stats = self.core.policy_step(surrogates, max_kl, max_kl, obs, old_mean, old_std)
        with torch.no_grad():
            mean, log_std = self.policy(obs)
            sample = mean + log_std.exp() * noise(mean.shape, mean, self.core.generator)
            entropy = float(-tanh_log_prob(mean, log_std, sample).mean())
            bc = float(imitation()) / self.core.demos.weight if imitation is not None else math.nan
        stats.update(entropy=entropy, cost_estimate=cost_mean, cost_std_estimate=math.sqrt(max(var_mean, 0.0)),
                     kl_behaviour=kl_behaviour, max_kl_effective=max_kl, bc_log_likelihood=bc)
        return stats
