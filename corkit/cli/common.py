"""Shared CLI helpers: the console, table and JSON printing."""

from __future__ import annotations

import json
import os
import sys
from typing import Any, Iterable, Sequence

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.markup import escape
from rich.table import Table
from rich.text import Text

# Piped or logged output has no terminal width; rich would assume 80 columns and squeeze the
# wide result tables, so such output gets 160 (a real terminal keeps its own width).
_PIPED_WIDTH = 160


def _width(stream) -> int | None:
    # an explicit COLUMNS, or a real terminal, decides; rich reads both itself
    return None if os.environ.get("COLUMNS") or stream.isatty() else _PIPED_WIDTH


console = Console(width=_width(sys.stdout))
err_console = Console(stderr=True, width=_width(sys.stderr))


def table(title: str | None, columns: Sequence[str], rows: Iterable[Sequence[Any]]) -> Table:
    """A rich table; numeric columns are right-aligned, floats shown with 4 significant digits.

    Cells are shown verbatim (a name like ``agent[seed=0]`` is not read as markup); pass a
    :class:`rich.text.Text` (e.g. ``styled("[green]met[/]")``) for a styled cell.
    """
    rows = [list(r) for r in rows]
    t = Table(title=title, header_style="bold")
    for j, name in enumerate(columns):
        numeric = bool(rows) and all(isinstance(r[j], (int, float)) for r in rows)
        t.add_column(name, justify="right" if numeric else "left")
    for r in rows:
        t.add_row(*(v if isinstance(v, Text) else escape(fmt(v)) for v in r))
    return t


def styled(markup: str) -> Text:
    """A table cell with rich markup, e.g. ``styled("[green]done[/]")``."""
    return Text.from_markup(markup)


def fmt(value: Any) -> str:
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.4g}" if abs(value) < 1e5 else f"{value:,.0f}"
    if isinstance(value, int):
        return f"{value:,}" if abs(value) >= 10_000 else str(value)
    return str(value)


def print_json(payload: Any) -> None:
    """Plain JSON on stdout (no rich markup), so it can be piped."""
    print(json.dumps(payload, indent=2, sort_keys=True, default=float))


def progress(transient: bool = False) -> Progress:
    """The progress bar every long-running command uses."""
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        TextColumn("{task.fields[status]}"),
        console=console,
        transient=transient,
    )
