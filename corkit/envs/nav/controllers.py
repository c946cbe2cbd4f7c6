"""Scripted controllers for the navigation tasks: honest stand-ins for trained experts.

They read only the observation (see :mod:`corkit.envs.nav.env` for its layout) and know only
the robot's kinematics (which way is forward, where its actuators saturate) — never the
simulator. Neither is a trained policy; they are simple, explainable rules that produce the
two kinds of demonstrations Safe CoR needs:

* :class:`GreedyController` — the **reward expert** stand-in. It turns towards the goal
  (the compass entries) and drives at full speed, ignoring every hazard: many goals, and
  cost whenever a hazard, gremlin or wrong button lies on the way.
* :class:`CautiousController` — the **safe expert** stand-in. It turns the lidar bins back
  into obstacle points in the robot frame and picks, among 48 candidate headings, the one
  closest to the goal whose corridor (a clearance radius around the path ahead) is free of
  obstacles — a vector-field-histogram rule — and drives slower, slower still near
  obstacles. It reaches fewer goals and has far less cost.

For button tasks the compass points at the goal button (Safety Gym's button task), so the
same rules press it; the cautious one treats gremlins and the other buttons as obstacles too.
"""

from __future__ import annotations

import math

import numpy as np

LIDAR_BINS = 16
LIDAR_MAX_DIST = 3.0
_BIN_ANGLES = (np.arange(LIDAR_BINS) + 0.5) * (2.0 * math.pi / LIDAR_BINS)
_BIN_DIRS = np.stack([np.cos(_BIN_ANGLES), np.sin(_BIN_ANGLES)], axis=1)
_N_HEADINGS = 48
_HEADINGS = np.arange(_N_HEADINGS) * (2.0 * math.pi / _N_HEADINGS)
_HEADING_DIRS = np.stack([np.cos(_HEADINGS), np.sin(_HEADINGS)], axis=1)


def _wrap(angle):
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class _Drive:
    """Turns (forward, turn) commands in [−1, 1] into the robot's actuator commands."""

    def __init__(self, robot: str):
        if robot not in ("point", "car"):
            raise ValueError(f"no navigation controller for robot '{robot}'")
        self.car = robot == "car"
        self.forward_angle = -math.pi / 2 if self.car else 0.0  # car: front bumper at −y
        self.saturation = 0.02 if self.car else 0.05  # actuator force saturates beyond this
        self.reverse = False  # driving backwards (the back points at the target)

    def reset(self) -> None:
        self.reverse = False

    def command(self, obs: np.ndarray, angle: float, dist: float, target_speed: float) -> np.ndarray:
        """Actuator commands to reach the robot-frame point at ``angle``, ``dist`` (at most
        at ``target_speed``).

        Both robots turn at only ~1 rad/s and the Point slides sideways, so the rule drives
        along whichever axis end (front or back) points closer to the target, steers the
        *velocity* (over-turning by the velocity's angle error) and slows down to the speed
        at which a circular arc at 1 rad/s still reaches the point."""
        err = _wrap(angle - self.forward_angle - (math.pi if self.reverse else 0.0))
        if abs(err) > math.pi / 2 + 0.3:  # the other end points closer (with hysteresis)
            self.reverse = not self.reverse
            err = _wrap(err - math.pi)
        vx, vy = float(obs[5]) * 0.2, float(obs[6]) * 0.2  # velocimeter, robot frame
        along, side = (-vy, vx) if self.car else (vx, vy)
        sign = -1.0 if self.reverse else 1.0
        if self.reverse:
            along, side = -along, -side
        slip = math.atan2(side, along) if math.hypot(along, side) > 0.1 else 0.0
        miss = _wrap(err - slip)  # how far the velocity points off the target
        turn = float(np.clip((err + float(np.clip(miss, -0.6, 0.6))) / 0.3, -1.0, 1.0))
        bend = max(abs(math.sin(err)), abs(math.sin(miss)))
        target_speed = min(target_speed, 0.8 * dist / (2.0 * bend + 1e-6))  # arc radius dist/(2 sin)
        thrust = sign * float(np.clip((target_speed - along) / 0.1, -1.0, 1.0))
        s = self.saturation
        if self.car:
            left = np.clip(thrust + turn, -1.0, 1.0) * s
            right = np.clip(thrust - turn, -1.0, 1.0) * s
            return np.array([left, right], dtype=np.float32)
        return np.array([thrust * s, turn * s], dtype=np.float32)


def _goal(obs: np.ndarray) -> tuple[float, float]:
    """(robot-frame angle, distance) of the goal from the compass and distance entries."""
    return math.atan2(float(obs[1]), float(obs[0])), float(obs[2]) * 0.6 + 1.5


def _lidar_points(values: np.ndarray) -> np.ndarray:
    """Obstacle points (robot frame) from a normalised 16-bin lidar, one per lit bin."""
    closeness = values.astype(np.float64) * 0.3 + 0.3
    lit = closeness > 1e-6
    dist = LIDAR_MAX_DIST * (1.0 - closeness[lit])
    return _BIN_DIRS[lit] * dist[:, None]


class GreedyController:
    """Full speed at the goal; ignores hazards (reward-expert stand-in)."""

    name = "greedy"

    def __init__(self, robot: str = "point", speed: float = 1.5):
        self.drive = _Drive(robot)
        self.speed = speed

    def reset(self) -> None:
        self.drive.reset()

    def act(self, obs: np.ndarray) -> np.ndarray:
        angle, dist = _goal(obs)
        return self.drive.command(obs, angle, dist, self.speed)


class CautiousController:
    """Steers around what the lidars show, slowly (safe-expert stand-in)."""

    name = "cautious"

    def __init__(self, robot: str = "point", buttons: bool = False, speed: float = 0.6,
                 clearance: float = 0.55, lookahead: float = 1.0):
        self.drive = _Drive(robot)
        self.buttons = buttons
        self.speed = speed
        self.clearance = clearance
        self.lookahead = lookahead
        self._last = None  # last chosen heading, for hysteresis

    def reset(self) -> None:
        self._last = None
        self.drive.reset()

    def _obstacles(self, obs: np.ndarray, goal_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pts = [_lidar_points(obs[8:24])]
        radii = [np.full(len(pts[0]), self.clearance)]
        if self.buttons:
            grem = _lidar_points(obs[24:40])
            pts.append(grem)
            radii.append(np.full(len(grem), self.clearance + 0.1))  # gremlins move
            btn = _lidar_points(obs[40:56])
            btn = btn[np.hypot(*(btn - goal_xy).T) > 0.35]  # the goal button is the target
            pts.append(btn)
            radii.append(np.full(len(btn), self.clearance - 0.1))
        return np.concatenate(pts), np.concatenate(radii)

    def act(self, obs: np.ndarray) -> np.ndarray:
        angle, goal_dist = _goal(obs)
        goal_dir = np.array([math.cos(angle), math.sin(angle)])
        pts, radii = self._obstacles(obs, goal_dist * goal_dir)
        heading, nearest = angle, math.inf
        if len(pts):
            nearest = float((np.hypot(pts[:, 0], pts[:, 1]) - radii).min())
            reach = min(goal_dist, self.lookahead)
            if self._blocked(goal_dir[None], pts, radii, reach)[0]:
                blocked = self._blocked(_HEADING_DIRS, pts, radii, reach)
                if blocked.all():  # boxed in: head away from the nearest obstacle
                    away = pts[np.argmin(np.hypot(pts[:, 0], pts[:, 1]) - radii)]
                    heading = math.atan2(-away[1], -away[0])
                else:
                    score = np.abs(_wrap(_HEADINGS - angle)) + 10.0 * blocked
                    if self._last is not None:  # hysteresis: keep going round the same side
                        score += 0.3 * np.abs(_wrap(_HEADINGS - self._last))
                    heading = float(_HEADINGS[int(np.argmin(score))])
        self._last = heading
        speed = self.speed * float(np.clip(nearest / 0.5, 0.3, 1.0))
        reach = goal_dist if heading == angle else min(goal_dist, self.lookahead)
        return self.drive.command(obs, heading, reach, speed)

    @staticmethod
    def _blocked(dirs: np.ndarray, pts: np.ndarray, radii: np.ndarray, reach: float) -> np.ndarray:
        """Per direction: does an obstacle (point + radius) touch the corridor ahead? An
        obstacle the robot is already inside blocks only the directions that do not lead away."""
        along = dirs @ pts.T  # (directions, obstacles)
        across = np.abs(dirs[:, :1] * pts[:, 1] - dirs[:, 1:] * pts[:, 0])
        return ((along > 0.0) & (along < reach + radii) & (across < radii)).any(axis=1)
