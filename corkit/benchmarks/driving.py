"""Driving-task throughput against highway-env's own ``step`` in the same run, and where time goes.

For each highway-env task (``highway-safe``, ``merge-safe``) two envs are stepped with the same
pre-drawn actions (acceleration uniform in [−0.5, 1], steering uniform in ±0.03 so that the car
mostly stays on the road), resetting whenever an episode ends:

* the corkit task as ``corkit.envs.make`` builds it (off-road protocol included);
* the **raw reference**: highway-env's own env class with the *same* simulator config (continuous
  actions, 10 Hz, one 0.1 s frame per step, same lanes and traffic), stepped through its own
  ``step()`` — its pandas Kinematics observation, its reward and info. For the merge this is
  ``MergeSim``, merge-v0 with the continuous-action reward fix (stock merge-v0 raises). Stock
  highway-env ends an episode at a crash, so the raw env also pays resets that the task does not.

Both do the same simulation work per step, so ``ratio`` = task steps/s ÷ raw steps/s says what
corkit's own per-step work (observation, cost, towing, traffic recycling) costs or saves. As
context, stock ``highway-fast-v0`` with continuous actions (1 Hz: five 0.2 s frames per step) is
timed too (``frames/s`` compares simulated frames). Work is split into ``rounds``; each round runs
every env one after another, and a rate is the best round's (the least disturbed; the all-rounds
rate is beside it).

The profile (cProfile over ``profile_steps`` steps of each task and of its raw env) groups
cumulative time into: traffic decisions (IDM/MOBIL, ``Road.act``), dynamics and collision checks
(``Road.step``), the observation, corkit's crash/traffic bookkeeping, return-to-start restores,
resets and the rest. highway-env is pure Python: nearly all of a step is the IDM/MOBIL loop, whose
neighbour search is O(vehicles²).
"""

from __future__ import annotations

import cProfile
import importlib.util
import os
import pstats
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from corkit.errors import CorkitError

DRIVING_TASKS = ("highway-safe", "merge-safe")


@dataclass
class DrivingBenchConfig:
    steps: int = 3000  # per env
    tasks: list[str] | None = None  # default: both highway-env tasks
    rounds: int = 3
    profile_steps: int = 600  # 0: no profile
    seed: int = 0
    context: bool = True  # also time stock highway-fast-v0 (1 Hz, 5 frames per step)


# --------------------------------------------------------------------------- envs


def _actions(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.stack([rng.uniform(-0.5, 1.0, n), rng.uniform(-0.03, 0.03, n)], axis=1).astype(np.float32)


def _task_env(task: str, seed: int):
    from corkit.envs.registry import make

    return make(task, seed=seed)


def _raw_env(task: str, seed: int):
    from highway_env.envs.highway_env import HighwayEnvFast

    from corkit.envs.driving import highway

    kind = "highway" if task == "highway-safe" else "merge"
    config = highway.sim_config(kind, **highway.DEFAULTS)
    config.pop("road_length", None)  # a stock key set only: highway-env's 10 km road
    env = HighwayEnvFast(config=config) if kind == "highway" else highway.MergeSim(config=config)
    env.reset(seed=seed)
    return env


def _stock_fast_env(seed: int):
    from highway_env.envs.highway_env import HighwayEnvFast

    env = HighwayEnvFast(config={"action": {"type": "ContinuousAction"}})
    env.reset(seed=seed)
    return env


class _Timed:
    """An env stepped chunk by chunk; keeps the best chunk rate and the totals."""

    def __init__(self, env, frames_per_step: int):
        self.env, self.frames_per_step = env, frames_per_step
        self.steps = self.resets = 0
        self.seconds = self.best = 0.0

    def run(self, actions: np.ndarray) -> None:
        step, reset = self.env.step, self.env.reset
        t0 = time.perf_counter()
        for a in actions:
            out = step(a)
            if out[2] or out[3]:
                reset()
                self.resets += 1
        dt = time.perf_counter() - t0
        self.steps += len(actions)
        self.seconds += dt
        self.best = max(self.best, len(actions) / max(dt, 1e-12))

    def row(self, name: str) -> dict:
        rate_all = self.steps / max(self.seconds, 1e-12)
        return {"env": name, "steps_per_s": self.best, "steps_per_s_all_rounds": rate_all,
                "frames_per_s": self.best * self.frames_per_step, "resets": self.resets}


# --------------------------------------------------------------------------- profile

_BUCKETS = (  # (label, file suffix, function names): cumulative time of those functions
    ("traffic decisions (IDM/MOBIL, Road.act)", "highway_env/road/road.py", ("act",)),
    ("dynamics + collision checks (Road.step)", "highway_env/road/road.py", ("step",)),
    ("observation (corkit numpy)", "corkit/envs/driving/scene.py", ("observe",)),
    ("observation (highway-env pandas Kinematics)", "highway_env/envs/common/observation.py", ("observe",)),
    ("reward + info (highway-env)", "highway_env/envs/", ("_reward", "_info")),
    ("crash towing (corkit)", "corkit/envs/driving/scene.py", ("resolve_crash",)),
    ("traffic recycling (corkit)", "corkit/envs/driving/scene.py", ("recycle",)),
    ("return to start (snapshot restore)", "corkit/envs/driving/scene.py", ("restore",)),
    ("resets", "highway_env/envs/common/abstract.py", ("reset",)),
)


def profile_env(env, actions: np.ndarray) -> dict[str, float]:
    """Fractions of the time spent stepping ``env`` through ``actions``, by bucket (+ "other")."""
    prof = cProfile.Profile()
    prof.enable()
    t0 = time.perf_counter()
    for a in actions:
        out = env.step(a)
        if out[2] or out[3]:
            env.reset()
    total = time.perf_counter() - t0
    prof.disable()
    stats = pstats.Stats(prof).stats  # (file, line, function) → (cc, nc, tt, ct, callers)
    profiled = sum(v[2] for v in stats.values()) or total  # the profiler-inflated total
    out = {}
    for label, where, funcs in _BUCKETS:
        ct = sum(v[3] for (f, _, name), v in stats.items() if name in funcs and where in f.replace(os.sep, "/"))
        if ct > 0:
            out[label] = ct / profiled
    out["other (Python glue, corkit reward/cost, wrapper)"] = max(0.0, 1.0 - sum(out.values()))
    return out


# --------------------------------------------------------------------------- the bench


def _check(cfg: DrivingBenchConfig) -> list[str]:
    if cfg.steps < 1 or cfg.rounds < 1 or cfg.profile_steps < 0:
        raise CorkitError("bench driving: steps and rounds must be positive, profile steps non-negative")
    tasks = list(cfg.tasks) if cfg.tasks else list(DRIVING_TASKS)
    bad = [t for t in tasks if t not in DRIVING_TASKS]
    if bad:
        raise CorkitError(f"bench driving measures the highway-env tasks; '{bad[0]}' is not one "
                          f"(choose from {', '.join(DRIVING_TASKS)})")
    if importlib.util.find_spec("highway_env") is None:
        raise CorkitError("bench driving needs highway-env; install it with: pip install 'corkit[driving]'")
    return tasks


def _pair_rows(task: str, timed: dict[str, _Timed]) -> list[dict]:
    """The raw reference's row and the task's, with the task's ratios."""
    task_row, raw_row = timed[task].row(task), timed[f"raw:{task}"].row(f"raw highway-env ({task} config)")
    task_row["ratio_vs_raw"] = task_row["steps_per_s"] / max(raw_row["steps_per_s"], 1e-12)
    task_row["ratio_vs_raw_all_rounds"] = (task_row["steps_per_s_all_rounds"]
                                          / max(raw_row["steps_per_s_all_rounds"], 1e-12))
    raw_row["ratio_vs_raw"] = raw_row["ratio_vs_raw_all_rounds"] = 1.0
    return [raw_row, task_row]


def run_driving_bench(cfg: DrivingBenchConfig, on_progress: Callable[[int], None] | None = None) -> dict:
    """Steps/s of each task and of its raw highway-env env; ratio; profile summaries."""
    tasks = _check(cfg)
    load_before = os.getloadavg()[0]
    timed: dict[str, _Timed] = {}
    for t in tasks:
        timed[t] = _Timed(_task_env(t, cfg.seed), 1)
        timed[f"raw:{t}"] = _Timed(_raw_env(t, cfg.seed), 1)
    if cfg.context:
        timed["raw:highway-fast-v0"] = _Timed(_stock_fast_env(cfg.seed), 5)
    actions = _actions(cfg.steps, cfg.seed)
    bounds = np.linspace(0, cfg.steps, min(cfg.rounds, cfg.steps) + 1).astype(int)
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        for runner in timed.values():
            runner.run(actions[lo:hi])
            if on_progress is not None:
                on_progress(hi - lo)
    rows = [row for t in tasks for row in _pair_rows(t, timed)]
    if cfg.context:
        rows.append(timed["raw:highway-fast-v0"].row("stock highway-fast-v0 (1 Hz, 5 frames/step)"))
    profiles = {}
    if cfg.profile_steps:
        prof_actions = _actions(cfg.profile_steps, cfg.seed + 1)
        for t in tasks:
            profiles[t] = profile_env(timed[t].env, prof_actions)
            profiles[f"raw highway-env ({t} config)"] = profile_env(timed[f"raw:{t}"].env, prof_actions)
    for runner in timed.values():
        runner.env.close()
    return {
        "steps": cfg.steps, "rounds": cfg.rounds, "rows": rows,
        "ratios": {r["env"]: r["ratio_vs_raw"] for r in rows if r["env"] in tasks}, "profiles": profiles,
        "load_avg_before": load_before, "load_avg_after": os.getloadavg()[0], "cpu_count": os.cpu_count(),
    }


def format_driving_bench(result: dict) -> str:
    """Plain-text table of a :func:`run_driving_bench` result (rates, ratios, profile shares)."""
    lines = [f"{'env':48s} {'steps/s':>9s} {'all rounds':>10s} {'frames/s':>9s} {'resets':>6s} {'ratio':>6s}"]
    for r in result["rows"]:
        ratio = f"{r['ratio_vs_raw']:.2f}" if "ratio_vs_raw" in r else "-"
        lines.append(f"{r['env']:48s} {r['steps_per_s']:9.0f} {r['steps_per_s_all_rounds']:10.0f} "
                     f"{r['frames_per_s']:9.0f} {r['resets']:6d} {ratio:>6s}")
    for name, shares in result["profiles"].items():
        lines.append(f"where the time goes: {name}")
        for label, share in sorted(shares.items(), key=lambda kv: -kv[1]):
            lines.append(f"  {share * 100:5.1f} %  {label}")
    lines.append(f"load average {result['load_avg_before']:.2f} → {result['load_avg_after']:.2f} "
                 f"on {result['cpu_count']} CPUs")
    return "\n".join(lines)


if __name__ == "__main__":
    print(format_driving_bench(run_driving_bench(DrivingBenchConfig())))
