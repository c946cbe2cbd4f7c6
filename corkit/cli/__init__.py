"""The ``corkit`` command line: one Typer sub-app per module, joined in :mod:`corkit.cli.main`."""
