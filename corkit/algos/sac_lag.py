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
  ``multiplier="pid"`` (default): :class:`~corkit.algos.pid_lagrange.PIDLagrangeMultiplier`
  (FSRL: Kp 0.05, Ki 0.0005, Kd 0.1, episode-cost units); ``"log"``: the log-space Adam
  multiplier of PPO-Lag (:class:`~corkit.algos.lagrange.LagrangeMultiplier`, lr 3e-2). Why the
  PID form is the default: stepped once per finished episode, the log-space Adam lags and
  overshoots — with episode cost 23 (under 25) λ still rose, and after the cost fell from 60 to
  10 it kept rising for ≈ 40 k steps (``test_the_pid_multiplier_answers_a_falling_cost_at_once_
  where_log_adam_keeps_rising``), while the PID form's proportional term answers the first
  measurement after a change. On the toy CMDP (40k steps, 2 seeds) the log form met the budget
  more closely (cost 0.237 per step against d = 0.25) than PID with FSRL's gains (0.43–0.45),
  whose integral gain is small at that episode scale; which keeps the budget better on
  point-goal1 is measured by the off-policy learning checks (issue 25).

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
from corkit.algos.offpolicy import check_hidden_sizes, require
from corkit.algos.sac_common import QEnsemble, SACCore, mean_stats, soft_bellman_target, validate_sac_fields

MULTIPLIERS = ("log", "pid")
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
    log_std_init: float = 0.0           # the first policy: u ~ N(0, 1) whatever the state
    gamma: float = 0.99
    tau: float = 0.005                  # polyak: θ̄ ← (1 − τ)θ̄ + τθ
    actor_lr: float = 3e-4
    critic_lr: float = 1e-3
    # α starts small, as FSRL's SAC-Lag (0.005, lr 3e-4; OmniSafe fixes 1e-5 on PointGoal1): Safety
    # Gym pays 0.01–0.03 a step, so α = 1 made the entropy bonus dominate — after 20 k steps α was
    # still 0.22 and the policy near-uniform (entropy 1.325 of ln 4 = 1.386).
    alpha_init: float = 0.005
    alpha_lr: float = 3e-4
    target_entropy_per_dim: float = -1.0  # target entropy = this × act_dim
    policy_delay: int = 2               # actor/temperature/target steps every k critic steps
    cost_critics: int = 1               # 1, or 2 (a twin, pessimistic max)
    max_grad_norm: float = 0.0          # 0: no clipping
    # the twin reward critics, the cost critics and their targets as one stacked network per
    # update (corkit.algos.stacking): the same steps, ≈ a third fewer ops a step; runs written
    # before it resume without (the last digits differ from the first step on)
    stack_critics: bool = True
    cost_limit: float = 0.025           # per-step threshold d; episode budget d·T
    # "pid" (FSRL's PID Lagrangian, the default) or "log" (log-space Adam). The log-space Adam,
    # stepped once per finished episode, lagged and overshot: with episode cost 23 (under 25)
    # λ still rose, and after the cost fell from 60 to 10 it kept rising for ≈ 40 k steps. The PID
    # form's proportional term answers the first measurement after a change.
    multiplier: str = "pid"
    multiplier_init: float = 1.0        # log-space multiplier only (the PID one starts at 0)
    multiplier_lr: float = 3e-2         # log-space multiplier only
    pid_kp: float = 0.05
    pid_ki: float = 0.0005
    pid_kd: float = 0.1

    def __post_init__(self) -> None:
        self.hidden_sizes = check_hidden_sizes(self.hidden_sizes)
        validate_sac_fields(self)
        require(self.cost_critics in (1, 2), f"cost_critics must be 1 or 2 (got {self.cost_critics})")
        require(self.multiplier in MULTIPLIERS,
                f"unknown multiplier '{self.multiplier}'; known: {', '.join(MULTIPLIERS)}")
        require(self.multiplier_init > 0, f"multiplier_init must be > 0 (got {self.multiplier_init})")
        require(self.multiplier_lr > 0, f"multiplier_lr must be > 0 (got {self.multiplier_lr})")
        require(min(self.pid_kp, self.pid_ki, self.pid_kd) >= 0,
                f"PID gains must be ≥ 0 (got kp={self.pid_kp}, ki={self.pid_ki}, kd={self.pid_kd})")


class SACLag:
    accepts_demonstrations = False
    name = "sac-lag"
    Config = SACLagConfig

    def __init__(self, obs_dim: int, act_dim: int, config: SACLagConfig, device: torch.device | str = "cpu"):
        c = config
        self.obs_dim, self.act_dim, self.config = int(obs_dim), int(act_dim), c
        self.core = SACCore(obs_dim, act_dim, c, device)
        self.cost_q = self.core.add_critic(
            "cost_q", QEnsemble(obs_dim, act_dim, c.hidden_sizes, c.cost_critics, c.activation), c.critic_lr)
        self.nets = self.core.nets  # policy, q, q_target, cost_q, cost_q_target
        self.multiplier = (PIDLagrangeMultiplier(c.pid_kp, c.pid_ki, c.pid_kd) if c.multiplier == "pid"
                           else LagrangeMultiplier(c.multiplier_init, c.multiplier_lr))


    # ----------------------------------------------------------------- the contract (corkit.algos.contract)
    # Written out, not taken from offpolicy.HoldsCore: BC-SAC extends this class, and a mixin
    # below it would make that two levels of inheritance.
    def rollout_policy(self):
        return self.core.rollout_policy()

    def take_phase_seconds(self, update_s: float) -> dict[str, float]:
        return self.core.take_phase_seconds()

    def restart_episodes(self) -> None:
        self.core.restart_episodes()

    def explore(self, obs: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        return self.core.explore(obs)

    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        return self.core.act(obs, deterministic)

    # ----------------------------------------------------------------- update
    def update(self, rollout: Rollout) -> dict[str, float]:
        due = self.core.ingest(rollout)
        stats = dict.fromkeys(("multiplier", "cost_estimate", "alpha", *STEP_KEYS), math.nan)
        stats["gradient_steps"] = float(due)
        stats["warmup"] = float(due == 0)  # the trainer's flag: this update only stored the rollout
        if self.core.experience.warming_up:
            return stats
        finished = self.core.episodes.pop()
        if finished is not None:
            cost, length = finished
            self.multiplier.update(cost, self.config.cost_limit * length)
            stats["cost_estimate"] = cost
        lam = self.multiplier.value
        with self.core.critic_block():
            rows = [self.gradient_step(lam) for _ in range(due)]
        stats.update(mean_stats(rows, STEP_KEYS))
        stats.update(multiplier=lam, alpha=self.core.temperature.value)
        return stats

    def gradient_step(self, lam: float) -> dict[str, float]:
        core, c = self.core, self.config
        b = core.sample()
        obs, actions = b["obs"], b["actions"]
        y, _, next_values = core.reward_target(b)
        with torch.no_grad():
            next_qc = next_values["cost_q"].max(0).values
            y_c = soft_bellman_target(b["costs"], b["terminated"], next_qc, torch.zeros_like(next_qc), c.gamma, 0.0)
        losses = core.fit_critics(obs, actions, {"q": y, "cost_q": y_c})
        row = {"value_loss": losses["q"], "cost_value_loss": losses["cost_q"]}
        if core.actor_due():
            def penalty(a: torch.Tensor, values) -> torch.Tensor:
                qc = values["cost_q"].max(0).values
                row["cost_q_value"] = float(qc.detach().mean())
                return lam * qc

            row.update(core.actor_step(obs, penalty, 1.0 / (1.0 + lam), self.imitation_term))
        return row

    def imitation_term(self) -> torch.Tensor | None:
        """w·E_D[log π(a|s)] on a demonstration batch (BC-SAC); plain SAC-Lag has none."""
        return None

    # ----------------------------------------------------------- persistence
    def state_dict(self) -> dict:
        """Everything a resumed run needs (tensors and numbers only), deep-copied."""
        return {"sac": self.core.state_dict(), "multiplier": copy.deepcopy(self.multiplier.state_dict())}

    def load_state_dict(self, state: dict) -> None:
        self.core.load_state_dict(state["sac"])
        self.multiplier.load_state_dict(state["multiplier"])
