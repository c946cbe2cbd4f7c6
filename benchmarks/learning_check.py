"""Learning checks (not in CI): a target of ``pipelines/learning-check.toml``, then its table.

The checks themselves are the pipeline — the same train / collect / store build / fit / eval /
report stages a user runs, with their caching, resume and ``--executor ray`` — and
``corkit report`` writes each result's table (reward, cost, CV with the mean action; total
CV during training) to ``ROOT/report-NAME/``. This script stays for a transition, because the
report cannot show two of the learning check's columns yet: the evaluation with sampled actions
(``eval-sampled.json`` beside each run's ``eval.json``; ``corkit report`` reads one evaluation
file per run) and the training cost (the report takes a run's training window only when it has
no ``eval.json``). It runs ``corkit pipeline run`` for the targets, reads each report's
``report.json`` and adds those two columns and the pass/fail checks (TRPO's return clearly
positive; TRC's and CPO's evaluation cost near or below the budget d·T, ≤ 1.2 × d·T); it
trains nothing itself and re-implements no matrix, reuse or table. Once ``corkit report`` has
the two columns, ``corkit pipeline run … --target`` alone is the whole check.

    python benchmarks/learning_check.py --target report-n20k            # result 1 (hours)
    python benchmarks/learning_check.py --target report-paper-batch --executor ray
    python benchmarks/learning_check.py --target report-n20k --table-only   # tabulate what is there
    python benchmarks/learning_check.py --var env=toy-cmdp --var "nets=hidden_sizes=[16, 16]" \\
        --var batch=400 --var root=.corkit/lc-toy --scale 0.002          # smoke test, ~1 min
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from corkit import pipeline as pl
from corkit.cli.main import app, command_table
from corkit.errors import CorkitError
from corkit.training import metrics as metrics_mod

PIPELINE = Path(__file__).resolve().parents[1] / "pipelines" / "learning-check.toml"
TRAIN_TAIL = 0.9  # training cost: mean episode cost over the last 10 % of training steps


def _mean_std(values: list[float], digits: int = 2) -> str:
    values = [v for v in values if v is not None and not math.isnan(v)]
    if not values:
        return "—"
    if len(values) == 1:
        return f"{values[0]:.{digits}f}"
    return f"{np.mean(values):.{digits}f} ± {np.std(values, ddof=1):.{digits}f}"


def _cell(cell: dict, digits: int = 2) -> str:
    """A report.json cell (mean, std over seeds) as the table shows it."""
    if cell["mean"] is None:
        return "—"
    if cell["n"] < 2 or cell["std"] is None:
        return f"{cell['mean']:.{digits}f}"
    return f"{cell['mean']:.{digits}f} ± {cell['std']:.{digits}f}"


def run_figures(run: Path) -> dict[str, float]:
    """What the report does not show yet: sampled-action evaluation and training cost."""
    out = {"sampled_reward": math.nan, "sampled_cost": math.nan}
    sampled = run / "eval-sampled.json"
    if sampled.is_file():
        payload = json.loads(sampled.read_text())
        out = {"sampled_reward": payload["reward"]["mean"], "sampled_cost": payload["cost"]["mean"]}
    rows = metrics_mod.read(run / "metrics.csv")
    last = float(rows[-1]["env_steps"])
    tail = [float(r["ep_cost"]) for r in rows if float(r["env_steps"]) > TRAIN_TAIL * last]
    out["train_cost"] = float(np.nanmean(tail)) if tail else math.nan
    return out


def table(report: dict, title: str) -> tuple[list[str], bool]:
    """Markdown lines of one report's learning-check table and checks; whether all checks passed."""
    lines, passed = [f"## {title}", ""], True
    for t in report["tables"]:
        budget = t["cost_limit"]
        lines += [f"{t['env']}, cost budget d·T = {budget:g}; mean ± std over seeds (ddof 1).", "",
                  "| algorithm | seeds | reward | cost | CV | reward (sampled) | cost (sampled) | training cost "
                  "| total CV (training) |", "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
        means: dict[str, float] = {}
        for row in (r for r in t["rows"] if r["kind"] == "agent"):
            extra = [run_figures(Path(run)) for run in row["runs"]]
            report_cells = [_cell(row[k]) for k in ("reward", "cost", "violations")]
            own = [_mean_std([e[k] for e in extra]) for k in ("sampled_reward", "sampled_cost", "train_cost")]
            lines.append(f"| {row['label']} | {row['n']} | {' | '.join(report_cells + own)} | "
                         f"{_cell(row['total_cv'], 0)} |")
            means[row["label"]] = {"reward": row["reward"]["mean"], "cost": row["cost"]["mean"]}
        checks = []
        if "TRPO" in means:
            checks.append(("TRPO return clearly positive (> 1)", means["TRPO"]["reward"] > 1.0, means["TRPO"]["reward"]))
        for label in ("TRC", "CPO"):
            if label in means:
                c = means[label]["cost"]
                checks.append((f"{label} evaluation cost near or below {budget:g} (≤ 1.2 × budget)",
                               c <= 1.2 * budget, c))
        if checks:
            lines += ["", "| check | passed | value |", "| --- | --- | ---: |"]
            lines += [f"| {name} | {'yes' if ok else 'NO'} | {v:.2f} |" for name, ok, v in checks]
        passed &= all(ok for _, ok, _ in checks)
        lines.append("")
    return lines, passed


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pipeline", default=str(PIPELINE))
    p.add_argument("--target", action="append", default=[],
                   help="report stage(s) to produce (default: every report-* stage of the pipeline)")
    p.add_argument("--var", action="append", default=[], metavar="NAME=VALUE")
    p.add_argument("--set", action="append", default=[], metavar="STAGE.OPTION=VALUE")
    p.add_argument("--scale", type=float, default=1.0)
    p.add_argument("--executor", default="local")
    p.add_argument("--address", default=None)
    p.add_argument("--cpus-per-cell", default=None)
    p.add_argument("--table-only", action="store_true", help="run nothing: tabulate the reports already written")
    p.add_argument("--markdown", default=None, help="table file (default ROOT/learning_check.md)")
    args = p.parse_args(argv)
    variables = dict(v.partition("=")[::2] for v in args.var)
    try:
        pipe = pl.load(args.pipeline, commands=command_table(), scale=args.scale, overrides=args.set,
                       variables=variables)
        targets = args.target or [n for n in pipe.order if n.startswith("report-")]
        unknown = [t for t in targets if t not in pipe.stages or pipe.stages[t].command != "report"]
        if unknown:
            known = ", ".join(n for n in pipe.order if pipe.stages[n].command == "report")
            raise CorkitError(f"--target {unknown[0]} is not a report stage of {args.pipeline}; known: {known}")
    except CorkitError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if not args.table_only:
        argv_run = ["pipeline", "run", args.pipeline, "--scale", str(args.scale), "--executor", args.executor]
        for flag, values in (("--var", args.var), ("--set", args.set), ("--target", targets)):
            for v in values:
                argv_run += [flag, v]
        if args.address:
            argv_run += ["--address", args.address]
        if args.cpus_per_cell:
            argv_run += ["--cpus-per-cell", str(args.cpus_per_cell)]
        from typer.main import get_command

        code = get_command(app).main(argv_run, prog_name="corkit", standalone_mode=False)
        if code:
            return int(code)
    lines = [f"# Learning check ({Path(args.pipeline).name})", ""]
    passed = True
    for t in targets:
        report_dir = Path(pipe.stages[t].options["out"])
        if not (report_dir / "report.json").is_file():
            lines += [f"## {t}", "", f"not run yet (no {report_dir / 'report.json'})", ""]
            continue
        part, ok = table(json.loads((report_dir / "report.json").read_text()), f"{t} (`{report_dir}`)")
        lines += part
        passed &= ok
    text = "\n".join(lines) + "\n"
    md = Path(args.markdown) if args.markdown else pipe.root / "learning_check.md"
    md.parent.mkdir(parents=True, exist_ok=True)
    from corkit import fsio

    fsio.write_text(md, text)
    print(text)
    return 0 if passed else 1


if __name__ == "__main__":
    raise SystemExit(main())
