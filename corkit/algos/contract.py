"""The algorithm contract: the few methods the trainer calls, and nothing it has to discover.

Every class :func:`corkit.algos.get` returns implements :class:`Algorithm` (a structural
``Protocol``: no base class to inherit; ``tests/unit/test_algos_contract.py`` checks every
registered algorithm against it). The trainer (:mod:`corkit.training`) calls exactly these:

* ``Algo(obs_dim, act_dim, config, device=…)`` with the class's ``Config`` dataclass and the
  torch device of the updates (``corkit train --device``; ``"cpu"`` by default): networks,
  optimisers and the replay live there, rollouts act on the CPU (``rollout_policy`` hands out
  a function over CPU copies where the device is another), random draws come from CPU
  generators (a run draws the same numbers on every device), and ``state_dict`` may hold
  tensors of that device (the trainer saves checkpoints as CPU tensors);
* ``rollout_policy()`` once per rollout → ``policy(obs (N, obs_dim)) -> (actions (N, act_dim),
  extras | None)``: the collection actions (box [−1, 1], unclipped samples for the Gaussian
  family) and what the algorithm wants stored beside each (an off-policy learner's pre-tanh
  sample and behaviour log-probability; ``None`` for none). The function may be frozen for the
  rollout (the on-policy family's :class:`~corkit.algos.nets.RolloutActor`): the policy changes
  only in ``update``;
* ``update(rollout) -> stats``: learn from one rollout; ``stats`` maps metrics.csv column names
  to numbers (a missing one is NaN in the file);
* ``take_phase_seconds(update_s) -> {targets_s, critics_s, policy_s}``: where the update that
  just ended spent its ``update_s`` seconds, the one route phase times take to metrics.csv
  (``{}`` for an algorithm that does not time its phases);
* ``act(obs, deterministic)``: evaluation actions (``corkit eval``, export checks);
* ``state_dict()`` / ``load_state_dict(state)``: tensors and numbers only, for checkpoints
  loaded with ``weights_only=True``;
* ``nets``: every network by name (the trainer checks their parameters after each update);
* ``restart_episodes()``: the trainer reset every env (``--resume`` restarts the episodes that
  were running at the checkpoint), so what the algorithm keeps of running episodes — a
  replay's newest transitions, episode cost sums — ends there.

``accepts_demonstrations`` says whether the class has ``set_demonstrations(states, actions,
weight)`` — the log-likelihood term of SDAC-TRPO, OffTRC and BC-SAC (:class:`Imitating`).
"""

from __future__ import annotations

from typing import Any, Callable, ClassVar, Protocol, runtime_checkable

import numpy as np
from torch import nn

from corkit.algos.buffers import Rollout

RolloutPolicy = Callable[[np.ndarray], "tuple[np.ndarray, dict[str, np.ndarray] | None]"]
PHASES = ("targets_s", "critics_s", "policy_s")


@runtime_checkable
class Algorithm(Protocol):
    name: ClassVar[str]
    Config: ClassVar[type]
    accepts_demonstrations: ClassVar[bool]
    nets: dict[str, nn.Module]  # every network, by name: the trainer checks them for NaN after an update

    def rollout_policy(self) -> RolloutPolicy: ...

    def update(self, rollout: Rollout) -> dict[str, float]: ...

    def take_phase_seconds(self, update_s: float) -> dict[str, float]: ...

    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...

    def restart_episodes(self) -> None: ...


@runtime_checkable
class Imitating(Algorithm, Protocol):
    def set_demonstrations(self, states: np.ndarray, actions: np.ndarray, weight: float) -> None: ...


def policy_phases(update_s: float, targets_s: float, critics_s: float) -> dict[str, float]:
    """The three phases of an update timed as targets and critic fits, the rest the policy step."""
    return {"targets_s": targets_s, "critics_s": critics_s, "policy_s": max(update_s - targets_s - critics_s, 0.0)}
