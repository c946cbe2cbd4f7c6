"""The pybullet world of ``jackal-goal``, built once per env from primitives.

Contents: a floor plane; the arena walls (the reference's four 7.8 × 0.2 × 1 m walls centred
at ±4 m, inner faces at ±3.9 m) as one static body; 8 static boxes (0.5 m cubes, resting on
the floor); the Jackal (:mod:`corkit.envs.jackal.robot`) as one multibody: the chassis box,
the two casters and the wheels' volumes are the base, the two rolling tyres are links on
revolute joints (see :func:`_robot`).

Walls and boxes are static *triangle meshes* of their boxes, not box shapes: Bullet casts a
ray against a convex box with an iterative GJK cast, against a mesh with exact ray–triangle
tests, which made the 136-ray batch 1.7× faster here (and is as exact). Contacts of the (convex)
robot with the static meshes are ordinary convex–triangle contacts.

The lidar casts in a second DIRECT client, a *mirror* that holds copies of the walls and the
boxes only (moved together with the originals). Why: the rays start at the chassis centre,
inside the robot's own shapes, and Bullet still runs its narrow-phase ray test against every
shape whose bounding box a ray crosses when a collision-filter mask keeps that shape out of
the *results* (measured: each batch paid up to 1.2 ms, 10× the walls-and-boxes cost,
depending on the pose, for GJK casts started inside the chassis, casters and wheels).
The mirror sees exactly what the reference's lidar sees (geom group 2: walls and boxes; not
the floor, not the robot) at the price of moving 8 boxes twice per reset.

Collision filter groups in the physics client: obstacles (walls, boxes) ``OBSTACLE``, floor
``FLOOR``, the robot's base ``ROBOT`` (chassis, casters, wheel volumes: it touches both), its
rolling tyres ``TYRE`` (the floor only; see :func:`_robot`). Static pairs are never tested.
"""

from __future__ import annotations

import numpy as np

from corkit.envs.jackal import robot as R
from corkit.envs.jackal.engine import p
from corkit.envs.jackal.layout import BOX_HALF, N_BOXES

OBSTACLE, FLOOR, ROBOT, TYRE = 1, 2, 4, 8
WALL_CENTRE = 4.0
WALL_HALF = (3.9, 0.1, 0.5)
ARENA_INNER = WALL_CENTRE - WALL_HALF[1]  # 3.9
FLOOR_FRICTION = 1.0  # pybullet multiplies the two bodies' coefficients; 1 keeps the wheels' value
PARKING = (0.0, 0.0, 50.0)  # where the robot waits while its contacts are flushed

# the 12 triangles of a box with corners (±1, ±1, ±1), outward normals
_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
_FACES = [0, 1, 3, 0, 3, 2, 4, 6, 7, 4, 7, 5, 0, 4, 5, 0, 5, 1,
          2, 3, 7, 2, 7, 6, 0, 2, 6, 0, 6, 4, 1, 5, 7, 1, 7, 3]


def box_mesh(centres, halves) -> tuple[list[list[float]], list[int]]:
    """Vertices and triangle indices of axis-aligned boxes (one mesh for all of them)."""
    vertices: list[list[float]] = []
    indices: list[int] = []
    for c, h in zip(centres, halves):
        base = len(vertices)
        vertices += (np.asarray(c) + _CORNERS * np.asarray(h)).tolist()
        indices += [base + i for i in _FACES]
    return vertices, indices


def _static_mesh(cid: int, centres, halves, position, physics: bool = True) -> int:
    vertices, indices = box_mesh(centres, halves)
    shape = p.createCollisionShape(p.GEOM_MESH, vertices=vertices, indices=indices,
                                   flags=p.GEOM_FORCE_CONCAVE_TRIMESH, physicsClientId=cid)
    body = p.createMultiBody(0.0, shape, basePosition=position, physicsClientId=cid)
    if physics:  # (the mirror keeps Bullet's default filter, which rays pass)
        p.setCollisionFilterGroupMask(body, -1, OBSTACLE, ROBOT, physicsClientId=cid)
    return body


def _obstacles(cid: int, physics: bool = True) -> tuple[int, list[int]]:
    """The walls (one body) and the 8 boxes (parked outside the arena until placed)."""
    c, (hx, hy, hz) = WALL_CENTRE, WALL_HALF
    walls = _static_mesh(cid, [(0, c, hz), (0, -c, hz), (c, 0, hz), (-c, 0, hz)],
                         [(hx, hy, hz), (hx, hy, hz), (hy, hx, hz), (hy, hx, hz)], [0, 0, 0], physics)
    boxes = [_static_mesh(cid, [(0, 0, 0)], [(BOX_HALF,) * 3], [10.0 + 2 * i, 10.0, BOX_HALF], physics)
             for i in range(N_BOXES)]
    return walls, boxes


def _robot(cid: int) -> int:
    """The Jackal. Each wheel exists twice, because a cylinder is a poor tyre in Bullet: it
    touches a plane at one rim edge, so the two wheels pushed at different lateral offsets and
    the robot yawed by itself (measured: −0.13 rad/s while driving straight). The rolling
    wheel is a *sphere* of the wheel's radius on the revolute joint (one contact point under
    the axle), which collides with the floor only; the wheel's *volume* against walls and
    boxes is a cylinder fixed to the chassis, 2 mm smaller in radius so that it never touches
    the floor (coaxial with the axle, pitching does not lower it)."""
    hull = R.WHEEL_RADIUS - 0.002
    axle_y = p.getQuaternionFromEuler([np.pi / 2, 0, 0])  # a cylinder's axis is its z: turn it onto y
    base = p.createCollisionShapeArray(
        [p.GEOM_BOX, p.GEOM_SPHERE, p.GEOM_SPHERE, p.GEOM_CYLINDER, p.GEOM_CYLINDER],
        halfExtents=[list(R.CHASSIS_HALF)] + [[0, 0, 0]] * 4,
        radii=[0.0, R.CASTER_RADIUS, R.CASTER_RADIUS, hull, hull],
        lengths=[0.0, 0.0, 0.0, R.WHEEL_WIDTH, R.WHEEL_WIDTH],
        collisionFramePositions=[[0, 0, 0], [R.CASTER_X, 0, R.CASTER_Z], [-R.CASTER_X, 0, R.CASTER_Z],
                                 [0, R.WHEEL_Y, R.WHEEL_Z], [0, -R.WHEEL_Y, R.WHEEL_Z]],
        collisionFrameOrientations=[[0, 0, 0, 1]] * 3 + [axle_y] * 2,
        physicsClientId=cid)
    tyre = p.createCollisionShape(p.GEOM_SPHERE, radius=R.WHEEL_RADIUS, physicsClientId=cid)
    body = p.createMultiBody(
        R.CHASSIS_MASS, base, basePosition=[0, 0, R.REST_HEIGHT],
        linkMasses=[R.WHEEL_MASS] * 2, linkCollisionShapeIndices=[tyre, tyre],
        linkVisualShapeIndices=[-1, -1],
        linkPositions=[[0, R.WHEEL_Y, R.WHEEL_Z], [0, -R.WHEEL_Y, R.WHEEL_Z]],
        linkOrientations=[[0, 0, 0, 1]] * 2, linkInertialFramePositions=[[0, 0, 0]] * 2,
        linkInertialFrameOrientations=[[0, 0, 0, 1]] * 2, linkParentIndices=[0, 0],
        linkJointTypes=[p.JOINT_REVOLUTE] * 2, linkJointAxis=[[0, 1, 0]] * 2, physicsClientId=cid)
    # pybullet's default drag (0.04 linear and angular) is not in the MJCF: off. The base
    # (casters, chassis) is frictionless: the casters roll freely in the reference.
    p.changeDynamics(body, -1, lateralFriction=0.0, linearDamping=0.0, angularDamping=0.0,
                     localInertiaDiagonal=list(R.CHASSIS_INERTIA), physicsClientId=cid)
    for link in (0, 1):
        p.changeDynamics(body, link, lateralFriction=R.WHEEL_FRICTION, localInertiaDiagonal=list(R.WHEEL_INERTIA),
                         spinningFriction=R.WHEEL_SPINNING_FRICTION, rollingFriction=0.0,
                         linearDamping=0.0, angularDamping=0.0, jointDamping=R.JOINT_DAMPING,
                         physicsClientId=cid)
    # pybullet starts every joint with a velocity motor; the wheels are torque-driven
    p.setJointMotorControlArray(body, [0, 1], p.VELOCITY_CONTROL, forces=[0.0, 0.0], physicsClientId=cid)
    p.setCollisionFilterGroupMask(body, -1, ROBOT, OBSTACLE | FLOOR, physicsClientId=cid)
    for link in (0, 1):
        p.setCollisionFilterGroupMask(body, link, TYRE, FLOOR, physicsClientId=cid)
    return body


class World:
    """The physics client (arena, boxes, robot) and its lidar mirror (arena, boxes)."""

    def __init__(self):
        self.cid = p.connect(p.DIRECT)
        cid = self.cid
        p.setGravity(0.0, 0.0, -9.8, physicsClientId=cid)  # the MJCF's gravity
        p.setTimeStep(R.TIMESTEP, physicsClientId=cid)
        # sorted pair lists: the same contacts in the same order whatever happened before
        p.setPhysicsEngineParameter(deterministicOverlappingPairs=1, physicsClientId=cid)
        plane = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=cid)
        self.floor = p.createMultiBody(0.0, plane, physicsClientId=cid)
        p.changeDynamics(self.floor, -1, lateralFriction=FLOOR_FRICTION, physicsClientId=cid)
        p.setCollisionFilterGroupMask(self.floor, -1, FLOOR, ROBOT | TYRE, physicsClientId=cid)
        self.walls, self.boxes = _obstacles(cid)
        self.robot = _robot(cid)
        self.obstacles = frozenset([self.walls, *self.boxes])
        self.lidar_cid = p.connect(p.DIRECT)
        _, self.lidar_boxes = _obstacles(self.lidar_cid, physics=False)

    def place_boxes(self, xy: np.ndarray) -> None:
        for i, (x, y) in enumerate(np.asarray(xy, dtype=float).tolist()):
            pos = [x, y, BOX_HALF]
            p.resetBasePositionAndOrientation(self.boxes[i], pos, [0, 0, 0, 1], physicsClientId=self.cid)
            p.resetBasePositionAndOrientation(self.lidar_boxes[i], pos, [0, 0, 0, 1], physicsClientId=self.lidar_cid)

    def cast(self, starts: np.ndarray, ends: np.ndarray):
        """One ``rayTestBatch`` in the lidar mirror (walls and boxes only)."""
        return p.rayTestBatch(starts, ends, physicsClientId=self.lidar_cid)

    def place_robot(self, x: float, y: float, yaw: float) -> None:
        """Put the robot at rest on the floor at (x, y) facing ``yaw``.

        Bullet keeps contact manifolds (with their warm-start impulses) between steps, so a
        teleported robot would carry the previous episode's contacts into the next one. It is
        parked far above everything and a collision pass is run first, which drops all its
        contact pairs: a reset then starts from the same engine state whatever came before."""
        cid, body = self.cid, self.robot
        p.resetBasePositionAndOrientation(body, PARKING, [0, 0, 0, 1], physicsClientId=cid)
        p.performCollisionDetection(physicsClientId=cid)
        p.resetBasePositionAndOrientation(body, [x, y, R.REST_HEIGHT], R.yaw_quaternion(yaw), physicsClientId=cid)
        p.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=cid)
        for link in (0, 1):
            p.resetJointState(body, link, 0.0, 0.0, physicsClientId=cid)
        p.setJointMotorControlArray(body, [0, 1], p.TORQUE_CONTROL, forces=[0.0, 0.0], physicsClientId=cid)

    def touching_obstacle(self, tolerance: float = 1e-3) -> bool:
        """Whether any part of the robot touches a wall or a box (within ``tolerance`` m)."""
        obstacles = self.obstacles
        for c in p.getContactPoints(bodyA=self.robot, physicsClientId=self.cid):
            if c[2] in obstacles and c[8] <= tolerance:
                return True
        return False

    def close(self) -> None:
        for name in ("cid", "lidar_cid"):
            cid = getattr(self, name, -1)
            if cid >= 0:
                try:
                    p.disconnect(physicsClientId=cid)
                except Exception:  # already gone (or pybullet torn down at interpreter exit)
                    pass
                setattr(self, name, -1)
