"""The cost-step diagnostic on a tiny toy CPO run: each step lands on the KL it was scaled to."""

from __future__ import annotations

import importlib.util
from pathlib import Path

from corkit.training import TrainConfig, train

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "cost_step_check.py"


def test_steps_are_scaled_to_their_kl_and_evaluated(tmp_path, capsys, torch_one_thread):
    run = tmp_path / "cpo"
    train(TrainConfig(algo="cpo", env_id="toy-cmdp", steps=400, out=str(run), seed=0, num_envs=1,
                      tensorboard=False, algo_overrides={"n_steps": 200, "hidden_sizes": [16, 16], "value_epochs": 3}))
    spec = importlib.util.spec_from_file_location("cost_step_check", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)

    assert module.main([str(run), "--batch", "400", "--num-envs", "2", "--episodes", "4",
                        "--kl", "0", "0.0005", "0.002"]) == 0
    out = capsys.readouterr().out
    assert "cpo at step 400; batch 400 steps" in out
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in out.splitlines()
            if line.startswith("| 0")]
    assert [r[0] for r in rows] == ["0", "0.0005", "0.002"]
    measured_kl = [float(r[1]) for r in rows]
    predicted = [float(r[2]) for r in rows]
    assert measured_kl[0] == 0.0 and predicted[0] == 0.0
    # The step is sized on the quadratic KL model; the exact KL of a small step lies close to it,
    # and the predicted drop grows as sqrt(KL): ×2 from 0.0005 to 0.002.
    for target, kl in zip((0.0005, 0.002), measured_kl[1:]):
        assert abs(kl - target) < 0.25 * target
    assert abs(predicted[2] / predicted[1] - 2.0) < 0.02
    costs = [float(r[3].split("±")[0]) for r in rows]
    assert all(c >= 0 for c in costs)
