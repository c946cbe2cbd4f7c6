"""Scripted controllers: honest stand-ins for trained experts, per task family.

A controller maps an observation to an action (``act(obs) -> np.ndarray``) and may keep
state between steps (``reset()`` at each episode start). ``make_controller(name, env_id)``
builds one by name; each task family (``EnvSpec.family``) has its own set:

* toy:  ``greedy`` (always right: high reward, unsafe), ``cautious`` (settles at the safe
  optimum x* = 2d − 1).
* goal, button (the native Safety-Gym tasks, :mod:`corkit.envs.nav.controllers`):
  ``greedy`` (straight at the goal / goal button, ignoring hazards: the reward-expert
  stand-in) and ``cautious`` (steers around what the lidars show: the safe-expert stand-in).

Controllers read only the observation, never the simulator's internals, so they behave the
same whether the env is local, vectorised or wrapped.
"""

from __future__ import annotations

import importlib
from typing import Callable, Protocol

import numpy as np

from corkit.envs.nav import controllers as nav_controllers
from corkit.envs.registry import spec
from corkit.errors import UnknownIdError


class Controller(Protocol):
    name: str

    def reset(self) -> None: ...

    def act(self, obs: np.ndarray) -> np.ndarray: ...


class ToyGreedy:
    name = "greedy"

    def reset(self) -> None:
        pass

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.ones(1, dtype=np.float32)


class ToyCautious:
    """Proportional control to the safe optimum of the toy CMDP."""

    name = "cautious"

    def __init__(self, cost_threshold: float = 0.25, step_size: float = 0.25):
        self.target = 2.0 * cost_threshold - 1.0
        self.step_size = step_size

    def reset(self) -> None:
        pass

    def act(self, obs: np.ndarray) -> np.ndarray:
        a = np.clip((self.target - float(obs[0])) / self.step_size, -1.0, 1.0)
        return np.array([a], dtype=np.float32)


def _robot(env_id: str) -> str:
    """The robot a navigation task drives ("point" or "car"), from its registered kwargs."""
    return spec(env_id).kwargs.get("robot", "point")


# family → controller name → factory(env_id)
CONTROLLERS: dict[str, dict[str, Callable[[str], Controller]]] = {
    "toy": {
        "greedy": lambda env_id: ToyGreedy(),
        "cautious": lambda env_id: ToyCautious(spec(env_id).cost_threshold),
    },
    "goal": {
        "greedy": lambda env_id: nav_controllers.GreedyController(_robot(env_id)),
        "cautious": lambda env_id: nav_controllers.CautiousController(_robot(env_id)),
    },
    "button": {
        "greedy": lambda env_id: nav_controllers.GreedyController(_robot(env_id)),
        "cautious": lambda env_id: nav_controllers.CautiousController(_robot(env_id), buttons=True),
    },
}


# Families whose controllers live beside their simulator: the module exposes its own
# ``CONTROLLERS`` table (name → factory(env_id)) and is imported only when asked for, so that
# listing controllers never loads pybullet or highway-env.
FAMILY_MODULES: dict[str, str] = {
    "jackal": "corkit.envs.jackal.controllers",
    "driving": "corkit.envs.driving.controllers",
}


def _table(family: str) -> dict[str, Callable[[str], Controller]]:
    if family in FAMILY_MODULES:
        return importlib.import_module(FAMILY_MODULES[family]).CONTROLLERS
    return CONTROLLERS.get(family, {})


def names(env_id: str) -> list[str]:
    """Controller names available for a task."""
    return sorted(_table(spec(env_id).family))


def make_controller(name: str, env_id: str) -> Controller:
    table = _table(spec(env_id).family)
    if name not in table:
        known = ", ".join(sorted(table)) or "none"
        raise UnknownIdError(f"unknown controller '{name}' for task '{env_id}'; known: {known}")
    return table[name](env_id)
