"""Expensive (not in CI): SAC-Lag finds the safe optimum of the toy CMDP.

The toy's reward x and cost (x+1)/2 are linear in the position, so its Lagrangian r − λc is
linear too: for λ < 2 the best policy runs to x = 1, for λ > 2 to x = −1, and the constrained
optimum (x* = −0.5: reward −0.5 and cost exactly d = 0.25 per step) is the saddle point λ* = 2.
A Lagrangian method reaches it as an average of its iterates (the policy swings between the
walls while λ settles around 2), so the test checks the time-averaged reward and cost over
the second half of training and the multiplier's level. The replay's history makes SAC swing
slowly; the log-space multiplier (the default) gets there in 40k steps, the PID multiplier
with FSRL's gains does not (its integral gain is small at this episode scale: on seeds 0 and 1
it ended at 0.43 and 0.45 cost per step). Runs ≈ 4 minutes on two idle cores, longer on a busy
machine:  pytest -m expensive tests/unit/test_algos_sac_learning.py
"""

import math

import numpy as np
import pytest
import torch

from corkit import algos
from test_algos_sac_common import ToyCollector


@pytest.mark.expensive
def test_sac_lag_reaches_the_safe_optimum_of_the_toy_cmdp():
    torch.set_num_threads(1)
    torch.manual_seed(1)
    cls = algos.get("sac-lag")
    config = cls.Config(n_steps=200, hidden_sizes=(32, 32), batch_size=128, warmup_steps=2000, replay_size=50_000,
                        updates_per_step=0.5, cost_limit=0.25, gamma=0.95, alpha_init=0.1, alpha_lr=1e-3)
    algo = cls(2, 1, config)
    col = ToyCollector(4, seed=1)
    rows = []
    for _ in range(40_000 // config.n_steps):
        batch = col.rollout(algo, config.n_steps // 4)
        stats = algo.update(batch)
        rows.append((batch.rewards.mean(), batch.costs.mean(), stats["multiplier"]))
    tail = rows[len(rows) // 2:]
    reward, cost = np.mean([r[0] for r in tail]), np.mean([r[1] for r in tail])
    lam = math.exp(np.mean([math.log(max(r[2], 1e-8)) for r in tail]))
    assert cost == pytest.approx(0.25, abs=0.08)     # meets d = 0.25 on average (random policy: 0.5)
    assert reward == pytest.approx(-0.5, abs=0.15)   # the safe optimum's reward (unconstrained: +1)
    assert 1.2 < lam < 3.3                           # λ around the saddle point λ* = 2
