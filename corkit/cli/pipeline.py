"""``corkit pipeline``: run or show a declarative pipeline file (see :mod:`corkit.pipeline`)."""

from __future__ import annotations

import math
import shlex
from pathlib import Path
from typing import Annotated, List, Optional

import typer
from rich.markup import escape

from corkit import pipeline as pl
from corkit.cli.common import console, fmt, styled, table
from corkit.errors import CorkitError

app = typer.Typer(help="Run a whole experiment from a pipeline file, cached by stage.", no_args_is_help=True)

_STYLE = {"pending": "dim", "cached": "cyan", "running": "yellow", "done": "green", "failed": "bold red",
          "skipped": "dim"}



def _check_scale(value: float) -> float:
    # nan and inf pass Typer's float parsing; a budget times either is no number of steps
    if not math.isfinite(value) or value <= 0:
        raise CorkitError(f"--scale must be a positive finite number (e.g. 0.05), got {value}")
    return value


FileArg = Annotated[Path, typer.Argument(help="Pipeline file (TOML), e.g. pipelines/quickstart.toml.")]
ScaleOpt = Annotated[float, typer.Option("--scale", callback=_check_scale, help="Multiply the budgets the file lists under \\[pipeline] scale.")]
SetOpt = Annotated[Optional[List[str]], typer.Option("--set", help="Override an option: STAGE.OPTION=VALUE (repeatable).")]
VarOpt = Annotated[Optional[List[str]], typer.Option("--var", help="Override a \\[vars] entry: NAME=VALUE (repeatable).")]
TargetOpt = Annotated[Optional[List[str]], typer.Option("--target", help="Only this stage (a matrix stage: all its cells) and the stages it needs (repeatable).")]


def _vars(items: list[str] | None) -> dict[str, str]:
    out = {}
    for item in items or []:
        name, eq, value = item.partition("=")
        if not eq or not name.strip():
            raise CorkitError(f"--var expects NAME=VALUE (e.g. --var env=toy-cmdp), got '{item}'")
        out[name.strip()] = value
    return out


def _overview(pipe: pl.Pipeline, results: list[pl.StageResult]):
    rows = []
    for r in results:
        st = pipe.stages[r.name]
        status = styled(f"[{_STYLE[r.status]}]{r.status}[/]")
        secs = fmt(round(r.seconds, 1)) if r.status in ("done", "failed") else ""
        rows.append((r.name, st.command, ", ".join(st.needs) or "-", status, secs, r.output or r.message))
    return table(f"pipeline {pipe.name}  ({pipe.path})", ["stage", "command", "needs", "status", "s", "output"], rows)


def _commands(ctx: typer.Context) -> pl.CommandTable:
    """The stages run corkit's own commands: the root CLI (``corkit.cli.main``) hands the
    pipeline its command table through the context, so this module never imports it."""
    return ctx.find_root().obj["command_table"]()


@app.command("show")
def show(ctx: typer.Context, file: FileArg, scale: ScaleOpt = 1.0, overrides: SetOpt = None,
         variables: VarOpt = None, targets: TargetOpt = None) -> None:
    """Print the plan: stages in run order, what they need, and whether they are cached."""
    commands = _commands(ctx)
    pipe = pl.load(file, scale=scale, overrides=overrides or [], commands=commands, variables=_vars(variables))
    console.print(_overview(pipe, pl.plan(pipe, commands=commands, targets=targets)))
    console.print("[dim]commands (@STAGE = that stage's output):[/]")
    for name in pipe.order:
        st = pipe.stages[name]
        argv = commands.argv(st, st.options, st.args)
        console.print(f"[bold]{escape(name)}[/]: corkit {escape(shlex.join(argv))}", highlight=False)


@app.command("run")
def run(
    ctx: typer.Context,
    file: FileArg,
    only: Annotated[Optional[str], typer.Option("--only", help="Run just this stage (its inputs must exist).")] = None,
    start: Annotated[Optional[str], typer.Option("--from", help="Rerun this stage and everything after it.")] = None,
    force: Annotated[bool, typer.Option("--force", help="Rerun stages even when their inputs did not change.")] = False,
    scale: ScaleOpt = 1.0,
    overrides: SetOpt = None,
    variables: VarOpt = None,
    targets: TargetOpt = None,
    executor: Annotated[str, typer.Option("--executor", help="Where stages run: local (here, one at a time) or ray (every ready stage at once, as Ray tasks; needs corkit[ray]).")] = "local",
    address: Annotated[Optional[str], typer.Option("--address", help="Ray cluster to join (HOST:PORT, ray://HOST:PORT or auto); default $RAY_ADDRESS, a running `ray start`, else a local Ray.")] = None,
    cpus_per_cell: Annotated[float, typer.Option("--cpus-per-cell", help="CPUs Ray reserves for each stage (a matrix cell).")] = 1.0,
) -> None:
    """Run the stages in dependency order; unchanged stages are skipped, a stopped run resumes."""
    commands = _commands(ctx)
    pipe = pl.load(file, scale=scale, overrides=overrides or [], commands=commands, variables=_vars(variables))
    runner = pl.executor(executor, address=address, cpus_per_cell=cpus_per_cell)
    if executor == "ray":  # join the cluster before any stage starts: a bad address fails here
        runner.connect()
        cpus = runner.resources().get("CPU", 0)
        console.print(f"[dim]ray: {cpus:g} CPUs, {cpus_per_cell:g} per stage[/]", highlight=False)
    results: list[pl.StageResult] = pl.plan(pipe, only=only, start=start, force=force, commands=commands,
                                            targets=targets)
    # The stage commands print their own progress bars, so the overview is printed between
    # stages rather than kept live on screen.
    last: dict[str, str] = {}

    def on_update(rs: list[pl.StageResult]) -> None:
        results[:] = rs
        for r in rs:
            if r.status != last.get(r.name) and r.status in ("running", "cached", "done", "failed"):
                style = _STYLE[r.status]
                extra = f" in {r.seconds:.1f}s" if r.status in ("done", "failed") else ""
                console.print(f"[{style}]● {escape(r.name)}: {r.status}{extra}[/] {escape(r.message)}",
                              highlight=False)
            last[r.name] = r.status

    try:
        results = pl.run(pipe, only=only, start=start, force=force, on_update=on_update,
                         commands=commands, executor=runner, targets=targets)
    finally:
        console.print(_overview(pipe, results))
        if executor == "ray":
            runner.shutdown()
    done = sum(r.status == "done" for r in results)
    cached = sum(r.status == "cached" for r in results)
    console.print(f"[green]pipeline {pipe.name}: {done} stage(s) run, {cached} cached[/]; state in "
                  f"{pipe.root / pl.STATE_FILE}")
    for line in _where(pipe):
        console.print(line, highlight=False, soft_wrap=True)


def _where(pipe: pl.Pipeline) -> list[str]:
    """Where the pipeline's datasets and reports are, and how to look at them (its stages write
    under the pipeline root, not where the bare commands look by default)."""
    def options(command: str, key: str) -> list[str]:
        return list(dict.fromkeys(str(st.options[key]) for st in pipe.stages.values()
                                  if st.command == command and isinstance(st.options.get(key), str)))

    lines = [f"datasets: {escape(root)} (`corkit datasets list --root {escape(root)}`)"
             for root in options("collect", "root")]
    lines += [f"report: {escape(str(Path(out) / 'report.md'))}" for out in options("report", "out")]
    return lines


@app.command("rekey")
def rekey(
    ctx: typer.Context,
    file: FileArg,
    before: Annotated[Path, typer.Option("--before", help="The same pipeline file before the pins were added (e.g. `git show HEAD:FILE > old.toml`).")],
    variables: VarOpt = None,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Check and list the records that would move; write nothing.")] = False,
) -> None:
    """Move published records to FILE's keys after it pinned values its runs already had."""
    from corkit.pipeline.rekey import rekey as rekey_records

    commands = _commands(ctx)
    old = pl.load(before, commands=commands, variables=_vars(variables))
    new = pl.load(file, commands=commands, variables=_vars(variables))
    moved = rekey_records(old, new, write=not dry_run)
    console.print(table(f"published records {'to move' if dry_run else 'moved'} ({new.results})",
                        ["stage", "key before", "key now"], moved))
    console.print(f"{len(moved)} record(s) {'would move' if dry_run else 'moved'}", highlight=False)
