"""The log-likelihood imitation term: tanh-corrected log π(a|s), clipping, validation, minibatches."""

import math

import numpy as np
import pytest
import torch
from torch.distributions import Normal, TransformedDistribution
from torch.distributions.transforms import TanhTransform

from corkit.algos import imitation
from corkit.algos.squashed import TanhGaussianPolicy
from corkit.errors import CorkitError

pytestmark = pytest.mark.usefixtures("torch_one_thread")


def test_log_likelihood_is_the_squashed_gaussians_log_density():
    torch.manual_seed(0)
    mean, log_std = torch.randn(50, 3), torch.randn(50, 3) * 0.5
    actions = torch.tanh(mean + log_std.exp() * torch.randn(50, 3)).clamp(-0.99, 0.99)
    dist = TransformedDistribution(Normal(mean, log_std.exp()), TanhTransform())
    expected = dist.log_prob(actions).sum(-1).mean()
    assert float(imitation.log_likelihood(mean, log_std, actions)) == pytest.approx(float(expected), rel=1e-5)


def test_actions_on_the_box_edge_are_clipped_to_a_finite_log_likelihood():
    mean, log_std = torch.zeros(2, 1), torch.zeros(2, 1)
    edge = imitation.log_likelihood(mean, log_std, torch.tensor([[1.0], [-1.0]]))
    inside = imitation.log_likelihood(mean, log_std, torch.tensor([[1 - 1e-3], [-(1 - 1e-3)]]))
    assert math.isfinite(float(edge)) and float(edge) == pytest.approx(float(inside))
    assert float(imitation.unsquash(torch.tensor(1.0))) == pytest.approx(math.atanh(1 - 1e-3), rel=1e-5)
    # the stable log-det equals the direct formula where the latter is accurate
    u = torch.linspace(-3, 3, 13, dtype=torch.float64)[:, None]
    torch.testing.assert_close(imitation.squash_log_det(u), torch.log(1 - torch.tanh(u) ** 2).sum(-1))


def test_maximising_it_moves_a_policy_to_the_expert_actions():
    torch.manual_seed(1)
    policy = TanhGaussianPolicy(2, 1, (16,), log_std_init=0.0)
    states = torch.randn(64, 2)
    actions = torch.full((64, 1), 0.8)
    opt = torch.optim.Adam(policy.parameters(), lr=0.01)
    for _ in range(300):
        opt.zero_grad()
        (-imitation.log_likelihood(*policy(states), actions)).backward()
        opt.step()
    with torch.no_grad():
        np.testing.assert_allclose(torch.tanh(policy(states)[0]).numpy(), 0.8, atol=0.05)


def test_demonstrations_validate_their_input():
    ok = np.zeros((5, 3), np.float32), np.zeros((5, 2), np.float32)
    with pytest.raises(CorkitError, match=r"needs \(N, 4\)"):
        imitation.Demonstrations(ok[0], ok[1], 1.0, obs_dim=4, act_dim=2)
    with pytest.raises(CorkitError, match=r"needs \(N, 1\)"):
        imitation.Demonstrations(ok[0], ok[1], 1.0, obs_dim=3, act_dim=1)
    with pytest.raises(CorkitError, match="as many states as actions"):
        imitation.Demonstrations(ok[0], ok[1][:4], 1.0, 3, 2)
    bad = ok[0].copy()
    bad[2, 1] = np.nan
    with pytest.raises(CorkitError, match="NaN"):
        imitation.Demonstrations(bad, ok[1], 1.0, 3, 2)
    with pytest.raises(CorkitError, match="bc-weight"):
        imitation.Demonstrations(ok[0], ok[1], -0.1, 3, 2)


def test_minibatches_are_reproducible_and_use_every_pair_when_small():
    states = np.arange(20, dtype=np.float32).reshape(10, 2)
    demos = imitation.Demonstrations(states, np.full((10, 1), 2.0), 0.5, 2, 1)
    assert float(demos.actions.max()) == 1.0  # actions are kept inside the box
    s, a = demos.minibatch(50)
    assert torch.equal(s, demos.states) and torch.equal(a, demos.actions)
    s1, _ = demos.minibatch(4, torch.Generator().manual_seed(3))
    s2, _ = demos.minibatch(4, torch.Generator().manual_seed(3))
    assert s1.shape == (4, 2) and torch.equal(s1, s2)
