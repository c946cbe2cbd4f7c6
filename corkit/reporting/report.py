"""``corkit report``: runs (and expert datasets) → the paper's tables, learning curves, report.md.

Flow: find the run directories (:mod:`corkit.reporting.runs`), group them by the ``--group-by``
config keys and average their seeds (:mod:`corkit.reporting.tables`: mean ± std, best values
bold, groups that mix tasks refused), draw one 2×2 learning-curve figure per task
(:mod:`corkit.reporting.plots`), and write ``report.md`` (tables + embedded PNGs, SVGs linked)
and ``report.json`` (the same numbers, machine-readable) into ``--out``. Every file is written
to a temporary name and renamed, so an interrupted report never leaves a half-written one.

Beside the table, ``report.md`` shows the claim columns as mean [95 % CI] over seeds. With
``--baseline KEY=VALUE`` (:mod:`corkit.reporting.claims`) the rows meeting the conditions are
baselines, every other row gets a "vs base" comparison (Welch) with its algorithm's baseline,
and the learning curves are drawn per algorithm (one line per cell) instead of per task.

The cost column's budget is ``d · T``: ``d`` is the runs' ``cost_limit`` when they all agree
(else the task's registered threshold, with a warning), ``T`` the task's episode length.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from corkit.errors import CorkitError
from corkit.fsio import ensure_output_dir, missing_dirs, remove_created_dirs, write_result_json, write_result_text
from corkit.evaluate.experts import evaluate_dataset
from corkit.reporting import claims as claims_mod
from corkit.reporting import scope as scope_mod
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
    references: list[Path] = field(default_factory=list)  # eval.json files shown as reference rows
    plots: bool = True
    baseline: list[str] = field(default_factory=list)  # KEY=VALUE conditions of the baseline rows


@dataclass
class Report:
    tables: list[Table]
    figures: list[Path]
    warnings: list[str]
    markdown_path: Path
    payload: dict[str, Any]
    comparisons: dict[str, list[dict[str, Any]]] = field(default_factory=dict)  # env → vs base

    def rich_tables(self, width: int | None = None) -> list[Any]:
        """Terminal tables; with ``width``, a table too wide for it puts ``± std`` on a second line.
        With a baseline, each task's "vs base" table follows."""
        out = [tables_mod.fit_rich_table(t, width) for t in self.tables]
        return out + [claims_mod.rich_comparisons(t, self.comparisons[t.env])
                      for t in self.tables if self.comparisons.get(t.env)]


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


def _ordered(groups: list[list[RunRecord]], keys: list[str], block_keys: list[str],
             baselines: list[bool]) -> tuple[list[list[RunRecord]], list[bool]]:
    """Keep first-appearance order of algorithms (blocks); inside one, baselines first, then
    the run without CoR."""
    blocks: dict[tuple, int] = {}
    for g in groups:
        blocks.setdefault(tuple(str(g[0].value(k)) for k in block_keys), len(blocks))

    def order(i: int) -> tuple:
        g = groups[i]
        enabled, mode = g[0].cor
        return (blocks[tuple(str(g[0].value(k)) for k in block_keys)], not baselines[i],
                enabled, ["both", "reward", "cost"].index(mode) if mode in ("both", "reward", "cost") else 3)

    if "cor" not in keys and not any(baselines):
        return groups, baselines
    idx = sorted(range(len(groups)), key=order)
    return [groups[i] for i in idx], [baselines[i] for i in idx]


def _block_keys(keys: list[str], baseline: list[str]) -> list[str]:
    """Keys whose rows are compared with each other (bold marks, rules between algorithms):
    all but cor, the CoR settings and the baseline's keys."""
    drop = {k for k, _ in claims_mod.parse_conditions(baseline)}
    return [k for k in keys if k != "cor" and not tables_mod.is_cor_setting(k) and k not in drop]


def build_report(cfg: ReportConfig) -> Report:
    """The report of ``cfg.runs`` written into ``cfg.out``; a failure removes the folder it
    created for it (an existing one keeps its earlier files)."""
    created = missing_dirs(cfg.out)
    try:
        return _build_report(cfg)
    except BaseException:
        remove_created_dirs(created)
        raise


def _read_reference(path: Path) -> dict[str, Any]:
    """A ``corkit eval`` payload (eval.json), checked enough to make a row of it."""
    if path.is_dir():
        raise CorkitError(f"reference '{path}' is a folder; give an eval.json file (corkit eval --out)")
    if not path.is_file():
        raise CorkitError(f"reference '{path}' does not exist; write it with corkit eval "
                          f"(e.g. corkit eval --random --env TASK --out {path})")
    try:
        payload = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise CorkitError(f"reference '{path}' is not readable JSON ({type(exc).__name__})") from None
    schema = str(payload.get("schema", "")) if isinstance(payload, dict) else ""
    if schema.startswith("corkit.eval-dataset/"):
        raise CorkitError(f"reference '{path}' evaluates a dataset; add its expert rows with --dataset NAME@V")
    if not schema.startswith("corkit.eval/") or not isinstance(payload.get("env"), str) \
            or not isinstance(payload.get("episodes"), int):
        raise CorkitError(f"reference '{path}' is not a corkit eval.json (no eval schema, env and episodes)")
    for col in tables_mod.COLUMNS:
        cell = payload.get(col.key)
        if cell is not None and not (isinstance(cell, dict) and isinstance(cell.get("mean"), (int, float, type(None)))):
            raise CorkitError(f"reference '{path}': '{col.key}' is not a summary table with a mean; "
                              f"write the file again with corkit eval")
    return payload


def _build_report(cfg: ReportConfig) -> Report:
    if not cfg.runs:
        raise CorkitError("give at least one run directory")
    records = [runs_mod.load_run(p) for p in runs_mod.discover(cfg.runs)]
    groups = tables_mod.group_runs(records, cfg.group_by)
    baselines = (claims_mod.mark_baselines(groups, cfg.baseline, cfg.group_by) if cfg.baseline
                 else [False] * len(groups))
    block_keys = _block_keys(cfg.group_by, cfg.baseline)
    groups, baselines = _ordered(groups, cfg.group_by, block_keys, baselines)
    is_base = {id(g): b for g, b in zip(groups, baselines)}
    named, shared = tables_mod.label_keys(groups, cfg.group_by)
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
    for path in cfg.references:
        payload = _read_reference(Path(path))
        if payload["env"] not in envs:
            warnings.append(f"reference '{path}' is on '{payload['env']}', which none of the runs trained on")
            envs.append(payload["env"])
        experts.setdefault(payload["env"], []).append(tables_mod.reference_row(str(path), payload))

    tables: list[Table] = []
    figures: list[Path] = []
    env_figures: dict[str, list[tuple[str, Path]]] = {}
    comparisons: dict[str, list[dict[str, Any]]] = {}
    thresholds: dict[str, float | None] = {}
    ensure_output_dir(Path(cfg.out), "--out")  # the inputs are sound: now the place to write to
    for env in envs:
        env_groups = [g for g in groups if g[0].env == env]
        env_records = [r for g in env_groups for r in g]
        d, budget = _threshold(env, env_records, warnings)
        thresholds[env] = d
        agents = []
        for g in env_groups:
            agents.append(tables_mod.agent_row(g, cfg.group_by, warnings, named, block_keys))
            agents[-1].baseline = is_base[id(g)]
        table = tables_mod.finish_table(env, budget, experts.get(env, []) + agents)
        sources = {r.source for r in table.rows if r.kind == "agent"}
        if len(sources) > 1:
            warnings.append(f"the '{env}' table mixes evaluation and training numbers (see the source "
                            f"column); run corkit eval on every run for a like-for-like comparison")
        tables.append(table)
        if cfg.baseline:
            comparisons[env] = claims_mod.compare(table, warnings)
        if cfg.plots and env_groups:
            drawn = _draw(env, env_groups, agents, d, Path(cfg.out), by_algo=bool(cfg.baseline))
            env_figures[env] = drawn
            figures.extend(p for _, png in drawn for p in (png, png.with_suffix(".svg")))

    out = Path(cfg.out)
    payload = {
        "schema": REPORT_SCHEMA,
        "group_by": list(cfg.group_by),
        "runs": [str(r.path) for r in records],
        "datasets": list(cfg.datasets),
        "references": [str(p) for p in cfg.references],
        "final_window": FINAL_WINDOW,
        "baseline": list(cfg.baseline),
        "shared_settings": {k: v for k, v in shared.items()},
        "tables": [{**tables_mod.table_json(t), "claim_columns": claims_mod.claim_keys(t),
                    **({"comparisons": comparisons[t.env]} if t.env in comparisons else {})} for t in tables],
        "figures": [p.name for p in figures],
        "warnings": warnings,
    }
    payload["scope"] = scope_mod.scope_lines(tables, records)  # what these runs can show, in the report
    md_path = out / "report.md"
    write_result_text(md_path, render_markdown(tables, env_figures, thresholds, warnings, cfg,
                                               comparisons, shared) + scope_mod.markdown(payload["scope"]))
    write_result_json(out / "report.json", payload)
    return Report(tables, figures, warnings, md_path, payload, comparisons)


def _draw(env: str, groups: list[list[RunRecord]], rows: list[tables_mod.Row], d: float | None,
          out: Path, by_algo: bool) -> list[tuple[str, Path]]:
    """(caption, PNG) of the task's learning curves: one figure, or one per algorithm (each cell
    a line, its baselines black) when there is a baseline."""
    from corkit.reporting.plots import learning_curves

    labelled = [(row.label, g) for row, g in zip(rows, groups)]
    if not by_algo:
        return [(f"learning curves on {env}", learning_curves(labelled, env, d, out)[0])]
    drawn = []
    for algo in dict.fromkeys(row.algo for row in rows):
        name = runs_mod.ALGO_LABELS.get(algo, algo)
        mine = [(lab, g) for (lab, g), row in zip(labelled, rows) if row.algo == algo]
        bases = {row.label for row in rows if row.algo == algo and row.baseline}
        png = learning_curves(mine, env, d, out, name=f"{env}_{algo}", title=f"{env}, {name}",
                              highlight=bases)[0]
        drawn.append((f"learning curves of {name} on {env}", png))
    return drawn


def render_markdown(tables: list[Table], figures: dict[str, list[tuple[str, Path]]],
                    thresholds: dict[str, float | None], warnings: list[str], cfg: ReportConfig,
                    comparisons: dict[str, list[dict[str, Any]]] | None = None,
                    shared: dict[str, Any] | None = None) -> str:
    comparisons = comparisons or {}
    parts = ["# corkit report", "",
             f"Grouped by `{','.join(cfg.group_by) or '(nothing)'}`; cells are mean ± std over the "
             f"group's seeds (n); best values in **bold** among the rows within the cost budget "
             f"(each algorithm against its CoR variants where both are present, otherwise across "
             f"rows; no row within the budget, nothing bold)."]
    if shared:
        parts += ["", "Same in every row (so not in the labels): "
                  + ", ".join(f"`{k}` = {runs_mod.value_text(v)}" for k, v in shared.items())
                  + (" (in the rows with CoR)" if any(tables_mod.is_cor_setting(k) for k in shared) else "")
                  + "."]
    if cfg.baseline:
        parts += ["", f"Baseline: the rows with `{' '.join(cfg.baseline)}`; every other row is "
                  f"compared with its algorithm's baseline (vs base)."]
    for table in tables:
        parts += ["", f"## {table.env}", ""]
        if table.cost_limit is not None:
            parts += [f"Cost budget per episode d·T = {table.cost_limit:g} "
                      f"(d = {thresholds.get(table.env):g} per step).", ""]
        parts.append(tables_mod.markdown_table(table))
        if "cor" in cfg.group_by and not cfg.baseline:
            parts += [f"\nWhat CoR did: {line}." for line in _cor_lines(table)]
        if any(r.kind == "agent" for r in table.rows):
            parts += ["", f"### {table.env}: mean [95% CI] over seeds", "",
                      claims_mod.markdown_intervals(table)]
        if comparisons.get(table.env):
            parts += ["", "What CoR did, and what each change without CoR did (Δ with its 95% Welch "
                      "interval over seeds):", ""]
            comps = comparisons[table.env]
            parts += [f"- {line}" + ("" if claims_mod.verdict_heading(table, comp) == "What CoR did" else " (no CoR)")
                      for comp, line in zip(comps, claims_mod.verdicts(table, comps))]
            parts += ["", f"### {table.env}: vs base", "",
                      "Δ = cell − base (difference of the means over seeds) with its 95% Welch "
                      "interval; Δ % = Δ / |base|; t, df, p: Welch's test (two-sided).", "",
                      claims_mod.markdown_comparisons(table, comparisons[table.env])]
        for caption, fig in figures.get(table.env, []):
            svg = fig.with_suffix(".svg").name
            parts += ["", f"![{caption}]({fig.name})", "",
                      f"Vector version: [{svg}]({svg}). "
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
              f"- Train cost: mean `ep_cost` of the training log's last {FINAL_WINDOW:.0%} of iterations "
              "(whatever the source); Reward / Cost (sampled): `eval-sampled.json`, an evaluation with "
              "sampled instead of mean actions.",
              "- [95% CI]: Student-t interval of the mean over seeds, mean ± t(0.975, n−1) · s/√n.",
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

