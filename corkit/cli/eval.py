"""``corkit eval``: evaluate a run, a checkpoint or a demonstration dataset (see corkit.evaluate)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated, Optional

import typer

from corkit.cli.common import console, err_console, print_json, progress
from corkit.evaluate import EvalConfig, run_eval


def _print_table(title: str, subjects: dict, cost_limit: float | None) -> None:
    from rich.table import Table

    from corkit.reporting.format import eval_table

    columns, rows = eval_table(subjects, cost_limit)
    # at least as wide as its title, so that the title stays on one line
    t = Table(title=title, header_style="bold", min_width=min(len(title) + 4, console.width))
    for j, name in enumerate(columns):
        t.add_column(name, justify="left" if j == 0 else "right")
    for r in rows:
        t.add_row(*r)
    console.print(t)


class _PipedProgress:
    """Piped output has no bar: a long evaluation prints a progress line now and then instead
    (the first after a few seconds, so a short one, or an error, prints nothing extra)."""

    FIRST_S, EVERY_S = 5.0, 30.0

    def start(self, total: int, env_id: str) -> None:
        self.total, self.env_id, self.done = total, env_id, 0
        self.t0 = time.monotonic()
        self.next = self.t0 + self.FIRST_S

    def advance(self, k: int) -> None:
        self.done += k
        now = time.monotonic()
        if now >= self.next:
            self.next = now + self.EVERY_S
            err_console.print(f"eval {self.env_id}: {self.done:,} of at most {self.total:,} env steps "
                              f"({self.done / max(self.total, 1):.0%}) in {now - self.t0:.0f} s",
                              style="dim", highlight=False, soft_wrap=True)


def eval_command(
    run: Annotated[Optional[Path], typer.Option("--run", help="Run directory (its latest checkpoint).")] = None,
    checkpoint: Annotated[Optional[Path], typer.Option("--checkpoint", help="A checkpoint file instead of a run.")] = None,
    dataset: Annotated[Optional[str], typer.Option("--dataset", help="Evaluate recorded episodes of NAME@V per expert kind.")] = None,
    datasets_root: Annotated[Optional[Path], typer.Option("--datasets-root", help="Datasets folder (default $CORKIT_DATASETS or ./datasets).")] = None,
    random: Annotated[bool, typer.Option("--random", help="A uniform random policy on --env (the reference a trained policy must beat); it always samples, and its draws follow --seed and --num-envs.")] = False,
    env: Annotated[Optional[str], typer.Option("--env", help="Task to evaluate on (default: the policy's own): a task id or MODULE:FACTORY.")] = None,
    episodes: Annotated[int, typer.Option("--episodes", "-n", help="Episodes to run (each of the task's length).")] = 100,
    deterministic: Annotated[bool, typer.Option("--deterministic/--stochastic", help="Mean action or sampled actions.")] = True,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the evaluation episodes.")] = 0,
    num_envs: Annotated[int, typer.Option("--num-envs", help="Envs stepped together (one batched policy call per step).")] = 8,
    out: Annotated[Optional[Path], typer.Option("--out", "-o", help="Also write the payload (eval.json) to PATH.")] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print the payload as JSON instead of the table.")] = False,
    save: Annotated[bool, typer.Option("--save/--no-save", help="Write eval.json into the run directory.")] = True,
) -> None:
    """Reward, cost (vs d·T), CV, score = R − 5·C, success, crash, out-of-road: mean ± std, 95 % CI.

    95 % intervals: Wilson for success, a bootstrap of the mean for cost, CV, crash and out-of-road
    (never below 0), Student-t for reward and score. Success is the task's own: on the navigation
    tasks, reaching its success_goals goals in one episode. Writes RUN/eval.json
    (RUN/eval-TASK.json with --env).
    """
    cfg = EvalConfig(run=run, checkpoint=checkpoint, dataset=dataset, random=random, datasets_root=datasets_root, env=env, episodes=episodes,
                     deterministic=deterministic, seed=seed, num_envs=num_envs, out=out,
                     write_run_file=save)
    to_stdout = json_out
    bar = progress(transient=True)  # transient: an error leaves only its one line
    bar.disable = not console.is_interactive  # piped, it would show nothing but a blank line
    with bar:
        task = None
        piped = _PipedProgress() if bar.disable else None

        def on_start(total: int, env_id: str) -> None:
            nonlocal task
            task = bar.add_task(f"eval {env_id}", total=total, status="")
            if piped is not None:
                piped.start(total, env_id)

        def on_step(k: int) -> None:
            bar.advance(task, k)
            if piped is not None:
                piped.advance(k)

        def on_episode(ep) -> None:
            bar.update(task, status=f"ep {ep.episode}: R {ep.reward:.2f} C {ep.cost:.1f} CV {ep.violations}")

        outcome = run_eval(cfg, on_start=on_start, on_step=on_step,
                           on_episode=on_episode)
    payload = outcome.payload
    if to_stdout:
        print_json(payload)
        return
    limit = payload.get("episode_cost_limit")
    if dataset is not None:
        from corkit.reporting.tables import EXPERT_LABELS  # the labels `corkit report` uses

        subjects = {EXPERT_LABELS.get(k, k): v for k, v in payload["experts"].items()}
        _print_table(f"dataset {dataset} on {payload['env']}", subjects, limit)
    else:
        name = "random" if random else Path(payload["run"] or payload["checkpoint"]).name
        mode = "deterministic" if payload["deterministic"] else "stochastic"
        _print_table(f"{name} on {payload['env']} ({payload['episodes']} episodes × "
                     f"{payload['episode_length']} steps, {mode}, seed {payload['seed']})",
                     {name: payload}, limit)
        console.print(f"{payload['steps_per_s']:,.0f} env steps/s on {payload['num_envs']} envs", style="dim")
    from corkit.reporting.format import COST_VS_CV

    console.print(COST_VS_CV, style="dim", highlight=False)
    for path in outcome.written:
        console.print(f"wrote {path}", style="dim")
