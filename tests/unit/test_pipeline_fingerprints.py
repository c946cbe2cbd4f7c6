"""Content fingerprints of train / fit / eval outputs: what was computed, not when or how fast."""

from __future__ import annotations

import json

import torch

from corkit.cli.main import command_table
from corkit.pipeline import commands as cmd
from corkit.pipeline.stage import Stage
from corkit.training import TrainConfig, train
from corkit.training import checkpoint as ckpt


def _train(tmp_path, name):
    return train(TrainConfig(algo="ppo-lag", env_id="toy-cmdp", steps=200, out=str(tmp_path / name), seed=3,
                             checkpoint_every=1, tensorboard=False, torch_threads=1,
                             algo_overrides={"n_steps": 100, "hidden_sizes": [8], "value_epochs": 1,
                                             "epochs": 1}))


def test_run_fingerprint_ignores_wall_clock_but_not_content(tmp_path):
    a, b = _train(tmp_path, "a"), _train(tmp_path, "b")
    # the same seeded run twice: the checkpoints' bytes differ (elapsed time), the fingerprint not
    assert cmd._run_hash_files({}, str(a)) != cmd._run_hash_files({}, str(b))
    assert cmd._run_hash({}, str(a)) == cmd._run_hash({}, str(b))
    path = ckpt.list_checkpoints(b)[-1][1]
    payload = torch.load(path, weights_only=True)
    payload["state"]["nets"]["value"]["net.0.bias"][0] += 1e-6  # one number of one network
    torch.save(payload, path)
    assert cmd._run_hash({}, str(a)) != cmd._run_hash({}, str(b))
    assert cmd._run_hash({}, str(tmp_path / "missing")) is None


def test_eval_and_fit_fingerprints_leave_out_timing_and_creation_time(tmp_path):
    e1, e2 = tmp_path / "e1.json", tmp_path / "e2.json"
    e1.write_text(json.dumps({"reward": {"mean": 1.0}, "steps_per_s": 10.0, "content_hash": "aa"}))
    e2.write_text(json.dumps({"content_hash": "bb", "steps_per_s": 99.0, "reward": {"mean": 1.0}}))
    assert cmd._eval_hash({}, str(e1)) == cmd._eval_hash({}, str(e2))
    e2.write_text(json.dumps({"reward": {"mean": 1.5}, "steps_per_s": 10.0}))
    assert cmd._eval_hash({}, str(e1)) != cmd._eval_hash({}, str(e2))
    for name, created in (("s1", "2026-01-01"), ("s2", "2026-02-02")):
        (tmp_path / name).mkdir()
        (tmp_path / name / "manifest.json").write_text(json.dumps({"created": created, "sets": 2}))
        (tmp_path / name / "stats.json").write_text('{"alpha": 3.0}')
    assert cmd._fit_hash({}, str(tmp_path / "s1")) == cmd._fit_hash({}, str(tmp_path / "s2"))
    (tmp_path / "s2" / "stats.json").write_text('{"alpha": 2.0}')
    assert cmd._fit_hash({}, str(tmp_path / "s1")) != cmd._fit_hash({}, str(tmp_path / "s2"))


def test_a_stage_recorded_with_the_earlier_fingerprint_stays_cached(tmp_path):
    run = _train(tmp_path, "r")
    table = command_table()
    stage = Stage("agent", "train", {"out": str(run)})
    old = {"output": str(run), "fingerprint": cmd._run_hash_files({}, str(run))}
    new = {"output": str(run), "fingerprint": cmd._run_hash({}, str(run))}
    assert table.still_valid(stage, stage.options, old) and table.still_valid(stage, stage.options, new)
    assert not table.still_valid(stage, stage.options, {"output": str(run), "fingerprint": "0" * 64})
