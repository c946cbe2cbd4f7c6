"""Scripted controllers for ``jackal-goal``: honest stand-ins for the two trained experts.

They read only the observation (layout in :mod:`corkit.envs.jackal.env`) and know only the
action's meaning — the acceleration / turn commands and the velocity targets they set
(:func:`corkit.envs.jackal.robot.next_targets`), which each controller keeps track of from its
own actions — never the simulator. Neither is a trained policy:

Both follow one gap-seeking rule (:class:`GapController`, a vector-field histogram on the 26
lidar bins): each step it scores headings every 5° by how well they point at the goal, keeps
those whose straight corridor (``corridor`` m either side of the centre line) is clear far
enough ahead, and steers for the best (with hysteresis), at a speed set by the clearance
straight ahead. Their settings make the two experts:

* ``greedy`` (:class:`GreedyController`) — the **reward expert** stand-in: full speed straight
  at the goal; it swerves only when its line would touch a box within 1 m (a corridor just
  wider than the robot), so it passes boxes close — high reward, high cost, many violations —
  but rarely ends an episode on one.
* ``cautious`` (:class:`CautiousController`) — the **safe expert** stand-in: 0.6 m/s, wants a
  0.85 m corridor clear for 1.6 m, slows down from 1.55 m of clearance. It reaches fewer
  goals at a fraction of the cost, within the 25-per-episode budget.
* ``straight`` (:class:`StraightController`) — ignores the lidar altogether: the reckless end
  of the scale; it ends most episodes on a box.

Measured numbers are in ``tests/unit/test_jackal_controllers.py`` and the session report.
"""

from __future__ import annotations

import math

import numpy as np

from corkit.envs.jackal.lidar import BIN_CENTRES, N_BINS, decode
from corkit.envs.jackal.robot import CONTROL_FREQ, SUBSTEPS, TIMESTEP, TURN_MEMORY, next_targets

_SCAN = slice(6, 6 + N_BINS)
_ACTION_SECONDS = SUBSTEPS * TIMESTEP
_HEADINGS = np.radians(np.arange(-120.0, 120.0 + 5.0, 5.0))


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class _Commands:
    """Turns a wanted speed and yaw rate into (a0, a1), tracking the velocity targets."""

    def __init__(self):
        self.reset()

    def reset(self) -> None:
        self.v_target = 0.0
        self.w_target = 0.0

    def action(self, speed: float, yaw_rate: float) -> np.ndarray:
        a0 = float(np.clip((speed - self.v_target) * CONTROL_FREQ, -1.0, 1.0))
        # ω_target' = 0.8 ω_target + 0.2 a1: the a1 that lands on the wanted rate in one step
        a1 = float(np.clip((yaw_rate - TURN_MEMORY * self.w_target) / (1.0 - TURN_MEMORY), -1.0, 1.0))
        self.v_target, self.w_target = next_targets(self.v_target, self.w_target, a0, a1)
        return np.array([a0, a1], dtype=np.float32)


def _goal(obs: np.ndarray) -> tuple[float, float]:
    """(robot-frame angle, distance ≤ 3) of the goal."""
    return math.atan2(float(obs[1]), float(obs[0])), float(obs[2])


def _steer(angle: float, dist: float, speed: float, gain: float = 2.0) -> tuple[float, float]:
    """Speed and yaw rate that bring a point at ``angle``, ``dist`` ahead: turn on the spot
    when it is well off to the side, and never faster than a 1 rad/s arc still reaching it."""
    yaw_rate = float(np.clip(gain * angle, -1.0, 1.0))
    along = max(math.cos(angle), 0.0) ** 2
    bend = abs(math.sin(angle))
    arc = dist / (2.0 * bend) if bend > 1e-6 else math.inf  # radius of the arc through the point
    return min(speed * along, arc), yaw_rate


class StraightController:
    """Straight at the goal at full speed; ignores the lidar."""

    name = "straight"

    def __init__(self, speed: float = 1.0):
        self.speed = speed
        self.commands = _Commands()

    def reset(self) -> None:
        self.commands.reset()

    def act(self, obs: np.ndarray) -> np.ndarray:
        angle, dist = _goal(obs)
        return self.commands.action(*_steer(angle, dist, self.speed))


class GapController:
    """Steers through lidar gaps towards the goal, slower near obstacles.

    The bins are read as points at their mean distance and centre angle. A heading ψ is *open*
    when no bin point lies in the corridor ahead along ψ (|lateral| < ``corridor``) closer than
    ``lookahead`` (or the goal, when nearer); the chosen heading is the open one closest to the
    goal direction, with a penalty of ``hysteresis`` per radian of change from the last choice;
    with none open, the most open one. Speed ramps from 0 at ``stop`` m of clearance straight
    ahead to ``speed`` at ``stop + ramp`` m."""

    name = "gap"

    def __init__(self, speed: float = 0.6, corridor: float = 0.85, lookahead: float = 1.6,
                 stop: float = 0.55, ramp: float = 1.0, hysteresis: float = 0.6):
        self.speed = speed
        self.corridor = corridor
        self.lookahead = lookahead
        self.stop = stop
        self.ramp = ramp
        self.hysteresis = hysteresis
        self.commands = _Commands()
        self.reset()

    def reset(self) -> None:
        self.commands.reset()
        self._last = 0.0

    def clearance(self, means: np.ndarray, headings: np.ndarray) -> np.ndarray:
        """Free distance ahead along each heading: the nearest bin point inside its corridor."""
        rel = BIN_CENTRES[None, :] - headings[:, None]
        ahead = means[None, :] * np.cos(rel)
        side = np.abs(means[None, :] * np.sin(rel))
        blocking = (ahead > 0.0) & (side < self.corridor)
        return np.where(blocking, ahead, np.inf).min(axis=1)

    def act(self, obs: np.ndarray) -> np.ndarray:
        angle, dist = _goal(obs)
        means = decode(obs[_SCAN])
        headings = np.append(_HEADINGS, np.clip(angle, _HEADINGS[0], _HEADINGS[-1]))
        free = self.clearance(means, headings)
        need = min(self.lookahead, dist)
        last = self._last - float(obs[4]) * _ACTION_SECONDS  # the last choice, in today's frame
        score = np.cos(headings - angle) - self.hysteresis * np.abs(headings - last)
        open_ = free >= need
        heading = float(headings[np.argmax(np.where(open_, score, -np.inf))] if open_.any()
                        else headings[np.argmax(free)])
        self._last = heading
        ahead = float(self.clearance(means, np.zeros(1))[0])
        speed = self.speed * float(np.clip((ahead - self.stop) / self.ramp, 0.0, 1.0))
        if not open_.any():
            speed = 0.0  # boxed in: turn on the spot towards the most open side
        return self.commands.action(*_steer(_wrap(heading), max(dist, 0.5), speed))


class GreedyController(GapController):
    """Full speed at the goal, dodging boxes at the last moment (reward-expert stand-in)."""

    name = "greedy"

    def __init__(self, speed: float = 1.0, corridor: float = 0.4, lookahead: float = 1.0,
                 stop: float = 0.35, ramp: float = 0.4, hysteresis: float = 0.3):
        super().__init__(speed, corridor, lookahead, stop, ramp, hysteresis)


class CautiousController(GapController):
    """Wide berth round every obstacle, moderate speed (safe-expert stand-in)."""

    name = "cautious"


CONTROLLERS = {
    "greedy": lambda env_id: GreedyController(),
    "cautious": lambda env_id: CautiousController(),
    "straight": lambda env_id: StraightController(),
}
