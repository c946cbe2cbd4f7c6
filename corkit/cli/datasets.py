"""``corkit datasets``: list, show, validate, export and import demonstration datasets."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from corkit.cli.common import console, print_json, styled, table
from corkit.datasets import summary
from corkit.datasets.catalog import open_catalog
from corkit.errors import CorkitError

app = typer.Typer(help="List, inspect, validate, export and import demonstration datasets.",
                  no_args_is_help=True)

ROOT_HELP = "Datasets root (default $CORKIT_DATASETS or ./datasets)."


def _short(kind: str) -> str:
    """reward_expert → reward (tables only; JSON keeps the task strings)."""
    from corkit.datasets.lerobot import expert_label

    return expert_label(kind)


@app.command("list")
def list_datasets(
    root: Annotated[Optional[Path], typer.Option("--root", help=ROOT_HELP)] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")] = False,
) -> None:
    """Every version of every dataset: episodes, frames, expert kinds, env (files re-hashed)."""
    catalog = open_catalog(root)
    rows = summary.catalog_rows(catalog)
    if json_out:
        print_json(rows)
        return
    _print_listing(catalog, rows)
    for name, episodes in catalog.pending().items():  # after the listing's recovery attempts
        console.print(f"pending: {name} has {episodes} finished episode(s) journaled but not yet committed "
                      f"as a version (a collect still writing, or one that stopped and whose commit failed "
                      f"here, e.g. on a full disk); the next corkit command that opens {name} with room to "
                      f"write commits them", style="yellow", highlight=False, soft_wrap=True)


def _print_listing(catalog, rows: list) -> None:
    if not rows:
        console.print(f"no datasets in {catalog.root}; record one with "
                      "`corkit collect --expert reward --env ID -n 10 --dataset NAME --controller greedy` "
                      "(or pass --root / set CORKIT_DATASETS)", highlight=False)
        for found in summary.other_roots(catalog.root):
            console.print(f"datasets found in {found}: `corkit datasets list --root {found}`",
                          highlight=False)
        return
    cols = ["dataset", "episodes", "frames", "experts", "env", "obs dim", "created"]
    damaged = styled("[bold red]damaged[/]")
    console.print(table(f"datasets in {catalog.root}", cols,
                        [(r["ref"], r["episodes"], r["frames"],
                          ", ".join(f"{_short(k)} {n}" for k, n in r["expert_counts"].items()), r["env_id"],
                          r["obs_dim"], r["created"][:10]) if r["ok"] else
                         (r["ref"], "—", "—", damaged, "—", "—", "—") for r in rows]))
    for r in rows:
        if not r["ok"]:
            console.print(f"damaged: {r['problem']}", style="red", highlight=False,
                          soft_wrap=True)


@app.command("show")
def show(
    ref: Annotated[str, typer.Argument(help="NAME@vK, or NAME for the latest version.")],
    root: Annotated[Optional[Path], typer.Option("--root", help=ROOT_HELP)] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print JSON instead of tables.")] = False,
) -> None:
    """Per-expert-kind return, cost, CV (violations per episode) and success; files re-hashed."""
    ds = open_catalog(root).load(ref)
    info = summary.describe(ds)
    if json_out:
        print_json(info)
        return
    head = [(k, info[k]) for k in ("ref", "env_id", "obs_dim", "act_dim", "fps", "episodes",
                                   "frames", "content_hash", "path")]
    head.append(("integrity", f"{info['verified_files']} files match their sha256"))
    console.print(table(ds.ref, ["field", "value"], head))
    cols = ["expert", "episodes", "frames", "return", "cost", "CV", "success"]
    rows = [(_short(k), s["episodes"], s["frames"], _mean_std(s["return_mean"], s["return_std"]),
             _mean_std(s["cost_mean"], s["cost_std"]), s["violations_mean"], s["success_rate"])
            for k, s in info["experts"].items()]
    console.print(table("per expert kind (mean ± sample std over episodes)", cols, rows))
    from corkit.reporting.format import COST_VS_CV

    console.print(COST_VS_CV, style="dim", highlight=False)


def _mean_std(mean: float, std: float | None) -> str:
    from corkit.reporting.format import fmt_mean_std  # the same numbers as `corkit eval` prints

    return fmt_mean_std(mean, std)


@app.command("validate")
def validate(
    ref: Annotated[str, typer.Argument(help="NAME@vK, or NAME for the latest version.")],
    root: Annotated[Optional[Path], typer.Option("--root", help=ROOT_HELP)] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")] = False,
) -> None:
    """Re-hash every file and check the LeRobot schema; names the first broken file."""
    from corkit.datasets.refs import format_ref
    from corkit.datasets.validate import validate_version

    catalog = open_catalog(root)
    name, version = catalog.resolve(ref)  # the files only: a damaged version is still validated
    report = validate_version(catalog.path(name, version), ref=format_ref(name, version))
    if json_out:
        print_json(report)
        return
    console.print(table(f"{report['ref']} is valid", ["check", "value"], list(report.items())))


@app.command("export")
def export(
    ref: Annotated[str, typer.Argument(help="NAME@vK, or NAME for the latest version.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output file (e.g. demos.h5).")],
    format: Annotated[str, typer.Option("--format", help="Only hdf5 (the D4RL/DSRL layout).")] = "hdf5",
    root: Annotated[Optional[Path], typer.Option("--root", help=ROOT_HELP)] = None,
) -> None:
    """Write a version as D4RL/DSRL HDF5 (observations, next_observations, actions, …)."""
    if format != "hdf5":
        raise CorkitError(f"unknown export format '{format}'; only 'hdf5' is supported")
    from corkit.datasets.hdf5 import export_hdf5

    ds = open_catalog(root).load(ref)
    path = export_hdf5(ds, out)
    console.print(f"wrote {ds.ref} ({ds.num_episodes} episodes, {ds.num_frames} frames) to {path}")


@app.command("import")
def import_(
    file: Annotated[Path, typer.Argument(help="A D4RL/DSRL HDF5 file.")],
    dataset: Annotated[str, typer.Option("--dataset", help="Dataset name to import into (next version).")],
    env: Annotated[Optional[str], typer.Option("--env", help="Task id, when the file does not record it.")] = None,
    expert: Annotated[Optional[str], typer.Option("--expert", help="reward | safe | human, when the file does not record it.")] = None,
    root: Annotated[Optional[Path], typer.Option("--root", help=ROOT_HELP)] = None,
) -> None:
    """Import an HDF5 file as the next version of a dataset."""
    from corkit.datasets.hdf5 import import_hdf5

    ds = import_hdf5(file, dataset, root=root, env_id=env, expert=expert)
    console.print(f"imported {file} as {ds.ref} ({ds.num_episodes} episodes, {ds.num_frames} frames)")
