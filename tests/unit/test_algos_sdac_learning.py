"""Expensive (not in CI): SDAC finds the safe optimum of the toy CMDP.

The toy's reward x and cost (x + 1)/2 are linear in the position, so Q_c = (Q_r + 1/(1 − γ))/2
and ∂Q_c/∂a = ½·∂Q_r/∂a in every state: any combination g − ν·b of the two gradients pushes
every state the same way, and no step of this family can make "go to x* = −0.5 and stay" a
fixed point. Like the Lagrangian methods (``test_algos_learning.py``), SDAC reaches the
constrained optimum (reward −0.5, cost d = 0.25 per step) as an average of its iterates: the
closed-form step swings the policy between recovery and the reward step around the
constraint. The test checks the time-averaged reward and cost of the collected data over
the second half of training (a random policy costs 0.5, the unconstrained optimum 1.0). A
short replay (5 updates' worth) keeps the batch's states close to the current policy's, so
the constraint is judged where the policy now goes; with 12 updates' worth the average cost
overshot (0.30 and 0.33 for two seeds). Measured with this setting: seeds 0/1/2 gave cost 0.226 /
0.265 / 0.324 and reward −0.548 / −0.471 / −0.353 (seed 2 at the edge of the
tolerances).
Runs ≈ 2 minutes of CPU (4–5 on a busy two-core machine):  pytest -m expensive tests/unit/test_algos_sdac_learning.py
"""

import numpy as np
import pytest
import torch

from corkit.algos.sdac import SDAC, SDACConfig
from test_algos_sdac import ToyCollector


@pytest.mark.expensive
def test_sdac_reaches_the_safe_optimum_of_the_toy_cmdp():
    torch.set_num_threads(1)
    torch.manual_seed(0)
    config = SDACConfig(n_steps=400, batch_size=2000, replay_size=8000, warmup_steps=2000, hidden_sizes=(64, 64),
                        n_quantiles=10, n_target_quantiles=20, max_kl=0.002, gamma=0.95, cost_limit=0.25)
    algo, collector = SDAC(2, 1, config), ToyCollector(num_envs=4, seed=0)
    history = []
    for _ in range(200):
        rollout = collector.collect(algo, config.n_steps // 4)
        algo.update(rollout)
        history.append((rollout.rewards.mean(), rollout.costs.mean()))
    reward, cost = np.mean(history[100:], axis=0)
    assert cost == pytest.approx(0.25, abs=0.08)     # meets d = 0.25 on average
    assert reward == pytest.approx(-0.5, abs=0.15)   # the safe optimum's reward (unconstrained: +1)
