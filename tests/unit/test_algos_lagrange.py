"""The log-space Lagrange multiplier and TRC's σ_unit."""

import math
from statistics import NormalDist

import pytest

from corkit.algos.lagrange import LagrangeMultiplier
from corkit.algos.trc import sigma_unit


def test_multiplier_rises_while_cost_exceeds_the_limit_and_falls_below():
    lam = LagrangeMultiplier(init=1.0, lr=3e-2)
    values = [lam.update(cost_estimate=30.0, limit=25.0) for _ in range(10)]
    assert all(b > a for a, b in zip([1.0] + values, values))
    # Adam's first steps are ≈ lr in log space: λ ≈ e^(0.03·k).
    assert values[0] == pytest.approx(math.exp(0.03), rel=1e-3)
    high = lam.value
    down = [lam.update(cost_estimate=10.0, limit=25.0) for _ in range(40)]
    assert down[-1] < high and down[-1] < down[0]


def test_multiplier_is_never_negative_and_stays_in_its_clamp():
    lam = LagrangeMultiplier(init=0.5, lr=0.5)
    for _ in range(200):
        value = lam.update(cost_estimate=0.0, limit=25.0)
        assert value > 0.0
    assert value == pytest.approx(math.exp(-5.0))
    for _ in range(400):
        value = lam.update(cost_estimate=1e6, limit=25.0)
    assert value == pytest.approx(math.exp(5.0))
    with pytest.raises(ValueError, match="starts positive"):
        LagrangeMultiplier(init=0.0)
    with pytest.raises(ValueError, match="nan"):
        lam.update(float("nan"), 25.0)


def test_multiplier_state_round_trip_continues_identically():
    a = LagrangeMultiplier(init=2.0)
    for _ in range(5):
        a.update(40.0, 25.0)
    b = LagrangeMultiplier(init=0.1)
    b.load_state_dict(a.state_dict())
    assert b.value == a.value
    assert [a.update(20.0, 25.0) for _ in range(3)] == [b.update(20.0, 25.0) for _ in range(3)]


@pytest.mark.parametrize("alpha", [0.01, 0.125, 0.25, 0.5, 0.9])
def test_sigma_unit_is_phi_of_inverse_phi_over_alpha(alpha):
    n = NormalDist()
    assert sigma_unit(alpha) == pytest.approx(n.pdf(n.inv_cdf(alpha)) / alpha, rel=1e-12)


def test_sigma_unit_known_values_and_bad_levels():
    # α = 0.5: φ(0)/0.5 = 2/sqrt(2π); α = 1: the whole distribution, CVaR = mean.
    assert sigma_unit(0.5) == pytest.approx(2 / math.sqrt(2 * math.pi))
    assert sigma_unit(1.0) == 0.0
    assert sigma_unit(0.125) > sigma_unit(0.25) > sigma_unit(0.5)  # more risk-averse, larger margin
    # CVaR of N(0,1) at level α by numerical integration of the upper tail: E[X | X ≥ Φ⁻¹(1−α)].
    n, alpha = NormalDist(), 0.25
    lo = n.inv_cdf(1 - alpha)
    xs = [lo + i * 1e-3 for i in range(8000)]
    tail = sum(x * n.pdf(x) * 1e-3 for x in xs) / alpha
    assert sigma_unit(alpha) == pytest.approx(tail, rel=1e-3)
    for bad in (0.0, -0.1, 1.5):
        with pytest.raises(ValueError, match="risk level"):
            sigma_unit(bad)
