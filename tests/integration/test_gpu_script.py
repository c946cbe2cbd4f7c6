"""pipelines/gpu/sdac_paper_scale.sh, dry run on the CPU: tiny networks and budget, every stage.

The script is for a GPU machine (paper-scale 2×512 SDAC ± CoR within 10 minutes); here it runs
with --device cpu, 16-unit networks and a 45-second training budget, which stops the runs
long before their --steps (the budget path the GPU run relies on). The budget counts from the
process start, imports included: at 20 s, on a 2-core machine with two trainings beside it, a run
was killed before it wrote its config.toml."""

import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[2] / "pipelines" / "gpu" / "sdac_paper_scale.sh"


def test_the_gpu_script_runs_end_to_end_on_the_cpu_and_stops_at_its_budget(tmp_path):
    out = tmp_path / "gpu"
    env = {**os.environ, "OUT": str(out), "DEVICE": "cpu", "SEEDS": "0", "STEPS": "100000", "BUDGET_S": "45",
           "EPISODES": "2", "EVAL_EPISODES": "1", "CKPT_EVERY": "1", "CORKIT": f"{sys.executable} -m corkit.cli.main",
           "SET": "hidden_sizes=[16,16] n_steps=200 batch_size=400 replay_size=2000 warmup_steps=200 value_epochs=2"}
    res = subprocess.run(["bash", str(SCRIPT)], env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout + res.stderr
    reached = dict(re.findall(r"(sdac-cor-(?:on|off)-s0): (\d+) env steps", res.stdout))
    assert set(reached) == {"sdac-cor-off-s0", "sdac-cor-on-s0"}
    for name, steps in reached.items():
        run = out / "runs" / name
        cfg = tomllib.loads((run / "config.toml").read_text())
        assert cfg["run"]["device"] == "cpu" and cfg["algo"]["hidden_sizes"] == [16, 16]  # SET after the 512s
        assert cfg["cor"]["enabled"] == name.startswith("sdac-cor-on")
        assert 200 < int(steps) < 100_000  # past the warm-up, stopped by the budget
        assert (run / "eval.json").is_file() and list((run / "checkpoints").glob("iter-*.pt"))
    report = (out / "report" / "report.md").read_text()
    assert "| SDAC |" in report and "| SDAC+CoR |" in report
