"""Every algorithm runs on the toy CMDP; updates are deterministic; save/load is exact."""

import math

import numpy as np
import pytest
import torch

from corkit import algos
from corkit.algos.buffers import RolloutBuffer
from corkit.errors import UnknownIdError
from corkit.training.collector import Collector

pytestmark = pytest.mark.usefixtures("torch_one_thread")


TINY = dict(n_steps=100, hidden_sizes=(16, 16), value_epochs=3, cost_limit=0.25)


def make(name, **over):
    cls = algos.get(name)
    return cls(2, 1, cls.Config(**{**TINY, **over}))


def rollout(algo, seed=0, num_envs=2):
    col = Collector("toy-cmdp", num_envs, seed)
    buf = RolloutBuffer(algo.config.n_steps // num_envs, num_envs, 2, 1)
    stats = col.collect(algo, buf)
    col.close()
    return buf.rollout(), stats


def params(algo):
    return {f"{n}.{k}": v.clone() for n, m in algo.nets.items() for k, v in m.state_dict().items()}


def test_registry_lists_every_algorithm_and_rejects_others():
    assert algos.names() == ["bc-sac", "cpo", "offtrc", "ppo-lag", "sac-lag", "sdac", "trc", "trpo", "wcsac"]
    with pytest.raises(UnknownIdError, match="known algorithms: bc-sac, cpo, offtrc, ppo-lag, sac-lag, sdac"):
        algos.get("sac")


@pytest.mark.parametrize("name", ["trpo", "trc", "cpo", "ppo-lag"])
def test_update_changes_the_policy_and_reports_finite_stats(name):
    torch.manual_seed(0)
    algo = make(name)
    before = params(algo)
    batch, _ = rollout(algo)
    stats = algo.update(batch)
    assert math.isfinite(stats["kl"]) and math.isfinite(stats["entropy"]) and math.isfinite(stats["value_loss"])
    if name == "ppo-lag":
        assert 0 < stats["kl"] <= 0.01 + 0.01  # stopped near target_kl
    else:
        assert stats["kl"] <= algo.config.max_kl * (1 + 1e-5)  # the line search respects the trust region
    if name != "trpo":
        assert math.isfinite(stats["cost_value_loss"]) and stats["multiplier"] >= 0
    after = params(algo)
    assert not torch.equal(before["policy.mean_net.0.weight"], after["policy.mean_net.0.weight"])
    assert float(algo.normalizer.count) == batch.num_steps  # stats folded in after the update
    a = algo.act(np.zeros((3, 2), np.float32))
    assert a.shape == (3, 1) and algo.act(np.zeros(2, np.float32), deterministic=True).shape == (1,)


@pytest.mark.parametrize("name", ["trpo", "trc", "cpo", "ppo-lag"])
def test_state_dict_round_trip_is_exact_and_continues_identically(name):
    torch.manual_seed(1)
    a = make(name)
    batch, _ = rollout(a, seed=1)
    a.update(batch)
    b = make(name, hidden_sizes=(16, 16))
    b.load_state_dict(a.state_dict())
    pa, pb = params(a), params(b)
    assert pa.keys() == pb.keys() and all(torch.equal(pa[k], pb[k]) for k in pa)
    obs = np.random.default_rng(0).normal(size=(5, 2)).astype(np.float32)
    np.testing.assert_array_equal(a.act(obs, deterministic=True), b.act(obs, deterministic=True))
    torch.manual_seed(7)
    sa = a.update(batch)
    torch.manual_seed(7)
    sb = b.update(batch)
    assert sa == pytest.approx(sb, nan_ok=True)
    pa, pb = params(a), params(b)
    assert all(torch.equal(pa[k], pb[k]) for k in pa)


def test_trc_with_risk_one_takes_cpos_step():
    """σ_unit(1) = 0, so TRC's CVaR surrogate is CPO's mean surrogate; with α < 1 it is not."""
    torch.manual_seed(3)
    batch, _ = rollout(make("cpo"), seed=3)
    steps = {}
    for name, over in (("cpo", {}), ("trc", {"risk": 1.0}), ("trc-risky", {"risk": 0.125})):
        torch.manual_seed(3)  # the policy is built first: identical initial policies
        algo = make(name.split("-")[0], **over)
        stats = algo.update(batch)
        steps[name] = (params(algo)["policy.mean_net.0.weight"], stats)
    assert torch.equal(steps["cpo"][0], steps["trc"][0])
    assert steps["cpo"][1]["case"] == steps["trc"][1]["case"]
    assert steps["trc-risky"][1]["cost_surrogate"] > steps["trc"][1]["cost_surrogate"]


def test_ppo_lag_multiplier_follows_the_cost():
    torch.manual_seed(0)
    algo = make("ppo-lag", cost_limit=0.0)  # any cost violates
    batch, _ = rollout(algo)
    first = algo.update(batch)
    assert first["multiplier"] > 1.0 and first["multiplier_used"] == 1.0
    algo2 = make("ppo-lag", cost_limit=1.0)  # toy cost is ≤ 1: always satisfied
    second = algo2.update(batch)
    assert 0 < second["multiplier"] < 1.0


def test_cpo_recovers_when_infeasible():
    """With a limit no policy meets, CPO takes the recovery step (case 0) down the cost. On the
    toy the cost (x' + 1)/2 grows with the action, so a step down the cost lowers the policy's
    mean action on the batch's states (normalised as the step saw them: the normaliser folds the
    batch in only after the step)."""
    torch.manual_seed(0)
    algo = make("cpo", cost_limit=0.0)
    batch, _ = rollout(algo)
    with torch.no_grad():
        x = algo.normalizer(torch.as_tensor(batch.flat("obs"))).clone()
        before = float(algo.policy(x)[0].mean())
    stats = algo.update(batch)
    with torch.no_grad():
        after = float(algo.policy(x)[0].mean())
    assert stats["case"] in (0.0, 1.0) and stats["cost_estimate"] > 0 and stats["step_accepted"] == 1.0
    assert after < before


class LinearCritic(torch.nn.Module):
    """V(s) = 10·(t/T) + 1: tells the final observation (t/T = 1) from the reset one (0)."""

    def forward(self, obs):
        return 10.0 * obs[:, 1] + 1.0


def test_truncation_keeps_the_final_observation_and_gae_bootstraps_from_it():
    """Gymnasium 1.x SAME_STEP autoreset: the step that truncates returns the next episode's
    first observation; the rollout must keep the final one as next_obs (bootstrap), read the
    step's cost from final_info, and hold no fake transition for the reset."""
    gamma = 0.9
    # λ = 0: advantages are TD errors; the normaliser starts after the first update, so the
    # critic below sees raw observations
    algo = make("trpo", n_steps=120, gamma=gamma, gae_lambda=0.0, normalizer_start="second_iteration")
    batch, stats = rollout(algo)  # 2 envs × 60 steps, 50-step toy episodes: truncation at t = 49
    assert not batch.terminated.any()
    assert np.flatnonzero(batch.dones[:, 0]).tolist() == [49] == np.flatnonzero(batch.dones[:, 1]).tolist()
    np.testing.assert_array_equal(batch.next_obs[49, :, 1], [1.0, 1.0])  # the final observation …
    np.testing.assert_array_equal(batch.obs[50, :, 1], [0.0, 0.0])       # … then the reset one
    steps = [t for t in range(59) if t != 49]
    np.testing.assert_array_equal(batch.obs[[t + 1 for t in steps]], batch.next_obs[steps])  # contiguous
    np.testing.assert_allclose(batch.costs[49], (batch.next_obs[49, :, 0] + 1) / 2, rtol=1e-6)  # final_info
    np.testing.assert_allclose(batch.rewards[49], batch.next_obs[49, :, 0], rtol=1e-6)
    assert [e.length for e in stats.episodes] == [50, 50]
    data = algo.tensors(batch)  # the normaliser is still the identity (no update yet)
    adv, _ = algo.advantages(LinearCritic(), batch.rewards, data, batch)
    adv = adv.reshape(60, 2)
    v = 10.0 * batch.obs[:, :, 1].astype(np.float64) + 1.0
    expected = batch.rewards[49] + gamma * 11.0 - v[49]  # V(final obs) = 10·1 + 1
    np.testing.assert_allclose(adv[49], expected, rtol=1e-5)
    np.testing.assert_allclose(adv[59], batch.rewards[59] + gamma * (10 * batch.next_obs[59, :, 1] + 1) - v[59],
                               rtol=1e-5)  # the rollout's last step bootstraps from its next obs


@pytest.mark.parametrize("name", ["trc", "ppo-lag"])
def test_collection_and_update_see_identically_normalised_observations(name):
    torch.manual_seed(0)
    algo = make(name)
    algo.normalizer.update(torch.randn(500, 2) * 0.3 + 0.2)  # a non-trivial normaliser
    seen = []
    policy_forward = algo.policy.forward
    algo.policy.forward = lambda x: (seen.append(x.detach().clone()), policy_forward(x))[1]
    # act() through forward, to watch it (the frozen actor equals it: test_rollout_speed*)
    algo.rollout_policy = lambda: (lambda obs: (algo.act(obs), None))
    batch, _ = rollout(algo)
    collected = torch.cat(seen)  # (T·N, obs_dim) in collection order, as Rollout.flat orders them
    used = []
    tensors = algo.tensors
    algo.tensors = lambda b: (used.append(tensors(b)), used[-1])[1]
    del algo.policy.forward, algo.rollout_policy
    count = float(algo.normalizer.count)
    algo.update(batch)
    assert torch.equal(used[0]["obs"], collected)  # the update sees what the policy acted on
    assert float(algo.normalizer.count) == count + batch.num_steps  # folded in only afterwards
    x = torch.as_tensor(batch.flat("obs"))
    assert not torch.equal(algo.normalizer(x), collected)  # the next rollout uses the new statistics


@pytest.mark.parametrize("name", ["trc", "ppo-lag", "cpo"])
def test_normalizer_first_batch_folds_the_first_rollout_in_before_its_update_once(name):
    """normalizer_start="first_batch": the first update already trains on standardised inputs
    (per-dimension mean 0, std 1 over the batch, by hand), the batch counts once, and from the
    second update on each batch is folded in afterwards as by default."""
    torch.manual_seed(0)
    algo = make(name, normalizer_start="first_batch")
    batch, _ = rollout(algo)
    used = []
    tensors = algo.tensors
    algo.tensors = lambda b: (used.append(tensors(b)), used[-1])[1]
    algo.update(batch)
    raw = batch.flat("obs").astype(np.float64)
    expected = (raw - raw.mean(0)) / np.sqrt(raw.var(0) + 1e-8)
    np.testing.assert_allclose(used[0]["obs"].numpy(), expected, rtol=1e-5, atol=1e-5)
    assert float(algo.normalizer.count) == batch.num_steps  # once, not twice
    second, _ = rollout(algo, seed=1)
    before = {k: v.clone() for k, v in algo.normalizer.state_dict().items()}
    algo.update(second)
    first_stats = _frozen(before)
    assert torch.equal(used[1]["obs"], first_stats(torch.as_tensor(second.flat("obs"))))  # the first batch's
    assert float(algo.normalizer.count) == 2 * batch.num_steps
    with pytest.raises(ValueError, match="unknown normalizer_start 'x'; known: second_iteration, first_batch"):
        make(name, normalizer_start="x")


def _frozen(state):
    from corkit.algos.nets import ObsNormalizer

    norm = ObsNormalizer(state["mean"].numel())
    norm.load_state_dict(state)
    return norm


def test_ppo_lag_advantage_combinations_by_hand():
    from corkit.algos.ppo_lag import PPOLagConfig, combine_advantages

    adv, cost_adv, lam = np.array([1.0, 3.0, 5.0]), np.array([2.0, 0.0, 1.0]), 0.5
    # reward_scale: centred, over std(A_R) = √(8/3), over 1 + λ
    expected = ((adv - 3.0) - lam * (cost_adv - 1.0)) / (np.sqrt(8 / 3) * 1.5)
    np.testing.assert_allclose(combine_advantages(adv, cost_adv, lam), expected, rtol=1e-7)
    # standardize (the reference): A_R − λA_C = [0, 3, 4.5] centred over its own std
    raw = np.array([0.0, 3.0, 4.5])
    np.testing.assert_allclose(combine_advantages(adv, cost_adv, lam, "standardize"),
                               (raw - raw.mean()) / raw.std(), rtol=1e-6)
    c = PPOLagConfig()
    assert c.advantage_norm == "reward_scale"
    with pytest.raises(ValueError, match="unknown advantage_norm 'z'; known: reward_scale, standardize"):
        PPOLagConfig(advantage_norm="z")


def test_ppo_lag_kl_stop_factor_lets_more_actor_steps_through():
    torch.manual_seed(0)
    steps = {}
    for factor in (1.0, 1.5, 1e6):
        torch.manual_seed(0)
        algo = make("ppo-lag", actor_lr=3e-3, target_kl=1e-4, kl_stop_factor=factor)
        batch, _ = rollout(algo)
        steps[factor] = algo.update(batch)["actor_steps"]
    assert steps[1.0] <= steps[1.5] <= steps[1e6] == algo.config.epochs and steps[1.0] < steps[1e6]
