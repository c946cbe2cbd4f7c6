"""OffTRC on the toy CMDP: the shrunk trust region, surrogates at θ_old, updates with and without
demonstrations, determinism, exact resume, NaN handling."""

import math

import numpy as np
import pytest
import torch

from corkit import algos
from corkit.algos.offtrc import OffTRC, OffTRCConfig, shrunk_max_kl
from corkit.errors import CorkitError
from test_algos_sdac import ToyCollector, params
from algo_helpers import through_file

pytestmark = pytest.mark.usefixtures("torch_one_thread")

TINY = dict(n_steps=100, batch_size=300, replay_size=1000, hidden_sizes=(16, 16), value_epochs=3, cost_limit=0.25)


def make(**over):
    return OffTRC(2, 1, OffTRCConfig(**{**TINY, **over}))


def run(algo, collector, updates, per_env=50):
    """``updates`` updates on fresh rollouts; each one's stats with its phase times, as the trainer merges them."""
    return [{**algo.update(collector.collect(algo, per_env)), **algo.take_phase_seconds(0.0)} for _ in range(updates)]


def test_registry_and_reference_defaults():
    assert algos.get("offtrc") is OffTRC
    c = OffTRCConfig()
    assert (c.n_steps, c.batch_size, c.replay_size, c.warmup_steps) == (1000, 10_000, 100_000, 0)
    assert (c.risk, c.trace_clip, c.value_epochs, c.max_kl, c.hidden_sizes) == (0.25, 1.0, 20, 0.001, (512, 512))
    with pytest.raises(CorkitError, match="risk"):
        OffTRCConfig(risk=1.01)
    with pytest.raises(CorkitError, match="trace_clip"):
        OffTRCConfig(trace_clip=-1.0)


@pytest.mark.parametrize("k", [0.0, 1e-5, 1e-3, 0.02, 5.0])
def test_the_trust_region_shrinks_with_the_behaviour_kl(k):
    delta = 0.001
    eps = shrunk_max_kl(delta, k)
    assert 0 < eps <= delta
    assert eps + math.sqrt(k * eps) == pytest.approx(delta, rel=1e-9)  # the largest ε with ε + √(Kε) ≤ δ
    assert shrunk_max_kl(delta, k * 2 + 1e-6) < eps or k == 0.0 and shrunk_max_kl(delta, 0.0) == delta


def test_explore_stores_the_behaviour_gaussian():
    torch.manual_seed(0)
    algo = make()
    a, ex = algo.explore(np.zeros((3, 2), np.float32))
    assert set(ex) == {"u", "logp", "mean", "log_std"} and ex["mean"].shape == (3, 1)
    with torch.no_grad():
        mean, log_std = algo.policy(torch.zeros(3, 2))
    np.testing.assert_allclose(ex["mean"], mean.numpy(), rtol=1e-6)
    np.testing.assert_allclose(ex["log_std"], log_std.numpy(), rtol=1e-6)
    assert math.exp(float(log_std[0, 0])) == pytest.approx(math.exp(-0.3), rel=0.05)


@pytest.mark.parametrize("with_bc", [False, True])
def test_updates_run_on_the_toy_cmdp_within_the_shrunk_trust_region(with_bc):
    torch.manual_seed(0)
    algo, col = make(), ToyCollector()
    if with_bc:
        algo.set_demonstrations(np.random.default_rng(0).uniform(-1, 1, (400, 2)), np.full((400, 1), -0.6), 1.0)
    before = params(algo)
    stats = run(algo, col, 4)
    for s in stats:
        for k in ("kl", "entropy", "value_loss", "cost_value_loss", "cost_std_loss", "cost_estimate",
                  "cost_surrogate", "kl_behaviour", "targets_s", "critics_s", "policy_s"):
            assert math.isfinite(s[k]), k
        assert s["warmup"] == 0.0 and s["max_kl_effective"] <= algo.config.max_kl
        assert s["kl"] <= s["max_kl_effective"] * (1 + 1e-4)
        # at θ_old the ratio is 1 and the advantages are centred: the surrogate is mean + σ·std
        assert s["cost_surrogate"] == pytest.approx(s["cost_estimate"] + algo.sigma_unit * s["cost_std_estimate"],
                                                    rel=1e-4)
        assert math.isfinite(s["bc_log_likelihood"]) == with_bc
    assert stats[0]["kl_behaviour"] == pytest.approx(0.0, abs=1e-9)  # the first batch is on-policy
    assert stats[-1]["kl_behaviour"] > 0.0
    after = params(algo)
    assert not torch.equal(before["policy.net.0.weight"], after["policy.net.0.weight"])
    assert not torch.equal(before["cost_std.net.0.weight"], after["cost_std.net.0.weight"])


def test_seeded_runs_are_identical_and_resume_is_exact():
    def one():
        torch.manual_seed(4)
        algo, col = make(), ToyCollector(seed=2)
        return algo, col, run(algo, col, 3)

    (a, col, s1), (_, _, s2) = one(), one()
    strip = lambda s: {k: v for k, v in s.items() if not k.endswith("_s")}  # noqa: E731
    for x, y in zip(s1, s2):
        assert strip(x) == pytest.approx(strip(y), nan_ok=True)
    rollout = col.collect(a, 50)
    torch.manual_seed(123)
    b = make()
    b.load_state_dict(through_file(a.state_dict()))
    assert strip(a.update(rollout)) == strip(b.update(rollout))
    pa, pb = params(a), params(b)
    assert all(torch.equal(pa[k], pb[k]) for k in pa)
    with pytest.raises(CorkitError, match="per env"):
        make(replay_size=3000).load_state_dict(a.state_dict())


def test_nan_in_a_critic_loss_stops_with_a_clear_error():
    torch.manual_seed(0)
    algo, col = make(), ToyCollector()
    with torch.no_grad():
        algo.cost_value.net[0].weight[0, 0] = math.inf
    # an inf cost critic reaches the policy step's dual (through the cost advantages) before its
    # own refit: either check stops training with one line
    with pytest.raises(CorkitError, match="NaN/inf in the|non-finite trust-region quantities"):
        algo.update(col.collect(algo, 50))
