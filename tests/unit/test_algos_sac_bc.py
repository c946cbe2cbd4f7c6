"""BC-SAC: refuses to run without demonstrations, checks them, imitates them, saves/loads exactly."""

import math

import numpy as np
import pytest
import torch

from corkit import algos
from corkit.errors import CorkitError
from test_algos_sac_common import ToyCollector, all_params
from test_algos_sac_lag import TINY
from algo_helpers import through_file

pytestmark = pytest.mark.usefixtures("torch_one_thread")


def make(**over):
    cls = algos.get("bc-sac")
    return cls(2, 1, cls.Config(**{**TINY, **over}))


def demos(n=200, seed=0, action=0.8):
    rng = np.random.default_rng(seed)
    states = np.stack([rng.uniform(-1, 1, n), rng.uniform(0, 1, n)], 1).astype(np.float32)
    return states, np.full((n, 1), action, np.float32)


def run(algo, rollouts, seed=0, cor=False):
    col = ToyCollector(2, seed)
    return [algo.update(col.rollout(algo, 50, cor=cor)) for _ in range(rollouts)], col


def test_registry_knows_bc_sac():
    assert "bc-sac" in algos.names() and algos.get("bc-sac").name == "bc-sac"


def test_update_without_demonstrations_names_the_option():
    torch.manual_seed(0)
    algo = make()
    col = ToyCollector(2)
    with pytest.raises(CorkitError, match="--bc-dataset"):
        algo.update(col.rollout(algo, 50))


@pytest.mark.parametrize("states, actions, weight, match", [
    (np.zeros((5, 3)), np.zeros((5, 1)), 1.0, r"states are shaped \(5, 3\)"),
    (np.zeros((5, 2)), np.zeros((5, 2)), 1.0, r"actions are shaped \(5, 2\)"),
    (np.zeros((5, 2)), np.zeros((4, 1)), 1.0, "as many states as actions"),
    (np.zeros((5, 2)), np.zeros((5, 1)), -1.0, "--bc-weight"),
])
def test_bad_demonstrations_are_refused(states, actions, weight, match):
    with pytest.raises(CorkitError, match=match):
        make().set_demonstrations(states, actions, weight)


@pytest.mark.parametrize("cor", [False, True])
def test_updates_report_the_imitation_term(cor):
    torch.manual_seed(0)
    algo = make()
    algo.set_demonstrations(*demos(), weight=0.5)
    stats, _ = run(algo, 3, cor=cor)
    assert all(math.isfinite(stats[-1][k]) for k in ("bc_term", "actor_loss", "value_loss", "multiplier"))
    assert stats[-1]["bc_term"] < 0  # w·mean log π of a continuous policy at unlikely actions


def test_the_imitation_term_is_w_times_the_mean_log_likelihood_of_the_pairs():
    """200 pairs < bc_batch_size 256: the term's minibatch is every pair, so it must equal
    w · mean log π(a|s) of the squashed Gaussian, computed here with torch.distributions at the
    expert actions clipped to ±(1 − 1e-3) (the imitation module's ε)."""
    from torch.distributions import Normal, TransformedDistribution
    from torch.distributions.transforms import TanhTransform

    torch.manual_seed(0)
    algo = make()
    states, actions = demos(action=0.3)
    actions[::7] = 1.0  # some on the box edge
    algo.set_demonstrations(states, actions, weight=0.5)
    term = float(algo.imitation_term().detach())
    with torch.no_grad():
        mean, log_std = algo.core.actor(torch.as_tensor(states))
        dist = TransformedDistribution(Normal(mean, log_std.exp()), [TanhTransform()])
        a = torch.as_tensor(actions).clamp(-1 + 1e-3, 1 - 1e-3)
        reference = 0.5 * float(dist.log_prob(a).sum(-1).mean())
    assert term == pytest.approx(reference, rel=1e-5)


def test_the_imitation_term_pulls_the_policy_towards_the_demonstrations():
    states, actions = demos(action=0.8)
    obs = torch.as_tensor(states)
    gaps = {}
    for name, weight in (("plain", 0.0), ("bc", 5.0)):
        torch.manual_seed(3)
        algo = make(warmup_steps=0, actor_lr=3e-3, policy_delay=1, updates_per_step=0.5)
        algo.set_demonstrations(states, actions, weight)
        run(algo, 4)
        with torch.no_grad():
            gaps[name] = float((torch.tanh(algo.core.actor(obs)[0]) - 0.8).abs().mean())
    assert gaps["bc"] < 0.5 * gaps["plain"]


def test_seeded_runs_and_a_state_dict_round_trip_are_identical():
    results = []
    for _ in range(2):
        torch.manual_seed(4)
        algo = make()
        algo.set_demonstrations(*demos(n=500), weight=1.0)  # > bc_batch_size: minibatches are drawn
        results.append((run(algo, 3, seed=4), algo))
    (s1, col), a = results[0]
    (s2, _), b_twin = results[1]
    for x, y in zip(s1, s2):
        assert x == pytest.approx(y, nan_ok=True, rel=0, abs=0)
    batch = col.rollout(a, 50)
    torch.manual_seed(123)
    b = make()
    b.load_state_dict(through_file(a.state_dict()))
    b.set_demonstrations(*demos(n=500), weight=1.0)  # the trainer sets them again on resume
    sa, sb = a.update(batch), b.update(batch)
    assert sa == pytest.approx(sb, nan_ok=True, rel=0, abs=0) and math.isfinite(sa["bc_term"])
    pa, pb = all_params(a), all_params(b)
    assert all(torch.equal(pa[k], pb[k]) for k in pa)
