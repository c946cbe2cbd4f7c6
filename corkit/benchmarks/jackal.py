"""Throughput of ``jackal-goal`` against raw pybullet doing the same engine work.

The env is stepped with uniformly random actions, resetting whenever an episode ends (so the
rate *includes resets*). The reference ("raw") is the same world
(:class:`corkit.envs.jackal.scene.World`) stepped as bare engine calls: per action one
torque command, the same 16 physics steps of 2 ms and one ``rayTestBatch`` of 136 rays in the
lidar mirror — what the env cannot avoid. Everything the env adds (the PD loop's per-step
velocity reads and torque updates, the observation, cost, contacts, goals, resets) is what the
ratio env / raw prices. (Casting the rays in the physics client instead, from inside the
robot, would make the reference itself slower by a pose-dependent amount — see
:mod:`corkit.envs.jackal.scene` — and the ratio flattering.)

The machine may be shared, so the work is split into rounds and in each round the raw
references and the env run one after another on the same actions; a rate is the best
round's (the least disturbed, as ``timeit`` takes the minimum), the all-rounds rate is kept
beside it, with the load average.
"""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass, field
from typing import Callable

import numpy as np

from corkit.envs.registry import make
from corkit.errors import CorkitError

TASK = "jackal-goal"
TARGET_RATIO = 0.5


@dataclass
class JackalBenchConfig:
    steps: int = 6_000  # env steps (and raw actions) in all
    rounds: int = 5
    seed: int = 0


@dataclass
class _Rate:
    steps: int = 0
    seconds: float = 0.0
    best: float = 0.0  # the best round's steps/s
    resets: int = 0

    def add(self, steps: int, seconds: float, resets: int = 0) -> None:
        self.steps += steps
        self.seconds += seconds
        self.resets += resets
        self.best = max(self.best, steps / max(seconds, 1e-12))

    @property
    def overall(self) -> float:
        return self.steps / max(self.seconds, 1e-12)


@dataclass
class JackalBenchResult:
    task: str
    steps: int
    rounds: int
    substeps: int
    rays: int
    env_steps_per_s: float  # best round
    raw_steps_per_s: float  # best round: 16 physics steps + one 136-ray batch (mirror)
    ratio: float  # env / raw, best rounds
    env_steps_per_s_all_rounds: float
    raw_steps_per_s_all_rounds: float
    ratio_all_rounds: float
    resets: int
    reset_ms: float
    target_ratio: float = TARGET_RATIO
    meets_target: bool = False
    load_avg_before: float = 0.0
    load_avg_after: float = 0.0
    cpu_count: int | None = field(default_factory=os.cpu_count)

    def as_dict(self) -> dict:
        return asdict(self)

    def summary(self) -> str:
        return (f"{self.task}: {self.env_steps_per_s:,.0f} steps/s vs raw pybullet {self.raw_steps_per_s:,.0f} "
                f"({self.substeps} physics steps + {self.rays} rays per step) = {self.ratio:.0%} "
                f"(target ≥ {self.target_ratio:.0%}; all rounds {self.ratio_all_rounds:.0%}); "
                f"reset {self.reset_ms:.2f} ms")


def _raw_chunk() -> Callable[[np.ndarray], int]:
    """Bare engine calls on a fresh world: torques, the physics steps, one ray batch."""
    from corkit.envs.jackal.engine import p

    from corkit.envs.jackal import lidar as L
    from corkit.envs.jackal import robot as R
    from corkit.envs.jackal.scene import World

    world = World()
    world.place_robot(0.0, 0.0, 0.0)
    rays = L.RayCaster()
    rays.aim(0.0, 0.0, R.REST_HEIGHT, 0.0)
    starts, ends = rays.starts, rays.ends
    cid, body, ray_cid = world.cid, world.robot, world.lidar_cid

    def chunk(actions: np.ndarray) -> int:
        set_motors, step, cast, torque = p.setJointMotorControlArray, p.stepSimulation, p.rayTestBatch, p.TORQUE_CONTROL
        for a0, a1 in actions.tolist():
            set_motors(body, [0, 1], torque, forces=[R.GEAR * (a0 - a1), R.GEAR * (a0 + a1)], physicsClientId=cid)
            for _ in range(R.SUBSTEPS):
                step(physicsClientId=cid)
            cast(starts, ends, physicsClientId=ray_cid)
        return 0

    chunk.world = world  # type: ignore[attr-defined]  # kept alive with the closure, closed at the end
    return chunk


def run_jackal_bench(cfg: JackalBenchConfig | None = None,
                     on_progress: Callable[[int], None] | None = None) -> JackalBenchResult:
    """Env and raw rates on the same actions, round by round; ``on_progress(steps)`` per chunk."""
    cfg = cfg or JackalBenchConfig()
    if cfg.steps < 1 or cfg.rounds < 1:
        raise CorkitError(f"jackal bench: steps and rounds must be positive; got {cfg.steps}, {cfg.rounds}")
    from corkit.envs.jackal import lidar as L
    from corkit.envs.jackal import robot as R

    load_before = os.getloadavg()[0]
    env = make(TASK, seed=cfg.seed)
    env.reset()
    raw = _raw_chunk()
    rates = {"env": _Rate(), "raw": _Rate()}

    def env_chunk(actions: np.ndarray) -> int:
        resets = 0
        step, reset = env.step, env.reset
        for a in actions:
            _, _, terminated, truncated, _ = step(a)
            if terminated or truncated:
                reset()
                resets += 1
        return resets

    actions = np.random.default_rng(cfg.seed).uniform(-1.0, 1.0, size=(cfg.steps, 2)).astype(np.float32)
    bounds = np.linspace(0, cfg.steps, min(cfg.rounds, cfg.steps) + 1).astype(int)
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        chunk = actions[lo:hi]
        for name, run in (("raw", raw), ("env", env_chunk)):
            t0 = time.perf_counter()
            resets = run(chunk)
            rates[name].add(len(chunk), time.perf_counter() - t0, resets)
            if on_progress is not None:
                on_progress(len(chunk))
    t0 = time.perf_counter()
    n_resets = 20
    for _ in range(n_resets):
        env.reset()
    reset_ms = (time.perf_counter() - t0) / n_resets * 1e3
    env.close()
    raw.world.close()
    e, r = rates["env"], rates["raw"]
    ratio = e.best / r.best
    return JackalBenchResult(
        task=TASK, steps=cfg.steps, rounds=len(bounds) - 1, substeps=R.SUBSTEPS, rays=L.N_RAYS,
        env_steps_per_s=e.best, raw_steps_per_s=r.best, ratio=ratio,
        env_steps_per_s_all_rounds=e.overall, raw_steps_per_s_all_rounds=r.overall,
        ratio_all_rounds=e.overall / r.overall,
        resets=e.resets, reset_ms=reset_ms, meets_target=ratio >= TARGET_RATIO,
        load_avg_before=load_before, load_avg_after=os.getloadavg()[0])


if __name__ == "__main__":  # python -m corkit.benchmarks.jackal [steps]
    import sys

    steps = int(sys.argv[1]) if len(sys.argv) > 1 else JackalBenchConfig.steps
    print(run_jackal_bench(JackalBenchConfig(steps=steps)).summary())
