"""What both off-policy families share — the soft actor-critics (SAC-Lag, BC-SAC, WCSAC, around
:class:`corkit.algos.sac_common.SACCore`) and the squashed trust-region learners (SDAC, OffTRC,
around :class:`corkit.algos.squashed.SquashedCore`) — each piece written once.

**One pattern: components.** Each algorithm is a plain class that *holds* its family's core
(``self.core``) and writes its own ``update``; nothing inherits from a core.
A base class would have read as well for SDAC and OffTRC alone, but BC-SAC already extends
SAC-Lag, and a core as base class would make that two levels of inheritance, which this house
does not allow; holding the core keeps every algorithm one file that says what it adds, and the
contract methods it answers from its core (:mod:`corkit.algos.contract`) are one-line forwards —
written once in :class:`HoldsCore`, a mixin that is SDAC's, OffTRC's and WCSAC's only base class;
SAC-Lag writes its own five because BC-SAC extends it (a mixin would make that two levels).

Shared here:

* :func:`require` — a config check that fails with one CorkitError line;
  :func:`check_hidden_sizes`, :func:`check_common` — the rules both configs have, one message per
  rule (γ in (0, 1) for both: a γ of 0 makes the critics' bootstraps vanish and the limit
  d/(1 − γ) meaningless for a constrained learner);
* :func:`make_generator` — an algorithm's own ``torch.Generator``, seeded from the global one (the
  run's seed), so that a run and its resumed continuation draw the same numbers;
* :class:`Experience` — the replay's lifecycle: created at the first rollout (when the number of
  envs is known, ``capacity // num_envs`` transitions per env), the env-step counter
  ``env_steps``, the warm-up, an optional update budget, and its state;
* :func:`clipped_step` — one optimiser step with the gradient norm clipped;
* :func:`cpu_copy` — the policy a rollout acts with when training runs on an accelerator.
"""

from __future__ import annotations

import copy
import math
from typing import Any, Iterable, Sequence

import torch

from corkit.algos.buffers import Rollout
from corkit.algos.replay import SegmentReplay
from corkit.errors import CorkitError

ACTIVATIONS = ("relu", "tanh", "elu")


def require(ok: bool, message: str) -> None:
    """A config check: one CorkitError line unless ``ok``."""
    if not ok:
        raise CorkitError(message)


def check_hidden_sizes(hidden: Sequence[int]) -> tuple[int, ...]:
    sizes = tuple(int(h) for h in hidden)
    require(len(sizes) >= 1 and all(h >= 1 for h in sizes),
            f"hidden_sizes must be one or more positive layer widths, e.g. [512, 512] (got {list(hidden)})")
    return sizes


def check_common(c: Any) -> None:
    """The range rules of every off-policy config (fields both families have)."""
    for name in ("n_steps", "batch_size"):
        require(int(getattr(c, name)) >= 1, f"{name} must be at least 1 (got {getattr(c, name)})")
    require(c.warmup_steps >= 0, f"warmup_steps must be ≥ 0 (got {c.warmup_steps})")
    require(c.activation in ACTIVATIONS, f"unknown activation '{c.activation}'; known: {', '.join(ACTIVATIONS)}")
    require(0.0 < c.gamma < 1.0, f"gamma must lie in (0, 1) (got {c.gamma})")
    require(math.isfinite(c.critic_lr) and c.critic_lr > 0, f"critic_lr must be a finite number > 0 (got {c.critic_lr})")
    require(c.max_grad_norm >= 0, f"max_grad_norm must be ≥ 0 (got {c.max_grad_norm})")
    require(math.isfinite(c.cost_limit) and c.cost_limit >= 0,
            f"cost_limit must be a finite number ≥ 0 (got {c.cost_limit})")


def make_generator() -> torch.Generator:
    """An algorithm's own generator, seeded from the global torch RNG (the run's seed)."""
    return torch.Generator().manual_seed(int(torch.randint(0, 2**62, (1,)).item()))


def cpu_copy(net: torch.nn.Module) -> torch.nn.Module:
    """A CPU copy of ``net``, frozen for one rollout. Rollouts run on the CPU whatever the
    training device: each env step acts on a handful of states, which on an accelerator costs
    a transfer and a kernel launch per layer for almost no arithmetic."""
    return copy.deepcopy(net).cpu()


def clipped_step(optimizer: torch.optim.Optimizer, params: Iterable[torch.nn.Parameter], loss: torch.Tensor,
                 max_grad_norm: float, only_params: bool = False) -> None:
    """zero_grad, backward, clip the gradient norm (when ``max_grad_norm`` > 0), step.

    ``only_params``: compute gradients for ``params`` alone (``backward(inputs=…)``), for a loss
    that runs through networks it must neither move nor spend a backward pass on."""
    params = list(params)
    optimizer.zero_grad()
    loss.backward(inputs=params) if only_params else loss.backward()
    if max_grad_norm > 0:
        torch.nn.utils.clip_grad_norm_(params, max_grad_norm)
    optimizer.step()


class Experience:
    """The replay of an off-policy learner, its env-step counter, warm-up and update budget.

    ``updates_per_step`` > 0 (the SAC family): every collected step after the warm-up earns that
    many gradient steps, fractions carried over (``add`` returns the steps due). 0 (the
    trust-region family): one update per rollout, decided by the algorithm.
    ``min_batch``: transitions a batch draws, summed over the envs; the replay must hold at
    least its per-env share."""

    def __init__(self, obs_dim: int, act_dim: int, capacity: int, warmup_steps: int,
                 extras: dict[str, tuple[int, ...]] | None = None, updates_per_step: float = 0.0,
                 min_batch: int = 1, device: torch.device | str = "cpu"):
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        self.capacity, self.warmup_steps = int(capacity), int(warmup_steps)
        self.extras = dict(extras or {})
        self.updates_per_step, self.min_batch = float(updates_per_step), int(min_batch)
        self.device = torch.device(device)  # where the replay keeps its rings
        self.replay: SegmentReplay | None = None
        self.env_steps = 0        # env steps received, summed over the envs
        self.credit = 0.0         # gradient steps earned and not yet taken (a fraction)
        self.gradient_steps = 0

    def _make_replay(self, num_envs: int) -> SegmentReplay:
        per_env = self.capacity // num_envs
        require(per_env >= max(1, self.min_batch // num_envs),
                f"replay_size {self.capacity} leaves {per_env} transitions per env for {num_envs} envs, "
                f"fewer than a batch needs")
        return SegmentReplay(per_env, num_envs, self.obs_dim, self.act_dim, self.extras, self.device)

    @property
    def warming_up(self) -> bool:
        return self.env_steps < self.warmup_steps

    def add(self, rollout: Rollout) -> int:
        """Store ``rollout``; the gradient steps due now (0 in warm-up or without a budget)."""
        if self.replay is None:
            self.replay = self._make_replay(rollout.rewards.shape[1])
        self.replay.append(rollout)
        self.env_steps += rollout.num_steps
        if self.warming_up or self.updates_per_step <= 0:
            return 0
        self.credit += self.updates_per_step * rollout.num_steps
        due = int(math.floor(self.credit))
        self.credit -= due
        return due

    def restart_episodes(self) -> None:
        """The envs were reset (a resumed run): the stored episodes end where they stopped."""
        if self.replay is not None:
            self.replay.cut_episodes()

    def sample(self, batch_size: int, generator: torch.Generator) -> dict[str, torch.Tensor]:
        assert self.replay is not None
        return self.replay.sample_transitions(batch_size, generator)

    def state_dict(self) -> dict:
        return {"replay": self.replay.state_dict() if self.replay is not None else {},
                "env_steps": self.env_steps, "credit": self.credit, "gradient_steps": self.gradient_steps}

    def load_state_dict(self, state: dict) -> None:
        replay = state.get("replay") or {}
        self.replay = None
        if int(replay.get("num_envs", 0)) > 0:
            self.replay = self._make_replay(int(replay["num_envs"]))
            self.replay.load_state_dict(replay)
        self.env_steps = int(state["env_steps"])
        self.credit, self.gradient_steps = float(state.get("credit", 0.0)), int(state.get("gradient_steps", 0))


class HoldsCore:
    """The contract methods an off-policy algorithm answers from the core it holds
    (``self.core``: a :class:`~corkit.algos.sac_common.SACCore` or a
    :class:`~corkit.algos.squashed.SquashedCore`): collection, evaluation, the resume seam and
    the phase times. Forwards only: what an algorithm adds (its ``update``, its state) it writes."""

    core: Any

    def rollout_policy(self):
        return self.core.rollout_policy()

    def explore(self, obs):
        return self.core.explore(obs)

    def act(self, obs, deterministic: bool = False):
        return self.core.act(obs, deterministic)

    def restart_episodes(self) -> None:
        self.core.restart_episodes()

    def take_phase_seconds(self, update_s: float) -> dict[str, float]:
        return self.core.take_phase_seconds()
