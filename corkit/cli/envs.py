"""``corkit envs``: list the registered tasks and check one with random rollouts."""

from __future__ import annotations

from typing import Annotated

import typer

from corkit import envs as registry
from corkit.cli.common import console, print_json, progress, table
from corkit.envs.probe import random_rollouts

app = typer.Typer(help="List tasks and check them with random rollouts.", no_args_is_help=True)


@app.command("list")
def list_envs(json_out: Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")] = False) -> None:
    """Table of every task: id, observation/action dims, cost threshold d, episode length, source."""
    rows = [
        (s.id, s.obs_dim, s.act_dim, s.cost_threshold, s.max_episode_steps, s.source)
        for s in registry.specs()
    ]
    cols = ["id", "obs dim", "act dim", "cost threshold d", "episode length", "source"]
    if json_out:
        print_json([dict(zip(cols, r)) for r in rows])
    else:
        console.print(table("corkit tasks", cols, rows))


@app.command("check")
def check(
    env_id: Annotated[str, typer.Argument(help="Task id (see `corkit envs list`) or MODULE:FACTORY, your own Gymnasium env with info['cost'] (see corkit.envs.external).")],
    episodes: Annotated[int, typer.Option("--episodes", "-n", min=1, help="Random-action episodes to run.")] = 3,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the env and of the random actions.")] = 0,
    json_out: Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")] = False,
) -> None:
    """Run random-action episodes: dims, mean reward / cost / violations, steps per second."""
    spec = registry.spec(env_id)
    with progress(transient=json_out) as bar:
        task = bar.add_task(f"{env_id}", total=episodes * spec.max_episode_steps, status="")
        done = []

        def on_episode(ret: float, cost: float, viol: int) -> None:
            done.append(ret)
            bar.update(task, status=f"ep {len(done)}: R {ret:.2f} C {cost:.1f} CV {viol}")

        stats = random_rollouts(env_id, episodes, seed,
                                on_step=lambda n: bar.advance(task, n), on_episode=on_episode)
    summary = {"env": env_id, "obs_dim": stats.obs_dim, "act_dim": stats.act_dim, **stats.summary()}
    if json_out:
        print_json(summary)
        return
    rows = [(k, v) for k, v in summary.items()]
    console.print(table(f"random rollouts on {env_id}", ["metric", "value"], rows))
