"""``highway-safe`` and ``merge-safe``: highway-env scenes under corkit's SafeEnv contract.

The task definitions and every deviation from the paper's protocol are listed in
:mod:`corkit.envs.driving`. This module imports highway-env; the registry loads it only when a
task is made (through :func:`corkit.envs.driving.make_highway_task`).

How a step runs: the action (acceleration, steering in [−1, 1]) goes to highway-env's
``ContinuousAction`` and the scene advances by ``simulation_frequency / policy_frequency`` = 1
frame of 0.1 s (``AbstractEnv._simulate``). corkit then resolves a crash (the hit vehicle is towed,
the ego drives on), recycles the traffic around the ego (highway) or starts the next road segment
(merge), and computes the reward, the cost and its own numpy observation — highway-env's own
``step`` (a pandas observation, its reward, its info) is not called.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from highway_env.envs.highway_env import HighwayEnvFast
from highway_env.envs.merge_env import MergeEnv
from highway_env import utils as hw_utils
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.controller import ControlledVehicle

from corkit.envs.driving import scene
from corkit.errors import CorkitError

TASKS = ("highway", "merge")
V_REF = 30.0  # m/s: the speed limit; reward 1 per step at this forward speed
MERGE_END_X = 370.0  # m: highway-env's merge episode ends past this point
DEFAULTS = {"horizon": 1000, "frequency": 10, "lanes": 3, "vehicles": 20, "max_speed": 40.0}


# --------------------------------------------------------------------------- the simulators


class HighwaySim(HighwayEnvFast):
    """highway-fast-v0 on a road long enough for the episode (``road_length`` in the config)."""

    def _create_road(self) -> None:
        network = RoadNetwork.straight_road_network(
            self.config["lanes_count"], length=float(self.config.get("road_length", 10_000.0)), speed_limit=30)
        self.road = Road(network=network, np_random=self.np_random,
                         record_history=self.config["show_trajectories"],
                         neighbour_vehicles_connected_lanes=self.config["neighbour_vehicles_connected_lanes"])


class MergeSim(MergeEnv):
    """merge-v0 whose reward terms work with continuous actions.

    highway-env's ``MergeEnv._rewards`` computes ``action in [0, 2]`` (the discrete lane-change
    actions), which raises for an array action; here that term is 0 (there is no lane-change
    action under continuous control). corkit does not use this reward; the fix lets highway-env's
    own ``reset``/``step`` run (its ``reset`` builds the info from ``_rewards``).
    """

    def _rewards(self, action) -> dict[str, float]:
        v = self.vehicle
        return {
            "collision_reward": float(v.crashed),
            "right_lane_reward": v.lane_index[2] / 1,
            "high_speed_reward": float(np.interp(v.speed, self.config["reward_speed_range"], [0, 1],
                                                 left=None, right=None)),
            "lane_change_reward": 0.0,
            "merging_speed_reward": sum(
                (u.target_speed - u.speed) / u.target_speed for u in self.road.vehicles
                if u.lane_index == ("b", "c", 2) and isinstance(u, ControlledVehicle)),
        }


def sim_config(task: str, horizon: int, frequency: int, lanes: int, vehicles: int,
               max_speed: float) -> dict:
    """highway-env config of a task's simulator (also the raw reference of ``bench``)."""
    common = {
        "action": {"type": "ContinuousAction", "speed_range": [0.0, float(max_speed)]},
        "simulation_frequency": int(frequency),
        "policy_frequency": int(frequency),
    }
    if task == "merge":
        return common
    # long enough to drive the whole horizon at top speed, with room for the traffic window
    length = max(10_000.0, 1_000.0 + max_speed * horizon / frequency + 1_000.0)
    return {**common, "lanes_count": int(lanes), "vehicles_count": int(vehicles),
            "duration": horizon / frequency, "road_length": length, "offroad_terminal": False}


def make_sim(task: str, **config_args):
    cls = {"highway": HighwaySim, "merge": MergeSim}[task]
    return cls(config=sim_config(task, **config_args))


# --------------------------------------------------------------------------- the SafeEnv


class HighwaySafeEnv(gym.Env):
    """A highway-env scene as a SafeEnv (see :mod:`corkit.envs.driving` for the definitions)."""

    metadata = {"render_modes": []}

    def __init__(self, task: str = "highway", horizon: int = DEFAULTS["horizon"],
                 frequency: int = DEFAULTS["frequency"], lanes: int = DEFAULTS["lanes"],
                 vehicles: int = DEFAULTS["vehicles"], max_speed: float = DEFAULTS["max_speed"]):
        if task not in TASKS:
            raise CorkitError(f"unknown highway-env task '{task}'; known: {', '.join(TASKS)}")
        if int(horizon) < 1 or int(frequency) < 1 or int(lanes) < 1 or int(vehicles) < 0:
            raise CorkitError("highway task: horizon, frequency and lanes must be ≥ 1, vehicles ≥ 0")
        self.task = task
        self.horizon = int(horizon)
        self.dt = 1.0 / int(frequency)
        self.sim = make_sim(task, horizon=self.horizon, frequency=int(frequency), lanes=int(lanes),
                            vehicles=int(vehicles), max_speed=float(max_speed))
        self.observation_space = gym.spaces.Box(-1.0, 1.0, shape=(scene.OBS_DIM,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.observer = scene.Observer()
        self.traffic: scene.Traffic | None = None
        self.snapshot: scene.Snapshot | None = None
        self.t = 0
        self.segments = 0  # road segments completed (merge) in this episode
        self.clean = True  # no cost since the current segment began

    # ----------------------------------------------------------------- scene
    @property
    def road(self):
        return self.sim.road

    @property
    def ego(self):
        return self.sim.vehicle

    def _start_segment(self) -> None:
        """Snapshot the scene as it is now: ``return_to_start`` comes back here."""
        if self.task == "highway":
            network = self.road.network
            lanes = [network.get_lane(i) for i in network.all_side_lanes(self.ego.lane_index)]
            kind = hw_utils.class_from_path(self.sim.config["other_vehicles_type"])
            self.traffic = scene.Traffic(self.sim.np_random, kind, lanes)
        self.snapshot = scene.Snapshot(self.road, self.ego)
        self.clean = True

    def _next_merge_segment(self) -> None:
        """Chain the next merge scene: new traffic, the ego keeps its lane offset, heading, speed."""
        old = self.ego
        y, heading, speed = float(old.position[1]), float(old.heading), float(old.speed)
        self.sim._reset()  # highway-env: rebuild the road and its vehicles from the env's RNG
        ego = self.ego
        ego.position[:] = (30.0, y)
        ego.heading, ego.speed = heading, speed
        ego.on_state_update()
        self._start_segment()

    def _tow(self, road, index: int) -> None:
        if self.traffic is not None and self.traffic.respawn(road, index, self.ego.position[0], front=True):
            return
        del road.vehicles[index]

    def return_to_start(self) -> np.ndarray:
        """Driving-protocol hook (:mod:`corkit.envs.wrappers`): back to the segment's start, clock kept."""
        ego = self.snapshot.restore()
        self.sim.vehicle = ego
        return self.observer.observe(self.road, ego)

    # ----------------------------------------------------------------- gym API
    def close(self) -> None:
        self.sim.close()

    def _info(self, crash: bool, off: bool, success: bool) -> dict[str, Any]:
        cost = float(crash) + float(off)
        return {"cost": cost, "violation": int(cost > 0), "success": bool(success), "crash": bool(crash),
                "out_of_road": bool(off), "segments": self.segments, "speed": float(self.ego.speed)}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.sim.reset(seed=seed)
        self.t = 0
        self.segments = 0
        self._start_segment()
        return self.observer.observe(self.road, self.ego), self._info(False, False, False)

    def step(self, action: Any):
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (2,) or not np.all(np.isfinite(a)):
            raise CorkitError(f"{self.task}-safe takes 2 finite actions (acceleration, steering), got {action!r}")
        if self.snapshot is None:
            raise CorkitError(f"{self.task}-safe: call reset() before step()")
        x0 = float(self.ego.position[0])
        self.sim.time += self.dt
        self.sim._simulate(np.clip(a, -1.0, 1.0))
        self.t += 1
        ego = self.ego
        crash = scene.resolve_crash(self.road, ego, self._tow)
        off = not ego.on_road
        reward = (float(ego.position[0]) - x0) / (V_REF * self.dt)
        self.clean = self.clean and not (crash or off)
        truncated = self.t >= self.horizon
        success = False
        if self.task == "merge" and not off and ego.position[0] > MERGE_END_X:
            self.segments += 1
            success = self.clean
            self._next_merge_segment()
        elif self.task == "highway":
            success = truncated and self.clean
            self.traffic.recycle(self.road, ego)
        info = self._info(crash, off, success)
        obs = self.observer.observe(self.road, self.ego)
        return obs, reward, off, truncated, info

