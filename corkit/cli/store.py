"""``corkit store build|show``: expert state stores from reward / safe (/ human) datasets."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, List, Optional

import typer

from corkit.cli.common import console, print_json, progress, table

app = typer.Typer(help="Build and inspect expert state stores (the input of `corkit fit`).",
                  no_args_is_help=True)


@app.command("build")
def build(
    reward: Annotated[List[str], typer.Option("--reward", help="Reward-expert dataset NAME@V (repeatable).")],
    safe: Annotated[List[str], typer.Option("--safe", help="Safe-expert dataset NAME@V (repeatable).")],
    out: Annotated[Path, typer.Option("--out", help="Store directory to create (stores/NAME).")],
    human: Annotated[Optional[List[str]], typer.Option("--human", help="Human dataset NAME@V added to the reward set (repeatable).")] = None,
    filters: Annotated[Optional[List[str]], typer.Option("--filter", help="Keep episodes: success | min-return=X | max-cost=Y | max-violations=N; both sets (repeatable, all must hold).")] = None,
    reward_filters: Annotated[Optional[List[str]], typer.Option("--reward-filter", help="Like --filter, reward set only.")] = None,
    safe_filters: Annotated[Optional[List[str]], typer.Option("--safe-filter", help="Like --filter, safe set only.")] = None,
    root: Annotated[Optional[Path], typer.Option("--root", help="Datasets root (default $CORKIT_DATASETS or ./datasets).")] = None,
    force: Annotated[bool, typer.Option("--force", help="Replace an existing store at --out.")] = False,
    fit: Annotated[bool, typer.Option("--fit", help="Also run `corkit fit` with its defaults (paper kernel, alpha 3, normalize none).")] = False,
    json_out: Annotated[bool, typer.Option("--json", help="Print the store summary as JSON on stdout.")] = False,
) -> None:
    """Stream the datasets' states and actions into an indexed, memory-mappable store.

    The documented flow is `store build`, then `corkit fit --store OUT --kernel auto` (or pass --fit).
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
        from corkit.cli.common import err_console
        from corkit.cli.fit import print_report

        print_report(fit_report.to_dict())
        if fit_report.warning:
            err_console.print(f"[bold yellow]warning:[/] {fit_report.warning}", highlight=False)
    else:
        # auto: the paper's formula hardly spreads CoR on scripted experts; auto says which kernel does
        console.print(f"next: [bold]corkit fit --store {path} --kernel auto[/]")


@app.command("show")
def show(
    store: Annotated[Path, typer.Argument(help="Store directory (stores/NAME).")],
    verify: Annotated[bool, typer.Option("--verify", help="Re-hash every file against the manifest and stats.json (reads everything).")] = False,
    json_out: Annotated[bool, typer.Option("--json", help="Print the store summary as JSON on stdout.")] = False,
) -> None:
    """What a store holds: env, dims, sets and their sources, episodes, the fitted CoR kernel and
    its held-out separation (from `corkit fit`)."""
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
        # diagnostics: the fit report (schema corkit-fit/2: separation per kernel); a store
        # fitted by an older corkit has none (refit to see it)
        diag = s.diagnostics if s.diagnostics.get("schema") == "corkit-fit/2" else None
        out["stats"] = {"alpha": s.alpha, "normalize": s.normalize, "msd_reward": s.msd_reward,
                        "msd_safe": s.msd_safe,
                        "mean_distance": float(((s.mu_reward - s.mu_safe) ** 2).sum() ** 0.5),
                        "kernel": s.kernel, "diagnostics": diag}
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
        from corkit.cli.fit import describe_kernel, print_separation

        st = summary["stats"]
        console.print(table("CoR statistics", ["alpha", "normalize", "msd reward", "msd safe",
                                               "||μ_reward − μ_safe||"],
                            [(st["alpha"], st["normalize"], st["msd_reward"], st["msd_safe"],
                              st["mean_distance"])]))
        console.print(f"kernel: {describe_kernel(st['kernel'])}")
        if st["diagnostics"]:
            print_separation(st["diagnostics"], title_prefix="(from fit) ")
            if st["diagnostics"].get("warning"):
                console.print(f"[bold yellow]fit warned:[/] {st['diagnostics']['warning']}",
                              highlight=False)
        else:
            console.print(f"no separation diagnostics (fitted by an older corkit); run "
                          f"[bold]corkit fit --store {summary['store']}[/]")


def _num(v):
    return "–" if v is None or v != v else float(v)
