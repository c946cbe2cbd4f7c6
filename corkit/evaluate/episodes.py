"""One episode's metrics (reward, cost, CV, score, success, crash, out-of-road) and their
summaries; the definitions are in :mod:`corkit.evaluate`."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Sequence

import numpy as np

from corkit.envs import step_cv
from corkit.errors import CorkitError
from corkit.intervals import CI_METHODS, summarize

SCORE_COST_COEF = 5.0  # l_c in the paper's score Θ = R − l_c · C
METRICS = ("reward", "cost", "violations", "score", "success_rate", "crash", "out_of_road")
EVAL_SCHEMA = "corkit.eval/2"  # /2: ci95 is [low, high] from the interval fit for each metric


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
class EpisodeAccumulator:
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
        self.violations += step_cv(info)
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
    acc = EpisodeAccumulator(episode, seed)
    for r, info in zip(rewards, infos, strict=True):
        acc.add(r, info)
    return acc.finish()


# metric → interval kind (corkit.intervals): Wilson for the success rate, the bootstrap for the
# non-negative sums and counts, Student-t for reward and score (either sign)
INTERVAL_KINDS = {"reward": "real", "cost": "nonneg", "violations": "nonneg", "score": "real",
                  "success_rate": "rate", "crash": "nonneg", "out_of_road": "nonneg"}


def ci_methods() -> dict[str, str]:
    """metric → how its ``ci95`` was computed (written into every eval payload)."""
    return {m: CI_METHODS[k] for m, k in INTERVAL_KINDS.items()}


def summarize_episodes(rows: Sequence[EpisodeMetrics]) -> dict[str, dict[str, Any]]:
    """The seven fixed metric summaries over a list of episodes (``{mean, std, ci95,
    ci_method}``, ``ci95`` = [low, high] from the interval fit for the metric)."""
    values = {
        "reward": [e.reward for e in rows], "cost": [e.cost for e in rows],
        "violations": [e.violations for e in rows], "score": [e.score for e in rows],
        "success_rate": [e.success for e in rows], "crash": [e.crash for e in rows],
        "out_of_road": [e.out_of_road for e in rows],
    }
    return {m: summarize(v, INTERVAL_KINDS[m]) for m, v in values.items()}
