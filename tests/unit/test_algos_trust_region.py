"""Conjugate gradient, Fisher-vector products, the closed-form CPO/TRC dual and the line search."""

import math

import numpy as np
import pytest
import torch

from corkit.algos import trust_region as tr
from corkit.algos.nets import GaussianPolicy, gaussian_kl


pytestmark = pytest.mark.usefixtures("torch_one_thread")


def test_conjugate_gradient_solves_a_known_spd_system():
    rng = np.random.default_rng(0)
    m = rng.normal(size=(6, 6))
    A = torch.tensor(m @ m.T + 6 * np.eye(6))
    b = torch.tensor(rng.normal(size=6))
    x = tr.conjugate_gradient(lambda v: A @ v, b, iters=10, residual_tol=1e-30)
    np.testing.assert_allclose(x.numpy(), np.linalg.solve(A.numpy(), b.numpy()), rtol=1e-9, atol=1e-12)
    x_default = tr.conjugate_gradient(lambda v: A @ v, b)  # stops once ||r||² ≤ 1e-12
    np.testing.assert_allclose(x_default.numpy(), x.numpy(), rtol=1e-4)
    # In exact arithmetic CG on an n-dim system converges in n steps; two steps are not enough here.
    x2 = tr.conjugate_gradient(lambda v: A @ v, b, iters=2)
    assert np.linalg.norm(x2.numpy() - np.linalg.solve(A.numpy(), b.numpy())) > 1e-4


def test_flat_params_round_trip_and_size_check():
    net = GaussianPolicy(3, 2, (4,))
    params = list(net.parameters())
    flat = tr.flat_params(params)
    tr.set_flat_params(params, flat * 2)
    np.testing.assert_allclose(tr.flat_params(params).numpy(), (flat * 2).numpy())
    with pytest.raises(ValueError, match="parameters need"):
        tr.set_flat_params(params, torch.zeros(flat.numel() + 1))


def test_fisher_vector_product_equals_kl_hessian_times_v():
    torch.manual_seed(0)
    policy = GaussianPolicy(2, 2, (3,), log_std_init=-0.5)
    obs = torch.randn(7, 2)
    params = list(policy.parameters())
    names = [n for n, _ in policy.named_parameters()]
    shapes = [p.shape for p in params]
    theta0 = tr.flat_params(params).double()
    with torch.no_grad():
        old_mean, old_std = policy(obs)

    def kl_of(theta):
        chunks, offset = {}, 0
        for n, s in zip(names, shapes):
            k = int(np.prod(s))
            chunks[n] = theta[offset:offset + k].view(s).float()
            offset += k
        mean, std = torch.func.functional_call(policy, chunks, (obs,))
        return gaussian_kl(old_mean, old_std, mean, std).double()

    H = torch.autograd.functional.hessian(kl_of, theta0)
    v = torch.randn(theta0.numel())
    kl = gaussian_kl(old_mean, old_std, *policy(obs))
    fvp = tr.fisher_vector_product(kl, params, damping=0.01)
    np.testing.assert_allclose(fvp(v).numpy(), (H.float() @ v + 0.01 * v).numpy(), rtol=1e-4, atol=1e-6)
    # The product is reusable (graph retained) and linear.
    np.testing.assert_allclose(fvp(2 * v).numpy(), 2 * fvp(v).numpy(), rtol=1e-5, atol=1e-7)


# ----------------------------------------------------------------------- the dual
def _brute_force(H, g, b, c, delta, n_r=300, n_a=1440):
    """Best feasible objective on a dense grid of the trust-region ellipse (or, if none is
    feasible, the smallest constraint value), via x = R⁻ᵀu with ||u||² ≤ 2δ, H = RRᵀ."""
    R = np.linalg.cholesky(H)
    radius = np.sqrt(2 * delta) * np.sqrt(np.linspace(0, 1, n_r))
    ang = np.linspace(0, 2 * np.pi, n_a, endpoint=False)
    u = np.stack([np.outer(radius, np.cos(ang)).ravel(), np.outer(radius, np.sin(ang)).ravel()], 1)
    x = np.linalg.solve(R.T, u.T).T
    obj, con = x @ g, c + x @ b
    feasible = con <= 0
    if feasible.any():
        return "feasible", obj[feasible].max()
    return "infeasible", con.min()


def _grid_tol(H, v, delta):
    """Grid resolution error of a linear function vᵀx over the ellipse (1 % of its range)."""
    return 1e-2 * np.linalg.norm(v) * np.sqrt(2 * delta / np.linalg.eigvalsh(H).min())


def _closed_form(H, g, b, c, delta):
    Hinv = np.linalg.inv(H)
    x_g, x_b = torch.tensor(Hinv @ g), torch.tensor(Hinv @ b)
    q, r, s = g @ Hinv @ g, g @ Hinv @ b, b @ Hinv @ b
    step, sol = tr.constrained_step(x_g, x_b, q, r, s, c, delta)
    return step.numpy(), sol


CASES = {
    # name: (H, g, b, c, δ)
    "feasible-inactive": (np.array([[2.0, 0.3], [0.3, 1.0]]), np.array([1.0, 0.5]), np.array([0.1, 0.2]), -1.0, 0.01),
    "feasible-active": (np.array([[2.0, 0.3], [0.3, 1.0]]), np.array([1.0, 0.5]), np.array([1.0, 0.2]), -0.05, 0.01),
    "infeasible": (np.array([[1.0, -0.2], [-0.2, 0.5]]), np.array([0.2, 1.0]), np.array([1.0, 0.4]), 0.05, 0.01),
    "recovery": (np.array([[1.0, 0.0], [0.0, 3.0]]), np.array([0.5, -1.0]), np.array([0.3, 0.4]), 1.0, 0.01),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_closed_form_dual_matches_brute_force_in_each_regime(name):
    H, g, b, c, delta = CASES[name]
    step, sol = _closed_form(H, g, b, c, delta)
    assert sol.case_name == name
    assert 0.5 * step @ H @ step <= delta * (1 + 1e-6)  # inside the trust region
    kind, best = _brute_force(H, g, b, c, delta)
    if name == "recovery":
        assert kind == "infeasible"
        assert c + step @ b <= best + 1e-9  # no grid point violates less …
        assert c + step @ b == pytest.approx(best, abs=_grid_tol(H, b, delta))  # … and it is the minimum
    else:
        assert kind == "feasible"
        assert c + step @ b <= 1e-9
        assert step @ g >= best - 1e-9  # at least as good as every feasible grid point
        assert step @ g == pytest.approx(best, abs=_grid_tol(H, g, delta))


def test_closed_form_dual_matches_brute_force_on_random_problems():
    rng = np.random.default_rng(42)
    seen = set()
    for _ in range(60):
        m = rng.normal(size=(2, 2))
        H = m @ m.T + 0.2 * np.eye(2)
        g, b = rng.normal(size=2), rng.normal(size=2)
        c, delta = float(rng.normal(scale=0.2)), 0.01
        step, sol = _closed_form(H, g, b, c, delta)
        seen.add(sol.case)
        kind, best = _brute_force(H, g, b, c, delta, n_r=200, n_a=720)
        assert 0.5 * step @ H @ step <= delta * (1 + 1e-6)
        if kind == "feasible":
            assert sol.case != tr.RECOVERY
            assert c + step @ b <= 1e-8
            assert step @ g >= best - 1e-9
            assert step @ g == pytest.approx(best, abs=_grid_tol(H, g, delta))
        else:
            assert sol.case == tr.RECOVERY and c + step @ b <= best + 1e-9
            assert c + step @ b == pytest.approx(best, abs=_grid_tol(H, b, delta))
    assert seen == {tr.RECOVERY, tr.INFEASIBLE, tr.FEASIBLE_ACTIVE, tr.FEASIBLE_INACTIVE}


def test_no_cost_gradient_gives_the_trpo_step():
    x_g = torch.tensor([0.3, -0.4])
    step, sol = tr.constrained_step(x_g, torch.zeros(2), q=0.5, r=0.0, s=0.0, c=-1.0, max_kl=0.01)
    assert sol.case == tr.FEASIBLE_INACTIVE and sol.nu == 0.0
    np.testing.assert_allclose(step.numpy(), tr.trpo_step(x_g, 0.5, 0.01).numpy())
    np.testing.assert_allclose(step.numpy(), math.sqrt(2 * 0.01 / 0.5) * x_g.numpy())


def test_line_search_takes_the_first_accepted_fraction_or_restores():
    p = torch.nn.Parameter(torch.tensor([1.0, 1.0]))
    start = tr.flat_params([p])
    step = torch.tensor([1.0, 0.0])
    tried = []

    def accept():
        tried.append(float(p[0].detach()))
        return float(p[0].detach()) - 1.0 <= 0.6  # needs β ≤ 0.6: β = 1, 0.8, 0.64, 0.512 → 0.512
    ok, beta = tr.line_search([p], start, step, accept, decay=0.8)
    assert ok and beta == pytest.approx(0.8**3)
    assert tried == pytest.approx([2.0, 1.8, 1.64, 1.512])
    assert float(p[0].detach()) == pytest.approx(1.512)
    ok, beta = tr.line_search([p], start, step, lambda: False, decay=0.8, max_backtracks=4)
    assert not ok and beta == 0.0
    np.testing.assert_array_equal(p.detach().numpy(), start.numpy())


def test_a_tiny_cost_gradient_while_infeasible_still_takes_the_recovery_step():
    """s = bᵀH⁻¹b below 1e-8 used to short-cut to the reward step even when infeasible (c > 0);
    the linearised problem then has no feasible point, and the best the step can do is lower
    the cost as far as the trust region allows."""
    H, g, b, c, delta = np.eye(2), np.array([1.0, 0.0]), np.array([0.0, 3e-5]), 0.1, 0.01
    step, sol = _closed_form(H, g, b, c, delta)
    assert sol.case == tr.RECOVERY
    np.testing.assert_allclose(step, [0.0, -math.sqrt(2 * delta)], atol=1e-12)
    assert c + step @ b == pytest.approx(c - math.sqrt(2 * delta * (b @ b)), rel=1e-12)
    # While feasible, the same tiny gradient leaves the whole region feasible: the reward step.
    step, sol = _closed_form(H, g, b, -0.1, delta)
    assert sol.case == tr.FEASIBLE_INACTIVE
    np.testing.assert_allclose(step, [math.sqrt(2 * delta), 0.0], atol=1e-12)
    # No cost gradient at all: nothing lowers the cost, so the reward step (no division by 0).
    step, sol = tr.constrained_step(torch.tensor([1.0, 0.0]), torch.zeros(2), 1.0, 0.0, 0.0, 0.1, delta)
    assert sol.case == tr.FEASIBLE_INACTIVE and torch.isfinite(step).all()


def test_trpo_step_lies_on_the_kl_boundary_even_with_truncated_cg():
    """sqrt(2δ/q)·x with q = gᵀx equals sqrt(2δ/(xᵀAx))·x: a CG iterate x from 0 satisfies
    xᵀAx = gᵀx exactly (its residual is orthogonal to the Krylov space it lies in), so the
    step's quadratic KL ½ sᵀAs is δ however few iterations ran (A = H + damping·I)."""
    rng = np.random.default_rng(3)
    m = rng.normal(size=(8, 8))
    A = torch.tensor(m @ m.T + 0.01 * np.eye(8))
    g = torch.tensor(rng.normal(size=8))
    for iters in (2, 4, 10):
        x = tr.conjugate_gradient(lambda v: A @ v, g, iters=iters)
        assert float(x @ A @ x) == pytest.approx(float(g @ x), rel=1e-9)
        step = tr.trpo_step(x, float(g @ x), max_kl=0.001)
        assert 0.5 * float(step @ A @ step) == pytest.approx(0.001, rel=1e-9)
        assert float(g @ step) > 0  # an ascent direction


def _policy_problem(seed=0, n=64):
    torch.manual_seed(seed)
    from corkit.algos.cpo import CPO, CPOConfig

    algo = CPO(2, 1, CPOConfig(hidden_sizes=(8,), max_kl=0.01))
    obs = torch.randn(n, 2)
    with torch.no_grad():
        mean, std = algo.policy(obs)
        actions = mean + std * torch.randn_like(mean)
    adv = torch.randn(n)
    adv = (adv - adv.mean()) / adv.std()
    cost_adv = torch.randn(n) + 0.8 * adv  # cost and reward partly aligned: they trade off
    cost_adv -= cost_adv.mean()
    return algo, obs, actions, adv, cost_adv


@pytest.mark.parametrize("c_target", [-50.0, -0.01, 0.05, 50.0])
def test_trust_region_step_line_search_enforces_each_cases_acceptance_rule(c_target):
    """After the step: KL ≤ max_kl always; feasible cases (2, 3) improve the surrogate and end
    at or below the limit; infeasible cases (0, 1) do not raise the cost surrogate."""
    algo, obs, actions, adv, cost_adv = _policy_problem()
    base = 10.0
    algo.config.cost_limit = (base - c_target) * (1 - algo.config.gamma)  # limit = base − c_target
    with torch.no_grad():
        old_mean, old_std = algo.policy(obs)
        old_logp = torch.distributions.Normal(old_mean, old_std).log_prob(actions).sum(-1)

    def cost_surrogate(ratio):
        return base + (ratio * cost_adv).mean()

    stats = algo.trust_region_step(obs, actions, adv, cost_surrogate)
    assert stats["step_accepted"] == 1.0
    with torch.no_grad():
        mean, std = algo.policy(obs)
        ratio = torch.exp(torch.distributions.Normal(mean, std).log_prob(actions).sum(-1) - old_logp)
        kl = float(gaussian_kl(old_mean, old_std, mean, std))
    objective, cost = float((ratio * adv).mean()), float(cost_surrogate(ratio))
    assert 0 < kl <= algo.config.max_kl
    limit = algo.config.limit
    if stats["case"] >= tr.FEASIBLE_ACTIVE:
        assert c_target < 0 and objective > float(adv.mean()) and cost <= limit + 1e-6
    else:
        assert c_target >= 0 and cost <= base + 1e-6
    if c_target == 50.0:
        assert stats["case"] == tr.RECOVERY and cost < base  # straight down the cost
    if c_target == -50.0:
        assert stats["case"] == tr.FEASIBLE_INACTIVE and stats["nu"] == 0.0
    if c_target == -0.01:
        assert stats["case"] == tr.FEASIBLE_ACTIVE and stats["nu"] > 0  # the constraint binds
    if c_target == 0.05:
        assert stats["case"] == tr.INFEASIBLE and cost < base


def test_solve_dual_refuses_non_finite_inputs_in_one_line():
    import math

    from corkit.errors import CorkitError

    for bad in ((math.nan, 1.0, 1.0, 0.1), (1.0, math.inf, 1.0, 0.1), (1.0, 1.0, math.nan, -0.1)):
        with pytest.raises(CorkitError, match="non-finite trust-region quantities"):
            tr.solve_dual(*bad, max_kl=0.01)


def test_a_tiny_cost_gradient_while_infeasible_takes_the_recovery_step():
    """CG's tolerance is relative: H⁻¹(εb) = ε·H⁻¹b however small ε, so an infeasible policy
    with a tiny cost gradient steps down the cost with KL δ instead of taking the reward step."""
    torch.manual_seed(0)
    m = torch.randn(6, 6, dtype=torch.float64)
    H = m @ m.T + 0.5 * torch.eye(6, dtype=torch.float64)
    g, b = torch.randn(6, dtype=torch.float64), torch.randn(6, dtype=torch.float64)
    x_b = tr.conjugate_gradient(lambda v: H @ v, b, iters=10)
    for eps in (1e-4, 1e-8, 1e-12):
        tiny = tr.conjugate_gradient(lambda v: H @ v, eps * b, iters=10)
        torch.testing.assert_close(tiny, eps * x_b, rtol=1e-9, atol=0.0)
    eps, delta, c = 1e-8, 0.01, 0.5  # over the limit by 0.5
    x_g = tr.conjugate_gradient(lambda v: H @ v, g, iters=10)
    x_tiny = tr.conjugate_gradient(lambda v: H @ v, eps * b, iters=10)
    q, r, s = float(g @ x_g), float(g @ x_tiny), float(eps * b @ x_tiny)
    step, sol = tr.constrained_step(x_g, x_tiny, q, r, s, c, delta)
    assert sol.case == tr.RECOVERY  # the linearised constraint cannot be met inside the region
    assert float(0.5 * step @ H @ step) == pytest.approx(delta, rel=1e-6)   # a full-size step …
    assert float(b @ step) < 0                                               # … down the cost
    assert tr.conjugate_gradient(lambda v: H @ v, torch.zeros(6, dtype=torch.float64)).abs().max() == 0.0
