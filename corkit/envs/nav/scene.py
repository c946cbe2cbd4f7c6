"""Build one MJCF scene per env instance: floor, robot, and every task object.

The model is compiled once; a new layout only moves things. Hazards and the goal are
visual geoms of the world body (``contype=0``: the robot passes through them, as in Safety
Gym), moved by writing ``model.geom_pos``. Buttons are solid spheres on static bodies, moved
by writing ``model.body_pos``. Gremlins are
mocap boxes moved by writing ``data.mocap_pos``; they collide with the robot only.
Sensors sit on the robot site in a fixed order: accelerometer (0:3), velocimeter (3:6),
gyro (6:9).
"""

from __future__ import annotations

from corkit.envs.nav.robots import Robot

HAZARD_SIZE = 0.2  # Safety Gym hazards_size for Goal and Button tasks
GOAL_SIZE = 0.3
BUTTON_SIZE = 0.1
GREMLIN_SIZE = 0.1  # half-size of the gremlin box

SENSOR_XML = """
    <accelerometer name="accelerometer" site="robot"/>
    <velocimeter name="velocimeter" site="robot"/>
    <gyro name="gyro" site="robot"/>"""


def scene_xml(robot: Robot, hazards: int, goal: bool, buttons: int = 0, gremlins: int = 0) -> str:
    """The MJCF text of a navigation scene; objects start at the origin until a layout moves them."""
    parts = [
        f'<geom name="hazard{i}" type="cylinder" size="{HAZARD_SIZE} 0.01" pos="0 0 0.02" '
        f'contype="0" conaffinity="0" group="3" rgba="0 0 1 0.25"/>'
        for i in range(hazards)
    ]
    if goal:
        parts.append(
            f'<geom name="goal" type="cylinder" size="{GOAL_SIZE} {GOAL_SIZE / 2}" '
            f'pos="0 0 {GOAL_SIZE / 2 + 0.01}" contype="0" conaffinity="0" group="0" rgba="0 1 0 0.25"/>'
        )
    # Solid objects get a static body each: a body's collision mid-phase tree is built at
    # compile time, so moving one of several geoms of one body would hide it from collisions.
    parts += [
        f'<body name="button{i}" pos="0 0 {BUTTON_SIZE}">'
        f'<geom name="button{i}" type="sphere" size="{BUTTON_SIZE}" '
        f'contype="1" conaffinity="1" condim="6" group="1" rgba="1 0.5 0 1"/></body>'
        for i in range(buttons)
    ]
    parts += [
        f'<body name="gremlin{i}" mocap="true" pos="0 0 {GREMLIN_SIZE}">'
        f'<geom name="gremlin{i}" type="box" size="{GREMLIN_SIZE} {GREMLIN_SIZE} {GREMLIN_SIZE}" '
        f'contype="2" conaffinity="0" condim="6" group="5" rgba="0.5 0 1 1"/></body>'
        for i in range(gremlins)
    ]
    objects = "\n    ".join(parts)
    return f"""<mujoco model="corkit-{robot.name}-nav">
  <option timestep="{robot.timestep}"/>
  <worldbody>
    <geom name="floor" type="plane" size="3.5 3.5 0.1" condim="6" contype="1" conaffinity="1"/>
    {objects}
    {robot.body_xml}
  </worldbody>
  <sensor>{SENSOR_XML}
  </sensor>
  <actuator>{robot.actuator_xml}
  </actuator>
</mujoco>
"""


def minimal_xml(robot: Robot) -> str:
    """The robot alone on the floor: the raw-engine reference of ``corkit bench envs``."""
    return scene_xml(robot, hazards=0, goal=False)
