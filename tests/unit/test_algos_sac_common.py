"""The SAC family's shared pieces against hand computations and brute force; also the toy
CMDP rollout helper the other SAC/WCSAC test files import."""

import math

import numpy as np
import pytest
import torch

from corkit import envs
from corkit.algos.buffers import Rollout, episode_sums
from corkit.algos.lagrange import LagrangeMultiplier
from corkit.algos.pid_lagrange import PIDLagrangeMultiplier
from corkit.algos.offpolicy import Experience
from corkit.algos.sac_common import (EntropyTemperature, EpisodeCosts, QEnsemble, SACCore, polyak_update,
                                     soft_bellman_target)
from corkit.algos.sac_lag import SACLagConfig

pytestmark = pytest.mark.usefixtures("torch_one_thread")


# ----------------------------------------------------------------- helpers (imported elsewhere)
class ToyCollector:
    """Steps ``num_envs`` toy CMDPs with ``algo.explore`` into (T, N) Rollouts (autoreset)."""

    def __init__(self, num_envs: int = 2, seed: int = 0):
        self.envs = [envs.make("toy-cmdp") for _ in range(num_envs)]
        self.obs = np.stack([e.reset(seed=seed + i)[0] for i, e in enumerate(self.envs)])

    def rollout(self, algo, steps_per_env: int, cor: bool = False) -> Rollout:
        T, N = steps_per_env, len(self.envs)
        obs = np.zeros((T, N, 2), np.float32)
        next_obs = np.zeros_like(obs)
        actions = np.zeros((T, N, 1), np.float32)
        rewards, costs = np.zeros((T, N)), np.zeros((T, N))
        terminated, dones = np.zeros((T, N), bool), np.zeros((T, N), bool)
        for t in range(T):
            a, extras = algo.explore(self.obs)
            assert a.shape == (N, 1) and np.all(np.abs(a) <= 1.0) and isinstance(extras, dict)
            obs[t], actions[t] = self.obs, a
            for i, env in enumerate(self.envs):
                o2, r, term, trunc, info = env.step(a[i])
                next_obs[t, i], rewards[t, i], costs[t, i] = o2, r, info["cost"]
                terminated[t, i], dones[t, i] = term, term or trunc
                if term or trunc:
                    o2, _ = env.reset()
                self.obs[i] = o2
        if cor:  # a stand-in CoR in (0, 1) that depends on the state, shaped as the trainer does
            c = 1.0 / (1.0 + np.exp(-4.0 * obs[..., 0]))
            rewards, costs = rewards + 0.1 * c, costs + 0.01 * c
        return Rollout(obs, actions, rewards, costs, terminated, dones, next_obs)


def all_params(algo) -> dict[str, torch.Tensor]:
    return {f"{n}.{k}": v.clone() for n, m in algo.nets.items() for k, v in m.state_dict().items()}


# ----------------------------------------------------------------- soft Bellman target
def test_soft_bellman_target_matches_a_hand_computation():
    r = torch.tensor([1.0, -0.5, 2.0])
    term = torch.tensor([False, True, False])
    next_q = torch.tensor([3.0, 7.0, -1.0])
    next_logp = torch.tensor([-1.0, 0.5, 2.0])
    y = soft_bellman_target(r, term, next_q, next_logp, gamma=0.9, alpha=0.2)
    # 1 + 0.9·(3 + 0.2) ; terminal: the reward alone ; 2 + 0.9·(−1 − 0.4)
    torch.testing.assert_close(y, torch.tensor([1.0 + 0.9 * 3.2, -0.5, 2.0 + 0.9 * (-1.4)]))
    y_cost = soft_bellman_target(r, term, next_q, next_logp, gamma=0.9, alpha=0.0)
    torch.testing.assert_close(y_cost, torch.tensor([1.0 + 2.7, -0.5, 2.0 - 0.9]))


# ----------------------------------------------------------------- polyak
def test_polyak_update_is_exact_and_leaves_the_source_alone():
    torch.manual_seed(0)
    src, tgt = QEnsemble(3, 1, (4,), 2), QEnsemble(3, 1, (4,), 2)
    before_t = {k: v.clone() for k, v in tgt.state_dict().items()}
    before_s = {k: v.clone() for k, v in src.state_dict().items()}
    polyak_update(tgt, src, 0.25)
    for k, v in tgt.state_dict().items():
        torch.testing.assert_close(v, 0.75 * before_t[k] + 0.25 * before_s[k], rtol=0, atol=1e-7)
        assert torch.equal(src.state_dict()[k], before_s[k])
    # Exactly representable values: the result is exact, bit for bit.
    with torch.no_grad():
        for p in tgt.parameters():
            p.fill_(1.0)
        for p in src.parameters():
            p.fill_(3.0)
    polyak_update(tgt, src, 0.25)
    assert all(torch.equal(p, torch.full_like(p, 1.5)) for p in tgt.parameters())
    polyak_update(tgt, src, 1.0)  # τ = 1 copies
    assert all(torch.equal(p, torch.full_like(p, 3.0)) for p in tgt.parameters())


# ----------------------------------------------------------------- temperature
@pytest.mark.parametrize("entropy, direction", [(-3.0, +1), (1.0, -1)])
def test_temperature_moves_towards_its_target_entropy(entropy, direction):
    temp = EntropyTemperature(init=0.5, lr=0.05, target_entropy=-1.0)
    logp = torch.full((64,), -entropy)
    values = [temp.value] + [temp.update(logp) for _ in range(20)]
    steps = np.sign(np.diff(values))
    assert np.all(steps == direction)  # entropy below target: α up; above: α down
    assert temp.value > 0


def test_temperature_state_round_trip():
    a, b = EntropyTemperature(1.0, 0.01, -2.0), EntropyTemperature(1.0, 0.01, -2.0)
    for _ in range(3):
        a.update(torch.randn(8))
    b.load_state_dict(a.state_dict())
    logp = torch.randn(8)
    assert a.update(logp) == b.update(logp)


# ----------------------------------------------------------------- actor
def test_policy_samples_are_reparameterised_with_the_change_of_variables_log_prob():
    torch.manual_seed(0)
    sac = SACCore(3, 2, SACLagConfig(hidden_sizes=(8,)))
    obs = torch.randn(5, 3)
    a, logp = sac.sample_policy(obs, torch.Generator().manual_seed(1))
    assert a.shape == (5, 2) and torch.all(a.abs() < 1)
    # log π(a) = log N(u; μ, σ) − Σ log(1 − tanh² u), u = atanh(a), by torch.distributions
    mean, log_std = sac.actor(obs)
    u = torch.atanh(a)
    brute = torch.distributions.Normal(mean, log_std.exp()).log_prob(u).sum(-1) - torch.log(1 - a**2).sum(-1)
    torch.testing.assert_close(logp, brute, rtol=1e-4, atol=1e-4)
    a.sum().backward()  # gradients reach the policy through the sample
    assert all(p.grad is not None and torch.any(p.grad != 0) for p in sac.actor.parameters())
    a2, _ = sac.sample_policy(obs, torch.Generator().manual_seed(1))
    torch.testing.assert_close(a2, a.detach())  # same generator state, same sample


# ----------------------------------------------------------------- multipliers
def test_pid_multiplier_rises_with_violation_and_never_goes_negative():
    pid = PIDLagrangeMultiplier(kp=0.05, ki=0.0005, kd=0.1)
    rising = [pid.update(c, 25.0) for c in (30.0, 35.0, 40.0)]
    assert rising[0] < rising[1] < rising[2]
    # a constant violation: once the derivative term is gone, the integral keeps λ rising
    steady = [pid.update(40.0, 25.0) for _ in range(10)]
    assert all(b > a for a, b in zip(steady[1:], steady[2:])) and steady[-1] > 0.05 * 15
    # hand computation of the first step: e = 5, I = 5, D = 5 → 0.25 + 0.0025 + 0.5
    assert PIDLagrangeMultiplier().update(30.0, 25.0) == pytest.approx(0.05 * 5 + 0.0005 * 5 + 0.1 * 5)
    falling = [pid.update(c, 25.0) for c in (0.0,) * 50]
    assert min(falling) >= 0.0 and falling[-1] == 0.0
    assert pid.integral == 0.0  # the integral is projected at 0: no banked safety


def test_multipliers_state_round_trip():
    for make in (lambda: PIDLagrangeMultiplier(), lambda: LagrangeMultiplier(1.0, 0.03)):
        a, b = make(), make()
        for c in (30.0, 10.0, 40.0):
            a.update(c, 25.0)
        b.load_state_dict(a.state_dict())
        assert a.update(33.0, 25.0) == b.update(33.0, 25.0)


# ----------------------------------------------------------------- episode costs
def brute_episode_sums(costs, dones, carry_cost, carry_len):
    sums, lengths = [], []
    T, N = costs.shape
    acc, length = list(carry_cost), list(carry_len)
    events = []
    for i in range(N):
        for t in range(T):
            acc[i] += costs[t, i]
            length[i] += 1
            if dones[t, i]:
                events.append((t, i, acc[i], length[i]))
                acc[i], length[i] = 0.0, 0
    events.sort()
    sums = [e[2] for e in events]
    lengths = [e[3] for e in events]
    return np.array(sums), np.array(lengths), np.array(acc), np.array(length)


def test_episode_sums_match_brute_force_across_rollouts():
    rng = np.random.default_rng(0)
    carry_c, carry_l = np.zeros(3), np.zeros(3)
    b_c, b_l = carry_c.copy(), np.zeros(3, np.int64)
    for _ in range(4):
        costs = rng.random((7, 3))
        dones = rng.random((7, 3)) < 0.25
        s = episode_sums(costs, dones, carry_c)          # carries updated in place
        l = episode_sums(np.ones((7, 3)), dones, carry_l)
        bs, bl, b_c, b_l = brute_episode_sums(costs, dones, b_c, b_l)
        np.testing.assert_allclose(s, bs)
        np.testing.assert_array_equal(l, bl)
        np.testing.assert_allclose(carry_c, b_c)
        np.testing.assert_array_equal(carry_l, b_l)


def test_episode_costs_pops_what_finished_and_round_trips():
    ep = EpisodeCosts()
    T, N = 4, 2
    z = np.zeros((T, N))
    dones = np.zeros((T, N), bool)
    dones[3, 0] = True
    r = Rollout(np.zeros((T, N, 2), np.float32), np.zeros((T, N, 1), np.float32), z, np.ones((T, N)),
                dones, dones, np.zeros((T, N, 2), np.float32))
    ep.add(r)
    assert ep.pop() == (4.0, 4.0) and ep.pop() is None
    dones2 = np.zeros((T, N), bool)
    dones2[1, 1] = True
    ep.add(Rollout(r.obs, r.actions, z, 2 * np.ones((T, N)), dones2, dones2, r.next_obs))
    assert ep.pop() == (4.0 + 2 * 2.0, 6.0)  # env 1's episode spans both rollouts
    other = EpisodeCosts()
    other.load_state_dict(ep.state_dict())
    assert other.mean_length == ep.mean_length == 5.0
    np.testing.assert_array_equal(other.carry_cost, ep.carry_cost)


# ----------------------------------------------------------------- experience
def test_experience_warm_up_and_update_budget():
    exp = Experience(2, 1, capacity=1000, warmup_steps=250, updates_per_step=0.5)
    col = ToyCollector(2)

    class Random:
        def explore(self, obs):
            return np.zeros((len(obs), 1), np.float32), {}

    dues = [exp.add(col.rollout(Random(), 50)) for _ in range(4)]  # 100 steps each
    assert dues == [0, 0, 50, 50]  # warm-up ends after 300 ≥ 250 steps
    exp2 = Experience(2, 1, capacity=1000, warmup_steps=0, updates_per_step=0.3)
    dues = [exp2.add(col.rollout(Random(), 5)) for _ in range(3)]  # 10 steps → 3 updates each
    assert dues == [3, 3, 3] and exp2.credit == pytest.approx(0.0, abs=1e-9)
    dues = [exp2.add(col.rollout(Random(), 1)) for _ in range(4)]  # 2 steps → 0.6 each: carry
    assert dues == [0, 1, 0, 1]
    gen = torch.Generator().manual_seed(0)
    batch = exp2.sample(16, gen)
    assert set(batch) >= {"obs", "actions", "rewards", "costs", "terminated", "next_obs"}
    copy = Experience(2, 1, capacity=1000, warmup_steps=0, updates_per_step=0.3)
    copy.load_state_dict(exp2.state_dict())
    assert copy.env_steps == exp2.env_steps and copy.credit == exp2.credit and len(copy.replay) == len(exp2.replay)
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    b1, b2 = exp2.sample(8, g1), copy.sample(8, g2)
    assert all(torch.equal(b1[k], b2[k]) for k in b1)
    assert math.isinf(EpisodeCosts().mean_length)
