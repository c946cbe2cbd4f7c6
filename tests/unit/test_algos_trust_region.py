"""Conjugate gradient, Fisher-vector products, the closed-form CPO/TRC dual and the line search."""

import math

import numpy as np
import pytest
import torch

from corkit.algos import trust_region as tr
from corkit.algos.nets import GaussianPolicy, gaussian_kl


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
