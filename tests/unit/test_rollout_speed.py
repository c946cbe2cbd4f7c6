"""Rollout speed-ups change no number: the fast acting path equals ``act`` bit for bit, and a
fixed-seed run's metrics and checkpoints are identical with and without it."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from corkit.algos.base import OnPolicyAlgorithm
from corkit.algos.ppo_lag import PPOLag, PPOLagConfig
from corkit.training import TrainConfig, train
from corkit.training import checkpoint as ckpt
from corkit.training import collector as collector_mod
from corkit.training import metrics as metrics_mod


def _algo(hidden=(32, 32), activation="relu", normalize=True, fitted=True, mean_activation="tanh",
          std_head="parameter"):
    torch.manual_seed(3)
    algo = PPOLag(7, 3, PPOLagConfig(hidden_sizes=hidden, activation=activation, normalize_obs=normalize,
                                     mean_activation=mean_activation, std_head=std_head))
    if std_head == "state":  # a head that has learnt something: the std differs from state to state
        with torch.no_grad():
            algo.policy.log_std_head.weight.normal_(0.0, 0.3)
    if fitted:  # a normaliser with statistics far from the identity, as after some iterations
        algo.normalizer.update(torch.randn(500, 7, dtype=torch.float64) * 4.0 + 2.0)
    return algo


@pytest.mark.parametrize("hidden,activation,normalize,fitted,mean_activation,std_head", [
    ((32, 32), "relu", True, True, "tanh", "parameter"),
    ((64, 64), "tanh", True, True, "none", "parameter"),
    ((16,), "elu", True, False, "tanh", "parameter"),      # normaliser still empty: identity
    ((32, 32), "relu", False, True, "tanh", "parameter"),  # normalisation off
    ((32, 32), "relu", True, True, "tanh", "state"),       # a state-dependent std
    ((16,), "tanh", True, True, "none", "state"),
])
@pytest.mark.parametrize("batch", [1, 4, 9])
def test_rollout_actor_equals_act_bit_for_bit(hidden, activation, normalize, fitted, mean_activation, std_head,
                                              batch):
    algo = _algo(hidden, activation, normalize, fitted, mean_activation, std_head)
    obs = (np.random.default_rng(0).normal(size=(50, batch, 7)) * 30.0).astype(np.float32)  # some clip
    obs[3, 0, 2] = np.nan  # a NaN goes through both paths alike
    torch.manual_seed(11)
    plain = np.stack([algo.act(o) for o in obs])
    actor = algo.rollout_actor()
    torch.manual_seed(11)
    fast = np.stack([actor(o) for o in obs])
    assert fast.dtype == plain.dtype == np.float32
    np.testing.assert_array_equal(fast, plain)  # NaNs in the same places, every other bit equal
    after_fast = torch.randn(1)  # both consumed the same draws of the global generator
    torch.manual_seed(11)
    for o in obs:
        algo.act(o)
    assert torch.equal(torch.randn(1), after_fast)


def test_one_thread_while_acting_on_a_small_batch_then_restored():
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        with collector_mod.acting_threads(4):
            assert torch.get_num_threads() == 1
        assert torch.get_num_threads() == 2
        with collector_mod.acting_threads(collector_mod.ACT_THREADS_MAX_BATCH + 1):
            assert torch.get_num_threads() == 2  # a large batch keeps its threads
        with pytest.raises(RuntimeError):
            with collector_mod.acting_threads(1):
                raise RuntimeError("boom")
        assert torch.get_num_threads() == 2  # restored after an error too
    finally:
        torch.set_num_threads(before)


def _comparable(run_dir):
    rows = metrics_mod.read(run_dir / "metrics.csv")
    return [{k: v for k, v in r.items() if k not in metrics_mod.TIMING_COLUMNS} for r in rows]


def _plain_path(monkeypatch):
    """The reference path: ``algo.act`` per step, the configured thread count throughout and
    gymnasium's own SyncVectorEnv."""
    monkeypatch.setattr(OnPolicyAlgorithm, "rollout_policy", lambda self: (lambda obs: (self.act(obs), None)))
    monkeypatch.setattr(collector_mod, "SameStepVectorEnv", lambda fns, keys: SyncVectorEnv(
        fns, autoreset_mode=AutoresetMode.SAME_STEP))

    def keep_threads(batch):
        import contextlib
        return contextlib.nullcontext()

    monkeypatch.setattr(collector_mod, "acting_threads", keep_threads)


def _config(tmp_path, name, algo, threads):
    over = {"n_steps": 120, "hidden_sizes": [16, 16], "value_epochs": 3}
    return TrainConfig(algo=algo, env_id="toy-cmdp", steps=480, out=str(tmp_path / name), num_envs=3,
                       checkpoint_every=2, tensorboard=False, torch_threads=threads, seed=5,
                       algo_overrides=over)


@pytest.mark.parametrize("algo", ["ppo-lag", "cpo", "trc"])
def test_fast_path_metrics_and_checkpoints_equal_the_plain_path(tmp_path, monkeypatch, algo):
    """A fixed-seed toy-CMDP run: every non-timing metrics.csv column and every checkpoint tensor
    are identical with the rollout actor + one acting thread on the trainer's vector env and
    with plain ``act`` on two threads on gymnasium's SyncVectorEnv."""
    before = torch.get_num_threads()
    try:
        fast = train(_config(tmp_path, "fast", algo, threads=2))
        with monkeypatch.context() as m:
            _plain_path(m)
            plain = train(_config(tmp_path, "plain", algo, threads=2))
    finally:
        torch.set_num_threads(before)
    assert _comparable(fast) == _comparable(plain)
    assert len(_comparable(fast)) == 4
    a, b = ckpt.load(ckpt.list_checkpoints(fast)[-1][1]), ckpt.load(ckpt.list_checkpoints(plain)[-1][1])
    for net, state in a["state"]["nets"].items():
        for key, tensor in state.items():
            assert torch.equal(tensor, b["state"]["nets"][net][key]), (net, key)
