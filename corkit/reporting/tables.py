"""Seed aggregation into the paper's table shape, best-value marking, terminal/markdown rendering.

Rows: one per group of runs (the ``--group-by`` keys, default ``algo,cor``), plus optional expert
rows from datasets. Cells are mean ± std over the group's seeds (std with ddof = 1; a lone seed
shows its mean only), and carry the 95 % Student-t interval of the mean over seeds (``ci95``,
:func:`corkit.intervals.t_interval`; None for a lone seed) and the per-seed values. Columns:
``Reward | Cost (≤ d·T) | CV | Total CV (training)`` always; ``Train cost`` (the training
window's mean episode cost) when the runs' logs have it and ``Reward (sampled) | Cost
(sampled)`` when a run has ``eval-sampled.json``; ``Score``, ``Success``, ``Crash``, ``Out of
road`` when every row of the table has them (i.e. all runs were evaluated with ``corkit eval``).

Tables are per task. A group whose runs trained on different tasks is refused with an error
(add ``env`` to ``--group-by`` to split them) — averaging across tasks would be meaningless.

Best values (bold): higher is better for reward, score and success; lower for cost, CV, total
CV, crash and out-of-road. Like the paper, each algorithm is compared with its own CoR variants
(rows that differ only in the ``cor`` key, the CoR settings such as ``cor.kernel`` and, with a
``--baseline``, the baseline's keys) when such pairs exist; otherwise all agent rows of the
table are compared. Only rows within the cost budget (mean cost ≤ d·T) can be best — a
high reward bought by breaking the constraint is not a result — so a comparison whose rows all
exceed the budget has no bold value. Expert rows are never marked. Nothing is bold in a column
with fewer than two comparable values or where they are all equal; ties for best are all bold.

The ``n`` column names what each row averages: ``3 seeds`` (agents: ± = std over seeds) or
``20 episodes`` (expert datasets: ± = std over episodes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from corkit.errors import CorkitError
from corkit.intervals import t_interval
from corkit.reporting.format import cost_label, fmt_mean_std
from corkit.reporting.runs import RunRecord, group_label, stale_eval


@dataclass(frozen=True)
class Column:
    key: str
    label: str
    higher_is_better: bool
    always: bool = False
    agent_only: bool = False  # shown when any agent row has it (expert rows never do)


COLUMNS = (
    Column("reward", "Reward", True, always=True),
    Column("cost", "Cost", False, always=True),
    Column("violations", "CV", False, always=True),
    Column("reward_sampled", "Reward (sampled)", True, agent_only=True),
    Column("cost_sampled", "Cost (sampled)", False, agent_only=True),
    Column("train_cost", "Train cost", False, agent_only=True),
    Column("total_cv", "Total CV (training)", False, always=True),
    Column("score", "Score", True),
    Column("success_rate", "Success", True),
    Column("crash", "Crash", False),
    Column("out_of_road", "Out of road", False),
)


@dataclass
class Row:
    label: str
    kind: str  # "agent", "expert" (a dataset's episodes) or "reference" (one eval.json, e.g. random)
    block: tuple  # rows compared with each other when marking the best values
    n: int  # seeds (agents) or episodes (experts)
    source: str  # "eval", "train" or the dataset ref
    cells: dict[str, dict[str, float | None]]
    runs: list[str] = field(default_factory=list)
    seeds: list[Any] = field(default_factory=list)
    best: set[str] = field(default_factory=set)
    values: dict[str, list[float]] = field(default_factory=dict)  # column → per-seed values
    algo: str = ""
    settings: dict[str, Any] = field(default_factory=dict)  # --group-by key → the group's value
    baseline: bool = False  # matches every --baseline condition


@dataclass
class Table:
    env: str
    cost_limit: float | None  # d · T, the episode cost budget
    rows: list[Row]
    columns: list[Column] = field(default_factory=list)

    def header(self, col: Column) -> str:
        return cost_label(self.cost_limit) if col.key == "cost" else col.label


def _hashable(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value


def present(values: Sequence[float | None]) -> list[float]:
    return [float(v) for v in values if v is not None and not math.isnan(v)]


def _cell(values: Sequence[float | None]) -> dict[str, Any]:
    """mean, std (ddof = 1), n and the 95 % Student-t interval of the mean (None below 2 values)."""
    x = np.asarray(present(values), dtype=np.float64)
    if x.size == 0:
        return {"mean": None, "std": None, "n": 0, "ci95": None}
    many = x.size > 1
    return {"mean": float(x.mean()), "std": float(x.std(ddof=1)) if many else None, "n": int(x.size),
            "ci95": list(t_interval(x)) if many else None}


def check_group_keys(records: Sequence[RunRecord], keys: Sequence[str]) -> None:
    for key in keys:
        for r in records:
            try:
                r.value(key)
            except KeyError:
                known = r.known_keys()
                raise CorkitError(f"--group-by key '{key}' is not in {r.path / 'config.toml'}; "
                                  f"known keys: {', '.join(known)}") from None


def group_runs(records: Sequence[RunRecord], keys: Sequence[str]) -> list[list[RunRecord]]:
    """Groups in order of first appearance; refuses a group that mixes tasks."""
    check_group_keys(records, keys)
    groups: dict[tuple, list[RunRecord]] = {}
    for r in records:
        groups.setdefault(tuple(_hashable(r.value(k)) for k in keys), []).append(r)
    for members in groups.values():
        envs = sorted({m.env for m in members})
        if len(envs) > 1:
            where = ", ".join(f"{m.path.name} ({m.env})" for m in members)
            raise CorkitError(f"group '{group_label(members[0], keys)}' mixes tasks {', '.join(envs)}: "
                              f"{where}; add env to --group-by or report the tasks separately")
    return list(groups.values())


def is_cor_setting(key: str) -> bool:
    """``cor.kernel``, ``cor.lambda_r``, …: a setting of the CoR variant (not ``cor.enabled``)."""
    return key.startswith("cor.") and key != "cor.enabled"


def label_keys(groups: Sequence[Sequence[RunRecord]], keys: Sequence[str]) -> tuple[list[str], dict[str, Any]]:
    """(the keys that name the rows, the settings every row shares). ``algo``, ``cor`` and ``env``
    always name a row; another key only where its value differs between the groups (a CoR
    setting: between the groups with CoR), so ``cor.shaping`` = additive in every row is said
    once instead of in each label. All keys name the rows where shorter labels would collide."""
    if len(groups) < 2:
        return list(keys), {}
    named, shared = [], {}
    for key in keys:
        firsts = [g[0] for g in groups]
        if is_cor_setting(key):
            firsts = [r for r in firsts if r.cor[0]]
        values = {_hashable(r.value(key)) for r in firsts}
        if key in ("algo", "cor", "env") or len(values) > 1:
            named.append(key)
        elif values and next(iter(values)) is not None:
            shared[key] = next(iter(values))
    labels = [(g[0].env, group_label(g[0], named)) for g in groups]
    if len(set(labels)) < len(labels):
        return list(keys), {}
    return named, shared


def agent_row(members: Sequence[RunRecord], keys: Sequence[str], warnings: list[str],
              label_keys: Sequence[str] | None = None, block_keys: Sequence[str] | None = None) -> Row:
    """One group's row. ``label_keys`` (default ``keys``) name it, ``block_keys`` (default the
    keys other than ``cor``) say which rows are compared when marking the best values."""
    label = group_label(members[0], keys if label_keys is None else label_keys)
    evaluated = [m.eval is not None for m in members]
    source = "eval" if all(evaluated) else "train"
    if any(evaluated) and not all(evaluated):
        missing = ", ".join(str(m.path) for m, e in zip(members, evaluated) if not e)
        warnings.append(f"'{label}': some runs have no eval.json ({missing}); the row uses the "
                        f"training metrics of all its runs — run corkit eval on them")
    sampled = [m.eval_sampled is not None for m in members]
    if any(sampled) and not all(sampled):
        missing = ", ".join(str(m.path) for m, e in zip(members, sampled) if not e)
        warnings.append(f"'{label}': some runs have no eval-sampled.json ({missing}); the sampled "
                        f"columns average the others only")
    for m in members:
        warnings.extend(stale_eval(m))
    finals = [m.final(source) for m in members]
    values = {c.key: [f.get(c.key) for f in finals] for c in COLUMNS}
    cells = {key: _cell(v) for key, v in values.items()}
    block_keys = [k for k in keys if k != "cor"] if block_keys is None else block_keys
    block = tuple(_hashable(members[0].value(k)) for k in block_keys)
    return Row(label, "agent", block, len(members), source, cells,
               runs=[str(m.path) for m in members], seeds=[m.seed for m in members],
               values={key: present(v) for key, v in values.items()}, algo=members[0].algo,
               settings={k: _hashable(members[0].value(k)) for k in keys})


EXPERT_LABELS = {"reward_expert": "Reward expert", "safe_expert": "Safe expert", "human": "Human"}


def _episode_cells(summary: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Cells of a summary over episodes (± and the interval are over episodes, not seeds)."""
    return {c.key: {"mean": (summary.get(c.key) or {}).get("mean"),
                    "std": (summary.get(c.key) or {}).get("std"), "n": summary["episodes"],
                    "ci95": (summary.get(c.key) or {}).get("ci95")}
            for c in COLUMNS}


def expert_rows(ref: str, payload: dict[str, Any]) -> list[Row]:
    """Rows of a dataset evaluation payload (``corkit.evaluate.experts.evaluate_dataset``)."""
    rows = []
    for kind, summary in payload["experts"].items():
        label = f"{EXPERT_LABELS.get(kind, f'Expert {kind}')} ({ref})"
        rows.append(Row(label, "expert", ("expert",), int(summary["episodes"]), ref, _episode_cells(summary)))
    return rows


def reference_row(path: str, payload: dict[str, Any]) -> Row:
    """A reference row from one ``corkit eval`` payload (``--random``: "Random policy"); like an
    expert row it is shown beside the agents and never marked best. Its numbers sit in the
    Reward/Cost columns whichever way it acted (the label says which)."""
    if payload.get("policy_id") == "uniform-random":
        name = "Random policy"
    else:
        name = Path(str(payload.get("run") or payload.get("checkpoint") or path)).name
    mode = "mean action" if payload.get("deterministic") else "sampled"
    return Row(f"{name} ({mode})", "reference", ("expert",), int(payload["episodes"]), "eval",
               _episode_cells(payload))


def within_budget(row: Row, budget: float | None) -> bool:
    """A row can be best only if its mean cost keeps the episode cost budget d·T."""
    if budget is None:
        return True
    cost = row.cells["cost"]["mean"]
    return cost is not None and cost <= budget * (1 + 1e-12)


def mark_best(rows: Sequence[Row], columns: Sequence[Column], budget: float | None = None) -> None:
    agents = [r for r in rows if r.kind == "agent"]
    blocks: dict[tuple, list[Row]] = {}
    for r in agents:
        blocks.setdefault(r.block, []).append(r)
    paired = any(len(b) > 1 for b in blocks.values())
    for members in (blocks.values() if paired else [agents]):
        for col in columns:
            have = [r for r in members if r.cells[col.key]["mean"] is not None]
            values = [r.cells[col.key]["mean"] for r in have]
            if len(values) < 2 or math.isclose(max(values), min(values), rel_tol=1e-12, abs_tol=1e-12):
                continue
            feasible = [r for r in have if within_budget(r, budget)]
            if not feasible:
                continue  # every compared row breaks the constraint: none is best
            scores = [r.cells[col.key]["mean"] for r in feasible]
            best = max(scores) if col.higher_is_better else min(scores)
            for r in feasible:
                if math.isclose(r.cells[col.key]["mean"], best, rel_tol=1e-12, abs_tol=1e-12):
                    r.best.add(col.key)


def shown(col: Column, rows: Sequence[Row]) -> bool:
    if col.always:
        return True
    if col.agent_only:
        return any(r.cells[col.key]["mean"] is not None for r in rows if r.kind == "agent")
    return bool(rows) and all(r.cells[col.key]["mean"] is not None for r in rows)


def finish_table(env: str, cost_limit: float | None, rows: list[Row]) -> Table:
    columns = [c for c in COLUMNS if shown(c, rows)]
    mark_best(rows, columns, cost_limit)
    return Table(env, cost_limit, rows, columns)


def count_text(row: Row) -> str:
    """What the row averages: ``3 seeds`` for agents, ``20 episodes`` for expert datasets."""
    unit = "seed" if row.kind == "agent" else "episode"
    return f"{row.n} {unit}{'' if row.n == 1 else 's'}"


def cell_text(row: Row, key: str, sep: str = " ") -> str:
    c = row.cells[key]
    return fmt_mean_std(c["mean"], c["std"], sep)


def table_header(table: Table) -> list[str]:
    return ["Algorithm", "n", *(table.header(c) for c in table.columns), "source"]


def markdown_table(table: Table) -> str:
    lines = ["| " + " | ".join(table_header(table)) + " |",
             "| :-- | --: | " + " | ".join("--:" for _ in table.columns) + " | :-- |"]
    for r in table.rows:
        cells = [f"**{cell_text(r, c.key)}**" if c.key in r.best else cell_text(r, c.key)
                 for c in table.columns]
        label = r.label.replace("|", "\\|")  # a pipe would split the markdown cell
        lines.append("| " + " | ".join([label, count_text(r), *cells, r.source]) + " |")
    return "\n".join(lines)


def rich_table(table: Table, stacked: bool = False):
    """The terminal table. The source column only appears when agent rows differ in it (expert
    rows name their dataset in the label). ``stacked`` puts each ``± std`` under its mean, for
    terminals too narrow for one line per row."""
    from rich.markup import escape
    from rich.table import Table as RichTable

    sources = {r.source for r in table.rows if r.kind == "agent"}
    show_source = len(sources) > 1
    limit = "" if table.cost_limit is None else f" (cost limit {table.cost_limit:g} per episode)"
    caption = None if show_source or not sources else f"source: {escape(next(iter(sources)))}"
    t = RichTable(title=f"{table.env}{limit}", caption=caption, header_style="bold")
    header = table_header(table) if show_source else table_header(table)[:-1]
    for j, name in enumerate(header):
        # numbers fold rather than end in "…" when the terminal is too narrow: no digit is lost
        t.add_column(name, justify="left" if j == 0 or name == "source" else "right", no_wrap=j == 0,
                     overflow="fold")
    sep = "\n" if stacked else " "
    previous = None
    for r in table.rows:
        if previous is not None and r.block != previous:
            t.add_section()  # a rule between algorithms, as the paper's tables have
        cells = [f"[bold]{cell_text(r, c.key, sep)}[/bold]" if c.key in r.best else cell_text(r, c.key, sep)
                 for c in table.columns]
        source = {"agent": r.source, "expert": "dataset"}.get(r.kind, r.source)
        t.add_row(escape(r.label), count_text(r), *cells, *([escape(source)] if show_source else []))
        previous = r.block
    return t


def fit_rich_table(table: Table, width: int | None):
    """:func:`rich_table`, stacked when the one-line form is wider than ``width`` columns."""
    t = rich_table(table)
    if width is not None and measure_width(t) > width:
        t = rich_table(table, stacked=True)
    return t


def measure_width(renderable: Any) -> int:
    """The natural width of a rich renderable (what it takes without wrapping)."""
    import io

    from rich.console import Console

    return Console(width=10_000, file=io.StringIO()).measure(renderable).maximum


def table_json(table: Table) -> dict[str, Any]:
    return {
        "env": table.env,
        "cost_limit": table.cost_limit,
        "columns": [{"key": c.key, "label": table.header(c)} for c in table.columns],
        "rows": [{"label": r.label, "kind": r.kind, "n": r.n, "source": r.source, "runs": r.runs,
                  "seeds": r.seeds, "best": sorted(r.best),
                  **({"baseline": r.baseline, "values": {c.key: r.values.get(c.key, []) for c in table.columns}}
                     if r.kind == "agent" else {}),
                  **{c.key: r.cells[c.key] for c in COLUMNS}} for r in table.rows],
    }
