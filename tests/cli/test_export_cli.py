"""``corkit export`` as a user runs it: a short SDAC run on jackal-goal trained and resumed with
``corkit train``, exported to ONNX and TorchScript, the files checked against the corkit policy
on Jackal's own observations, the ONNX file driven by the torch-free example; bad input."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
import torch
from cli_helpers import json_output, one_error_line

from corkit import envs
from corkit.training import checkpoint as ckpt
from corkit.training import load_policy
from corkit.training import metrics as metrics_mod

pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.load` is deprecated:DeprecationWarning")

ROOT = Path(__file__).resolve().parents[2]
JACKAL_SDAC = ["--set", "n_steps=100", "--set", "hidden_sizes=[16, 16]", "--set", "warmup_steps=100",
               "--set", "batch_size=100", "--set", "replay_size=400", "--set", "value_epochs=1",
               "--set", "normalize_obs=true", "--no-tensorboard", "--threads", "1", "--num-envs", "1",
               "--checkpoint-every", "1"]


@pytest.fixture(scope="module")
def jackal_run(tmp_path_factory):
    """200 steps of SDAC on jackal-goal, then ``--resume`` to 300 (one trained update each side)."""
    from typer.testing import CliRunner

    from corkit.cli.main import app

    run = tmp_path_factory.mktemp("jackal") / "runs" / "sdac-jackal"
    runner = CliRunner()
    res = runner.invoke(app, ["train", "--algo", "sdac", "--env", "jackal-goal", "--steps", "200", "--out", str(run),
                              *JACKAL_SDAC])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["train", "--resume", str(run), "--steps", "300"])
    assert res.exit_code == 0, res.output
    return run


def jackal_observations(n=64):
    env = envs.make("jackal-goal", seed=3)
    rng = np.random.default_rng(3)
    obs, _ = env.reset(seed=3)
    seen = []
    for _ in range(n):
        seen.append(obs)
        obs, _, term, trunc, _ = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        if term or trunc:
            obs, _ = env.reset()
    env.close()
    return np.asarray(seen, np.float32)


def test_resume_then_export_and_run_on_jackal(cli, jackal_run, tmp_path):
    rows = metrics_mod.read(jackal_run / "metrics.csv")
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3] and int(rows[-1]["env_steps"]) == 300
    out = tmp_path / "robot" / "jackal.onnx"  # a folder that does not exist yet
    payload = json_output(cli("export", "--run", jackal_run, "--format", "onnx", "--out", out, "--json"))
    assert payload["created_dirs"] == [str(out.parent)] and payload["max_abs_diff"] < 1e-5
    meta = payload["metadata"]
    assert meta["env_id"] == "jackal-goal" and (meta["obs_dim"], meta["act_dim"]) == ("32", "2")
    assert meta["algo"] == "sdac" and meta["env_steps"] == "300" and meta["observation_normalizer"] == "folded"
    assert meta["checkpoint_sha256"] == load_policy(jackal_run).content_hash
    ts = tmp_path / "jackal.pt"
    res = cli("export", "--run", jackal_run, "--format", "torchscript", "--out", ts)
    assert res.exit_code == 0 and "parity with the corkit policy: max |Δ|" in res.output, res.output

    # both files against the corkit policy on observations Jackal's lidar and odometry produce
    obs = jackal_observations()
    expected = load_policy(jackal_run).act(obs, deterministic=True)
    session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    assert float(np.max(np.abs(session.run(["action"], {"obs": obs})[0] - expected))) < 1e-5
    with torch.no_grad():
        scripted = torch.jit.load(str(ts))(torch.from_numpy(obs)).numpy()
    assert float(np.max(np.abs(scripted - expected))) < 1e-5

    # as a robot runs it: onnxruntime only; torch is not in sys.modules when the script ends
    # (-X importtime would not see every import: the Jackal env imports pybullet with stderr closed)
    probe = ("import runpy, sys\n"
             "sys.argv = sys.argv[1:]\n"
             "try:\n    runpy.run_path(sys.argv[0], run_name='__main__')\n"
             "except SystemExit as end:\n    code = end.code\n"
             "print('modules:', 'torch' in sys.modules, 'onnxruntime' in sys.modules, 'pybullet' in sys.modules)\n"
             "sys.exit(code)\n")
    res = subprocess.run([sys.executable, "-c", probe, str(ROOT / "examples" / "run_exported_policy.py"), str(out),
                          "--max-steps", "30"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "on jackal-goal with onnxruntime" in res.stdout and "length 30" in res.stdout
    assert "modules: False True True" in res.stdout  # no torch; onnxruntime and pybullet did run


def test_bad_input_gets_one_line(cli, jackal_run, tmp_path):
    line = one_error_line(cli("export", "--run", jackal_run, "--format", "tflite", "--out", tmp_path / "p"))
    assert "unknown export format 'tflite'; known formats: onnx, torchscript" in line
    _, newest = ckpt.list_checkpoints(jackal_run)[-1]
    bad = tmp_path / "iter-000003.pt"
    bad.write_bytes(newest.read_bytes()[: newest.stat().st_size // 2])  # truncated
    line = one_error_line(cli("export", "--checkpoint", bad, "--out", tmp_path / "p.onnx"))
    assert f"checkpoint '{bad}' is corrupt or not a corkit checkpoint" in line
    assert "exactly one of --run RUN_DIR or --checkpoint FILE" in one_error_line(cli("export", "--out", tmp_path / "p.onnx"))
    assert "missing --out FILE (e.g. --out policy.pt)" in one_error_line(
        cli("export", "--run", jackal_run, "--format", "torchscript"))
    assert "is a folder; give a file path" in one_error_line(cli("export", "--run", jackal_run, "--out", tmp_path))
    (tmp_path / "afile").write_text("x")
    line = one_error_line(cli("export", "--run", jackal_run, "--out", tmp_path / "afile" / "p.onnx"))
    assert "is not a writable folder; choose another --out" in line
    assert "does not exist" in one_error_line(cli("export", "--run", tmp_path / "nope", "--out", tmp_path / "p.onnx"))
    assert not list(tmp_path.glob("*.onnx")) and not list(tmp_path.glob(".*.tmp"))


def test_export_is_listed_with_the_tools(cli):
    res = cli("--help")
    assert res.exit_code == 0 and "export" in res.output
    res = cli("export", "--help")
    assert res.exit_code == 0 and "--format" in res.output and "--checkpoint" in res.output
