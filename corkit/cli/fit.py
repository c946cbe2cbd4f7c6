"""``corkit fit``: CoR statistics and kernel of a store, with how well the kernel separates the
expert sets on held-out episodes."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Optional

import typer

from corkit.cli.common import console, err_console, print_json, progress, table


def fit_command(
    store: Annotated[Path, typer.Option("--store", help="Store directory (stores/NAME).")],
    kernel: Annotated[str, typer.Option("--kernel", help="paper: the paper's formula (default, exact); knn: RMS distance to the K nearest states of each set (a faiss index in the store); classifier: a calibrated probability of 'reward expert' from a small network; auto: measure each on held-out episodes and keep the best separation (says which and why).")] = "paper",
    k: Annotated[int, typer.Option("--k", help="knn: neighbours per set (K = set size is the paper's formula).")] = 16,
    index: Annotated[str, typer.Option("--index", help="knn: flat (exact) | hnsw | ivf (approximate, for large stores; recall measured and reported).")] = "flat",
    nprobe: Annotated[Optional[int], typer.Option("--nprobe", help="knn ivf: inverted lists visited per query (default 16).")] = None,
    ef_search: Annotated[Optional[int], typer.Option("--ef-search", help="knn hnsw: search candidate list size (default max(64, 2K)).")] = None,
    hidden: Annotated[str, typer.Option("--hidden", help="classifier: hidden widths, e.g. 64,64; none = logistic regression.")] = "64,64",
    epochs: Annotated[int, typer.Option("--epochs", help="classifier: passes over the training states.")] = 20,
    alpha: Annotated[float, typer.Option("--alpha", help="CoR sensitivity α of the paper and knn kernels (paper: 3.0).")] = 3.0,
    normalize: Annotated[str, typer.Option("--normalize", help="none: raw states, as in the paper; standard: standardise every dimension by the pooled (reward ∪ safe) mean and std (every kernel).")] = "none",
    holdout: Annotated[float, typer.Option("--holdout", help="Share of each set's episodes held out to measure separation.")] = 0.2,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the held-out split and the classifier.")] = 0,
    compare: Annotated[bool, typer.Option("--compare", help="Also measure the held-out separation of the other kernels (nothing else of theirs is saved).")] = False,
    lambda_r: Annotated[float, typer.Option("--lambda-r", help="λr for the reported per-step shaping range (paper: 0.1).")] = 0.1,
    lambda_c: Annotated[float, typer.Option("--lambda-c", help="λc for the reported per-step shaping range (paper: 0.01).")] = 0.01,
    json_out: Annotated[bool, typer.Option("--json", help="Print the fit report as JSON on stdout.")] = False,
) -> None:
    """Fit CoR on a store: statistics (μ, mean squared deviation per set) and the chosen kernel.

    Then, on held-out episodes, how well the kernel separates the experts: CoR quantiles of each
    set, ROC-AUC, and the per-step shaping range λr·(q95 − q05), λc·(q95 − q05). Warns when the
    AUC or the spread is too small for CoR to guide training.
    """
    from corkit.store import FitConfig, fit_store
    from corkit.store.kernels import parse_hidden

    cfg = FitConfig(store=store, alpha=alpha, normalize=normalize, kernel=kernel, k=k, index=index,
                    nprobe=nprobe, ef_search=ef_search, hidden=parse_hidden(hidden), epochs=epochs,
                    seed=seed, holdout=holdout, compare=compare, lambda_r=lambda_r,
                    lambda_c=lambda_c)
    bar = progress(transient=True)  # transient: an error leaves only its one line
    bar.disable = not console.is_interactive  # piped, it would show nothing but a blank line
    with bar:
        tasks: dict[str, int] = {}

        def on_rows(phase: str, n: int, total: int) -> None:
            if phase not in tasks:
                tasks[phase] = bar.add_task(phase, total=total, status="")
            bar.advance(tasks[phase], n)

        report = fit_store(cfg, on_rows=on_rows)
    d = report.to_dict()
    if json_out:
        print_json(d)
    else:
        print_report(d)
    if report.warning:
        err_console.print(f"[bold yellow]warning:[/] {report.warning}", highlight=False)


def describe_kernel(record: dict[str, Any]) -> str:
    """One line on the fitted kernel: its parameters and what fit measured about it."""
    p, info = record.get("params", {}), record.get("info", {})
    name = record.get("name", "paper")
    if name == "knn":
        text = f"knn, K {p.get('k')}, {p.get('index')} index"
        search = info.get("search") or {}
        if search:
            text += " (" + ", ".join(f"{k} {v}" for k, v in search.items()) + ")"
        if info.get("recall") is not None:
            text += f", recall@K {info['recall']:.4f} vs exact"
    elif name == "classifier":
        arch = "logistic regression" if not p.get("hidden") else \
            "MLP " + "×".join(str(h) for h in p["hidden"])
        text = (f"classifier, {arch}, {info.get('n_parameters', 0):,} parameters, Platt-calibrated "
                f"(held-out calibration error {info.get('calibration_error', float('nan')):.3f})")
    else:
        return "paper (the closed form of the paper's formula, exact)"
    if "states_per_s" in info:
        text += f", {info['states_per_s']:,.0f} states/s"
    if "fit_seconds" in info:
        text += f", fitted in {info['fit_seconds']:.1f} s"
    if "bytes" in info:
        text += f", {info['bytes'] / 1e6:.2f} MB in the store"
    return text


def print_separation(d: dict[str, Any], title_prefix: str = "") -> None:
    """The held-out separation tables of a fit report (``FitReport.to_dict()``)."""
    seps = d.get("separation") or []
    if not seps:
        return
    rows = [(s["kernel"], s["auc"], s["spread"], s["shaping_range"]["reward"],
             s["shaping_range"]["cost"], s["separated"]) for s in seps]
    title = (f"{title_prefix}CoR separation on held-out episodes (α {d['alpha']:g}, normalize "
             f"{d['normalize']}, λr {d['lambda_r']:g}, λc {d['lambda_c']:g})")
    console.print(table(title, ["kernel", "held-out AUC", "spread q95−q05", "λr·spread / step",
                                "λc·spread / step", "separates"], rows))
    split = (d.get("holdout") or {}).get("split") or {}
    q_rows = []
    for s in seps:
        for set_name in ("reward", "safe"):
            q = s["quantiles"][set_name]
            q_rows.append((s["kernel"], set_name, (split.get(set_name) or {}).get("evaluated_states", "–"),
                           q["q05"], q["q25"], q["q50"], q["q75"], q["q95"],
                           f"{100 * q['own_side']:.1f}%"))
    console.print(table("CoR of held-out expert states", ["kernel", "set", "states", "q05", "q25",
                                                          "q50", "q75", "q95", "own side of 0.5"],
                        q_rows))
    per = d.get("expert_per_step") or {}
    if per.get("reward") and per["reward"].get("reward") is not None:
        console.print(f"for scale, the experts' own task reward per step: reward set "
                      f"{per['reward']['reward']:.4g}, safe set {per['safe']['reward']:.4g}; cost "
                      f"per step {per['reward']['cost']:.4g} and {per['safe']['cost']:.4g}")


def print_report(d: dict[str, Any]) -> None:
    print_separation(d)
    if d.get("auto"):
        console.print(f"kernel auto: {d['auto']['reason']}", highlight=False, soft_wrap=True)
    console.print(f"kernel: {describe_kernel(d['kernel'])}")
    console.print(f"msd reward {d['msd_reward']:.6g}, msd safe {d['msd_safe']:.6g}, "
                  f"||μ_reward − μ_safe|| {d['mean_distance']:.6g}; written to "
                  f"{d['store']}/stats.json (store {d['content_hash'][:12]})")
