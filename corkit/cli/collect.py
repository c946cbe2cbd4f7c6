"""``corkit collect``: record reward-expert, safe-expert or human demonstrations as a new version."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import numpy as np
import typer

from corkit.cli.common import console, err_console, print_json, progress, table
from corkit.datasets.catalog import open_catalog
from corkit.datasets.collect import CollectConfig, collect
from corkit.training import load_policy


def collect_command(
    expert: Annotated[str, typer.Option("--expert", help="reward | safe | human (keyboard teleoperation).")],
    env: Annotated[str, typer.Option("--env", help="Task id (see `corkit envs list`) or MODULE:FACTORY, your own Gymnasium env with info['cost'] (see corkit.envs.external).")],
    episodes: Annotated[int, typer.Option("--episodes", "-n", min=1, help="Episodes to record (kept ones, for human).")],
    dataset: Annotated[str, typer.Option("--dataset", help="Dataset name; an existing name gets its next version.")],
    controller: Annotated[Optional[str], typer.Option("--controller", help="Scripted controller, e.g. greedy / cautious.")] = None,
    policy: Annotated[Optional[Path], typer.Option("--policy", help="A corkit training run directory or checkpoint.")] = None,
    seed: Annotated[int, typer.Option("--seed", help="Episode i is reset with seed + i.")] = 0,
    root: Annotated[Optional[Path], typer.Option("--root", help="Datasets root (default $CORKIT_DATASETS or ./datasets).")] = None,
    max_steps: Annotated[Optional[int], typer.Option("--max-steps", min=1, help="Cap on steps per episode (default: the task's).")] = None,
    teleop_fps: Annotated[float, typer.Option("--teleop-fps", min=0, help="Human: frames per second of the teleop window.")] = 20.0,
    fresh: Annotated[bool, typer.Option("--fresh", help="The new version holds only this collect's episodes "
                               "(earlier versions stay as they are).")] = False,
    json_out: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
) -> None:
    """Record demonstrations into datasets/NAME/vK (LeRobot v3.0), one progress line per episode.

    Finished episodes survive Ctrl-C and kill -9: they become the version (after a kill, the
    next corkit command that opens the dataset commits them).
    """
    cfg = CollectConfig(expert=expert, env_id=env, episodes=episodes, dataset=dataset, root=root,
                        seed=seed, controller=controller, policy=policy, policy_loader=load_policy,
                        max_steps=max_steps,
                        teleop_fps=teleop_fps, fresh=fresh)
    kept: list[dict] = []
    bar = progress(transient=json_out)
    # piped --json output gets no bar at all (a transient bar would leave a blank line in it)
    bar.disable = json_out and not console.is_interactive
    task = None
    started = False

    def on_start() -> None:  # only once every check passed, so errors stay one line
        nonlocal task, started
        bar.start()
        started = True
        task = bar.add_task(f"{dataset} ← {env}", total=episodes, status="")

    def stop_bar() -> None:  # rich prints a newline on stop when piped: only stop a started bar
        nonlocal started
        if started:
            bar.stop()
            started = False

    def on_episode(s: dict) -> None:
        kept.append(s)
        bar.update(task, advance=1, status=(f"ep {s['episode']}: R {s['return']:.2f} "
                                            f"C {s['cost']:.2f} CV {s['violations']}"))

    try:
        ds = collect(cfg, on_start=on_start, on_episode=on_episode)
    except KeyboardInterrupt:
        stop_bar()
        latest = open_catalog(root).latest(dataset)
        msg = f"{dataset}@v{latest}" if kept and latest else "nothing"
        err_console.print(f"interrupted: {len(kept)} finished episode(s) kept as {msg}")
        raise typer.Exit(130) from None
    finally:
        stop_bar()
    summary = {
        "dataset": ds.ref, "env": env, "expert": expert, "new_episodes": len(kept),
        "new_frames": int(sum(s["length"] for s in kept)), "total_episodes": ds.num_episodes,
        "return_mean": float(np.mean([s["return"] for s in kept])),
        "cost_mean": float(np.mean([s["cost"] for s in kept])),
        "violations_mean": float(np.mean([s["violations"] for s in kept])),
        "success_rate": float(np.mean([s["success"] for s in kept])),
        "content_hash": ds.content_hash, "path": str(ds.path),
    }
    if json_out:
        print_json(summary)
        return
    console.print(table(f"collected {ds.ref}", ["metric", "value"], list(summary.items())))
    from corkit.reporting.format import COST_VS_CV

    console.print(COST_VS_CV.replace("CV =", "violations =", 1), style="dim", highlight=False)
