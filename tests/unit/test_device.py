"""--device: where every algorithm's networks, optimisers and replay live, how the trainer
records and resolves it, and checkpoints of CPU tensors whatever the device.

There is no GPU here: the networks are built on torch's ``meta`` device (shapes without data),
which shows that nothing an algorithm keeps stays behind on the CPU."""

import numpy as np
import pytest
import torch

from corkit import algos
from corkit.algos.buffers import Rollout
from corkit.errors import CorkitError
from corkit.training import TrainConfig, resume, train
from corkit.training import checkpoint as ckpt
from corkit.training.config import resolve_device

pytestmark = pytest.mark.usefixtures("torch_one_thread")

TINY = {"hidden_sizes": (8, 8), "n_steps": 20, "batch_size": 20, "replay_size": 200, "warmup_steps": 0}


def make(name, device):
    cls = algos.get(name)
    fields = set(cls.Config.__dataclass_fields__)
    return cls(2, 1, cls.Config(**{k: v for k, v in TINY.items() if k in fields}), device=device)


def rollout(algo, T=10, N=2):
    rng = np.random.default_rng(0)
    extras = {k: np.zeros((T, N, *(1 if d == -1 else d for d in shape)), np.float32)
              for k, shape in getattr(algo, "EXTRAS", {}).items()}
    obs = rng.normal(size=(T, N, 2)).astype(np.float32)
    dones = np.zeros((T, N), bool)
    return Rollout(obs, rng.uniform(-1, 1, (T, N, 1)).astype(np.float32), rng.normal(size=(T, N)),
                   rng.random((T, N)), dones, dones, obs, extras)


@pytest.mark.parametrize("name", algos.names())
def test_every_algorithm_keeps_its_networks_and_replay_on_the_device(name):
    torch.manual_seed(0)
    algo = make(name, "meta")
    tensors = {f"{n}.{k}": t for n, m in algo.nets.items() for k, t in [*m.named_parameters(), *m.named_buffers()]}
    assert tensors and all(t.device.type == "meta" for t in tensors.values()), \
        [k for k, t in tensors.items() if t.device.type != "meta"]
    core = getattr(algo, "core", None)
    if core is not None and hasattr(core, "experience"):  # the off-policy family: its replay too
        core.experience.add(rollout(algo))
        assert {t.device.type for t in core.experience.replay._data.values()} == {"meta"}
        if hasattr(core, "temperature"):
            assert core.temperature.log_alpha.device.type == "meta"
    # the same weights as on the CPU: built there from the run's seed, then moved
    torch.manual_seed(0)
    cpu = make(name, "cpu")
    for n, m in cpu.nets.items():
        for k, p in m.named_parameters():
            assert p.shape == tensors[f"{n}.{k}"].shape


@pytest.mark.parametrize("name", algos.names())
def test_on_the_cpu_device_the_rollout_policy_acts_with_the_live_networks(name):
    """(Elsewhere it acts with CPU copies made per rollout.) Device 'cpu' is the old path."""
    torch.manual_seed(1)
    a = make(name, "cpu")
    torch.manual_seed(1)
    b = make(name, torch.device("cpu"))
    obs = np.random.default_rng(2).normal(size=(4, 2)).astype(np.float32)
    torch.manual_seed(3)
    xa = a.rollout_policy()(obs)
    torch.manual_seed(3)
    xb = b.rollout_policy()(obs)
    np.testing.assert_array_equal(xa[0], xb[0])


def test_resolve_device_in_one_line(monkeypatch):
    assert resolve_device("cpu") == torch.device("cpu")
    with pytest.raises(CorkitError, match="unknown --device 'gpu'; known: cpu, cuda, auto"):
        resolve_device("gpu")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto") == torch.device("cpu")
    with pytest.raises(CorkitError, match="--device cuda: CUDA is not available here") as err:
        resolve_device("cuda")
    assert "\n" not in str(err.value) and "--device cpu" in str(err.value)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert resolve_device("auto") == resolve_device("cuda") == torch.device("cuda")


class OnAnotherDevice(torch.Tensor):
    """A tensor that says it lives on a GPU (what a CUDA run's state holds), CPU data underneath."""

    @property
    def device(self):
        return torch.device("cuda", 0)

    def cpu(self, *args, **kwargs):
        return self.as_subclass(torch.Tensor).clone()


def test_checkpoints_hold_cpu_tensors_whatever_the_device(tmp_path):
    w = torch.randn(3, 2).as_subclass(OnAnotherDevice)
    payload = {"state": {"nets": {"policy": {"w": w}}, "list": [w, 1.5], "tuple": (w,)}, "n": 3}
    path = ckpt.save(tmp_path, 1, payload)
    loaded = ckpt.load(path)  # torch.load(weights_only=True) refuses anything but plain tensors
    for t in (loaded["state"]["nets"]["policy"]["w"], loaded["state"]["list"][0], loaded["state"]["tuple"][0]):
        assert type(t) is torch.Tensor and t.device.type == "cpu" and torch.equal(t, w.cpu())
    assert loaded["state"]["list"][1] == 1.5 and loaded["n"] == 3


def run_config(tmp_path, device, algo="sdac"):
    return TrainConfig(algo=algo, env_id="toy-cmdp", steps=400, out=str(tmp_path / "run"), seed=1, num_envs=2,
                       tensorboard=False, torch_threads=1, checkpoint_every=1, device=device,
                       algo_overrides={"hidden_sizes": [8, 8], "n_steps": 100, "batch_size": 200, "replay_size": 1000,
                                       "warmup_steps": 200, "value_epochs": 2, "n_quantiles": 5,
                                       "n_target_quantiles": 10})


def test_the_run_records_its_device_and_resume_keeps_or_moves_it(tmp_path):
    import tomllib

    run = train(run_config(tmp_path, "auto"))  # no GPU here: auto trains on the CPU
    read = lambda: tomllib.loads((run / "config.toml").read_text())["run"]["device"]  # noqa: E731
    assert read() == "auto"
    resume(run, steps=600)
    assert read() == "auto"
    resume(run, steps=800, device="cpu")
    assert read() == "cpu"
    assert len(ckpt.list_checkpoints(run)) >= 1
    # a config.toml written before --device ran on the CPU
    text = (run / "config.toml").read_text().replace('device = "cpu"\n', "")
    (run / "config.toml").write_text(text)
    assert TrainConfig.from_toml(run / "config.toml").device == "cpu"


def test_cuda_without_cuda_is_one_line_before_anything_is_written(tmp_path, monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(CorkitError, match="--device cuda: CUDA is not available here"):
        train(run_config(tmp_path, "cuda"))
    assert not (tmp_path / "run").exists()
