"""The Jackal: dimensions, masses, the motor model and the PD velocity controller.

Geometry follows the reference MJCF (Off-Policy-TRC ``jackal.xml``): a 0.42 × 0.31 × 0.184 m
chassis box, two driven wheels (radius 0.098 m, 0.04 m wide) on the centre axle at
y = ±0.187795 m, and two ball casters (radius 0.048 m) 0.131 m ahead and behind — the real
Jackal's four skid-steered wheels appear in the reference as visual meshes only, and its
collision model is this differential drive. Masses are the real robot's (≈ 17 kg: the chassis
with casters 16 kg, each wheel 0.5 kg); see :mod:`corkit.envs.jackal` for why they differ
from the MJCF's.

Frames: the pybullet base frame sits at the chassis centre (= the centre of mass), 0.1555 m
above the floor at rest; the reference's body origin is 0.092 m lower, on the same vertical,
so planar positions, headings and velocities are the same.

Control (the reference's ``step``): the action sets *targets*; a PD loop turns them into wheel
torques at every 2 ms physics step, 16 steps per action.

* ``v_target = clip(v_target + a0 / 30, 0, 1)`` m/s (no reversing);
* ``ω_target = 0.8 · ω_target + 0.2 · a1`` rad/s (a low-pass on the turn command);
* ``cmd = 10 (v_target − v) − 0.001 v̇``, ``ang = 2 (ω_target − ω) − 0.001 ω̇`` with v, ω the
  body-frame forward velocity and yaw rate (the MJCF's velocimeter and gyro) and v̇, ω̇ their
  finite differences over one physics step;
* torque left = 0.3 (cmd − ang), right = 0.3 (cmd + ang) (motor gear 0.3, no torque limit).
"""

from __future__ import annotations

import math

# --- geometry (m) --------------------------------------------------------------------------
CHASSIS_HALF = (0.21, 0.155, 0.092)
WHEEL_RADIUS = 0.098
WHEEL_WIDTH = 0.04
WHEEL_Y = 0.187795
CASTER_RADIUS = 0.048
CASTER_X = 0.131
# the reference body origin is at the bottom face of the chassis; wheel axles 0.0345 m above
# it and casters 0.0155 m below it, so everything touches the floor when the origin is at
# 0.0635 m — the chassis centre is then at 0.0635 + 0.092.
BODY_ORIGIN_HEIGHT = WHEEL_RADIUS - 0.0345
REST_HEIGHT = BODY_ORIGIN_HEIGHT + CHASSIS_HALF[2]  # chassis centre above the floor: 0.1555
WHEEL_Z = 0.0345 - CHASSIS_HALF[2]  # wheel axle relative to the chassis centre
# The casters hang CASTER_GAP above the floor when the chassis is level. Two wheels and two
# casters on a rigid floor share the weight in whatever way Bullet's iterative solver settles
# on — measured: the casters took 99 % of it, and the wheels slipped in place. With the gap
# the wheels carry the weight and the chassis rocks onto a caster (≤ 0.9° of pitch) only to
# take the pitching moment of accelerating and braking, as on the real robot. MuJoCo's soft
# contacts share the load by penetration instead.
CASTER_GAP = 0.002
CASTER_Z = -0.0155 - CHASSIS_HALF[2] + CASTER_GAP

# --- masses (kg) -----------------------------------------------------------------------------
CHASSIS_MASS = 16.0
WHEEL_MASS = 0.5
TOTAL_MASS = CHASSIS_MASS + 2 * WHEEL_MASS


def box_inertia(mass: float, half: tuple[float, float, float]) -> tuple[float, float, float]:
    """Principal moments of a solid box (the chassis; the casters' share is neglected)."""
    x, y, z = (2.0 * h for h in half)
    return (mass * (y * y + z * z) / 12.0, mass * (x * x + z * z) / 12.0, mass * (x * x + y * y) / 12.0)


CHASSIS_INERTIA = box_inertia(CHASSIS_MASS, CHASSIS_HALF)
# a solid cylinder (pybullet would take its bounding box's); x, y (the axle), z
WHEEL_INERTIA = (WHEEL_MASS * (3 * WHEEL_RADIUS ** 2 + WHEEL_WIDTH ** 2) / 12.0,
                 0.5 * WHEEL_MASS * WHEEL_RADIUS ** 2,
                 WHEEL_MASS * (3 * WHEEL_RADIUS ** 2 + WHEEL_WIDTH ** 2) / 12.0)

# --- contact -------------------------------------------------------------------------------
WHEEL_FRICTION = 1.0  # MuJoCo's default sliding friction
# MuJoCo's default torsional friction (0.005 m; the MJCF's wheels have condim 4) resists a
# turn with 0.005 × the normal force: nothing on the reference's few-hundred-gram robot, but
# 0.8 N·m on 17 kg — as much as the turn loop's whole authority at 0.36 rad/s of error
# (measured: ω stalled at 0.14 rad/s for a 0.5 rad/s target). Left out, so that the velocity
# loop reaches its targets as in the reference.
WHEEL_SPINNING_FRICTION = 0.0
JOINT_DAMPING = 0.001  # the MJCF's default joint damping

# --- control ---------------------------------------------------------------------------------
TIMESTEP = 0.002
SUBSTEPS = 16  # int(1 / (0.002 · 30)) in the reference
CONTROL_FREQ = 30.0  # the action's scale for a0 and the observation's acceleration
V_MAX = 1.0
TURN_MEMORY = 0.8
KP_LIN, KD_LIN = 10.0, 0.001
KP_ANG, KD_ANG = 2.0, 0.001
GEAR = 0.3


def next_targets(v_target: float, w_target: float, a0: float, a1: float) -> tuple[float, float]:
    """The velocity targets after action (a0, a1), both already clipped to [−1, 1]."""
    v = v_target + a0 / CONTROL_FREQ
    v = 0.0 if v < 0.0 else (V_MAX if v > V_MAX else v)
    return v, TURN_MEMORY * w_target + (1.0 - TURN_MEMORY) * a1


def forward_axis(q: tuple[float, float, float, float]) -> tuple[float, float, float]:
    """The body x axis in the world from a pybullet quaternion (x, y, z, w)."""
    x, y, z, w = q
    return 1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)


def up_axis(q: tuple[float, float, float, float]) -> tuple[float, float, float]:
    """The body z axis in the world."""
    x, y, z, w = q
    return 2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)


def yaw_of(q: tuple[float, float, float, float]) -> float:
    fx, fy, _ = forward_axis(q)
    return math.atan2(fy, fx)


def yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    return 0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)
