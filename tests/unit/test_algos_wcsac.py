"""WCSAC: IQN fractions, the CVaR against closed forms, the quantile Huber loss against brute
force, the multiplier, and the algorithm on the toy CMDP (± CoR, seeding, save/load)."""

import math
from statistics import NormalDist

import numpy as np
import pytest
import torch

from corkit import algos
from corkit.algos.trc import sigma_unit
from corkit.algos.wcsac import IQNCritic, SoftplusMultiplier, cvar, quantile_huber_loss, sample_fractions
from corkit.errors import CorkitError
from test_algos_sac_common import ToyCollector, all_params
from algo_helpers import through_file

pytestmark = pytest.mark.usefixtures("torch_one_thread")

TINY = dict(n_steps=100, hidden_sizes=(16, 16), batch_size=32, warmup_steps=100, replay_size=2000,
            updates_per_step=0.25, cost_limit=0.25, num_quantiles=8)


def make(**over):
    cls = algos.get("wcsac")
    return cls(2, 1, cls.Config(**{**TINY, **over}))


def run(algo, rollouts, seed=0, cor=False):
    col = ToyCollector(2, seed)
    return [algo.update(col.rollout(algo, 50, cor=cor)) for _ in range(rollouts)], col


# ----------------------------------------------------------------- fractions and CVaR
@pytest.mark.parametrize("risk", [1.0, 0.5, 0.1])
def test_fractions_partition_the_upper_tail(risk):
    taus, widths = sample_fractions(64, 20, torch.Generator().manual_seed(0), risk)
    torch.testing.assert_close(widths.sum(-1), torch.ones(64))
    assert torch.all(widths > 0.1 / (20 * 1.1) - 1e-7)  # U(0,1) + 0.1 keeps cells apart
    assert torch.all(taus.diff(dim=-1) > 0)
    assert torch.all(taus > 1 - risk) and torch.all(taus < 1)
    # midpoints: τ̂_i − (1 − α) = α·(w_1 + … + w_{i−1} + w_i/2)
    torch.testing.assert_close(taus, 1 - risk + risk * (widths.cumsum(-1) - widths / 2))


@pytest.mark.parametrize("risk", [1.0, 0.5, 0.25, 0.05])
def test_cvar_is_exact_for_a_uniform_cost_distribution(risk):
    # Z ~ U(a, b): F⁻¹(u) = a + (b − a)·u is linear, so the midpoint rule is exact on any partition:
    # CVaR_α = (1/α)∫_{1−α}^1 F⁻¹ = a + (b − a)·(1 − α/2).
    a, b = 2.0, 7.0
    taus, widths = sample_fractions(100, 5, torch.Generator().manual_seed(1), risk, torch.float64)
    got = cvar(a + (b - a) * taus, widths)
    torch.testing.assert_close(got, torch.full((100,), a + (b - a) * (1 - risk / 2), dtype=torch.float64),
                               rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("risk", [1.0, 0.5, 0.25])
def test_cvar_of_a_gaussian_matches_its_closed_form(risk):
    # Z ~ N(μ, σ²): CVaR_α = μ + σ·φ(Φ⁻¹(α))/α (TRC's σ_unit). The midpoint rule on 20 random
    # cells misses a little of the unbounded tail; averaged over draws it is within 1.5 %.
    mu, sigma = 3.0, 2.0
    taus, widths = sample_fractions(2000, 20, torch.Generator().manual_seed(2), risk, torch.float64)
    inv = torch.tensor(np.vectorize(NormalDist(mu, sigma).inv_cdf)(taus.numpy()))
    got = float(cvar(inv, widths).mean())
    assert got == pytest.approx(mu + sigma * sigma_unit(risk), rel=0.015)


# ----------------------------------------------------------------- quantile Huber loss
def brute_quantile_huber(pred, target, taus, widths, kappa):
    total = 0.0
    B, n = pred.shape
    for b in range(B):
        for i in range(n):
            for j in range(target.shape[1]):
                d = float(target[b, j]) - float(pred[b, i])
                h = 0.5 * d * d if abs(d) <= kappa else kappa * (abs(d) - 0.5 * kappa)
                total += float(widths[b, j]) * abs(float(taus[b, i]) - (1.0 if d < 0 else 0.0)) * h
    return total / (B * n)


@pytest.mark.parametrize("kappa", [1.0, 0.3])
def test_quantile_huber_loss_matches_brute_force(kappa):
    g = torch.Generator().manual_seed(3)
    pred, target = torch.randn(4, 5, generator=g) * 2, torch.randn(4, 6, generator=g) * 2
    taus, _ = sample_fractions(4, 5, g)
    _, widths = sample_fractions(4, 6, g)
    got = quantile_huber_loss(pred.double(), target.double(), taus.double(), widths.double(), kappa)
    assert float(got) == pytest.approx(brute_quantile_huber(pred, target, taus, widths, kappa), rel=1e-10)


def test_quantile_huber_loss_is_minimised_near_the_target_quantiles():
    # Free parameters at fixed fractions, fitted to samples of an exponential(1) distribution:
    # with a small κ the minimiser is close to the quantile −log(1 − τ).
    g = torch.Generator().manual_seed(4)
    target = -torch.log(1 - torch.rand(1, 4000, generator=g))
    widths = torch.full((1, 4000), 1 / 4000)
    taus = torch.tensor([[0.1, 0.3, 0.5, 0.7, 0.9]])
    q = torch.zeros(1, 5, requires_grad=True)
    opt = torch.optim.Adam([q], lr=0.05)
    for _ in range(600):
        loss = quantile_huber_loss(q, target, taus, widths, kappa=0.01)
        opt.zero_grad()
        loss.backward()
        opt.step()
    np.testing.assert_allclose(q.detach().numpy()[0], -np.log(1 - taus.numpy()[0]), atol=0.08)


def test_iqn_critic_shapes():
    net = IQNCritic(2, 1, (16, 8))
    taus, _ = sample_fractions(3, 7)
    assert net(torch.zeros(3, 2), torch.zeros(3, 1), taus).shape == (3, 7)
    assert IQNCritic(2, 1, (16,))(torch.zeros(3, 2), torch.zeros(3, 1), taus).shape == (3, 7)


# ----------------------------------------------------------------- multiplier
def test_softplus_multiplier_rises_above_the_limit_and_stays_positive():
    m = SoftplusMultiplier(lr=0.05)
    assert m.value == pytest.approx(math.log(2))
    up = [m.update(5.0, 2.5) for _ in range(20)]
    assert all(b > a for a, b in zip(up, up[1:]))
    down = [m.update(0.0, 2.5) for _ in range(500)]
    tail = down[20:]  # after Adam's momentum from the rise has turned
    assert all(b < a for a, b in zip(tail, tail[1:])) and down[-1] < 0.05 and min(down) > 0
    other = SoftplusMultiplier(lr=0.05)
    other.load_state_dict(m.state_dict())
    assert other.update(3.0, 2.5) == m.update(3.0, 2.5)


# ----------------------------------------------------------------- the algorithm
def test_registry_and_config_checks():
    assert "wcsac" in algos.names() and algos.get("wcsac").name == "wcsac"
    for over, match in ((dict(risk=0.0), "risk"), (dict(num_quantiles=0), "num_quantiles"),
                        (dict(damp_scale=-1.0), "damp_scale"), (dict(gamma=1.5), "gamma")):
        with pytest.raises(CorkitError, match=match):
            algos.get("wcsac").Config(**over)


@pytest.mark.parametrize("risk", [1.0, 0.5])
@pytest.mark.parametrize("cor", [False, True])
def test_updates_change_every_net_and_report_finite_stats(risk, cor):
    torch.manual_seed(0)
    algo = make(risk=risk, warmup_steps=150)
    before = all_params(algo)
    stats, _ = run(algo, 3, cor=cor)
    assert math.isnan(stats[0]["value_loss"])  # warm-up
    last = stats[-1]
    for key in ("value_loss", "cost_value_loss", "actor_loss", "entropy", "alpha", "multiplier", "cost_estimate",
                "damping"):
        assert math.isfinite(last[key]), key
    assert last["multiplier"] > 0
    after = all_params(algo)
    for name in ("policy", "q", "q_target", "cost_z", "cost_z_target"):
        assert any(not torch.equal(before[k], after[k]) for k in before if k.startswith(name + ".")), name
    assert algo.act(np.zeros((3, 2), np.float32)).shape == (3, 1)


def test_limit_is_the_discounted_budget_of_the_measured_episode_length():
    algo = make(gamma=0.9, cost_limit=0.25)
    assert algo.limit == pytest.approx(0.25 / 0.1)  # no episode finished yet: T = ∞
    run(algo, 1)  # 50-step episodes
    assert algo.limit == pytest.approx(0.25 * (1 - 0.9**50) / 0.1)


def test_multiplier_rises_when_the_cvar_exceeds_the_limit():
    torch.manual_seed(0)
    algo = make(cost_limit=0.0, warmup_steps=0)
    lams = [s["multiplier"] for s in run(algo, 4)[0]]
    assert all(b > a for a, b in zip(lams, lams[1:])) and min(lams) > 0


def test_seeded_runs_and_a_state_dict_round_trip_are_identical():
    results = []
    for _ in range(2):
        torch.manual_seed(6)
        algo = make(risk=0.5)
        results.append((run(algo, 3, seed=6), algo))
    (s1, col), a = results[0]
    (s2, _), _ = results[1]
    for x, y in zip(s1, s2):
        assert x == pytest.approx(y, nan_ok=True, rel=0, abs=0)
    batch = col.rollout(a, 50)
    torch.manual_seed(77)
    b = make(risk=0.5)
    b.load_state_dict(through_file(a.state_dict()))
    sa, sb = a.update(batch), b.update(batch)
    assert sa == pytest.approx(sb, nan_ok=True, rel=0, abs=0) and math.isfinite(sa["cost_value_loss"])
    pa, pb = all_params(a), all_params(b)
    assert all(torch.equal(pa[k], pb[k]) for k in pa)
