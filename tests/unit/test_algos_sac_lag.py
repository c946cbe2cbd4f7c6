"""SAC-Lag on the toy CMDP: warm-up, updates (± CoR), the multiplier, seeding, save/load."""

import math

import numpy as np
import pytest
import torch

from corkit import algos
from corkit.errors import CorkitError
from test_algos_sac_common import ToyCollector, all_params
from algo_helpers import through_file

pytestmark = pytest.mark.usefixtures("torch_one_thread")

TINY = dict(n_steps=100, hidden_sizes=(16, 16), batch_size=32, warmup_steps=100, replay_size=2000,
            updates_per_step=0.25, cost_limit=0.25)


def make(name="sac-lag", **over):
    cls = algos.get(name)
    return cls(2, 1, cls.Config(**{**TINY, **over}))


def run(algo, rollouts, seed=0, cor=False, col=None):
    col = col or ToyCollector(2, seed)
    return [algo.update(col.rollout(algo, algo.config.n_steps // 2, cor=cor)) for _ in range(rollouts)], col


def test_registry_knows_sac_lag():
    assert "sac-lag" in algos.names()
    assert algos.get("sac-lag").name == "sac-lag"


@pytest.mark.parametrize("over, match", [
    (dict(gamma=1.0), "gamma"), (dict(tau=0.0), "tau"), (dict(batch_size=0), "batch_size"),
    (dict(multiplier="adam"), "unknown multiplier 'adam'; known: log, pid"), (dict(hidden_sizes=()), "hidden_sizes"),
    (dict(cost_critics=3), "cost_critics"), (dict(pid_kp=-1.0), "PID gains"), (dict(replay_size=10), "replay_size"),
    (dict(updates_per_step=0.0), "updates_per_step"), (dict(actor_lr=0.0), "actor_lr"),
])
def test_config_rejects_bad_values_with_one_line(over, match):
    with pytest.raises(CorkitError, match=match) as info:
        algos.get("sac-lag").Config(**over)
    assert "\n" not in str(info.value)


def test_warm_up_collects_random_actions_and_reports_nan():
    torch.manual_seed(0)
    algo = make(warmup_steps=200)
    before = all_params(algo)
    stats, col = run(algo, 1)
    assert stats[0]["gradient_steps"] == 0 and math.isnan(stats[0]["value_loss"])
    assert math.isnan(stats[0]["multiplier"]) and math.isnan(stats[0]["entropy"])
    after = all_params(algo)
    assert all(torch.equal(before[k], after[k]) for k in before)
    batch = col.rollout(algo, 50)
    assert batch.actions.min() < -0.5 and batch.actions.max() > 0.5  # uniform over the box


@pytest.mark.parametrize("multiplier", ["pid", "log"])
@pytest.mark.parametrize("cor", [False, True])
def test_updates_change_every_net_and_report_finite_stats(multiplier, cor):
    torch.manual_seed(0)
    algo = make(multiplier=multiplier)
    before = all_params(algo)
    stats, _ = run(algo, 3, cor=cor)
    last = stats[-1]
    assert last["gradient_steps"] == 25
    for key in ("value_loss", "cost_value_loss", "actor_loss", "entropy", "alpha", "multiplier", "q_value"):
        assert math.isfinite(last[key]), key
    assert math.isfinite(last["cost_estimate"])  # two 50-step episodes finished in the rollout
    assert last["multiplier"] >= 0
    after = all_params(algo)
    for name in ("policy", "q", "q_target", "cost_q", "cost_q_target"):
        changed = [k for k in before if k.startswith(name + ".") and not torch.equal(before[k], after[k])]
        assert changed, name
    a = algo.act(np.zeros((3, 2), np.float32))
    assert a.shape == (3, 1) and np.all(np.abs(a) <= 1)
    assert algo.act(np.zeros(2, np.float32), deterministic=True).shape == (1,)


@pytest.mark.parametrize("multiplier", ["pid", "log"])
def test_multiplier_rises_when_cost_exceeds_the_limit_and_stays_non_negative(multiplier):
    torch.manual_seed(0)
    over_budget = make(multiplier=multiplier, cost_limit=0.0, multiplier_init=0.1, warmup_steps=0)
    col, lams, integrals, costs = ToyCollector(2, 0), [], [], []
    for _ in range(4):
        stats = over_budget.update(col.rollout(over_budget, 50))
        lams.append(stats["multiplier"])
        costs.append(stats["cost_estimate"])
        integrals.append(getattr(over_budget.multiplier, "integral", math.nan))
    if multiplier == "log":  # Adam on log λ: a constant-sign error moves λ one way
        assert all(b > a for a, b in zip(lams, lams[1:]))
    else:  # PID: λ ≥ Kp·error > 0 while over budget, and the integral keeps growing
        assert all(lam >= 0.05 * cost > 0 for lam, cost in zip(lams, costs))
        assert all(b > a for a, b in zip(integrals, integrals[1:]))
    under_budget = make(multiplier=multiplier, cost_limit=5.0, warmup_steps=0)  # cost ≤ 1 per step
    lams = [s["multiplier"] for s in run(under_budget, 4)[0]]
    assert min(lams) >= 0 and lams[-1] <= lams[0]
    if multiplier == "pid":
        assert lams[-1] == 0.0


def test_multiplier_uses_measured_episode_costs_against_d_times_length():
    torch.manual_seed(0)
    algo = make(multiplier="pid", warmup_steps=0, pid_kp=1.0, pid_ki=0.0, pid_kd=0.0, cost_limit=0.1)
    col = ToyCollector(2, 0)
    batch = col.rollout(algo, 50)  # one full 50-step episode per env
    stats = algo.update(batch)
    expected = batch.costs.sum(0).mean()
    assert stats["cost_estimate"] == pytest.approx(expected)
    assert stats["multiplier"] == pytest.approx(max(0.0, expected - 0.1 * 50))  # λ = Kp·(J_C − d·T)


def test_actor_loss_is_the_lagrangian_divided_by_one_plus_lambda():
    torch.manual_seed(0)
    algo = make(warmup_steps=0, policy_delay=1)
    run(algo, 1)
    sac = algo.core
    obs = torch.randn(32, 2)
    lam, alpha = 3.0, sac.temperature.value
    state = sac.generator.get_state()
    a, logp = sac.sample_policy(obs)
    with torch.no_grad():
        expected = (alpha * logp - sac.q(obs, a).min(0).values + lam * algo.cost_q(obs, a)[0]).mean() / (1 + lam)
    sac.generator.set_state(state)
    row = sac.actor_step(obs, lambda act, values: lam * values["cost_q"][0], 1.0 / (1.0 + lam))
    assert row["actor_loss"] == pytest.approx(float(expected), rel=1e-6)
    assert sac.temperature.value != alpha  # the temperature stepped too


def test_seeded_runs_are_identical():
    out = []
    for _ in range(2):
        torch.manual_seed(5)
        algo = make()
        stats, _ = run(algo, 3, seed=5)
        out.append((stats, all_params(algo)))
    for sa, sb in zip(out[0][0], out[1][0]):
        assert sa == pytest.approx(sb, nan_ok=True, rel=0, abs=0)
    assert all(torch.equal(out[0][1][k], out[1][1][k]) for k in out[0][1])


@pytest.mark.parametrize("multiplier", ["pid", "log"])
def test_state_dict_round_trip_then_an_identical_next_update(multiplier):
    torch.manual_seed(1)
    a = make(multiplier=multiplier, cost_critics=2)
    _, col = run(a, 3, seed=1)
    batch = col.rollout(a, 50)
    state = through_file(a.state_dict())
    torch.manual_seed(99)  # a different global RNG: the algorithm carries its own
    b = make(multiplier=multiplier, cost_critics=2)
    b.load_state_dict(state)
    pa, pb = all_params(a), all_params(b)
    assert pa.keys() == pb.keys() and all(torch.equal(pa[k], pb[k]) for k in pa)
    sa, sb = a.update(batch), b.update(batch)
    assert sa == pytest.approx(sb, nan_ok=True) and not math.isnan(sa["value_loss"])
    pa, pb = all_params(a), all_params(b)
    assert all(torch.equal(pa[k], pb[k]) for k in pa)
    obs = np.random.default_rng(0).normal(size=(4, 2)).astype(np.float32)
    np.testing.assert_array_equal(a.explore(obs)[0], b.explore(obs)[0])


def test_the_reference_defaults_for_safety_gym():
    """α starts at FSRL's 0.005 (Safety Gym pays 0.01–0.03 a step: α = 1 kept the policy near
    uniform), the multiplier is the PID form, WCSAC takes 0.25 updates per env step (the SDAC
    repository's 4 processes × 100 updates per 100 local steps)."""
    from corkit.algos.sac_lag import SACLagConfig
    from corkit.algos.wcsac import WCSACConfig

    c = SACLagConfig()
    assert (c.alpha_init, c.alpha_lr, c.multiplier) == (0.005, 3e-4, "pid")
    assert (c.pid_kp, c.pid_ki, c.pid_kd) == (0.05, 0.0005, 0.1)
    assert WCSACConfig().updates_per_step == 0.25


def test_the_pid_multiplier_answers_a_falling_cost_at_once_where_log_adam_keeps_rising():
    """Episode costs 60 for 30 episodes, then 10 (budget 25), one multiplier step per episode
    as SAC-Lag steps it. The PID λ drops on the first measurement under the budget (to 0: the
    proportional term outweighs the integral); the log-space Adam λ, with its momentum, was
    still rising 10 episodes later (the lag the review measured)."""
    from corkit.algos.lagrange import LagrangeMultiplier
    from corkit.algos.pid_lagrange import PIDLagrangeMultiplier

    pid, log = PIDLagrangeMultiplier(0.05, 0.0005, 0.1), LagrangeMultiplier(1.0, 3e-2)
    for cost in [60.0] * 30:
        pid.update(cost, 25.0)
        log.update(cost, 25.0)
    pid_high, log_high = pid.value, log.value
    pid_after = [pid.update(10.0, 25.0) for _ in range(10)]
    log_after = [log.update(10.0, 25.0) for _ in range(10)]
    assert pid_high > 0.5 and pid_after[0] == 0.0 and all(v == 0.0 for v in pid_after)
    assert log_after[0] > log_high and log_after[9] > log_high  # still above its level at the drop
