"""``corkit eval``: a run, a checkpoint or a dataset through the same lens → ``eval.json``."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from corkit.envs.registry import spec
from corkit.errors import CorkitError
from corkit.evaluate import experts
from corkit.evaluate import policy as policy_mod
from corkit.evaluate.episodes import EpisodeMetrics
from corkit.evaluate.policy import (EvalResult, UniformRandomPolicy, eval_json_path, evaluate_policy,
                                    resolve_policy_source)
from corkit.fsio import check_output_file, write_result_json

# --------------------------------------------------------------------------- the `corkit eval` job


@dataclass
class EvalConfig:
    """Options of ``corkit eval`` (exactly one of ``run``, ``checkpoint``, ``dataset``, ``random``)."""

    run: Path | None = None
    checkpoint: Path | None = None
    dataset: str | None = None
    random: bool = False  # a uniform random policy on --env: the reference a trained one must beat
    env: str | None = None
    episodes: int = 100
    deterministic: bool = True
    seed: int = 0
    num_envs: int = 8
    datasets_root: Path | None = None  # where --dataset is looked up
    out: Path | None = None  # an extra copy of the payload (``corkit eval --out``)
    write_run_file: bool = True  # eval.json into the run directory


@dataclass
class EvalOutcome:
    payload: dict[str, Any]
    written: list[Path]
    result: EvalResult | None = None  # None for a dataset


# A bound on --episodes: a typo of a few zeros would otherwise roll out for days, with
# nothing to say why (the paper's tables use 100 episodes).
MAX_EPISODES = 100_000


def run_eval(cfg: EvalConfig, on_start: Callable[[int, str], None] | None = None,
             on_step: Callable[[int], None] | None = None,
             on_episode: Callable[[EpisodeMetrics], None] | None = None) -> EvalOutcome:
    """Evaluate a run, a checkpoint or a dataset; write the payload files atomically."""
    sources = sum(x is not None for x in (cfg.run, cfg.checkpoint, cfg.dataset)) + bool(cfg.random)
    if sources != 1:
        raise CorkitError("give exactly one of --run RUN_DIR, --checkpoint FILE, --dataset NAME@V or --random")
    if cfg.random and cfg.env is None:
        raise CorkitError("--random needs --env TASK: the task whose action box it samples")
    if cfg.out is not None:
        check_output_file(Path(cfg.out), "--out")  # before minutes of rollouts, not after
    written: list[Path] = []
    if cfg.dataset is not None:
        payload = experts.evaluate_dataset(cfg.dataset, cfg.datasets_root)
        if cfg.out is not None:
            write_result_json(Path(cfg.out), payload)
            written.append(Path(cfg.out))
        return EvalOutcome(payload, written)

    if int(cfg.episodes) < 1:
        raise CorkitError(f"--episodes must be at least 1 (got {cfg.episodes})")
    if int(cfg.episodes) > MAX_EPISODES:
        raise CorkitError(f"--episodes {int(cfg.episodes):,} is more than the {MAX_EPISODES:,} corkit runs "
                          f"(already hours of rollouts on a 1000-step task); the paper's tables use 100")
    if cfg.random:
        source, run_dir = None, None
        policy: Any = UniformRandomPolicy(cfg.env)
    else:
        source, run_dir = resolve_policy_source(cfg.run, cfg.checkpoint)
        policy = policy_mod.load_policy(source)  # through the module: tests replace it
    env_id = cfg.env or policy.env_id
    deterministic = cfg.deterministic and not cfg.random  # a uniform policy only samples
    horizon = spec(env_id).max_episode_steps
    if on_start is not None:
        on_start(int(cfg.episodes) * horizon, env_id)
    result = evaluate_policy(policy, env_id, cfg.episodes, cfg.seed, deterministic,
                             cfg.num_envs, on_step=on_step, on_episode=on_episode)
    checkpoint = getattr(policy, "checkpoint", None) or source  # LoadedPolicy names its file
    result.meta = {
        "checkpoint": None if checkpoint is None else str(checkpoint),
        "run": str(run_dir) if run_dir is not None else None,
        "policy_env": policy.env_id,
        "policy_id": getattr(policy, "policy_id", None),
        "content_hash": getattr(policy, "content_hash", None),
    }
    payload = result.to_json()
    if run_dir is not None and cfg.write_run_file:
        path = eval_json_path(run_dir, env_id, policy.env_id)
        write_result_json(path, payload)
        written.append(path)
    if cfg.out is not None:
        write_result_json(Path(cfg.out), payload)
        written.append(Path(cfg.out))
    return EvalOutcome(payload, written, result)

