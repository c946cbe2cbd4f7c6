"""``corkit report``: aggregate runs over seeds into the paper's tables and learning curves."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, List, Optional

import typer

from corkit.cli.common import console, print_json


def report_command(
    runs: Annotated[List[Path], typer.Argument(help="Run directories (or folders holding run directories).")],
    group_by: Annotated[str, typer.Option("--group-by", help="Config keys that form a row: algo, cor, env, seed, or any config key (e.g. cor.mode, cost_limit).")] = "algo,cor",
    out: Annotated[Path, typer.Option("--out", help="Folder for report.md, report.json and the plots.")] = Path("report"),
    dataset: Annotated[List[str], typer.Option("--dataset", help="Add expert rows from a dataset NAME@V (repeatable).")] = [],
    datasets_root: Annotated[Optional[Path], typer.Option("--datasets-root", help="Datasets folder (default $CORKIT_DATASETS or ./datasets).")] = None,
    reference: Annotated[List[Path], typer.Option("--reference", help="Add a reference row from a corkit eval payload (eval.json), e.g. corkit eval --random's (repeatable).")] = [],
    baseline: Annotated[List[str], typer.Option("--baseline", help="KEY=VALUE a baseline row meets (repeatable, all must hold; keys as in --group-by, e.g. cor=false, cost_limit=0.025): every other row is compared with its algorithm's baseline (Welch: Δ, 95% CI, t, p, %).")] = [],
    plots: Annotated[bool, typer.Option("--plots/--no-plots", help="Draw learning curves (PNG and SVG).")] = True,
    json_out: Annotated[bool, typer.Option("--json", help="Print report.json instead of the tables.")] = False,
) -> None:
    """Reward | Cost (≤ d·T) | CV | Total CV (training) per group, best bold; curves; report.md.

    Numbers come from each run's eval.json when present, else from the end of its training log;
    Train cost and Total CV from the training log, the sampled columns from eval-sampled.json.
    A group whose runs trained on different tasks is refused (add env to --group-by).
    With --baseline, a claim table: each cell vs its base algorithm, 95% CIs over seeds.
    """
    from corkit.reporting import ReportConfig, build_report

    cfg = ReportConfig(runs=list(runs), group_by=[k.strip() for k in group_by.split(",") if k.strip()],
                       out=out, datasets=list(dataset), datasets_root=datasets_root, plots=plots,
                       references=list(reference),
                       baseline=list(baseline))
    report = build_report(cfg)
    if json_out:
        print_json(report.payload)
        return
    for table in report.rich_tables(width=console.width):
        console.print(table)
    from corkit.reporting import claims as claims_mod

    for t in report.tables:
        comps = report.comparisons.get(t.env, [])
        for comp, line in zip(comps, claims_mod.verdicts(t, comps)):
            console.print(f"{claims_mod.verdict_heading(t, comp)}: {line}", highlight=False, soft_wrap=True)
    for warning in report.warnings:
        console.print(f"[yellow]warning:[/] {warning}", highlight=False)
    for line in report.payload.get("scope", []):  # what these runs can and cannot show
        console.print(line, style="dim", highlight=False, soft_wrap=True)
    console.print(f"wrote {report.markdown_path}" + (f" and {len(report.figures)} figure(s)" if report.figures else ""),
                  style="dim")
