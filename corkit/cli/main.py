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
from corkit.fsio import os_error_line


def _print_error(message: str) -> None:
    err_console.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)


# Typer's own parse errors (a value out of range, not a number, an unknown option): found
# through BadParameter because Typer ships its own click (typer._click) while older Typers use
# click itself; both name the base class UsageError.
_UsageError = next(c for c in typer.BadParameter.__mro__ if c.__name__ == "UsageError")


def _usage_exit(exc) -> None:
    """A parse error as the one line every other check prints, with where to look; exit 2."""
    if type(exc).__name__ == "NoArgsIsHelpError":  # `corkit store` alone: its help, as Typer shows it
        raise exc
    message = " ".join(exc.format_message().split()).rstrip(".")
    ctx = getattr(exc, "ctx", None)
    _print_error(f"{message} (see `{ctx.command_path} --help`)" if ctx is not None else message)
    raise typer.Exit(CorkitError.exit_code) from None


class CorkitGroup(TyperGroup):
    """Turns a :class:`CorkitError` raised anywhere below — or an OSError of a full disk or an
    unwritable place, or Typer's own range and type errors — into one red line and exit code
    2. Flags show no ``<bool>`` type."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        _hide_flag_types(self)

    def make_context(self, *args, **kwargs):
        try:  # the root's own options (`corkit --nope`)
            return super().make_context(*args, **kwargs)
        except _UsageError as exc:
            _usage_exit(exc)

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except _UsageError as exc:  # a sub-command's options, or no such command
            _usage_exit(exc)
        except CorkitError as exc:
            _print_error(str(exc))
            raise typer.Exit(exc.exit_code) from None
        except OSError as exc:
            line = os_error_line(exc)
            if line is None:
                raise
            _print_error(line)
            raise typer.Exit(CorkitError.exit_code) from None


def _hide_flag_types(command) -> None:
    """Typer's rich help prints a type for every option, ``--cor <bool>`` and ``--help <bool>``
    included, as if flags took a value; an empty metavar leaves the type column blank."""
    for param in command.params:
        if getattr(param, "is_flag", False):  # typer vendors its own click: no isinstance
            param.metavar = ""
    get_help_option = command.get_help_option

    def help_option(ctx):
        option = get_help_option(ctx)
        if option is not None:
            option.metavar = ""
        return option

    command.get_help_option = help_option
    for sub in getattr(command, "commands", {}).values():
        _hide_flag_types(sub)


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
    ctx: typer.Context,
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit.")] = False,
) -> None:
    """Safe RL from reward-expert and safe-expert demonstrations (Safe CoR).

    Pipeline: collect → datasets → store build → fit → train → eval → report.
    """
    # `corkit pipeline` runs stages through this whole app; it finds the table's maker here
    ctx.ensure_object(dict)["command_table"] = command_table


def command_table():
    """corkit's whole command tree as a pipeline command table. Module-level, so a Ray worker
    can rebuild it in its own process (it travels by this name)."""
    from corkit.pipeline import CORKIT_OUTPUTS, CommandTable

    return CommandTable(app, CORKIT_OUTPUTS, factory=command_table)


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
