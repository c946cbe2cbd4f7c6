"""Pieces the soft actor-critic family shares (SAC-Lag, BC-SAC, WCSAC), each tested alone.

**Soft Bellman target.** SAC (Haarnoja et al. 2018) learns the soft Q-function of the
entropy-regularised return Σ γᵗ (r_t + α·H(π(·|s_t))). With a′ ~ π(·|s′) one sample of the
next state's soft value is Q(s′, a′) − α·log π(a′|s′), so the regression target of Q(s, a) is

    y = r + γ·(1 − terminated)·( min_i Q̄_i(s′, a′) − α·log π(a′|s′) ),

Q̄ the target networks; the min over two critics (clipped double Q, Fujimoto et al. 2018)
counters the overestimation that maximising over noisy estimates creates. Only a true
terminal stops the bootstrap; a time-limit truncation bootstraps from the final observation
(the ``Rollout`` contract). A cost critic uses the same target with α = 0 (the entropy bonus
is a reward, not a cost): y_c = c + γ·(1 − terminated)·Q̄_c(s′, a′).

**Polyak averaging.** After each actor step the target networks move a fraction τ towards
the online ones, θ̄ ← (1 − τ)·θ̄ + τ·θ (τ = 0.005 ⇔ "polyak 0.995"), so the targets change
slowly and the regression does not chase itself.

**Entropy temperature.** α is tuned so that the policy's entropy stays near a target H̄
(−|A| by default): minimising E[−log α · (log π(a|s) + H̄)] over log α moves α up when the
entropy −E[log π] has fallen below H̄ and down when it is above (gradient −E[log π + H̄]).

**Episode costs.** The Lagrangian multipliers of SAC-Lag and BC-SAC are driven by measured
episode cost sums against the budget d·T. A rollout holds pieces of episodes, so
:func:`corkit.algos.buffers.episode_sums` (which the trainer's episode statistics use too)
carries each env's running sum across rollouts and returns the sums of the episodes that ended
inside this one; :class:`EpisodeCosts` keeps that carry (and what finished since the
multiplier last looked) in the algorithm's state.

**Experience.** :class:`~corkit.algos.offpolicy.Experience` owns the replay (read by uniform
transitions here), the env-step counter, the warm-up and the update budget: every collected
step earns ``updates_per_step`` gradient steps once the warm-up is over (fractions carry
over), so ``n_steps`` collected steps between ``update`` calls give ``updates_per_step ·
n_steps`` gradient steps, as in SAC's "one update per step" done in blocks.

**Policy.** The off-policy family's tanh-Gaussian policy
(:class:`corkit.algos.squashed.TanhGaussianPolicy`: a = tanh(u), u ~ N(μ(s), σ(s)),
log π(a|s) = log N(u; μ, σ) − Σ log(1 − tanh²u)); SAC differentiates through the sample
ã = tanh(μ + σ·ε) (the reparameterisation trick). Its noise comes from the algorithm's own
``torch.Generator`` so that a run and a resumed run draw the same samples.

:class:`SACCore` bundles these for one algorithm (a component, not a base class, as the
trust-region family's :class:`~corkit.algos.squashed.SquashedCore`; :mod:`corkit.algos.offpolicy`
says why): SAC-Lag and WCSAC each hold one and add their own cost critic, multiplier and ``update``.
"""

from __future__ import annotations

import contextlib
import copy
import math
from typing import Callable, Iterator, Sequence

import numpy as np
import torch
from torch import nn

from corkit.algos.buffers import Rollout, episode_sums
from corkit.algos.nets import load_modules_state, mlp
from corkit.algos.offpolicy import Experience, check_common, clipped_step, cpu_copy, make_generator, require
from corkit.algos.squashed import TanhGaussianPolicy
from corkit.algos.stacking import MLPStack, StackedAdam, stackable


def validate_sac_fields(c) -> None:
    """Range checks of the fields every SAC-family config has (beyond the shared ones)."""
    check_common(c)
    require(c.updates_per_step > 0, f"updates_per_step must be > 0 (got {c.updates_per_step})")
    require(c.replay_size >= c.n_steps,
            f"replay_size must hold at least one rollout of n_steps={c.n_steps} (got {c.replay_size})")
    require(0.0 < c.tau <= 1.0, f"tau must lie in (0, 1] (got {c.tau})")
    for name in ("actor_lr", "alpha_lr", "alpha_init"):
        require(math.isfinite(getattr(c, name)) and getattr(c, name) > 0,
                f"{name} must be a finite number > 0 (got {getattr(c, name)})")
    require(c.policy_delay >= 1, f"policy_delay must be at least 1 (got {c.policy_delay})")


# ------------------------------------------------------------------ targets
def soft_bellman_target(rewards: torch.Tensor, terminated: torch.Tensor, next_q: torch.Tensor,
                        next_logp: torch.Tensor, gamma: float, alpha: float) -> torch.Tensor:
    """r + γ·(1 − terminated)·(next_q − α·next_logp), all shaped (B,); α = 0 for a cost critic."""
    not_term = 1.0 - terminated.to(next_q.dtype)
    return rewards.to(next_q.dtype) + gamma * not_term * (next_q - alpha * next_logp)


@torch.no_grad()
def polyak_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """θ̄ ← (1 − τ)·θ̄ + τ·θ for every parameter, in place (buffers are constants: kept)."""
    for t, s in zip(target.parameters(), source.parameters()):
        t.mul_(1.0 - tau).add_(s, alpha=tau)


def frozen_copy(net: nn.Module) -> nn.Module:
    """A target network: a deep copy with gradients off."""
    target = copy.deepcopy(net)
    target.requires_grad_(False)
    return target


# ------------------------------------------------------------------ networks
class QEnsemble(nn.Module):
    """``n`` independent MLP critics over (s, a); ``forward`` returns shape (n, B)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int] = (256, 256), n: int = 2,
                 activation: str = "relu"):
        super().__init__()
        self.nets = nn.ModuleList(mlp(obs_dim + act_dim, hidden, 1, activation) for _ in range(n))

    def forward(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        x = torch.cat([obs, actions], dim=-1)
        return torch.stack([net(x).squeeze(-1) for net in self.nets])


# ------------------------------------------------------------------ temperature
class EntropyTemperature:
    """α = exp(log α), tuned by Adam towards the target entropy (see the module docstring)."""

    def __init__(self, init: float, lr: float, target_entropy: float, device: torch.device | str = "cpu"):
        if init <= 0:
            raise ValueError(f"the entropy temperature starts positive, got {init}")
        self.target_entropy = float(target_entropy)
        self.log_alpha = torch.tensor(math.log(init), device=device, requires_grad=True)
        self.optimizer = torch.optim.Adam([self.log_alpha], lr=lr)

    @property
    def value(self) -> float:
        return float(self.log_alpha.detach().exp())

    def update(self, logp: torch.Tensor) -> float:
        """One step from the log-probabilities of fresh policy samples; returns the new α."""
        loss = -(self.log_alpha * (logp.detach() + self.target_entropy)).mean()
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()
        return self.value

    def state_dict(self) -> dict:
        return {"log_alpha": self.log_alpha.detach().clone(), "optimizer": copy.deepcopy(self.optimizer.state_dict())}

    def load_state_dict(self, state: dict) -> None:
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        self.optimizer.load_state_dict(state["optimizer"])


# ------------------------------------------------------------------ episode costs
class EpisodeCosts:
    """Per-env running episode costs, and the episodes finished since the last ``pop``."""

    def __init__(self) -> None:
        self.carry_cost = np.zeros(0)   # each env's running episode: its cost so far
        self.carry_len = np.zeros(0)    # and its length
        self.pending_cost, self.pending_len, self.pending_count = 0.0, 0, 0
        self.total_len, self.total_count = 0, 0

    def add(self, rollout: Rollout) -> None:
        n = rollout.costs.shape[1]
        if self.carry_cost.shape != (n,):
            self.carry_cost, self.carry_len = np.zeros(n), np.zeros(n)
        sums = episode_sums(rollout.costs, rollout.dones, self.carry_cost)
        lengths = episode_sums(np.ones(rollout.costs.shape), rollout.dones, self.carry_len).astype(np.int64)
        self.pending_cost += float(sums.sum())
        self.pending_len += int(lengths.sum())
        self.pending_count += len(sums)
        self.total_len += int(lengths.sum())
        self.total_count += len(sums)

    def restart(self) -> None:
        """Every env starts a new episode: the running sums are dropped (not counted)."""
        self.carry_cost, self.carry_len = np.zeros_like(self.carry_cost), np.zeros_like(self.carry_len)

    @property
    def mean_length(self) -> float:
        """Mean length of every episode finished so far (inf before the first)."""
        return self.total_len / self.total_count if self.total_count else math.inf

    def pop(self) -> tuple[float, float] | None:
        """(mean cost, mean length) of the episodes finished since the last pop, or None."""
        if self.pending_count == 0:
            return None
        out = (self.pending_cost / self.pending_count, self.pending_len / self.pending_count)
        self.pending_cost, self.pending_len, self.pending_count = 0.0, 0, 0
        return out

    def state_dict(self) -> dict:
        return {"carry_cost": torch.from_numpy(self.carry_cost.copy()),
                "carry_len": torch.from_numpy(self.carry_len.astype(np.int64)),
                "pending_cost": self.pending_cost, "pending_len": self.pending_len,
                "pending_count": self.pending_count, "total_len": self.total_len, "total_count": self.total_count}

    def load_state_dict(self, state: dict) -> None:
        self.carry_cost = state["carry_cost"].numpy().astype(np.float64)
        self.carry_len = state["carry_len"].numpy().astype(np.float64)
        self.pending_cost, self.pending_len = float(state["pending_cost"]), int(state["pending_len"])
        self.pending_count = int(state["pending_count"])
        self.total_len, self.total_count = int(state["total_len"]), int(state["total_count"])


def uniform_actions(n: int, act_dim: int, generator: torch.Generator) -> torch.Tensor:
    """Warm-up actions: uniform in the box [−1, 1]^act_dim."""
    return torch.rand((n, act_dim), generator=generator) * 2.0 - 1.0


def mean_stats(rows: list[dict[str, float]], keys: Sequence[str]) -> dict[str, float]:
    """Per-key mean over the gradient steps that reported it (nan when none did)."""
    out = {}
    for k in keys:
        vals = [r[k] for r in rows if k in r]
        out[k] = float(np.mean(vals)) if vals else math.nan
    return out


# ------------------------------------------------------------------ the shared core
class SACCore:
    """What every SAC-family algorithm holds: the actor, the twin reward critics and their
    targets, the temperature, the experience, the episode costs and the generator.

    Not a base class: :class:`~corkit.algos.sac_lag.SACLag` and :class:`~corkit.algos.wcsac.WCSAC`
    each hold one (``self.core``), add their cost critic with :meth:`add_critic`, and write
    their own ``update``. ``config`` is read by field name (``hidden_sizes``, ``activation``,
    ``actor_lr``, ``critic_lr``, ``alpha_init``, ``alpha_lr``, ``target_entropy_per_dim``,
    ``replay_size``, ``warmup_steps``, ``updates_per_step``, ``batch_size``, ``gamma``,
    ``tau``, ``policy_delay``, ``max_grad_norm``).
    """

    def __init__(self, obs_dim: int, act_dim: int, config, device: torch.device | str = "cpu"):
        c = config
        self.obs_dim, self.act_dim, self.config = int(obs_dim), int(act_dim), c
        self.device = torch.device(device)  # networks, optimisers, temperature and replay (rollouts: CPU)
        self.generator = make_generator()
        self.actor = TanhGaussianPolicy(obs_dim, act_dim, c.hidden_sizes, c.activation, c.log_std_init).to(self.device)
        self.nets: dict[str, nn.Module] = {"policy": self.actor}
        self.optimizers: dict[str, torch.optim.Optimizer] = {
            "policy": torch.optim.Adam(self.actor.parameters(), lr=c.actor_lr, foreach=True)}
        self.targets: dict[str, str] = {}  # target net name → online net name
        self.joint: list[str] = []         # the QEnsembles on (s, a), evaluated together
        self._stack: _Stacked | None = None  # inside a stacked block (critic_block)
        self.q = self.add_critic("q", QEnsemble(obs_dim, act_dim, c.hidden_sizes, 2, c.activation), c.critic_lr)
        self.temperature = EntropyTemperature(c.alpha_init, c.alpha_lr, c.target_entropy_per_dim * act_dim,
                                              self.device)
        self.experience = Experience(obs_dim, act_dim, c.replay_size, c.warmup_steps,
                                     updates_per_step=c.updates_per_step, device=self.device)
        self.episodes = EpisodeCosts()

    def add_critic(self, name: str, net: nn.Module, lr: float) -> nn.Module:
        """Register an online critic, its polyak target ``<name>_target`` and its Adam."""
        net = net.to(self.device)
        self.nets[name] = net
        self.nets[f"{name}_target"] = frozen_copy(net)
        self.targets[f"{name}_target"] = name
        self.optimizers[name] = torch.optim.Adam(net.parameters(), lr=lr, foreach=True)
        if isinstance(net, QEnsemble):
            self.joint.append(name)
        return net

    def target(self, name: str) -> nn.Module:
        return self.nets[f"{name}_target"]

    # ----------------------------------------------------------------- acting
    def sample_policy(self, obs: torch.Tensor, generator: torch.Generator | None = None
                      ) -> tuple[torch.Tensor, torch.Tensor]:
        """Reparameterised (ã, log π(ã|s)): gradients flow through ã = tanh(μ + σε). The
        generator defaults to the algorithm's own."""
        b = self.actor.behaviour(obs, self.generator if generator is None else generator)
        return torch.tanh(b["u"]), b["logp"]

    def rollout_policy(self):
        """The contract's collection policy: :meth:`explore`, with a CPU copy of the actor when
        the networks live elsewhere (frozen for the rollout)."""
        if self.device.type == "cpu":
            return self.explore
        actor = cpu_copy(self.actor)
        return lambda obs: self.explore(obs, actor)

    @torch.no_grad()
    def explore(self, obs: np.ndarray, actor: TanhGaussianPolicy | None = None
                ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Collection actions (N, act_dim) in [−1, 1]: uniform during the warm-up, then π samples."""
        x = torch.as_tensor(np.asarray(obs, np.float32)).reshape(-1, self.obs_dim)
        if self.experience.warming_up:
            a = uniform_actions(x.shape[0], self.act_dim, self.generator)
        elif actor is None:
            a, _ = self.sample_policy(x.to(self.device))
        else:
            a = torch.tanh(actor.behaviour(x, self.generator)["u"])
        return a.cpu().numpy(), {}

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """Evaluation actions for (obs_dim,) or (N, obs_dim); stochastic ones use torch's global RNG."""
        x = torch.as_tensor(np.asarray(obs, np.float32))
        single = x.ndim == 1
        x = x.reshape(-1, self.obs_dim).to(self.device)
        if deterministic:
            a = torch.tanh(self.actor(x)[0])
        else:
            a = torch.tanh(self.actor.behaviour(x)["u"])  # torch's global generator
        a = a.cpu().numpy()
        return a[0] if single else a

    # ----------------------------------------------------------------- learning
    def ingest(self, rollout: Rollout) -> int:
        """Store a rollout and its episode costs; the gradient steps due (0 in warm-up, when the
        random-action episodes are dropped: they say nothing about the policy's cost)."""
        self.episodes.add(rollout)
        due = self.experience.add(rollout)
        if self.experience.warming_up:
            self.episodes.pop()
        return due

    def sample(self) -> dict[str, torch.Tensor]:
        return self.experience.sample(self.config.batch_size, self.generator)

    def take_phase_seconds(self) -> dict[str, float]:
        return {}  # many small gradient steps: not timed by phase

    def restart_episodes(self) -> None:
        """After a resume: the replay's newest transitions end their episodes, and the running
        episodes' cost sums start again (their envs were reset)."""
        self.experience.restart_episodes()
        self.episodes.restart()

    # ----------------------------------------------------------------- the critics
    @contextlib.contextmanager
    def critic_block(self) -> Iterator[None]:
        """A block of gradient steps (one ``update``). With ``stack_critics`` the joint critics
        (:attr:`joint`: the twin reward critics and any cost ensemble on (s, a)), their targets
        and their Adams run stacked inside it (:mod:`corkit.algos.stacking`); everything is
        written back into the modules and optimisers when it ends, also on an error."""
        members = [m for name in self.joint for m in self.nets[name].nets]
        groups, start = [], 0
        for name in self.joint:
            n = len(self.nets[name].nets)
            groups.append((self.optimizers[name], range(start, start + n)))
            start += n
        if not (getattr(self.config, "stack_critics", False) and len(members) > 1 and stackable(members)
                and StackedAdam.compatible(members, groups)):
            yield
            return
        online = MLPStack(members)
        frozen = MLPStack([m for name in self.joint for m in self.target(name).nets], requires_grad=False)
        online.open()
        frozen.open()
        adam = StackedAdam(online, groups, self.config.max_grad_norm)
        self._stack = _Stacked(online, frozen, adam, {name: slice(idx.start, idx.stop)
                                                      for name, (_, idx) in zip(self.joint, groups)})
        try:
            yield
        finally:
            self._stack = None
            adam.close()
            online.close()
            frozen.close()

    def critic_values(self, obs: torch.Tensor, actions: torch.Tensor, target: bool = False) -> "CriticValues":
        """The joint critics (or their targets) at (obs, actions), by name, (n_i, B) each."""
        return CriticValues(self, obs, actions, target)

    @torch.no_grad()
    def reward_target(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor, "CriticValues"]:
        """(soft Bellman target of the reward critics, the a′ ~ π(·|s′) it used, the joint target
        critics at (s′, a′): a cost critic's target reads its own values from there)."""
        next_a, next_logp = self.sample_policy(batch["next_obs"])
        values = self.critic_values(batch["next_obs"], next_a, target=True)
        y = soft_bellman_target(batch["rewards"], batch["terminated"], values["q"].min(0).values, next_logp,
                                self.config.gamma, self.temperature.value)
        return y, next_a, values

    def fit_critics(self, obs: torch.Tensor, actions: torch.Tensor, targets: dict[str, torch.Tensor]
                    ) -> dict[str, float]:
        """One ½·MSE step of every joint critic ``name`` towards ``targets[name]``, in
        :attr:`joint` order (stacked: one step of all); the loss per critic, by name."""
        st = self._stack
        if st is None:
            return {name: self.fit_ensemble(name, obs, actions, targets[name]) for name in self.joint}
        pred = st.online(torch.cat([obs, actions], dim=-1)).squeeze(-1)
        losses = {name: 0.5 * ((pred[sl] - targets[name]) ** 2).mean(-1).sum() for name, sl in st.slices.items()}
        st.adam.step(sum(losses.values()))
        return {name: float(loss.detach()) / (sl.stop - sl.start)
                for (name, loss), sl in zip(losses.items(), st.slices.values())}

    def optimise(self, name: str, loss: torch.Tensor) -> None:
        """One Adam step of net ``name`` on ``loss`` (gradient norm clipped if configured).
        Gradients are computed for that net's parameters only: the actor's loss runs through
        the critics, whose weights it must neither move nor spend a backward pass on."""
        clipped_step(self.optimizers[name], self.nets[name].parameters(), loss, self.config.max_grad_norm,
                     only_params=True)

    def fit_ensemble(self, name: str, obs: torch.Tensor, actions: torch.Tensor, target: torch.Tensor) -> float:
        """½·MSE step of ensemble ``name`` towards ``target``; returns the loss per critic."""
        pred = self.nets[name](obs, actions)
        loss = 0.5 * ((pred - target) ** 2).mean(-1).sum()
        self.optimise(name, loss)
        return float(loss.detach()) / pred.shape[0]

    def actor_due(self) -> bool:
        """Count a critic step; true on every ``policy_delay``-th (actor, temperature, targets)."""
        self.experience.gradient_steps += 1
        return self.experience.gradient_steps % self.config.policy_delay == 0

    def actor_step(self, obs: torch.Tensor, penalty: Callable[[torch.Tensor, "CriticValues"], torch.Tensor],
                   scale: float = 1.0,
                   bonus: Callable[[], torch.Tensor] | None = None) -> dict[str, float]:
        """One actor step on  scale · ( E[α·log π(ã|s) − min_i Q_i(s, ã) + penalty(ã)] − bonus ),
        ã ~ π(·|s) reparameterised, the critics held fixed; then the temperature and the polyak
        targets. ``penalty(ã, values)`` is the per-state cost term (λ·Q_c from ``values``, the
        joint critics at (s, ã), or WCSAC's CVaR term), ``bonus()`` an optional reward-side
        scalar (BC-SAC's w·E_D[log π(a|s)])."""
        a, logp = self.sample_policy(obs)
        values = self.critic_values(obs, a)
        q_pi = values["q"].min(0).values
        pen = penalty(a, values)
        bracket = (self.temperature.value * logp - q_pi + pen).mean()
        bc = bonus() if bonus is not None else None
        if bc is not None:
            bracket = bracket - bc
        loss = scale * bracket
        self.optimise("policy", loss)  # gradients for the actor only: the critics stay as they are
        self.temperature.update(logp)
        self.update_targets()
        row = {"actor_loss": float(loss.detach()), "entropy": float(-logp.detach().mean()),
               "q_value": float(q_pi.detach().mean()), "penalty": float(pen.detach().mean())}
        if bc is not None:
            row["bc_term"] = float(bc.detach())
        return row

    def update_targets(self) -> None:
        """Polyak steps of every target network (stacked: the joint ones one tensor per layer)."""
        st = self._stack
        for target, source in self.targets.items():
            if st is None or source not in st.slices:
                polyak_update(self.nets[target], self.nets[source], self.config.tau)
        if st is not None:
            with torch.no_grad():
                for t, s in zip(st.frozen.leaves, st.online.leaves):
                    t.mul_(1.0 - self.config.tau).add_(s, alpha=self.config.tau)

    # ----------------------------------------------------------- persistence
    def state_dict(self) -> dict:
        """Tensors and numbers only, deep-copied."""
        return {"nets": {k: {n: t.clone() for n, t in m.state_dict().items()} for k, m in self.nets.items()},
                "optimizers": {k: copy.deepcopy(o.state_dict()) for k, o in self.optimizers.items()},
                "temperature": self.temperature.state_dict(), "experience": self.experience.state_dict(),
                "episodes": self.episodes.state_dict(), "generator": self.generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        load_modules_state(self.nets, self.optimizers, state)
        self.temperature.load_state_dict(state["temperature"])
        self.experience.load_state_dict(state["experience"])
        self.episodes.load_state_dict(state["episodes"])
        self.generator.set_state(state["generator"])


class _Stacked:
    """An open stacked block: the online and target stacks, their Adam, each name's members."""

    def __init__(self, online: MLPStack, frozen: MLPStack, adam: StackedAdam, slices: dict[str, slice]):
        self.online, self.frozen, self.adam, self.slices = online, frozen, adam, slices


class CriticValues:
    """The joint critics (or their targets) at (obs, actions), by name, each evaluated when
    first asked for: all at once from the stack inside a stacked block, else module by module
    in the order asked (the order the one-by-one path has always run them in)."""

    def __init__(self, core: SACCore, obs: torch.Tensor, actions: torch.Tensor, target: bool):
        self.core, self.obs, self.actions, self.target = core, obs, actions, target
        self.values: dict[str, torch.Tensor] = {}

    def __getitem__(self, name: str) -> torch.Tensor:
        if name not in self.values:
            st = self.core._stack
            if st is None:
                net = self.core.target(name) if self.target else self.core.nets[name]
                self.values[name] = net(self.obs, self.actions)
            else:
                out = (st.frozen if self.target else st.online)(torch.cat([self.obs, self.actions], dim=-1))
                self.values = {n: out[sl].squeeze(-1) for n, sl in st.slices.items()}
        return self.values[name]
