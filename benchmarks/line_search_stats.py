"""Which trust-region updates are wasted (issue 26, item 1): the line search per cell.

Reads run folders (``config.toml`` + ``metrics.csv``, e.g. ``results/claim-table/runs``), groups
them as :mod:`cor_diagnostics` does, and prints per cell, over every update of every seed:

* accepted — the share of updates whose line search accepted some fraction of the step
  (``step_accepted``); the rest left the policy unchanged: wasted updates;
* mean fraction — the mean accepted step fraction (``line_search_beta``; 0 for a rejected step);
* full step — the share of updates that took the whole step (fraction 1);
* backtracked — the share that were accepted only after shrinking the step;
* the share of updates in each of TRC's cases (``case``: recovery, infeasible, feasible-active,
  feasible-inactive; see ``corkit.algos.trust_region``), where the run records them.

    python benchmarks/line_search_stats.py results/claim-table/runs results/claim-table/experts

Runs written before ``step_accepted`` was logged have no line-search columns and are skipped.
"""

from __future__ import annotations

import math
import sys
import tomllib
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from cor_diagnostics import _num, cell_of, table_main  # noqa: E402  (the same cells as the CoR diagnostics)

from corkit.algos.trust_region import CASE_NAMES  # noqa: E402
from corkit.training import metrics as metrics_mod  # noqa: E402


def update_rows(rows: list[dict]) -> list[tuple[float, float, float]]:
    """(accepted, fraction, case) of each logged update; updates without a line search are left out."""
    out = []
    for r in rows:
        accepted, beta = _num(r, "step_accepted"), _num(r, "line_search_beta")
        if math.isfinite(accepted) and math.isfinite(beta):
            out.append((accepted, beta if accepted > 0 else 0.0, _num(r, "case")))
    return out


def summarize(updates: list[tuple[float, float, float]]) -> dict[str, float]:
    n = len(updates)
    accepted = [u for u in updates if u[0] > 0]
    summary = {
        "updates": float(n),
        "accepted": len(accepted) / n,
        "mean fraction": sum(u[1] for u in updates) / n,
        "full step": sum(u[1] >= 1.0 for u in accepted) / n,
        "backtracked": sum(u[1] < 1.0 for u in accepted) / n,
    }
    cases = [u[2] for u in updates if math.isfinite(u[2])]
    for case, name in sorted(CASE_NAMES.items()):
        summary[name] = sum(c == case for c in cases) / len(cases) if cases else math.nan
    return summary


def collect(roots: list[Path]) -> dict[str, tuple[int, dict[str, float]]]:
    """cell → (seeds with a line search, summary over all their updates)."""
    cells: dict[str, list[list[tuple[float, float, float]]]] = defaultdict(list)
    for root in roots:
        for config_path in sorted(root.rglob("config.toml")):
            metrics_path = config_path.parent / "metrics.csv"
            if not metrics_path.is_file():
                continue
            updates = update_rows(metrics_mod.read(metrics_path))
            if updates:
                cells[cell_of(tomllib.loads(config_path.read_text()))].append(updates)
    return {cell: (len(runs), summarize([u for run in runs for u in run])) for cell, runs in sorted(cells.items())}


def render(cells: dict[str, tuple[int, dict[str, float]]]) -> str:
    keys = list(next(iter(cells.values()))[1])
    lines = ["Line search per cell, over every update of every seed (shares of updates).", "",
             "| cell | seeds | " + " | ".join(keys) + " |", "| :-- | --: |" + " --: |" * len(keys)]
    for cell, (seeds, summary) in cells.items():
        shown = [f"{int(v):,}" if k == "updates" else ("—" if not math.isfinite(v) else f"{v:.3f}")
                 for k, v in summary.items()]
        lines.append(f"| {cell} | {seeds} | " + " | ".join(shown) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    return table_main(argv, __doc__, collect, render, "run with a logged line search (step_accepted)")


if __name__ == "__main__":
    sys.exit(main())
