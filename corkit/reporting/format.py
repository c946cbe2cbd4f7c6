"""Number formatting and the metric tables of ``corkit eval`` (shared with ``corkit report``)."""

from __future__ import annotations

import math
from typing import Any, Mapping

# metric key → column label; the cost label gets the episode budget appended ("Cost (≤ 25)")
EVAL_METRIC_LABELS = {
    "score": "Score",
    "reward": "Reward",
    "cost": "Cost",
    "violations": "CV",
    "success_rate": "Success",
    "crash": "Crash",
    "out_of_road": "Out of road",
}


# Printed under every table that shows both: a safe expert's "cost 31.7, CV 0" reads as a
# contradiction until one knows that the two count different things.
COST_VS_CV = ("cost = the task's per-step cost summed over an episode (on the navigation tasks a smooth "
              "hazard proximity: it rises near a hazard, so it is above 0 without entering one); "
              "CV = steps with a constraint violation (a yes/no event, e.g. inside a hazard) per episode")


def fmt_num(value: float | int | None) -> str:
    """Four significant digits; thousands separated; '—' for a missing value."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "—"
    v = float(value)
    if abs(v) >= 1000:
        return f"{v:,.0f}"
    if v == 0:
        return "0"
    text = f"{v:.4g}"
    return text if "e" not in text else f"{v:.2e}"


def fmt_spread(value: float | None) -> str:
    """A std or other spread: two significant digits (the mean keeps four), whole numbers from 10."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "—"
    v = float(value)
    if v == 0:
        return "0"
    if abs(v) >= 10:
        return f"{v:,.0f}"
    text = f"{v:.2g}"
    return text if "e" not in text else f"{v:.1e}"


def fmt_limit(limit: float | None) -> str:
    return "" if limit is None else f"{limit:g}"


def cost_label(limit: float | None) -> str:
    """The paper's cost column header: ``Cost (≤ 25)``."""
    return "Cost" if limit is None else f"Cost (≤ {fmt_limit(limit)})"


def fmt_mean_std(mean: float | None, std: float | None, sep: str = " ") -> str:
    """``mean ± std`` (``sep="\n"`` puts ``± std`` on a second line, for narrow terminals)."""
    if mean is None:
        return "—"
    return fmt_num(mean) if std is None else f"{fmt_num(mean)}{sep}± {fmt_spread(std)}"


def fmt_ci(summary: Mapping[str, Any]) -> str:
    """``[low, high]`` of a summary's 95 % interval (``ci95``); '—' when there is none.

    A bare number is an old payload's (``corkit.eval/1``) Student-t half-width."""
    ci = summary.get("ci95")
    if summary.get("mean") is None or ci is None:
        return "—"
    low, high = (ci if isinstance(ci, (list, tuple)) else (summary["mean"] - ci, summary["mean"] + ci))
    return f"[{fmt_num(low)}, {fmt_num(high)}]"


def eval_table(subjects: Mapping[str, Mapping[str, Any]], cost_limit: float | None
               ) -> tuple[list[str], list[list[str]]]:
    """(columns, rows) with one row per metric: 'mean ± std' and the 95 % CI per subject.

    ``subjects`` maps a name (a checkpoint, an expert kind) to an eval payload or one entry of a
    dataset payload's ``experts``. One subject gets a separate CI column; several get one column
    each with the CI on a second line (keeps three experts within 80 columns). Metrics no
    subject reports (crash on a nav task) are left out.
    """
    names = list(subjects)
    single = len(names) == 1
    columns = ["metric", *([f"{names[0]} mean ± std", "95% CI"] if single else names)]
    rows: list[list[str]] = []
    for key, label in EVAL_METRIC_LABELS.items():
        if all(subjects[n][key]["mean"] is None for n in names):
            continue
        row = [cost_label(cost_limit) if key == "cost" else label]
        for n in names:
            s = subjects[n][key]
            cell, ci = fmt_mean_std(s["mean"], s["std"]), fmt_ci(s)
            row += [cell, ci] if single else [cell if ci == "—" else f"{cell}\n{ci}"]
        rows.append(row)
    counts = [str(subjects[n]["episodes"]) for n in names]
    rows.append(["episodes", *(counts + [""] if single else counts)])
    return columns, rows
