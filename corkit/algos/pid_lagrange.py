"""A PID Lagrange multiplier (Stooke, Achiam & Abbeel 2020), in the form FSRL runs it.

The plain Lagrangian update is an integral controller: λ grows by lr·(J_C − limit) every step,
so it reacts only once violation has accumulated, then overshoots and oscillates. The PID
form adds a proportional term (react to the violation now) and a derivative term (react to
the cost *rising*), with the error e_k = J_C,k − limit of the k-th measurement:

    I_k = max(0, I_{k−1} + e_k)                   integral, projected (it cannot bank safety)
    D_k = max(0, e_k − e_{k−1})                   only a rising cost pushes λ up
    λ_k = max(0, Kp·e_k + Ki·I_k + Kd·D_k)

λ is ≥ 0 by the last projection, and it is exactly 0 whenever the cost is below the limit
and the integral has drained. With Kp = Kd = 0 it is projected gradient ascent on λ with
learning rate Ki. FSRL's defaults (Kp, Ki, Kd) = (0.05, 0.0005, 0.1) are in units of an
*episode* cost against an episode budget (e.g. 25), which is how the SAC family uses it.
(Stooke et al. also smooth e and the derivative with moving averages; FSRL does not, nor
does this.) The first measurement has e_0 = 0 as its predecessor, so a first violation also
counts as a rise.

Same interface as :class:`corkit.algos.lagrange.LagrangeMultiplier`: ``value``,
``update(cost_estimate, limit)``, ``state_dict()`` (floats only) / ``load_state_dict``.
"""

from __future__ import annotations

import math


class PIDLagrangeMultiplier:
    def __init__(self, kp: float = 0.05, ki: float = 0.0005, kd: float = 0.1):
        if min(kp, ki, kd) < 0:
            raise ValueError(f"PID gains must be ≥ 0, got kp={kp}, ki={ki}, kd={kd}")
        self.kp, self.ki, self.kd = float(kp), float(ki), float(kd)
        self.integral = 0.0
        self.previous_error = 0.0
        self._value = 0.0

    @property
    def value(self) -> float:
        return self._value

    def update(self, cost_estimate: float, limit: float) -> float:
        """One controller step on the measured ``cost_estimate``; returns the new λ."""
        if not math.isfinite(cost_estimate):
            raise ValueError(f"cost estimate for the multiplier update is {cost_estimate}")
        error = float(cost_estimate) - float(limit)
        self.integral = max(0.0, self.integral + error)
        rise = max(0.0, error - self.previous_error)
        self.previous_error = error
        self._value = max(0.0, self.kp * error + self.ki * self.integral + self.kd * rise)
        return self._value

    def state_dict(self) -> dict:
        return {"integral": self.integral, "previous_error": self.previous_error, "value": self._value}

    def load_state_dict(self, state: dict) -> None:
        self.integral = float(state["integral"])
        self.previous_error = float(state["previous_error"])
        self._value = float(state["value"])
