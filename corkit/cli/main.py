"""The ``corkit`` application: every sub-command module is joined here, and only here."""

from __future__ import annotations

from typing import Annotated

import typer
from rich.markup import escape
from typer.core import TyperGroup

from corkit import __version__
from corkit.cli import bench, envs, pipeline
from corkit.cli import collect as collect_cli
from corkit.cli import datasets as datasets_cli
from corkit.cli import eval as eval_cli
from corkit.cli import export as export_cli
from corkit.cli import fit as fit_cli
from corkit.cli import report as report_cli
from corkit.cli import store as store_cli
from corkit.cli import train as train_cli
from corkit.cli.common import err_console
from corkit.errors import CorkitError


class CorkitGroup(TyperGroup):
    """Turns a :class:`CorkitError` raised anywhere below into one red line and its exit code."""

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except CorkitError as exc:
            err_console.print(f"[bold red]error:[/] {escape(str(exc))}", highlight=False, soft_wrap=True)
            raise typer.Exit(exc.exit_code) from None


app = typer.Typer(
    cls=CorkitGroup,
    name="corkit",
    help="Safe RL from reward-expert and safe-expert demonstrations (Safe CoR).",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"corkit {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit.")] = False,
) -> None:
    """Safe RL from reward-expert and safe-expert demonstrations (Safe CoR).

    Pipeline: collect → datasets → store build → fit → train → eval → report.
    """


# Help panels follow the data flow: the stages of a Safe CoR experiment, then the tools.
STAGES, TOOLS = "Pipeline stages", "Datasets, tasks and tools"
app.command("collect", rich_help_panel=STAGES)(collect_cli.collect_command)
app.add_typer(store_cli.app, name="store", rich_help_panel=STAGES)
app.command("fit", rich_help_panel=STAGES)(fit_cli.fit_command)
app.command("train", rich_help_panel=STAGES)(train_cli.train_command)
app.command("eval", rich_help_panel=STAGES)(eval_cli.eval_command)
app.command("report", rich_help_panel=STAGES)(report_cli.report_command)
app.add_typer(pipeline.app, name="pipeline", rich_help_panel=TOOLS)
app.add_typer(datasets_cli.app, name="datasets", rich_help_panel=TOOLS)
app.add_typer(envs.app, name="envs", rich_help_panel=TOOLS)
app.add_typer(bench.app, name="bench", rich_help_panel=TOOLS)
app.command("export", rich_help_panel=TOOLS)(export_cli.export_command)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
