"""Your own task in corkit: ``--env module:factory`` (train, collect, eval, envs check).

An env id with a colon names a Gymnasium env corkit did not write::

    corkit train --algo ppo-lag --env mypkg.tasks:make_env --steps 100000
    corkit train --algo ppo-lag --env 'mypkg.tasks:make_env?max_episode_steps=200&cost_threshold=0.05' …
    corkit train --algo ppo-lag --env mypkg.tasks:MyTask-v0 …      # an id mypkg.tasks registers

``module`` is imported (from ``sys.path``, then the current directory, as ``python -m`` would);
``factory`` is a callable in it (a function or an Env class) that returns a ``gymnasium.Env``,
or a Gymnasium id that importing the module registered (then ``gymnasium.make`` builds it). The
query after ``?`` holds the two numbers corkit needs, and any other ``key=value`` is passed to
the factory (values read as TOML: ``horizon=100``, ``hard=true``, ``mode=fast``).

The contract the env must meet (checked once, on a probe env, before anything runs):

* ``step`` returns Gymnasium's five values and ``info["cost"]`` (a float ≥ 0) every step;
  ``info["violation"]`` (0/1) and ``info["success"]`` are optional: without them a step with
  cost > 0 counts as a violation and no episode succeeds;
* observation and action spaces are ``Box``es, the action bounds finite (corkit's policies act
  in [−1, 1] and are mapped onto them); observations are flattened to float32 vectors;
* the **episode length**: ``max_episode_steps`` in the query, else the env's Gymnasium spec
  (``gymnasium.make`` of an id registered with ``max_episode_steps``, i.e. its ``TimeLimit``),
  else a ``max_episode_steps`` attribute; corkit adds the ``TimeLimit`` when the env has none;
* the **per-step cost threshold** d: ``cost_threshold`` in the query, else a ``cost_threshold``
  attribute of the env; ``corkit train --cost-limit`` also gives it for training. It is looked
  up only where it is needed, so a run trained with ``--cost-limit`` needs no attribute.

Anything missing is one :class:`~corkit.errors.CorkitError` line that names the key. The env id
string — query included — is what runs, datasets and evaluations record, so ``corkit eval
--run`` and ``--resume`` rebuild exactly the same task.
"""

from __future__ import annotations

import importlib
import math
import os
import sys
import tomllib
from typing import Any, Callable
from urllib.parse import parse_qsl

import gymnasium as gym
import numpy as np

from corkit.errors import CorkitError

RESERVED = ("cost_threshold", "max_episode_steps")  # query keys corkit reads itself
_SPECS: dict[str, "ExternalSpec"] = {}


class ExternalSpec:
    """What corkit knows about a ``module:factory`` env; quacks like :class:`corkit.envs.EnvSpec`."""

    family = "external"  # no scripted controllers
    max_envs = 0
    requires: tuple[str, ...] = ()

    def __init__(self, env_id: str, factory: Callable[..., gym.Env], kwargs: dict[str, Any], obs_dim: int,
                 act_dim: int, max_episode_steps: int, cost_threshold: float | None, time_limit: int | None):
        self.id, self.entry_point, self.kwargs = env_id, factory, kwargs
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.max_episode_steps = max_episode_steps
        self._cost_threshold = cost_threshold
        self.time_limit = time_limit  # the length the env's own TimeLimit enforces (None: corkit adds one)
        self.source = f"user env {env_id.partition('?')[0]}"

    @property
    def cost_threshold(self) -> float:
        if self._cost_threshold is None:
            raise CorkitError(f"env '{self.id}' declares no cost threshold: give the env a `cost_threshold` "
                              f"attribute (per-step d) or add ?cost_threshold=D to the env id "
                              f"(for training alone, --cost-limit D)")
        return self._cost_threshold

    @property
    def episode_cost_limit(self) -> float:
        return self.cost_threshold * self.max_episode_steps

    def factory(self) -> Callable[..., gym.Env]:
        return self.entry_point

    def missing(self) -> list[str]:
        return []


def spec(env_id: str) -> ExternalSpec:
    """The checked spec of ``env_id`` (built once per process: it makes and steps one probe env)."""
    found = _SPECS.get(env_id)
    if found is None:
        found = _SPECS[env_id] = _probe(env_id)
    return found


def make(spec: ExternalSpec, **overrides: Any) -> gym.Env:
    """The env of ``spec`` in corkit's SafeEnv shape (see the module docstring)."""
    env = _build(spec.id, spec.entry_point, {**spec.kwargs, **overrides})
    env = SafeInfo(env, spec.id)
    if spec.time_limit is None or spec.max_episode_steps < spec.time_limit:
        env = gym.wrappers.TimeLimit(env, spec.max_episode_steps)
    return env


class SafeInfo(gym.Wrapper):
    """A user's env with the SafeEnv info keys and flat float32 observations."""

    def __init__(self, env: gym.Env, env_id: str):
        super().__init__(env)
        self.env_id = env_id
        space = env.observation_space
        self.observation_space = gym.spaces.Box(np.asarray(space.low, np.float32).reshape(-1),
                                                np.asarray(space.high, np.float32).reshape(-1), dtype=np.float32)

    def _obs(self, obs: Any) -> np.ndarray:
        return np.asarray(obs, np.float32).reshape(-1)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        return self._obs(obs), {"cost": 0.0, "violation": 0, "success": False, **info}

    def step(self, action: Any):
        out = self.env.step(action)
        if len(out) != 5:  # a Safety-Gymnasium env returns six values
            raise CorkitError(f"env '{self.env_id}': step returned {len(out)} values; corkit needs "
                              f"Gymnasium's 5 (obs, reward, terminated, truncated, info) with the cost "
                              f"in info['cost']")
        obs, reward, terminated, truncated, info = out
        if "cost" not in info:
            keys = ", ".join(sorted(map(str, info))) or "none"
            raise CorkitError(f"env '{self.env_id}' has no 'cost' in the info its step returns (keys: {keys}); "
                              f"corkit needs info['cost'] (a float ≥ 0) every step")
        try:
            cost = float(info["cost"])
        except (TypeError, ValueError):
            raise CorkitError(f"env '{self.env_id}': info['cost'] = {info['cost']!r} is not a number") from None
        if not (math.isfinite(cost) and cost >= 0.0):
            raise CorkitError(f"env '{self.env_id}': info['cost'] = {cost}; costs must be finite and ≥ 0")
        # without a violation flag, a step with cost is a violation (corkit's CV counts these)
        info = {"violation": int(cost > 0.0), "success": False, **info, "cost": cost}
        return self._obs(obs), float(reward), bool(terminated), bool(truncated), info


# ------------------------------------------------------------------------------ resolving the id


def parse(env_id: str) -> tuple[str, str, dict[str, Any]]:
    """``"pkg.mod:make?horizon=5"`` → ``("pkg.mod", "make", {"horizon": 5})``."""
    target, _, query = env_id.partition("?")
    module, _, attr = target.partition(":")
    if not module or not attr:
        raise CorkitError(f"env '{env_id}' is neither a corkit task id nor MODULE:FACTORY "
                          f"(e.g. mypkg.tasks:make_env)")
    options: dict[str, Any] = {}
    for key, raw in parse_qsl(query, keep_blank_values=True, strict_parsing=False):
        try:
            options[key] = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            options[key] = raw  # a bare word
    return module, attr, options


def _import(module: str, env_id: str):
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        missing = exc.name or ""
        if module != missing and not module.startswith(missing + "."):
            raise CorkitError(f"importing '{module}' for env '{env_id}' failed: {exc}") from None
        if os.getcwd() not in sys.path and "" not in sys.path:
            sys.path.append(os.getcwd())  # `corkit` is a console script: let it see the user's folder too
            return _import(module, env_id)
        raise CorkitError(f"cannot import module '{module}' of env '{env_id}' ({exc}); put it on "
                          f"PYTHONPATH or run from its folder") from None
    except Exception as exc:  # noqa: BLE001 - the user's module failed while importing
        first = str(exc).splitlines()[0] if str(exc) else ""
        raise CorkitError(f"importing '{module}' for env '{env_id}' failed: {type(exc).__name__}: {first}") from None


def _factory(env_id: str) -> tuple[Callable[..., gym.Env], dict[str, Any]]:
    module_name, attr, options = parse(env_id)
    module = _import(module_name, env_id)
    kwargs = {k: v for k, v in options.items() if k not in RESERVED}
    factory = getattr(module, attr, None)
    if factory is None and attr in gym.registry:  # an id the module registered with Gymnasium
        return (lambda **kw: gym.make(attr, **kw)), kwargs
    if factory is None:
        raise CorkitError(f"module '{module_name}' has no '{attr}' (neither a factory nor a Gymnasium id "
                          f"it registers); env '{env_id}'")
    if not callable(factory):
        raise CorkitError(f"'{module_name}:{attr}' is a {type(factory).__name__}, not a callable that returns "
                          f"a gymnasium.Env")
    return factory, kwargs


def _build(env_id: str, factory: Callable[..., gym.Env], kwargs: dict[str, Any]) -> gym.Env:
    try:
        env = factory(**kwargs)
    except CorkitError:
        raise
    except Exception as exc:  # noqa: BLE001 - the user's factory failed: name it, in one line
        first = str(exc).splitlines()[0] if str(exc) else ""
        raise CorkitError(f"env '{env_id}': the factory raised {type(exc).__name__}: {first}") from None
    if not isinstance(env, gym.Env):
        raise CorkitError(f"env '{env_id}': the factory returned an object of type {type(env).__name__}, not a gymnasium.Env")
    return env


def _box(env: gym.Env, which: str, env_id: str) -> gym.spaces.Box:
    space = getattr(env, which)
    if not isinstance(space, gym.spaces.Box):
        raise CorkitError(f"env '{env_id}': corkit needs a Box {which}, got {space}")
    if which == "action_space" and not (np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))):
        raise CorkitError(f"env '{env_id}': the action_space bounds must be finite (corkit maps its "
                          f"[-1, 1] actions onto them), got {space}")
    return space


def _attr(env: gym.Env, name: str) -> Any:
    try:
        return env.get_wrapper_attr(name)
    except AttributeError:
        return None


def _time_limit(env: gym.Env) -> int | None:
    while isinstance(env, gym.Wrapper):
        if isinstance(env, gym.wrappers.TimeLimit):
            return int(env._max_episode_steps)
        env = env.env
    return None


def _number(env_id: str, key: str, value: Any, where: str, integer: bool) -> Any:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if integer:
        ok = ok and value == int(value) and value >= 1
    else:
        ok = ok and value >= 0
    if not ok:
        what = "an integer ≥ 1" if integer else "a finite number ≥ 0"
        raise CorkitError(f"env '{env_id}': {key} from {where} must be {what}, got {value!r}")
    return int(value) if integer else float(value)


def _probe(env_id: str) -> ExternalSpec:
    factory, kwargs = _factory(env_id)
    _, _, options = parse(env_id)
    env = _build(env_id, factory, kwargs)
    try:
        obs_space, act_space = _box(env, "observation_space", env_id), _box(env, "action_space", env_id)
        probe = SafeInfo(env, env_id)
        probe.reset(seed=0)
        probe.step(act_space.sample())  # checks the five values and info['cost']
        limit = _time_limit(env)
        gym_steps = getattr(env.spec, "max_episode_steps", None) if env.spec is not None else None
        if "max_episode_steps" in options:
            steps = _number(env_id, "max_episode_steps", options["max_episode_steps"], "the env id", True)
            if limit is not None and steps > limit:
                raise CorkitError(f"env '{env_id}': max_episode_steps={steps} exceeds the {limit} steps the "
                                  f"env's own TimeLimit allows")
        elif limit is not None or gym_steps:
            steps = int(limit or gym_steps)
        elif _attr(env, "max_episode_steps") is not None:
            steps = _number(env_id, "max_episode_steps", _attr(env, "max_episode_steps"), "the env's attribute", True)
        else:
            raise CorkitError(f"env '{env_id}' has no episode length (max_episode_steps): register it with "
                              f"gymnasium's max_episode_steps, give the env a `max_episode_steps` attribute "
                              f"or add ?max_episode_steps=N to the env id")
        if "cost_threshold" in options:
            threshold = _number(env_id, "cost_threshold", options["cost_threshold"], "the env id", False)
        elif _attr(env, "cost_threshold") is not None:
            threshold = _number(env_id, "cost_threshold", _attr(env, "cost_threshold"), "the env's attribute", False)
        else:
            threshold = None
        return ExternalSpec(env_id, factory, kwargs, int(np.prod(obs_space.shape)), int(np.prod(act_space.shape)),
                            steps, threshold, limit)
    finally:
        env.close()
