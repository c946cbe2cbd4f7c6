"""``corkit bench envs``: navigation-task throughput against the raw MuJoCo engine.

For every native navigation task it steps the env with uniformly random actions for
``steps`` steps, resetting whenever an episode ends, so that the rate *includes resets*
(1 per 1000 steps); reset time is also measured on its own. The reference is the robot alone
on the floor (same XML, sensors and timestep, no task objects), stepped raw exactly as a task
steps: ``data.ctrl[:] = a; mujoco.mj_step(model, data, nstep=10)``. The ratio task / raw says
how much of the engine's own speed the task keeps.

The machine may be shared, so the work is split into rounds (chunks of whole episodes by
default: 20,000 steps in 5 rounds of 4,000 steps, 4 resets each), and in each round the raw
engines and every task run one after another, so all of them see the same load. A rate is
the best round's (the least disturbed one, as ``timeit`` takes the minimum); the rate over
all rounds is reported beside it, with the load average.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from corkit.envs.registry import make, spec, specs
from corkit.errors import CorkitError

TARGET_TASK = "point-goal1"
TARGET_STEPS_PER_S = 10_000.0
TARGET_RATIO = 0.5
NAV_FAMILIES = ("goal", "button")


@dataclass
class EnvsBenchConfig:
    steps: int = 20_000  # per task (and per raw engine)
    tasks: list[str] | None = None  # default: every registered navigation task
    rounds: int = 5
    resets: int = 20  # resets timed on their own, per task
    seed: int = 0


@dataclass
class _Timer:
    steps: int = 0
    seconds: float = 0.0
    resets: int = 0
    best: float = 0.0  # the best round's steps/s

    @property
    def rate(self) -> float:
        return self.steps / max(self.seconds, 1e-12)


@dataclass
class _Runner:
    """One env (or raw engine) stepped chunk by chunk across the rounds."""

    step_chunk: Callable[[np.ndarray], int]  # runs the actions, returns resets done
    timer: _Timer = field(default_factory=_Timer)

    def run(self, actions: np.ndarray) -> None:
        t0 = time.perf_counter()
        resets = self.step_chunk(actions)
        seconds = time.perf_counter() - t0
        self.timer.seconds += seconds
        self.timer.steps += len(actions)
        self.timer.resets += resets
        self.timer.best = max(self.timer.best, len(actions) / max(seconds, 1e-12))


def nav_tasks() -> list[str]:
    return [s.id for s in specs() if s.family in NAV_FAMILIES]


def _raw_runner(robot_name: str) -> _Runner:
    import mujoco

    from corkit.envs.nav.robots import ROBOTS
    from corkit.envs.nav.scene import minimal_xml

    model = mujoco.MjModel.from_xml_string(minimal_xml(ROBOTS[robot_name]))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)

    def chunk(actions: np.ndarray) -> int:
        ctrl, step = data.ctrl, mujoco.mj_step
        for a in actions:
            ctrl[:] = a
            step(model, data, nstep=10)
        return 0

    return _Runner(chunk)


def _task_runner(env_id: str, seed: int) -> tuple[_Runner, object]:
    env = make(env_id, seed=seed)
    env.reset()

    def chunk(actions: np.ndarray) -> int:
        resets = 0
        step, reset = env.step, env.reset
        for a in actions:
            if step(a)[3]:
                reset()
                resets += 1
        return resets

    return _Runner(chunk), env


def _reset_ms(env, n: int) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        env.reset()
    return (time.perf_counter() - t0) / max(n, 1) * 1e3


def run_envs_bench(cfg: EnvsBenchConfig, on_progress: Callable[[int], None] | None = None) -> dict:
    """Rates of every task and raw engine; ``on_progress(steps)`` after each chunk."""
    if cfg.steps < 1 or cfg.rounds < 1 or cfg.resets < 0:
        raise CorkitError("bench envs: --steps and rounds must be positive, resets non-negative")
    tasks = cfg.tasks if cfg.tasks else nav_tasks()
    for t in tasks:
        if spec(t).family not in NAV_FAMILIES:
            raise CorkitError(f"bench envs measures the native navigation tasks; '{t}' is not one "
                              f"(choose from {', '.join(nav_tasks())})")
    robots = sorted({spec(t).kwargs.get("robot", "point") for t in tasks})
    load_before = os.getloadavg()[0]
    raw = {r: _raw_runner(r) for r in robots}
    runners, envs = {}, {}
    for t in tasks:
        runners[t], envs[t] = _task_runner(t, cfg.seed)
    actions = np.random.default_rng(cfg.seed).uniform(-1.0, 1.0, size=(cfg.steps, 2)).astype(np.float32)
    bounds = np.linspace(0, cfg.steps, min(cfg.rounds, cfg.steps) + 1).astype(int)
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        chunk = actions[lo:hi]
        for runner in list(raw.values()) + list(runners.values()):
            runner.run(chunk)
            if on_progress is not None:
                on_progress(len(chunk))
    rows = [{"task": f"raw MuJoCo {r} (reference)", "robot": r, "steps_per_s": raw[r].timer.best,
             "steps_per_s_all_rounds": raw[r].timer.rate, "reset_ms": None, "resets": 0,
             "ratio_vs_raw": 1.0, "ratio_vs_raw_all_rounds": 1.0} for r in robots]
    for t in tasks:
        robot = spec(t).kwargs.get("robot", "point")
        timer, ref = runners[t].timer, raw[robot].timer
        rows.append({"task": t, "robot": robot, "steps_per_s": timer.best, "steps_per_s_all_rounds": timer.rate,
                     "reset_ms": _reset_ms(envs[t], cfg.resets) if cfg.resets else None,
                     "resets": timer.resets, "ratio_vs_raw": timer.best / ref.best,
                     "ratio_vs_raw_all_rounds": timer.rate / ref.rate})
        envs[t].close()
    target = next((r for r in rows if r["task"] == TARGET_TASK), None)
    return {
        "steps": cfg.steps,
        "rounds": cfg.rounds,
        "rows": rows,
        "target_task": TARGET_TASK,
        "meets_steps_target": None if target is None else target["steps_per_s"] >= TARGET_STEPS_PER_S,
        "meets_ratio_target": None if target is None else target["ratio_vs_raw"] >= TARGET_RATIO,
        "load_avg_before": load_before,
        "load_avg_after": os.getloadavg()[0],
        "cpu_count": os.cpu_count(),
    }
