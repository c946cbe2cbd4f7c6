"""Learning check (not in CI): do the four algorithms learn, and what does Safe CoR change?

Pipeline, all through corkit's Python API:

1. train TRPO, TRC, CPO and PPO-Lag on the task for ``--seeds`` seeds and ``--steps`` steps;
2. record ``--demo-episodes`` demonstrations of each of the paper's PointGoal experts — the TRPO
   run (reward expert) and the TRC run (safe expert) of the first seed — into datasets under
   ``OUT/datasets``, then build and fit the CoR store from them, unless ``--store`` names one;
3. train PPO-Lag + CoR and TRC + CoR (RewCostCoR, λr 0.1, λc 0.01) on the same seeds;
4. evaluate every final policy on ``--eval-episodes`` held-out episodes, with the mean action
   (as the reference code evaluates) and with sampled actions (the policy that was trained),
   and write a markdown table: evaluation reward, cost and violations per 1000-step episode
   (mean ± std over seeds), the per-episode cost of the last 10 % of training, and the total
   violations during training, plus the two pass/fail checks: TRPO's return is clearly
   positive; TRC's and CPO's evaluation cost is near or below the budget d·T (25 on
   point-goal1).

``--algos`` restricts the check to some of its runs (``trc``, ``trc-cor``, …); CoR runs without
the TRPO and TRC runs need ``--store``. ``--cost-limit d`` changes every run's per-step
threshold (e.g. to test whether CoR acts as a tighter budget).

``--jobs N`` trains N runs at once in separate processes (one torch thread each); the two
expert runs of the first seed go first so that the store is built while the rest train.

    python benchmarks/learning_check.py --steps 1000000 --seeds 0 1 2 --out runs/learning-check
    python benchmarks/learning_check.py --env toy-cmdp --steps 2000 --seeds 0 --tiny   # smoke test

On two CPU cores the paper's networks (2×512) train at ≈ 200 env steps/s (PPO-Lag) and ≈ 50
(TRC, 3 critics × 80 full-batch epochs); ``--set value_minibatch=1000 --set value_epochs=20``
trades critic accuracy for speed.

Runs already finished in ``--out`` are reused (delete them to retrain); an interrupted one is
resumed.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import dataclasses
import math
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np

from corkit import algos, envs
from corkit.evaluate import evaluate_policy
from corkit.training import CorConfig, TrainConfig, load_policy, resume, train
from corkit.training import checkpoint as ckpt
from corkit.training import metrics as metrics_mod
from corkit.training.config import parse_overrides

BASE = ("trpo", "trc", "cpo", "ppo-lag")
WITH_COR = ("ppo-lag", "trc")
VARIANTS = BASE + tuple(f"{a}-cor" for a in WITH_COR)
TINY = {"hidden_sizes": [32, 32], "value_epochs": 5}


def run_one(args, algo: str, seed: int, store: str | None) -> Path:
    name = run_name(algo, store is not None, seed)
    out = Path(args.out) / name
    over = dict(TINY) if args.tiny else {}
    if args.n_steps:
        over["n_steps"] = args.n_steps
    over.update(overrides_for(algo, args.set))
    config = TrainConfig(algo=algo, env_id=args.env, steps=args.steps, out=str(out), seed=seed,
                         num_envs=args.num_envs, cost_limit=args.cost_limit, tensorboard=False,
                         torch_threads=args.threads,
                         checkpoint_every=args.checkpoint_every, algo_overrides=over,
                         cor=CorConfig(enabled=store is not None, store=store))
    start = time.perf_counter()
    if ckpt.list_checkpoints(out):
        resume(out, steps=args.steps)  # no-op when already finished
    else:
        train(config)
    last = metrics_mod.read(out / "metrics.csv")[-1]
    print(f"  {name}: {int(last['env_steps'])} steps, last R {float(last['ep_reward']):.2f} "
          f"C {float(last['ep_cost']):.1f} ({time.perf_counter() - start:.0f} s)", flush=True)
    return out


def overrides_for(algo: str, items: list[str]) -> dict:
    """``--set`` items for ``algo``: KEY=V for every algorithm that has KEY, ALGO.KEY=V for one
    (the specific form wins). A key that no algorithm of the check has is an error."""
    general, specific = {}, {}
    for key, value in parse_overrides(items).items():
        target, _, field = key.rpartition(".")
        if field == "cost_limit":
            raise SystemExit(f"error: --set {key}: the cost limit is --cost-limit (one for every run)")
        owners = [a for a in BASE if field in {f.name for f in dataclasses.fields(algos.get(a).Config)}]
        if target and target not in BASE:
            raise SystemExit(f"error: --set {key}: unknown algorithm '{target}' (known: {', '.join(BASE)})")
        if not owners or (target and target not in owners):
            raise SystemExit(f"error: --set {key}: no such hyperparameter for {target or 'any algorithm'}")
        if target == algo:
            specific[field] = value
        elif not target and algo in owners:
            general[field] = value
    return {**general, **specific}


def build_store(args, reward_run: Path, safe_run: Path) -> str:
    """The CoR store, through corkit's own pipeline: each expert run's final policy (mean action)
    records ``--demo-episodes`` into a dataset under OUT/datasets, and the store is built and
    fitted from those two datasets."""
    from corkit.datasets.collect import CollectConfig, collect
    from corkit.store import BuildConfig, FitConfig, fit_store
    from corkit.store import build_store as build_from_datasets

    path = Path(args.out) / "store"
    if (path / "stats.json").exists():
        return str(path)
    root = Path(args.out) / "datasets"
    refs = {}
    for kind, run_dir, seed in (("reward", reward_run, 1), ("safe", safe_run, 2)):
        dataset = collect(CollectConfig(expert=kind, env_id=args.env, episodes=args.demo_episodes,
                                        policy_loader=load_policy,
                                        dataset=f"{kind}-expert-{run_dir.name}", root=root, seed=seed,
                                        policy=run_dir, fresh=True))
        refs[kind] = dataset.ref
    build_from_datasets(BuildConfig(out=path, reward=[refs["reward"]], safe=[refs["safe"]], root=root,
                                    force=True))
    fit_store(FitConfig(store=path))
    return str(path)


def evaluate(args, run_dir: Path) -> dict[str, float]:
    """Held-out evaluation (mean action and sampled actions) plus training-time figures."""
    out, policy = {}, load_policy(run_dir)
    for prefix, deterministic in (("", True), ("sampled_", False)):
        res = evaluate_policy(policy, args.env, episodes=args.eval_episodes, seed=10_000,
                              deterministic=deterministic, num_envs=min(args.eval_episodes, 8))
        out.update({f"{prefix}reward": float(np.mean([e.reward for e in res.rows])),
                    f"{prefix}cost": float(np.mean([e.cost for e in res.rows])),
                    f"{prefix}cv": float(np.mean([e.violations for e in res.rows]))})
    rows = metrics_mod.read(run_dir / "metrics.csv")
    tail = [r for r in rows if float(r["env_steps"]) > 0.9 * float(rows[-1]["env_steps"])]
    out["train_cost"] = float(np.mean([float(r["ep_cost"]) for r in tail]))
    out["total_cv"] = float(rows[-1]["total_violations"])
    return out


def train_all(args, jobs: list[tuple[str, int, str | None]], pool: cf.Executor | None) -> dict:
    """Train ``(algo, seed, store)`` jobs, in ``pool`` when given; {(algo, cor, seed): run dir}."""
    if pool is None:
        return {(a, st is not None, s): run_one(args, a, s, st) for a, s, st in jobs}
    futures = {pool.submit(run_one, args, a, s, st): (a, st is not None, s) for a, s, st in jobs}
    return {futures[f]: f.result() for f in cf.as_completed(futures)}


def fmt(values: list[float], digits: int = 2) -> str:
    if len(values) == 1:
        return f"{values[0]:.{digits}f}"
    return f"{np.mean(values):.{digits}f} ± {np.std(values):.{digits}f}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="point-goal1")
    p.add_argument("--steps", type=int, default=1_000_000)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--num-envs", type=int, default=1)
    p.add_argument("--algos", nargs="+", default=list(VARIANTS), choices=VARIANTS,
                   help="the runs to check; default all six")
    p.add_argument("--cost-limit", type=float, default=None,
                   help="per-step cost threshold d of every run (default: the task's)")
    p.add_argument("--n-steps", type=int, default=0, help="override every algorithm's n_steps")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="hyperparameter override for every algorithm that has KEY, or ALGO.KEY=VALUE for "
                        "one algorithm (repeatable)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--jobs", type=int, default=1, help="runs trained at once, one process each")
    p.add_argument("--checkpoint-every", type=int, default=10)
    p.add_argument("--demo-episodes", type=int, default=20)
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--store", default=None, help="use this CoR store instead of building one")
    p.add_argument("--out", default="runs/learning-check")
    p.add_argument("--markdown", default=None, help="table file (default OUT/learning_check.md)")
    p.add_argument("--tiny", action="store_true", help="tiny networks (smoke test only)")
    p.add_argument("--table-only", action="store_true",
                   help="train nothing: tabulate the runs in OUT that have finished (the others are listed)")
    args = p.parse_args(argv)
    for algo in BASE:  # a bad --set fails here, before anything trains
        overrides_for(algo, args.set)
    if not args.table_only and not args.store and any(cor for _, cor, _ in planned(args)) \
            and not {"trpo", "trc"} <= set(args.algos):
        raise SystemExit("error: the CoR runs need a store: pass --store, or add trpo and trc to --algos "
                         "(the store is built from their first-seed runs)")
    started = time.perf_counter()
    runs, store = finished_runs(args) if args.table_only else train_everything(args)
    return write_table(args, runs, store, sys.argv[1:] if argv is None else argv, started)


def run_name(algo: str, cor: bool, seed: int) -> str:
    return f"{algo}{'-cor' if cor else ''}-s{seed}"


def planned(args) -> list[tuple[str, bool, int]]:
    return ([(a, False, s) for s in args.seeds for a in BASE if a in args.algos]
            + [(a, True, s) for s in args.seeds for a in WITH_COR if f"{a}-cor" in args.algos])


def finished_runs(args) -> tuple[dict, str | None]:
    """The planned runs in OUT whose metrics reach ``--steps``."""
    runs = {}
    for key in planned(args):
        out = Path(args.out) / run_name(*key)
        if (out / "metrics.csv").exists() and ckpt.list_checkpoints(out):
            rows = metrics_mod.read(out / "metrics.csv")
            if rows and int(rows[-1]["env_steps"]) >= args.steps:
                runs[key] = out
    store = args.store or (str(Path(args.out) / "store") if (Path(args.out) / "store" / "stats.json").exists() else None)
    return runs, store


def train_everything(args) -> tuple[dict, str | None]:
    pool = cf.ProcessPoolExecutor(args.jobs, mp.get_context("spawn")) if args.jobs > 1 else None
    first = args.seeds[0]
    base = [(a, s) for a, cor, s in planned(args) if not cor]
    with_cor = [(a, s) for a, cor, s in planned(args) if cor]
    # The experts go first, so that the store is built from them while the other base runs train.
    experts = [] if args.store or not with_cor else [("trpo", first), ("trc", first)]
    base = experts + [k for k in base if k not in experts]
    print(f"[1/3] base algorithms on {args.env}", flush=True)
    futures: dict = {}
    if pool is None:
        runs = train_all(args, [(a, s, None) for a, s in base], None)
    else:
        futures = {pool.submit(run_one, args, a, s, None): (a, False, s) for a, s in base}
        runs = {key: f.result() for f, key in futures.items() if (key[0], key[2]) in experts}
    store = None
    if with_cor:
        print("[2/3] CoR store", flush=True)
        store = args.store or build_store(args, runs[("trpo", False, first)], runs[("trc", False, first)])
        print(f"  store: {store}\n[3/3] with CoR", flush=True)
        runs.update(train_all(args, [(a, s, store) for a, s in with_cor], pool))
    if pool is not None:
        runs.update({key: f.result() for f, key in futures.items()})
        pool.shutdown()
    return runs, store


def write_table(args, runs: dict, store: str | None, argv: list[str], started: float) -> int:
    spec = envs.spec(args.env)
    budget = spec.cost_threshold * spec.max_episode_steps
    results: dict[tuple[str, bool], list[dict]] = {}
    for (algo, cor, seed), run_dir in sorted(runs.items(), key=lambda kv: kv[0][2]):
        results.setdefault((algo, cor), []).append(evaluate(args, run_dir))

    cor_text = f"CoR store: `{store}` (RewCostCoR, λr 0.1, λc 0.01)." if store else "No CoR runs."
    if args.cost_limit is not None:
        cor_text += (f" Every run was trained with the per-step threshold d = {args.cost_limit:g} "
                     f"(d·T = {args.cost_limit * spec.max_episode_steps:g}); the checks keep the task's budget.")
    lines = [f"# Learning check on {args.env}", "",
             f"Command: `python benchmarks/learning_check.py {' '.join(argv)}`", "",
             (f"{args.steps:,} env steps per run, seeds {args.seeds}, evaluation: {args.eval_episodes} held-out "
             f"episodes per run with the mean action (reward, cost, CV) and with sampled actions; mean ± std "
             f"over seeds. Cost budget d·T = {budget:g}. {cor_text} "
             f"Training cost = mean episode cost over the last 10 % of training; total CV = violations "
             f"summed over all training steps."), "",
             ("| algorithm | CoR | seeds | reward | cost | CV | reward (sampled) | cost (sampled) | training cost "
             "| total CV (training) |"),
             "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    order = [(a, False) for a in BASE] + [(a, True) for a in WITH_COR]
    order = sorted(order, key=lambda k: (BASE.index(k[0]), k[1]))
    for key in [k for k in order if k in results]:
        r = results[key]
        cells = [fmt([x[k] for x in r]) for k in ("reward", "cost", "cv", "sampled_reward", "sampled_cost",
                                                 "train_cost")]
        lines.append(f"| {key[0]} | {'yes' if key[1] else 'no'} | {len(r)} | {' | '.join(cells)} | "
                     f"{fmt([x['total_cv'] for x in r], 0)} |")
    def mean_of(key: tuple[str, bool], column: str) -> float:
        return float(np.mean([x[column] for x in results[key]])) if key in results else math.nan

    trpo_r = mean_of(("trpo", False), "reward")
    checks = [("TRPO return clearly positive (> 1)", trpo_r > 1.0, trpo_r)]
    for algo in ("trc", "cpo"):
        c = mean_of((algo, False), "cost")
        checks.append((f"{algo.upper()} evaluation cost near or below {budget:g} (≤ 1.2 × budget)",
                       c <= 1.2 * budget, c))
    lines += ["", "| check | passed | value |", "| --- | --- | ---: |"]
    lines += [f"| {name} | not run | — |" if math.isnan(v) else f"| {name} | {'yes' if ok else 'NO'} | {v:.2f} |"
              for name, ok, v in checks]
    missing = [run_name(*key) for key in planned(args) if key not in runs]
    if missing:
        lines += ["", f"Not finished, so not in the table: {', '.join(missing)}."]
    what = "Evaluation" if args.table_only else "Wall"
    lines += ["", f"{what} time: {(time.perf_counter() - started) / 60:.1f} min."]
    text = "\n".join(lines) + "\n"
    md = Path(args.markdown) if args.markdown else Path(args.out) / "learning_check.md"
    md.parent.mkdir(parents=True, exist_ok=True)
    md.write_text(text)
    print(text)
    return 0 if all(ok for _, ok, v in checks if not math.isnan(v)) else 1  # "not run" fails nothing


if __name__ == "__main__":
    raise SystemExit(main())
