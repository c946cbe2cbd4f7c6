"""The dataset card of a version: ``README.md`` with the YAML front matter the Hugging Face Hub reads.

Every version folder carries one, written from the version's own files (``meta/info.json`` and
``meta/episodes/``) just before the folder is hashed, so the card is listed in the manifest and
checked like every other file (``corkit datasets validate``). A version folder can therefore be
pushed with ``huggingface_hub`` as it is (``HfApi().upload_folder(folder_path=…,
repo_type="dataset")``; corkit itself never uploads).

The front matter holds what the Hub indexes — ``license`` (MIT, corkit's own: the demonstrations
are simulator output corkit recorded), ``task_categories`` (robotics, reinforcement-learning),
``tags`` (LeRobot, safe-rl, corkit and the task id of a registered task), ``size_categories``
(from the frame count) and ``pretty_name`` (the task) — and the ``configs`` entry that points
``datasets.load_dataset(folder)`` at the frames only. The body says which env and experts the
episodes come from, their returns, costs, violations and success, the corkit version that wrote
them, and how to load the folder.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pandas as pd

from corkit.datasets import lerobot as fmt

LICENSE = "mit"
MAX_EPISODE_ROWS = 100  # the per-episode table stops here (meta/episodes/ has them all)
# the Hub's size buckets (number of rows: frames here)
_SIZES = ((1_000, "n<1K"), (10_000, "1K<n<10K"), (100_000, "10K<n<100K"), (1_000_000, "100K<n<1M"),
          (10_000_000, "1M<n<10M"), (100_000_000, "10M<n<100M"), (1_000_000_000, "100M<n<1B"))


def size_category(frames: int) -> str:
    for limit, label in _SIZES:
        if frames < limit:
            return label
    return "n>1B"


def _yaml_str(text: str) -> str:
    return json.dumps(text, ensure_ascii=False)  # a JSON string is a valid YAML flow scalar


def _task_source(env_id: str) -> str | None:
    """The registered task's source line (None for an id corkit does not register: a user's
    ``module:factory`` env is described by its id, never imported here)."""
    from corkit import envs

    return envs.spec(env_id).source if env_id in envs.ids() else None


def _mean_std(x: pd.Series) -> str:
    if len(x) < 2:
        return f"{x.mean():.2f}"
    return f"{x.mean():.2f} ± {x.std(ddof=1):.2f}"


def _actor(row: pd.Series) -> str:
    if row["controller"]:
        return f"controller `{row['controller']}`"
    if row["policy_id"]:
        digest = f" ({row['policy_hash'][:12]})" if row["policy_hash"] else ""
        return f"policy `{row['policy_id']}`{digest}"
    return "keyboard teleoperation" if row["expert"] == "human" else "–"


def render(version_dir: Path, *, corkit_version: str) -> str:
    """The card of the version being built in ``version_dir`` (its info and episodes written).

    It is a function of the version's data (and of the corkit version) only — no dataset name,
    version number or date — so that a version's content hash stays a function of its data:
    the same episodes under another name, or exported to HDF5 and imported back, hash the same.
    """
    info = json.loads((Path(version_dir) / fmt.INFO_PATH).read_text())
    episodes = pd.concat([pd.read_parquet(p) for p in sorted(Path(version_dir).glob("meta/episodes/*/*.parquet"))],
                         ignore_index=True)
    env_id = str(info.get("robot_type") or "")
    task_source = _task_source(env_id)
    frames, n = int(info["total_frames"]), int(info["total_episodes"])
    feats = info["features"]
    tags = ["LeRobot", "safe-rl", "corkit"] + ([env_id] if task_source is not None else [])
    title = f"corkit demonstrations on {env_id}" if task_source is not None else "corkit demonstrations"
    lines = ["---", f"license: {LICENSE}", "task_categories:", "- robotics", "- reinforcement-learning",
             "tags:", *[f"- {_yaml_str(t)}" for t in tags], "size_categories:", f"- {size_category(frames)}",
             f"pretty_name: {_yaml_str(title)}", "configs:", "- config_name: default",
             "  data_files: data/*/*.parquet", "---", "",
             f"# {title}", "",
             "Demonstrations for safe reinforcement learning (a constrained MDP: reward, and a cost "
             "per step with a budget), recorded by corkit — reward-expert and "
             "safe-expert episodes for Safe CoR. LeRobot dataset format v3.0, state-only.", "",
             "| | |", "| --- | --- |",
             f"| env | `{env_id}`" + (f" — {task_source}" if task_source else "") + " |",
             f"| episodes / frames | {n} / {frames} at {info['fps']} fps |",
             f"| observation.state | float32 × {feats['observation.state']['shape'][0]} |",
             f"| action | float32 × {feats['action']['shape'][0]} |",
             "| per frame | next.reward, cost (≥ 0), violation (0/1), next.done |",
             f"| written by | corkit {corkit_version} (which version of which dataset: `meta/corkit.json`) |",
             "", "## Experts", "",
             "| expert | recorded with | episodes | return | cost | violations | success |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: |"]
    for (expert, actor), group in episodes.groupby(
            [episodes["expert"], episodes.apply(_actor, axis=1)], sort=False):
        lines.append(f"| {expert} | {actor} | {len(group)} | {_mean_std(group['return'])} | "
                     f"{_mean_std(group['cost'])} | {group['violations'].mean():.1f} | "
                     f"{int(group['success'].sum())}/{len(group)} |")
    lines += ["", "Return and cost are sums over an episode (mean ± sample std); violations count the "
              "steps that broke the constraint.", "", "## Episodes", "",
              "| episode | expert | seed | length | return | cost | violations | success |",
              "| ---: | --- | ---: | ---: | ---: | ---: | ---: | --- |"]
    for r in episodes.head(MAX_EPISODE_ROWS).to_dict("records"):
        lines.append(f"| {r['episode_index']} | {r['expert']} | {r['seed']} | {r['length']} | {r['return']:.3f} | "
                     f"{r['cost']:.3f} | {r['violations']} | {'yes' if r['success'] else 'no'} |")
    if n > MAX_EPISODE_ROWS:
        lines += ["", f"… and {n - MAX_EPISODE_ROWS} more episodes: every one is a row of `meta/episodes/`."]
    lines += ["", "## Loading", "", "```python",
              "from lerobot.datasets.lerobot_dataset import LeRobotDataset",
              "ds = LeRobotDataset(\"REPO_ID\", root=\"path/to/this/folder\")   # lerobot 0.4",
              "from datasets import load_dataset",
              "frames = load_dataset(\"path/to/this/folder\", split=\"train\")   # the frames only",
              "import corkit.datasets as cds",
              "ds = cds.load(\"NAME@vK\")   # in a corkit datasets root: every file checked",
              "```", "",
              "`meta/corkit.json` holds the sha256 of every file of this folder (this card included); "
              "`corkit datasets validate` re-checks them."]
    return "\n".join(lines) + "\n"
