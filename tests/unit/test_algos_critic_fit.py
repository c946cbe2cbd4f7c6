"""The critic fit's three regimes (whole batch, random subsets, minibatch passes), stacked and one by one, the Fisher
subsample of the trust-region step, and resuming runs written before those defaults changed."""

import copy
import tomllib

import numpy as np
import pytest
import torch

from corkit import algos
from corkit.algos import critics, trust_region as tr
from corkit.algos.nets import GaussianPolicy, PolicyChange, ValueNet, gaussian_kl
from corkit.errors import CorkitError
from corkit.training import TrainConfig, train
from corkit.training.config import algo_config
from tests.unit.test_trainer import tiny

pytestmark = pytest.mark.usefixtures("torch_one_thread")


def _problem(n=300, seed=0, **over):
    torch.manual_seed(seed)
    cls = algos.get("ppo-lag")
    algo = cls(3, 1, cls.Config(**{"hidden_sizes": (8,), "value_epochs": 6, "max_grad_norm": 0.0, **over}))
    obs = torch.randn(n, 3)
    targets = (obs[:, 0] * 2 + obs[:, 1] ** 2).numpy()
    return algo, obs, targets


def _one_by_one(net, opt, obs, y, steps, sample=0, minibatch=0, max_grad_norm=0.0):
    """Brute force: the fit of one critic written out, Adam step by Adam step (the code before
    critics were stacked); returns the loss on the whole batch before fitting."""
    n = obs.shape[0]
    with torch.no_grad():
        first = float(0.5 * ((net(obs) - y) ** 2).mean())
    for _ in range(steps):
        if 0 < minibatch < n:
            order = torch.randperm(n)
            batches = [order[s:s + minibatch] for s in range(0, n, minibatch)]
        elif 0 < sample < n and minibatch <= 0:
            batches = [torch.randperm(n)[:sample]]
        else:
            batches = [torch.arange(n)]
        for idx in batches:
            loss = 0.5 * ((net(obs[idx]) - y[idx]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            if max_grad_norm > 0:
                torch.nn.utils.clip_grad_norm_(net.parameters(), max_grad_norm)
            opt.step()
    return first


def _critics(hidden_per_critic, obs_dim=5, lr=3e-3, seed=0):
    torch.manual_seed(seed)
    nets = [ValueNet(obs_dim, hidden, positive=(i == 2)) for i, hidden in enumerate(hidden_per_critic)]
    return [(net, torch.optim.Adam(net.parameters(), lr=lr)) for net in nets]


def _assert_same(fitted, reference, exact=True):
    """Weights and Adam states (moments, step counts) equal, bit for bit or up to rounding."""
    same = (lambda a, b: torch.equal(a, b)) if exact else (
        lambda a, b: torch.allclose(a, b, rtol=1e-4, atol=1e-6))
    for (net, opt), (ref_net, ref_opt) in zip(fitted, reference):
        for a, b in zip(net.parameters(), ref_net.parameters()):
            assert same(a.detach(), b.detach())
        got, want = opt.state_dict()["state"], ref_opt.state_dict()["state"]
        assert got.keys() == want.keys()
        for key in want:
            assert got[key].keys() == want[key].keys()
            assert torch.equal(got[key]["step"], want[key]["step"])
            for name in want[key]:
                assert same(got[key][name], want[key][name]), (key, name)


REGIMES = [dict(), dict(sample=50), dict(minibatch=128), dict(sample=50, max_grad_norm=0.05)]


def _fit_both_ways(hidden, regime, stack):
    """Three critics (the third a softplus one) fitted by fit_critics and by brute force, twice
    in a row (carried-over Adam state); checks the losses and the random stream left behind."""
    obs = torch.randn(300, 5)
    ys = [obs[:, 0] * 2, obs[:, 1] ** 2 - 1, obs[:, 2].abs() + 0.5]
    fitted, reference = _critics([hidden] * 3), _critics([hidden] * 3)
    assert critics._stackable(fitted)
    fit = critics.CriticFit(steps=4, stack=stack, **regime)
    for round_ in range(2):
        torch.manual_seed(11 + round_)
        got = critics.fit_critics(fitted, obs, ys, fit)
        after = torch.rand(1)
        torch.manual_seed(11 + round_)
        want = [_one_by_one(net, opt, obs, y, 4, **regime) for (net, opt), y in zip(reference, ys)]
        if round_ == 0:
            assert got == want
        else:
            assert got == pytest.approx(want, rel=1e-5)
        assert torch.equal(after, torch.rand(1))  # the same draws, in the same order
    return fitted, reference


@pytest.mark.parametrize("hidden", [(8, 8), (7,)])
@pytest.mark.parametrize("regime", REGIMES)
def test_one_by_one_fits_are_the_brute_force_fits_bit_for_bit(hidden, regime):
    _assert_same(*_fit_both_ways(hidden, regime, stack=False))


@pytest.mark.parametrize("hidden", [(8, 8), (64, 64), (7,)])
@pytest.mark.parametrize("regime", REGIMES)
def test_stacked_fits_are_the_one_by_one_fits_up_to_rounding(hidden, regime):
    _assert_same(*_fit_both_ways(hidden, regime, stack=True), exact=False)


def test_critics_that_cannot_be_stacked_are_fitted_one_by_one():
    obs = torch.randn(200, 5)
    ys = [obs[:, 0], obs[:, 1], obs[:, 2].abs()]
    mixed, reference = _critics([(8,), (6, 6), (8,)]), _critics([(8,), (6, 6), (8,)])
    assert not critics._stackable(mixed)
    torch.manual_seed(2)
    got = critics.fit_critics(mixed, obs, ys, critics.CriticFit(steps=3, sample=40, stack=True))
    torch.manual_seed(2)
    want = [_one_by_one(net, opt, obs, y, 3, sample=40) for (net, opt), y in zip(reference, ys)]
    assert got == want
    _assert_same(mixed, reference)
    lagging = _critics([(8,), (8,)])
    assert critics._stackable(lagging)
    critics.fit_critics(lagging[:1], obs, ys[:1], critics.CriticFit(steps=1))
    assert not critics._stackable(lagging)  # other Adam step counts: one Adam cannot step both


def test_a_sample_at_least_the_batch_is_the_full_batch_fit_bit_for_bit():
    runs = []
    for sample in (0, 300, 5000):
        algo, obs, targets = _problem(value_sample=sample)
        torch.manual_seed(7)
        first = algo.fit_critics(obs, {"value": targets})["value"]
        runs.append((first, _params(algo.nets["value"]), torch.rand(1)))  # the rand: no draws consumed
    reference, obs, targets = _problem()
    first = _one_by_one(reference.nets["value"], reference.optimizers["value"], obs, torch.as_tensor(targets), 6)
    for got_first, params, after in runs:
        assert got_first == first and float(after) == float(runs[0][2])
        for a, b in zip(params, _params(reference.nets["value"])):
            assert torch.equal(a, b)


def _params(net):
    return [p.detach().clone() for p in net.parameters()]


def test_an_algorithms_critic_fit_follows_its_config():
    """value_sample, value_minibatch (taking precedence), value_epochs and max_grad_norm reach the
    fit: each configuration equals the brute-force fit of the same settings."""
    for over, regime in [(dict(value_sample=50), dict(sample=50)),
                         (dict(value_sample=64, value_minibatch=128), dict(minibatch=128)),
                         (dict(max_grad_norm=0.1), dict(max_grad_norm=0.1))]:
        algo, obs, targets = _problem(**over)
        reference, _, _ = _problem(**over)
        torch.manual_seed(3)
        got = algo.fit_critics(obs, {"value": targets, "cost_value": -targets})
        torch.manual_seed(3)
        want = [_one_by_one(reference.nets[k], reference.optimizers[k], obs, torch.as_tensor(y), 6, **regime)
                for k, y in (("value", targets), ("cost_value", -targets))]
        assert [got["value"], got["cost_value"]] == want
        for k in ("value", "cost_value"):
            for a, b in zip(_params(algo.nets[k]), _params(reference.nets[k])):
                assert torch.equal(a, b)


def test_sampled_fit_lowers_the_whole_batch_loss():
    algo, obs, targets = _problem(value_sample=64, value_epochs=200, critic_lr=1e-2)
    first = algo.fit_critics(obs, {"value": targets})["value"]
    after = algo.fit_critics(obs, {"value": targets}, epochs=0)["value"]
    assert after < 0.5 * first


def test_kl_every_is_the_kl_of_every_kth_state():
    torch.manual_seed(0)
    policy = GaussianPolicy(2, 2, (5,))
    obs, actions = torch.randn(23, 2), torch.randn(23, 2)
    change = PolicyChange(policy, obs, actions)
    with torch.no_grad():
        old_mean, old_std = policy(obs)
        for p in policy.parameters():
            p.add_(0.1 * torch.randn_like(p))
        assert float(change.kl_every(1)) == float(change()[1])
        sub = float(change.kl_every(5))
        assert sub == pytest.approx(float(gaussian_kl(old_mean[::5], old_std[::5], *policy(obs[::5]))), rel=1e-6)
        assert sub != pytest.approx(float(change()[1]), rel=1e-3)  # a different set of states


def test_trpo_step_on_a_fisher_subsample_is_the_brute_force_natural_gradient():
    """With CG run to convergence the step is β·sqrt(2δ/gᵀx)·x, x = (H_k + damping·I)⁻¹g, H_k the
    exact Hessian of the KL on every k-th state, β the line search's accepted fraction."""
    torch.manual_seed(1)
    policy = GaussianPolicy(2, 1, (3,), log_std_init=-0.5)
    obs, actions, adv = torch.randn(40, 2), torch.randn(40, 1), torch.randn(40)
    params = list(policy.parameters())
    names, shapes = [n for n, _ in policy.named_parameters()], [p.shape for p in params]
    theta0 = tr.flat_params(params).double()
    with torch.no_grad():
        old_mean, old_std = policy(obs[::4])

    def kl_of(theta):
        chunks, offset = {}, 0
        for n, s in zip(names, shapes):
            chunks[n] = theta[offset:offset + int(np.prod(s))].view(s).float()
            offset += int(np.prod(s))
        return gaussian_kl(old_mean, old_std, *torch.func.functional_call(policy, chunks, (obs[::4],))).double()

    H = torch.autograd.functional.hessian(kl_of, theta0).numpy() + 0.01 * np.eye(theta0.numel())
    change = PolicyChange(policy, obs, actions)
    g = tr.flat_grad((change()[0] * adv).mean(), params).double().numpy()
    x = np.linalg.solve(H, g)
    expected = np.sqrt(2 * 0.01 / (g @ x)) * x
    settings = tr.StepSettings(max_kl=0.01, cg_iters=50, cg_damping=0.01, fisher_subsample=4)
    stats = tr.policy_step(change, adv, 0.0, settings)
    moved = (tr.flat_params(params).double() - theta0).numpy()
    assert stats["step_accepted"] == 1.0
    np.testing.assert_allclose(moved, stats["line_search_beta"] * expected, rtol=2e-3, atol=1e-6)


def test_resuming_a_run_written_before_fast_fits_keeps_its_full_batch_fits(tmp_path):
    run = train(tiny(tmp_path, algo="trc", steps=100))
    text = (run / "config.toml").read_text()
    table = tomllib.loads(text)["algo"]
    assert (table["value_sample"], table["fisher_subsample"], table["stack_critics"]) == (250, 5, True)  # resolved
    for dropped, expected in [(("value_sample", "fisher_subsample", "stack_critics"), (0, 1, False)),
                              (("stack_critics",), (250, 5, False)),  # written before stacked fits
                              ((), (250, 5, True))]:
        kept = "".join(line for line in text.splitlines(keepends=True) if not (dropped and line.startswith(dropped)))
        (run / "config.toml").write_text(kept)
        resolved = algo_config(TrainConfig.from_toml(run / "config.toml"), 0.25)
        assert (resolved.value_sample, resolved.fisher_subsample, resolved.stack_critics) == expected


@pytest.mark.parametrize("key, value, message", [
    ("value_sample", -1, "--set value_sample=-1 is out of range: it must lie in [0, inf)"),
    ("value_minibatch", -5, "--set value_minibatch=-5 is out of range"),
    ("fisher_subsample", 0, "--set fisher_subsample=0 is out of range: it must lie in [1, inf)")])
def test_out_of_range_fit_settings_fail_in_one_line(tmp_path, key, value, message):
    with pytest.raises(CorkitError, match=message.replace("[", r"\[").replace("(", r"\(").replace(")", r"\)")):
        algo_config(tiny(tmp_path, algo="cpo", algo_overrides={key: value}), 0.25)
    with pytest.raises(CorkitError, match="unknown hyperparameter 'fisher_subsample' for ppo-lag"):
        algo_config(tiny(tmp_path, algo="ppo-lag", algo_overrides={"fisher_subsample": 2}), 0.25)
