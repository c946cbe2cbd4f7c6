"""SAC-Lagrangian: soft actor-critic with a cost critic and a Lagrange multiplier on the
episode cost (OmniSafe's SACLag, FSRL's SAC-Lag with its PID multiplier).

Problem: maximise E[Σ γᵗ (r_t + α·H_t)] subject to E[episode cost] ≤ d·T (per-step threshold
d, episode length T). Its Lagrangian relaxation max_π min_{λ≥0} J_R(π) − λ·(J_C(π) − d·T)
is solved by alternating:

* **Critics** (every gradient step): twin reward critics Q₁, Q₂ on the soft Bellman target
  r + γ(1 − term)(min_i Q̄_i(s′, a′) − α·log π(a′|s′)), a′ ~ π(·|s′); one cost critic Q_c on
  c + γ(1 − term)·Q̄_c(s′, a′) (no entropy term). Loss ½·MSE each, Adam.
* **Actor** (every ``policy_delay``-th gradient step, with the temperature and the polyak
  update of the targets, as OmniSafe): with ã = tanh(μ + σε) reparameterised,

      L_π = E[ α·log π(ã|s) − min_i Q_i(s, ã) + λ·Q_c(s, ã) ] / (1 + λ).

  Dividing by 1 + λ (Stooke et al. 2020's rescaling, as OmniSafe and FSRL) keeps the size of
  the actor gradient bounded when λ is large: reward and cost terms weigh 1/(1+λ) and
  λ/(1+λ), which sum to one. The reward side may carry an imitation term
  (:class:`corkit.algos.bc_sac.BCSAC` subtracts w·E_D[log π(a|s)] inside the bracket).
* **Temperature**: log α by Adam towards the target entropy −|A| (``target_entropy_per_dim``).
* **Multiplier** (once per ``update`` call, before the gradient steps, when at least one
  episode finished since the last step): on the mean *measured* episode cost of those
  episodes against d × their mean length (= d·T for fixed-length episodes). Episode sums are
  accumulated from the rollouts' shaped costs and dones (per-env running sums kept in the
  state across rollouts), so with CoR the constraint is C + λc·CoR ≤ d·T as in the paper.
  ``multiplier="pid"``: :class:`~corkit.algos.pid_lagrange.PIDLagrangeMultiplier` (FSRL:
  Kp 0.05, Ki 0.0005, Kd 0.1, episode-cost units); ``"log"``: the log-space Adam
  multiplier of PPO-Lag (:class:`~corkit.algos.lagrange.LagrangeMultiplier`, lr 3e-2).
  Episodes that ended during the warm-up (random actions) are not used.

**One cost critic, not two.** Clipped double Q fixes the reward critic's overestimation
(the actor maximises over noisy Q). For a cost critic the mirrored bias is underestimation
(the actor minimises λ·Q_c), and FSRL's min over two cost critics makes it worse; the
pessimistic cure would be the max of two. It is not needed here because λ is driven by the
measured episode costs, not by Q_c: a biased Q_c only shifts where λ settles, and the
measured budget pulls λ until the real cost meets it. One critic (as OmniSafe and WCSAC)
saves a quarter of the critic compute. ``cost_critics=2`` gives the twin with the max.

Warm-up: the first ``warmup_steps`` collected steps use uniform random actions and no
gradient steps; after that every collected step earns ``updates_per_step`` gradient steps,
done in blocks of ``updates_per_step · n_steps`` at each ``update`` call. Batches of
``batch_size`` transitions are drawn uniformly from the replay (the latest ``replay_size``).

Defaults follow OmniSafe's SACLag (2×256 ReLU, batch 256, τ 0.005, replay 1e6, warm-up
10,000, critic lr 1e-3, policy delay 2) with actor lr 3e-4 and automatic α.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np
import torch

from corkit.algos.buffers import Rollout
from corkit.algos.lagrange import LagrangeMultiplier
from corkit.algos.pid_lagrange import PIDLagrangeMultiplier
from corkit.algos.sac_common import (EntropyTemperature, EpisodeCosts, Experience, QEnsemble, TanhGaussianActor,
                                     check_hidden_sizes, frozen_copy, make_generator, mean_stats, polyak_update,
                                     require, soft_bellman_target, uniform_actions)

MULTIPLIERS = ("pid", "log")
STEP_KEYS = ("value_loss", "cost_value_loss", "actor_loss", "entropy", "q_value", "cost_q_value", "bc_term")


@dataclass
class SACLagConfig:
    n_steps: int = 100                  # env steps (summed over envs) between update calls
    updates_per_step: float = 1.0       # gradient steps per collected env step
    warmup_steps: int = 10_000          # uniform random actions, no updates
    replay_size: int = 1_000_000
    batch_size: int = 256
    hidden_sizes: tuple[int, ...] = (256, 256)
    activation: str = "relu"
    gamma: float = 0.99
    tau: float = 0.005                  # polyak: θ̄ ← (1 − τ)θ̄ + τθ
    actor_lr: float = 3e-4
    critic_lr: float = 1e-3
    alpha_init: float = 1.0
    alpha_lr: float = 3e-4
    target_entropy_per_dim: float = -1.0  # target entropy = this × act_dim
    policy_delay: int = 2               # actor/temperature/target steps every k critic steps
    cost_critics: int = 1               # 1, or 2 (a twin, pessimistic max)
    max_grad_norm: float = 0.0          # 0: no clipping
    cost_limit: float = 0.025           # per-step threshold d; episode budget d·T
    multiplier: str = "pid"             # "pid" (FSRL) or "log" (log-space Adam)
    multiplier_init: float = 1.0        # log-space multiplier only (the PID one starts at 0)
    multiplier_lr: float = 3e-2         # log-space multiplier only
    pid_kp: float = 0.05
    pid_ki: float = 0.0005
    pid_kd: float = 0.1

    def __post_init__(self) -> None:
        self.hidden_sizes = check_hidden_sizes("sac-lag", self.hidden_sizes)
        validate_sac_fields(self)
        require(self.cost_critics in (1, 2), f"cost_critics must be 1 or 2 (got {self.cost_critics})")
        require(self.multiplier in MULTIPLIERS,
                f"unknown multiplier '{self.multiplier}'; known: {', '.join(MULTIPLIERS)}")
        require(self.multiplier_init > 0, f"multiplier_init must be > 0 (got {self.multiplier_init})")
        require(self.multiplier_lr > 0, f"multiplier_lr must be > 0 (got {self.multiplier_lr})")
        require(min(self.pid_kp, self.pid_ki, self.pid_kd) >= 0,
                f"PID gains must be ≥ 0 (got kp={self.pid_kp}, ki={self.pid_ki}, kd={self.pid_kd})")


def validate_sac_fields(c) -> None:
    """Range checks of the fields every SAC-family config has."""
    require(c.n_steps >= 1, f"n_steps must be at least 1 (got {c.n_steps})")
    require(c.updates_per_step > 0, f"updates_per_step must be > 0 (got {c.updates_per_step})")
    require(c.warmup_steps >= 0, f"warmup_steps must be ≥ 0 (got {c.warmup_steps})")
    require(c.batch_size >= 1, f"batch_size must be at least 1 (got {c.batch_size})")
    require(c.replay_size >= c.n_steps,
            f"replay_size must hold at least one rollout of n_steps={c.n_steps} (got {c.replay_size})")
    require(c.activation in ("relu", "tanh", "elu"), f"unknown activation '{c.activation}'; known: relu, tanh, elu")
    require(0.0 <= c.gamma < 1.0, f"gamma must lie in [0, 1) (got {c.gamma})")
    require(0.0 < c.tau <= 1.0, f"tau must lie in (0, 1] (got {c.tau})")
    for name in ("actor_lr", "critic_lr", "alpha_lr", "alpha_init"):
        require(getattr(c, name) > 0, f"{name} must be > 0 (got {getattr(c, name)})")
    require(c.policy_delay >= 1, f"policy_delay must be at least 1 (got {c.policy_delay})")
    require(c.max_grad_norm >= 0, f"max_grad_norm must be ≥ 0 (got {c.max_grad_norm})")
    require(math.isfinite(c.cost_limit) and c.cost_limit >= 0, f"cost_limit must be ≥ 0 (got {c.cost_limit})")


class SACLag:
    name = "sac-lag"
    Config = SACLagConfig

    def __init__(self, obs_dim: int, act_dim: int, config: SACLagConfig):
        c = config
        self.obs_dim, self.act_dim, self.config = int(obs_dim), int(act_dim), c
        self.generator = make_generator()
        self.actor = TanhGaussianActor(obs_dim, act_dim, c.hidden_sizes, c.activation)
        self.q = QEnsemble(obs_dim, act_dim, c.hidden_sizes, 2, c.activation)
        self.cost_q = QEnsemble(obs_dim, act_dim, c.hidden_sizes, c.cost_critics, c.activation)
        self.nets: dict[str, torch.nn.Module] = {
            "policy": self.actor, "q": self.q, "q_target": frozen_copy(self.q),
            "cost_q": self.cost_q, "cost_q_target": frozen_copy(self.cost_q)}
        self.optimizers = {"policy": torch.optim.Adam(self.actor.parameters(), lr=c.actor_lr),
                           "q": torch.optim.Adam(self.q.parameters(), lr=c.critic_lr),
                           "cost_q": torch.optim.Adam(self.cost_q.parameters(), lr=c.critic_lr)}
        self.temperature = EntropyTemperature(c.alpha_init, c.alpha_lr, c.target_entropy_per_dim * act_dim)
        self.multiplier = (PIDLagrangeMultiplier(c.pid_kp, c.pid_ki, c.pid_kd) if c.multiplier == "pid"
                           else LagrangeMultiplier(c.multiplier_init, c.multiplier_lr))
        self.experience = Experience(obs_dim, act_dim, c.replay_size, c.warmup_steps, c.updates_per_step)
        self.episodes = EpisodeCosts()

    # ----------------------------------------------------------------- acting
    @torch.no_grad()
    def explore(self, obs: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Collection actions (N, act_dim) in [−1, 1]: uniform during the warm-up, then π samples."""
        x = torch.as_tensor(np.asarray(obs, np.float32)).reshape(-1, self.obs_dim)
        if self.experience.warming_up:
            a = uniform_actions(x.shape[0], self.act_dim, self.generator)
        else:
            a, _ = self.actor.sample(x, self.generator)
        return a.numpy(), {}

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """Evaluation actions for (obs_dim,) or (N, obs_dim); stochastic ones use torch's global RNG."""
        x = torch.as_tensor(np.asarray(obs, np.float32))
        single = x.ndim == 1
        x = x.reshape(-1, self.obs_dim)
        a = self.actor.deterministic(x) if deterministic else self.actor.sample(x)[0]
        a = a.numpy()
        return a[0] if single else a

    # ----------------------------------------------------------------- update
    def update(self, rollout: Rollout) -> dict[str, float]:
        self.episodes.add(rollout)
        due = self.experience.add(rollout)
        stats = dict.fromkeys(("multiplier", "cost_estimate", "alpha", *STEP_KEYS), math.nan)
        stats["gradient_steps"] = float(due)
        if self.experience.warming_up:
            self.episodes.pop()  # random-action episodes say nothing about the policy's cost
            return stats
        finished = self.episodes.pop()
        if finished is not None:
            cost, length = finished
            self.multiplier.update(cost, self.config.cost_limit * length)
            stats["cost_estimate"] = cost
        lam = self.multiplier.value
        rows = [self.gradient_step(lam) for _ in range(due)]
        stats.update(mean_stats(rows, STEP_KEYS))
        stats.update(multiplier=lam, alpha=self.temperature.value)
        return stats

    def gradient_step(self, lam: float) -> dict[str, float]:
        c = self.config
        b = self.experience.sample(c.batch_size, self.generator)
        obs, actions, next_obs = b["obs"], b["actions"], b["next_obs"]
        alpha = self.temperature.value
        with torch.no_grad():
            next_a, next_logp = self.actor.sample(next_obs, self.generator)
            next_q = self.nets["q_target"](next_obs, next_a).min(0).values
            y = soft_bellman_target(b["rewards"], b["terminated"], next_q, next_logp, c.gamma, alpha)
            next_qc = self.nets["cost_q_target"](next_obs, next_a).max(0).values
            y_c = soft_bellman_target(b["costs"], b["terminated"], next_qc, torch.zeros_like(next_qc), c.gamma, 0.0)
        row = {"value_loss": self.regress("q", obs, actions, y),
               "cost_value_loss": self.regress("cost_q", obs, actions, y_c)}
        self.experience.gradient_steps += 1
        if self.experience.gradient_steps % c.policy_delay == 0:
            row.update(self.actor_step(obs, alpha, lam))
            polyak_update(self.nets["q_target"], self.q, c.tau)
            polyak_update(self.nets["cost_q_target"], self.cost_q, c.tau)
        return row

    def regress(self, name: str, obs: torch.Tensor, actions: torch.Tensor, target: torch.Tensor) -> float:
        """One Adam step of ensemble ``name`` on ½·MSE to ``target``; returns the loss per critic."""
        net, opt = self.nets[name], self.optimizers[name]
        pred = net(obs, actions)
        loss = 0.5 * ((pred - target) ** 2).mean(-1).sum()
        opt.zero_grad()
        loss.backward()
        if self.config.max_grad_norm > 0:
            torch.nn.utils.clip_grad_norm_(net.parameters(), self.config.max_grad_norm)
        opt.step()
        return float(loss.detach()) / pred.shape[0]

    def actor_step(self, obs: torch.Tensor, alpha: float, lam: float) -> dict[str, float]:
        self.q.requires_grad_(False)
        self.cost_q.requires_grad_(False)
        a, logp = self.actor.sample(obs, self.generator)
        q_pi = self.q(obs, a).min(0).values
        qc_pi = self.cost_q(obs, a).max(0).values
        bracket = (alpha * logp - q_pi + lam * qc_pi).mean()
        bc = self.imitation_term()
        if bc is not None:
            bracket = bracket - bc
        loss = bracket / (1.0 + lam)
        opt = self.optimizers["policy"]
        opt.zero_grad()
        loss.backward()
        if self.config.max_grad_norm > 0:
            torch.nn.utils.clip_grad_norm_(self.actor.parameters(), self.config.max_grad_norm)
        opt.step()
        self.q.requires_grad_(True)
        self.cost_q.requires_grad_(True)
        self.temperature.update(logp)
        row = {"actor_loss": float(loss.detach()), "entropy": float(-logp.detach().mean()),
               "q_value": float(q_pi.detach().mean()), "cost_q_value": float(qc_pi.detach().mean())}
        if bc is not None:
            row["bc_term"] = float(bc.detach())
        return row

    def imitation_term(self) -> torch.Tensor | None:
        """w·E_D[log π(a|s)] on a demonstration batch (BC-SAC); plain SAC-Lag has none."""
        return None

    # ----------------------------------------------------------- persistence
    def state_dict(self) -> dict:
        """Everything a resumed run needs (tensors and numbers only), deep-copied."""
        return {"nets": {k: {n: t.clone() for n, t in m.state_dict().items()} for k, m in self.nets.items()},
                "optimizers": {k: copy.deepcopy(o.state_dict()) for k, o in self.optimizers.items()},
                "temperature": self.temperature.state_dict(), "multiplier": self.multiplier.state_dict(),
                "experience": self.experience.state_dict(), "episodes": self.episodes.state_dict(),
                "generator": self.generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        missing = set(self.nets) - set(state["nets"])
        if missing:
            raise KeyError(f"state has no entry for {sorted(missing)}")
        for k, m in self.nets.items():
            m.load_state_dict(state["nets"][k])
        for k, o in self.optimizers.items():
            o.load_state_dict(state["optimizers"][k])
        self.temperature.load_state_dict(state["temperature"])
        self.multiplier.load_state_dict(state["multiplier"])
        self.experience.load_state_dict(state["experience"])
        self.episodes.load_state_dict(state["episodes"])
        self.generator.set_state(state["generator"])
