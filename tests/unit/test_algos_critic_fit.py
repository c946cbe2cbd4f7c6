"""The critic fit's three regimes (whole batch, random subsets, minibatch passes), the Fisher
subsample of the trust-region step, and resuming runs written before those defaults changed."""

import copy
import tomllib

import numpy as np
import pytest
import torch

from corkit import algos
from corkit.algos import trust_region as tr
from corkit.algos.nets import GaussianPolicy, PolicyChange, gaussian_kl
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


def _record_batch_sizes(net):
    sizes = []
    net.register_forward_hook(lambda _m, args, _out: sizes.append(args[0].shape[0]))
    return sizes


def _params(net):
    return [p.detach().clone() for p in net.parameters()]


def test_a_sample_at_least_the_batch_is_the_full_batch_fit_bit_for_bit():
    runs = []
    for sample in (0, 300, 5000):
        algo, obs, targets = _problem(value_sample=sample)
        sizes = _record_batch_sizes(algo.nets["value"])
        torch.manual_seed(7)
        first = algo.fit_critic("value", obs, targets)
        runs.append((first, _params(algo.nets["value"]), torch.rand(1)))  # the rand: no draws consumed
        assert sizes == [300] * 7  # the loss before fitting, then 6 steps on the whole batch
    for first, params, after in runs[1:]:
        assert first == runs[0][0] and float(after) == float(runs[0][2])
        for a, b in zip(params, runs[0][1]):
            assert torch.equal(a, b)


def test_sampled_steps_are_adam_on_fresh_random_subsets():
    """Brute force: the same Adam, stepped by hand on randperm(n)[:k] drawn from the same seed."""
    algo, obs, targets = _problem(value_sample=50)
    reference = copy.deepcopy(algo.nets["value"])
    ref_opt = torch.optim.Adam(reference.parameters(), lr=algo.config.critic_lr)
    sizes = _record_batch_sizes(algo.nets["value"])
    torch.manual_seed(3)
    first = algo.fit_critic("value", obs, targets)
    y = torch.as_tensor(targets)
    with torch.no_grad():
        assert first == float(0.5 * ((reference(obs) - y) ** 2).mean())  # the loss before fitting
    torch.manual_seed(3)
    for _ in range(6):
        idx = torch.randperm(300)[:50]
        loss = 0.5 * ((reference(obs[idx]) - y[idx]) ** 2).mean()
        ref_opt.zero_grad()
        loss.backward()
        ref_opt.step()
    assert sizes == [300] + [50] * 6
    for a, b in zip(_params(algo.nets["value"]), _params(reference)):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_sampled_fit_lowers_the_whole_batch_loss_and_minibatches_take_precedence():
    algo, obs, targets = _problem(value_sample=64, value_epochs=200, critic_lr=1e-2)
    first = algo.fit_critic("value", obs, targets)
    after = algo.fit_critic("value", obs, targets, epochs=0)
    assert after < 0.5 * first
    algo, obs, targets = _problem(value_sample=64, value_minibatch=128)
    sizes = _record_batch_sizes(algo.nets["value"])
    algo.fit_critic("value", obs, targets, epochs=2)
    assert sizes == [300] + [128, 128, 44] * 2  # two shuffled passes; value_sample is ignored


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
    assert table["value_sample"] == 1000 and table["fisher_subsample"] == 5  # written resolved
    legacy = "".join(line for line in text.splitlines(keepends=True)
                     if not line.startswith(("value_sample", "fisher_subsample")))
    (run / "config.toml").write_text(legacy)
    resolved = algo_config(TrainConfig.from_toml(run / "config.toml"), 0.25)
    assert resolved.value_sample == 0 and resolved.fisher_subsample == 1
    (run / "config.toml").write_text(text)
    resolved = algo_config(TrainConfig.from_toml(run / "config.toml"), 0.25)
    assert resolved.value_sample == 1000 and resolved.fisher_subsample == 5


@pytest.mark.parametrize("key, value, message", [
    ("value_sample", -1, "--set value_sample=-1 is out of range: it must lie in [0, inf)"),
    ("value_minibatch", -5, "--set value_minibatch=-5 is out of range"),
    ("fisher_subsample", 0, "--set fisher_subsample=0 is out of range: it must lie in [1, inf)")])
def test_out_of_range_fit_settings_fail_in_one_line(tmp_path, key, value, message):
    with pytest.raises(CorkitError, match=message.replace("[", r"\[").replace("(", r"\(").replace(")", r"\)")):
        algo_config(tiny(tmp_path, algo="cpo", algo_overrides={key: value}), 0.25)
    with pytest.raises(CorkitError, match="unknown hyperparameter 'fisher_subsample' for ppo-lag"):
        algo_config(tiny(tmp_path, algo="ppo-lag", algo_overrides={"fisher_subsample": 2}), 0.25)
