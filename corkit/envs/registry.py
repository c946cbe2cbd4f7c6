"""Task registry: task id → factory, with the static facts `corkit envs list` shows.

Every registered task honours the SafeEnv contract (see :mod:`corkit.envs`). Factories are
imported lazily so that listing tasks never loads MuJoCo or other simulators.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any, Callable

import gymnasium as gym

from corkit.errors import UnknownIdError


@dataclass(frozen=True)
class EnvSpec:
    """Static description of a task; ``entry_point`` is ``"module:callable"`` or a callable."""

    id: str
    entry_point: str | Callable[..., gym.Env]
    obs_dim: int
    act_dim: int
    cost_threshold: float  # d: per-step cost threshold; episode budget = d · max_episode_steps
    max_episode_steps: int
    source: str  # where the task comes from, e.g. "native MuJoCo (Safety Gym Goal1)"
    family: str = ""  # controller family: "goal", "button", "toy", …
    kwargs: dict[str, Any] = field(default_factory=dict)
    max_envs: int = 0  # instances one process may hold (0: any number; MetaDrive: 1)

    @property
    def episode_cost_limit(self) -> float:
        """The cost-sum limit per episode, as in the paper's tables ("Cost (≤ 25)")."""
        return self.cost_threshold * self.max_episode_steps

    def factory(self) -> Callable[..., gym.Env]:
        if callable(self.entry_point):
            return self.entry_point
        module_name, _, attr = self.entry_point.partition(":")
        return getattr(importlib.import_module(module_name), attr)


_REGISTRY: dict[str, EnvSpec] = {}


def register(spec: EnvSpec) -> None:
    """Add a task; re-registering an id replaces it (handy in notebooks and tests)."""
    _REGISTRY[spec.id] = spec


def ids() -> list[str]:
    return sorted(_REGISTRY)


def specs() -> list[EnvSpec]:
    return [_REGISTRY[i] for i in ids()]


def spec(env_id: str) -> EnvSpec:
    try:
        return _REGISTRY[env_id]
    except KeyError:
        raise UnknownIdError(f"unknown task id '{env_id}'; known ids: {', '.join(ids())}") from None


def make(env_id: str, seed: int | None = None, **overrides: Any) -> gym.Env:
    """Build task ``env_id``; ``overrides`` replace the registered constructor arguments.

    With ``seed`` the env's random generator is seeded at once, so that the first ``reset()``
    (without a seed) is already deterministic.
    """
    s = spec(env_id)
    env = s.factory()(**{**s.kwargs, **overrides})
    env.spec_id = env_id  # type: ignore[attr-defined]  # lets wrappers and datasets name the task
    if seed is not None:
        env.reset(seed=seed)
        env.action_space.seed(seed)
    return env
