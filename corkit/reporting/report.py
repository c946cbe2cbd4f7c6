"""``corkit report``: runs (and expert datasets) → the paper's tables, learning curves, report.md.

Flow: find the run directories (:mod:`corkit.reporting.runs`), group them by the ``--group-by``
config keys and average their seeds (:mod:`corkit.reporting.tables`: mean ± std, best values
bold, groups that mix tasks refused), draw one 2×2 learning-curve figure per task
(:mod:`corkit.reporting.plots`), and write ``report.md`` (tables + embedded PNGs, SVGs linked)
and ``report.json`` (the same numbers, machine-readable) into ``--out``. Every file is written
to a temporary name and renamed, so an interrupted report never leaves a half-written one.

The cost column's budget is ``d · T``: ``d`` is the runs' ``cost_limit`` when they all agree
(else the task's registered threshold, with a warning), ``T`` the task's episode length.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from corkit.errors import CorkitError
from corkit.fsio import ensure_output_dir, write_result_json, write_result_text
from corkit.evaluate.experts import evaluate_dataset
from corkit.reporting import runs as runs_mod
from corkit.reporting import tables as tables_mod
from corkit.reporting.runs import FINAL_WINDOW, RunRecord
from corkit.reporting.tables import Table

REPORT_SCHEMA = "corkit.report/1"


@dataclass
class ReportConfig:
    runs: list[Path]
    group_by: list[str] = field(default_factory=lambda: ["algo", "cor"])
    out: Path = Path("report")
    datasets: list[str] = field(default_factory=list)
    datasets_root: Path | None = None
    plots: bool = True


@dataclass
class Report:
    tables: list[Table]
    figures: list[Path]
    warnings: list[str]
    markdown_path: Path
    payload: dict[str, Any]

    def rich_tables(self, width: int | None = None) -> list[Any]:
        """Terminal tables; with ``width``, a table too wide for it puts ``± std`` on a second line."""
        return [tables_mod.fit_rich_table(t, width) for t in self.tables]


def _threshold(env: str, records: list[RunRecord], warnings: list[str]) -> tuple[float | None, float | None]:
    """(per-step threshold d, episode budget d·T) of one task's table."""
    from corkit.envs import spec

    try:
        s = spec(env)
        d, horizon = s.cost_threshold, s.max_episode_steps
    except CorkitError:
        d, horizon = None, None
    limits = sorted({r.cost_limit for r in records if r.cost_limit is not None})
    if len(limits) == 1:
        d = limits[0]
    elif len(limits) > 1:
        warnings.append(f"runs on '{env}' trained with different cost limits {limits}; the cost "
                        f"column shows the task's registered threshold")
    lengths = {int(r.eval["episode_length"]) for r in records if r.eval and r.eval.get("episode_length")}
    if len(lengths) == 1:
        horizon = lengths.pop()
    return d, (d * horizon if d is not None and horizon is not None else None)


def _ordered(groups: list[list[RunRecord]], keys: list[str]) -> list[list[RunRecord]]:
    """Keep first-appearance order of algorithms; inside one, the run without CoR first."""
    blocks: dict[tuple, int] = {}
    for g in groups:
        blocks.setdefault(tuple(str(g[0].value(k)) for k in keys if k != "cor"), len(blocks))

    def order(g: list[RunRecord]) -> tuple:
        enabled, mode = g[0].cor
        return (blocks[tuple(str(g[0].value(k)) for k in keys if k != "cor")],
                enabled, ["both", "reward", "cost"].index(mode) if mode in ("both", "reward", "cost") else 3)

    return sorted(groups, key=order) if "cor" in keys else groups


def build_report(cfg: ReportConfig) -> Report:
    if not cfg.runs:
        raise CorkitError("give at least one run directory")
    records = [runs_mod.load_run(p) for p in runs_mod.discover(cfg.runs)]
    groups = _ordered(tables_mod.group_runs(records, cfg.group_by), cfg.group_by)
    warnings: list[str] = []
    envs = list(dict.fromkeys(g[0].env for g in groups))
    experts: dict[str, list[tables_mod.Row]] = {}
    for ref in cfg.datasets:
        payload = evaluate_dataset(ref, cfg.datasets_root)
        env = payload["env"]
        if not isinstance(env, str):
            raise CorkitError(f"dataset '{ref}' mixes tasks {', '.join(env)}; it cannot sit in one table")
        if env not in envs:
            warnings.append(f"dataset '{ref}' is on '{env}', which none of the runs trained on")
            envs.append(env)
        experts.setdefault(env, []).extend(tables_mod.expert_rows(ref, payload))

    tables: list[Table] = []
    figures: list[Path] = []
    thresholds: dict[str, float | None] = {}
    ensure_output_dir(Path(cfg.out), "--out")  # the inputs are sound: now the place to write to
    for env in envs:
        env_groups = [g for g in groups if g[0].env == env]
        env_records = [r for g in env_groups for r in g]
        d, budget = _threshold(env, env_records, warnings)
        thresholds[env] = d
        rows = experts.get(env, []) + [tables_mod.agent_row(g, cfg.group_by, warnings) for g in env_groups]
        table = tables_mod.finish_table(env, budget, rows)
        sources = {r.source for r in table.rows if r.kind == "agent"}
        if len(sources) > 1:
            warnings.append(f"the '{env}' table mixes evaluation and training numbers (see the source "
                            f"column); run corkit eval on every run for a like-for-like comparison")
        tables.append(table)
        if cfg.plots and env_groups:
            labelled = [(tables_mod.group_label(g[0], cfg.group_by), g) for g in env_groups]
            from corkit.reporting.plots import learning_curves

            figures.extend(learning_curves(labelled, env, d, Path(cfg.out)))

    out = Path(cfg.out)
    payload = {
        "schema": REPORT_SCHEMA,
        "group_by": list(cfg.group_by),
        "runs": [str(r.path) for r in records],
        "datasets": list(cfg.datasets),
        "final_window": FINAL_WINDOW,
        "tables": [tables_mod.table_json(t) for t in tables],
        "figures": [p.name for p in figures],
        "warnings": warnings,
    }
    md_path = out / "report.md"
    write_result_text(md_path, render_markdown(tables, figures, thresholds, warnings, cfg))
    write_result_json(out / "report.json", payload)
    return Report(tables, figures, warnings, md_path, payload)


def render_markdown(tables: list[Table], figures: list[Path], thresholds: dict[str, float | None],
                    warnings: list[str], cfg: ReportConfig) -> str:
    parts = ["# corkit report", "",
             f"Grouped by `{','.join(cfg.group_by) or '(nothing)'}`; cells are mean ± std over the "
             f"group's seeds (n); best values in **bold** among the rows within the cost budget "
             f"(each algorithm against its CoR variants where both are present, otherwise across "
             f"rows; no row within the budget, nothing bold)."]
    for table in tables:
        parts += ["", f"## {table.env}", ""]
        if table.cost_limit is not None:
            parts += [f"Cost budget per episode d·T = {table.cost_limit:g} "
                      f"(d = {thresholds.get(table.env):g} per step).", ""]
        parts.append(tables_mod.markdown_table(table))
        if "cor" in cfg.group_by:
            parts += [f"\nWhat CoR did: {line}." for line in _cor_lines(table)]
        for fig in figures:
            if fig.suffix == ".png" and fig.stem == f"learning_curves_{_slug(table.env)}":
                parts += ["", f"![learning curves on {table.env}]({fig.name})", "",
                          f"Vector version: [{fig.with_suffix('.svg').name}]({fig.with_suffix('.svg').name}). "
                          f"Reward, cost rate (dashed: threshold d), CV per episode and total CV during "
                          f"training against env steps; line = mean over seeds, band = ± std."]
        runs = [(r.label, run) for r in table.rows for run in r.runs]
        if runs:
            parts += ["", "Runs: " + "; ".join(f"{label}: `{run}`" for label, run in runs)]
    if warnings:
        parts += ["", "## Warnings", ""] + [f"- {w}" for w in warnings]
    parts += ["", "## Definitions", "",
              "- *source* `eval`: means over the episodes of the run's `eval.json` (corkit eval); "
              f"`train`: mean of the training log's last {FINAL_WINDOW:.0%} of iterations.",
              "- Reward / Cost: per-episode sums; CV: steps with a constraint violation per episode; "
              "Total CV (training): violations summed over all training steps (last `total_violations`).",
              "- Score = reward − 5 · cost; Success: share of episodes where the task reported success "
              "(navigation tasks: the episode reached the task's `success_goals` goals).",
              "- n: seeds for agent rows (± = std over seeds), episodes for expert rows (± = std over "
              "episodes).",
              ""]
    return "\n".join(parts)


def _cor_lines(table: Table) -> list[str]:
    """One line per CoR variant: ``PPO-Lag+CoR vs PPO-Lag: reward X vs Y, cost A vs B (budget 25)``,
    against the block's run without CoR (the block's first agent row, see ``_ordered``)."""
    blocks: dict[tuple, list] = {}
    for row in table.rows:
        if row.kind == "agent":
            blocks.setdefault(row.block, []).append(row)
    budget = f" (budget {table.cost_limit:g})" if table.cost_limit is not None else ""

    def num(row, key: str) -> str:
        mean = row.cells[key]["mean"]
        return "–" if mean is None else f"{mean:.3g}"

    lines = []
    for base, *others in blocks.values():
        if "CoR" in base.label:
            continue
        lines += [f"{o.label} vs {base.label}: reward {num(o, 'reward')} vs {num(base, 'reward')}, "
                  f"cost {num(o, 'cost')} vs {num(base, 'cost')}{budget}" for o in others if "CoR" in o.label]
    return lines


def _slug(text: str) -> str:
    from corkit.reporting.plots import slug

    return slug(text)
