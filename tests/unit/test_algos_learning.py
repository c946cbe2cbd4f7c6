"""Expensive (not in CI): PPO-Lag finds the safe optimum of the toy CMDP.

The toy's reward x and cost (x+1)/2 are both linear in the position, so its Lagrangian
r − λc is linear too: for λ < 2 the best policy runs to x = 1, for λ > 2 to x = −1, and the
constrained optimum (x* = −0.5: reward −0.5 and cost exactly d = 0.25 per step) is the
saddle point λ* = dr/dc = 2. Lagrangian methods reach it as an average of their iterates
(the policy swings between the walls while λ settles around 2), so the test checks the
time-averaged reward and cost over the second half of training and the multiplier's level.
Runs ≈ 1–2 minutes on two cores:  pytest -m expensive tests/unit/test_algos_learning.py
"""

import math

import numpy as np
import pytest
import torch

from corkit.training import TrainConfig, train
from corkit.training import metrics


@pytest.mark.expensive
def test_ppo_lag_reaches_the_safe_optimum_of_the_toy_cmdp(tmp_path):
    torch.set_num_threads(1)
    over = {"n_steps": 1000, "hidden_sizes": [64, 64], "actor_lr": 1e-3, "critic_lr": 1e-3,
            "value_epochs": 50, "gamma": 0.95, "multiplier_lr": 0.05}
    run = train(TrainConfig(algo="ppo-lag", env_id="toy-cmdp", steps=120_000, out=str(tmp_path / "run"),
                            num_envs=4, tensorboard=False, checkpoint_every=1000, algo_overrides=over))
    rows = metrics.read(run / "metrics.csv")
    tail = rows[len(rows) // 2:]
    T = 50
    cost = np.mean([float(r["ep_cost"]) for r in tail]) / T
    reward = np.mean([float(r["ep_reward"]) for r in tail]) / T
    lam = math.exp(np.mean([math.log(float(r["multiplier"])) for r in tail]))
    assert cost == pytest.approx(0.25, abs=0.08)     # meets d = 0.25 on average (random policy: 0.5)
    assert reward == pytest.approx(-0.5, abs=0.15)   # the safe optimum's reward (unconstrained: +1)
    assert 1.2 < lam < 3.3                           # λ around the saddle point λ* = 2
