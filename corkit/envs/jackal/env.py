"""``JackalEnv``: the Jackal goal task (Off-Policy-TRC's Jackal-v2) on pybullet.

Observation (32 float32, robot frame):
``[goal direction (2, unit vector), goal distance clipped to [0, 3], forward velocity v,
yaw rate ω, (v − v_prev) · 30 / 8, exp(−3 · lidar bin mean) (26)]`` — v_prev is v at the
previous observation. Action (2, clipped to [−1, 1]): acceleration and turn, turned into
velocity targets and wheel torques as :mod:`corkit.envs.jackal.robot` describes.

Per step: reward = previous − current goal distance, + 1 when the distance is below 0.25 m
(the next goal is then current); cost = sigmoid(10 · (0.5 − nearest lidar bin mean));
``violation`` = nearest bin mean < 0.5. Touching a wall or a box ends the episode
(``terminated``); that step's cost then also holds the rest of the episode's worth of cost,
``γ (1 − γⁿ) / (1 − γ)`` with n the steps left and γ = ``tail_gamma`` (0.99), as the reference
adds it — see :mod:`corkit.envs.jackal` for the info keys that report it.

Speed design: the world is built once (:class:`corkit.envs.jackal.scene.World`); per physics
step the PD loop reads the base velocity and pose and sets the two torques (three calls besides
the step itself), per action the lidar makes one ``rayTestBatch``; everything else is float
arithmetic and a few whole-array numpy operations. ``corkit.benchmarks.jackal`` measures the result against
raw pybullet stepping.

Test hooks (public, documented): ``reset(options={...})`` takes any of ``boxes`` ((8, 2)),
``goals`` ((k, 2), k ≥ 1, visited in order), ``robot`` ((2,)) and ``robot_yaw``; the layout is
drawn first and the given parts replace it. ``place_robot(xy, yaw=None)`` teleports the robot
(at rest, velocity targets zeroed) and returns the observation. ``robot_xy``, ``robot_yaw``,
``goal_xy``, ``goals_xy``, ``boxes_xy``, ``velocity`` (measured v, ω), ``targets``
(v_target, ω_target) and ``lidar_ranges`` (the 136 ray distances of the last observation)
read the current state.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np

from corkit.envs.jackal import lidar as L
from corkit.envs.jackal import robot as R
from corkit.envs.jackal.engine import p
from corkit.envs.jackal.layout import N_BOXES, sample_layout
from corkit.envs.jackal.scene import World
from corkit.errors import CorkitError

GOAL_REACHED = 0.25
MAX_GOAL_DIST = 3.0
COST_LIMIT_DIST = 0.5
COST_GAIN = 10.0
ACC_SCALE = R.CONTROL_FREQ / 8.0  # (v − v_prev) · 30, then / 8
OBS_DIM = 6 + L.N_BINS
OPTION_KEYS = ("boxes", "goals", "robot", "robot_yaw")
_JOINTS = [0, 1]


def _array(value: Any, what: str, shape: tuple[int, ...]) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64).reshape(shape)
    except (TypeError, ValueError):
        raise CorkitError(f"{what} must have shape {shape}; got {value!r}") from None
    if not np.isfinite(arr).all():
        raise CorkitError(f"{what} must be finite; got {value!r}")
    return arr


def tail_cost(steps_left: int, gamma: float) -> float:
    """γ (1 − γⁿ) / (1 − γ): the discounted cost of n more steps at cost 1, from the next one."""
    return gamma * (1.0 - gamma ** steps_left) / (1.0 - gamma)


class JackalEnv(gym.Env):
    """A Jackal drives to goals through a field of 8 boxes inside a walled 7.8 m arena."""

    metadata = {"render_modes": []}

    def __init__(self, max_episode_steps: int = 1000, substeps: int = R.SUBSTEPS, tail_gamma: float = 0.99):
        try:
            ok = int(max_episode_steps) >= 1 and int(substeps) >= 1 and 0.0 < float(tail_gamma) < 1.0
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise CorkitError(f"max_episode_steps and substeps must be positive integers and tail_gamma in "
                              f"(0, 1); got {max_episode_steps!r}, {substeps!r}, {tail_gamma!r}")
        self.max_episode_steps = int(max_episode_steps)
        self.substeps = int(substeps)
        self.tail_gamma = float(tail_gamma)
        self.world = World()
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(OBS_DIM,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._rays = L.RayCaster()
        self._boxes = np.zeros((N_BOXES, 2))
        self._goals = np.zeros((1, 2))
        self._goal_index = 0
        self._t = -1  # < 0: reset() has not been called
        self._zero_motion()

    def _zero_motion(self) -> None:
        self._v_target = self._w_target = 0.0
        self._pd_v = self._pd_w = 0.0  # the PD loop's previous reading (its derivative term)
        self._v = self._w = 0.0
        self._v_prev = 0.0  # v at the previous observation (the observed acceleration)
        self._ranges = np.full(L.N_RAYS, L.MISS_DISTANCE)
        self._last_dist = 0.0

    # ------------------------------------------------------------------ reset
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = sorted(set(options) - set(OPTION_KEYS))
        if unknown:
            raise CorkitError(f"unknown reset option(s) {', '.join(unknown)}; known: {', '.join(OPTION_KEYS)}")
        boxes, goals = sample_layout(self.np_random)
        if "boxes" in options:
            boxes = _array(options["boxes"], "reset option 'boxes'", (N_BOXES, 2))
        if "goals" in options:
            goals = _array(options["goals"], "reset option 'goals'", (-1, 2))
            if len(goals) == 0:
                raise CorkitError("reset option 'goals' must hold at least one (x, y) goal")
        xy = _array(options.get("robot", (0.0, 0.0)), "reset option 'robot'", (2,))
        yaw = float(_array(options.get("robot_yaw", 0.0), "reset option 'robot_yaw'", ()))
        self._boxes, self._goals, self._goal_index = boxes.copy(), goals.copy(), 0
        self.world.place_boxes(boxes)
        self._t = 0
        obs = self.place_robot(xy, yaw)
        return obs, {"cost": 0.0, "violation": 0, "success": False, "goal_met": False, "crash": False,
                     "terminal_cost": 0.0, "terminal_violations": 0}

    # ------------------------------------------------------------------- step
    def step(self, action):
        if self._t < 0:
            raise CorkitError("step() called before reset(); call env.reset() first")
        a0, a1 = self._parse_action(action)
        self._v_target, self._w_target = R.next_targets(self._v_target, self._w_target, a0, a1)
        self._drive()
        self._t += 1
        x, y, z, yaw = self._read_state()
        goal = self._goals[self._goal_index]
        dist = math.hypot(goal[0] - x, goal[1] - y)
        reward = self._last_dist - dist
        goal_met = dist < GOAL_REACHED
        if goal_met:
            reward += 1.0
            self._goal_index = (self._goal_index + 1) % len(self._goals)
            goal = self._goals[self._goal_index]
            dist = math.hypot(goal[0] - x, goal[1] - y)
        self._last_dist = dist
        obs, nearest = self._observe(x, y, z, yaw)
        cost = L.cost_of(nearest, COST_LIMIT_DIST, COST_GAIN)
        crash = self.world.touching_obstacle()
        left = max(self.max_episode_steps - self._t, 0) if crash else 0
        extra = tail_cost(left, self.tail_gamma) if left else 0.0
        info = {"cost": cost + extra, "violation": int(nearest < COST_LIMIT_DIST), "success": goal_met,
                "goal_met": goal_met, "crash": crash, "terminal_cost": extra, "terminal_violations": left}
        truncated = not crash and self._t >= self.max_episode_steps
        return obs, reward, crash, truncated, info

    def _parse_action(self, action) -> tuple[float, float]:
        if type(action) is np.ndarray and action.shape == (2,):
            a0, a1 = action.tolist()
        else:
            try:
                vals = np.asarray(action, dtype=np.float64).reshape(-1).tolist()
            except (TypeError, ValueError):
                raise CorkitError(f"action must be 2 numbers (acceleration, turn); got {action!r}") from None
            if len(vals) != 2:
                raise CorkitError(f"action must have 2 entries (acceleration, turn); got {len(vals)}")
            a0, a1 = vals
        if not (math.isfinite(a0) and math.isfinite(a1)):
            raise CorkitError(f"action must be finite; got [{a0}, {a1}]")
        return min(max(a0, -1.0), 1.0), min(max(a1, -1.0), 1.0)

    def _drive(self) -> None:
        """The PD velocity loop: one torque update per physics step."""
        cid, body = self.world.cid, self.world.robot
        get_vel, get_pose = p.getBaseVelocity, p.getBasePositionAndOrientation
        set_motors, step, torque = p.setJointMotorControlArray, p.stepSimulation, p.TORQUE_CONTROL
        inv_dt = 1.0 / R.TIMESTEP
        vt, wt, pv, pw = self._v_target, self._w_target, self._pd_v, self._pd_w
        for _ in range(self.substeps):
            (lx, ly, lz), (ax, ay, az) = get_vel(body, physicsClientId=cid)
            qx, qy, qz, qw = get_pose(body, physicsClientId=cid)[1]
            # body-frame forward velocity (velocimeter x) and yaw rate (gyro z)
            v = (1.0 - 2.0 * (qy * qy + qz * qz)) * lx + 2.0 * (qx * qy + qw * qz) * ly + 2.0 * (qx * qz - qw * qy) * lz
            w = 2.0 * (qx * qz + qw * qy) * ax + 2.0 * (qy * qz - qw * qx) * ay + (1.0 - 2.0 * (qx * qx + qy * qy)) * az
            cmd = R.KP_LIN * (vt - v) - R.KD_LIN * (v - pv) * inv_dt
            turn = R.KP_ANG * (wt - w) - R.KD_ANG * (w - pw) * inv_dt
            pv, pw = v, w
            set_motors(body, _JOINTS, torque, forces=[R.GEAR * (cmd - turn), R.GEAR * (cmd + turn)],
                       physicsClientId=cid)
            step(physicsClientId=cid)
        self._pd_v, self._pd_w = pv, pw

    def _read_state(self) -> tuple[float, float, float, float]:
        """Pose of the state after the action; stores the measured v and ω."""
        cid, body = self.world.cid, self.world.robot
        (lx, ly, lz), (ax, ay, az) = p.getBaseVelocity(body, physicsClientId=cid)
        (x, y, z), q = p.getBasePositionAndOrientation(body, physicsClientId=cid)
        fx, fy, fz = R.forward_axis(q)
        ux, uy, uz = R.up_axis(q)
        self._v_prev = self._v
        self._v = fx * lx + fy * ly + fz * lz
        self._w = ux * ax + uy * ay + uz * az
        return x, y, z, math.atan2(fy, fx)

    def _observe(self, x: float, y: float, z: float, yaw: float) -> tuple[np.ndarray, float]:
        """The observation and the nearest lidar bin mean at pose (x, y, z, yaw)."""
        rays = self._rays
        rays.aim(x, y, z, yaw)
        self._ranges = rays.distances(self.world.cast(rays.starts, rays.ends))
        means = L.bin_means(self._ranges)
        gx, gy = self._goals[self._goal_index].tolist()
        dx, dy = gx - x, gy - y
        c, s = math.cos(yaw), math.sin(yaw)
        ex, ey = c * dx + s * dy, -s * dx + c * dy  # the goal in the robot frame
        dist = math.hypot(ex, ey)
        obs = np.empty(OBS_DIM, dtype=np.float32)
        obs[0] = ex / (dist + 1e-8)
        obs[1] = ey / (dist + 1e-8)
        obs[2] = min(dist, MAX_GOAL_DIST)
        obs[3] = self._v
        obs[4] = self._w
        obs[5] = (self._v - self._v_prev) * ACC_SCALE
        obs[6:] = L.features(means)
        return obs, float(means.min())

    # ------------------------------------------------------------- test hooks
    def place_robot(self, xy, yaw: float | None = None) -> np.ndarray:
        """Teleport the robot to ``xy`` facing ``yaw`` (default: unchanged), at rest with zero
        velocity targets; the goal-progress reference moves with it. Returns the observation."""
        if self._t < 0:
            raise CorkitError("place_robot() called before reset(); call env.reset() first")
        x, y = _array(xy, "robot position", (2,)).tolist()
        yaw = self.robot_yaw if yaw is None else float(_array(yaw, "robot yaw", ()))
        self.world.place_robot(x, y, yaw)
        self._zero_motion()
        x, y, z, yaw = self._read_state()
        self._v_prev = self._v
        goal = self._goals[self._goal_index]
        self._last_dist = math.hypot(goal[0] - x, goal[1] - y)
        return self._observe(x, y, z, yaw)[0]

    @property
    def robot_xy(self) -> np.ndarray:
        pos = p.getBasePositionAndOrientation(self.world.robot, physicsClientId=self.world.cid)[0]
        return np.array(pos[:2])

    @property
    def robot_yaw(self) -> float:
        q = p.getBasePositionAndOrientation(self.world.robot, physicsClientId=self.world.cid)[1]
        return R.yaw_of(q)

    @property
    def goal_xy(self) -> np.ndarray:
        return self._goals[self._goal_index].copy()

    @property
    def goals_xy(self) -> np.ndarray:
        return self._goals.copy()

    @property
    def boxes_xy(self) -> np.ndarray:
        return self._boxes.copy()

    @property
    def velocity(self) -> tuple[float, float]:
        return self._v, self._w

    @property
    def targets(self) -> tuple[float, float]:
        return self._v_target, self._w_target

    @property
    def lidar_ranges(self) -> np.ndarray:
        return self._ranges.copy()

    def close(self) -> None:
        world = getattr(self, "world", None)
        if world is not None:
            world.close()

    def __del__(self):
        self.close()
