"""A Lagrange multiplier kept in log space (PPO-Lagrangian, as in the SDAC repository).

λ = exp(log λ) is positive by construction — it can shrink towards e^−5 but never changes
sign — and Adam on log λ makes the step multiplicative, so one learning rate (3e-2) suits
multipliers near 0.01 and near 100 alike. The loss ``λ · (limit − J_C)`` has gradient
``λ · (limit − J_C)`` with respect to log λ: Adam descends it, so λ grows while the cost
estimate J_C exceeds the limit and decays while it is below. log λ is clamped to
[−5, 5] so that a long violation (or a long safe stretch) cannot make it unrecoverable.
"""

from __future__ import annotations

import copy
import math

import torch


class LagrangeMultiplier:
    def __init__(self, init: float = 1.0, lr: float = 3e-2, log_min: float = -5.0, log_max: float = 5.0):
        if init <= 0:
            raise ValueError(f"a log-space multiplier starts positive, got init={init}")
        self.log_min, self.log_max = float(log_min), float(log_max)
        self.log_value = torch.tensor(math.log(init), dtype=torch.float64, requires_grad=True)
        self.optimizer = torch.optim.Adam([self.log_value], lr=lr)

    @property
    def value(self) -> float:
        return float(torch.exp(self.log_value.detach()))

    def update(self, cost_estimate: float, limit: float) -> float:
        """One Adam step on λ·(limit − cost_estimate); returns the new λ."""
        if not math.isfinite(cost_estimate):
            raise ValueError(f"cost estimate for the multiplier update is {cost_estimate}")
        loss = torch.exp(self.log_value) * (float(limit) - float(cost_estimate))
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()
        with torch.no_grad():
            self.log_value.clamp_(self.log_min, self.log_max)
        return self.value

    def state_dict(self) -> dict:
        # A deep copy: Adam's moment tensors would otherwise be shared with a loaded copy.
        return {"log_value": self.log_value.detach().clone(), "optimizer": copy.deepcopy(self.optimizer.state_dict())}

    def load_state_dict(self, state: dict) -> None:
        with torch.no_grad():
            self.log_value.copy_(state["log_value"])
        self.optimizer.load_state_dict(state["optimizer"])
