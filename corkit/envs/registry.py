"""Task registry: task id → factory, with the static facts `corkit envs list` shows.

Every registered task honours the SafeEnv contract (see :mod:`corkit.envs`). Factories are
imported lazily so that listing tasks never loads MuJoCo or other simulators. Each registered
task is also a Gymnasium id (``corkit/PointGoal1-v0``, :mod:`corkit.envs.gym_ids`), and an id
of the form ``module:factory`` is a user's own Gymnasium env (:mod:`corkit.envs.external`).
"""

from __future__ import annotations

import importlib
import importlib.util
from dataclasses import dataclass, field
from typing import Any, Callable

import gymnasium as gym

from corkit.envs import external, gym_ids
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
    requires: tuple[str, ...] = ()  # modules its factory imports (optional extras: metadrive …)

    @property
    def episode_cost_limit(self) -> float:
        """The cost-sum limit per episode, as in the paper's tables ("Cost (≤ 25)")."""
        return self.cost_threshold * self.max_episode_steps

    def missing(self) -> list[str]:
        """The modules of :attr:`requires` that are not installed (found without importing)."""
        return [m for m in self.requires if importlib.util.find_spec(m) is None]

    def factory(self) -> Callable[..., gym.Env]:
        if callable(self.entry_point):
            return self.entry_point
        module_name, _, attr = self.entry_point.partition(":")
        return getattr(importlib.import_module(module_name), attr)


_REGISTRY: dict[str, EnvSpec] = {}


def register(spec: EnvSpec) -> None:
    """Add a task; re-registering an id replaces it (handy in notebooks and tests). The task
    becomes a Gymnasium id too (``gymnasium.make("corkit/Name-v0")``)."""
    if ":" in spec.id:  # that form names a user's factory (corkit.envs.external)
        raise ValueError(f"task id '{spec.id}' must not contain ':'")
    _REGISTRY[spec.id] = spec
    gym_ids.register_with_gymnasium(spec, f"{__name__}:make")


def ids() -> list[str]:
    return sorted(_REGISTRY)


def specs() -> list[EnvSpec]:
    return [_REGISTRY[i] for i in ids()]


def spec(env_id: str) -> EnvSpec:
    """The registered task ``env_id``, or the spec of a user's ``module:factory`` env."""
    found = _REGISTRY.get(env_id)
    if found is not None:
        return found
    if ":" in env_id:
        return external.spec(env_id)
    raise UnknownIdError(f"unknown task id '{env_id}'; known ids: {', '.join(ids())} "
                         f"(or MODULE:FACTORY for your own Gymnasium env)")


def make(env_id: str, seed: int | None = None, **overrides: Any) -> gym.Env:
    """Build task ``env_id``; ``overrides`` replace the registered constructor arguments.

    With ``seed`` the env's random generator is seeded at once, so that the first ``reset()``
    (without a seed) is already deterministic.
    """
    s = spec(env_id)
    if env_id not in _REGISTRY:
        env = external.make(s, **overrides)
    else:
        env = s.factory()(**{**s.kwargs, **overrides})
    env.spec_id = env_id  # type: ignore[attr-defined]  # lets wrappers and datasets name the task
    if seed is not None:
        env.reset(seed=seed)
        env.action_space.seed(seed)
    return env
