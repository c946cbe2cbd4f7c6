"""The tanh-Gaussian policy of the off-policy trust-region family, and what SDAC and OffTRC
share around it.

**Policy.** u ~ N(mean(s), std(s)), a = tanh(u) ∈ (−1, 1)^n; one MLP outputs mean and
log-std (clamped to [−4, 2] as in the reference code), every weight and bias initialised
N(0, 0.01) and the log-std biases around ``log_std_init``, so the first policy is
N(0, e^{2·log_std_init}) in u whatever the state. The log-density of an action carries the
Jacobian of tanh: log π(a|s) = log N(u; mean, std) − Σ log(1 − tanh² u)
(:func:`corkit.algos.imitation.squash_log_det`). Because tanh is invertible, ratios π/μ of
two such policies at the same u, and their KL divergence, equal those of the Gaussians in u:
the trust region is measured by the closed-form Gaussian KL (:func:`corkit.algos.nets.gaussian_kl`).

**The step** (:func:`closed_form_step`): gradients of a scalar objective and cost surrogate,
H⁻¹g and H⁻¹b by conjugate gradient on the KL's Fisher-vector products, the closed-form dual
of :mod:`corkit.algos.trust_region`, and a backtracking line search that accepts the first
fraction whose KL ≤ ``accept_kl``, whose objective did not fall (in the cases where the reward
step is taken) and whose cost surrogate rose by at most max(limit − cost, 0).

**The shared core** (:class:`SquashedCore`, a component: :mod:`corkit.algos.offpolicy` says
why): warm-up with random tanh(N(0, 1)) actions, the replay (:class:`~corkit.algos.offpolicy.
Experience`: per env ``replay_size // num_envs``), segment draws of "latest ``n_steps/N`` + one
random window" per env, the optional imitation term, critic fitting with NaN checks, phase
timing, and persistence of networks, optimisers, counters, the replay and the algorithm's own
random generator. SDAC and OffTRC each hold one (``self.core``), register their critics with
:meth:`SquashedCore.add_net` and write their own ``learn``.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import torch
from torch import nn

from corkit.algos import trust_region as tr
from corkit.algos.buffers import Rollout
from corkit.algos.imitation import Demonstrations, log_likelihood, squash_log_det
from corkit.algos.contract import PHASES
from corkit.algos.nets import ObsNormalizer, gaussian_kl, load_modules_state, mlp, modules_state
from corkit.algos.offpolicy import (Experience, check_common, check_hidden_sizes, clipped_step, cpu_copy, make_generator,
                                    require)
from corkit.algos.stacking import MLPStack, StackedAdam, stackable
from corkit.errors import CorkitError

LOG_STD_MIN, LOG_STD_MAX = -4.0, 2.0
_HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)


# ----------------------------------------------------------------------------- policy
def gaussian_log_prob(mean: torch.Tensor, log_std: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """log N(u; mean, e^log_std) summed over the last axis."""
    return (-0.5 * ((u - mean) / log_std.exp()) ** 2 - log_std - _HALF_LOG_2PI).sum(-1)


def tanh_log_prob(mean: torch.Tensor, log_std: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """log π(tanh u | s) of the squashed policy, per sample."""
    return gaussian_log_prob(mean, log_std, u) - squash_log_det(u)


def noise(shape: torch.Size, like: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """N(0, 1) draws shaped ``shape`` on ``like``'s device, drawn on the CPU (the algorithms'
    generators are CPU generators: a run draws the same numbers on every device)."""
    eps = torch.randn(shape, generator=generator, dtype=like.dtype)
    return eps if like.device.type == "cpu" else eps.to(like.device)


def random_behaviour(n: int, act_dim: int, generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
    """Warm-up actions: u ~ N(0, 1), with their exact log-probability under tanh(N(0, 1))."""
    u = torch.randn(n, act_dim, generator=generator)
    mean, log_std = torch.zeros_like(u), torch.zeros_like(u)
    return {"u": u, "logp": tanh_log_prob(mean, log_std, u), "mean": mean, "log_std": log_std}


class TanhGaussianPolicy(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int] = (512, 512), activation: str = "relu",
                 log_std_init: float = 0.0, init_std: float = 0.01):
        super().__init__()
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        self.net = mlp(obs_dim, hidden, 2 * act_dim, activation)  # [mean | log_std]
        for p in self.net.parameters():
            nn.init.normal_(p, 0.0, init_std)
        with torch.no_grad():
            self.net[-1].bias[act_dim:] += float(log_std_init)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Pre-tanh (mean, log_std), each (N, act_dim)."""
        mean, log_std = self.net(obs).chunk(2, dim=-1)
        return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def behaviour(self, obs: torch.Tensor, generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        """A sample u with log π(tanh u|s) and the Gaussian it came from."""
        mean, log_std = self(obs)
        u = mean + log_std.exp() * noise(mean.shape, mean, generator)
        return {"u": u, "logp": tanh_log_prob(mean, log_std, u), "mean": mean, "log_std": log_std}


# ----------------------------------------------------------------------------- the step
def closed_form_step(params: Sequence[nn.Parameter],
                     surrogates: Callable[[], tuple[torch.Tensor, torch.Tensor, torch.Tensor]],
                     limit: float, max_kl: float, accept_kl: float, cg_iters: int = 10, cg_damping: float = 0.01,
                     line_decay: float = 0.8, max_backtracks: int = 15,
                     fisher_kl: Callable[[], torch.Tensor] | None = None) -> dict[str, float]:
    """One constrained trust-region step of ``params``.

    ``surrogates()`` evaluates (objective, cost surrogate, KL(π_old ‖ π)) at the current
    parameters, differentiably; the objective is maximised subject to cost ≤ ``limit`` and
    KL ≤ ``max_kl`` (linearised), then the line search accepts KL ≤ ``accept_kl``.
    ``fisher_kl()``, if given, is the KL whose Hessian the conjugate gradient uses (e.g. on a
    subsample of the states); the line search always checks the full KL.
    """
    objective, cost, kl = surrogates()
    g = tr.flat_grad(objective, params, retain_graph=True)
    b = tr.flat_grad(cost, params, retain_graph=True)
    fvp = tr.fisher_vector_product(kl if fisher_kl is None else fisher_kl(), params, cg_damping)
    x_g = tr.conjugate_gradient(fvp, g, cg_iters)
    c_value = float(cost.detach()) - limit
    if float(torch.dot(b, b)) <= 1e-8 and c_value < 0:  # no usable cost gradient while feasible
        x_b, r, s = torch.zeros_like(b), 0.0, 0.0
    else:
        x_b = tr.conjugate_gradient(fvp, b, cg_iters)
        r, s = float(torch.dot(g, x_b)), float(torch.dot(b, x_b))
    step, sol = tr.constrained_step(x_g, x_b, float(torch.dot(g, x_g)), r, s, c_value, max_kl)
    objective0, cost0 = float(objective.detach()), float(cost.detach())
    start = tr.flat_params(params)
    last = {"kl": 0.0}  # the KL of the accepted candidate (0 when the start is restored)

    def accept() -> bool:
        with torch.no_grad():
            obj, cst, kl_new = surrogates()
        last["kl"] = float(kl_new)
        if not last["kl"] <= accept_kl:  # also rejects NaN
            return False
        if sol.case >= tr.FEASIBLE_ACTIVE and not float(obj) >= objective0:
            return False
        return float(cst) - cost0 <= max(-c_value, 0.0)

    accepted, beta = tr.line_search(params, start, step, accept, line_decay, max_backtracks)
    return {"kl": last["kl"] if accepted else 0.0, "case": float(sol.case), "multiplier": float(sol.nu),
            "line_search_beta": beta, "step_accepted": float(accepted), "objective": objective0,
            "cost_surrogate": cost0}


# ----------------------------------------------------------------------------- config
@dataclass
class SquashedTrustRegionConfig:
    n_steps: int = 1000             # env steps between updates, summed over the envs
    batch_size: int = 10_000        # transitions per update: per env n_steps/N latest + one window
    replay_size: int = 100_000      # transitions kept, summed over the envs
    warmup_steps: int = 0           # first env steps with random tanh(N(0, 1)) actions, no training
    hidden_sizes: tuple[int, ...] = (512, 512)
    activation: str = "relu"
    log_std_init: float = 0.0
    init_std: float = 0.01          # N(0, init_std) initial weights (reference)
    gamma: float = 0.99
    td_lambda: float = 0.97         # λ of the off-policy λ-targets
    critic_lr: float = 3e-4
    value_epochs: int = 20          # full-batch critic steps per update
    bf16_critics: bool = False      # critic fitting under bfloat16 autocast (≈2.6× faster on AMX CPUs)
    # the critics in one stacked step per epoch (corkit.algos.stacking): the same steps, fewer
    # ops; runs written before it resume without (the last digits differ from the first step on)
    stack_critics: bool = True
    fisher_subsample: int = 1       # Fisher-vector products on every k-th state (1: all, the reference)
    max_grad_norm: float = 1.0      # critic gradient clipping; 0 = none
    max_kl: float = 0.001
    cg_iters: int = 10
    cg_damping: float = 0.01
    line_decay: float = 0.8
    max_backtracks: int = 15
    risk: float = 1.0               # CVaR level α ∈ (0, 1]; 1 = the mean
    cost_limit: float = 0.025       # per-step d; the constraint is on d / (1 − γ)
    normalize_obs: bool = False
    bc_batch_size: int = 1000       # demonstration pairs per update for the imitation term

    @property
    def limit(self) -> float:
        return self.cost_limit / (1.0 - self.gamma)

    def __post_init__(self) -> None:
        self.hidden_sizes = check_hidden_sizes(self.hidden_sizes)  # TOML gives a list
        check_common(self)
        for name in ("replay_size", "value_epochs", "cg_iters", "max_backtracks", "bc_batch_size",
                     "fisher_subsample"):
            require(int(getattr(self, name)) >= 1, f"{name} must be at least 1 (got {getattr(self, name)})")
        require(self.batch_size >= self.n_steps, f"batch_size ({self.batch_size}) must be ≥ n_steps ({self.n_steps}): "
                f"each batch holds the newest n_steps transitions")
        require(self.replay_size >= self.batch_size,
                f"replay_size ({self.replay_size}) must be ≥ batch_size ({self.batch_size})")
        require(LOG_STD_MIN <= self.log_std_init <= LOG_STD_MAX,
                f"log_std_init must lie in [{LOG_STD_MIN}, {LOG_STD_MAX}] (got {self.log_std_init})")
        require(0.0 <= self.td_lambda <= 1.0, f"td_lambda must lie in [0, 1] (got {self.td_lambda})")
        for name in ("init_std", "max_kl", "cg_damping"):
            v = getattr(self, name)
            require(math.isfinite(v) and v > 0, f"{name} must be a finite number > 0 (got {v})")
        require(0.0 < self.line_decay < 1.0, f"line_decay must lie in (0, 1) (got {self.line_decay})")
        require(0.0 < self.risk <= 1.0, f"risk (the CVaR level α) must lie in (0, 1] (got {self.risk})")


# ----------------------------------------------------------------------------- the core
class SquashedCore:
    """What SDAC and OffTRC hold: the policy, the normaliser, the replay, the generator, the
    demonstrations, critic fitting, the closed-form step and persistence.

    ``extras``: what the replay stores per step beside the transition (shape, −1 = act_dim);
    ``name``: the algorithm's name, for error messages; ``device``: where the networks, their
    optimisers and the replay live (rollouts act on the CPU, :func:`~corkit.algos.offpolicy.cpu_copy`)."""

    def __init__(self, name: str, obs_dim: int, act_dim: int, config: SquashedTrustRegionConfig,
                 extras: dict[str, tuple[int, ...]], device: torch.device | str = "cpu"):
        self.name, self.obs_dim, self.act_dim, self.config = name, int(obs_dim), int(act_dim), config
        self.device = torch.device(device)
        c = config
        self.extras = dict(extras)
        self.policy = TanhGaussianPolicy(obs_dim, act_dim, c.hidden_sizes, c.activation, c.log_std_init,
                                         c.init_std).to(self.device)
        self.normalizer = ObsNormalizer(obs_dim, enabled=c.normalize_obs).to(self.device)
        self.nets: dict[str, nn.Module] = {"policy": self.policy, "normalizer": self.normalizer}
        self.optimizers: dict[str, torch.optim.Optimizer] = {}
        self.generator = make_generator()  # everything the algorithm draws
        self.experience = Experience(obs_dim, act_dim, c.replay_size, c.warmup_steps, self.extras,
                                     min_batch=c.batch_size, device=self.device)
        self.updates = 0     # updates that trained (after warm-up)
        self.demos: Demonstrations | None = None
        self.phase_s = dict.fromkeys(PHASES, 0.0)  # the last update's, for metrics.csv

    def add_net(self, name: str, net: nn.Module, lr: float | None = None) -> nn.Module:
        net = net.to(self.device)
        self.nets[name] = net
        if lr is not None:
            self.optimizers[name] = torch.optim.Adam(net.parameters(), lr=lr)
        return net

    @property
    def replay(self):
        return self.experience.replay

    # ----------------------------------------------------------------- acting
    def _obs(self, obs: np.ndarray, normalizer: ObsNormalizer | None = None) -> tuple[torch.Tensor, bool]:
        normalizer = self.normalizer if normalizer is None else normalizer
        x = torch.as_tensor(np.asarray(obs, np.float32))
        single = x.ndim == 1
        return normalizer(x.reshape(-1, self.obs_dim).to(normalizer.mean.device)), single

    def rollout_policy(self):
        """The contract's collection policy: :meth:`explore`, with CPU copies of the policy
        and the normaliser when the networks live elsewhere (frozen for the rollout)."""
        if self.device.type == "cpu":
            return self.explore
        policy, normalizer = cpu_copy(self.policy), cpu_copy(self.normalizer)
        return lambda obs: self.explore(obs, policy, normalizer)

    @torch.no_grad()
    def explore(self, obs: np.ndarray, policy: TanhGaussianPolicy | None = None,
                normalizer: ObsNormalizer | None = None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Actions in [−1, 1] for the N envs' raw observations, and the per-env extras the
        replay keeps (``u``, ``logp`` …); random during the first ``warmup_steps``."""
        x, _ = self._obs(obs, normalizer)
        if self.experience.warming_up:
            b = random_behaviour(x.shape[0], self.act_dim, self.generator)
        else:
            b = (self.policy if policy is None else policy).behaviour(x, self.generator)
        extras = {k: b[k].cpu().numpy().astype(np.float32) for k in self.extras}
        return torch.tanh(b["u"]).cpu().numpy().astype(np.float32), extras

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """Evaluation actions in [−1, 1] for (obs_dim,) or (N, obs_dim); deterministic: tanh(mean).

        Stochastic samples use torch's global generator, so evaluating between updates leaves
        the training draws (and a resumed run) unchanged."""
        x, single = self._obs(obs)
        u = self.policy(x)[0] if deterministic else self.policy.behaviour(x)["u"]
        a = torch.tanh(u).cpu().numpy().astype(np.float32)
        return a[0] if single else a

    def set_demonstrations(self, states: np.ndarray, actions: np.ndarray, weight: float) -> None:
        """Expert pairs (actions in [−1, 1]) for the term ``weight · mean log π(a|s)``. Not part
        of ``state_dict``: set them again after loading one."""
        self.demos = Demonstrations(states, actions, weight, self.obs_dim, self.act_dim, self.device)

    # ----------------------------------------------------------------- updating
    def update(self, rollout: Rollout, learn: Callable[[], dict[str, float]],
               stat_keys: Sequence[str]) -> dict[str, float]:
        """Store the rollout; once past warm-up, ``learn()`` on a fresh batch of segments."""
        self.experience.add(rollout)
        self.phase_s = dict.fromkeys(PHASES, 0.0)
        if self.experience.warming_up:
            stats = {k: math.nan for k in stat_keys}
            stats["warmup"] = 1.0
        else:
            stats = learn()
            stats["warmup"] = 0.0
            self.updates += 1
        self.normalizer.update(torch.as_tensor(rollout.flat("obs")).to(self.device))  # used from the next update on
        return stats

    def restart_episodes(self) -> None:
        """After a resume: the replay's newest transitions end their episodes (the seam)."""
        self.experience.restart_episodes()

    def take_phase_seconds(self) -> dict[str, float]:
        """The last update's phases (zeros in warm-up), timed inside ``learn``."""
        phases, self.phase_s = self.phase_s, dict.fromkeys(PHASES, 0.0)
        return phases

    def draw_segments(self) -> list[dict[str, torch.Tensor]]:
        """Per env the newest n_steps/N transitions and one random window (batch_size/N in all)."""
        n = self.replay.num_envs
        n_latest = max(1, self.config.n_steps // n)
        window = max(0, self.config.batch_size // n - n_latest)
        segments = self.replay.latest_and_window(n_latest, window, self.generator)
        for seg in segments:
            seg["obs"], seg["next_obs"] = self.normalizer(seg["obs"]), self.normalizer(seg["next_obs"])
        return segments

    def imitation_term(self) -> Callable[[], torch.Tensor] | None:
        """``weight · mean log π(a|s)`` on one minibatch of the demonstrations (drawn now, the
        same for the whole step), or None without demonstrations."""
        if self.demos is None or self.demos.weight == 0.0:
            return None
        states, actions = self.demos.minibatch(self.config.bc_batch_size, self.generator)
        with torch.no_grad():
            states = self.normalizer(states)
        weight = self.demos.weight
        return lambda: weight * log_likelihood(*self.policy(states), actions)

    def fit(self, name: str, loss_fn: Callable[[], torch.Tensor]) -> float:
        """``value_epochs`` full-batch Adam steps of critic ``name``; the loss before the first.

        With ``bf16_critics`` the critic's matrix products run in bfloat16 (weights, optimiser
        and loss stay float32); targets and the policy step always use float32, because the
        line search compares objective changes far below bfloat16's resolution. A non-finite
        loss stops training with a CorkitError (nothing is saved by the update)."""
        net, opt, c = self.nets[name], self.optimizers[name], self.config
        first = math.nan
        for epoch in range(c.value_epochs):
            with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=c.bf16_critics):
                loss = loss_fn()
            value = self._checked(name, loss, epoch)
            first = value if epoch == 0 else first
            clipped_step(opt, net.parameters(), loss, c.max_grad_norm)
        return first

    def fit_stacked(self, x: torch.Tensor, critics: dict[str, tuple[Sequence[nn.Sequential], Callable]]
                    ) -> dict[str, float] | None:
        """:meth:`fit` of several critics at once (``stack_critics``): ``critics`` maps each name
        to its MLPs and the loss of their stacked outputs ((n, B, out) on the shared input
        ``x``); ``value_epochs`` steps of all of them as one stack, each with its own loss,
        clipping and Adam (:mod:`corkit.algos.stacking`). The loss of each before the first
        step, or None when they cannot be stacked (the caller then fits them one by one)."""
        c = self.config
        members = [m for nets, _ in critics.values() for m in nets]
        groups, start = [], 0
        for name, (nets, _) in critics.items():
            groups.append((self.optimizers[name], range(start, start + len(nets))))
            start += len(nets)
        if not (c.stack_critics and len(members) > 1 and stackable(members)
                and StackedAdam.compatible(members, groups)):
            return None
        stack = MLPStack(members)
        stack.open()
        adam = StackedAdam(stack, groups, c.max_grad_norm)
        first: dict[str, float] = {}
        try:
            for epoch in range(c.value_epochs):
                with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=c.bf16_critics):
                    out = stack(x)
                    losses = {name: loss_fn(out[idx.start:idx.stop])
                              for (name, (_, loss_fn)), (_, idx) in zip(critics.items(), groups)}
                for name, loss in losses.items():
                    value = self._checked(name, loss, epoch)
                    if epoch == 0:
                        first[name] = value
                adam.step(sum(losses.values()))
        finally:
            adam.close()
            stack.close()
        return first

    def _checked(self, name: str, loss: torch.Tensor, epoch: int) -> float:
        """The loss's value; a non-finite one stops training with a CorkitError."""
        value = float(loss.detach())
        if not math.isfinite(value):
            raise CorkitError(f"{self.name}: NaN/inf in the {name} loss (update {self.updates + 1}, epoch "
                              f"{epoch + 1}); training stopped — lower critic_lr or check the rewards")
        return value

    def policy_step(self, surrogates, max_kl: float, accept_kl: float, obs: torch.Tensor, old_mean: torch.Tensor,
                    old_std: torch.Tensor) -> dict[str, float]:
        """The closed-form step from π_old = N(old_mean, old_std) at states ``obs``."""
        c = self.config
        k = c.fisher_subsample

        def fisher_kl() -> torch.Tensor:  # the OpenAI-baselines TRPO shortcut: CG on every k-th state
            mean, log_std = self.policy(obs[::k])
            return gaussian_kl(old_mean[::k], old_std[::k], mean, log_std.exp())

        return closed_form_step(list(self.policy.parameters()), surrogates, c.limit, max_kl, accept_kl,
                                c.cg_iters, c.cg_damping, c.line_decay, c.max_backtracks,
                                fisher_kl if k > 1 else None)

    def clock(self) -> float:
        """Now, for the phase times; on an accelerator once its queued work has finished."""
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        return time.perf_counter()

    # ----------------------------------------------------------------- persistence
    def state_dict(self) -> dict:
        """Networks, optimisers, counters, the generator and the replay; tensors and numbers
        only (a deep copy), loadable with ``torch.load(weights_only=True)``."""
        replay = self.experience.state_dict()["replay"]
        return {**modules_state(self.nets, self.optimizers), **copy.deepcopy({
            "counters": {"env_steps": self.experience.env_steps, "updates": self.updates},
            "generator": self.generator.get_state(),
            "replay": replay,
        })}

    def load_state_dict(self, state: dict) -> None:
        load_modules_state(self.nets, self.optimizers, state)
        counters = state["counters"]
        # checkpoints written before the counter's rename call it steps_seen
        env_steps = counters["env_steps"] if "env_steps" in counters else counters["steps_seen"]
        self.experience.load_state_dict({"replay": state.get("replay") or {}, "env_steps": int(env_steps)})
        self.updates = int(counters["updates"])
        self.generator.set_state(state["generator"])
