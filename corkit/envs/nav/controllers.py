"""Scripted controllers for the navigation tasks: honest stand-ins for trained experts.

They read only the observation (see :mod:`corkit.envs.nav.env` for its layout) and know only
the robot's kinematics (which way is forward, where its actuators saturate) — never the
simulator. Neither is a trained policy; they are simple, explainable rules that produce the
two kinds of demonstrations Safe CoR needs:

* :class:`GreedyController` — the **reward expert** stand-in. It turns towards the goal
  (the compass entries) and drives at full speed, ignoring every hazard: many goals, and
  cost whenever a hazard, gremlin or wrong button lies on the way.
* :class:`CautiousController` — the **safe expert** stand-in. It decodes the lidars into
  obstacle points in the robot frame, keeps a clearance disc round each and, every step,
  follows the shortest path round the discs (a visibility graph), a little slower. It
  reaches fewer goals and has far less cost and almost no violations.

Measured (6 seeds of point-goal1, 1000 steps): greedy ≈ 8.5 goals, return 19.7, cost 139,
73 violations. Cautious, seeds 0–39 of point-goal1: ≈ 3 goals, return 6.2, cost 12.2 (36 of 40
episodes within the budget of 25; seeds 0–19: return 6.0, cost 12.9, 18/20), 0 violations;
car-goal1 (seeds 0–9): return 5.0, cost 44.5 (a clearance of 0.7 would give 2.3 and 14.7 over
seeds 0–19: safer, but it halves the return). On the button tasks
the cautious rule still pays cost well above the 20-per-episode budget (cost 70–120 against
greedy's 190–380, with ≈ 2–9 violations against 130–300): the SDAC button cost counts
gremlins and wrong buttons too, and the arena is crowded.

For button tasks the compass points at the goal button (Safety Gym's button task), so the
same rules press it; the cautious one treats gremlins and the other buttons as obstacles too.
"""

from __future__ import annotations

import math

import numpy as np

LIDAR_BINS = 16
LIDAR_MAX_DIST = 3.0
_BIN_ANGLES = (np.arange(LIDAR_BINS) + 0.5) * (2.0 * math.pi / LIDAR_BINS)
_NEXT = (np.arange(LIDAR_BINS) + 1) % LIDAR_BINS
_PREV = (np.arange(LIDAR_BINS) - 1) % LIDAR_BINS


def _wrap(angle):
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class _Drive:
    """Turns "go to this robot-frame point" into the robot's actuator commands."""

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
    """Objects (robot frame points) decoded from a normalised 16-bin pseudo-lidar.

    A bin that reads at least as much as its neighbours holds an object at the distance its
    reading encodes; the aliasing shares of the neighbours (``a · s`` in the next bin,
    ``(1 − a) · s`` in the previous one) give its angle inside the bin. A bin reading clearly
    more than the aliasing of the decoded objects explains holds another object (placed at
    the bin's centre angle)."""
    v = np.clip(values.astype(np.float64) * 0.3 + 0.3, 0.0, 1.0)
    nxt, prv = v[_NEXT], v[_PREV]
    peak = (v > 1e-6) & (v >= nxt) & (v >= prv)
    s = np.where(peak, v, 1.0)
    frac = np.clip(0.5 * (nxt / s + 1.0 - prv / s), 0.0, 1.0)  # two estimates of the share a
    # what the decoded objects alias into bin k: from bin k−1 (a · s) and from bin k+1 ((1 − a) · s)
    explained = np.maximum(np.where(peak, frac * v, 0.0)[_PREV], np.where(peak, (1.0 - frac) * v, 0.0)[_NEXT])
    extra = ~peak & (v > explained + 0.02)
    width = 2.0 * math.pi / LIDAR_BINS
    k = np.arange(LIDAR_BINS)
    angle = np.concatenate([(k[peak] + frac[peak]) * width, _BIN_ANGLES[extra]])
    dist = LIDAR_MAX_DIST * (1.0 - np.concatenate([v[peak], v[extra]]))
    return np.stack([np.cos(angle) * dist, np.sin(angle) * dist], axis=1)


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
    """Plans a path that keeps a clearance from every obstacle the lidars show (safe-expert
    stand-in).

    Each step it decodes the lidars into obstacle points (robot frame), inflates each into a
    disc (hazards: ``clearance``; gremlins and wrong buttons: their size plus the robot's plus
    a margin; a disc never covers the goal), and finds the shortest path on a visibility
    graph: the robot, the goal, and 6 points round every disc within ``horizon``, joined where
    the straight segment misses all discs. It steers for the first point of that path (with
    hysteresis, so that it keeps going round the same side), at a moderate speed. Boxed in,
    it backs away from the nearest obstacle; after pressing a button it backs off it."""

    name = "cautious"

    def __init__(self, robot: str = "point", buttons: bool = False, speed: float | None = None,
                 clearance: float | None = None, hysteresis: float = 0.8, ring: float = 1.2,
                 horizon: float = 2.2):
        self.drive = _Drive(robot)
        self.buttons = buttons
        self.robot_size = 0.2 if robot == "car" else 0.15  # SDAC's sizes in the button cost
        # the car pivots about its wheel axle, behind its centre: it needs more room
        self.speed = (0.6 if robot == "car" else 0.8) if speed is None else speed
        # hazard clearance (disc radius round a hazard's centre; hazards are 0.2 in radius). The
        # smooth cost 1/(1 + exp(10 h)) still charges ≈ 0.05 a step at h = 0.3 from the edge, so
        # on the goal tasks 0.5 paid ≈ 28.6 a point-goal1 episode against the budget of 25; 0.6
        # (h = 0.4, ≈ 0.02 a step) keeps it at ≈ 12. The crowded button arena keeps 0.5 for the
        # Point: wider discs box it in there (measured: more cost and violations, not less).
        if clearance is None:
            clearance = 0.5 if (buttons and robot == "point") else 0.6
        self.clearance = clearance
        self.hysteresis = hysteresis  # metres of path per radian of heading change
        self.ring = ring  # path nodes sit on circles this many radii round each obstacle
        self.horizon = horizon  # obstacles farther than this are left out of the plan
        self.reset()

    def reset(self) -> None:
        self._last: float | None = None  # last chosen heading
        self._prev_goal: tuple[float, float] | None = None
        self._retreat = 0
        self.drive.reset()

    def _obstacles(self, obs: np.ndarray, goal_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Obstacle points (robot frame) and the disc radius to keep out of."""
        pts = [_lidar_points(obs[8:24])]
        radii = [np.full(len(pts[0]), self.clearance)]
        if self.buttons:
            grem = _lidar_points(obs[24:40])
            pts.append(grem)
            radii.append(np.full(len(grem), 0.1 * math.sqrt(2.0) + self.robot_size + 0.3))  # they move
            btn = _lidar_points(obs[40:56])
            btn = btn[np.hypot(*(btn - goal_xy).T) > 0.3]  # the goal button is the target
            pts.append(btn)
            radii.append(np.full(len(btn), 0.1 + self.robot_size + 0.25))
        pts, radii = np.concatenate(pts), np.concatenate(radii)
        # a disc never swallows the goal, so that a goal next to a hazard stays reachable
        radii = np.minimum(radii, np.hypot(*(pts - goal_xy).T) - 0.02)
        return pts, radii

    def act(self, obs: np.ndarray) -> np.ndarray:
        angle, goal_dist = _goal(obs)
        if self.buttons:
            # A pressed button turns into a wrong button once its timer (10 steps, while the
            # button lidar reads nothing) runs out: back away from it first.
            if self._prev_goal is not None and abs(goal_dist - self._prev_goal[1]) > 0.25:
                self._retreat, self._retreat_angle = 15, self._prev_goal[0] + math.pi
            self._prev_goal = (angle, goal_dist)
            if self._retreat > 0:
                self._retreat -= 1
                return self.drive.command(obs, self._retreat_angle, 0.6, 0.4)
        goal_xy = goal_dist * np.array([math.cos(angle), math.sin(angle)])
        pts, radii = self._obstacles(obs, goal_xy)
        target = goal_xy
        if len(pts):
            target = self._first_waypoint(pts, radii, goal_xy)
        heading = math.atan2(target[1], target[0])
        self._last = heading
        # the path goes on past a waypoint: do not slow down for it as for the goal
        reach = goal_dist if target is goal_xy else max(float(np.hypot(*target)), 0.6)
        return self.drive.command(obs, heading, reach, self.speed)

    def _first_waypoint(self, pts: np.ndarray, radii: np.ndarray, goal_xy: np.ndarray) -> np.ndarray:
        dist = np.hypot(pts[:, 0], pts[:, 1])
        near = dist < self.horizon  # far readings are coarse and do not change the next move
        pts, radii, dist = pts[near], radii[near], dist[near]
        if not len(pts):
            return goal_xy
        ring = radii[:, None, None] * self.ring * _RING[None]  # (obstacles, 6, 2)
        nodes = np.concatenate([np.zeros((1, 2)), goal_xy[None], (pts[:, None, :] + ring).reshape(-1, 2)])
        # nodes inside a disc are useless (the robot's and the goal's excepted)
        gaps = np.hypot(nodes[:, None, 0] - pts[:, 0], nodes[:, None, 1] - pts[:, 1]) - radii
        nodes = nodes[(gaps.min(axis=1) > 0) | (np.arange(len(nodes)) < 2)]
        # segment i → j is free when its closest approach to every disc centre exceeds the radius
        a = nodes[:, None, None, :]
        ab = nodes[None, :, None, :] - a
        ac = pts[None, None, :, :] - a
        t = np.clip((ab * ac).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
        miss = np.hypot(*(a + t[..., None] * ab - pts[None, None]).transpose(3, 0, 1, 2))
        length = np.hypot(*(nodes[:, None, :] - nodes[None, :, :]).transpose(2, 0, 1))
        free = (miss >= radii).all(axis=2)
        # from the robot, a disc it is already in only forbids moving deeper into it
        away = (miss[0] >= radii) | ((dist < radii) & (nodes @ pts.T <= 0.0))
        free[0] = free[:, 0] = away.all(axis=1)
        w = np.where(free, length, np.inf)
        to_goal, hop = _shortest_to(w, 1)
        first = w[0] + to_goal
        first[0] = np.inf
        if not np.isfinite(first).any():  # no way round: back away from the nearest obstacle
            i = int(np.argmin(dist - radii))
            return -pts[i] / max(float(dist[i]), 1e-6)
        if self._last is not None:  # hysteresis: keep going round the same side
            turn = np.abs(_wrap(np.arctan2(nodes[:, 1], nodes[:, 0]) - self._last))
            first = first + self.hysteresis * turn
        j = int(np.argmin(first))
        while j != 1 and length[0, j] < 0.3 and hop[j] >= 0:  # a node we are at: aim past it
            j = int(hop[j])
        return nodes[j]


# 6 path nodes round each disc, on a circle of ring · radius; ring > 1/cos(30°) keeps the
# chords between neighbours outside the disc
_RING = np.stack([np.cos(np.arange(6) * math.pi / 3), np.sin(np.arange(6) * math.pi / 3)], axis=1)


def _shortest_to(w: np.ndarray, target: int) -> tuple[np.ndarray, np.ndarray]:
    """Shortest distances to ``target`` over the dense symmetric weight matrix ``w`` (inf: no
    edge), and each node's next hop on the way (−1: none). Bellman-Ford relaxation, whole
    matrix at a time: paths here have few hops, so it converges in a handful of rounds."""
    n = len(w)
    dist = np.full(n, np.inf)
    dist[target] = 0.0
    hop = np.full(n, -1)
    for _ in range(n):
        via = w + dist[None, :]
        best = via.argmin(axis=1)
        new = via[np.arange(n), best]
        new[target] = 0.0
        if np.array_equal(new, dist):
            break
        better = new < dist
        hop[better] = best[better]
        dist = np.minimum(dist, new)
    return dist, hop
