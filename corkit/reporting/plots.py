"""Learning curves: reward, cost rate (threshold dashed), CV and total CV against env steps.

Each group's seeds are linearly interpolated onto one common grid of env steps (200 points
from the earliest first logged step to the latest last one of the table's runs); a seed
contributes only inside its own logged range (NaN outside, no extrapolation). The line is the
mean over the seeds present at a step, the shaded band mean ± std (ddof = 1) where at least
two seeds are present. Figures are drawn with matplotlib's object API on the Agg canvas (no
display, no pyplot global state) and saved as PNG and SVG (SVG without a date, so a report
of unchanged runs is byte-identical). A report with a baseline draws one figure per algorithm
of a task: its cells in colour, its baselines (``highlight``) in black and grey.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Collection, Sequence

import numpy as np

from corkit import fsio
from corkit.reporting.runs import RunRecord

# (metrics.csv column, panel title, draw the per-step cost threshold d as a dashed line)
CURVES = (
    ("ep_reward", "Episode reward", False),
    ("cost_rate", "Cost rate", True),
    ("ep_violations", "CV per episode", False),
    ("total_violations", "Total CV (training)", False),
)
GRID_POINTS = 200


def common_grid(runs: Sequence[RunRecord], points: int = GRID_POINTS) -> np.ndarray:
    lo = min(float(r.metrics["env_steps"].iloc[0]) for r in runs)
    hi = max(float(r.metrics["env_steps"].iloc[-1]) for r in runs)
    return np.linspace(lo, hi, points) if hi > lo else np.array([lo])


def on_grid(runs: Sequence[RunRecord], column: str, grid: np.ndarray) -> np.ndarray:
    """(n_runs, len(grid)) values, NaN outside each run's logged range or without the column."""
    out = np.full((len(runs), grid.size), np.nan)
    for i, r in enumerate(runs):
        if column not in r.metrics.columns:
            continue
        frame = r.metrics[["env_steps", column]].dropna()
        if frame.empty:
            continue
        x = frame["env_steps"].to_numpy(np.float64)
        y = frame[column].to_numpy(np.float64)
        inside = (grid >= x[0]) & (grid <= x[-1])
        out[i, inside] = np.interp(grid[inside], x, y)
    return out


def band(values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mean, std, count) over runs at each grid point; std is NaN where fewer than 2 runs."""
    count = np.sum(~np.isnan(values), axis=0)
    mean = np.full(values.shape[1], np.nan)
    std = np.full(values.shape[1], np.nan)
    have = count > 0
    mean[have] = np.nanmean(values[:, have], axis=0)
    two = count > 1
    std[two] = np.nanstd(values[:, two], axis=0, ddof=1)
    return mean, std, count


def slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_") or "env"


def spread_caption(seeds: Sequence[int]) -> str:
    """What the figure's lines and bands are, given each group's number of seeds: a single
    seed has no spread, and a title promising one would mislead."""
    if max(seeds, default=1) <= 1:
        return "one seed per line (n = 1), no spread to show"
    if min(seeds) <= 1:
        return "mean ± std over seeds (no band where n = 1)"
    return "mean ± std over seeds"


def learning_curves(groups: Sequence[tuple[str, Sequence[RunRecord]]], env: str,
                    cost_threshold: float | None, out_dir: Path, name: str | None = None,
                    title: str | None = None, highlight: Collection[str] = ()) -> list[Path]:
    """Draw the 2×2 panel figure of one task (``learning_curves_<name or env>``); groups whose
    label is in ``highlight`` are drawn in black / grey, thicker. Returns the PNG and SVG paths."""
    import matplotlib

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    all_runs = [r for _, runs in groups for r in runs]
    grid = common_grid(all_runs)
    fig = Figure(figsize=(11, 7.5), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 2).ravel()
    palette = matplotlib.colormaps["tab10"]
    styles, coloured, greys = [], 0, ["black", "dimgray", "darkgray"]
    for label, _ in groups:  # (colour, line width): baselines in greys, the cells in tab10
        if label in highlight:
            styles.append((greys[min(len(greys) - 1, sum(s[1] > 2 for s in styles))], 2.4))
        else:
            styles.append((palette(coloured % 10), 1.6))
            coloured += 1
    for ax, (column, panel, threshold) in zip(axes, CURVES):
        for (label, runs), (color, lw) in zip(groups, styles):
            mean, std, _ = band(on_grid(runs, column, grid))
            if np.all(np.isnan(mean)):
                continue
            ax.plot(grid, mean, color=color, lw=lw, label=f"{label} (n={len(runs)})")
            ax.fill_between(grid, mean - std, mean + std, color=color, alpha=0.15, lw=0)
        if threshold and cost_threshold is not None:
            ax.axhline(cost_threshold, color="black", ls="--", lw=1.0, label=f"threshold d = {cost_threshold:g}")
        ax.set_title(panel)
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
    legend: dict[str, object] = {}
    for ax in axes:  # every group and the threshold once, whichever panels they appear in
        for handle, text in zip(*ax.get_legend_handles_labels()):
            legend.setdefault(text, handle)
    handles, labels = list(legend.values()), list(legend)
    if handles:
        # as many columns as the longest label leaves room for (≈ 150 characters across the
        # figure): long cell labels in three columns ran off both edges
        cols = max(1, min(3, len(handles), 150 // (max(len(t) for t in labels) + 6)))
        fig.legend(handles, labels, loc="outside lower center", ncols=cols, frameon=False)
    fig.suptitle(f"{title or env}: {spread_caption([len(runs) for _, runs in groups])}")
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = out_dir / f"learning_curves_{slug(name or env)}"
    paths = [stem.with_suffix(".png"), stem.with_suffix(".svg")]
    with matplotlib.rc_context({"svg.hashsalt": "corkit"}):
        for path, kwargs in ((paths[0], {"dpi": 110}), (paths[1], {"metadata": {"Date": None}})):
            with fsio.atomic_open(path, "wb") as fh:  # a half-drawn figure never replaces a good one
                fig.savefig(fh, format=path.suffix[1:], **kwargs)
    return paths
