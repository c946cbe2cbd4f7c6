"""``corkit bench``: speed measured as ratios against a reference timed in the same run."""

from __future__ import annotations

import typer

app = typer.Typer(help="Benchmarks; each prints a ratio against a reference measured in the same run.",
                  no_args_is_help=True)
