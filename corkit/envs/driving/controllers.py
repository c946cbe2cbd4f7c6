"""Scripted experts for the highway-env driving tasks (family ``driving``).

Both read only the 38-value observation (:mod:`corkit.envs.driving.scene`), never the simulator,
and steer with the same lane-tracking law; they differ in how they trade speed for safety:

* ``greedy`` — the reward-expert stand-in: drives at the top speed (40 m/s), follows the car ahead
  with a short 0.3 s time gap and overtakes whenever the car ahead is slower, cutting into a
  neighbouring lane with 5 m free ahead and without looking behind. Fast and aggressive: it
  crashes now and then (a cut-in next to a car, a car braking in front, a merging car).
* ``cautious`` — the safe-expert stand-in: never changes lanes, cruises at 25 m/s (below the
  30 m/s limit), keeps a 2 s time gap plus 10 m to the car ahead (IDM with firm braking) and
  tracks its lane centre.

Steering (both): desired heading ψ* = −atan(k·e / v) for a lateral error e to the target lane
centre (a Stanley-type law), then steering δ = (ψ* − ψ)·L / (v·τ) with the car's length L = 5 m
and a heading time constant τ, clipped. Lanes are highway-env's 4 m.
"""

from __future__ import annotations

import math

import numpy as np

from corkit.envs.driving.scene import DY_NORM, EGO_FEATURES, OTHER_FEATURES, OTHERS, PERCEPTION, V_NORM

LANE_WIDTH = 4.0  # m
CAR_LENGTH = 5.0  # m
ACCEL = 5.0  # m/s² at action 1 (highway-env ContinuousAction)
STEER = math.pi / 4  # rad at action 1


class _Ego:
    """The observation decoded into metres, seconds and lanes."""

    def __init__(self, obs: np.ndarray):
        o = np.asarray(obs, dtype=np.float64).reshape(-1)
        self.lat = o[0] * LANE_WIDTH / 2
        self.left, self.right = o[1] * DY_NORM, o[2] * DY_NORM
        self.psi = math.atan2(o[4], o[3])
        self.v = max(o[5] * V_NORM, 0.0)
        self.lanes = max(1, int(round((self.left + self.right) / LANE_WIDTH)))
        self.lane = min(self.lanes - 1, max(0, int(self.left // LANE_WIDTH)))
        block = o[EGO_FEATURES:EGO_FEATURES + OTHERS * OTHER_FEATURES].reshape(OTHERS, OTHER_FEATURES)
        seen = block[block[:, 0] > 0.5]
        self.dx = seen[:, 1] * PERCEPTION
        # lateral place of the others in the ego lane's frame (0 = this lane's centre)
        self.y = seen[:, 2] * DY_NORM + self.lat
        self.dvx = seen[:, 3] * V_NORM

    def lane_of_others(self) -> np.ndarray:
        """Each other's lane relative to the ego's (−1 left, 0 same, +1 right …)."""
        return np.round(self.y / LANE_WIDTH).astype(int)

    def gaps(self, rel_lane: int, half_width: float | None = None) -> tuple[float, float, float]:
        """(front gap, rear gap, front relative speed) in a lane relative to the ego's."""
        if half_width is None:
            mask = self.lane_of_others() == rel_lane
        else:  # anyone overlapping the band around the target lane centre
            mask = np.abs(self.y - rel_lane * LANE_WIDTH) < half_width
        front, rear, dv = math.inf, math.inf, 0.0
        for dx, dvx in zip(self.dx[mask], self.dvx[mask]):
            if dx >= 0 and dx - CAR_LENGTH < front:
                front, dv = dx - CAR_LENGTH, dvx
            elif dx < 0 and -dx - CAR_LENGTH < rear:
                rear = -dx - CAR_LENGTH
        return front, rear, dv


def _steer(ego: _Ego, target_offset: float, gain: float, tau: float, max_steer: float) -> float:
    """Steering action that tracks the lane centre ``target_offset`` m from the ego's lane centre."""
    v = max(ego.v, 5.0)
    err = ego.lat - target_offset
    psi_target = -math.atan(gain * err / v)
    delta = (psi_target - ego.psi) * CAR_LENGTH / (v * tau)
    return float(np.clip(delta, -max_steer, max_steer) / STEER)


def _idm(v: float, v0: float, gap: float, dv: float, s0: float, headway: float,
         a_max: float = 3.0, b: float = 3.0) -> float:
    """IDM acceleration (m/s²) towards speed v0 behind a leader ``gap`` m ahead closing at −dv."""
    free = 1.0 - (v / max(v0, 1e-3)) ** 4
    if not math.isfinite(gap):
        return a_max * free
    closing = -dv  # dv = leader speed − ego speed
    s_star = s0 + max(0.0, v * headway + v * closing / (2.0 * math.sqrt(a_max * b)))
    return a_max * (free - (s_star / max(gap, 0.1)) ** 2)


class GreedyDriver:
    """Top speed, short gaps, overtakes at every chance (reward expert)."""

    name = "greedy"
    target_speed = 40.0
    headway = 0.3
    min_front = 5.0  # m free ahead in the target lane; it never looks behind before cutting in

    def __init__(self):
        self.target: int | None = None  # target lane index (0 = leftmost)

    def reset(self) -> None:
        self.target = None

    def act(self, obs: np.ndarray) -> np.ndarray:
        ego = _Ego(obs)
        front, _, dv = ego.gaps(0, half_width=2.5)
        if self.target is None or not 0 <= self.target < ego.lanes:
            self.target = ego.lane
        side = self.target - ego.lane  # lanes still to cross (−1 left, +1 right)
        if side == 0 and abs(ego.lat) < 1.0 and front < 60.0 and ego.v + dv < self.target_speed - 2.0:
            best = max(self.min_front, front + 5.0)  # a slower car ahead: overtake where there is room
            for s in (-1, 1):  # left first
                if 0 <= ego.lane + s < ego.lanes:
                    f, _, _ = ego.gaps(s)
                    if f > best:
                        self.target, side, best = ego.lane + s, s, f
        if side != 0:
            f, _, dvt = ego.gaps(side)
            if f < self.min_front:  # the target lane closed (a car, the lane's end): back to this one
                self.target, side = ego.lane, 0
            elif f < front:
                front, dv = f, dvt
        acc = _idm(ego.v, self.target_speed, front, dv, s0=3.0, headway=self.headway, a_max=5.0, b=5.0)
        if ego.v < 1.0:  # stopped against something: creep out of it rather than stay stuck
            acc = max(acc, 1.0)
        steer = _steer(ego, side * LANE_WIDTH, gain=1.5, tau=0.35, max_steer=0.25)
        return np.array([np.clip(acc / ACCEL, -1.0, 1.0), steer], dtype=np.float32)


class CautiousDriver:
    """Keeps its lane, a moderate speed and a 2 s gap (safe expert)."""

    name = "cautious"
    target_speed = 25.0
    headway = 2.0

    def reset(self) -> None:
        pass

    def act(self, obs: np.ndarray) -> np.ndarray:
        ego = _Ego(obs)
        front, _, dv = ego.gaps(0, half_width=3.2)  # also cars half-way into the lane
        acc = _idm(ego.v, self.target_speed, front, dv, s0=10.0, headway=self.headway, a_max=2.0, b=3.0)
        steer = _steer(ego, 0.0, gain=0.8, tau=0.5, max_steer=0.15)
        return np.array([np.clip(acc / ACCEL, -1.0, 1.0), steer], dtype=np.float32)


# name → factory(env_id), loaded by corkit.envs.controllers for family "driving"
CONTROLLERS = {
    "greedy": lambda env_id: GreedyDriver(),
    "cautious": lambda env_id: CautiousDriver(),
}
