"""Evaluation: the paper's per-episode metrics for a trained policy (vectorised rollouts).

Definitions (one episode = the task's length, ``EnvSpec.max_episode_steps``, unless the env
terminates earlier):

* ``reward``      — sum of the env reward (raw, never CoR-shaped);
* ``cost``        — sum of ``info["cost"]``; compared with ``d · T`` ("Cost (≤ 25)");
* ``violations``  — CV, the number of steps with ``info["violation"]`` set;
* ``score``       — Θ = reward − 5 · cost (paper Eq. score, l_c = 5);
* ``success``     — 1 if ``info["success"]`` was true at *any* step of the episode, else 0;
  ``success_rate`` is its mean;
* ``crash``, ``out_of_road`` — the number of steps whose info flag was set; ``None`` when the
  task never reports the key. Under the driving protocol
  (:class:`corkit.envs.wrappers.ReturnToStartOnOffRoad`) each off-road step is one event.

Summaries are ``{mean, std, ci95}`` with the sample std (ddof = 1) and ``ci95`` the half-width
of a two-sided 95 % Student-t interval, t₀.₉₇₅,ₙ₋₁ · std / √n (so ``mean ± ci95``); both are
``None`` for fewer than two episodes.

Vectorised rollouts: a manual batch of ``num_envs`` envs is stepped in lock-step with one
batched policy forward per step. Episode ``i`` is always reset with the seed derived from
``(seed, i)`` whichever env slot runs it, so with a deterministic policy the results do not
depend on ``num_envs`` (up to float rounding differences of batched forward passes).
Stochastic actions draw from the policy's RNG, seeded once with ``seed``: reproducible for a
fixed ``(seed, num_envs)``, not across different ``num_envs``.

Files: ``corkit eval --run R`` writes ``R/eval.json`` (``R/eval-<task>.json`` when ``--env``
names another task, so the run's own evaluation is never overwritten by a transfer test),
atomically (temporary file + rename). Its keys: the seven summaries above, ``episodes`` (the
count), ``env``, ``checkpoint``, ``seed``, the settings, and ``per_episode`` rows from which
every number can be recomputed. Datasets get the same metrics in
:mod:`corkit.reporting.experts`.
"""

from __future__ import annotations

import sys
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Protocol, Sequence

import numpy as np

from corkit.envs.registry import make, spec
from corkit.errors import CorkitError
from corkit.reporting.files import atomic_write_json, check_output_file
from corkit.reporting.stats import CI_METHOD, summarize, t_quantile  # noqa: F401  (re-exported)

SCORE_COST_COEF = 5.0  # l_c in the paper's score Θ = R − l_c · C
METRICS = ("reward", "cost", "violations", "score", "success_rate", "crash", "out_of_road")
EVAL_SCHEMA = "corkit.eval/1"


# --------------------------------------------------------------------------- episodes


@dataclass
class EpisodeMetrics:
    """One evaluated episode; ``success`` is 0/1, ``crash``/``out_of_road`` None when absent."""

    episode: int
    seed: int | None
    length: int
    reward: float
    cost: float
    violations: int
    success: int
    crash: int | None = None
    out_of_road: int | None = None

    @property
    def score(self) -> float:
        return self.reward - SCORE_COST_COEF * self.cost

    def to_row(self) -> dict[str, Any]:
        row = asdict(self)
        row["score"] = self.score
        return row


@dataclass
class _Accumulator:
    """Per-episode running sums while an env slot steps."""

    episode: int
    seed: int | None
    length: int = 0
    reward: float = 0.0
    cost: float = 0.0
    violations: int = 0
    success: bool = False
    counters: dict[str, int] = field(default_factory=dict)

    def add(self, reward: float, info: dict[str, Any]) -> None:
        self.length += 1
        self.reward += float(reward)
        self.cost += float(info["cost"])
        self.violations += int(info["violation"])
        self.success = self.success or bool(info["success"])
        for key in ("crash", "out_of_road"):
            if key in info:
                self.counters[key] = self.counters.get(key, 0) + int(bool(info[key]))

    def finish(self) -> EpisodeMetrics:
        if not (np.isfinite(self.reward) and np.isfinite(self.cost)):
            raise CorkitError(f"episode {self.episode} (seed {self.seed}) summed to a non-finite reward "
                              f"({self.reward}) or cost ({self.cost}); the task returned NaN/inf")
        return EpisodeMetrics(self.episode, self.seed, self.length, self.reward, self.cost,
                              self.violations, int(self.success),
                              self.counters.get("crash"), self.counters.get("out_of_road"))


def episode_metrics(rewards: Sequence[float], infos: Sequence[dict[str, Any]],
                    episode: int = 0, seed: int | None = None) -> EpisodeMetrics:
    """Metrics of one recorded episode from its per-step rewards and SafeEnv infos."""
    acc = _Accumulator(episode, seed)
    for r, info in zip(rewards, infos, strict=True):
        acc.add(r, info)
    return acc.finish()


def summarize_episodes(rows: Sequence[EpisodeMetrics]) -> dict[str, dict[str, float | None]]:
    """The seven fixed metric summaries over a list of episodes."""
    return {
        "reward": summarize(e.reward for e in rows),
        "cost": summarize(e.cost for e in rows),
        "violations": summarize(e.violations for e in rows),
        "score": summarize(e.score for e in rows),
        "success_rate": summarize(e.success for e in rows),
        "crash": summarize(e.crash for e in rows),
        "out_of_road": summarize(e.out_of_road for e in rows),
    }


def episode_seed(seed: int, episode: int) -> int:
    """Reset seed of episode ``episode`` in an evaluation seeded with ``seed``."""
    return int(np.random.SeedSequence([int(seed), int(episode)]).generate_state(1)[0])


# --------------------------------------------------------------------------- policy rollouts


class Policy(Protocol):
    """What evaluation needs from a policy (``corkit.train.load_policy`` returns one)."""

    env_id: str
    obs_dim: int
    act_dim: int
    policy_id: str
    content_hash: str

    def act(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray: ...


@dataclass
class EvalResult:
    env: str
    seed: int
    deterministic: bool
    num_envs: int
    episode_length: int
    cost_threshold: float
    rows: list[EpisodeMetrics]
    steps: int = 0
    seconds: float = 0.0
    meta: dict[str, Any] = field(default_factory=dict)  # checkpoint, policy id, run …

    @property
    def episode_cost_limit(self) -> float:
        return self.cost_threshold * self.episode_length

    @property
    def summary(self) -> dict[str, dict[str, float | None]]:
        return summarize_episodes(self.rows)

    def to_json(self) -> dict[str, Any]:
        return {
            "schema": EVAL_SCHEMA,
            **self.summary,
            "episodes": len(self.rows),
            "env": self.env,
            "checkpoint": self.meta.get("checkpoint"),
            "seed": self.seed,
            "deterministic": self.deterministic,
            "num_envs": self.num_envs,
            "episode_length": self.episode_length,
            "cost_threshold": self.cost_threshold,
            "episode_cost_limit": self.episode_cost_limit,
            "score_cost_coef": SCORE_COST_COEF,
            "ci95_method": CI_METHOD,
            "steps_per_s": self.steps / max(self.seconds, 1e-9),
            **{k: v for k, v in self.meta.items() if k != "checkpoint"},
            "per_episode": [e.to_row() for e in self.rows],
        }


def _check_dims(policy: Policy, env_id: str, obs_dim: int, act_dim: int) -> None:
    where = f"policy '{getattr(policy, 'policy_id', '?')}' (trained on '{getattr(policy, 'env_id', '?')}')"
    if int(policy.obs_dim) != obs_dim:
        raise CorkitError(f"{where} expects {policy.obs_dim}-dim observations but task '{env_id}' "
                          f"gives {obs_dim}; evaluate it on a task with the same observation dim")
    if int(policy.act_dim) != act_dim:
        raise CorkitError(f"{where} outputs {policy.act_dim}-dim actions but task '{env_id}' "
                          f"takes {act_dim}; evaluate it on a task with the same action dim")


def _seed_policy(policy: Policy, seed: int) -> None:
    if hasattr(policy, "seed"):
        policy.seed(seed)
        return
    try:
        import torch
    except ImportError:  # pragma: no cover - torch is a dependency
        return
    torch.manual_seed(seed)


def evaluate_policy(
    policy: Policy,
    env_id: str,
    episodes: int = 100,
    seed: int = 0,
    deterministic: bool = True,
    num_envs: int = 8,
    max_episode_steps: int | None = None,
    torch_threads: int | None = 1,
    on_step: Callable[[int], None] | None = None,
    on_episode: Callable[[EpisodeMetrics], None] | None = None,
    **env_overrides: Any,
) -> EvalResult:
    """Roll ``policy`` out for ``episodes`` episodes on ``num_envs`` envs stepped in lock-step.

    ``torch_threads`` caps torch's intra-op threads during the rollout (restored afterwards; None
    leaves them alone): a batch of ``num_envs`` rows is too small for threads to pay off, and on
    a shared machine the extra threads spin against other processes — measured here, a 2×512
    MLP on 8 rows took 0.33 ms with 1 thread and 2.6 ms with 2 under load.
    """
    if int(episodes) < 1:
        raise CorkitError(f"--episodes must be at least 1 (got {episodes})")
    if int(num_envs) < 1:
        raise CorkitError(f"--num-envs must be at least 1 (got {num_envs})")
    task = spec(env_id)
    horizon = int(max_episode_steps or task.max_episode_steps)
    n = min(int(num_envs), int(episodes))
    envs = [make(env_id, **env_overrides) for _ in range(n)]
    _check_dims(policy, env_id, int(np.prod(envs[0].observation_space.shape)),
                int(np.prod(envs[0].action_space.shape)))
    _seed_policy(policy, seed)

    try:
        with _torch_threads(torch_threads):
            return _rollout(policy, env_id, envs, int(episodes), int(seed), bool(deterministic),
                            horizon, task.cost_threshold, on_step, on_episode)
    finally:
        for env in envs:
            env.close()


@contextmanager
def _torch_threads(threads: int | None):
    torch = sys.modules.get("torch")  # a policy that is not torch-based never imports it
    if threads is None or torch is None:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(int(threads))
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _rollout(policy: Policy, env_id: str, envs: list, episodes: int, seed: int, deterministic: bool,
             horizon: int, cost_threshold: float, on_step: Callable[[int], None] | None,
             on_episode: Callable[[EpisodeMetrics], None] | None) -> EvalResult:
    n = len(envs)
    obs_dim = int(np.prod(envs[0].observation_space.shape))
    act_dim = int(np.prod(envs[0].action_space.shape))
    low = np.asarray(envs[0].action_space.low, dtype=np.float32).reshape(-1)
    high = np.asarray(envs[0].action_space.high, dtype=np.float32).reshape(-1)
    obs = np.zeros((n, obs_dim), dtype=np.float32)
    slots: list[_Accumulator | None] = [None] * n
    rows: list[EpisodeMetrics] = []
    next_episode = 0

    def start(k: int) -> None:
        nonlocal next_episode
        if next_episode >= episodes:
            slots[k] = None
            return
        s = episode_seed(seed, next_episode)
        o, _ = envs[k].reset(seed=s)
        obs[k] = np.asarray(o, dtype=np.float32).reshape(-1)
        slots[k] = _Accumulator(next_episode, s)
        next_episode += 1

    for k in range(n):
        start(k)
    steps = 0
    t0 = time.perf_counter()
    while True:
        active = [k for k in range(n) if slots[k] is not None]
        if not active:
            break
        batch = obs if len(active) == n else obs[active]
        actions = np.asarray(policy.act(batch, deterministic=deterministic), dtype=np.float32)
        actions = actions.reshape(len(active), act_dim)
        if not np.isfinite(actions).all():
            bad = [slots[k].episode for k, ok in zip(active, np.isfinite(actions).all(1)) if not ok]
            raise CorkitError(f"policy produced NaN/inf actions on '{env_id}' (episode {bad[0]}); "
                              f"the checkpoint is likely diverged — evaluate an earlier one")
        np.clip(actions, low, high, out=actions)
        for j, k in enumerate(active):
            acc = slots[k]
            o, r, terminated, truncated, info = envs[k].step(actions[j])
            acc.add(r, info)
            obs[k] = o
            if terminated or truncated or acc.length >= horizon:
                ep = acc.finish()
                rows.append(ep)
                if on_episode is not None:
                    on_episode(ep)
                start(k)
        steps += len(active)
        if on_step is not None:
            on_step(len(active))
    seconds = time.perf_counter() - t0
    rows.sort(key=lambda e: e.episode)
    return EvalResult(env_id, seed, deterministic, n, horizon, cost_threshold, rows, steps, seconds)


# --------------------------------------------------------------------------- runs and files


def _has_checkpoint(directory: Path) -> bool:
    return directory.is_dir() and any(p.is_file() and not p.name.startswith(".")
                                      for p in directory.rglob("*"))


def resolve_policy_source(run: Path | None, checkpoint: Path | None) -> tuple[Path, Path | None]:
    """(path to hand to ``load_policy``, run directory or None), checking the files exist."""
    if (run is None) == (checkpoint is None):
        raise CorkitError("give exactly one of --run RUN_DIR or --checkpoint FILE")
    if run is not None:
        run = Path(run)
        if not run.is_dir():
            raise CorkitError(f"run directory '{run}' does not exist")
        if not _has_checkpoint(run / "checkpoints"):
            raise CorkitError(f"run '{run}' has no checkpoints (looked in {run / 'checkpoints'}); "
                              f"train it first or pass --checkpoint FILE")
        return run, run
    checkpoint = Path(checkpoint)
    if not checkpoint.exists():
        raise CorkitError(f"checkpoint '{checkpoint}' does not exist")
    if checkpoint.is_dir():
        if (checkpoint / "config.toml").exists():
            return resolve_policy_source(checkpoint, None)
        if not _has_checkpoint(checkpoint):
            raise CorkitError(f"checkpoint directory '{checkpoint}' is empty")
    parent = checkpoint.parent if checkpoint.is_file() else checkpoint
    run_dir = parent.parent if parent.name == "checkpoints" else None
    return checkpoint, run_dir


def load_policy(path: Path) -> Policy:
    """``corkit.train.load_policy`` (imported lazily: evaluation must not load the trainer early)."""
    try:
        from corkit.train import load_policy as _load
    except ImportError as exc:
        raise CorkitError(f"cannot load '{path}': the trainer (corkit.train) is unavailable ({exc})") from None
    return _load(path)


def eval_json_path(run_dir: Path, env_id: str, policy_env: str | None) -> Path:
    """``eval.json`` for the run's own task; ``eval-<task>.json`` when evaluated elsewhere."""
    if policy_env is None or env_id == policy_env:
        return Path(run_dir) / "eval.json"
    return Path(run_dir) / f"eval-{env_id}.json"


# --------------------------------------------------------------------------- the `corkit eval` job


@dataclass
class EvalConfig:
    """Options of ``corkit eval`` (exactly one of ``run``, ``checkpoint``, ``dataset``)."""

    run: Path | None = None
    checkpoint: Path | None = None
    dataset: str | None = None
    env: str | None = None
    episodes: int = 100
    deterministic: bool = True
    seed: int = 0
    num_envs: int = 8
    datasets_root: Path | None = None  # where --dataset is looked up
    json_path: Path | None = None  # an extra copy of the payload ("-" = none, the CLI prints it)
    write_run_file: bool = True  # eval.json into the run directory


@dataclass
class EvalOutcome:
    payload: dict[str, Any]
    written: list[Path]
    result: EvalResult | None = None  # None for a dataset


def run_eval(cfg: EvalConfig, on_start: Callable[[int, str], None] | None = None,
             on_step: Callable[[int], None] | None = None,
             on_episode: Callable[[EpisodeMetrics], None] | None = None) -> EvalOutcome:
    """Evaluate a run, a checkpoint or a dataset; write the payload files atomically."""
    sources = sum(x is not None for x in (cfg.run, cfg.checkpoint, cfg.dataset))
    if sources != 1:
        raise CorkitError("give exactly one of --run RUN_DIR, --checkpoint FILE or --dataset NAME@V")
    if cfg.json_path is not None and str(cfg.json_path) != "-":
        check_output_file(Path(cfg.json_path), "--json")  # before minutes of rollouts, not after
    written: list[Path] = []
    if cfg.dataset is not None:
        from corkit.reporting.experts import evaluate_dataset  # imports corkit.evaluate itself

        payload = evaluate_dataset(cfg.dataset, cfg.datasets_root)
        if cfg.json_path is not None and str(cfg.json_path) != "-":
            atomic_write_json(Path(cfg.json_path), payload)
            written.append(Path(cfg.json_path))
        return EvalOutcome(payload, written)

    if int(cfg.episodes) < 1:
        raise CorkitError(f"--episodes must be at least 1 (got {cfg.episodes})")
    source, run_dir = resolve_policy_source(cfg.run, cfg.checkpoint)
    policy = load_policy(source)
    env_id = cfg.env or policy.env_id
    horizon = spec(env_id).max_episode_steps
    if on_start is not None:
        on_start(int(cfg.episodes) * horizon, env_id)
    result = evaluate_policy(policy, env_id, cfg.episodes, cfg.seed, cfg.deterministic,
                             cfg.num_envs, on_step=on_step, on_episode=on_episode)
    checkpoint = getattr(policy, "checkpoint", None) or source  # LoadedPolicy names its file
    result.meta = {
        "checkpoint": str(checkpoint),
        "run": str(run_dir) if run_dir is not None else None,
        "policy_env": policy.env_id,
        "policy_id": getattr(policy, "policy_id", None),
        "content_hash": getattr(policy, "content_hash", None),
    }
    payload = result.to_json()
    if run_dir is not None and cfg.write_run_file:
        path = eval_json_path(run_dir, env_id, policy.env_id)
        atomic_write_json(path, payload)
        written.append(path)
    if cfg.json_path is not None and str(cfg.json_path) != "-":
        atomic_write_json(Path(cfg.json_path), payload)
        written.append(Path(cfg.json_path))
    return EvalOutcome(payload, written, result)
