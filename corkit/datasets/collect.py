"""Recording demonstrations: run an action source in an env and write the episodes as a version.

Action sources (one per collect):

* a scripted **controller** (``corkit.envs.controllers.make_controller``; honest stand-ins for
  trained experts, e.g. ``greedy`` / ``cautious``);
* a trained **policy** (``corkit.training.load_policy(path)``, passed in as ``policy_loader``; it must have been
  trained on the same env with the same observation size);
* a **human** at the keyboard (:mod:`corkit.datasets.teleop`).

Episode ``i`` of a collect is reset with seed ``seed + i`` (a discarded teleop episode uses up
its seed), so every episode can be replayed on its own; the seed is stored with it. Actions are
clipped to the action space before ``env.step`` and stored as sent. An episode ends when the
env terminates or truncates, or after the task's episode length (then it counts as truncated).

Crash safety comes from the writer (see :mod:`corkit.datasets.catalog`): finished episodes are
journaled as they end and committed as one new version at the end, on Ctrl-C, on an env or
policy failure, or after a kill -9 by the next corkit process that opens the dataset.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from corkit.datasets import lerobot as fmt
from corkit.datasets.api import Dataset
from corkit.datasets.catalog import open_catalog
from corkit.envs import step_cv
from corkit.errors import CorkitError


@dataclass
class CollectConfig:
    """Everything one collect needs; the CLI options map onto it one to one."""

    expert: str  # reward | safe | human (or the task strings reward_expert / safe_expert)
    env_id: str
    episodes: int
    dataset: str
    root: str | Path | None = None
    seed: int = 0
    controller: str | None = None  # a scripted controller of the env's family …
    policy: str | Path | None = None  # … or a training run / checkpoint (not for human)
    # How ``policy`` becomes an actor: ``corkit.training.load_policy``, handed in by the caller
    # (datasets sit below training in the layers, so this module cannot import it).
    policy_loader: Callable[[str | Path], Any] | None = None
    deterministic: bool = True  # policy: act with the mean action
    max_steps: int | None = None  # per-episode cap; default the task's episode length
    fps: int | None = None  # the dataset's fps; default from the env (1/dt) or 10
    teleop_fps: float = 20.0  # human: pace of the teleop window (0 = no waiting)
    teleop_script: Callable[[int], list] | None = None  # human: injected key events per frame
    fresh: bool = False  # the new version holds only these episodes, not the previous version's


@dataclass
class Source:
    """What produces the actions, and how the episodes will record it."""

    act: Callable[[np.ndarray], np.ndarray]
    reset: Callable[[], None]
    controller: str = ""
    policy_id: str = ""
    policy_hash: str = ""
    teleop: Any = None  # the KeyboardTeleop for human sessions
    close: Callable[[], None] = lambda: None


def _check_config(cfg: CollectConfig) -> str:
    task = fmt.expert_task(cfg.expert)
    if cfg.episodes < 1:
        raise CorkitError(f"--episodes must be at least 1 (got {cfg.episodes})")
    if task == "human":
        if cfg.controller or cfg.policy:
            raise CorkitError("--expert human records the keyboard; drop --controller/--policy")
    elif bool(cfg.controller) == bool(cfg.policy):
        raise CorkitError(f"--expert {cfg.expert} needs exactly one action source: "
                          f"--controller NAME ({_controller_hint(cfg.env_id)}) or "
                          f"--policy RUN_DIR_OR_CHECKPOINT (a training run)")
    return task


def _controller_hint(env_id: str) -> str:
    """``greedy or cautious for point-goal1`` — the scripted controllers a task offers."""
    from corkit.envs.controllers import names

    known = names(env_id)  # an unknown task id is the first thing to fix: its error says so
    if not known:
        return f"none for {env_id}"
    return f"{', '.join(known[:-1])} or {known[-1]} for {env_id}" if len(known) > 1 else f"{known[0]} for {env_id}"


def _env_fps(env) -> int:
    fps = env.metadata.get("render_fps") if hasattr(env, "metadata") else None
    if not fps:
        u = env.unwrapped
        dt = getattr(u, "dt", None)
        if not dt and hasattr(u, "model") and hasattr(u, "frame_skip"):  # MuJoCo convention
            dt = float(u.model.opt.timestep) * int(u.frame_skip)
        fps = round(1.0 / dt) if dt else 10
    return max(1, int(round(float(fps))))


def _policy_source(cfg: CollectConfig, obs_dim: int) -> Source:
    if cfg.policy_loader is None:
        raise ValueError("CollectConfig.policy needs a policy_loader (corkit.training.load_policy)")
    policy = cfg.policy_loader(cfg.policy)
    if getattr(policy, "env_id", cfg.env_id) != cfg.env_id:
        raise CorkitError(f"policy {cfg.policy} was trained on env '{policy.env_id}', not "
                          f"'{cfg.env_id}'; pass --env {policy.env_id} or another policy")
    if int(getattr(policy, "obs_dim", obs_dim)) != obs_dim:
        raise CorkitError(f"policy {cfg.policy} expects {policy.obs_dim}-dim observations but env "
                          f"'{cfg.env_id}' gives {obs_dim}")
    return Source(act=lambda obs: policy.act(obs, deterministic=cfg.deterministic),
                  reset=getattr(policy, "reset", lambda: None),
                  policy_id=str(getattr(policy, "policy_id", cfg.policy)),
                  policy_hash=str(getattr(policy, "content_hash", "")))


def make_source(cfg: CollectConfig, env, obs_dim: int) -> Source:
    if cfg.controller:
        from corkit.envs.controllers import make_controller

        ctrl = make_controller(cfg.controller, cfg.env_id)
        return Source(act=ctrl.act, reset=ctrl.reset, controller=ctrl.name)
    if cfg.policy:
        return _policy_source(cfg, obs_dim)
    from corkit.datasets.teleop import KeyboardTeleop

    teleop = KeyboardTeleop(env, cfg.env_id, fps=cfg.teleop_fps, script=cfg.teleop_script)
    return Source(act=teleop.act, reset=teleop.reset, controller="keyboard", teleop=teleop,
                  close=teleop.close)


def run_episode(env, source: Source, *, seed: int, max_steps: int, act_dim: int,
                low: np.ndarray, high: np.ndarray) -> tuple[str, dict[str, Any]]:
    """One episode → ("done" | "discard" | "stop", recorded arrays)."""
    obs, _ = env.reset(seed=seed)
    source.reset()
    if source.teleop is not None:
        source.teleop.begin_episode(seed)
    states, actions, rewards, costs, violations = [], [], [], [], []
    success = terminated = truncated = False
    for _ in range(max_steps):
        raw = source.act(np.asarray(obs))
        if source.teleop is not None and source.teleop.command:
            return source.teleop.command, {}
        action = np.asarray(raw, dtype=np.float32).reshape(-1)
        if action.shape != (act_dim,):
            raise CorkitError(f"the action source returned an action of shape {action.shape}; "
                              f"env '{getattr(env, 'spec_id', '?')}' expects ({act_dim},)")
        action = np.clip(action, low, high)
        next_obs, reward, terminated, truncated, info = env.step(action)
        if "cost" not in info:
            raise CorkitError(f"env '{getattr(env, 'spec_id', '?')}' returned no info['cost'] "
                              "(not a SafeEnv); it cannot be recorded")
        states.append(np.asarray(obs, dtype=np.float32).reshape(-1))
        actions.append(action)
        rewards.append(float(reward))
        costs.append(float(info["cost"]))
        violations.append(step_cv(info))  # a contact termination counts the steps it cut off
        success = success or bool(info.get("success", False))
        if source.teleop is not None:
            source.teleop.observe(float(reward), float(info["cost"]), int(info.get("violation", 0)))
        obs = next_obs
        if terminated or truncated:
            break
    else:
        truncated = True  # the episode-length cap ended it
    return "done", {
        "states": np.stack(states), "actions": np.stack(actions),
        "rewards": np.asarray(rewards, np.float32), "costs": np.asarray(costs, np.float32),
        "violations": np.asarray(violations, np.int64),
        "final_state": np.asarray(obs, dtype=np.float32).reshape(-1),
        "terminated": bool(terminated), "truncated": bool(truncated and not terminated),
        "success": success,
    }


def collect(cfg: CollectConfig, *, on_start: Callable[[], None] | None = None,
            on_episode: Callable[[dict[str, Any]], None] | None = None) -> Dataset:
    """Record ``cfg.episodes`` episodes into the next version of ``cfg.dataset``; return it.

    Everything that can be checked is checked before anything is written (expert kind,
    action source, env, policy/env match, dataset/env match); ``on_start`` is called once those
    checks passed, ``on_episode`` with each kept episode's summary (``episode``, ``return``,
    ``cost``, ``violations``, ``length``, …).
    """
    from corkit.envs import make, spec

    task = _check_config(cfg)
    env_spec = spec(cfg.env_id)
    env = make(cfg.env_id)
    source = None
    try:
        obs_dim = int(np.prod(env.observation_space.shape))
        act_dim = int(np.prod(env.action_space.shape))
        low = np.broadcast_to(np.asarray(env.action_space.low, np.float32).reshape(-1), (act_dim,))
        high = np.broadcast_to(np.asarray(env.action_space.high, np.float32).reshape(-1), (act_dim,))
        max_steps = int(cfg.max_steps or env_spec.max_episode_steps)
        source = make_source(cfg, env, obs_dim)
        catalog = open_catalog(cfg.root)
        with catalog.writer(cfg.dataset, env_id=cfg.env_id, obs_dim=obs_dim, act_dim=act_dim,
                            fps=cfg.fps or _env_fps(env), source=f"collect --expert {cfg.expert}",
                            fresh=cfg.fresh) as w:
            kept, attempt = 0, 0
            if on_start is not None:
                on_start()
            while kept < cfg.episodes:
                seed = cfg.seed + attempt
                attempt += 1
                outcome, rec = run_episode(env, source, seed=seed, max_steps=max_steps,
                                           act_dim=act_dim, low=low, high=high)
                if outcome == "stop":
                    break
                if outcome == "discard":
                    continue
                ep = fmt.Episode(**rec, expert=task, env_id=cfg.env_id, seed=seed,
                                 controller=source.controller, policy_id=source.policy_id,
                                 policy_hash=source.policy_hash)
                label = (f"episode {kept} of this collect (episode_index {w.base_episodes + kept}, "
                         f"seed {seed})")
                summary = w.add_episode(ep, label=label)
                kept += 1
                if on_episode is not None:
                    on_episode({"episode": kept, **summary})
            if kept == 0:
                raise CorkitError("no episode was finished; nothing written")
        return Dataset(catalog.path(cfg.dataset, w.version), name=cfg.dataset, version=w.version)
    finally:
        if source is not None:
            source.close()
        env.close()
