"""The training loop: collect ``n_steps`` → ``algorithm.update`` → log → checkpoint, resumable.

What a resume restores exactly: every network, the observation normaliser, every optimiser,
the Lagrange multiplier, the torch / numpy / Python RNG states, the step, episode, violation
and cost counters, the elapsed time and the per-env episode counters that seed each episode
(:mod:`corkit.training.collector`). What it cannot restore is the inside of an episode that
was running at the checkpoint (simulator state is not a tensor): such episodes start again
from their own seed and their partial statistics are dropped. When checkpoints fall on
episode boundaries the resumed metrics equal those of an uninterrupted run.
"""

from __future__ import annotations

import dataclasses
import math
import random
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from corkit import __version__, algos, envs, fsio
from corkit.algos.buffers import Rollout, RolloutBuffer
from corkit.errors import CorkitError
from corkit.training import checkpoint as ckpt
from corkit.training.collector import Collector, CollectStats
from corkit.training.config import TrainConfig, algo_config, run_toml
from corkit.training.metrics import MetricsLog
from corkit.training.shaping import open_shaper

Callback = Callable[[dict], None]
# Statistics that must be finite after every update (others are NaN by design for some algorithms).
_MUST_BE_FINITE = ("value_loss", "cost_value_loss", "cost_std_loss", "kl", "entropy", "objective")


def seed_everything(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)


def train(config: TrainConfig, callback: Callback | None = None) -> Path:
    """Train a new run into ``config.out``; returns the run directory."""
    run_dir = Path(config.out)
    if (run_dir / "config.toml").exists() or (run_dir / "metrics.csv").exists():
        raise CorkitError(f"run directory '{run_dir}' already holds a run; continue it with "
                          f"--resume {run_dir} or choose another --out")
    return _run(config, None, callback)


def resume(run_dir: Path | str, steps: int | None = None, callback: Callback | None = None) -> Path:
    """Continue the run in ``run_dir`` from its newest checkpoint (optionally to a new ``steps``)."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise CorkitError(f"cannot resume: run directory '{run_dir}' does not exist")
    config = TrainConfig.from_toml(run_dir / "config.toml", out=str(run_dir))
    if steps is not None:
        config.steps = int(steps)
    found = ckpt.list_checkpoints(run_dir)
    if not found:
        raise CorkitError(f"cannot resume '{run_dir}': no checkpoint in {run_dir / 'checkpoints'}; "
                          f"start it again without --resume (into an empty --out)")
    return _run(config, ckpt.load(found[-1][1]), callback)


def _mean(values: list[float]) -> float:
    return float(np.mean(values)) if values else math.nan


def _check_rollout(batch: Rollout, iteration: int) -> None:
    for name in ("obs", "rewards", "costs", "next_obs"):
        if not np.all(np.isfinite(getattr(batch, name))):
            raise CorkitError(f"non-finite {name} in the rollout of iteration {iteration}: the env or the "
                              f"CoR store produced NaN/inf; training stopped")


def _check_update(algo, stats: dict, iteration: int, last_ckpt: Path | None) -> None:
    bad = [k for k in _MUST_BE_FINITE if k in stats and not math.isfinite(stats[k])]
    bad += [f"{name} parameters" for name, net in algo.nets.items()
            if not all(torch.isfinite(p).all() for p in net.parameters())]
    if bad:
        kept = f"last good checkpoint: {last_ckpt}" if last_ckpt else "no checkpoint was written yet"
        raise CorkitError(f"NaN/inf in {', '.join(bad)} at iteration {iteration}; training stopped "
                          f"({kept}); lower the learning rates or check the rewards")


def _run(config: TrainConfig, state: dict | None, callback: Callback | None) -> Path:
    config.validate()
    spec = envs.spec(config.env_id)
    cost_limit = spec.cost_threshold if config.cost_limit is None else float(config.cost_limit)
    config.cost_limit = cost_limit
    acfg = algo_config(config, cost_limit)
    run_dir = Path(config.out)
    if config.torch_threads > 0:
        torch.set_num_threads(int(config.torch_threads))
    seed_everything(int(config.seed))

    trainer = state["trainer"] if state else {}
    collector = Collector(config.env_id, config.num_envs, int(config.seed), config.env_overrides,
                          episode_counters=trainer.get("episode_counters"))
    try:
        if config.cor.enabled:
            collector.shaper, store = open_shaper(
                config.cor.store, collector.obs_dim, config.env_id, config.cor.mode, config.cor.lambda_r,
                config.cor.lambda_c, expected_hash=config.cor.content_hash if state else None)
            config.cor.content_hash = store.content_hash
        algo = algos.get(config.algo)(collector.obs_dim, collector.act_dim, acfg)
        n_per_env = max(1, math.ceil(acfg.n_steps / config.num_envs))
        steps_per_iter = n_per_env * config.num_envs
        iterations = max(1, math.ceil(config.steps / steps_per_iter))
        buffer = RolloutBuffer(n_per_env, config.num_envs, collector.obs_dim, collector.act_dim)

        toml_text = run_toml(config, acfg, __version__)
        run_dir.mkdir(parents=True, exist_ok=True)
        fsio.write_text(run_dir / "config.toml", toml_text)
        counters = {"iteration": 0, "env_steps": 0, "episodes": 0, "total_violations": 0,
                    "total_cost": 0.0, "time_s": 0.0}
        last_ckpt = None
        if state:
            if state["algo"] != config.algo or state["env_id"] != config.env_id:
                raise CorkitError(f"checkpoint is for {state['algo']} on {state['env_id']}, but config.toml "
                                  f"says {config.algo} on {config.env_id}")
            try:
                algo.load_state_dict(state["state"])
            except (KeyError, RuntimeError, ValueError) as exc:
                raise CorkitError(f"checkpoint does not fit the run's networks ({str(exc).splitlines()[0]})") from None
            ckpt.restore_rng(state["rng"])
            counters.update({k: trainer[k] for k in counters})
            ckpt.clean_partial(run_dir)
            last_ckpt = ckpt.checkpoint_path(run_dir, counters["iteration"])
        metrics = MetricsLog(run_dir, config.tensorboard,
                             resume_iteration=counters["iteration"] if state else None,
                             purge_step=counters["env_steps"] + 1 if state else None)
        try:
            for iteration in range(counters["iteration"] + 1, iterations + 1):
                t0 = time.perf_counter()
                cor_before = collector.shaper.seconds if collector.shaper else 0.0
                cs: CollectStats = collector.collect(algo, buffer)
                batch = buffer.rollout()
                _check_rollout(batch, iteration)
                t1 = time.perf_counter()
                stats = algo.update(batch)
                update_s = time.perf_counter() - t1
                _check_update(algo, stats, iteration, last_ckpt)

                counters["iteration"] = iteration
                counters["env_steps"] += cs.steps
                counters["episodes"] += len(cs.episodes)
                counters["total_violations"] += cs.violations
                counters["total_cost"] += cs.raw_cost
                counters["time_s"] += time.perf_counter() - t0
                eps = cs.episodes
                row = {
                    "iteration": iteration, "env_steps": counters["env_steps"], "time_s": counters["time_s"],
                    "ep_reward": _mean([e.reward for e in eps]), "ep_cost": _mean([e.cost for e in eps]),
                    "ep_violations": _mean([e.violations for e in eps]),
                    "ep_reward_shaped": _mean([e.reward_shaped for e in eps]),
                    "ep_cost_shaped": _mean([e.cost_shaped for e in eps]),
                    "ep_length": _mean([e.length for e in eps]), "episodes": counters["episodes"],
                    "cost_rate": counters["total_cost"] / max(counters["env_steps"], 1),
                    "total_violations": counters["total_violations"],
                    "kl": stats.get("kl", math.nan), "entropy": stats.get("entropy", math.nan),
                    "multiplier": stats.get("multiplier", math.nan),
                    "value_loss": stats.get("value_loss", math.nan),
                    "cost_value_loss": stats.get("cost_value_loss", math.nan),
                    "cor_mean": cs.cor_sum / cs.steps if collector.shaper else math.nan,
                    "steps_per_s": cs.steps / max(cs.seconds + update_s, 1e-9),
                    "cost_estimate": stats.get("cost_estimate", math.nan), "case": stats.get("case", math.nan),
                    "line_search_beta": stats.get("line_search_beta", math.nan),
                    "collect_s": cs.seconds, "update_s": update_s,
                    "cor_s": (collector.shaper.seconds - cor_before) if collector.shaper else 0.0,
                    "cost_surrogate": stats.get("cost_surrogate", math.nan),
                    "cost_std_estimate": stats.get("cost_std_estimate", math.nan),
                }
                metrics.write(row)
                if iteration % config.checkpoint_every == 0 or iteration == iterations:
                    last_ckpt = _save(run_dir, config, acfg, algo, collector, counters, toml_text)
                if callback is not None:
                    callback({**row, "iterations": iterations})
        finally:
            metrics.close()
    finally:
        collector.close()
    return run_dir


def _save(run_dir: Path, config: TrainConfig, acfg, algo, collector: Collector, counters: dict,
          toml_text: str) -> Path:
    policy_meta = {
        "obs_dim": collector.obs_dim, "act_dim": collector.act_dim,
        "action_low": torch.from_numpy(collector.action_low.copy()),
        "action_high": torch.from_numpy(collector.action_high.copy()),
        "hidden_sizes": list(acfg.hidden_sizes), "activation": acfg.activation,
        "log_std_init": float(acfg.log_std_init), "mean_activation": acfg.mean_activation,
        "normalize_obs": bool(acfg.normalize_obs),
    }
    algo_table = {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(acfg).items()}
    payload = {
        "algo": config.algo, "env_id": config.env_id, "policy": policy_meta, "algo_config": algo_table,
        "state": algo.state_dict(), "rng": ckpt.capture_rng(),
        "trainer": {**counters, "episode_counters": collector.episode_counters},
        "config_toml": toml_text,
    }
    return ckpt.save(run_dir, counters["iteration"], payload, keep=config.keep_checkpoints)
