"""``examples/run_exported_policy.py``: an exported ONNX policy driven with onnxruntime alone
(torch never imported), and the metadata checks a robot makes before the first step."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import onnx
import pytest

from corkit.export import ExportConfig, run_export
from corkit.training import TrainConfig, train

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "examples" / "run_exported_policy.py"


@pytest.fixture(scope="module")
def toy_onnx(tmp_path_factory):
    root = tmp_path_factory.mktemp("example")
    run = train(TrainConfig(algo="ppo-lag", env_id="toy-cmdp", steps=100, out=str(root / "run"), num_envs=2,
                            checkpoint_every=1, tensorboard=False, torch_threads=1,
                            algo_overrides={"n_steps": 100, "hidden_sizes": [8], "value_epochs": 1}))
    out = root / "toy.onnx"
    run_export(ExportConfig(run=run, format="onnx", out=out))
    return out


@pytest.fixture(scope="module")
def example():
    spec = importlib.util.spec_from_file_location("run_exported_policy", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def script(*args):
    return subprocess.run([sys.executable, "-X", "importtime", str(SCRIPT), *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)


def imported_modules(importtime_stderr: str) -> set[str]:
    """Top-level packages named in ``-X importtime`` lines (``import time: self | cumulative | name``)."""
    names = set()
    for line in importtime_stderr.splitlines():
        if line.startswith("import time:") and line.count("|") == 2:
            names.add(line.rsplit("|", 1)[1].strip().split(".")[0])
    return names


def test_runs_an_episode_with_onnxruntime_and_never_imports_torch(toy_onnx):
    res = script(toy_onnx, "--episodes", "2", "--json")
    assert res.returncode == 0, res.stderr[-2000:]
    modules = imported_modules(res.stderr)
    assert {"onnxruntime", "numpy", "corkit"} <= modules  # the parse works
    assert "torch" not in modules
    payload = json.loads(res.stdout.strip().splitlines()[-1])
    assert payload["env_id"] == "toy-cmdp" and [e["length"] for e in payload["episodes"]] == [50, 50]


def test_a_policy_for_another_task_is_refused_with_one_line(toy_onnx):
    res = script(toy_onnx, "--env", "jackal-goal")
    errors = [ln for ln in res.stderr.splitlines() if not ln.startswith("import time:") and ln.strip()]
    assert res.returncode == 2 and len(errors) == 1 and "Traceback" not in res.stderr, res.stderr[-2000:]
    assert "was trained on 'toy-cmdp', not 'jackal-goal'" in errors[0] and errors[0].startswith("error: ")
    assert "episode" not in res.stdout


def _edited(src, dst, **changes):
    model = onnx.load(str(src))
    for p in model.metadata_props:
        if p.key in changes:
            p.value = changes[p.key]
    onnx.save(model, str(dst))
    return dst


def test_metadata_that_does_not_fit_the_task_is_refused(example, toy_onnx, tmp_path, capsys):
    def refused(*argv):
        assert example.main([str(a) for a in argv]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: ")
        return err[0]

    assert "expects 2-dim observations, but 'jackal-goal' gives (32,)" in refused(
        toy_onnx, "--env", "jackal-goal", "--any-task")
    wide = _edited(toy_onnx, tmp_path / "wide.onnx", obs_dim="3")
    assert "expects 3-dim observations, but 'toy-cmdp' gives (2,)" in refused(wide)
    two = _edited(toy_onnx, tmp_path / "two.onnx", act_dim="2")
    assert "outputs 2-dim actions, but 'toy-cmdp' takes (1,)" in refused(two)
    boxed = _edited(toy_onnx, tmp_path / "boxed.onnx", action_high="[2.0]")
    assert "maps actions onto [[-1.0], [2.0]], but 'toy-cmdp' has bounds [[-1.0], [1.0]]" in refused(boxed)
    foreign = _edited(toy_onnx, tmp_path / "foreign.onnx", format="something-else")
    assert "is not a policy exported by corkit" in refused(foreign)
    cut = tmp_path / "cut.onnx"
    cut.write_bytes(toy_onnx.read_bytes()[:100])
    assert "cannot load" in refused(cut)
    assert "unknown task id 'nope'" in refused(toy_onnx, "--env", "nope")
    # the same file, unedited, runs on its own task
    assert example.main([str(toy_onnx), "--max-steps", "3"]) == 0
