"""Every registered algorithm implements the trainer's contract (corkit.algos.contract)."""

import inspect

import numpy as np
import pytest
import torch

from corkit import algos
from corkit.algos.buffers import Rollout
from corkit.algos.contract import PHASES, Algorithm, Imitating

TINY = {"hidden_sizes": (8, 8), "n_steps": 20, "batch_size": 20, "replay_size": 200, "warmup_steps": 0}


def make(name):
    cls = algos.get(name)
    fields = {f for f in cls.Config.__dataclass_fields__}
    return cls(2, 1, cls.Config(**{k: v for k, v in TINY.items() if k in fields}))


@pytest.mark.parametrize("name", algos.names())
def test_each_algorithm_implements_the_contract(name):
    torch.manual_seed(0)
    cls = algos.get(name)
    algo = make(name)
    assert isinstance(algo, Algorithm) and cls.name == name
    assert isinstance(algo, Imitating) == cls.accepts_demonstrations  # the flag says what the class has
    for method in ("rollout_policy", "update", "take_phase_seconds", "act", "state_dict", "load_state_dict"):
        contract = inspect.signature(getattr(Algorithm, method))
        own = inspect.signature(getattr(cls, method))
        # the trainer passes arguments by position: the same number, defaults where the contract has them
        assert len(own.parameters) == len(contract.parameters), (name, method)
        assert [p.default is p.empty for p in own.parameters.values()] == \
            [p.default is p.empty for p in contract.parameters.values()], (name, method)
    policy = algo.rollout_policy()
    actions, extras = policy(np.zeros((3, 2), np.float32))
    assert np.asarray(actions).shape == (3, 1)
    assert extras is None or all(np.asarray(v).shape[0] == 3 for v in extras.values())
    assert set(algo.take_phase_seconds(0.5)) in (set(), set(PHASES))
    assert all(isinstance(net, torch.nn.Module) for net in algo.nets.values()) and "policy" in algo.nets


def test_phase_times_take_one_route_for_both_families():
    """On- and off-policy updates report their phases through take_phase_seconds, never in the
    update's own stats (the trainer merges the two)."""
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    T, N = 10, 2
    obs = rng.normal(size=(T, N, 2)).astype(np.float32)
    for name in ("trc", "sdac"):
        algo = make(name)
        policy = algo.rollout_policy()
        acts, extras = zip(*(policy(obs[t]) for t in range(T)))
        extras = {k: np.stack([e[k] for e in extras]) for k in extras[0]} if extras[0] else {}
        dones = np.zeros((T, N), bool)
        batch = Rollout(obs, np.stack(acts).astype(np.float32), rng.normal(size=(T, N)), rng.random((T, N)),
                        dones, dones, obs, extras)
        stats = algo.update(batch)
        assert not set(PHASES) & set(stats), name
        phases = algo.take_phase_seconds(10.0)
        assert set(phases) == set(PHASES) and all(v >= 0 for v in phases.values()), name
        assert algo.take_phase_seconds(0.0)["targets_s"] == 0.0  # taken once: the counters start again
