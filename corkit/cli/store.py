"""``corkit store build|show``: expert state stores from reward / safe (/ human) datasets."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from corkit.cli.common import console, print_json, progress, table

app = typer.Typer(help="Build and inspect expert state stores (the input of `corkit fit`).",
                  no_args_is_help=True)


@app.command("build")
def build(
    reward: List[str] = typer.Option(..., "--reward", help="Reward-expert dataset NAME@V (repeatable)."),
    safe: List[str] = typer.Option(..., "--safe", help="Safe-expert dataset NAME@V (repeatable)."),
    out: Path = typer.Option(..., "--out", help="Store directory to create (stores/NAME)."),
    human: Optional[List[str]] = typer.Option(None, "--human", help="Human dataset NAME@V added to the reward set (repeatable)."),
    filters: Optional[List[str]] = typer.Option(None, "--filter", help="Keep episodes: success | min-return=X | max-cost=Y | max-violations=N; both sets (repeatable, all must hold)."),
    reward_filters: Optional[List[str]] = typer.Option(None, "--reward-filter", help="Like --filter, reward set only."),
    safe_filters: Optional[List[str]] = typer.Option(None, "--safe-filter", help="Like --filter, safe set only."),
    root: Optional[Path] = typer.Option(None, "--root", help="Datasets root (default $CORKIT_DATASETS or ./datasets)."),
    force: bool = typer.Option(False, "--force", help="Replace an existing store at --out."),
    fit: bool = typer.Option(False, "--fit", help="Also run `corkit fit` with its defaults (alpha 3, normalize none)."),
    json_out: bool = typer.Option(False, "--json", help="Print JSON instead of a table."),
) -> None:
    """Stream the datasets' states and actions into an indexed, memory-mappable store.

    The documented flow is `store build`, then `corkit fit --store OUT` (or pass --fit).
    """
    from corkit.store import BuildConfig, build_store, open_store

    cfg = BuildConfig(out=out, reward=reward, safe=safe, human=human or [], filters=filters or [],
                      reward_filters=reward_filters or [], safe_filters=safe_filters or [],
                      root=root, force=force)
    bar = progress(transient=True)  # transient: an error leaves only its one line
    bar.disable = not console.is_interactive  # piped, it would show nothing but a blank line
    with bar:
        task = bar.add_task(f"store {out}", total=None, status="")

        def on_rows(n: int, total: int) -> None:
            bar.update(task, advance=n, total=total)

        path = build_store(cfg, on_rows=on_rows)
    fit_report = None
    if fit:
        from corkit.store import FitConfig, fit_store

        fit_report = fit_store(FitConfig(store=path))
    summary = _summary(open_store(path))
    if json_out:
        if fit_report is not None:
            summary["fit"] = fit_report.to_dict()
        print_json(summary)
        return
    _print_summary(summary, stats=fit_report is None)  # print_report shows the fresh statistics
    if fit_report is not None:
        from corkit.cli.fit import print_report

        print_report(fit_report)
    else:
        console.print(f"next: [bold]corkit fit --store {path}[/]")


@app.command("show")
def show(
    store: Path = typer.Argument(..., help="Store directory (stores/NAME)."),
    verify: bool = typer.Option(False, "--verify", help="Re-hash every file against the manifest (reads everything)."),
    json_out: bool = typer.Option(False, "--json", help="Print JSON instead of tables."),
) -> None:
    """What a store holds: env, dims, sets and their sources, episodes, fitted statistics."""
    from corkit.store import open_store

    st = open_store(store, verify=verify)
    summary = _summary(st)
    summary["verified"] = verify
    if json_out:
        print_json(summary)
        return
    _print_summary(summary)
    if verify:
        console.print("all files match their manifest hashes")


def _summary(st) -> dict:
    sets = {}
    for name in ("reward", "safe"):
        info = st.manifest["sets"][name]
        eps = st.episodes[st.episodes["set"] == name]
        sets[name] = {
            "states": int(info["n_states"]), "episodes": int(info["n_episodes"]),
            "filters": info["filters"], "sources": info["sources"],
            "mean_return": float(eps["return"].mean()) if len(eps) else None,
            "mean_cost": float(eps["cost"].mean()) if len(eps) else None,
            "success_rate": float(eps["success"].mean()) if len(eps) else None,
        }
    out = {"store": str(st.path), "env_id": st.env_id, "obs_dim": st.dim, "act_dim": st.act_dim,
           "content_hash": st.content_hash, "created": st.manifest.get("created"),
           "sets": sets, "fitted": st.fitted}
    if st.fitted:
        s = st.stats
        out["stats"] = {"alpha": s.alpha, "normalize": s.normalize, "msd_reward": s.msd_reward,
                        "msd_safe": s.msd_safe,
                        "mean_distance": float(((s.mu_reward - s.mu_safe) ** 2).sum() ** 0.5),
                        "diagnostics": s.diagnostics.get("sets")}
    return out


def _print_summary(summary: dict, stats: bool = True) -> None:
    console.print(table(f"store {summary['store']}", ["field", "value"], [
        ("env", summary["env_id"]), ("obs dim", summary["obs_dim"]), ("act dim", summary["act_dim"]),
        ("content hash", summary["content_hash"][:16]), ("created", summary["created"] or "–"),
        ("fitted", summary["fitted"]),
    ]))
    rows = []
    for name, s in summary["sets"].items():
        for src in s["sources"]:
            rows.append((name, src["ref"], src["kind"], f"{src['episodes_kept']}/{src['episodes_total']}",
                         src["frames"], src["content_hash"][:12]))
    console.print(table("sources", ["set", "dataset", "role", "episodes kept", "states", "dataset hash"], rows))
    console.print(table("expert sets", ["set", "states", "episodes", "mean return", "mean cost",
                                        "success", "filters"],
                        [(n, s["states"], s["episodes"], _num(s["mean_return"]), _num(s["mean_cost"]),
                          _num(s["success_rate"]), ", ".join(s["filters"]) or "–")
                         for n, s in summary["sets"].items()]))
    if summary["fitted"] and stats:
        st = summary["stats"]
        console.print(table("CoR statistics", ["alpha", "normalize", "msd reward", "msd safe",
                                               "||μ_reward − μ_safe||"],
                            [(st["alpha"], st["normalize"], st["msd_reward"], st["msd_safe"],
                              st["mean_distance"])]))
        if st["diagnostics"]:
            console.print(table("CoR on the experts' own states (from fit)",
                                ["set", "states", "mean", "q05", "q50", "q95", "own side of 0.5"],
                                [(d["set"], d["n_states"], d["mean"], d["q05"], d["q50"], d["q95"],
                                  f"{100 * d['own_side']:.1f}%") for d in st["diagnostics"]]))


def _num(v):
    return "–" if v is None or v != v else float(v)
