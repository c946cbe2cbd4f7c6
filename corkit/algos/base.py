"""What every on-policy algorithm shares: the policy, the normaliser, critics and their fitting,
advantage estimation, the trust-region policy step, ``act`` and ``state_dict``.

An algorithm file (``trpo.py``, ``cpo.py``, ``trc.py``, ``ppo_lag.py``) subclasses
:class:`OnPolicyAlgorithm` once, adds its critics in ``__init__`` and writes ``update``.
``state_dict`` walks ``self.nets``, ``self.optimizers`` and ``self.extra_state()``, so a new
network is saved by registering it there.
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from corkit.algos import critics, trust_region as tr
from corkit.algos.buffers import Rollout, gae
from corkit.algos.contract import policy_phases
from corkit.algos.nets import (STD_HEADS, GaussianPolicy, ObsNormalizer, PolicyChange, RolloutActor, ValueNet,
                              load_modules_state, modules_state)


@dataclass
class OnPolicyConfig:
    n_steps: int = 4000             # env steps per iteration, summed over the vector envs
    hidden_sizes: tuple[int, ...] = (512, 512)
    activation: str = "relu"
    log_std_init: float = -1.0
    # "parameter": one log-std vector for every state (corkit's); "state": a linear head on the
    # policy's last hidden layer (the references' TRC/CPO), starting at log_std_init everywhere
    std_head: str = "parameter"
    mean_activation: str = "tanh"   # "tanh": policy mean inside the action box; "none": unbounded
    gamma: float = 0.99
    gae_lambda: float = 0.97
    critic_lr: float = 3e-4
    value_epochs: int = 80          # Adam steps per critic and iteration
    # Samples per critic step: each step fits a fresh random subset of this many; 0 (or ≥ the
    # batch): the whole batch, as the reference code (the trust-region family uses 1000).
    value_sample: int = 0
    value_minibatch: int = 0        # > 0: instead, value_epochs passes over shuffled minibatches
    max_grad_norm: float = 0.0      # 0: no gradient clipping
    stack_critics: bool = False     # fit all critics in one stacked step (corkit.algos.critics)
    normalize_obs: bool = True
    # When the normaliser starts: "first_batch" (the references start their running statistics
    # on the first rollout) folds the first batch in before its update; "second_iteration"
    # (corkit's before issue 26) folds each batch in after its update, so the first update sees
    # raw observations and the second rollout's inputs jump. Either way the update's old policy
    # is recomputed under the statistics it uses (PolicyChange), so its ratios start at 1.
    # Measured (docs/base-defaults.md, 64×64, 1 M steps): PPO-Lag 5 seeds, eval reward −0.27
    # [−1.29, 0.75], training cost +2.4 [−5.0, 9.8]; TRC 3 seeds, reward −0.56 [−2.20, 1.09],
    # training total CV −18 % [CI includes 0]. Not shown different, so the references' start.
    normalizer_start: str = "first_batch"
    cost_limit: float = 0.025       # per-step threshold d; the constraint is J_C ≤ d / (1 − γ)

    def __post_init__(self) -> None:
        if self.std_head not in STD_HEADS:
            raise ValueError(f"unknown std_head '{self.std_head}'; known: {', '.join(STD_HEADS)}")
        if self.normalizer_start not in NORMALIZER_STARTS:
            raise ValueError(f"unknown normalizer_start '{self.normalizer_start}'; "
                             f"known: {', '.join(NORMALIZER_STARTS)}")

    @property
    def limit(self) -> float:
        return self.cost_limit / (1.0 - self.gamma)


NORMALIZER_STARTS = ("second_iteration", "first_batch")


@dataclass
class TrustRegionConfig(OnPolicyConfig):
    max_kl: float = 0.001
    cg_iters: int = 10
    cg_damping: float = 0.01
    line_decay: float = 0.8
    max_backtracks: int = 15
    # Critic steps on random 250-sample subsets, all critics in one stacked step, and
    # Fisher-vector products on every 5th state (baselines' TRPO shortcut) instead of the whole
    # batch: the critic fits and the CG solves were 80 % of a 64×64 CPO / TRC update; 1 M-step
    # runs of TRC and CPO learn as well with them (docs/scale.md § Fast fits). Issue 26 checked
    # TRC against the reference's budget (200 whole-batch epochs, one by one; 3 seeds, 1 M steps,
    # 64×64, docs/base-defaults.md): reward −0.63 [−3.87, 2.61], training cost −1.8 [−20.5, 16.9],
    # at 3–4× the update time, so these stay.
    value_sample: int = 250
    stack_critics: bool = True
    fisher_subsample: int = 5       # 1: every state, as the reference code


class OnPolicyAlgorithm:
    """The on-policy family's side of :class:`corkit.algos.contract.Algorithm`."""

    name = "base"
    accepts_demonstrations = False

    def __init__(self, obs_dim: int, act_dim: int, config: OnPolicyConfig, device: torch.device | str = "cpu"):
        self.obs_dim, self.act_dim, self.config = int(obs_dim), int(act_dim), config
        self.device = torch.device(device)  # the networks' and the update's (rollouts act on the CPU)
        c = config
        self.policy = GaussianPolicy(obs_dim, act_dim, c.hidden_sizes, c.activation, c.log_std_init,
                                     c.mean_activation, c.std_head).to(self.device)
        self.normalizer = ObsNormalizer(obs_dim, enabled=c.normalize_obs).to(self.device)
        self.value = ValueNet(obs_dim, c.hidden_sizes, c.activation).to(self.device)
        self.nets: dict[str, torch.nn.Module] = {"policy": self.policy, "normalizer": self.normalizer,
                                                 "value": self.value}
        self.optimizers: dict[str, torch.optim.Optimizer] = {
            "value": torch.optim.Adam(self.value.parameters(), lr=c.critic_lr)}
        self._phase_s = {"targets_s": 0.0, "critics_s": 0.0}  # this update's, for bench train
        self._folded_early = False  # this update's batch is in the normaliser already (tensors)

    # ----------------------------------------------------------------- acting
    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """Actions in the normalised box for raw observations (obs_dim,) or (N, obs_dim);
        unclipped samples (the trainer clips and rescales them to the env's bounds)."""
        x = torch.as_tensor(np.asarray(obs, np.float32))
        single = x.ndim == 1
        mean, std = self.policy(self.normalizer(x.reshape(-1, self.obs_dim).to(self.device)))
        a = mean if deterministic else mean + std * torch.randn(mean.shape).to(mean.device)  # CPU draws
        a = a.cpu().numpy()
        return a[0] if single else a

    def rollout_policy(self) -> Callable[[np.ndarray], tuple[np.ndarray, None]]:
        """The contract's collection policy: sampled actions of :meth:`rollout_actor`, no extras."""
        actor = self.rollout_actor()
        return lambda obs: (actor(obs), None)

    def rollout_actor(self) -> RolloutActor:
        """``act(obs)`` (sampled) for one rollout, without its per-call overhead and with the
        same numbers: the trainer makes one per rollout (the policy and the normaliser change
        only in ``update``)."""
        return RolloutActor(self.policy, self.normalizer)

    # ------------------------------------------------------------- estimation
    def add_critic(self, name: str, positive: bool = False) -> ValueNet:
        c = self.config
        net = ValueNet(self.obs_dim, c.hidden_sizes, c.activation, positive=positive).to(self.device)
        self.nets[name] = net
        self.optimizers[name] = torch.optim.Adam(net.parameters(), lr=c.critic_lr)
        return net

    def tensor(self, x) -> torch.Tensor:
        """``x`` (numbers, numpy) as a float32 tensor on the algorithm's device."""
        return torch.as_tensor(x, dtype=torch.float32, device=self.device)

    def tensors(self, batch: Rollout) -> dict[str, torch.Tensor]:
        """Normalised flat observations (this iteration's frozen statistics) and actions; with
        ``normalizer_start="first_batch"`` the first batch is folded in first."""
        t = self.tensor
        self._folded_early = (self.config.normalize_obs and self.config.normalizer_start == "first_batch"
                              and float(self.normalizer.count) == 0.0)
        if self._folded_early:
            self.normalizer.update(t(batch.flat("obs")))
        with torch.no_grad():
            obs = self.normalizer(t(batch.flat("obs")))
            next_obs = self.normalizer(t(batch.flat("next_obs")))
        return {"obs": obs, "next_obs": next_obs, "actions": t(batch.flat("actions"))}

    @torch.no_grad()
    def values(self, net: torch.nn.Module, obs: torch.Tensor, next_obs: torch.Tensor,
               shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        n = obs.shape[0]
        v = net(torch.cat([obs, next_obs])).double().cpu().numpy()
        return v[:n].reshape(shape), v[n:].reshape(shape)

    def advantages(self, net: torch.nn.Module, signal: np.ndarray, data: dict, batch: Rollout
                   ) -> tuple[np.ndarray, np.ndarray]:
        """GAE advantages and λ-return targets of ``signal`` (T, N) under critic ``net``; flat."""
        start = time.perf_counter()
        v, nv = self.values(net, data["obs"], data["next_obs"], signal.shape)
        adv, targets = gae(signal, v, nv, batch.terminated, batch.dones, self.config.gamma,
                           self.config.gae_lambda)
        self._phase_s["targets_s"] += time.perf_counter() - start
        return adv.reshape(-1), targets.reshape(-1)

    def fit_critics(self, obs: torch.Tensor, targets: dict[str, np.ndarray], epochs: int | None = None
                    ) -> dict[str, float]:
        """Regress each named critic onto its targets (MSE/2) with ``value_epochs`` Adam steps on
        random ``value_sample``-subsets (or passes over ``value_minibatch``-minibatches, or the
        full batch), one by one or (``stack_critics``) in one stacked step
        (:mod:`corkit.algos.critics`); returns each one's loss on the whole batch before fitting."""
        c = self.config
        start = time.perf_counter()
        names = list(targets)
        first = critics.fit_critics(
            [(self.nets[k], self.optimizers[k]) for k in names], obs,
            [self.tensor(targets[k]) for k in names],
            critics.CriticFit(c.value_epochs if epochs is None else epochs, c.value_sample, c.value_minibatch,
                              c.max_grad_norm, c.stack_critics))
        self._phase_s["critics_s"] += time.perf_counter() - start
        return dict(zip(names, first))

    def take_phase_seconds(self, update_s: float) -> dict[str, float]:
        """The last update's seconds in targets (values + GAE), critic fits and the rest (the
        policy step); the counters start again at zero."""
        phases, self._phase_s = self._phase_s, {"targets_s": 0.0, "critics_s": 0.0}
        return policy_phases(update_s, phases["targets_s"], phases["critics_s"])

    def restart_episodes(self) -> None:
        """Nothing to cut: each rollout's GAE ends at the rollout (the contract's hook)."""

    def finish_update(self, batch: Rollout) -> None:
        """Fold this iteration's raw observations into the normaliser (used from the next one),
        unless :meth:`tensors` folded them in already."""
        if not self._folded_early:
            self.normalizer.update(torch.as_tensor(batch.flat("obs")).to(self.device))
        self._folded_early = False

    # --------------------------------------------------------- trust region
    def trust_region_step(self, obs: torch.Tensor, actions: torch.Tensor, adv: torch.Tensor,
                          cost_surrogate: Callable[[torch.Tensor], torch.Tensor] | None = None) -> dict:
        """One TRPO / CPO / TRC step of the policy (:func:`corkit.algos.trust_region.policy_step`)."""
        c: TrustRegionConfig = self.config  # type: ignore[assignment]
        return tr.policy_step(PolicyChange(self.policy, obs, actions), adv, c.limit, tr.StepSettings(
            c.max_kl, c.cg_iters, c.cg_damping, c.line_decay, c.max_backtracks, c.fisher_subsample), cost_surrogate)

    # ----------------------------------------------------------- persistence
    def extra_state(self) -> dict:
        return {}

    def load_extra_state(self, state: dict) -> None:
        pass

    def state_dict(self) -> dict:
        """A deep copy (no tensor shared with the live networks or optimisers)."""
        return {**modules_state(self.nets, self.optimizers), "extra": copy.deepcopy(self.extra_state())}

    def load_state_dict(self, state: dict) -> None:
        load_modules_state(self.nets, self.optimizers, state)
        self.load_extra_state(state.get("extra", {}))


def standardize(x: np.ndarray) -> np.ndarray:
    return (x - x.mean()) / (x.std() + 1e-8)
