"""``load_policy`` of an off-policy run (what ``corkit eval`` and ``export`` call) rebuilds the
policy without the replay: the same actions as the algorithm restored in full, and memory
that does not grow with the replay the checkpoint carries."""

import dataclasses
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

from corkit import algos
from corkit.training import TrainConfig, load_policy, train
from corkit.training import checkpoint as ckpt

ROOT = Path(__file__).resolve().parents[2]
OFF_POLICY = ["sdac", "offtrc", "sac-lag", "bc-sac", "wcsac"]


def tiny(tmp_path, algo, replay_size=1000, steps=300):
    fields = {f.name for f in dataclasses.fields(algos.get(algo).Config)}
    over = {"n_steps": 100, "hidden_sizes": [16, 16], "warmup_steps": 100, "batch_size": 100,
            "replay_size": replay_size, "value_epochs": 1, "updates_per_step": 0.1}
    cfg = TrainConfig(algo=algo, env_id="toy-cmdp", steps=steps, out=str(tmp_path / algo), num_envs=1,
                      checkpoint_every=1, tensorboard=False, torch_threads=1,
                      algo_overrides={k: v for k, v in over.items() if k in fields})
    if algo == "bc-sac":  # it imitates: a small demonstration dataset
        from corkit.datasets.collect import CollectConfig, collect

        ds = collect(CollectConfig(expert="safe", env_id="toy-cmdp", episodes=2, dataset="demos",
                                   root=tmp_path / "ds", controller="cautious"))
        cfg.bc.dataset, cfg.bc.root, cfg.bc.weight = ds.ref, str(tmp_path / "ds"), 1.0
    return cfg


def _replays(state, found=None):
    """Every ``replay`` entry of a (nested) state dict."""
    found = [] if found is None else found
    if isinstance(state, dict):
        for k, v in state.items():
            if k == "replay" and isinstance(v, dict):
                found.append(v)
            else:
                _replays(v, found)
    return found


@pytest.mark.parametrize("algo", OFF_POLICY)
def test_the_policy_alone_acts_as_the_algorithm_restored_in_full(tmp_path, algo, torch_one_thread):
    run = train(tiny(tmp_path, algo))
    data = ckpt.load(ckpt.list_checkpoints(run)[-1][1])
    assert any(any(k.startswith("data.") for k in r) for r in _replays(data["state"]))  # it has one
    full = algos.get(algo)(2, 1, algos.get(algo).Config(**{
        k: tuple(v) if isinstance(v, list) else v for k, v in data["algo_config"].items()}))
    full.load_state_dict(data["state"])
    policy = load_policy(run)
    assert policy.kind == "algorithm"
    # nothing of the replay came along: no stored transition in what acts
    assert not any(any(k.startswith("data.") for k in r) for r in _replays(policy.modules().state_dict()))
    obs = np.random.default_rng(0).normal(size=(64, 2)).astype(np.float32)
    with torch.no_grad():
        expected = np.clip(np.asarray(full.act(obs, deterministic=True), np.float32).reshape(-1, 1), -1, 1)
    np.testing.assert_array_equal(policy.act(obs, deterministic=True), expected)  # toy box is [−1, 1]


MEASURE = textwrap.dedent("""
    import sys
    import numpy as np
    import torch, torch._dynamo, torch.optim  # torch's one-time imports before the baseline
    from corkit.training import load_policy

    def anon_kb():
        return next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("RssAnon"))

    torch.optim.Adam([torch.zeros(1, requires_grad=True)])
    before = anon_kb()
    policy = load_policy(sys.argv[1])
    policy.act(np.zeros((4, 2), np.float32))
    print(anon_kb() - before)
""")


def test_memory_does_not_grow_with_the_replay(tmp_path):
    run = train(tiny(tmp_path, "sdac", replay_size=1_000_000, steps=200))
    data = ckpt.load(ckpt.list_checkpoints(run)[-1][1])
    replay = data["state"]["replay"]
    for k in [k for k in replay if k.startswith("data.")]:  # a full replay, as after 1 M steps
        replay[k] = torch.ones((replay[k].shape[0], replay["capacity_per_env"], *replay[k].shape[2:]),
                               dtype=replay[k].dtype)
    replay["size"] = replay["capacity_per_env"]
    replay_kb = sum(v.numel() * v.element_size() for k, v in replay.items() if k.startswith("data.")) / 1024
    payload = {k: v for k, v in data.items() if k not in ("format", "version", "digest")}
    big = ckpt.save(tmp_path / "big", 1, payload)
    assert big.stat().st_size > 30e6  # ~38 MB of transitions
    grown_kb = int(subprocess.run([sys.executable, "-c", MEASURE, str(big)], cwd=ROOT, capture_output=True,
                                  text=True, check=True, timeout=300).stdout.split()[-1])
    # the policy alone: a few MB at most; restoring the replay kept all of it (measured: +109 MB
    # of anonymous memory for a 114 MB checkpoint before load_policy left the replay out)
    assert grown_kb < 0.1 * replay_kb, (grown_kb, replay_kb)
