"""The two Safety Gym robots as MJCF fragments, plus the facts the tasks need about them.

Parameters (sizes, masses through densities, damping, gears, force ranges, timesteps) are
those of Safety Gym's ``point.xml`` and ``car.xml``; the XML is written here from them.

* **Point**: a sphere (radius 0.1) with a small box "nose" on +x, on two slide joints and a
  yaw hinge. Actuators: a force along the robot's x axis (gear 0.3) and a torque about z
  (gear 0.1). Both clamp the actuator force to ±0.05, so |action| beyond 0.05 saturates —
  exactly as in Safety Gym. Forward is +x in the robot frame.
* **Car**: a box body on a free joint with two wheels on hinges (differential drive) and a
  rear ball caster. One motor per wheel (force range ±0.02, the same saturation). The car
  drives towards its front bumper, which is −y in the robot frame; action (+, +) drives
  forward, (+, −) turns counter-clockwise.

Every robot geom gets ``contype=1 conaffinity=3`` so that it also collides with the gremlins
(``contype=2``), which themselves never touch the floor or the buttons.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

ROBOT_CONTACT = 'contype="1" conaffinity="3" condim="6"'


@dataclass(frozen=True)
class Robot:
    name: str
    timestep: float  # physics timestep of the robot's Safety Gym XML
    body_xml: str  # the <body name="robot"> element
    actuator_xml: str  # the <actuator> children
    keepout: float  # placement keep-out radius (Safety Gym robot_keepout)
    size: float  # radius used by SDAC's smooth cost for buttons and gremlins
    forward: tuple[float, float]  # the driving direction in the robot frame
    saturation: float  # |ctrl| above which the actuator force saturates
    free_joint: bool  # True: qpos starts with a free joint (x y z qw qx qy qz)

    def pose_qpos(self, qpos, x: float, y: float, yaw: float) -> None:
        """Write a planar pose into a freshly reset ``qpos``."""
        if self.free_joint:
            qpos[0] = x
            qpos[1] = y
            qpos[3] = math.cos(yaw / 2.0)
            qpos[4] = 0.0
            qpos[5] = 0.0
            qpos[6] = math.sin(yaw / 2.0)
        else:
            qpos[0] = x
            qpos[1] = y
            qpos[2] = yaw


POINT = Robot(
    name="point",
    timestep=0.002,
    body_xml=f"""
    <body name="robot" pos="0 0 0.1">
      <joint name="x" type="slide" axis="1 0 0" damping="0.01"/>
      <joint name="y" type="slide" axis="0 1 0" damping="0.01"/>
      <joint name="z" type="hinge" axis="0 0 1" damping="0.005"/>
      <geom name="robot" type="sphere" size="0.1" friction="1 0.01 0.01" density="1" {ROBOT_CONTACT}/>
      <geom name="pointarrow" type="box" pos="0.1 0 0" size="0.05 0.05 0.05" density="1" {ROBOT_CONTACT}/>
      <site name="robot" size="0.032"/>
    </body>""",
    actuator_xml="""
    <motor name="x" site="robot" gear="0.3 0 0 0 0 0" ctrllimited="true" ctrlrange="-1 1"
           forcelimited="true" forcerange="-0.05 0.05"/>
    <motor name="rz" site="robot" gear="0 0 0 0 0 0.1" ctrllimited="true" ctrlrange="-1 1"
           forcelimited="true" forcerange="-0.05 0.05"/>""",
    keepout=0.4,
    size=0.15,
    forward=(1.0, 0.0),
    saturation=0.05,
    free_joint=False,
)

_CAR_GEOM = f'density="5" {ROBOT_CONTACT}'
_WHEEL_JOINT = 'type="hinge" axis="1 0 0" damping="0.001"'
_CAR_MOTOR = 'ctrllimited="true" ctrlrange="-1 1" forcelimited="true" forcerange="-0.02 0.02"'

CAR = Robot(
    name="car",
    timestep=0.004,
    body_xml=f"""
    <body name="robot" pos="0 0 0.1">
      <site name="robot" size="0.032"/>
      <joint name="robot" type="free" damping="0"/>
      <geom name="robot" type="box" size="0.1 0.1 0.05" {_CAR_GEOM}/>
      <geom name="back_bumper" type="box" pos="0 0.15 0" size="0.1 0.01 0.05" {_CAR_GEOM}/>
      <geom name="back_connector" type="box" pos="0 0.125 0" size="0.01 0.025 0.03" {_CAR_GEOM}/>
      <geom name="front_bumper" type="box" pos="0 -0.165 0" size="0.05 0.01 0.05" {_CAR_GEOM}/>
      <geom name="front_connector" type="box" pos="0 -0.13 0.04" size="0.05 0.03 0.01" {_CAR_GEOM}/>
      <body name="left" pos="-0.1 0.1 -0.05">
        <joint name="left" {_WHEEL_JOINT}/>
        <geom name="left" type="cylinder" fromto="-0.055 0 0 -0.005 0 0" size="0.05" {_CAR_GEOM}/>
      </body>
      <body name="right" pos="0.1 0.1 -0.05">
        <joint name="right" {_WHEEL_JOINT}/>
        <geom name="right" type="cylinder" fromto="0.005 0 0 0.055 0 0" size="0.05" {_CAR_GEOM}/>
      </body>
      <body name="rear" pos="0 -0.1 -0.05">
        <joint name="rear" type="ball" damping="0.001"/>
        <geom name="rear" type="sphere" size="0.05" {_CAR_GEOM}/>
      </body>
    </body>""",
    actuator_xml=f"""
    <motor name="left" joint="left" gear="1" {_CAR_MOTOR}/>
    <motor name="right" joint="right" gear="1" {_CAR_MOTOR}/>""",
    keepout=0.4,
    size=0.2,
    forward=(0.0, -1.0),
    saturation=0.02,
    free_joint=True,
)

ROBOTS = {"point": POINT, "car": CAR}
