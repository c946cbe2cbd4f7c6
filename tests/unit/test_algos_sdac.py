"""SDAC on the toy CMDP: warm-up, updates with and without demonstrations, determinism, exact
resume, bad config and NaN handling. Also home of ``ToyCollector`` (used by the OffTRC tests)."""

import math

import numpy as np
import pytest
import torch
from torch.distributions import Normal, TransformedDistribution
from torch.distributions.transforms import TanhTransform

from corkit import algos, envs
from corkit.algos.buffers import Rollout
from corkit.algos.sdac import SDAC, SDACConfig, cvar_surrogate
from corkit.algos.nets import gaussian_kl
from corkit.algos.squashed import TanhGaussianPolicy, closed_form_step, random_behaviour, tanh_log_prob
from corkit.errors import CorkitError
from algo_helpers import through_file

pytestmark = pytest.mark.usefixtures("torch_one_thread")

TINY = dict(n_steps=100, batch_size=300, replay_size=1000, warmup_steps=200, hidden_sizes=(16, 16),
            value_epochs=3, n_quantiles=5, n_target_quantiles=10, cost_limit=0.25)


class ToyCollector:
    """Steps N toy CMDPs with ``algo.explore`` as the trainer does (final obs on episode end)."""

    def __init__(self, num_envs=2, seed=0, env_id="toy-cmdp"):
        self.envs = [envs.make(env_id) for _ in range(num_envs)]
        self.obs = np.stack([e.reset(seed=seed * 1000 + i)[0] for i, e in enumerate(self.envs)])

    def collect(self, algo, steps_per_env):
        rows, extras = [], []
        for _ in range(steps_per_env):
            actions, ex = algo.explore(self.obs)
            obs, step = self.obs.copy(), [e.step(a) for e, a in zip(self.envs, actions)]
            next_obs = np.stack([s[0] for s in step])
            terminated = np.array([s[2] for s in step])
            dones = terminated | np.array([s[3] for s in step])
            for i in np.flatnonzero(dones):
                self.obs[i] = self.envs[i].reset()[0]
            for i in np.flatnonzero(~dones):
                self.obs[i] = next_obs[i]
            rows.append((obs, actions, [s[1] for s in step], [s[4]["cost"] for s in step], terminated, dones,
                         next_obs))
            extras.append(ex)
        cols = [np.stack(c) for c in zip(*rows)]
        return Rollout(cols[0], cols[1], cols[2].astype(np.float64), cols[3].astype(np.float64), cols[4], cols[5],
                       cols[6], extras={k: np.stack([e[k] for e in extras]) for k in extras[0]})


def make(**over):
    return SDAC(2, 1, SDACConfig(**{**TINY, **over}))


def params(algo):
    return {f"{n}.{k}": v.clone() for n, m in algo.nets.items() for k, v in m.state_dict().items()}


def run(algo, collector, updates, per_env=50):
    """``updates`` updates on fresh rollouts; each one's stats with its phase times, as the trainer merges them."""
    return [{**algo.update(collector.collect(algo, per_env)), **algo.take_phase_seconds(0.0)} for _ in range(updates)]


# ----------------------------------------------------------------------------- pieces
def test_registry_knows_sdac():
    assert algos.get("sdac") is SDAC and SDAC.Config is SDACConfig


@pytest.mark.parametrize("over, match", [
    ({"risk": 0.0}, "risk"), ({"risk": 1.5}, "risk"), ({"gamma": 1.0}, "gamma"), ({"td_lambda": -0.1}, "td_lambda"),
    ({"batch_size": 50}, "batch_size"), ({"replay_size": 100}, "replay_size"), ({"n_steps": 0}, "n_steps"),
    ({"hidden_sizes": ()}, "hidden_sizes"), ({"activation": "gelu"}, "activation"),
    ({"log_std_init": 3.0}, "log_std_init"), ({"kl_tolerance": 0.5}, "kl_tolerance"),
    ({"trace_clip": 0.0}, "trace_clip"), ({"max_kl": -1.0}, "max_kl"), ({"cost_limit": math.nan}, "cost_limit"),
])
def test_config_rejects_out_of_range_values_with_one_line(over, match):
    with pytest.raises(CorkitError, match=match) as err:
        SDACConfig(**{**TINY, **over})
    assert "\n" not in str(err.value)


def test_defaults_are_the_references():
    c = SDACConfig()
    assert (c.n_steps, c.batch_size, c.replay_size, c.warmup_steps) == (1000, 10_000, 100_000, 10_000)
    assert c.hidden_sizes == (512, 512) and (c.n_critics, c.n_quantiles, c.n_target_quantiles) == (2, 25, 50)
    assert (c.value_epochs, c.td_lambda, c.gamma, c.max_kl, c.risk, c.log_std_init) == (20, 0.97, 0.99, 0.001, 1.0, 0.0)
    assert c.limit == pytest.approx(0.025 / 0.01)
    assert SDACConfig(hidden_sizes=[8, 8]).hidden_sizes == (8, 8)  # a TOML list becomes a tuple


def test_risk_one_makes_the_cost_surrogate_the_mean():
    z = torch.randn(100, 2, 25) * 3 + 1
    assert make(risk=1.0).sigma_unit == 0.0
    assert float(cvar_surrogate(z, 0.0)) == pytest.approx(float(z.mean()))
    sigma = make(risk=0.25).sigma_unit
    assert sigma == pytest.approx(1.2711, abs=1e-4)  # φ(Φ⁻¹(¼))/¼
    expected = z.mean() + sigma * torch.sqrt((z**2).mean() - z.mean() ** 2)
    assert float(cvar_surrogate(z, sigma)) == pytest.approx(float(expected), rel=1e-5)


def test_tanh_gaussian_policy_init_clamp_and_log_prob():
    torch.manual_seed(0)
    policy = TanhGaussianPolicy(3, 2, (32, 32), log_std_init=-1.0)
    mean, log_std = policy(torch.randn(10, 3))
    assert mean.abs().max() < 0.05 and (log_std + 1.0).abs().max() < 0.05
    with torch.no_grad():
        policy.net[-1].bias[2:] = 9.0
    assert float(policy(torch.randn(4, 3))[1].max().detach()) == 2.0  # clamped to [−4, 2]
    m, ls, u = torch.randn(6, 2), torch.randn(6, 2) * 0.3, torch.randn(6, 2)
    dist = TransformedDistribution(Normal(m, ls.exp()), TanhTransform())
    torch.testing.assert_close(tanh_log_prob(m, ls, u), dist.log_prob(torch.tanh(u)).sum(-1), rtol=1e-4, atol=1e-4)
    b = random_behaviour(5, 2, torch.Generator().manual_seed(0))
    torch.testing.assert_close(b["logp"], tanh_log_prob(torch.zeros(5, 2), torch.zeros(5, 2), b["u"]))


def step_problem(cost_scale):
    """A policy whose objective is its mean action and whose cost is cost_scale × that."""
    torch.manual_seed(0)
    policy = TanhGaussianPolicy(2, 1, (8,), log_std_init=-0.5)
    obs = torch.randn(64, 2)
    with torch.no_grad():
        old_mean, old_log_std = policy(obs)

    def surrogates():
        mean, log_std = policy(obs)
        return mean.mean(), cost_scale * mean.mean(), gaussian_kl(old_mean, old_log_std.exp(), mean, log_std.exp())

    return policy, surrogates


def test_closed_form_step_takes_the_reward_step_when_the_constraint_is_slack():
    policy, surrogates = step_problem(0.0)
    before = float(surrogates()[0].detach())
    s = closed_form_step(list(policy.parameters()), surrogates, limit=1.0, max_kl=0.01, accept_kl=0.015)
    assert s["case"] == 3.0 and s["step_accepted"] == 1.0 and s["multiplier"] == 0.0
    assert 0.005 < s["kl"] <= 0.015 and float(surrogates()[0].detach()) > before
    assert s["kl"] == pytest.approx(float(surrogates()[2].detach()), rel=1e-6)  # the KL reported is the final one


def test_closed_form_step_recovers_when_infeasible_and_restores_when_nothing_is_acceptable():
    policy, surrogates = step_problem(1.0)
    cost0 = float(surrogates()[1].detach())
    s = closed_form_step(list(policy.parameters()), surrogates, limit=cost0 - 10.0, max_kl=0.01, accept_kl=0.015)
    assert s["case"] == 0.0 and s["step_accepted"] == 1.0 and float(surrogates()[1].detach()) < cost0
    theta = [p.detach().clone() for p in policy.parameters()]
    s = closed_form_step(list(policy.parameters()), surrogates, limit=1.0, max_kl=0.01, accept_kl=0.0,
                         max_backtracks=3)
    assert s["step_accepted"] == 0.0 and s["kl"] == 0.0 and s["line_search_beta"] == 0.0
    assert all(torch.equal(a, b) for a, b in zip(theta, policy.parameters()))


# ----------------------------------------------------------------------------- explore / warm-up
def test_explore_is_random_during_warm_up_then_follows_the_policy():
    torch.manual_seed(0)
    algo = make(warmup_steps=100)
    obs = np.zeros((4000, 2), np.float32)
    with torch.no_grad():
        algo.policy.net[-1].bias[0] = 2.0  # a policy mean far from the warm-up's N(0, 1)
    a, ex = algo.explore(obs)
    assert a.shape == (4000, 1) and a.dtype == np.float32 and set(ex) == {"u", "logp"}
    assert ex["u"].shape == (4000, 1) and ex["logp"].shape == (4000,)
    np.testing.assert_allclose(a, np.tanh(ex["u"]), rtol=1e-6)
    assert abs(ex["u"].mean()) < 0.1 and abs(ex["u"].std() - 1) < 0.05          # u ~ N(0, 1)
    np.testing.assert_allclose(ex["logp"], tanh_log_prob(torch.zeros(4000, 1), torch.zeros(4000, 1),
                                                         torch.as_tensor(ex["u"])).numpy(), rtol=1e-5)
    algo.core.experience.env_steps = 100
    a, ex = algo.explore(obs)
    assert abs(ex["u"].mean() - 2.0) < 0.1 and np.all(np.abs(a) <= 1)
    with torch.no_grad():
        mean, log_std = algo.policy(torch.zeros(1, 2))
    np.testing.assert_allclose(ex["logp"], tanh_log_prob(mean.expand(4000, 1), log_std.expand(4000, 1),
                                                         torch.as_tensor(ex["u"])).numpy(), rtol=1e-5)
    assert algo.act(np.zeros(2, np.float32), deterministic=True) == pytest.approx(np.tanh(float(mean)), rel=1e-6)
    assert algo.act(obs[:3]).shape == (3, 1)


def test_warm_up_updates_only_store_and_report_nan():
    torch.manual_seed(0)
    algo, col = make(), ToyCollector()
    before = params(algo)
    stats = algo.update(col.collect(algo, 50))  # 100 of 200 warm-up steps
    assert stats["warmup"] == 1.0 and set(SDAC.STATS) <= set(stats)
    assert all(math.isnan(stats[k]) for k in SDAC.STATS)
    assert len(algo.core.replay) == 100 and all(torch.equal(v, params(algo)[k]) for k, v in before.items())


# ----------------------------------------------------------------------------- updates
@pytest.mark.parametrize("with_bc", [False, True])
def test_updates_run_on_the_toy_cmdp_within_the_trust_region(with_bc):
    torch.manual_seed(0)
    algo, col = make(), ToyCollector()
    if with_bc:
        algo.set_demonstrations(np.random.default_rng(0).uniform(-1, 1, (500, 2)), np.full((500, 1), -0.6), 1.0)
    before = params(algo)
    stats = run(algo, col, 5)
    assert [s["warmup"] for s in stats] == [1.0, 0.0, 0.0, 0.0, 0.0]
    for s in stats[1:]:
        for k in ("kl", "entropy", "value_loss", "cost_value_loss", "cost_estimate", "cost_surrogate", "objective",
                  "targets_s", "critics_s", "policy_s"):
            assert math.isfinite(s[k]), k
        assert s["kl"] <= 1.5 * algo.config.max_kl * (1 + 1e-4) and s["case"] in (0.0, 1.0, 2.0, 3.0)
        assert s["cost_surrogate"] == pytest.approx(s["cost_estimate"], rel=1e-5)  # risk 1: the mean
        assert math.isfinite(s["bc_log_likelihood"]) == with_bc
    after = params(algo)
    assert not torch.equal(before["policy.net.0.weight"], after["policy.net.0.weight"])
    assert not torch.equal(before["reward_critic.critics.0.0.weight"], after["reward_critic.critics.0.0.weight"])
    assert len(algo.core.replay) == 500 and algo.core.updates == 4 and algo.core.experience.env_steps == 500


def test_the_imitation_term_pulls_the_policy_towards_the_expert():
    torch.manual_seed(0)
    algo, col = make(max_kl=0.01, kl_tolerance=1.5), ToyCollector()
    states = np.random.default_rng(0).uniform(-1, 1, (300, 2)).astype(np.float32)
    algo.set_demonstrations(states, np.full((300, 1), 0.7), 50.0)
    stats = run(algo, col, 8)
    bc = [s["bc_log_likelihood"] for s in stats[1:]]
    assert bc[-1] > bc[0]
    assert float(np.mean(algo.act(states, deterministic=True))) > 0.2


def test_seeded_runs_are_identical():
    def one():
        torch.manual_seed(5)
        algo = make()
        return run(algo, ToyCollector(seed=3), 4), params(algo)

    (s1, p1), (s2, p2) = one(), one()
    for a, b in zip(s1, s2):
        assert {k: v for k, v in a.items() if not k.endswith("_s")} == pytest.approx(
            {k: v for k, v in b.items() if not k.endswith("_s")}, nan_ok=True)
    assert all(torch.equal(p1[k], p2[k]) for k in p1)


def test_state_dict_round_trip_continues_with_an_identical_update():
    torch.manual_seed(2)
    a, col = make(), ToyCollector(seed=1)
    run(a, col, 4)
    rollout = col.collect(a, 50)
    torch.manual_seed(99)  # a fresh algorithm with other weights and another generator
    b = make()
    b.load_state_dict(through_file(a.state_dict()))
    pa, pb = params(a), params(b)
    assert all(torch.equal(pa[k], pb[k]) for k in pa) and b.core.experience.env_steps == a.core.experience.env_steps
    explore_a, explore_b = a.explore(rollout.obs[0]), b.explore(rollout.obs[0])
    np.testing.assert_array_equal(explore_a[0], explore_b[0])
    sa, sb = a.update(rollout), b.update(rollout)
    assert {k: v for k, v in sa.items() if not k.endswith("_s")} == {k: v for k, v in sb.items() if not k.endswith("_s")}
    pa, pb = params(a), params(b)
    assert all(torch.equal(pa[k], pb[k]) for k in pa)


def test_a_replay_checkpoint_of_another_config_is_refused():
    torch.manual_seed(0)
    a = make()
    run(a, ToyCollector(), 2)
    with pytest.raises(CorkitError, match="per env"):
        make(replay_size=2000).load_state_dict(a.state_dict())
    with pytest.raises(CorkitError, match="obs_dim 3"):
        SDAC(3, 1, SDACConfig(**TINY)).load_state_dict({**a.state_dict(), "nets": params_only(SDAC(3, 1, SDACConfig(**TINY)))})


def params_only(algo):
    return {k: m.state_dict() for k, m in algo.nets.items()}


def test_nan_in_a_critic_loss_stops_with_a_clear_error():
    torch.manual_seed(0)
    algo, col = make(warmup_steps=0), ToyCollector()
    with torch.no_grad():
        algo.reward_critic.critics[0][0].weight[0, 0] = math.nan
    with pytest.raises(CorkitError, match="NaN/inf in the reward_critic loss"):
        algo.update(col.collect(algo, 50))


def test_speed_options_keep_the_step_inside_the_trust_region():
    """bf16 critic fitting and a subsampled Fisher change the arithmetic, not the contract."""
    def losses(**over):
        torch.manual_seed(3)
        algo = make(**over)
        stats = run(algo, ToyCollector(seed=4), 3)
        for s in stats[1:]:
            assert s["kl"] <= 1.5 * algo.config.max_kl * (1 + 1e-4) and math.isfinite(s["value_loss"])
        return [s["value_loss"] for s in stats[1:]]

    exact = losses()
    np.testing.assert_allclose(losses(bf16_critics=True), exact, rtol=0.05)
    losses(fisher_subsample=3)


def segment_by_segment_targets(algo):
    """SDAC.targets as it was before the segments shared one λ-recursion (verbatim, with the
    stepwise recursion): the new path must give the same bits."""
    from test_algos_distributional import stepwise_lambda_targets
    from corkit.algos.distributional import truncated_ratios

    c = algo.config
    out = {"obs": [], "actions": [], "reward_targets": [], "cost_targets": []}
    with torch.no_grad():
        for seg in algo.core.draw_segments():
            n, length = seg["rewards"].shape
            flat = lambda x: x.reshape(n * length, *x.shape[2:])  # noqa: E731
            obs, next_obs = flat(seg["obs"]), flat(seg["next_obs"])
            rho = truncated_ratios(tanh_log_prob(*algo.policy(obs), flat(seg["u"])), flat(seg["logp"]),
                                   c.trace_clip).reshape(n, length)
            next_actions = torch.tanh(algo.policy.behaviour(next_obs, algo.core.generator)["u"])
            z_next = torch.cat([critic(next_obs, next_actions).reshape(n, length, -1).sort(dim=-1).values
                                for critic in (algo.reward_critic, algo.cost_critic)])
            both = lambda x: torch.cat([x, x])  # noqa: E731
            targets = stepwise_lambda_targets(
                torch.cat([seg["rewards"], seg["costs"]]), z_next, both(seg["terminated"]), both(seg["dones"]),
                both(rho), c.gamma, c.td_lambda, c.n_target_quantiles)
            out["obs"].append(obs)
            out["actions"].append(flat(seg["actions"]))
            out["reward_targets"].append(flat(targets[:n]))
            out["cost_targets"].append(flat(targets[n:]))
    return {k: torch.cat(v) for k, v in out.items()}


def test_targets_of_all_segments_in_one_recursion_equal_the_segment_by_segment_ones():
    torch.manual_seed(4)
    algo, col = make(), ToyCollector(num_envs=3, seed=2)
    run(algo, col, 6)  # the replay now holds latest blocks and windows with many episode ends
    state = algo.core.generator.get_state()
    fast = algo.targets()
    after = algo.core.generator.get_state()
    algo.core.generator.set_state(state)
    slow = segment_by_segment_targets(algo)
    assert fast.keys() == slow.keys() and fast["obs"].shape[0] == algo.config.batch_size
    for k in fast:
        assert torch.equal(fast[k], slow[k]), k
    assert torch.equal(after, algo.core.generator.get_state())  # the same draws, in the same order
