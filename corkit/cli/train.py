"""``corkit train``: train TRPO / TRC / CPO / PPO-Lag on a task, optionally shaped by Safe CoR."""

from __future__ import annotations

import math
from typing import Annotated, List, Optional

import typer

from corkit import algos
from corkit.cli.common import console, print_json, progress, table
from corkit.errors import CorkitError


def _status(row: dict) -> str:
    def f(key: str, spec: str = ".2f") -> str:
        v = row.get(key, math.nan)
        return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)

    return (f"R {f('ep_reward')}  C {f('ep_cost', '.1f')}  CV {f('ep_violations', '.1f')}  "
            f"ΣCV {int(row['total_violations'])}  λ/ν {f('multiplier', '.3g')}  {f('steps_per_s', '.0f')} st/s")


def train_command(
    algo: Annotated[Optional[str], typer.Option("--algo", help=f"One of: {', '.join(algos.names())}.")] = None,
    env: Annotated[Optional[str], typer.Option("--env", help="Task id (see `corkit envs list`).")] = None,
    steps: Annotated[Optional[int], typer.Option("--steps", help="Env steps to train for (with --resume: a new total).")] = None,
    seed: Annotated[int, typer.Option("--seed", help="Seed of networks, action noise and episodes.")] = 0,
    out: Annotated[Optional[str], typer.Option("--out", help="Run directory (default runs/ALGO-ENV-sSEED).")] = None,
    cost_limit: Annotated[Optional[float], typer.Option("--cost-limit", help="Per-step cost threshold d (limit d/(1−γ)); default: the task's.")] = None,
    risk: Annotated[Optional[float], typer.Option("--risk", help="CVaR level α in (0, 1] of trc, sdac, offtrc, wcsac (defaults 0.125, 1.0, 0.25, 1.0).")] = None,
    num_envs: Annotated[Optional[int], typer.Option("--num-envs", help=f"Envs stepped together (one batched policy call); default {algos.DEFAULT_NUM_ENVS}, 1 for a task one process holds one of.")] = None,
    cor: Annotated[bool, typer.Option("--cor", help="Shape reward and cost with the constraint reward CoR.")] = False,
    store: Annotated[Optional[str], typer.Option("--store", help="Expert state store for --cor (stores/NAME).")] = None,
    allow_other_task_store: Annotated[bool, typer.Option("--allow-other-task-store", help="Accept a --store built from demonstrations of another task with the same observation size.")] = False,
    cor_mode: Annotated[str, typer.Option("--cor-mode", help="both (RewCostCoR), reward (RewCoR) or cost (CostCoR).")] = "both",
    lambda_r: Annotated[float, typer.Option("--lambda-r", help="r' = r + λr·CoR.")] = 0.1,
    lambda_c: Annotated[float, typer.Option("--lambda-c", help="c' = c + λc·CoR.")] = 0.01,
    bc_dataset: Annotated[Optional[str], typer.Option("--bc-dataset", help="Demonstrations NAME@V: add w·E_D\\[log π(a|s)] to the policy objective (sdac, offtrc, bc-sac).")] = None,
    bc_weight: Annotated[float, typer.Option("--bc-weight", help="w of the log-likelihood term.")] = 0.1,
    datasets_root: Annotated[Optional[str], typer.Option("--datasets-root", help="Where --bc-dataset is looked up (default $CORKIT_DATASETS or ./datasets).")] = None,
    resume: Annotated[Optional[str], typer.Option("--resume", help="Continue run directory RUN from its newest checkpoint.")] = None,
    checkpoint_every: Annotated[int, typer.Option("--checkpoint-every", help="Iterations between checkpoints.")] = 10,
    overrides: Annotated[Optional[List[str]], typer.Option("--set", help="Algorithm hyperparameter KEY=VALUE (repeatable).")] = None,
    tensorboard: Annotated[bool, typer.Option("--tensorboard/--no-tensorboard", help="Write TensorBoard events.")] = True,
    threads: Annotated[int, typer.Option("--threads", help="torch CPU threads (0: torch's default).")] = 0,
    json_out: Annotated[bool, typer.Option("--json", help="Print the final metrics row as JSON.")] = False,
) -> None:
    """Train a policy; writes config.toml, checkpoints/, metrics.csv and TensorBoard events."""
    from corkit.training import CorConfig, TrainConfig, resume as resume_run, train
    from corkit.training.config import BCConfig
    from corkit.training.config import parse_overrides

    if resume is None:
        if algo is not None:
            algos.get(algo)  # an unknown algorithm first: one line listing the known ones
        missing = [flag for flag, v in (("--algo", algo), ("--env", env), ("--steps", steps)) if v is None]
        if missing:
            raise CorkitError(f"missing {', '.join(missing)} (or continue a run with --resume RUN)")
        if store is not None and not cor:
            raise CorkitError("--store is only used with --cor; add --cor to shape with CoR")
        if allow_other_task_store and not cor:
            raise CorkitError("--allow-other-task-store is only used with --cor --store")
        config = TrainConfig(
            algo=algo, env_id=env, steps=steps, seed=seed, out=out or f"runs/{algo}-{env}-s{seed}",
            num_envs=num_envs, cost_limit=cost_limit, risk=risk, checkpoint_every=checkpoint_every,
            tensorboard=tensorboard, torch_threads=threads, algo_overrides=parse_overrides(overrides),
            cor=CorConfig(enabled=cor, store=store, mode=cor_mode, lambda_r=lambda_r, lambda_c=lambda_c,
                          allow_other_task=allow_other_task_store),
            bc=BCConfig(dataset=bc_dataset, weight=bc_weight, root=datasets_root))
    elif algo or env or cor or overrides or bc_dataset or allow_other_task_store:
        raise CorkitError("--resume continues a run with its recorded config.toml; drop --algo/--env/--cor/--set "
                          "(only --steps may change)")

    last: dict = {}
    bar = progress(transient=json_out)
    task = None

    def on_iteration(row: dict) -> None:
        # the bar starts with the first finished iteration: every check passed by then, so an
        # error before it stays one line (a started bar would leave a blank line above it)
        nonlocal task
        if task is None:
            bar.start()
            task = bar.add_task("train", total=row["iterations"], completed=row["iteration"] - 1, status="")
        bar.update(task, completed=row["iteration"], status=_status(row))
        last.update(row)

    try:
        if resume is None:
            run_dir = train(config, callback=on_iteration)
        else:
            run_dir = resume_run(resume, steps=steps, callback=on_iteration)
    finally:
        if task is not None:
            bar.stop()
    if json_out:
        print_json({"run": str(run_dir), **last})
        return
    if last:
        keys = ["iteration", "env_steps", "ep_reward", "ep_cost", "ep_violations", "cost_rate",
                "total_violations", "multiplier", "kl", "entropy", "steps_per_s"]
        console.print(table("last iteration", ["metric", "value"], [(k, last[k]) for k in keys]))
    else:
        console.print("nothing to do: the run already reached its --steps", style="dim")
    console.print(f"run directory: {run_dir}", style="dim")
