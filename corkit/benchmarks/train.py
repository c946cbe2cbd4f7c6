"""``corkit bench train``: training throughput of an algorithm with Safe CoR, as ratios.

Measured in one process, on the same task and number of envs:

* the reference: gymnasium's SyncVectorEnv stepped with uniformly random actions (no policy,
  no CoR), and beside it the trainer's own vector env (the same envs without SyncVectorEnv's
  per-step info merging) stepped the same way — the rate a rollout could reach;
* a run of ``--algo`` (default PPO-Lag) with CoR (``corkit.training.train``, default 2×512
  networks unless overridden), whose ``metrics.csv`` splits each iteration into collection
  (env stepping, acting, CoR) and update (targets, critics, policy step) time.

Reported: env steps/s of training *including* updates, the ratio of that to the raw
random-action throughput, the rollout-only ratio, the share of the training time in each
phase — the rollout's env stepping, acting, CoR (target < 2 %) and bookkeeping; the update's
targets (values and GAE, or TD targets), critic fits and policy step. On a shared machine the load changes within a
run, so the raw references are timed in bursts before the training and after each iteration,
and the fastest burst is kept (the ratios are then conservative); the ``best_*`` figures are those of the fastest
training iteration, the rate the code reaches when the machine lets it. Off-policy warm-up iterations (random actions,
no update) are excluded from the training rate, so it measures the steady state. The store is built from random arrays in a temporary directory
(its statistics, not its contents, decide the CoR cost).
"""

from __future__ import annotations

import math
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from corkit import algos, envs
from corkit.training import metrics as metrics_mod
from corkit.training.vector import SameStepVectorEnv


@dataclass
class TrainBenchConfig:
    env_id: str | None = None   # None: point-goal1 when registered, else toy-cmdp
    steps: int = 10_000         # training env steps (two PPO-Lag iterations at the default n_steps)
    num_envs: int = algos.DEFAULT_NUM_ENVS
    raw_steps: int = 5_000      # random-action steps per reference burst (before training, after each iteration)
    seed: int = 0
    threads: int = 0            # torch threads (0: torch's default)
    algo: str = "ppo-lag"
    algo_overrides: dict[str, Any] = field(default_factory=dict)


def default_env() -> str:
    return "point-goal1" if "point-goal1" in envs.ids() else "toy-cmdp"


class RawRate:
    """Random-action env steps/s of gymnasium's SyncVectorEnv (``trainers`` False) or of the
    trainer's :class:`~corkit.training.vector.SameStepVectorEnv`, timed in bursts (resets
    included) on one vector env kept open between them."""

    def __init__(self, env_id: str, num_envs: int, seed: int, trainers: bool):
        fns = [lambda: envs.make(env_id) for _ in range(num_envs)]
        self.vec = SameStepVectorEnv(fns) if trainers else SyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP)
        self.vec.reset(seed=seed)
        self.vec.action_space.seed(seed)
        self.bursts: list[float] = []

    def burst(self, steps: int) -> float:
        n = max(1, steps // self.vec.num_envs)
        start = time.perf_counter()
        for _ in range(n):
            self.vec.step(self.vec.action_space.sample())
        self.bursts.append(n * self.vec.num_envs / (time.perf_counter() - start))
        return self.bursts[-1]

    def close(self) -> None:
        self.vec.close()


def _random_store(root: Path, env_id: str, obs_dim: int, seed: int) -> Path:
    from corkit.store import FitConfig, array_source, fit_store, write_store

    rng = np.random.default_rng(seed)
    act_dim = envs.spec(env_id).act_dim

    def source(name: str, shift: float):
        eps = [(rng.normal(shift, 1.0, size=(200, obs_dim)), rng.uniform(-1, 1, size=(200, act_dim)))
               for _ in range(3)]
        return array_source(f"bench-{name}@v1", eps, env_id=env_id, kind=f"{name}_expert")

    path = root / "store"
    write_store(path, [source("reward", 0.5)], [source("safe", -0.5)])
    fit_store(FitConfig(store=path))
    return path


def run(config: TrainBenchConfig, on_iteration: Callable[[dict], None] | None = None) -> dict[str, Any]:
    import torch

    from corkit.training import CorConfig, TrainConfig, train

    env_id = config.env_id or default_env()
    spec = envs.spec(env_id)
    # The machine's speed drifts within a run, so the raw rates are timed in bursts before the
    # training and after each iteration (outside its timed collect and update).
    raws = [RawRate(env_id, config.num_envs, config.seed, trainers) for trainers in (False, True)]

    def bursts() -> None:
        for raw_rate in raws:
            raw_rate.burst(config.raw_steps)

    def after_iteration(row: dict) -> None:
        bursts()
        if on_iteration is not None:
            on_iteration(row)

    try:
        bursts()
        with tempfile.TemporaryDirectory(prefix="corkit-bench-train-") as tmp:
            store = _random_store(Path(tmp), env_id, spec.obs_dim, config.seed)
            default_n = min(5000, config.steps) if config.algo == "ppo-lag" else None
            n_steps = int(config.algo_overrides.get("n_steps", default_n or getattr(algos.get(config.algo).Config(),
                                                                                      "n_steps")))
            run_dir = train(TrainConfig(
                algo=config.algo, env_id=env_id, steps=config.steps, out=str(Path(tmp) / "run"), seed=config.seed,
                num_envs=config.num_envs, tensorboard=False, torch_threads=config.threads,
                checkpoint_every=10**9, algo_overrides={**config.algo_overrides, "n_steps": n_steps},
                cor=CorConfig(enabled=True, store=str(store))), callback=after_iteration)
            rows = metrics_mod.read(run_dir / "metrics.csv")
    finally:
        for raw_rate in raws:
            raw_rate.close()
    raw_bursts, lean_bursts = raws[0].bursts, raws[1].bursts
    raw, lean = max(raw_bursts), max(lean_bursts)  # the fastest burst: conservative ratios
    trained = [r for r in rows if float(r.get("warmup") or "nan") != 1.0] or rows
    value = lambda r, k: float(r[k]) if r.get(k, "nan") != "nan" else 0.0  # noqa: E731
    per_iter = int(rows[0]["env_steps"])
    steps = per_iter * len(trained)
    collect = sum(float(r["collect_s"]) for r in trained)
    update = sum(float(r["update_s"]) for r in trained)
    cor = sum(float(r["cor_s"]) for r in trained)
    total = collect + update
    train_sps = steps / total
    phases = {k: sum(value(r, k) for r in trained) / total
              for k in ("targets_s", "critics_s", "policy_s", "env_s", "act_s")}
    best = min(trained, key=lambda r: float(r["collect_s"]) + float(r["update_s"]))
    best_collect = min(float(r["collect_s"]) for r in trained)
    return {
        "algo": config.algo, "env": env_id, "num_envs": config.num_envs, "train_steps": steps,
        "iterations": len(trained), "warmup_iterations": len(rows) - len(trained),
        "targets_share": phases["targets_s"], "critics_share": phases["critics_s"],
        "policy_step_share": phases["policy_s"],
        # the rollout's phases: env stepping, acting, CoR, and the rest (buffer, episode sums)
        "env_share": phases["env_s"], "act_share": phases["act_s"],
        "bookkeeping_share": max(collect / total - phases["env_s"] - phases["act_s"] - cor / total, 0.0),
        "raw_env_steps_per_s": raw,
        "raw_bursts_steps_per_s": raw_bursts,
        # the same envs through the trainer's vector env: the rate the rollout could reach
        "trainer_env_steps_per_s": lean, "trainer_env_bursts_steps_per_s": lean_bursts,
        "train_vs_trainer_env": train_sps / lean, "rollout_vs_trainer_env": (steps / collect) / lean,
        "torch_threads": int(config.threads) if config.threads > 0 else torch.get_num_threads(),
        "best_train_vs_raw": per_iter / (float(best["collect_s"]) + float(best["update_s"])) / raw,
        "best_rollout_vs_raw": per_iter / best_collect / raw,
        "best_update_share": float(best["update_s"]) / (float(best["collect_s"]) + float(best["update_s"])),
        "train_steps_per_s": train_sps,
        "rollout_steps_per_s": steps / collect,
        "train_vs_raw": train_sps / raw,
        "rollout_vs_raw": (steps / collect) / raw,
        "update_share": update / total,
        "cor_share": cor / total,
        "cor_share_of_rollout": cor / collect,
        "cor_us_per_step": 1e6 * cor / steps,
        "cor_target_met": bool(cor / total < 0.02),
        "cor_mean": float(np.mean([float(r["cor_mean"]) for r in rows])),
        "hidden_sizes": list(config.algo_overrides.get("hidden_sizes", (512, 512))),
        "n_steps": n_steps,
        "finite": all(math.isfinite(float(r["kl"])) for r in trained),
    }
