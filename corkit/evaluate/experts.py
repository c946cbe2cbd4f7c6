"""Expert datasets through the evaluation lens: the same metrics per expert kind.

``corkit eval --dataset NAME@V`` and ``corkit report --dataset`` read the recorded episodes'
metadata (``corkit.datasets.load(ref).episodes``: return, cost sum, violations, success, and
crash / out_of_road where a task records them) and summarise them per expert kind exactly as
:mod:`corkit.evaluate` summarises a policy's episodes (score = return − 5 · cost), so experts
and agents share one table. Expert kinds are listed in the paper's order: reward expert, safe
expert, human, then any other.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from corkit.envs.registry import spec
from corkit.errors import CorkitError
from corkit.datasets.lerobot import expert_sort_key
from corkit.evaluate.episodes import SCORE_COST_COEF, EpisodeMetrics, ci_methods, summarize_episodes

DATASET_EVAL_SCHEMA = "corkit.eval-dataset/2"  # /2: ci95 is [low, high] (see corkit.intervals)

_EPISODE_COLUMNS = ("expert", "return", "cost", "violations", "success")


def summarize_episode_table(episodes: Any) -> dict[str, dict[str, Any]]:
    """Per expert kind, the seven metric summaries of a dataset's episode table.

    ``episodes`` is the pandas DataFrame of ``corkit.datasets.load(ref).episodes`` (columns
    ``expert, return, cost, violations, success`` and optionally ``crash, out_of_road``).
    """
    missing = [c for c in _EPISODE_COLUMNS if c not in episodes.columns]
    if missing:
        raise CorkitError(f"dataset episode table lacks column(s) {', '.join(missing)}; "
                          f"re-collect it with this corkit version")
    out: dict[str, dict[str, Any]] = {}
    for kind, frame in _by_expert(episodes):
        rows = dataset_rows(frame)
        out[kind] = {**summarize_episodes(rows), "episodes": len(rows)}
    return out




def _by_expert(episodes: Any) -> list[tuple[str, Any]]:
    """Episode groups per expert kind, in the paper's order: reward, safe, human, others."""
    groups = [(str(kind), frame) for kind, frame in episodes.groupby("expert", sort=True)]
    return sorted(groups, key=lambda g: expert_sort_key(g[0]))


def dataset_rows(frame: Any) -> list[EpisodeMetrics]:
    """The recorded episodes of a dataset as :class:`EpisodeMetrics` (success → 0/1)."""
    def opt(row: Any, key: str) -> int | None:
        if key not in frame.columns or row[key] is None or (isinstance(row[key], float) and math.isnan(row[key])):
            return None
        return int(row[key])

    rows = []
    for i, (_, row) in enumerate(frame.iterrows()):
        index = int(row["episode_index"]) if "episode_index" in frame.columns else i
        length = int(row["length"]) if "length" in frame.columns else 0
        seed = int(row["seed"]) if "seed" in frame.columns and row["seed"] is not None else None
        rows.append(EpisodeMetrics(index, seed, length, float(row["return"]), float(row["cost"]),
                                   int(row["violations"]), int(bool(row["success"])),
                                   opt(row, "crash"), opt(row, "out_of_road")))
    return rows


def load_dataset(ref: str, root: Path | None = None) -> Any:
    """``corkit.datasets.load(ref, root)`` (root None: $CORKIT_DATASETS or ./datasets)."""
    from corkit.datasets import load as load_version  # pandas/pyarrow: only when a dataset is read

    return load_version(ref, root)


def evaluate_dataset(ref: str, root: Path | None = None) -> dict[str, Any]:
    """The eval payload of a dataset: per expert kind summaries and the per-episode rows."""
    episodes = load_dataset(ref, root).episodes
    if len(episodes) == 0:
        raise CorkitError(f"dataset '{ref}' has no episodes")
    env_ids = sorted({str(e) for e in episodes["env_id"]}) if "env_id" in episodes.columns else []
    payload: dict[str, Any] = {
        "schema": DATASET_EVAL_SCHEMA,
        "dataset": ref,
        "env": env_ids[0] if len(env_ids) == 1 else env_ids,
        "episodes": int(len(episodes)),
        "score_cost_coef": SCORE_COST_COEF,
        "ci95_method": ci_methods(),
        "experts": summarize_episode_table(episodes),
    }
    if len(env_ids) == 1:
        try:
            s = spec(env_ids[0])
            payload.update(cost_threshold=s.cost_threshold, episode_length=s.max_episode_steps,
                           episode_cost_limit=s.episode_cost_limit)
        except CorkitError:
            pass  # a dataset of a task this install does not register: no threshold to show
    payload["per_episode"] = [
        {"expert": kind, **row.to_row()}
        for kind, frame in _by_expert(episodes) for row in dataset_rows(frame)
    ]
    return payload
