"""``corkit.export``: parity of the ONNX and TorchScript files with ``load_policy(...).act`` for
each kind of policy (on-policy Gaussian, SDAC and SAC-Lag tanh-Gaussian, a CoR run, a task
whose action box is not [−1, 1]), the metadata, and what a failed export leaves behind.

Tiny runs on the toy CMDP, trained once per module."""

import json

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

import corkit
from corkit import envs
from corkit.errors import CorkitError, UnknownIdError
from corkit.export import TOLERANCE, ExportConfig, read_metadata, run_export
from corkit.export import formats
from corkit.export.graph import _squashed_parts
from corkit.hashing import sha256_file
from corkit.training import CorConfig, TrainConfig, load_policy, train
from corkit.training import checkpoint as ckpt
from corkit.training import shaping
from tests.unit.test_trainer import FakeStore

pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.load` is deprecated:DeprecationWarning")

TINY_ON = {"n_steps": 100, "hidden_sizes": [16, 16], "value_epochs": 2}
TINY_SDAC = {"n_steps": 100, "hidden_sizes": [16, 16], "warmup_steps": 200, "batch_size": 200,
             "replay_size": 1000, "value_epochs": 2, "normalize_obs": True}
TINY_SAC = {"n_steps": 100, "hidden_sizes": [16, 16], "batch_size": 32, "warmup_steps": 100,
            "replay_size": 1000, "updates_per_step": 0.1}
RUNS = {  # name: (algo, steps, algo overrides, trained with CoR)
    "ppo-lag": ("ppo-lag", 300, TINY_ON, False),
    "sdac": ("sdac", 400, TINY_SDAC, False),
    "sac-lag": ("sac-lag", 300, TINY_SAC, False),
    "trc-cor": ("trc", 200, TINY_ON, True),
    "trc-state-std": ("trc", 200, {**TINY_ON, "std_head": "state"}, False),  # the checkpoint's meta rebuilds it
}


def _config(root, name):
    algo, steps, over, cor = RUNS[name]
    return TrainConfig(algo=algo, env_id="toy-cmdp", steps=steps, out=str(root / name), num_envs=2,
                       checkpoint_every=1, tensorboard=False, torch_threads=1, algo_overrides=dict(over),
                       cor=CorConfig(enabled=True, store="stores/fake", mode="both") if cor else CorConfig())


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    with pytest.MonkeyPatch.context() as mp:  # CoR from a fake store: CoR(s) = the toy's time feature
        mp.setattr(shaping, "open_store", lambda path: FakeStore())
        return {name: train(_config(root, name)) for name in RUNS}


@pytest.fixture(scope="module")
def toy_obs():
    """Observations the toy visits under random actions, plus rows far outside them."""
    env = envs.make("toy-cmdp", seed=0)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    seen = []
    for _ in range(120):
        seen.append(obs)
        obs, _, term, trunc, _ = env.step(rng.uniform(-1, 1, 1).astype(np.float32))
        if term or trunc:
            obs, _ = env.reset()
    far = rng.normal(0.0, 20.0, (16, 2))
    return np.concatenate([np.asarray(seen), far]).astype(np.float32)


def run_file(path, fmt, obs):
    """The actions of an exported file, loaded the way a deployment loads it."""
    if fmt == "onnx":
        session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        return session.run(["action"], {"obs": obs})[0]
    with torch.no_grad():
        return torch.jit.load(str(path)).eval()(torch.from_numpy(obs)).numpy()


PARITY = [(name, fmt) for name in RUNS for fmt in ("onnx", "torchscript")]


@pytest.mark.parametrize("name,fmt", PARITY)
def test_exported_file_matches_the_corkit_policy(runs, toy_obs, tmp_path, name, fmt):
    out = tmp_path / f"{name}.{fmt}"
    result = run_export(ExportConfig(run=runs[name], format=fmt, out=out))
    assert result.max_abs_diff is not None and result.max_abs_diff < TOLERANCE
    policy = load_policy(runs[name])
    expected = policy.act(toy_obs, deterministic=True)
    got = run_file(out, fmt, toy_obs)
    assert got.dtype == np.float32 and got.shape == expected.shape == (len(toy_obs), 1)
    assert float(np.max(np.abs(got - expected))) < TOLERANCE
    assert np.all(np.abs(got) <= 1.0)  # env actions: clipped to the toy's box
    single = run_file(out, fmt, toy_obs[3:4])  # the batch axis is free
    assert float(np.max(np.abs(single - expected[3:4]))) < TOLERANCE
    assert result.size_bytes == out.stat().st_size and result.sha256 == sha256_file(out)
    assert not list(tmp_path.glob(".*.tmp"))


def test_the_normaliser_is_folded_in_where_there_is_one(runs, tmp_path):
    stages = {name: run_export(ExportConfig(run=runs[name], out=tmp_path / f"{name}.onnx")).stages
              for name in ("ppo-lag", "sdac", "sac-lag")}
    assert stages["ppo-lag"] == {"normalizer": "folded", "head": "mean", "action_map": "clip"}
    assert stages["sdac"] == {"normalizer": "folded", "head": "tanh(mean)", "action_map": "clip"}
    assert stages["sac-lag"] == {"normalizer": "none", "head": "tanh(mean)", "action_map": "clip"}
    # the graph takes raw observations: the normaliser's ops are inside it
    ops = {n.op_type for n in onnx.load(str(tmp_path / "sdac.onnx")).graph.node}
    assert {"Sub", "Div", "Clip", "Tanh", "Gemm"} <= ops


def test_a_task_box_other_than_unit_is_clipped_and_mapped_like_the_trainer(runs, toy_obs, tmp_path):
    """The toy's box is [−1, 1] and tiny policies act near 0. The same Gaussian policy saved
    with an unbounded mean (last layer ×300) for a box [−2, 0.5] must clip its actions to ±1
    and map them onto the box (low + (a + 1)·½·(high − low)) exactly as load_policy does."""
    _, newest = ckpt.list_checkpoints(runs["ppo-lag"])[-1]
    data = ckpt.load(newest)
    data["policy"].update(action_low=torch.tensor([-2.0]), action_high=torch.tensor([0.5]), mean_activation="none")
    weights = data["state"]["nets"]["policy"]
    last = [k for k in weights if k.endswith(".weight")][-1]
    weights[last] = weights[last] * 300.0
    target = tmp_path / "boxed" / "checkpoints" / newest.name
    target.parent.mkdir(parents=True)
    data["digest"] = ckpt.digest(data)  # a deliberately edited checkpoint, re-sealed
    torch.save(data, target)
    expected = load_policy(target).act(toy_obs, deterministic=True)
    assert expected.min() >= -2.0 and expected.max() <= 0.5
    assert np.any((expected == -2.0) | (expected == 0.5)) and np.any((expected > -2.0) & (expected < 0.5))
    for fmt in ("onnx", "torchscript"):
        out = tmp_path / f"boxed.{fmt}"
        result = run_export(ExportConfig(checkpoint=target, format=fmt, out=out))
        assert result.stages["action_map"] == "clip+rescale"
        assert float(np.max(np.abs(run_file(out, fmt, toy_obs) - expected))) < TOLERANCE
        meta = read_metadata(out)
        assert json.loads(meta["action_low"]) == [-2.0] and json.loads(meta["action_high"]) == [0.5]


@pytest.mark.parametrize("fmt", ["onnx", "torchscript"])
def test_metadata_names_the_source_and_the_spaces(runs, tmp_path, fmt):
    out = tmp_path / f"p.{fmt}"
    run_export(ExportConfig(run=runs["trc-cor"], format=fmt, out=out))
    _, newest = ckpt.list_checkpoints(runs["trc-cor"])[-1]
    policy = load_policy(runs["trc-cor"])
    if fmt == "onnx":  # where a deployment reads it: metadata_props
        meta = {p.key: p.value for p in onnx.load(str(out)).metadata_props}
    else:  # the archive's extra file
        extra = {formats.TORCHSCRIPT_META: ""}
        torch.jit.load(str(out), _extra_files=extra)
        meta = json.loads(extra[formats.TORCHSCRIPT_META])
    assert meta == read_metadata(out)
    assert meta["format"] == "corkit-policy" and meta["env_id"] == "toy-cmdp"
    assert (meta["obs_dim"], meta["act_dim"]) == ("2", "1")
    assert json.loads(meta["action_low"]) == [-1.0] and json.loads(meta["action_high"]) == [1.0]
    assert meta["algo"] == "trc" and meta["policy_kind"] == "gaussian"
    assert meta["checkpoint_sha256"] == sha256_file(newest) and meta["checkpoint"] == newest.name
    assert meta["policy_id"] == policy.policy_id and meta["env_steps"] == "200"
    assert meta["corkit_version"] == corkit.__version__


def test_an_older_checkpoint_exports_its_own_weights(runs, toy_obs, tmp_path):
    (_, first), *_, (_, last) = ckpt.list_checkpoints(runs["ppo-lag"])
    out = tmp_path / "first.onnx"
    run_export(ExportConfig(checkpoint=first, out=out))
    assert read_metadata(out)["checkpoint_sha256"] == sha256_file(first) != sha256_file(last)
    got = run_file(out, "onnx", toy_obs)
    assert float(np.max(np.abs(got - load_policy(first).act(toy_obs)))) < TOLERANCE


def test_a_corrupt_checkpoint_is_refused_and_nothing_is_written(runs, tmp_path):
    _, newest = ckpt.list_checkpoints(runs["sdac"])[-1]
    bad = tmp_path / "bad.pt"
    bad.write_bytes(newest.read_bytes()[:2000])  # truncated
    out = tmp_path / "new" / "p.onnx"
    with pytest.raises(CorkitError, match="is corrupt or not a corkit checkpoint"):
        run_export(ExportConfig(checkpoint=bad, out=out))
    assert not out.parent.exists()


def test_a_file_that_does_not_match_is_not_written(runs, tmp_path, monkeypatch):
    """The file is checked before its rename: a mismatch leaves the previous file and no new folder."""
    out = tmp_path / "p.onnx"
    out.write_bytes(b"previous export")
    real = formats.FORMATS["onnx"]["run"]
    monkeypatch.setitem(formats.FORMATS["onnx"], "run", lambda path: (lambda obs: real(path)(obs) + 1e-3))
    with pytest.raises(CorkitError, match=r"differs from .* by up to 0.001 .*p.onnx not written"):
        run_export(ExportConfig(run=runs["sdac"], out=out))
    assert out.read_bytes() == b"previous export" and not list(tmp_path.glob(".*.tmp"))
    with pytest.raises(CorkitError, match="not written"):
        run_export(ExportConfig(run=runs["sdac"], out=tmp_path / "a" / "b" / "p.onnx"))
    assert not (tmp_path / "a").exists()  # the folders it created are gone again


def test_missing_out_folder_is_created(runs, tmp_path):
    out = tmp_path / "deploy" / "jackal" / "p.pt"
    result = run_export(ExportConfig(run=runs["sac-lag"], format="torchscript", out=out))
    assert out.is_file() and result.created_dirs == [tmp_path / "deploy", tmp_path / "deploy" / "jackal"]


def test_bad_input_is_one_clear_error(runs, tmp_path):
    run = runs["ppo-lag"]
    with pytest.raises(UnknownIdError, match="unknown export format 'tflite'; known formats: onnx, torchscript"):
        run_export(ExportConfig(run=run, format="tflite", out=tmp_path / "p"))
    with pytest.raises(CorkitError, match="exactly one of --run"):
        run_export(ExportConfig(out=tmp_path / "p.onnx"))
    with pytest.raises(CorkitError, match="exactly one of --run"):
        run_export(ExportConfig(run=run, checkpoint=run / "checkpoints" / "x.pt", out=tmp_path / "p.onnx"))
    with pytest.raises(CorkitError, match="missing --out"):
        run_export(ExportConfig(run=run))
    with pytest.raises(CorkitError, match="is a folder; give a file path"):
        run_export(ExportConfig(run=run, out=tmp_path))
    with pytest.raises(CorkitError, match="is a file; give a run directory"):
        run_export(ExportConfig(run=ckpt.list_checkpoints(run)[-1][1], out=tmp_path / "p.onnx"))
    with pytest.raises(CorkitError, match="does not exist"):
        run_export(ExportConfig(checkpoint=tmp_path / "nope.pt", out=tmp_path / "p.onnx"))
    with pytest.raises(CorkitError, match="not a policy exported by corkit"):
        out = tmp_path / "plain.onnx"
        onnx.save(onnx.load(str(_plain_onnx(tmp_path))), str(out))
        read_metadata(out)
    with pytest.raises(CorkitError, match="holds neither a Gaussian nor a tanh-Gaussian policy"):
        _squashed_parts(object())


def _plain_onnx(tmp_path):
    path = tmp_path / "plain-src.onnx"
    formats.write_onnx(torch.nn.Linear(2, 1).eval(), path, 2, {})
    return path
