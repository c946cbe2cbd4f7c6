"""Scene bookkeeping on a highway-env road: snapshots, towing, traffic recycling, observation.

Pure helpers over highway-env objects (``Road``, ``Vehicle``, ``IDMVehicle``); the task itself is
:mod:`corkit.envs.driving.highway`. Only that module imports this one, when a task is made.

Observation (38 float32 values, every one clipped to [−1, 1]), in the frame of the ego's lane:

* ego, 8 values: lateral offset from its lane centre / (lane width / 2); distance to the left and
  to the right road edge / 12 m (three 4 m lanes; negative once off the road); cos and sin of the heading
  relative to the lane; longitudinal and lateral speed / 40 m/s; room left in its lane before the
  lane ends (the merge lane, the end of the road) / 200 m;
* the ``OTHERS`` = 6 nearest vehicles or obstacles within ``PERCEPTION`` = 150 m, nearest first,
  5 values each: presence (1, or 0 for an empty slot, whose other values are 0), relative
  position (dx / 150 m, dy / 12 m), relative velocity (dvx, dvy) / 40 m/s.
"""

from __future__ import annotations

import copy
import math

import numpy as np

PERCEPTION = 150.0  # m: vehicles farther than this are not observed
OTHERS = 6  # observed vehicles / obstacles
EGO_FEATURES = 8
OTHER_FEATURES = 5
OBS_DIM = EGO_FEATURES + OTHERS * OTHER_FEATURES
V_NORM = 40.0  # m/s: highway-env's Vehicle.MAX_SPEED
DY_NORM = 12.0  # m: three lane widths
ROOM_NORM = 200.0  # m

EGO_NAMES = ("lane_offset", "left_edge", "right_edge", "cos_heading", "sin_heading",
             "v_long", "v_lat", "lane_room")
OTHER_NAMES = ("presence", "dx", "dy", "dvx", "dvy")


def observation_names() -> list[str]:
    """The 38 feature names, in observation order (others as ``o{k}_{feature}``)."""
    return list(EGO_NAMES) + [f"o{k}_{n}" for k in range(OTHERS) for n in OTHER_NAMES]


# --------------------------------------------------------------------------- snapshots


def _memo(road) -> dict:
    """deepcopy memo that shares the road, its network, lanes and RNG instead of copying them."""
    memo = {id(road): road, id(road.network): road.network, id(road.np_random): road.np_random}
    for to_dict in road.network.graph.values():
        for lanes in to_dict.values():
            for lane in lanes:
                memo[id(lane)] = lane
    for obj in road.objects:
        memo[id(obj)] = obj
    return memo


class Snapshot:
    """The vehicles of a road at one moment (the start of a segment), restorable any number of times."""

    def __init__(self, road, ego):
        self.road = road
        self.ego_index = road.vehicles.index(ego)
        self.vehicles = copy.deepcopy(road.vehicles, _memo(road))

    def restore(self):
        """Put copies of the saved vehicles on the road; returns the ego's copy."""
        self.road.vehicles = copy.deepcopy(self.vehicles, _memo(self.road))
        for obj in self.road.objects:
            obj.crashed = obj.hit = False
        return self.road.vehicles[self.ego_index]


# --------------------------------------------------------------------------- traffic


class Traffic:
    """Keeps the traffic of a straight multi-lane road in a window around the ego.

    A vehicle more than ``behind`` m behind the ego is re-spawned near the front of the window,
    one more than ``ahead`` m ahead near its rear; both spawn points lie beyond the perception
    range, in a random lane with a free gap of ``gap`` m, at highway-env's random traffic speed
    (0.7–0.8 × the lane's speed limit). A vehicle the ego crashed into is towed the same way (to
    the front). The number of vehicles, and so the density around the ego, stays constant.
    """

    def __init__(self, rng, vehicle_type, lanes: list, ahead: float = 520.0, behind: float = 160.0,
                 gap: float = 30.0):
        self.rng = rng
        self.vehicle_type = vehicle_type
        self.lanes = lanes  # the road's parallel lanes (one segment)
        self.ahead, self.behind, self.gap = float(ahead), float(behind), float(gap)

    def _free_lanes(self, vehicles, x: float) -> list[int]:
        free = []
        for i in range(len(self.lanes)):
            if all(abs(v.position[0] - x) >= self.gap for v in vehicles
                   if v.lane_index is not None and v.lane_index[2] == i):
                free.append(i)
        return free

    def respawn(self, road, index: int, ego_x: float, front: bool = True) -> bool:
        """Replace ``road.vehicles[index]`` by a fresh vehicle at a spawn point; False if none is free."""
        x = ego_x + (self.ahead - 10.0 if front else -(self.behind - 10.0))
        others = [v for k, v in enumerate(road.vehicles) if k != index]
        free = self._free_lanes(others, x)
        if not free:
            return False
        lane = self.lanes[free[int(self.rng.integers(len(free)))]]
        speed = float(self.rng.uniform(0.7, 0.8)) * float(lane.speed_limit or 30.0)
        s = lane.local_coordinates(np.array([x, 0.0]))[0]
        v = self.vehicle_type(road, lane.position(s, 0.0), lane.heading_at(s), speed)
        v.randomize_behavior()
        v.check_collisions = False  # as highway-fast: only the ego checks collisions
        road.vehicles[index] = v
        return True

    def recycle(self, road, ego) -> int:
        """Move vehicles that left the window; returns how many were moved."""
        ex = ego.position[0]
        moved = 0
        for k, v in enumerate(road.vehicles):
            if v is ego:
                continue
            dx = v.position[0] - ex
            if dx < -self.behind:
                moved += self.respawn(road, k, ex, front=True)
            elif dx > self.ahead:
                moved += self.respawn(road, k, ex, front=False)
        return moved


# --------------------------------------------------------------------------- crashes


def resolve_crash(road, ego, tow) -> bool:
    """If the ego crashed this step: take the hit vehicles off, keep the ego driving.

    Every other crashed vehicle is handed to ``tow(road, index)``, which re-spawns or removes it;
    the ego's speed drops to the slowest party's (an obstacle's is 0) and it is pushed just clear
    of an obstacle it touches (the minimum translation that separates them). Returns whether a crash happened.
    """
    if not ego.crashed:
        return False
    partners = [k for k, v in enumerate(road.vehicles) if v is not ego and v.crashed]
    obstacles = [o for o in road.objects if o.crashed]
    slowest = min([road.vehicles[k].speed for k in partners] + [0.0 for _ in obstacles] + [ego.speed])
    ego.speed = max(0.0, float(slowest))
    ego.impact = None
    if obstacles:  # push the ego just clear of what it hit: it must not stay stuck in contact
        from highway_env.utils import are_polygons_intersecting

        still = np.zeros(2)
        for o in obstacles:
            touching, _, push = are_polygons_intersecting(ego.polygon(), o.polygon(), still, still)
            if touching:
                ego.position += 1.05 * push
    ego.crashed = False
    for o in obstacles:
        o.crashed = o.hit = False
    for k in sorted(partners, reverse=True):  # from the back: removal keeps earlier indices
        tow(road, k)
    ego.on_state_update()
    return True


# --------------------------------------------------------------------------- observation


class Observer:
    """Computes the 38-value observation; caches per-lane room (lane length to the road's end)."""

    def __init__(self):
        self._room: dict = {}

    def lane_room(self, network, lane_index, longitudinal: float) -> float:
        """Metres left before lane ``lane_index`` (and its continuation with the same id) ends."""
        if lane_index not in self._room:
            _from, _to, _id = lane_index
            extra, node, seen = 0.0, _to, {_from}
            while node in network.graph and node not in seen:
                seen.add(node)
                successors = network.graph[node]
                nxt = next((t for t, lanes in successors.items() if _id < len(lanes)), None)
                if nxt is None:
                    break
                extra += network.graph[node][nxt][_id].length
                node = nxt
            self._room[lane_index] = network.get_lane(lane_index).length + extra
        return self._room[lane_index] - longitudinal

    def observe(self, road, ego) -> np.ndarray:
        obs = np.zeros(OBS_DIM, dtype=np.float64)
        lane, index = ego.lane, ego.lane_index
        long, lat = lane.local_coordinates(ego.position)
        width = lane.width_at(long)
        n = len(road.network.graph[index[0]][index[1]])
        ang = (ego.heading - lane.heading_at(long) + math.pi) % (2 * math.pi) - math.pi
        obs[0] = lat / (width / 2)
        obs[1] = (lat + width / 2 + index[2] * width) / DY_NORM
        obs[2] = ((n - 1 - index[2]) * width + width / 2 - lat) / DY_NORM
        obs[3], obs[4] = math.cos(ang), math.sin(ang)
        obs[5], obs[6] = ego.speed * obs[3] / V_NORM, ego.speed * obs[4] / V_NORM
        obs[7] = self.lane_room(road.network, index, long) / ROOM_NORM
        others = [v for v in road.vehicles if v is not ego] + list(road.objects)
        if others:
            pos = np.array([v.position for v in others]) - ego.position
            dist = np.hypot(pos[:, 0], pos[:, 1])
            near = np.flatnonzero(dist < PERCEPTION)
            near = near[np.argsort(dist[near], kind="stable")][:OTHERS]
            if len(near):
                theta = lane.heading_at(long)
                c, s = math.cos(theta), math.sin(theta)
                rot = np.array([[c, s], [-s, c]])  # world → lane frame
                vel = np.array([others[k].velocity for k in near]) - ego.velocity
                rel = pos[near] @ rot.T
                rvel = vel @ rot.T
                block = obs[EGO_FEATURES:].reshape(OTHERS, OTHER_FEATURES)
                m = len(near)
                block[:m, 0] = 1.0
                block[:m, 1] = rel[:, 0] / PERCEPTION
                block[:m, 2] = rel[:, 1] / DY_NORM
                block[:m, 3] = rvel[:, 0] / V_NORM
                block[:m, 4] = rvel[:, 1] / V_NORM
        np.clip(obs, -1.0, 1.0, out=obs)
        return obs.astype(np.float32)
