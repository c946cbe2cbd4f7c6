"""Policy, critics and the observation normaliser."""

import numpy as np
import pytest
import torch

from corkit.algos.nets import GaussianPolicy, ObsNormalizer, PolicyChange, ValueNet, gaussian_kl, mlp


def test_normalizer_running_stats_equal_the_stats_of_all_data():
    rng = np.random.default_rng(0)
    batches = [rng.normal(loc=3.0, scale=2.0, size=(n, 4)) for n in (5, 17, 1, 40)]
    norm = ObsNormalizer(4)
    x = torch.tensor([[1.0, 2.0, 3.0, 4.0]])
    assert torch.equal(norm(x), x)  # identity before any data
    for b in batches:
        norm.update(torch.tensor(b))
    data = np.concatenate(batches)
    np.testing.assert_allclose(norm.mean.numpy(), data.mean(0), rtol=1e-12)
    np.testing.assert_allclose(norm.var.numpy(), data.var(0), rtol=1e-10)
    assert float(norm.count) == len(data)
    out = norm(torch.tensor(data, dtype=torch.float32)).numpy()
    np.testing.assert_allclose(out.mean(0), 0.0, atol=1e-5)
    np.testing.assert_allclose(out.std(0), 1.0, atol=1e-4)
    far = norm(torch.full((1, 4), 1e6))
    assert torch.all(far == 10.0)  # clipped


def test_normalizer_state_dict_round_trip_is_exact():
    a = ObsNormalizer(3)
    a.update(torch.randn(50, 3) * 5)
    b = ObsNormalizer(3)
    b.load_state_dict(a.state_dict())
    x = torch.randn(8, 3)
    assert torch.equal(a(x), b(x))
    disabled = ObsNormalizer(3, enabled=False)
    disabled.update(torch.randn(10, 3))
    assert float(disabled.count) == 0 and torch.equal(disabled(x), x)


def test_policy_defaults_log_prob_and_kl():
    torch.manual_seed(0)
    pol = GaussianPolicy(24, 2)  # the navigation default: 2×512 ReLU, log_std −1
    linears = [m for m in pol.mean_net if isinstance(m, torch.nn.Linear)]
    assert [l.out_features for l in linears] == [512, 512, 2]
    assert isinstance(pol.mean_net[1], torch.nn.ReLU)
    obs = torch.randn(6, 24)
    with torch.no_grad():
        mean, std = pol(obs)
    assert torch.allclose(std, torch.full_like(std, np.exp(-1.0)))
    assert mean.abs().max() < 0.5  # small output layer: actions start near 0
    a = torch.randn(6, 2)
    expected = torch.distributions.Normal(mean, std).log_prob(a).sum(-1)
    assert torch.allclose(pol.log_prob(obs, a), expected)
    other_mean, other_std = mean + 0.3, std * 1.5
    ref = torch.distributions.kl_divergence(torch.distributions.Normal(mean, std),
                                            torch.distributions.Normal(other_mean, other_std)).sum(-1).mean()
    assert float(gaussian_kl(mean, std, other_mean, other_std)) == pytest.approx(float(ref), rel=1e-5)
    assert float(gaussian_kl(mean, std, mean, std)) == pytest.approx(0.0, abs=1e-7)


def test_policy_change_ratio_kl_and_entropy_against_torch_distributions():
    torch.manual_seed(0)
    policy = GaussianPolicy(3, 2, (8, 8))
    obs, actions = torch.randn(50, 3), torch.randn(50, 2)
    with torch.no_grad():
        old = torch.distributions.Normal(*policy(obs))
    change = PolicyChange(policy, obs, actions)
    ratio, kl = change()
    assert torch.allclose(ratio.detach(), torch.ones(50)) and float(kl.detach()) == pytest.approx(0.0, abs=1e-7)
    with torch.no_grad():
        for p in policy.parameters():
            p.add_(0.1 * torch.randn_like(p))
    with torch.no_grad():
        new = torch.distributions.Normal(*policy(obs))
    ratio, kl = change()
    ref_ratio = torch.exp(new.log_prob(actions).sum(-1) - old.log_prob(actions).sum(-1))
    ref_kl = torch.distributions.kl_divergence(old, new).sum(-1).mean()
    assert torch.allclose(ratio.detach(), ref_ratio, rtol=1e-5)
    assert float(kl.detach()) == pytest.approx(float(ref_kl), rel=1e-5) and float(kl.detach()) > 1e-4
    assert ratio.requires_grad and kl.requires_grad  # the trust-region step differentiates both
    kl_now, entropy = change.kl_and_entropy()
    assert kl_now == pytest.approx(float(ref_kl), rel=1e-5)
    assert entropy == pytest.approx(float(new.entropy().sum(-1).mean()), rel=1e-6)


def test_value_nets_and_bad_activation():
    v = ValueNet(3, (8, 8))
    s = ValueNet(3, (8, 8), positive=True)
    x = torch.randn(20, 3) * 10
    assert v(x).shape == (20,) and (s(x) > 0).all()
    with pytest.raises(ValueError, match="unknown activation"):
        mlp(3, (4,), 1, activation="swish")


def test_state_dependent_std_head_starts_flat_varies_after_learning_and_keeps_the_vector_default():
    torch.manual_seed(0)
    pol = GaussianPolicy(5, 2, (16, 16), std_head="state", log_std_init=-0.3)
    assert not hasattr(pol, "log_std") and pol.log_std_head.in_features == 16
    obs = torch.randn(200, 5)  # as normalised observations are
    with torch.no_grad():
        mean, std = pol(obs)
        # weights of gain 0.01, bias −0.3: the first policy's std is exp(−0.3) ≈ 0.74 everywhere
        np.testing.assert_allclose(std.numpy(), np.exp(-0.3), rtol=0.05)
        # the mean is the same network's as without the head (the head reads its last hidden layer)
        hidden = pol.mean_net[:-1](obs)
        assert torch.equal(mean, torch.tanh(pol.mean_net[-1](hidden)))
        assert torch.equal(std, torch.exp(pol.log_std_head(hidden).clamp(-20.0, 2.0)))
        pol.log_std_head.weight.normal_(0.0, 0.5)
        assert float(pol(obs)[1].std(0).min()) > 0.05  # now it depends on the state
    plain = GaussianPolicy(5, 2, (16, 16))
    assert "log_std" in dict(plain.named_parameters()) and not hasattr(plain, "log_std_head")
    with pytest.raises(ValueError, match="unknown std_head 'net'; known: parameter, state"):
        GaussianPolicy(5, 2, std_head="net")


def test_trust_region_step_with_a_state_dependent_std_stays_inside_the_kl_ball():
    """TRC's update differentiates the KL through the std head too: after one update on the toy
    CMDP the head has moved and the KL to the old policy is within max_kl (the line search's test)."""
    from corkit.algos.buffers import RolloutBuffer
    from corkit.algos.trc import TRC, TRCConfig
    from corkit.training.collector import Collector

    torch.manual_seed(0)
    algo = TRC(2, 1, TRCConfig(n_steps=200, hidden_sizes=(16, 16), value_epochs=3, cost_limit=0.25,
                               std_head="state", log_std_init=-0.3, max_kl=0.01))
    col = Collector("toy-cmdp", 2, 0)
    buf = RolloutBuffer(100, 2, 2, 1)
    col.collect(algo, buf)
    col.close()
    batch = buf.rollout()
    head_before = algo.policy.log_std_head.weight.detach().clone()
    obs = algo.tensors(batch)["obs"]
    with torch.no_grad():
        old_mean, old_std = algo.policy(obs)
    stats = algo.update(batch)
    with torch.no_grad():
        new_mean, new_std = algo.policy(obs)
    assert not torch.equal(algo.policy.log_std_head.weight, head_before)
    assert float(gaussian_kl(old_mean, old_std, new_mean, new_std)) <= 0.01 * 1.0001
    assert np.isfinite(stats["kl"])
