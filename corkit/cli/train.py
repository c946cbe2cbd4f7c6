"""``corkit train``: train TRPO / TRC / CPO / PPO-Lag on a task, optionally shaped by Safe CoR."""

from __future__ import annotations

import math
from typing import Annotated, List, Optional

import typer

from corkit import algos
from corkit.cli.common import console, err_console, print_json, progress, table
from corkit.errors import CorkitError


def _status(row: dict) -> str:
    def f(key: str, spec: str = ".2f") -> str:
        v = row.get(key, math.nan)
        return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)

    return (f"R {f('ep_reward')}  C {f('ep_cost', '.1f')}  CV {f('ep_violations', '.1f')}  "
            f"ΣCV {int(row['total_violations'])}  λ/ν {f('multiplier', '.3g')}  {f('steps_per_s', '.0f')} st/s")


def train_command(
    algo: Annotated[Optional[str], typer.Option("--algo", help=f"One of: {', '.join(algos.names())}.")] = None,
    env: Annotated[Optional[str], typer.Option("--env", help="Task id (see `corkit envs list`) or MODULE:FACTORY, your own Gymnasium env with info['cost'] (see corkit.envs.external).")] = None,
    steps: Annotated[Optional[int], typer.Option("--steps", help="Env steps to train for (with --resume: a new total).")] = None,
    seed: Annotated[int, typer.Option("--seed", help="Seed of networks, action noise and episodes.")] = 0,
    out: Annotated[Optional[str], typer.Option("--out", help="Run directory (default runs/ALGO-ENV-sSEED).")] = None,
    cost_limit: Annotated[Optional[float], typer.Option("--cost-limit", help="Per-step cost threshold d (limit d/(1−γ)); default: the task's.")] = None,
    risk: Annotated[Optional[float], typer.Option("--risk", help="CVaR level α in (0, 1] of trc, sdac, offtrc, wcsac (defaults 0.125, 1.0, 0.25, 1.0).")] = None,
    num_envs: Annotated[Optional[int], typer.Option("--num-envs", help=f"Envs stepped together (one batched policy call); default {algos.DEFAULT_NUM_ENVS} on-policy, {algos.OFF_POLICY_NUM_ENVS} off-policy (as SDAC's reference), 1 for a task one process holds one of.")] = None,
    cor: Annotated[bool, typer.Option("--cor", help="Shape reward and cost with the constraint reward CoR.")] = False,
    store: Annotated[Optional[str], typer.Option("--store", help="Expert state store for --cor (stores/NAME).")] = None,
    allow_other_task_store: Annotated[bool, typer.Option("--allow-other-task-store", help="Accept a --store built from demonstrations of another task with the same observation size.")] = False,
    cor_mode: Annotated[str, typer.Option("--cor-mode", help="both (RewCostCoR), reward (RewCoR) or cost (CostCoR).")] = "both",
    cor_shaping: Annotated[Optional[str], typer.Option("--cor-shaping", help="additive: r + λr·CoR(s) (the paper's, default); potential: r + γ·λr·CoR(s′) − λr·CoR(s), which keeps the task's optimal policy (and likewise for the cost).")] = None,
    lambda_r: Annotated[Optional[str], typer.Option("--lambda-r", help="With --cor: λr of the reward shaping (default 0.1, the paper's), or auto: λr·(CoR's q95 − q05 on the store) = --lambda-fraction × the reward expert's reward a step.")] = None,
    lambda_c: Annotated[Optional[str], typer.Option("--lambda-c", help="With --cor: λc of the cost shaping (default 0.01, the paper's), or auto (with --lambda-r auto): λc = 0.1·λr, the paper's ratio.")] = None,
    lambda_fraction: Annotated[Optional[float], typer.Option("--lambda-fraction", help="With --lambda-r auto: the shaping's range a step as a fraction of the reward expert's reward a step (default 0.25).")] = None,
    bc_dataset: Annotated[Optional[str], typer.Option("--bc-dataset", help="Demonstrations NAME@V: add w·E_D\\[log π(a|s)] to the policy objective (sdac, offtrc, bc-sac).")] = None,
    bc_weight: Annotated[float, typer.Option("--bc-weight", help="w of the log-likelihood term.")] = 0.1,
    datasets_root: Annotated[Optional[str], typer.Option("--datasets-root", help="Where --bc-dataset is looked up (default $CORKIT_DATASETS or ./datasets).")] = None,
    resume: Annotated[Optional[str], typer.Option("--resume", help="Continue run directory RUN from its newest checkpoint.")] = None,
    checkpoint_every: Annotated[int, typer.Option("--checkpoint-every", help="Iterations between checkpoints.")] = 10,
    overrides: Annotated[Optional[List[str]], typer.Option("--set", help="Algorithm hyperparameter KEY=VALUE (repeatable); `--algo A --set help` lists A's keys with their defaults.")] = None,
    tensorboard: Annotated[bool, typer.Option("--tensorboard/--no-tensorboard", help="Write TensorBoard events.")] = True,
    threads: Annotated[int, typer.Option("--threads", help="torch CPU threads (0: torch's default).")] = 0,
    device: Annotated[Optional[str], typer.Option("--device", help="Where the updates run: cpu (default), cuda, or auto (cuda when there is one); networks and replay live there, rollouts act on the CPU. With --resume: move the run (default: its recorded device).")] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print the final metrics row as JSON.")] = False,
) -> None:
    """Train a policy; writes config.toml, checkpoints/, metrics.csv and TensorBoard events."""
    from corkit.training import CorConfig, TrainConfig, resume as resume_run, train
    from corkit.training.config import BCConfig
    from corkit.training.config import parse_overrides
    from corkit.training.shaping import DEFAULT_LAMBDA_FRACTION

    if overrides and "help" in overrides:
        _print_hyperparameters(algo)
        return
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
        if cor_shaping is not None and not cor:
            raise CorkitError("--cor-shaping is only used with --cor; add --cor to shape with CoR")
        lam_r, lam_c = _lambda("--lambda-r", lambda_r or "0.1"), _lambda("--lambda-c", lambda_c or "0.01")
        unused = [f for f, v in (("--lambda-r", lambda_r), ("--lambda-c", lambda_c),
                                 ("--lambda-fraction", lambda_fraction)) if v is not None]
        if unused and not cor:  # it would go into config.toml as if it had shaped the run
            raise CorkitError(f"{'/'.join(unused)} {'is' if len(unused) == 1 else 'are'} only used with --cor; "
                              f"add --cor to shape with CoR")
        if lambda_fraction is not None and lam_r is not None:
            raise CorkitError("--lambda-fraction is only used with --lambda-r auto")
        config = TrainConfig(
            algo=algo, env_id=env, steps=steps, seed=seed, out=out or f"runs/{algo}-{env}-s{seed}",
            num_envs=num_envs, cost_limit=cost_limit, risk=risk, checkpoint_every=checkpoint_every,
            tensorboard=tensorboard, torch_threads=threads, device=device or "cpu",
            algo_overrides=parse_overrides(overrides),
            cor=CorConfig(enabled=cor, store=store, mode=cor_mode, shaping=cor_shaping or "additive",
                          lambda_r=0.0 if lam_r is None else lam_r, lambda_c=0.0 if lam_c is None else lam_c,
                          lambda_auto_fraction=(DEFAULT_LAMBDA_FRACTION if lambda_fraction is None
                                                else lambda_fraction) if lam_r is None else None,
                          lambda_c_auto=lam_c is None, allow_other_task=allow_other_task_store),
            bc=BCConfig(dataset=bc_dataset, weight=bc_weight, root=datasets_root))
    elif (algo or env or cor or overrides or bc_dataset or allow_other_task_store or cor_shaping
          or lambda_r is not None or lambda_c is not None or lambda_fraction is not None):
        raise CorkitError("--resume continues a run with its recorded config.toml; drop --algo/--env/--cor/"
                          "--cor-shaping/--lambda-*/--set (only --steps may change)")
    warmup = _warmup_steps(algo, config.algo_overrides) if resume is None else 0

    last: dict = {}
    bar = progress(transient=json_out)
    task = None

    def on_iteration(row: dict) -> None:
        # the bar starts with the first finished iteration: every check passed by then, so an
        # error before it stays one line (a started bar would leave a blank line above it)
        nonlocal task
        if task is None:
            total = row["iterations"] * row["env_steps"]  # a new run's first row: steps an iteration
            if row["iteration"] == 1 and total < warmup:  # said once the checks passed (an error stays one line)
                err_console.print(f"[yellow]warning:[/] {algo} learns only after {warmup:,} env steps of "
                                  f"random actions (warmup_steps); this run's {total:,} end before its first "
                                  f"update: give more --steps or --set warmup_steps=N", highlight=False,
                                  soft_wrap=True)
            bar.start()
            task = bar.add_task("train", total=row["iterations"], completed=row["iteration"] - 1, status="")
        bar.update(task, completed=row["iteration"], status=_status(row))
        last.update(row)

    try:
        if resume is None:
            run_dir = train(config, callback=on_iteration)
        else:
            run_dir = resume_run(resume, steps=steps, callback=on_iteration, device=device)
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
        from corkit.reporting.format import COST_VS_CV

        console.print(f"ep_{COST_VS_CV.replace('CV =', 'ep_violations =', 1)}", style="dim", highlight=False)
        if last.get("warmup") == 1.0:  # warm-up comes first: a warm-up last row means all were
            console.print(f"no update happened: all {int(last['env_steps']):,} env steps were warm-up "
                          f"(random actions), so the policy is untrained and its statistics are nan",
                          style="yellow", highlight=False)
    else:
        console.print("nothing to do: the run already reached its --steps", style="dim")
    console.print(f"run directory: {run_dir}", style="dim")


def _warmup_steps(algo: str, overrides: dict) -> int:
    """The env steps of random actions before an off-policy algorithm's first update (0: none)."""
    value = overrides.get("warmup_steps", getattr(algos.get(algo).Config(), "warmup_steps", 0))
    try:
        return int(value)
    except (TypeError, ValueError):
        return 0  # a bad value: the config's own check says so in one line


def _print_hyperparameters(algo: str | None) -> None:
    import dataclasses

    if algo is None:
        raise CorkitError("--set help lists an algorithm's hyperparameters: add --algo (one of "
                          f"{', '.join(algos.names())})")
    cls = algos.get(algo).Config
    defaults = cls()
    rows = [(f.name, repr(getattr(defaults, f.name))) for f in dataclasses.fields(cls) if f.name != "cost_limit"]
    console.print(table(f"--set keys of {algo}", ["key", "default"], rows))
    console.print("the cost limit is a run option: --cost-limit", style="dim")


def _lambda(flag: str, text: str) -> float | None:
    """A λ option: a number, or None for ``auto`` (range checks come with the config)."""
    if text.strip().lower() == "auto":
        return None
    try:
        value = float(text)
    except ValueError:
        raise CorkitError(f"{flag} expects a number or auto (got '{text}')") from None
    if not (math.isfinite(value) and value >= 0):  # said first, with or without --cor
        raise CorkitError(f"{flag} must be a finite number ≥ 0 or auto (got {value})")
    return value
