"""corkit's SAC-Lag against OmniSafe's SACLag, side by side on this machine: gradient steps/s.

    bash ../shared/peers/omnisafe-venv.sh /tmp/omnisafe          # once (≈ 5 min)
    python benchmarks/sac_lag_vs_omnisafe.py --omnisafe-venv /tmp/omnisafe

Both at OmniSafe's SACLag defaults: 2×256 networks, batch 256, one gradient step per env step
after a 10,000-step random warm-up, one env, one torch thread, 20,000 steps. The tasks differ
(OmniSafe runs Safety-Gymnasium's SafetyPointGoal1, corkit its own point-goal1; their physics
and their speed differ — Safety-Gymnasium rebuilds the MuJoCo model on every reset), so the
figure compared is the **update throughput**: gradient steps per second of update time (corkit:
``update_s`` and ``gradient_steps`` of metrics.csv; OmniSafe: its ``Time/Update`` and the steps
after its warm-up). Whole-process steps/s are printed beside it for what a user waits for.
The two run one after the other, corkit first; run it on an idle machine or read the ratio with
the machine's load in mind.
"""

from __future__ import annotations

import argparse
import csv
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

from rich.console import Console
from rich.table import Table

HERE = Path(__file__).resolve().parents[1]


def run_corkit(args: argparse.Namespace, work: Path) -> dict[str, float]:
    out = work / "corkit-sac-lag"
    cmd = [sys.executable, "-P", "-c", "from corkit.cli.main import main; main()", "train", "--algo", "sac-lag",
           "--env", "point-goal1", "--steps", str(args.steps), "--num-envs", "1", "--threads", "1",
           "--seed", "0", "--out", str(out), "--no-tensorboard",
           "--set", f"hidden_sizes=[{args.hidden}, {args.hidden}]", "--set", f"warmup_steps={args.warmup}"]
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=HERE,
                          env=dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(HERE)))  # this checkout
    if done.returncode != 0:
        raise SystemExit(f"corkit train failed: {done.stderr.strip().splitlines()[-1:]}")
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    update_s = sum(float(r["update_s"]) for r in rows)
    # one gradient step per collected env step after the warm-up (updates_per_step 1, SACLag's)
    steps, before = 0.0, 0.0
    for r in rows:
        now = float(r["env_steps"])
        if float(r["warmup"]) == 0.0:
            steps += now - before
        before = now
    total_s = float(rows[-1]["time_s"])
    return {"gradient_steps": steps, "update_s": update_s, "env_steps": float(rows[-1]["env_steps"]), "total_s": total_s}


def run_omnisafe(args: argparse.Namespace, work: Path) -> dict[str, float]:
    py = args.omnisafe_venv / "bin" / "python"
    if not py.is_file():
        raise SystemExit(f"no OmniSafe venv at {args.omnisafe_venv}: build it with ../shared/peers/omnisafe-venv.sh")
    done = subprocess.run([str(py), str(args.runner), "SACLag", str(args.steps), str(args.steps // 2), "1"],
                          capture_output=True, text=True, cwd=work, env=dict(os.environ, OMP_NUM_THREADS="1"))
    text = done.stdout + done.stderr
    update = re.search(r"update ([\d.]+)s", text)
    total = re.search(r"(\d+) steps in ([\d.]+) s", text)
    if done.returncode != 0 or not (update and total):
        raise SystemExit(f"OmniSafe run failed: {text.strip().splitlines()[-3:]}")
    return {"gradient_steps": float(args.steps - args.warmup), "update_s": float(update.group(1)),
            "env_steps": float(total.group(1)), "total_s": float(total.group(2))}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--omnisafe-venv", type=Path, required=True)
    p.add_argument("--runner", type=Path, default=HERE.parent / "shared" / "peers" / "omnisafe_run.py")
    p.add_argument("--steps", type=int, default=20_000)
    p.add_argument("--warmup", type=int, default=10_000, help="OmniSafe SACLag's start_learning_steps")
    p.add_argument("--hidden", type=int, default=256)
    args = p.parse_args()
    work = Path(tempfile.mkdtemp(prefix="corkit-vs-omnisafe-"))
    results = {"corkit SAC-Lag": run_corkit(args, work), "OmniSafe SACLag": run_omnisafe(args, work)}
    table = Table(title=f"SAC-Lag, {args.hidden}×{args.hidden}, {args.steps} steps ({args.warmup} warm-up), "
                        "1 env, 1 thread")
    for col in ("", "gradient steps", "update s", "gradient steps/s", "env steps/s (whole run)"):
        table.add_column(col, justify="right")
    rate = {}
    for name, r in results.items():
        rate[name] = r["gradient_steps"] / max(r["update_s"], 1e-9)
        table.add_row(name, f"{r['gradient_steps']:.0f}", f"{r['update_s']:.1f}", f"{rate[name]:.1f}",
                      f"{r['env_steps'] / r['total_s']:.1f}")
    Console(width=200).print(table)
    print(f"corkit / OmniSafe gradient steps/s: {rate['corkit SAC-Lag'] / rate['OmniSafe SACLag']:.2f}×")


if __name__ == "__main__":
    main()
