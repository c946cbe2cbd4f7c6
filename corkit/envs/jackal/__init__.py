"""The Jackal goal task on pybullet (``jackal-goal``): the paper's Jackal simulator.

The Safe CoR paper (§V-B) trains on "the Jackal simulator … the same as OffTRC", i.e.
Off-Policy-TRC's ``utils/jackal_env/env3.py`` with ``jackal.xml`` (Jackal-v2, MuJoCo). corkit
re-implements that task on pybullet (DIRECT, no GUI), written from the reference's published
settings: the 32-dim observation with the 136-ray lidar in 26 overlapping bins, the
acceleration/turn action through the PD velocity controller, the walled arena with 8 boxes
and the goal sequence, reward, smooth cost, CV and the contact termination. Robot and
controller: :mod:`.robot`; world: :mod:`.scene`; lidar: :mod:`.lidar`; layout: :mod:`.layout`;
the env: :mod:`.env`; scripted experts: :mod:`.controllers`. Importing this package does not
import pybullet; the registry loads ``corkit.envs.jackal.env`` when the task is made.

Contact termination and its info keys
-------------------------------------
When any part of the robot touches a wall or a box the episode ends (``terminated``). As in
the reference, that step's ``info["cost"]`` then includes ``γ (1 − γⁿ) / (1 − γ)`` (γ = 0.99,
n = steps left of the 1000): the discounted cost of sitting at cost 1 for the rest of the
episode, so a trainer that reads ``info["cost"]`` learns that a crash is the worst outcome,
and episode cost sums match the reference's. The extra part is also reported alone as
``info["terminal_cost"]`` (0 on every other step), so that a consumer can take it out. The
reference also adds n to its CV count; ``info["violation"]`` stays 0/1 as the SafeEnv contract
says, and the n steps come as ``info["terminal_violations"]`` — an evaluator that wants the
reference's CV adds it. ``info["crash"]`` is True on the contact step.

Where corkit knowingly differs from the MuJoCo original
-------------------------------------------------------
1. **Engine.** Bullet (pybullet 3.2) instead of MuJoCo 2.0 through mujoco-py. Bullet's contact
   model is a velocity-level sequential-impulse solver with rigid contacts, MuJoCo's a soft
   convex optimisation; trajectories under the same actions are
   not the same, only the settings are. Physics step 2 ms, 16 steps per action, gravity 9.8.
2. **Friction.** Tyres slide with μ = 1 (MuJoCo's default) and have neither torsional nor
   rolling friction: MuJoCo's default torsional coefficient (0.005 m, the MJCF's wheels have
   condim 4) is nothing on the reference's light robot but would stall the turn loop on a
   17 kg one (:mod:`.robot`). pybullet multiplies the two bodies' coefficients (the floor has
   1), where MuJoCo takes the larger. The casters are frictionless spheres fixed to the
   chassis instead of spheres on ball joints with MuJoCo's condim-6 friction: either way they
   roll or slide freely.
3. **Wheels and casters.** Bullet's cylinder touches a plane at one rim edge, which made the
   robot yaw by itself, so each wheel rolls on a *sphere* of the wheel's radius (one contact
   point under the axle, floor only) while a cylinder fixed to the chassis stands for its
   volume against walls and boxes. The casters hang 2 mm above the floor when the chassis is
   level, so that the driven wheels carry the weight (Bullet had put 99 % of it on rigid
   casters and the wheels slipped; MuJoCo's soft contacts share it by penetration).
4. **Masses.** The real Jackal's ≈ 17 kg (chassis 16 kg, wheels 0.5 kg each). The MJCF gives
   no masses, so MuJoCo computes them from its default density of 5 kg/m³ — a robot of a few
   hundred grams whose wheels are traction-limited. With the same gains (kp 10, gear 0.3, no
   torque limit) the heavier robot follows its velocity targets with a time constant of
   ≈ 0.3 s (forward) and ≈ 0.15 s (turn), where the light one keeps up with the target ramps
   almost at once: the same actions give smoother, slower speed changes here.
5. **Static boxes.** The reference's boxes are free 0.1 kg bodies that a robot could push;
   here they are static. Touching one ends the episode in both, so this only matters within
   the contact step. The goal marker (a visual, non-colliding cylinder) is not modelled.
6. **Contact test.** Any part of the robot (chassis, wheels, casters) touching a wall or a box
   ends the episode (penetration or a gap under 1 mm, after the action's last physics step);
   the reference tests the chassis box only, so its wheels — 5 cm wider than the chassis —
   may scrape a box without ending the episode.
7. **Lidar.** Rays are cast from the chassis centre in the floor plane (only the heading is
   used; the reference also tilts them with the body, which a robot on flat ground does not
   do measurably), in a mirror world of the walls and boxes (:mod:`.scene` says why). Ray
   length 12 m crosses the whole arena, like the reference's unbounded rays; walls and boxes
   are triangle meshes (exact ray hits, ≈ 1e-6 m).
8. **Sensors.** v and ω are the body-frame forward velocity and yaw rate of the chassis from
   pybullet's base velocity (the MJCF's velocimeter x and gyro z, same vertical axis); the
   observation's acceleration is their finite difference, exactly as the reference computes.
9. **Goal observation after a goal.** When a goal is reached, the returned observation
   already points at the next goal; the reference returns the state computed before it
   switched goals (one stale observation per goal reached).
10. **Seeding.** Layouts come from gymnasium's seeded ``np_random`` (the reference's rejection
    rule and grid, not its random numbers). The robot starts at the origin facing +x, as in
    the reference.
11. **Actions** are clipped to [−1, 1]; a non-finite action or one of the wrong shape raises
    :class:`corkit.errors.CorkitError`.
"""

from __future__ import annotations

from corkit.envs.registry import EnvSpec, register

register(
    EnvSpec(
        id="jackal-goal",
        entry_point="corkit.envs.jackal.env:JackalEnv",
        obs_dim=32,
        act_dim=2,
        cost_threshold=0.025,
        max_episode_steps=1000,
        source="pybullet Jackal (Off-Policy-TRC Jackal-v2 settings)",
        family="jackal",
        requires=("pybullet",),
    )
)
