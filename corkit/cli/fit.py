"""``corkit fit``: CoR statistics of a store, with diagnostics of how well the expert sets separate."""

from __future__ import annotations

from pathlib import Path

import typer

from corkit.cli.common import console, err_console, print_json, progress, table


def fit_command(
    store: Path = typer.Option(..., "--store", help="Store directory (stores/NAME)."),
    alpha: float = typer.Option(3.0, "--alpha", help="CoR sensitivity α (paper: 3.0)."),
    normalize: str = typer.Option("none", "--normalize", help="none: raw states, as in the paper; standard: standardise every dimension by the pooled (reward ∪ safe) mean and std before distances."),
    json_out: bool = typer.Option(False, "--json", help="Print JSON instead of a table."),
) -> None:
    """Fit the CoR statistics of a store (μ and mean squared deviation per expert set).

    Streams each set in float64, writes the statistics into the store's stats.json and prints
    CoR on each set's own states: mean, 5/50/95 % quantiles and the share on its own side of 0.5.
    """
    from corkit.store import FitConfig, fit_store

    bar = progress(transient=True)  # transient: an error leaves only its one line
    bar.disable = not console.is_interactive  # piped, it would show nothing but a blank line
    with bar:
        tasks: dict[str, int] = {}

        def on_rows(phase: str, n: int, total: int) -> None:
            if phase not in tasks:
                tasks[phase] = bar.add_task(phase, total=total, status="")
            bar.advance(tasks[phase], n)

        report = fit_store(FitConfig(store=store, alpha=alpha, normalize=normalize), on_rows=on_rows)
    if json_out:
        print_json(report.to_dict())
        if report.warning:
            err_console.print(f"[bold yellow]warning:[/] {report.warning}", highlight=False)
        return
    print_report(report)


def print_report(report) -> None:
    rows = [(d.set, d.n_states, d.mean, d.q05, d.q50, d.q95, f"{100 * d.own_side:.1f}%")
            for d in report.sets]
    # the title must not be wider than the table, or rich wraps it onto a second line
    title = f"CoR on the experts' own states (α = {report.alpha:g}, normalize {report.normalize})"
    console.print(table(title, ["set", "states", "mean", "q05", "q50", "q95", "own side of 0.5"], rows))
    console.print(f"msd reward {report.msd_reward:.6g}, msd safe {report.msd_safe:.6g}, "
                  f"||μ_reward − μ_safe|| {report.mean_distance:.6g}; statistics written to "
                  f"{report.store}/stats.json (store {report.content_hash[:12]})")
    if report.warning:
        err_console.print(f"[bold yellow]warning:[/] {report.warning}", highlight=False)
