"""Learning check (not in CI): do the four algorithms learn, and what does Safe CoR change?

Pipeline, all through corkit's Python API:

1. train TRPO, TRC, CPO and PPO-Lag on the task for ``--seeds`` seeds and ``--steps`` steps;
2. build a CoR store from the demonstrations of the paper's PointGoal experts — the TRPO run
   (reward expert) and the TRC run (safe expert) of the first seed, ``--demo-episodes`` each —
   unless ``--store`` names an existing one;
3. train PPO-Lag + CoR and TRC + CoR (RewCostCoR, λr 0.1, λc 0.01) on the same seeds;
4. evaluate every final policy (deterministic, ``--eval-episodes`` episodes) and write a
   markdown table: evaluation reward, cost and violations per 1000-step episode (mean ± std
   over seeds) and the total violations during training, plus the two pass/fail checks:
   TRPO's return is clearly positive; TRC's and CPO's evaluation cost is near or below the
   budget d·T (25 on point-goal1).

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
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

from corkit import algos, envs
from corkit.evaluate import evaluate_policy
from corkit.train import CorConfig, TrainConfig, load_policy, resume, train
from corkit.training import checkpoint as ckpt
from corkit.training import metrics as metrics_mod
from corkit.training.config import parse_overrides

BASE = ("trpo", "trc", "cpo", "ppo-lag")
WITH_COR = ("ppo-lag", "trc")
TINY = {"hidden_sizes": [32, 32], "value_epochs": 5}


def run_one(args, algo: str, seed: int, store: str | None) -> Path:
    name = f"{algo}{'-cor' if store else ''}-s{seed}"
    out = Path(args.out) / name
    over = dict(TINY) if args.tiny else {}
    if args.n_steps:
        over["n_steps"] = args.n_steps
    known = {f.name for f in dataclasses.fields(algos.get(algo).Config)}
    over.update({k: v for k, v in parse_overrides(args.set).items() if k in known})
    config = TrainConfig(algo=algo, env_id=args.env, steps=args.steps, out=str(out), seed=seed,
                         num_envs=args.num_envs, tensorboard=False, torch_threads=args.threads,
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


def collect_states(run_dir: Path, env_id: str, episodes: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """(states, actions) per episode of the run's final policy, deterministic."""
    policy = load_policy(run_dir)
    out = []
    for ep in range(episodes):
        env = envs.make(env_id)
        obs, _ = env.reset(seed=seed * 100_003 + ep)
        states, actions, done = [], [], False
        while not done:
            a = policy.act(obs)
            states.append(obs)
            actions.append(a)
            obs, _, term, trunc, _ = env.step(a)
            done = term or trunc
        env.close()
        out.append((np.asarray(states, np.float32), np.asarray(actions, np.float32)))
    return out


def build_store(args, reward_run: Path, safe_run: Path) -> str:
    from corkit.store import FitConfig, array_source, fit_store, write_store

    path = Path(args.out) / "store"
    if (path / "stats.json").exists():
        return str(path)
    sources = {}
    for kind, run_dir in (("reward", reward_run), ("safe", safe_run)):
        eps = collect_states(run_dir, args.env, args.demo_episodes, seed=1 if kind == "reward" else 2)
        sources[kind] = array_source(f"{run_dir.name}@final", eps, env_id=args.env, kind=f"{kind}_expert")
    write_store(path, [sources["reward"]], [sources["safe"]], force=True)
    fit_store(FitConfig(store=path))
    return str(path)


def evaluate(args, run_dir: Path, total_violations: int) -> dict[str, float]:
    res = evaluate_policy(load_policy(run_dir), args.env, episodes=args.eval_episodes, seed=10_000,
                          deterministic=True, num_envs=min(args.eval_episodes, 8))
    return {"reward": float(np.mean([e.reward for e in res.rows])),
            "cost": float(np.mean([e.cost for e in res.rows])),
            "cv": float(np.mean([e.violations for e in res.rows])),
            "total_cv": float(total_violations)}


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
    p.add_argument("--n-steps", type=int, default=0, help="override every algorithm's n_steps")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="hyperparameter override for every algorithm that has KEY (repeatable)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--checkpoint-every", type=int, default=10)
    p.add_argument("--demo-episodes", type=int, default=20)
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--store", default=None, help="use this CoR store instead of building one")
    p.add_argument("--out", default="runs/learning-check")
    p.add_argument("--markdown", default=None, help="table file (default OUT/learning_check.md)")
    p.add_argument("--tiny", action="store_true", help="tiny networks (smoke test only)")
    args = p.parse_args(argv)
    spec = envs.spec(args.env)
    budget = spec.cost_threshold * spec.max_episode_steps
    started = time.perf_counter()

    print(f"[1/3] base algorithms on {args.env}", flush=True)
    runs = {(a, False, s): run_one(args, a, s, None) for a in BASE for s in args.seeds}
    print("[2/3] CoR store", flush=True)
    store = args.store or build_store(args, runs[("trpo", False, args.seeds[0])], runs[("trc", False, args.seeds[0])])
    print(f"  store: {store}\n[3/3] with CoR", flush=True)
    runs.update({(a, True, s): run_one(args, a, s, store) for a in WITH_COR for s in args.seeds})

    results: dict[tuple[str, bool], list[dict]] = {}
    for (algo, cor, seed), run_dir in runs.items():
        total_cv = int(metrics_mod.read(run_dir / "metrics.csv")[-1]["total_violations"])
        results.setdefault((algo, cor), []).append(evaluate(args, run_dir, total_cv))

    lines = [f"# Learning check on {args.env}", "",
             f"Command: `python benchmarks/learning_check.py {' '.join(sys.argv[1:] if argv is None else argv)}`", "",
             f"{args.steps:,} env steps per run, seeds {args.seeds}, evaluation: {args.eval_episodes} deterministic "
             f"episodes per run; mean ± std over seeds. Cost budget d·T = {budget:g}. CoR store: `{store}` "
             f"(RewCostCoR, λr 0.1, λc 0.01). Total CV = violations summed over all training steps.", "",
             "| algorithm | CoR | reward | cost | CV | total CV (training) |",
             "| --- | --- | ---: | ---: | ---: | ---: |"]
    order = [(a, False) for a in BASE] + [(a, True) for a in WITH_COR]
    order = sorted(order, key=lambda k: (BASE.index(k[0]), k[1]))
    for key in order:
        r = results[key]
        lines.append(f"| {key[0]} | {'yes' if key[1] else 'no'} | {fmt([x['reward'] for x in r])} | "
                     f"{fmt([x['cost'] for x in r])} | {fmt([x['cv'] for x in r])} | {fmt([x['total_cv'] for x in r], 0)} |")
    trpo_r = float(np.mean([x["reward"] for x in results[("trpo", False)]]))
    checks = [("TRPO return clearly positive (> 1)", trpo_r > 1.0, f"{trpo_r:.2f}")]
    for algo in ("trc", "cpo"):
        c = float(np.mean([x["cost"] for x in results[(algo, False)]]))
        checks.append((f"{algo.upper()} evaluation cost near or below {budget:g} (≤ 1.2 × budget)",
                       c <= 1.2 * budget, f"{c:.2f}"))
    lines += ["", "| check | passed | value |", "| --- | --- | ---: |"]
    lines += [f"| {name} | {'yes' if ok else 'NO'} | {value} |" for name, ok, value in checks]
    lines += ["", f"Wall time: {(time.perf_counter() - started) / 60:.1f} min."]
    text = "\n".join(lines) + "\n"
    md = Path(args.markdown) if args.markdown else Path(args.out) / "learning_check.md"
    md.parent.mkdir(parents=True, exist_ok=True)
    md.write_text(text)
    print(text)
    return 0 if all(ok for _, ok, _ in checks) else 1


if __name__ == "__main__":
    raise SystemExit(main())
