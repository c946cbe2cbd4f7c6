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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from corkit import __version__, algos, envs, fsio
from corkit.algos.buffers import Rollout, RolloutBuffer
from corkit.algos.base import OnPolicyAlgorithm
from corkit.errors import CorkitError
from corkit.training import checkpoint as ckpt
from corkit.training.collector import Collector, CollectStats
from corkit.training.config import TrainConfig, algo_config, resolve_device, run_toml
from corkit.training.metrics import COLUMNS, MetricsLog
from corkit.training.runlock import RunLock
from corkit.training.shaping import PAPER_LAMBDA_RATIO, open_shaper

Callback = Callable[[dict], None]
# Statistics that must be finite after every update (others are NaN by design for some algorithms).
_MUST_BE_FINITE = ("value_loss", "cost_value_loss", "cost_std_loss", "kl", "entropy", "objective")


def seed_everything(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)


def train(config: TrainConfig, callback: Callback | None = None) -> Path:
    """Train a new run into ``config.out``; returns the run directory."""
    return _run(config, None, callback)  # a folder that already holds a run is refused under its lock


def resume(run_dir: Path | str, steps: int | None = None, callback: Callback | None = None,
           device: str | None = None) -> Path:
    """Continue the run in ``run_dir`` from its newest checkpoint (optionally to a new ``steps``,
    or on another ``device``: checkpoints hold CPU tensors, so a run moves between machines)."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise CorkitError(f"cannot resume: run directory '{run_dir}' does not exist")
    config = TrainConfig.from_toml(run_dir / "config.toml", out=str(run_dir))
    if steps is not None:
        config.steps = int(steps)
    if device is not None:
        config.device = device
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
    trained = stats.get("warmup", 0.0) != 1.0  # an off-policy warm-up update only stores the rollout
    bad = [k for k in _MUST_BE_FINITE if trained and k in stats and not math.isfinite(stats[k])]
    bad += [f"{name} parameters" for name, net in algo.nets.items()
            if not all(torch.isfinite(p).all() for p in net.parameters())]
    if bad:
        kept = f"last good checkpoint: {last_ckpt}" if last_ckpt else "no checkpoint was written yet"
        raise CorkitError(f"NaN/inf in {', '.join(bad)} at iteration {iteration}; training stopped "
                          f"({kept}); lower the learning rates or check the rewards")


@dataclass
class _Run:
    """Everything one training session holds between iterations."""

    config: TrainConfig
    acfg: Any  # the algorithm's config dataclass
    run_dir: Path
    collector: Collector
    algo: Any
    buffer: RolloutBuffer
    iterations: int
    toml_text: str
    counters: dict = field(default_factory=lambda: {
        "iteration": 0, "env_steps": 0, "episodes": 0, "total_violations": 0, "total_cost": 0.0, "time_s": 0.0})
    last_ckpt: Path | None = None


def _run(config: TrainConfig, state: dict | None, callback: Callback | None) -> Path:
    config.validate()
    # one process trains in a run folder at a time: a second gets one line naming the holder
    with RunLock(Path(config.out), new=state is None) as lock:
        return _run_locked(config, state, callback, lock)


def _run_locked(config: TrainConfig, state: dict | None, callback: Callback | None, lock: RunLock) -> Path:
    config.cost_limit = envs.spec(config.env_id).cost_threshold if config.cost_limit is None \
        else float(config.cost_limit)
    acfg = algo_config(config, config.cost_limit)
    if config.torch_threads > 0:
        torch.set_num_threads(int(config.torch_threads))
    seed_everything(int(config.seed))
    trainer = state["trainer"] if state else {}
    # A new run that stops before its first checkpoint (bad input found on the first rollout, an
    # error, Ctrl-C) can neither be resumed nor rerun into the same --out: what it created goes.
    created = None if state else lock
    run = None
    collector = Collector(config.env_id, config.num_envs, int(config.seed), config.env_overrides,
                          episode_counters=trainer.get("episode_counters"))
    try:
        run = _start(config, acfg, collector, state)
        metrics = MetricsLog(run.run_dir, config.tensorboard,
                             resume_iteration=run.counters["iteration"] if state else None,
                             purge_step=run.counters["env_steps"] + 1 if state else None)
        try:
            for iteration in range(run.counters["iteration"] + 1, run.iterations + 1):
                row = _iterate(run, iteration)
                metrics.write(row)
                if iteration % config.checkpoint_every == 0 or iteration == run.iterations:
                    run.last_ckpt = _save(run)
                if callback is not None:
                    callback({**row, "iterations": run.iterations})
        finally:
            metrics.close()
    except BaseException:
        if created is not None and (run is None or run.last_ckpt is None):
            created.remove_added()
        raise
    finally:
        collector.close()
    return run.run_dir


def _start(config: TrainConfig, acfg, collector: Collector, state: dict | None) -> _Run:
    """Open the CoR store, build the algorithm, write config.toml; restore a checkpoint."""
    if config.cor.enabled:
        # a new run with `--lambda-r auto` calibrates λr on the store; a resumed one keeps its λ
        auto = config.cor.lambda_auto_fraction if config.cor.calibration is None else None
        collector.shaper, store, calibration = open_shaper(
            config.cor.store, collector.obs_dim, config.env_id, config.cor.mode, config.cor.lambda_r,
            config.cor.lambda_c, shaping=config.cor.shaping, gamma=float(acfg.gamma),
            auto_fraction=auto, auto_lambda_c=config.cor.lambda_c_auto,
            expected_hash=config.cor.content_hash if state else None,
            expected_stats_hash=config.cor.stats_hash if state else None,
            allow_other_task=config.cor.allow_other_task)
        if calibration is not None:
            config.cor.calibration = dataclasses.asdict(calibration)
            config.cor.lambda_r = calibration.lambda_r
            if config.cor.lambda_c_auto:
                config.cor.lambda_c = PAPER_LAMBDA_RATIO * calibration.lambda_r
        config.cor.content_hash = store.content_hash
        config.cor.stats_hash = getattr(store, "stats_hash", None)
        config.cor.kernel = getattr(store, "kernel_name", None)
    try:
        algo = algos.get(config.algo)(collector.obs_dim, collector.act_dim, acfg, device=resolve_device(config.device))
    except ValueError as exc:  # a constructor's own check of a hyperparameter (e.g. the multiplier's)
        raise CorkitError(f"invalid hyperparameters for {config.algo}: {str(exc).splitlines()[0]}") from None
    if config.bc.dataset is not None:
        _attach_demonstrations(config, algo, collector, resuming=state is not None)
    n_per_env = max(1, math.ceil(acfg.n_steps / config.num_envs))
    steps_per_iter = n_per_env * config.num_envs
    run = _Run(config, acfg, Path(config.out), collector, algo,
               RolloutBuffer(n_per_env, config.num_envs, collector.obs_dim, collector.act_dim),
               iterations=max(1, math.ceil(config.steps / steps_per_iter)),
               toml_text=run_toml(config, acfg, __version__))
    run.run_dir.mkdir(parents=True, exist_ok=True)
    fsio.write_text(run.run_dir / "config.toml", run.toml_text)
    if state:
        _restore(run, state)
    return run


def _attach_demonstrations(config: TrainConfig, algo, collector: Collector, resuming: bool) -> None:
    """Hand the ``--bc-dataset`` pairs to the algorithm (actions mapped back into [−1, 1])."""
    from corkit.datasets import load as load_dataset  # pyarrow: only for runs that imitate

    ds = load_dataset(config.bc.dataset, config.bc.root)
    if ds.env_id != config.env_id:
        raise CorkitError(f"--bc-dataset {ds.ref} was recorded on '{ds.env_id}', not '{config.env_id}'; "
                          f"collect demonstrations of '{config.env_id}'")
    if (int(ds.obs_dim), int(ds.act_dim)) != (collector.obs_dim, collector.act_dim):
        raise CorkitError(f"--bc-dataset {ds.ref} holds {ds.obs_dim}-dim states and {ds.act_dim}-dim actions; "
                          f"'{config.env_id}' has {collector.obs_dim} and {collector.act_dim}")
    if resuming and config.bc.content_hash not in (None, ds.content_hash):
        raise CorkitError(f"--bc-dataset {ds.ref} changed since the run started; resume with the original")
    config.bc.content_hash = ds.content_hash
    low, high = collector.action_low, collector.action_high
    actions = 2.0 * (ds.actions() - low) / np.maximum(high - low, 1e-12) - 1.0
    algo.set_demonstrations(np.array(ds.states()), np.clip(actions, -1.0, 1.0).astype(np.float32),
                            float(config.bc.weight))


def _restore(run: _Run, state: dict) -> None:
    config = run.config
    if state["algo"] != config.algo or state["env_id"] != config.env_id:
        raise CorkitError(f"checkpoint is for {state['algo']} on {state['env_id']}, but config.toml "
                          f"says {config.algo} on {config.env_id}")
    try:
        run.algo.load_state_dict(state["state"])
    except (KeyError, RuntimeError, ValueError) as exc:
        raise CorkitError(f"checkpoint does not fit the run's networks ({str(exc).splitlines()[0]})") from None
    run.algo.restart_episodes()  # the collector reset every env: the running episodes end here
    ckpt.restore_rng(state["rng"])
    run.counters.update({k: state["trainer"][k] for k in run.counters})
    ckpt.clean_partial(run.run_dir)
    run.last_ckpt = ckpt.checkpoint_path(run.run_dir, run.counters["iteration"])


def _iterate(run: _Run, iteration: int) -> dict[str, Any]:
    """Collect one rollout, update the algorithm, advance the counters; the metrics row."""
    shaper = run.collector.shaper
    t0 = time.perf_counter()
    cor_before = shaper.seconds if shaper else 0.0
    cs: CollectStats = run.collector.collect(run.algo, run.buffer)
    batch = run.buffer.rollout()
    _check_rollout(batch, iteration)
    t1 = time.perf_counter()
    stats = run.algo.update(batch)
    update_s = time.perf_counter() - t1
    stats = {**stats, **run.algo.take_phase_seconds(update_s)}  # the one route of phase times
    _check_update(run.algo, stats, iteration, run.last_ckpt)
    c = run.counters
    c["iteration"] = iteration
    c["env_steps"] += cs.steps
    c["episodes"] += len(cs.episodes)
    c["total_violations"] += cs.violations
    c["total_cost"] += cs.raw_cost
    c["time_s"] += time.perf_counter() - t0
    eps = cs.episodes
    trainer_values = {
        **{k: c[k] for k in ("iteration", "env_steps", "time_s", "episodes", "total_violations")},
        **{f"ep_{k}": _mean([getattr(e, k) for e in eps])
           for k in ("reward", "cost", "violations", "reward_shaped", "cost_shaped", "length")},
        "cost_rate": c["total_cost"] / max(c["env_steps"], 1),
        "cor_mean": cs.cor_sum / cs.steps if shaper else math.nan,
        "steps_per_s": cs.steps / max(cs.seconds + update_s, 1e-9),
        "collect_s": cs.seconds, "update_s": update_s, "env_s": cs.env_s, "act_s": cs.act_s,
        "cor_s": (shaper.seconds - cor_before) if shaper else 0.0,
    }
    # every other column is the algorithm's own statistic of that name (NaN where it has none)
    return {col: trainer_values[col] if col in trainer_values else stats.get(col, math.nan)
            for col in COLUMNS}


def _save(run: _Run) -> Path:
    config, acfg, algo, collector, counters = run.config, run.acfg, run.algo, run.collector, run.counters
    # "gaussian": the on-policy family's policy + normaliser, rebuilt alone by load_policy;
    # "algorithm": any other policy (tanh-Gaussian, …), acted through the rebuilt algorithm.
    gaussian = isinstance(algo, OnPolicyAlgorithm)
    policy_meta = {
        "kind": "gaussian" if gaussian else "algorithm",
        "obs_dim": collector.obs_dim, "act_dim": collector.act_dim,
        "action_low": torch.from_numpy(collector.action_low.copy()),
        "action_high": torch.from_numpy(collector.action_high.copy()),
    }
    if gaussian:
        policy_meta.update(hidden_sizes=list(acfg.hidden_sizes), activation=acfg.activation,
                           log_std_init=float(acfg.log_std_init), mean_activation=acfg.mean_activation,
                           std_head=acfg.std_head, normalize_obs=bool(acfg.normalize_obs))
    algo_table = {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(acfg).items()}
    payload = {
        "algo": config.algo, "env_id": config.env_id, "policy": policy_meta, "algo_config": algo_table,
        "state": algo.state_dict(), "rng": ckpt.capture_rng(),
        "trainer": {**counters, "episode_counters": collector.episode_counters},
        "config_toml": run.toml_text,
    }
    return ckpt.save(run.run_dir, counters["iteration"], payload, keep=config.keep_checkpoints)
