"""``corkit bench``: speed measured as ratios against a reference timed in the same run."""

from __future__ import annotations

from typing import Annotated, List, Optional

import typer

from corkit import algos

app = typer.Typer(help="Benchmarks; each prints a ratio against a reference measured in the same run.",
                  no_args_is_help=True)


@app.command("cor")
def cor_bench(
    kernel: Annotated[str, typer.Option("--kernel", help="paper | knn | classifier (see `corkit fit --help`).")] = "paper",
    states: Annotated[Optional[int], typer.Option("--states", help="Query states to evaluate (default: paper 1,000,000; knn 20,000; classifier 200,000).")] = None,
    expert: Annotated[int, typer.Option("--expert", help="Expert states per set in the store.")] = 100_000,
    dim: Annotated[int, typer.Option("--dim", help="State dimension.")] = 60,
    k: Annotated[int, typer.Option("--k", help="knn: neighbours per set.")] = 16,
    index: Annotated[str, typer.Option("--index", help="knn: flat | hnsw | ivf.")] = "flat",
    hidden: Annotated[str, typer.Option("--hidden", help="classifier: hidden widths (none = logistic regression).")] = "64,64",
    data: Annotated[str, typer.Option("--data", help="trajectories (expert-like walks in a low-dim latent space) | gaussian (isotropic blobs).")] = "trajectories",
    repeats: Annotated[int, typer.Option("--repeats", help="Timed rounds per method (best is kept).")] = 5,
    brute: Annotated[int, typer.Option("--brute", help="States evaluated by the brute-force reference.")] = 32,
    seed: Annotated[int, typer.Option("--seed")] = 0,
    torch_path: Annotated[bool, typer.Option("--torch/--no-torch", help="Also time torch (CPU) input.")] = True,
    ppo: Annotated[bool, typer.Option("--ppo/--no-ppo", help="Time one PPO-Lag iteration on point-goal1 (2×512 nets) for CoR's share of it.")] = True,
    ppo_steps: Annotated[int, typer.Option("--ppo-steps", help="Env steps of that iteration (PPO-Lag's n_steps).")] = 5000,
    json_out: Annotated[bool, typer.Option("--json", help="Print the result as JSON on stdout.")] = False,
) -> None:
    """CoR throughput of a kernel vs a reference timed in the same run, and its share of a PPO-Lag iteration.

    paper: vs np.copy and the paper's formula taken literally; knn: vs numpy brute-force kNN (and the
    index's recall); classifier: vs the same network in float64 numpy.
    """
    from corkit.benchmarks.cor import CorBenchConfig, run_cor_bench
    from corkit.cli.common import console, print_json, table
    from corkit.store.kernels import parse_hidden

    cfg = CorBenchConfig(states=states, expert=expert, dim=dim, repeats=repeats, brute=brute,
                         seed=seed, torch=torch_path, kernel=kernel, k=k, index=index,
                         hidden=parse_hidden(hidden), data=data, ppo=ppo, ppo_steps=ppo_steps)
    with console.status("bench cor") as status:
        r = run_cor_bench(cfg, on_phase=lambda msg: status.update(f"bench cor: {msg}"))
    if json_out:
        print_json(r)
        return
    n = r["config"]["states"]
    if kernel == "paper":
        rows = [
            ("np.copy (reference)", r["copy_s"], r["copy_states_per_s"], 1.0),
            (f"Store.cor numpy, {_threads(r['threads'])} (default)", r["cor_s"], r["states_per_s"], r["ratio_vs_copy"]),
            (f"Store.cor numpy, {_threads(r['cor_other_threads'])}", r["cor_other_threads_s"],
             r["states_per_s_other_threads"], r["ratio_vs_copy_other_threads"]),
        ]
        if r["torch_cpu_s"] is not None:
            rows.append(("Store.cor torch (CPU), 1 thread", r["torch_cpu_s"], r["torch_states_per_s"],
                         r["torch_cpu_s"] / r["copy_s"]))
        rows.append(("literal formula (extrapolated)", r["brute_extrapolated_s"], n / r["brute_extrapolated_s"],
                     r["brute_extrapolated_s"] / r["copy_s"]))
        console.print(table(f"exact CoR on {n:,} states of dim {dim} vs {expert:,} expert states per set "
                            f"(method {r['method']})", ["method", "seconds", "states/s", "× copy time"], rows))
        console.print(f"speed-up over the literal formula: {r['speedup_vs_brute']:,.0f}×; max relative error "
                      f"vs it on {brute} states: {r['max_rel_err_vs_brute']:.2e}")
        ok = lambda b: "[green]met[/]" if b else "[red]missed[/]"  # noqa: E731
        console.print(f"targets: ≥ 10 M states/s {ok(r['meets_throughput_target'])}, within 5× of np.copy "
                      f"{ok(r['meets_copy_target'])}")
    else:
        from corkit.cli.fit import describe_kernel

        rows = [(f"Store.cor ({kernel}), numpy", r["cor_s"], r["states_per_s"], r["speedup_vs_reference"])]
        if "torch_states_per_s" in r:
            rows.append((f"Store.cor ({kernel}), torch CPU", n / r["torch_states_per_s"], r["torch_states_per_s"],
                         r["torch_states_per_s"] / r["reference_states_per_s"]))
        if "paper_states_per_s" in r:
            rows.append(("paper kernel (closed form), same states", n / r["paper_states_per_s"],
                         r["paper_states_per_s"], r["paper_states_per_s"] / r["reference_states_per_s"]))
        rows.append((f"reference: {r['reference']} (extrapolated)", n / r["reference_states_per_s"],
                     r["reference_states_per_s"], 1.0))
        console.print(table(f"CoR ({kernel}) on {n:,} {data} states of dim {dim} vs {expert:,} expert states per set",
                            ["method", "seconds", "states/s", "× reference speed"], rows))
        extra = f"; recall@K {r['recall']:.4f} vs exact" if r.get("recall") is not None else ""
        console.print(f"kernel: {describe_kernel(r['kernel_record'])}; max |CoR − reference| on {brute} states "
                      f"{r['max_abs_err_vs_reference']:.2e}{extra}; fit {r['fit_s']:.1f} s")
    p = r["ppo_lag"]
    if p is not None:
        mark = "[green]meets[/]" if p["meets_target"] else "[red]misses[/]"
        console.print(f"PPO-Lag iteration ({p['n_steps']:,} steps on {p['env']}, 2×512 nets): "
                      f"{p['iteration_without_cor_s']:.2f} s without CoR; CoR on its {p['n_steps']:,} states "
                      f"{p['cor_s'] * 1e3:.1f} ms = {p['share']:.2%} of the iteration ({mark} the < 5 % target)")
    console.print(f"load average {r['load_avg_before']:.2f} → {r['load_avg_after']:.2f} on "
                  f"{r['cpu_count']} CPUs (shared machine)")


@app.command("datasets")
def datasets_bench(
    episodes: Annotated[int, typer.Option("--episodes", help="Episodes to write and read.")] = 100,
    length: Annotated[int, typer.Option("--length", help="Frames per episode.")] = 1000,
    obs_dim: Annotated[int, typer.Option("--obs-dim", help="State dimension.")] = 40,
    repeats: Annotated[int, typer.Option("--repeats", help="Timed runs (best is kept).")] = 3,
    json_out: Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")] = False,
) -> None:
    """Dataset write/read frames per second vs a plain pyarrow write_table/read_table of the same arrays."""
    from corkit.benchmarks.datasets import run
    from corkit.cli.common import console, print_json, table

    with console.status("bench datasets: writing and reading"):
        r = run(episodes=episodes, length=length, obs_dim=obs_dim, repeats=repeats)
    cols = ["operation", "corkit frames/s", "plain pyarrow frames/s", "ratio corkit/pyarrow",
            "target frames/s", "target met"]
    if json_out:
        print_json({"frames": r.frames, "results": [dict(zip(cols, row)) for row in r.rows()]})
        return
    console.print(table(f"{episodes} episodes × {length} frames, {obs_dim}-dim states "
                        f"(best of {repeats})", cols, r.rows()))


@app.command("eval")
def eval_bench(
    env: Annotated[str, typer.Option("--env", help="Task (default: point-goal1 if registered, else toy-cmdp).")] = None,
    episodes: Annotated[int, typer.Option("--episodes", "-n", help="Evaluation episodes.")] = 8,
    num_envs: Annotated[int, typer.Option("--num-envs", help="Envs stepped together by the evaluation.")] = 8,
    raw_episodes: Annotated[int, typer.Option("--raw-episodes", help="Random-action episodes of the reference.")] = 4,
    hidden: Annotated[int, typer.Option("--hidden", help="Hidden units per layer of the random-init policy.")] = 512,
    seed: Annotated[int, typer.Option("--seed")] = 0,
    torch_threads: Annotated[int, typer.Option("--torch-threads", help="Torch threads during evaluation (0: torch's default).")] = 1,
    json_out: Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")] = False,
) -> None:
    """Vectorised eval steps/s vs the env's raw random-action steps/s, with a time breakdown."""
    from corkit.benchmarks.eval import EvalBenchConfig, run_eval_bench
    from corkit.cli.common import console, print_json, table

    cfg = EvalBenchConfig(env=env, episodes=episodes, num_envs=num_envs, raw_episodes=raw_episodes,
                          hidden=hidden, seed=seed, torch_threads=torch_threads or None)
    with console.status("bench eval") as status:
        r = run_eval_bench(cfg, on_phase=lambda msg: status.update(f"bench eval: {msg}"))
    if json_out:
        print_json(r)
        return
    rows = [
        ("raw random actions, 1 env (reference)", r["raw_steps"], r["raw_seconds"], r["raw_steps_per_s"], 1.0),
        (f"corkit eval, {r['config']['num_envs']} envs, {hidden}×{hidden} policy", r["eval_steps"],
         r["eval_seconds"], r["eval_steps_per_s"], r["ratio_eval_vs_raw"]),
    ]
    console.print(table(f"evaluation throughput on {r['env']}", ["method", "steps", "seconds", "steps/s", "× raw"], rows))
    console.print(f"eval time: policy {r['policy_share']:.0%} ({r['policy_us_per_env_step']:.0f} µs per env step), "
                  f"env ≈ {r['env_share_estimate']:.0%}, Python overhead ≈ {r['overhead_share_estimate']:.0%}; "
                  f"torch threads {r['torch_threads']}, load average {r['load_avg_before']:.2f} → "
                  f"{r['load_avg_after']:.2f} on {r['cpu_count']} CPUs (shared machine)")


def _int_list(text: str, option: str, low: int) -> tuple[int, ...]:
    """``"1,2,3"`` → (1, 2, 3); a one-line error for anything else."""
    from corkit.errors import CorkitError

    try:
        values = tuple(int(part) for part in text.split(","))
    except ValueError:
        values = ()
    if not values or min(values) < low:
        raise CorkitError(f"{option} '{text}': give comma-separated integers ≥ {low}")
    return values


def _threads(n: int) -> str:
    return f"{n} thread" + ("s" if n != 1 else "")


@app.command("train")
def bench_train(
    env: Annotated[str, typer.Option("--env", help="Task (default point-goal1, else toy-cmdp).")] = None,
    steps: Annotated[int, typer.Option("--steps", help="Training env steps (PPO-Lag, CoR on).")] = 10_000,
    num_envs: Annotated[int, typer.Option("--num-envs", help="Envs stepped together (train's default).")] = algos.DEFAULT_NUM_ENVS,
    raw_steps: Annotated[int, typer.Option("--raw-steps", help="Random-action steps per reference burst (before training, after each iteration).")] = 5_000,
    hidden: Annotated[int, typer.Option("--hidden", help="Units of the two hidden layers (paper: 512).")] = 512,
    threads: Annotated[int, typer.Option("--threads", help="torch threads (0: torch's default).")] = 0,
    seed: Annotated[int, typer.Option("--seed")] = 0,
    algo: Annotated[str, typer.Option("--algo", help="Algorithm to train (sdac, offtrc: phases of the update too).")] = "ppo-lag",
    overrides: Annotated[Optional[List[str]], typer.Option("--set", help="Algorithm hyperparameter KEY=VALUE (repeatable).")] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print JSON instead of the table.")] = False,
) -> None:
    """Training steps/s with updates and CoR, vs the env's raw random-action steps/s."""
    from corkit.benchmarks.train import TrainBenchConfig, run
    from corkit.cli.common import console, print_json, table
    from corkit.training.config import parse_overrides

    algos.get(algo)
    cfg = TrainBenchConfig(env_id=env, steps=steps, num_envs=num_envs, raw_steps=raw_steps, seed=seed,
                           threads=threads, algo=algo,
                           algo_overrides={"hidden_sizes": [hidden, hidden], **parse_overrides(overrides)})
    with console.status("bench train") as status:
        r = run(cfg, on_iteration=lambda row: status.update(
            f"bench train: iteration {row['iteration']}/{row['iterations']}"))
    if json_out:
        print_json(r)
        return
    rows = [
        ("raw random actions, gymnasium SyncVectorEnv (reference)", r["raw_env_steps_per_s"], 1.0),
        ("raw random actions, the trainer's vector env", r["trainer_env_steps_per_s"],
         r["trainer_env_steps_per_s"] / r["raw_env_steps_per_s"]),
        (f"{algo} + CoR rollout only", r["rollout_steps_per_s"], r["rollout_vs_raw"]),
        (f"{algo} + CoR training incl. updates", r["train_steps_per_s"], r["train_vs_raw"]),
    ]
    console.print(table(f"training throughput on {r['env']} ({r['num_envs']} envs, {hidden}×{hidden} nets, "
                        f"{r['train_steps']} steps)", ["method", "env steps/s", "× raw"], rows))
    mark = "meets" if r["cor_target_met"] else "misses"
    phases = [("rollout: env step", r["env_share"]), ("rollout: acting (policy forward, sampling)", r["act_share"]),
              ("rollout: CoR", r["cor_share"]), ("rollout: buffer and episode bookkeeping", r["bookkeeping_share"]),
              ("update: targets (values, GAE / TD)", r["targets_share"]),
              ("update: critic fits", r["critics_share"]), ("update: policy step and the rest", r["policy_step_share"])]
    console.print(table("share of the training time per phase", ["phase", "share"],
                        [(name, f"{share:.1%}") for name, share in phases]))
    console.print(f"updates {r['update_share']:.0%} of training; CoR {r['cor_share_of_rollout']:.2%} of the rollout, "
                  f"{r['cor_us_per_step']:.1f} µs/step ({mark} the < 2 % target); "
                  f"{r['warmup_iterations']} warm-up iteration(s) left out")


@app.command("critics")
def critics_bench(
    critics: Annotated[str, typer.Option("--critics", help="Comma-separated numbers of critics fitted together.")] = "1,2,3",
    samples: Annotated[str, typer.Option("--samples", help="Comma-separated samples per step (0: the whole batch).")] = "250,1000,0",
    batch: Annotated[int, typer.Option("--batch", min=1, help="States in the iteration's batch.")] = 4000,
    obs_dim: Annotated[int, typer.Option("--obs-dim", min=1, help="State dimension (point-goal1: 24).")] = 24,
    hidden: Annotated[int, typer.Option("--hidden", min=1, help="Units of the two hidden layers.")] = 64,
    steps: Annotated[int, typer.Option("--steps", min=1, help="Adam steps per critic (value_epochs).")] = 80,
    repeats: Annotated[int, typer.Option("--repeats", min=1, help="Timed runs per cell (best is kept).")] = 3,
    threads: Annotated[int, typer.Option("--threads", min=0, help="torch threads (0: torch's default).")] = 1,
    json_out: Annotated[bool, typer.Option("--json", help="Print JSON instead of the table.")] = False,
) -> None:
    """One iteration's critic fits, all critics stacked in one step vs one by one."""
    import torch

    from corkit.benchmarks.critics import CriticBenchConfig, run_critic_bench
    from corkit.cli.common import console, print_json, table

    cfg = CriticBenchConfig(_int_list(critics, "--critics", low=1), _int_list(samples, "--samples", low=0),
                            batch, obs_dim, hidden, steps, repeats)
    if threads:
        torch.set_num_threads(threads)
    with console.status("bench critics: fitting"):
        r = run_critic_bench(cfg)
    if json_out:
        print_json(r)
        return
    console.print(table(f"critic fits per iteration ({steps} Adam steps each, {hidden}×{hidden}, batch {batch}, "
                        f"{_threads(torch.get_num_threads())}, best of {repeats})",
                        ["critics", "samples per step", "one by one ms", "stacked ms", "× faster", "max weight gap"],
                        [(row["critics"], row["sample"], row["one_by_one_ms"], row["stacked_ms"], row["speedup"],
                          f"{row['max_weight_gap']:.1e}") for row in r["rows"]]))


@app.command("envs")
def envs_bench(
    steps: Annotated[int, typer.Option("--steps", min=1, help="Random-action steps per task (and per raw engine).")] = 20_000,
    tasks: Annotated[str, typer.Option("--tasks", help="Comma-separated task ids (default: every navigation task); "
                              "jackal-goal, highway-safe, merge-safe get their own engine's reference.")] = "",
    rounds: Annotated[int, typer.Option("--rounds", min=1, help="Interleaved rounds (all runs see the same load; best kept).")] = 5,
    resets: Annotated[int, typer.Option("--resets", min=0, help="Resets timed on their own per task.")] = 20,
    seed: Annotated[int, typer.Option("--seed")] = 0,
    json_out: Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")] = False,
) -> None:
    """Task steps/s including resets vs the raw engine: MuJoCo stepping the same robot (navigation),
    pybullet stepping plus one 136-ray batch (Jackal), highway-env's own step (driving)."""
    from corkit.benchmarks.envs import (TARGET_RATIO, TARGET_STEPS_PER_S, EnvsBenchConfig, nav_tasks,
                                        run_envs_bench)
    from corkit.cli.common import console, print_json, progress, table
    from corkit.envs.registry import spec

    ids = [t.strip() for t in tasks.split(",") if t.strip()] or nav_tasks()
    families = {t: spec(t).family for t in ids}  # unknown ids: one line listing the known ones
    others = [t for t in ids if families[t] in ("jackal", "driving")]
    ids = [t for t in ids if t not in others]
    if others:
        extra = _other_engines(others, steps, rounds, seed)
        if not ids:
            if json_out:
                print_json(extra)
            else:
                for text in extra["text"]:
                    console.print(text, highlight=False)
            return
    cfg = EnvsBenchConfig(steps=steps, tasks=ids, rounds=rounds, resets=resets, seed=seed)
    robots = {_robot_of(t) for t in ids}
    with progress(transient=True) as bar:
        job = bar.add_task("bench envs", total=steps * (len(ids) + len(robots)), status="")
        r = run_envs_bench(cfg, on_progress=lambda n: bar.advance(job, n))
    if others:
        r["other_engines"] = {k: v for k, v in extra.items() if k != "text"}
    if json_out:
        print_json(r)
        return
    for text in extra["text"] if others else []:
        console.print(text, highlight=False)
    rows = [(row["task"], int(round(row["steps_per_s"])),
             "-" if row["reset_ms"] is None else f"{row['reset_ms']:.2f}",
             row["resets"], round(row["ratio_vs_raw"], 3)) for row in r["rows"]]
    console.print(table(f"env throughput, {steps:,} random-action steps each (10 physics steps per action, "
                        f"best of {rounds} rounds)",
                        ["task", "steps/s incl. resets", "reset ms", "resets", "× raw engine"], rows))
    point = next((row for row in r["rows"] if row["task"] == r["target_task"]), None)
    if point is not None:
        console.print(f"over all rounds: {r['target_task']} {point['steps_per_s_all_rounds']:,.0f} steps/s, "
                      f"{point['ratio_vs_raw_all_rounds']:.3f} × raw")
    if r["meets_steps_target"] is not None:
        ok = lambda b: "[green]met[/]" if b else "[red]missed[/]"  # noqa: E731
        console.print(f"targets for {r['target_task']}: ≥ {TARGET_STEPS_PER_S:,.0f} steps/s "
                      f"{ok(r['meets_steps_target'])}, ≥ {TARGET_RATIO:.0%} of the raw engine "
                      f"{ok(r['meets_ratio_target'])}")
    console.print(f"load average {r['load_avg_before']:.2f} → {r['load_avg_after']:.2f} on "
                  f"{r['cpu_count']} CPUs (shared machines lower both rates alike)")


def _other_engines(tasks: list[str], steps: int, rounds: int, seed: int) -> dict:
    """Jackal and driving tasks against their own engines (each bench module's reference)."""
    out: dict = {"text": []}
    if "jackal-goal" in tasks:
        from corkit.benchmarks.jackal import JackalBenchConfig, run_jackal_bench

        r = run_jackal_bench(JackalBenchConfig(steps=steps, rounds=rounds, seed=seed))
        out["jackal"] = r.as_dict()
        out["text"].append(r.summary())
    driving = [t for t in tasks if t != "jackal-goal"]
    if driving:
        from corkit.benchmarks.driving import DrivingBenchConfig, format_driving_bench, run_driving_bench

        r = run_driving_bench(DrivingBenchConfig(steps=steps, tasks=driving, rounds=rounds, seed=seed,
                                                 profile_steps=min(600, steps), context=False))
        out["driving"] = r
        out["text"].append(format_driving_bench(r))
    return out


def _robot_of(env_id: str) -> str:
    from corkit.envs.registry import spec

    return spec(env_id).kwargs.get("robot", "point")
