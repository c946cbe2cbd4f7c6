"""Why CoR helps or not (issue 24, item 5): what the shaping did along training, per cell.

Reads run folders (a run's ``config.toml`` and ``metrics.csv``: the pipeline's run folders or
their committed copies under ``results/claim-table/runs``), groups them as the claim table does
(algorithm + CoR kernel, shaping, λr + cost limit) and prints, per cell and per fifth of
training (mean over seeds):

* CoR a step (``cor_mean``: CoR of the states the agent visited);
* the reward shaping a step, (ep_reward_shaped − ep_reward) / ep_length, beside the task reward
  a step (ep_reward / ep_length): how much of what the agent optimised was CoR;
* the cost shaping a step, and the task cost a step;
* the Lagrange multiplier (PPO-Lag's λ; TRC's dual ν of the step).

    python benchmarks/cor_diagnostics.py results/claim-table/runs
    python benchmarks/cor_diagnostics.py results/claim-table/runs --out docs/cor_diagnostics.md
"""

from __future__ import annotations

import argparse
import math
import sys
import tomllib
import warnings
from collections import defaultdict
from pathlib import Path

import numpy as np

from corkit import fsio
from corkit.training import metrics as metrics_mod

PHASES = 5  # fifths of training


def cell_of(config: dict) -> str:
    run, cor = config["run"], config.get("cor", {})
    label = run["algo"]
    if cor.get("enabled"):
        label += f"+CoR {cor.get('kernel')} {cor.get('shaping', 'additive')} λr={cor.get('lambda_r'):.3g}"
    return label + f" d={run['cost_limit']:g}"


def _num(row: dict, key: str) -> float:
    try:
        return float(row.get(key, "nan"))
    except (TypeError, ValueError):
        return math.nan


def phase_means(rows: list[dict]) -> dict[str, list[float]]:
    """Per fifth of the run: the per-step quantities of the module docstring."""
    out: dict[str, list[float]] = defaultdict(list)
    for chunk in np.array_split(np.arange(len(rows)), PHASES):
        part = [rows[i] for i in chunk]

        def mean(values: list[float]) -> float:
            values = [v for v in values if math.isfinite(v)]
            return float(np.mean(values)) if values else math.nan

        length = [max(_num(r, "ep_length"), 1.0) for r in part]
        out["cor"].append(mean([_num(r, "cor_mean") for r in part]))
        out["reward"].append(mean([_num(r, "ep_reward") / n for r, n in zip(part, length)]))
        out["reward_shaping"].append(mean([(_num(r, "ep_reward_shaped") - _num(r, "ep_reward")) / n
                                           for r, n in zip(part, length)]))
        out["cost"].append(mean([_num(r, "ep_cost") / n for r, n in zip(part, length)]))
        out["cost_shaping"].append(mean([(_num(r, "ep_cost_shaped") - _num(r, "ep_cost")) / n
                                         for r, n in zip(part, length)]))
        out["multiplier"].append(mean([_num(r, "multiplier") for r in part]))
    return out


def collect(roots: list[Path]) -> dict[str, list[dict[str, list[float]]]]:
    cells: dict[str, list[dict[str, list[float]]]] = defaultdict(list)
    for root in roots:
        for config_path in sorted(root.rglob("config.toml")):
            metrics_path = config_path.parent / "metrics.csv"
            if not metrics_path.is_file():
                continue
            config = tomllib.loads(config_path.read_text())
            cells[cell_of(config)].append(phase_means(metrics_mod.read(metrics_path)))
    return dict(sorted(cells.items()))


def render(cells: dict[str, list[dict[str, list[float]]]]) -> str:
    fifths = " | ".join(f"{i + 1}/{PHASES}" for i in range(PHASES))
    lines = ["Per fifth of training, mean over seeds (per step: task reward / reward shaping; task cost / "
             "cost shaping; CoR; multiplier).", "",
             f"| cell | seeds | quantity | {fifths} |", "| :-- | --: | :-- |" + " --: |" * PHASES]
    names = {"reward": "task reward", "reward_shaping": "reward shaping", "cost": "task cost",
             "cost_shaping": "cost shaping", "cor": "CoR", "multiplier": "multiplier"}
    for cell, runs in cells.items():
        for i, (key, name) in enumerate(names.items()):
            with warnings.catch_warnings():  # a quantity no seed has (CoR without CoR): shown as —
                warnings.simplefilter("ignore", RuntimeWarning)
                values = np.nanmean(np.array([r[key] for r in runs], float), axis=0)
            shown = " | ".join("—" if not math.isfinite(v) else f"{v:.4g}" for v in values)
            lines.append(f"| {cell if i == 0 else ''} | {len(runs) if i == 0 else ''} | {name} | {shown} |")
    return "\n".join(lines)


def table_main(argv: list[str] | None, doc: str, collect_cells, render_cells, nothing: str) -> int:
    """The command line of a per-cell table over run folders (this script's and
    line_search_stats.py's): roots → ``collect_cells`` → ``render_cells`` → stdout (and --out);
    ``nothing`` names what no run had."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("roots", nargs="+", type=Path, help="folders holding run folders")
    parser.add_argument("--out", type=Path, help="also write the table (markdown) here")
    args = parser.parse_args(argv)
    missing = [str(r) for r in args.roots if not r.is_dir()]
    if missing:
        print(f"error: not a folder: {', '.join(missing)}", file=sys.stderr)
        return 2
    cells = collect_cells(args.roots)
    if not cells:
        print(f"error: no {nothing} under {', '.join(map(str, args.roots))}", file=sys.stderr)
        return 2
    text = render_cells(cells)
    print(text)
    if args.out:
        fsio.write_text(args.out, text + "\n")  # a temp file renamed into place
    return 0


def main(argv: list[str] | None = None) -> int:
    return table_main(argv, __doc__, collect, render, "run folders (config.toml + metrics.csv)")


if __name__ == "__main__":
    sys.exit(main())
