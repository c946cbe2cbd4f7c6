"""What a report's runs can and cannot show, said in the report itself.

A short run at one cost budget and a few seeds shows what CoR did in those runs; it cannot
show the paper's result (agents trained for millions of steps, 5 seeds). A reader of
``report.md`` should not need the README to know which one a table is, so every report ends
with a few plain sentences computed from its own runs: how long they trained, how many seeds
a row has, how many budgets, and whether any agent ended within its budget.
"""

from __future__ import annotations

from typing import Any, Sequence

# Budgets at or above this count as the paper's scale: its own runs and the CPU-scale learning
# checks train for 1 M steps or more (OmniSafe's PointGoal1 benchmarks: 10 M).
PAPER_SCALE_STEPS = 1_000_000


def _int(value: Any) -> int | None:
    try:
        return int(value)
    except (TypeError, ValueError):
        return None


def scope_lines(tables: Sequence, records: Sequence) -> list[str]:
    """One sentence per finding, over every table's agent rows (empty when there are none)."""
    by_path = {str(r.path): r for r in records}
    lines: list[str] = []
    for table in tables:
        agents = [row for row in table.rows if row.kind == "agent"]
        runs = [by_path[p] for row in agents for p in row.runs if p in by_path]
        if not runs:
            continue
        steps = sorted({s for s in (_int(r.run_table.get("steps")) for r in runs) if s is not None})
        seeds = sorted({row.n for row in agents})
        budgets = {r.cost_limit for r in runs}
        trained = " to ".join(f"{s:,}" for s in (steps[:1] + steps[-1:] if len(steps) > 1 else steps))
        seed_text = " to ".join(map(str, seeds[:1] + seeds[-1:] if len(seeds) > 1 else seeds))
        head = (f"{table.env}: {len(runs)} run(s) of {trained or '?'} env steps, {seed_text} seed(s) a row, "
                f"{'one cost budget' if len(budgets) == 1 else f'{len(budgets)} cost budgets'}")
        short = bool(steps) and steps[-1] < PAPER_SCALE_STEPS
        if short:
            lines.append(f"{head}: short runs. They show how these agents compare after {steps[-1]:,} steps "
                         f"at this budget, not the paper's result (agents trained {PAPER_SCALE_STEPS:,}+ "
                         f"steps, 5 seeds), nor whether a difference lasts once the agents converge.")
        else:
            lines.append(f"{head}.")
        if max(seeds) < 2:
            lines.append(f"{table.env}: one seed a row, so a difference between rows may be seed noise "
                         f"and no interval can tell.")
        elif min(seeds) < 2:
            lines.append(f"{table.env}: some rows have one seed (no interval): a difference from them may "
                         f"be seed noise.")
        elif min(seeds) < 5:
            lines.append(f"{table.env}: {min(seeds)} seeds in the smallest row: the 95% intervals are wide, "
                         f"so only a large difference is more than noise.")
        if table.cost_limit is not None:
            costs = [row.cells.get("cost", {}).get("mean") for row in agents]
            if costs and all(c is not None and c > table.cost_limit for c in costs):
                lines.append(f"{table.env}: no agent ends within the cost budget of {table.cost_limit:g}: "
                             f"the comparison is between agents that are not yet safe.")
    return lines


def markdown(lines: Sequence[str]) -> str:
    """The report's closing section (empty when there is nothing to say)."""
    if not lines:
        return ""
    return "\n".join(["", "## What these runs can and cannot show", "", *[f"- {ln}" for ln in lines], ""])
