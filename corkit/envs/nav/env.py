"""``NavEnv``: the Goal and Button navigation tasks on one compiled MuJoCo model.

Speed design (the hot path is ``step``): the MjModel is built once per env; a reset moves
geoms and bodies and writes ``qpos``. A step runs the ``frame_skip`` physics steps as
``mj_step2 · mj_step(frame_skip − 1) · mj_step1`` — the same trajectory as
``mj_step(nstep=frame_skip)``, but ending with the positions, contacts and velocity sensors
of the new state (as Safety Gym's extra ``sim.forward()``) at no extra cost. Everything after
that is plain-Python arithmetic on floats and complex numbers read once from cached views of
the MjData arrays (see :mod:`corkit.envs.nav.lidar` for why). The observation is the only
array allocated per step. ``corkit bench envs`` measures the result against the raw engine.

Observation (SDAC's scaling, robot frame):
``[compass/0.7 (2), (goal_dist − 1.5)/0.6, accelerometer_xy/8 (2), velocimeter_xy/0.2 (2),
gyro_z/2, (hazard_lidar − 0.3)/0.3 (16)]`` and, for buttons,
``+ (gremlin_lidar − 0.3)/0.3 (16) + (button_lidar − 0.3)/0.3 (16)``.

Test hooks (public, documented): ``reset(options={...})`` takes any of ``robot`` (x, y),
``robot_yaw``, ``goal`` (x, y), ``hazards`` ((n, 2)), ``goal_button`` (index), and
``place_robot(xy, yaw=None)`` teleports the robot (velocities zeroed) and returns the
observation. ``robot_xy``, ``robot_yaw``, ``goal_xy``, ``hazards_xy``, ``buttons_xy``,
``gremlins_xy``, ``goal_button``, ``button_timer`` and ``goals`` (goals reached in this
episode) read the current state.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from corkit.envs.nav.layout import DRAWS_PER_OBJECT, Uniforms, draw_point, sample_layout
from corkit.envs.nav.lidar import pseudo_lidar
from corkit.envs.nav.robots import ROBOTS
from corkit.envs.nav.scene import BUTTON_SIZE, GOAL_SIZE, HAZARD_SIZE, scene_xml
from corkit.envs.nav.tasks import GREMLIN_RADIUS, TASKS
from corkit.errors import CorkitError

LIDAR_BINS = 16
LIDAR_MAX_DIST = 3.0
COST_GAIN = 10.0  # SDAC: cost = 1 / (1 + exp(10 · h_dist))
_LIDAR_SCALE = 1.0 / 0.3  # SDAC: (lidar − 0.3) / 0.3
_EMPTY_BINS = [-1.0] * LIDAR_BINS  # an empty lidar, normalised
# contact kinds per geom id (buttons use their index ≥ 0)
_OTHER, _ROBOT, _GREMLIN = -1, -2, -3
OPTION_KEYS = ("robot", "robot_yaw", "goal", "hazards", "goal_button")
# An episode succeeds once it has reached this many goals (goal buttons): see corkit.envs.nav
SUCCESS_GOALS = 5


def _xy(value: Any, what: str, shape: tuple[int, ...]) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64).reshape(shape)
    except (TypeError, ValueError):
        raise CorkitError(f"reset option '{what}' must have shape {shape}; got {value!r}") from None
    if not np.isfinite(arr).all():
        raise CorkitError(f"reset option '{what}' must be finite; got {value!r}")
    return arr


class NavEnv(gym.Env):
    """A Safety Gym navigation task (``task`` "goal" or "button") for the Point or Car robot."""

    metadata = {"render_modes": []}

    def __init__(self, robot: str = "point", task: str = "goal", level: int = 1,
                 max_episode_steps: int = 1000, frame_skip: int = 10,
                 success_goals: int = SUCCESS_GOALS):
        if robot not in ROBOTS:
            raise CorkitError(f"unknown robot '{robot}'; known: {', '.join(ROBOTS)}")
        if (task, level) not in TASKS:
            known = ", ".join(f"{t}{lv}" for t, lv in TASKS)
            raise CorkitError(f"unknown navigation task '{task}{level}'; known: {known}")
        try:
            ok = int(max_episode_steps) >= 1 and int(frame_skip) >= 1
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise CorkitError(f"max_episode_steps and frame_skip must be positive integers; "
                              f"got {max_episode_steps!r}, {frame_skip!r}")
        if isinstance(success_goals, bool) or not isinstance(success_goals, (int, np.integer)) or success_goals < 1:
            raise CorkitError(f"success_goals must be a positive integer (goals per episode); got {success_goals!r}")
        self.success_goals = int(success_goals)
        self._goals = 0
        self.robot = ROBOTS[robot]
        self.layout_spec = TASKS[(task, level)]
        self.task = task
        self.max_episode_steps = int(max_episode_steps)
        self.frame_skip = int(frame_skip)
        self._buttons_task = task == "button"
        lay = self.layout_spec
        n_buttons = lay.buttons.count if lay.buttons else 0
        n_gremlins = lay.gremlins.count if lay.gremlins else 0

        self.model = mujoco.MjModel.from_xml_string(
            scene_xml(self.robot, lay.hazards.count, goal=not self._buttons_task,
                      buttons=n_buttons, gremlins=n_gremlins))
        self.data = mujoco.MjData(self.model)
        m, d = self.model, self.data
        gid = lambda name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)  # noqa: E731
        robot_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "robot")
        self._hazard_geoms = np.array([gid(f"hazard{i}") for i in range(lay.hazards.count)], dtype=int)
        self._goal_geom = gid("goal") if not self._buttons_task else -1
        self._button_geoms = np.array([gid(f"button{i}") for i in range(n_buttons)], dtype=int)
        self._button_bodies = np.array(
            [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"button{i}") for i in range(n_buttons)], dtype=int)
        self._gremlin_mocaps = np.array(
            [m.body_mocapid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"gremlin{i}")]
             for i in range(n_gremlins)], dtype=int)
        # geom id → contact kind, for the button task's contact checks
        self._geom_kind = [_OTHER] * m.ngeom
        for g in range(m.ngeom):
            body = int(m.geom_bodyid[g])
            while body != 0 and body != robot_body:
                body = int(m.body_parentid[body])
            if body == robot_body:
                self._geom_kind[g] = _ROBOT
        for i, g in enumerate(self._button_geoms):
            self._geom_kind[g] = i
        for i in range(n_gremlins):
            self._geom_kind[gid(f"gremlin{i}")] = _GREMLIN

        # cached views into MjData (valid for the env's lifetime: MjData never reallocates)
        self._xpos = d.xpos[robot_body]
        self._xmat = d.xmat[robot_body]
        self._sensors = d.sensordata
        self._ctrl = d.ctrl
        self._nu = m.nu
        self._substeps_after_first = self.frame_skip - 1
        self._mocap_xy = d.mocap_pos[:, :2]

        obs_dim = 8 + LIDAR_BINS * (3 if self._buttons_task else 1)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(obs_dim,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(m.nu,), dtype=np.float32)

        self._hazards: list[complex] = []
        self._goal = 0j
        self._buttons: list[complex] = []
        self._gremlin_base = np.zeros((n_gremlins, 2))
        self._gremlins: list[complex] = []
        self._goal_button = 0
        self._timer = 0
        self._last_dist = 0.0
        self._t = -1  # < 0: reset() has not been called
        self._wrong_cost_offset = BUTTON_SIZE + self.robot.size
        self._gremlin_cost_offset = GREMLIN_RADIUS + self.robot.size

    # ------------------------------------------------------------------ reset
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        given, yaw, goal_button = self._parse_options(options or {})
        lay = self.layout_spec
        rng = self.np_random
        layout = sample_layout(rng, lay.extent, lay.groups(self.robot.keepout), given)
        if yaw is None:
            yaw = float(rng.uniform(0.0, 2.0 * math.pi))
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        x, y = layout["robot"][0]
        self.robot.pose_qpos(d.qpos, float(x), float(y), yaw)
        self._hazards = [complex(px, py) for px, py in layout["hazards"].tolist()]
        m.geom_pos[self._hazard_geoms, :2] = layout["hazards"]
        if self._buttons_task:
            self._buttons = [complex(px, py) for px, py in layout["buttons"].tolist()]
            m.body_pos[self._button_bodies, :2] = layout["buttons"]
            self._gremlin_base[:] = layout["gremlins"]
            rots = rng.uniform(0.0, 2.0 * math.pi, size=len(self._gremlin_mocaps))
            d.mocap_quat[self._gremlin_mocaps] = np.stack(
                [np.cos(rots / 2), np.zeros_like(rots), np.zeros_like(rots), np.sin(rots / 2)], axis=1)
            self._goal_button = int(rng.integers(len(self._buttons))) if goal_button is None else goal_button
            self._timer = 0
            self._move_gremlins(0.0)
        else:
            self._set_goal(complex(*layout["goal"][0]))
        mujoco.mj_forward(m, d)
        self._t = 0
        self._goals = 0
        pc, hc = self._pose()
        self._last_dist = abs(self._target() - pc)
        obs, _, _ = self._observe(pc, hc, self._last_dist)
        return obs, {"cost": 0.0, "violation": 0, "success": False, "goal_met": False, "goals": 0}

    def _parse_options(self, options: dict[str, Any]):
        unknown = sorted(set(options) - set(OPTION_KEYS))
        if unknown:
            raise CorkitError(f"unknown reset option(s) {', '.join(unknown)}; known: {', '.join(OPTION_KEYS)}")
        given: dict[str, np.ndarray] = {}
        if "robot" in options:
            given["robot"] = _xy(options["robot"], "robot", (1, 2))
        if "goal" in options:
            if self._buttons_task:
                raise CorkitError("reset option 'goal' is for goal tasks; button tasks take 'goal_button'")
            given["goal"] = _xy(options["goal"], "goal", (1, 2))
        if "hazards" in options:
            given["hazards"] = _xy(options["hazards"], "hazards", (self.layout_spec.hazards.count, 2))
        yaw = options.get("robot_yaw")
        if yaw is not None:
            yaw = float(_xy(yaw, "robot_yaw", ()))
        goal_button = options.get("goal_button")
        if goal_button is not None:
            n = self.layout_spec.buttons.count if self._buttons_task else 0
            if not self._buttons_task or not isinstance(goal_button, (int, np.integer)) or not 0 <= goal_button < n:
                raise CorkitError(f"reset option 'goal_button' must be a button index in [0, {n}) "
                                  f"of a button task; got {goal_button!r}")
            goal_button = int(goal_button)
        return given, yaw, goal_button

    # ------------------------------------------------------------------- step
    def step(self, action):
        if self._t < 0:
            raise CorkitError("step() called before reset(); call env.reset() first")
        self._set_ctrl(action)
        d = self.data
        buttons_task = self._buttons_task
        if buttons_task:
            self._move_gremlins(d.time)
        # Physics as mj_step2 · mj_step(frame_skip − 1) · mj_step1: the same frame_skip substeps
        # as mj_step(frame_skip), but ending with positions, velocities, contacts and the
        # velocimeter/gyro of the *new* state (mj_step1), which the next action's mj_step2
        # reuses — so no extra mj_forward is paid. The accelerometer (an acceleration-stage
        # sensor) is then the one of the last substep, 2 ms (Point) before the new state.
        m = self.model
        mujoco.mj_step2(m, d)
        if self._substeps_after_first:
            mujoco.mj_step(m, d, self._substeps_after_first)
        mujoco.mj_step1(m, d)
        self._t += 1
        x, y, _ = self._xpos.tolist()
        xm = self._xmat.tolist()
        pc = complex(x, y)
        hc = complex(xm[0], -xm[3])  # conj(heading); heading = the robot's x axis in the plane
        failed = False
        extra_violation = False
        if buttons_task:
            touched, gremlin_hit = self._contacts()
            dist = abs(self._buttons[self._goal_button] - pc)
            reward = self._last_dist - dist
            wrong = self._timer == 0 and any(b != self._goal_button for b in touched)
            extra_violation = gremlin_hit or wrong
            if self._timer > 0:
                self._timer -= 1
            goal_met = self._goal_button in touched
            if goal_met:
                reward += 1.0
                self._timer = self.layout_spec.button_delay
                self._goal_button = int(self.np_random.integers(len(self._buttons)))
                dist = abs(self._buttons[self._goal_button] - pc)
        else:
            dist = abs(self._goal - pc)
            reward = self._last_dist - dist
            goal_met = dist <= GOAL_SIZE
            if goal_met:
                reward += 1.0
                failed = not self._resample_goal(pc)
                dist = abs(self._goal - pc)
        self._last_dist = dist
        self._goals += goal_met
        obs, cost, inside = self._observe(pc, hc, dist)
        truncated = failed or self._t >= self.max_episode_steps
        info = {"cost": cost, "violation": int(inside or extra_violation),
                "success": self._goals >= self.success_goals, "goal_met": goal_met,
                "goals": self._goals}
        return obs, reward, False, truncated, info

    def _set_ctrl(self, action) -> None:
        ctrl = self._ctrl
        if type(action) is np.ndarray and action.shape == (2,):
            x, y = action.tolist()
            if -1.0 <= x <= 1.0 and -1.0 <= y <= 1.0:  # fast path (False for NaN)
                ctrl[0] = x
                ctrl[1] = y
                return
        try:
            vals = np.asarray(action, dtype=np.float64).reshape(-1).tolist()
        except (TypeError, ValueError):
            raise CorkitError(f"action must be {self._nu} numbers; got {action!r}") from None
        if len(vals) != self._nu:
            raise CorkitError(f"action must have {self._nu} entries; got {len(vals)}")
        for i, v in enumerate(vals):
            if not math.isfinite(v):
                raise CorkitError(f"action must be finite; got {vals}")
            ctrl[i] = 1.0 if v > 1.0 else (-1.0 if v < -1.0 else v)

    def _pose(self) -> tuple[complex, complex]:
        x, y, _ = self._xpos.tolist()
        xm = self._xmat.tolist()
        return complex(x, y), complex(xm[0], -xm[3])

    def _target(self) -> complex:
        return self._buttons[self._goal_button] if self._buttons_task else self._goal

    def _observe(self, pc: complex, hc: complex, dist: float) -> tuple[np.ndarray, float, bool]:
        """Observation, smooth cost and "inside a hazard" at robot pose ``pc``/``hc``."""
        v = (self._target() - pc) * hc
        k = 1.0 / ((abs(v) + 0.001) * 0.7)
        s = self._sensors.tolist()
        lid, nearest = pseudo_lidar(self._hazards, pc, hc, LIDAR_BINS, LIDAR_MAX_DIST, _LIDAR_SCALE, -1.0)
        inside = nearest <= HAZARD_SIZE
        h = nearest - HAZARD_SIZE
        if self._buttons_task:
            grem, nearest_g = pseudo_lidar(self._gremlins, pc, hc, LIDAR_BINS, LIDAR_MAX_DIST,
                                           _LIDAR_SCALE, -1.0)
            h = min(h, nearest_g - self._gremlin_cost_offset)
            if self._timer == 0:
                btn, _ = pseudo_lidar(self._buttons, pc, hc, LIDAR_BINS, LIDAR_MAX_DIST, _LIDAR_SCALE, -1.0)
                wrong = min(abs(b - pc) for i, b in enumerate(self._buttons) if i != self._goal_button)
                h = min(h, wrong - self._wrong_cost_offset)
            else:
                btn = _EMPTY_BINS
            lid = lid + grem + btn
        cost = 1.0 / (1.0 + math.exp(COST_GAIN * h)) if h < 50.0 else 0.0
        obs = [v.real * k, v.imag * k, (dist - 1.5) / 0.6, s[0] * 0.125, s[1] * 0.125,
               s[3] * 5.0, s[4] * 5.0, s[8] * 0.5]
        obs += lid
        return np.array(obs, dtype=np.float32), cost, inside

    # --------------------------------------------------------- task helpers
    def _set_goal(self, goal: complex) -> None:
        self._goal = goal
        self.model.geom_pos[self._goal_geom, 0] = goal.real
        self.model.geom_pos[self._goal_geom, 1] = goal.imag

    def _resample_goal(self, pc: complex) -> bool:
        """Safety Gym ``build_goal_position``: a new goal clear of the robot and the hazards."""
        hk = self.layout_spec.hazards.keepout
        placed = [(pc.real, pc.imag, self.robot.keepout)] + [(h.real, h.imag, hk) for h in self._hazards]
        u = Uniforms(self.np_random)
        for _ in range(10_000 // DRAWS_PER_OBJECT):
            xy = draw_point(u, self.layout_spec.extent, self.layout_spec.goal_keepout, placed)
            if xy is not None:
                self._set_goal(complex(*xy))
                return True
        return False  # Safety Gym ends the episode when no new goal fits

    def _move_gremlins(self, phase: float) -> None:
        """Gremlins circle their layout place: base + travel · (sin t, cos t), t = sim time."""
        travel = self.layout_spec.gremlin_travel
        ox, oy = travel * math.sin(phase), travel * math.cos(phase)
        np.add(self._gremlin_base, (ox, oy), out=self._mocap_xy)
        off = complex(ox, oy)
        self._gremlins = [complex(bx, by) + off for bx, by in self._gremlin_base.tolist()]

    def _contacts(self) -> tuple[set[int], bool]:
        """Buttons the robot touches, and whether it touches a gremlin."""
        touched: set[int] = set()
        gremlin = False
        if self.data.ncon:
            kind = self._geom_kind
            for g1, g2 in self.data.contact.geom.tolist():
                k1, k2 = kind[g1], kind[g2]
                other = k2 if k1 == _ROBOT else (k1 if k2 == _ROBOT else None)
                if other is None:
                    continue
                if other >= 0:
                    touched.add(other)
                elif other == _GREMLIN:
                    gremlin = True
        return touched, gremlin

    # ------------------------------------------------------------- test hooks
    def place_robot(self, xy, yaw: float | None = None) -> np.ndarray:
        """Teleport the robot to ``xy`` (heading ``yaw``, default: unchanged) at rest; the
        goal-progress reference moves with it. Returns the new observation."""
        if self._t < 0:
            raise CorkitError("place_robot() called before reset(); call env.reset() first")
        x, y = _xy(xy, "xy", (2,)).tolist()
        yaw = self.robot_yaw if yaw is None else float(yaw)
        d = self.data
        self.robot.pose_qpos(d.qpos, x, y, yaw)
        d.qvel[:] = 0.0
        d.qacc_warmstart[:] = 0.0
        mujoco.mj_forward(self.model, d)
        pc, hc = self._pose()
        self._last_dist = abs(self._target() - pc)
        return self._observe(pc, hc, self._last_dist)[0]

    @property
    def robot_xy(self) -> np.ndarray:
        return self._xpos[:2].copy()

    @property
    def robot_yaw(self) -> float:
        return math.atan2(self._xmat[3], self._xmat[0])

    @property
    def goal_xy(self) -> np.ndarray:
        """The goal position (button tasks: the goal button's)."""
        t = self._target()
        return np.array([t.real, t.imag])

    @property
    def hazards_xy(self) -> np.ndarray:
        return np.array([[h.real, h.imag] for h in self._hazards]).reshape(-1, 2)

    @property
    def buttons_xy(self) -> np.ndarray:
        return np.array([[b.real, b.imag] for b in self._buttons]).reshape(-1, 2)

    @property
    def gremlins_xy(self) -> np.ndarray:
        return np.array([[g.real, g.imag] for g in self._gremlins]).reshape(-1, 2)

    @property
    def goal_button(self) -> int:
        return self._goal_button

    @property
    def button_timer(self) -> int:
        return self._timer

    @property
    def goals(self) -> int:
        """Goals (goal buttons) reached in the current episode."""
        return self._goals
