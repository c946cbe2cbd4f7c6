"""`corkit bench train` on two commits side by side: the speed-up of a change, measured in one run.

    python benchmarks/ab_commits.py --old bd2ad94~1 --algos sdac,offtrc,sac-lag --hidden 64

The old commit is checked out once into a git worktree (under ``--work``, default a temp folder;
nothing in this checkout changes), and each repetition runs ``corkit bench train --json`` for the
old tree and then the new one (this checkout, or ``--new REV``) in alternation, the same
arguments, one torch thread, so a machine's changing load falls on both alike. Printed: per
algorithm the median training steps/s of each and their ratio, and the median seconds per
update (the bench's training time × its update share ÷ the updates after the warm-up) and
their ratio — the speed-up of the update itself — with the spread over repetitions. Each
bench's JSON is kept under the work folder.
Both trees run on the interpreter running this script (``PYTHONPATH`` picks the tree), so they
share the installed torch.

Both figures, because they answer two questions: training steps/s is what a user waits for
(rollouts, CoR and updates), seconds per update is what a change to the update maths buys.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from rich.console import Console
from rich.table import Table

HERE = Path(__file__).resolve().parents[1]


def worktree(rev: str, work: Path) -> Path:
    """A detached worktree of ``rev`` under ``work`` (reused when it is already there)."""
    sha = subprocess.run(["git", "-C", str(HERE), "rev-parse", "--short", rev], check=True,
                         capture_output=True, text=True).stdout.strip()
    path = work / f"corkit-{sha}"
    if not (path / "corkit").is_dir():
        subprocess.run(["git", "-C", str(HERE), "worktree", "add", "--detach", str(path), sha],
                       check=True, capture_output=True)
    return path


def check_imports_from(tree: Path) -> None:
    """Once per tree: the interpreter, run as :func:`bench` runs it, imports corkit from ``tree``."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    probe = subprocess.run([sys.executable, "-P", "-c", "import corkit; print(corkit.__file__)"], env=env,
                           capture_output=True, text=True, cwd=tree).stdout.strip()
    if not probe.startswith(str(tree)):
        raise SystemExit(f"{tree.name}: corkit imported from {probe}, not from the tree")


def bench(tree: Path, algo: str, args: argparse.Namespace) -> dict:
    # -P and cwd=tree: with -c, Python would put the working directory first on sys.path, and
    # the checkout the script was started from would shadow PYTHONPATH's tree
    cmd = [sys.executable, "-P", "-c", "from corkit.cli.main import main; main()", "bench", "train",
           "--algo", algo, "--hidden", str(args.hidden), "--steps", str(args.steps),
           "--threads", "1", "--seed", "0", "--json", "--set", f"warmup_steps={args.warmup}"]
    env = dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS="1")
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=tree)
    if not out.stderr and not out.stdout:
        raise SystemExit(f"{tree.name} {algo}: bench printed nothing")
    if out.returncode != 0:
        raise SystemExit(f"{tree.name} {algo}: bench failed: {out.stderr.strip().splitlines()[-1:]}")
    result = json.loads(out.stdout)
    with open(args.work / f"{tree.name}-{algo}.jsonl", "a") as fh:
        fh.write(json.dumps(result) + "\n")
    return result


def seconds_per_update(result: dict, warmup: int) -> float:
    """The bench's update seconds over the updates it ran (one per ``n_steps`` after the warm-up)."""
    seconds = result["train_steps"] / result["train_steps_per_s"] * result["update_share"]
    updates = max((result["train_steps"] - warmup) // result["n_steps"], 1)
    return seconds / updates


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--old", required=True, help="the commit to compare against (any git revision)")
    p.add_argument("--new", default=None, help="default: this checkout as it is")
    p.add_argument("--algos", default="sdac,offtrc,sac-lag")
    p.add_argument("--hidden", type=int, default=64)
    p.add_argument("--steps", type=int, default=6000)
    p.add_argument("--warmup", type=int, default=1000)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--work", type=Path, default=None)
    args = p.parse_args()
    work = args.work = args.work or Path(tempfile.mkdtemp(prefix="corkit-ab-"))
    trees = {"old": worktree(args.old, work), "new": worktree(args.new, work) if args.new else HERE}
    for tree in trees.values():
        check_imports_from(tree)
    console = Console(width=200)
    table = Table(title=f"bench train, {args.hidden}×{args.hidden}, {args.steps} steps "
                        f"({args.warmup} warm-up), {args.repeats} alternating repeats, 1 thread")
    for col in ("algo", f"old {trees['old'].name} steps/s", "new steps/s", "new / old (range)",
                "old s/update", "new s/update", "update speed-up (range)"):
        table.add_column(col, justify="right")
    for algo in args.algos.split(","):
        runs: dict[str, list[dict]] = {"old": [], "new": []}
        for _ in range(args.repeats):
            for side in ("old", "new"):
                runs[side].append(bench(trees[side], algo, args))
        rate = {k: [r["train_steps_per_s"] for r in v] for k, v in runs.items()}
        per_update = {k: [seconds_per_update(r, args.warmup) for r in v] for k, v in runs.items()}
        faster = [n / o for n, o in zip(rate["new"], rate["old"])]
        speedup = [o / n for n, o in zip(per_update["new"], per_update["old"])]
        med = statistics.median
        table.add_row(algo, f"{med(rate['old']):.0f}", f"{med(rate['new']):.0f}",
                      f"{med(faster):.2f}× ({min(faster):.2f}–{max(faster):.2f})",
                      f"{med(per_update['old']):.3f}", f"{med(per_update['new']):.3f}",
                      f"{med(speedup):.2f}× ({min(speedup):.2f}–{max(speedup):.2f})")
    console.print(table)


if __name__ == "__main__":
    main()
