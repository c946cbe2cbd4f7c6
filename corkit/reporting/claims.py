"""The claim table: each cell against its base algorithm, with 95 % intervals over seeds.

``corkit report --baseline KEY=VALUE`` (repeatable; every condition must hold for every run of a
row) marks the baseline rows. Each other agent row is compared with the baseline row of the same
algorithm on the same task; where several baseline rows of that algorithm exist, with the one(s)
sharing the most ``--group-by`` values with it. Per claim column (reward, cost, CV, the sampled
evaluation's reward and cost, train cost, total CV — those the table shows):

* the difference of means Δ = x̄ − ȳ (the cell minus its baseline), with the Welch interval
  Δ ± t₀.₉₇₅,ν · se, se = √(s²ₓ/nₓ + s²ᵧ/nᵧ) (sample variances, ddof = 1);
* Welch's t = Δ / se with the Welch–Satterthwaite degrees of freedom
  ν = se⁴ / ((s²ₓ/nₓ)² / (nₓ − 1) + (s²ᵧ/nᵧ)² / (nᵧ − 1)), and the two-sided p = 2 · F_ν(−|t|)
  (F the Student-t CDF of :func:`corkit.intervals.t_cdf`);
* the relative change 100 · Δ / |ȳ| in %.

The test needs two seeds on each side and some spread (se > 0); otherwise only Δ and the
relative change are given. Keys resolve as in ``--group-by`` (:meth:`RunRecord.value`): ``cor``
takes true/false or a mode, booleans true/false, numbers compare as numbers, ``none`` matches a
setting that does not apply (a CoR setting of a run without CoR); other values compare as text,
ignoring case.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from corkit.errors import CorkitError
from corkit.intervals import t_cdf, t_quantile
from corkit.reporting.format import fmt_num
from corkit.reporting.runs import RunRecord, group_label
from corkit.reporting.tables import Row, Table

CLAIM_KEYS = ("reward", "cost", "violations", "reward_sampled", "cost_sampled", "train_cost", "total_cv")
TRUE, FALSE = {"true", "yes", "on", "1"}, {"false", "no", "off", "0"}
NONE = {"none", "null", ""}


# ---------------------------------------------------------------------------- statistics
def welch(x: Sequence[float], y: Sequence[float]) -> dict[str, Any]:
    """Welch's comparison of the mean of ``x`` (a cell's seeds) with that of ``y`` (its baseline's)."""
    a, b = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    out: dict[str, Any] = {"n": int(a.size), "n_base": int(b.size), "mean": None, "mean_base": None,
                           "diff": None, "ci95": None, "t": None, "df": None, "p": None, "rel_pct": None}
    if a.size == 0 or b.size == 0:
        return out
    ma, mb = float(a.mean()), float(b.mean())
    out.update(mean=ma, mean_base=mb, diff=ma - mb, rel_pct=100.0 * (ma - mb) / abs(mb) if mb != 0 else None)
    if a.size < 2 or b.size < 2:
        return out
    va, vb = float(a.var(ddof=1)) / a.size, float(b.var(ddof=1)) / b.size
    se2 = va + vb
    if not se2 > 0:
        return out  # no spread on either side: no test
    df = se2 * se2 / (va * va / (a.size - 1) + vb * vb / (b.size - 1))
    se = math.sqrt(se2)
    t = (ma - mb) / se
    half = t_quantile(0.975, df) * se
    out.update(t=t, df=df, p=min(1.0, 2.0 * t_cdf(-abs(t), df)), ci95=[ma - mb - half, ma - mb + half])
    return out


# ---------------------------------------------------------------------------- --baseline
def parse_conditions(items: Sequence[str]) -> list[tuple[str, str]]:
    out = []
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise CorkitError(f"--baseline '{item}' is not KEY=VALUE (e.g. --baseline cor=false)")
        out.append((key.strip(), value.strip()))
    return out


def holds(record: RunRecord, key: str, want: str) -> bool:
    try:
        value = record.value(key)
    except KeyError:
        return False
    w = want.casefold()
    if key == "cor":
        enabled, mode = value
        return (not enabled) if w in FALSE | NONE else enabled and (w in TRUE or w == mode.casefold())
    if value is None:
        return w in NONE
    if isinstance(value, bool):
        return w in (TRUE if value else FALSE)
    if isinstance(value, (int, float)):
        try:
            return math.isclose(float(value), float(want), rel_tol=1e-9, abs_tol=1e-12)
        except ValueError:
            return False
    return str(value).casefold() == w


def mark_baselines(groups: Sequence[Sequence[RunRecord]], items: Sequence[str], keys: Sequence[str]) -> list[bool]:
    """Which groups are baselines: every run of the group meets every condition. One error line
    for an unknown key, a condition no run meets, or a group split by a condition."""
    conditions = parse_conditions(items)
    records = [r for g in groups for r in g]
    for key, want in conditions:
        known = False
        for r in records:
            try:
                r.value(key)
                known = True
                break
            except KeyError:
                pass
        if not known:
            raise CorkitError(f"--baseline key '{key}' is not in any run's config.toml; known keys: "
                              f"{', '.join(records[0].known_keys())}")
        if not any(holds(r, key, want) for r in records):
            seen = sorted({str(_shown(r, key)) for r in records})
            raise CorkitError(f"--baseline {key}={want} matches no run (values: {', '.join(seen)})")
    flags = []
    for g in groups:
        meets = [all(holds(r, k, v) for k, v in conditions) for r in g]
        if any(meets) and not all(meets):
            split = next(k for k, v in conditions if len({holds(r, k, v) for r in g}) > 1)
            raise CorkitError(f"--baseline {split}=… holds for some runs of '{group_label(g[0], keys)}' "
                              f"but not others; add {split} to --group-by")
        flags.append(all(meets))
    if not any(flags):
        raise CorkitError(f"--baseline {' '.join(items)}: no row meets all the conditions together")
    return flags


def _shown(record: RunRecord, key: str) -> Any:
    try:
        return record.value(key)
    except KeyError:
        return "?"


# ---------------------------------------------------------------------------- comparisons
def claim_keys(table: Table) -> list[str]:
    shown = {c.key for c in table.columns}
    return [k for k in CLAIM_KEYS if k in shown]


def pairs(table: Table, warnings: list[str]) -> list[tuple[Row, Row]]:
    """(cell, baseline) per non-baseline agent row: the same algorithm's baseline row sharing the
    most --group-by values with it (all of them on a tie)."""
    agents = [r for r in table.rows if r.kind == "agent"]
    bases = [r for r in agents if r.baseline]
    out = []
    for row in agents:
        if row.baseline:
            continue
        own = [b for b in bases if b.algo == row.algo]
        if not own:
            warnings.append(f"'{row.label}' on '{table.env}' has no baseline row of its algorithm; "
                            f"it is not compared")
            continue
        shared = [sum(b.settings.get(k) == v for k, v in row.settings.items()) for b in own]
        out += [(row, b) for b, s in zip(own, shared) if s == max(shared)]
    return out


def compare(table: Table, warnings: list[str]) -> list[dict[str, Any]]:
    keys = claim_keys(table)
    return [{"label": row.label, "base": base.label,
             "metrics": {k: welch(row.values.get(k, []), base.values.get(k, [])) for k in keys}}
            for row, base in pairs(table, warnings)]


# ---------------------------------------------------------------------------- rendering
VERDICT_KEYS = ("total_cv", "reward", "cost")  # what the claim is about: violations at equal reward


def verdict(comp: dict[str, Any], labels: dict[str, str], n: tuple[int, int]) -> str:
    """One line per comparison: each claim metric's Δ % and Δ with its 95 % Welch interval, and
    whether the interval excludes zero — the quickstart's "what CoR did" line."""
    parts = []
    for key in VERDICT_KEYS:
        m = comp["metrics"].get(key)
        if m is None or m["diff"] is None:
            continue
        ci = m["ci95"]
        rel = "" if m["rel_pct"] is None else f"{fmt_signed(m['rel_pct'])} %, "
        sure = "" if ci is None else (" (excludes 0)" if ci[0] > 0 or ci[1] < 0 else " (includes 0)")
        interval = "" if ci is None else f" [{fmt_num(ci[0])}, {fmt_num(ci[1])}]"
        parts.append(f"{labels[key]} {rel}Δ {fmt_signed(m['diff'])}{interval}{sure}")
    return f"{comp['label']} vs {comp['base']} ({n[0]} vs {n[1]} seeds): " + "; ".join(parts)


def verdict_heading(table: Table, comp: dict[str, Any]) -> str:
    """"What CoR did" for a cell trained with CoR; "What the change did" for one without it
    (the tighter-threshold control, a changed setting): it is not CoR's effect."""
    row = next((r for r in table.rows if r.label == comp["label"]), None)
    cor = row.settings.get("cor") if row is not None else None
    return "What CoR did" if isinstance(cor, tuple) and cor[0] else "What the change did"


def verdicts(table: Table, comparisons: list[dict[str, Any]]) -> list[str]:
    labels, seeds = _labels(table), {r.label: r.n for r in table.rows if r.kind == "agent"}
    return [verdict(c, labels, (seeds.get(c["label"], 0), seeds.get(c["base"], 0))) for c in comparisons]


def fmt_ci_cell(cell: dict[str, Any]) -> str:
    """``12.3 [10.1, 14.5]``; the mean alone for one seed; '—' without a value."""
    if cell.get("mean") is None:
        return "—"
    ci = cell.get("ci95")
    return fmt_num(cell["mean"]) if ci is None else f"{fmt_num(cell['mean'])} [{fmt_num(ci[0])}, {fmt_num(ci[1])}]"


def fmt_signed(value: float | None) -> str:
    return "—" if value is None else ("+" if value > 0 else "") + fmt_num(value)


def fmt_p(p: float | None) -> str:
    if p is None:
        return "—"
    return f"{p:.2g}" if p >= 1e-4 else f"{p:.1e}"


def comparison_cells(m: dict[str, Any]) -> list[str]:
    """Cell, base, Δ [95 % CI], Δ %, t, df, p of one metric."""
    ci = m["ci95"]
    diff = fmt_signed(m["diff"]) + ("" if ci is None else f" [{fmt_num(ci[0])}, {fmt_num(ci[1])}]")
    return [fmt_num(m["mean"]), fmt_num(m["mean_base"]), diff,
            "—" if m["rel_pct"] is None else f"{fmt_signed(m['rel_pct'])} %",
            "—" if m["t"] is None else f"{m['t']:.2f}", "—" if m["df"] is None else f"{m['df']:.1f}",
            fmt_p(m["p"])]


COMPARISON_HEADER = ["Cell", "vs", "Metric", "Cell mean", "Base mean", "Δ [95% CI]", "Δ %", "t", "df", "p"]


def _labels(table: Table) -> dict[str, str]:
    return {c.key: table.header(c) for c in table.columns}


def markdown_intervals(table: Table) -> str:
    """The claim columns as mean [95 % CI] over seeds, one row per agent row."""
    keys, labels = claim_keys(table), _labels(table)
    lines = ["| Cell | n | " + " | ".join(labels[k] for k in keys) + " |",
             "| :-- | --: | " + " | ".join("--:" for _ in keys) + " |"]
    for r in table.rows:
        if r.kind == "agent":
            name = r.label.replace("|", "\\|") + (" (base)" if r.baseline else "")
            lines.append(f"| {name} | {r.n} | " + " | ".join(fmt_ci_cell(r.cells[k]) for k in keys) + " |")
    return "\n".join(lines)


def markdown_comparisons(table: Table, comparisons: list[dict[str, Any]]) -> str:
    labels = _labels(table)
    lines = ["| " + " | ".join(COMPARISON_HEADER) + " |",
             "| :-- | :-- | :-- | " + " | ".join("--:" for _ in COMPARISON_HEADER[3:]) + " |"]
    for comp in comparisons:
        first = True
        for key, m in comp["metrics"].items():
            head = [comp["label"], comp["base"]] if first else ["", ""]
            head = [h.replace("|", "\\|") for h in head]
            lines.append("| " + " | ".join([*head, labels[key], *comparison_cells(m)]) + " |")
            first = False
    return "\n".join(lines)


def rich_comparisons(table: Table, comparisons: list[dict[str, Any]]):
    from rich.markup import escape
    from rich.table import Table as RichTable

    labels = _labels(table)
    t = RichTable(title=f"{table.env}: vs base (Welch, 95% CI)", header_style="bold")
    for j, name in enumerate(COMPARISON_HEADER):
        t.add_column(name, justify="left" if j < 3 else "right", overflow="fold")
    for i, comp in enumerate(comparisons):
        if i:
            t.add_section()
        for j, (key, m) in enumerate(comp["metrics"].items()):
            head = [escape(comp["label"]), escape(comp["base"])] if j == 0 else ["", ""]
            t.add_row(*head, escape(labels[key]), *comparison_cells(m))
    return t
