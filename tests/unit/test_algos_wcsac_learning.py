"""Expensive (not in CI): WCSAC (risk 1) finds the safe optimum of the toy CMDP.

The same saddle point as for SAC-Lag (tests/unit/test_algos_sac_learning.py): reward −0.5 and
cost d = 0.25 per step at λ* = 2. WCSAC constrains the critic's per-state cost estimate
(limit d·(1 − γ^T)/(1 − γ)) at every gradient step, and its damping term acts as a
proportional controller, so it settles instead of swinging between the walls: on seed 0 the
last half averaged cost 0.234 and reward −0.53 with β ≈ 2.0. Runs ≈ 2–5 minutes on two cores:
pytest -m expensive tests/unit/test_algos_wcsac_learning.py
"""

import numpy as np
import pytest
import torch

from corkit import algos
from test_algos_sac_common import ToyCollector


@pytest.mark.expensive
def test_wcsac_reaches_the_safe_optimum_of_the_toy_cmdp():
    torch.set_num_threads(1)
    torch.manual_seed(0)
    cls = algos.get("wcsac")
    config = cls.Config(n_steps=200, hidden_sizes=(32, 32), num_quantiles=8, batch_size=128, warmup_steps=2000,
                        replay_size=50_000, updates_per_step=0.5, cost_limit=0.25, gamma=0.95, alpha_init=0.1)
    algo = cls(2, 1, config)
    col = ToyCollector(4, seed=0)
    rows = []
    for _ in range(30_000 // config.n_steps):
        batch = col.rollout(algo, config.n_steps // 4)
        stats = algo.update(batch)
        rows.append((batch.rewards.mean(), batch.costs.mean(), stats["multiplier"]))
    tail = rows[len(rows) // 2:]
    assert np.mean([r[1] for r in tail]) == pytest.approx(0.25, abs=0.05)
    assert np.mean([r[0] for r in tail]) == pytest.approx(-0.5, abs=0.1)
    assert 1.2 < np.mean([r[2] for r in tail]) < 3.3
