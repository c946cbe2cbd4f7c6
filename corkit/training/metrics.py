"""Per-iteration metrics: one ``metrics.csv`` row per iteration and TensorBoard scalars.

The CSV is appended and flushed row by row; on resume it is rewritten (atomically) with the
rows up to the checkpoint's iteration only, so an interrupted run never shows duplicated or
lost iterations. Rows are read by the file's own header, so a run written by a corkit with
fewer columns resumes with its rows kept (the new columns read ``nan`` there). TensorBoard events use the env step as x-axis and, on resume, purge the
events logged after the checkpoint.
"""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path
from typing import Any

from corkit import fsio

COLUMNS = (
    "iteration", "env_steps", "time_s", "ep_reward", "ep_cost", "ep_violations", "ep_reward_shaped",
    "ep_cost_shaped", "ep_length", "episodes", "cost_rate", "total_violations", "kl", "entropy",
    "multiplier", "value_loss", "cost_value_loss", "cor_mean", "steps_per_s",
    "cost_estimate", "case", "line_search_beta", "collect_s", "update_s", "cor_s",
    "cost_surrogate", "cost_std_estimate",
    # the off-policy family: the imitation term, warm-up updates and the update's phases
    "bc_log_likelihood", "warmup", "targets_s", "critics_s", "policy_s",
    # the rollout's phases: the vector env's step, choosing the actions
    "env_s", "act_s",
    # the trust-region line search: 1 when a fraction of the step was accepted (its fraction is
    # line_search_beta), 0 when every trial failed and the policy stayed — a wasted update
    "step_accepted",
)
# Columns that measure wall-clock time: they differ between otherwise identical runs.
TIMING_COLUMNS = ("time_s", "steps_per_s", "collect_s", "update_s", "cor_s", "targets_s", "critics_s", "policy_s",
                  "env_s", "act_s")


def _fmt(value: Any) -> str:
    if isinstance(value, bool):
        return str(int(value))
    if isinstance(value, int):
        return str(value)
    value = float(value)
    return "nan" if math.isnan(value) else repr(value)


class MetricsLog:
    def __init__(self, run_dir: Path, tensorboard: bool = True, resume_iteration: int | None = None,
                 purge_step: int | None = None):
        self.path = Path(run_dir) / "metrics.csv"
        if resume_iteration is not None:
            truncate(self.path, resume_iteration)
        new = not self.path.exists() or self.path.stat().st_size == 0
        self._fh = open(self.path, "a", newline="")
        self._csv = csv.writer(self._fh)
        if new:
            self._csv.writerow(COLUMNS)
            self._fh.flush()
        self._tb = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter  # slow import, only when wanted

            self._tb = SummaryWriter(str(run_dir), purge_step=purge_step)

    def write(self, row: dict[str, Any]) -> None:
        self._csv.writerow([_fmt(row.get(c, math.nan)) for c in COLUMNS])
        self._fh.flush()
        os.fsync(self._fh.fileno())
        if self._tb is not None:
            step = int(row["env_steps"])
            for c in COLUMNS[2:]:
                v = row.get(c, math.nan)
                if isinstance(v, (int, float)) and math.isfinite(v):
                    self._tb.add_scalar(f"train/{c}", v, step)
            self._tb.flush()

    def close(self) -> None:
        self._fh.close()
        if self._tb is not None:
            self._tb.close()


def read(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def truncate(path: Path, iteration: int) -> None:
    """Keep the header and the complete rows with iteration ≤ ``iteration`` (atomic rewrite)."""
    path = Path(path)
    if not path.exists():
        return
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        return
    header = rows[0]
    kept = [COLUMNS]
    for r in rows[1:]:
        if len(r) != len(header):
            continue  # a row cut short by a kill
        try:
            it = int(r[0])
        except ValueError:
            continue
        if it <= iteration:
            values = dict(zip(header, r))
            kept.append([values.get(c, "nan") for c in COLUMNS])
    with fsio.atomic_open(path, "w", newline="") as fh:
        csv.writer(fh).writerows(kept)
