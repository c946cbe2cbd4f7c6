"""``corkit train --device``: one line where CUDA is absent (nothing written), the recorded device."""

import tomllib

import torch

from cli_helpers import one_error_line

TINY = ["--set", "n_steps=100", "--set", "hidden_sizes=[8, 8]", "--set", "value_epochs=2",
        "--no-tensorboard", "--threads", "1", "--num-envs", "2"]


def test_device_cuda_without_cuda_is_one_line_and_writes_nothing(cli, tmp_path, monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    out = tmp_path / "run"
    line = one_error_line(cli("train", "--algo", "sdac", "--env", "toy-cmdp", "--steps", "200", "--out", out,
                              "--device", "cuda", *TINY))
    assert "--device cuda: CUDA is not available here" in line and "--device cpu" in line
    assert not out.exists()
    line = one_error_line(cli("train", "--algo", "trpo", "--env", "toy-cmdp", "--steps", "200", "--out", out,
                              "--device", "gpu", *TINY))
    assert "unknown --device 'gpu'; known: cpu, cuda, auto" in line and not out.exists()


def test_device_is_recorded_kept_on_resume_and_a_resume_can_move_it(cli, tmp_path, monkeypatch):
    out = tmp_path / "run"
    res = cli("train", "--algo", "trpo", "--env", "toy-cmdp", "--steps", "200", "--out", out, "--device", "auto", *TINY)
    assert res.exit_code == 0, res.output
    device = lambda: tomllib.loads((out / "config.toml").read_text())["run"]["device"]  # noqa: E731
    assert device() == "auto"
    assert cli("train", "--resume", out, "--steps", "300").exit_code == 0
    assert device() == "auto"
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    line = one_error_line(cli("train", "--resume", out, "--steps", "400", "--device", "cuda"))
    assert "--device cuda: CUDA is not available here" in line and device() == "auto"  # refused: unchanged
    assert cli("train", "--resume", out, "--steps", "400", "--device", "cpu").exit_code == 0
    assert device() == "cpu"
