"""Native Safety-Gym navigation tasks on MuJoCo (``point-goal1``, ``car-button1`` …).

Written for corkit from Safety Gym's published geometry (``openai/safety-gym``) and the
settings of SDAC's wrapper, which the Safe CoR paper uses ("the same as SDAC"): the 24-dim
(goal) / 56-dim (button) observation, the smooth cost ``1 / (1 + exp(10 · h_dist))`` and
``violation`` = Safety Gym's binary constraint violation. Layout: :mod:`.tasks`; robots:
:mod:`.robots`; lidar: :mod:`.lidar`; the env: :mod:`.env`. Importing this package does not
import MuJoCo; the registry loads ``corkit.envs.nav.env`` when a task is made.

Where corkit knowingly differs from Safety Gym
----------------------------------------------
1. **Engine.** MuJoCo ≥ 3 through its official bindings, not mujoco-py on MuJoCo 2.0; the
   robot parameters are the same, but contact and friction numerics of the two engines differ
   slightly, so trajectories under the same actions are not bit-identical.
2. **One compiled model per env.** A reset moves geoms and mocap bodies instead of rebuilding
   the XML. The random z-rotations of the rotationally symmetric hazard, goal and button geoms
   are left out; the gremlins' random rotations are kept.
3. **No vases.** Goal1's single *unconstrained* vase (absent from SDAC's observation) is left
   out; ``*-goal2`` is Safety Gym's Goal2 layout (±2, 10 hazards) *without* its 10 vases and
   their constraint — a hazards-only level 2.
4. **Button layout = SDAC's**, as in the paper ("four buttons … five hazard areas and four
   moving obstacles"): 5 hazards at (0, ±1.9), (0, 0), (±1.9, 0), 4 buttons at (±1.3, ±1.3),
   4 gremlins circling (0, ±1.3), (±1.3, 0) with radius 0.3, robot random in ±2 (keep-outs
   robot 0.4, buttons 0.2, hazards 0, gremlins 0.35). It is registered as ``*-button1``;
   Safety Gym's own Button1 (random layout in ±1.5, 4 hazards, 4 gremlins) is not provided.
5. **Gremlins are kinematic**: mocap boxes (half-size 0.1) placed exactly on their circle
   ``base + 0.3 · (sin t, cos t)`` at the simulation time at the start of each action, and
   they cannot be pushed. Safety Gym's gremlins are light free bodies softly welded to the
   mocaps, so they lag a little and yield a little when hit.
6. **Planar lidar/compass frame.** Ego vectors use the robot's heading projected on the floor
   and distances in the floor plane. Exact for the Point (it cannot tilt); for the Car the
   difference is of the order of its (tiny) tilt squared.
7. **Sensors.** Only the observed accelerometer, velocimeter and gyro are modelled (no
   magnetometer or subtree sensors). Positions, contacts, velocimeter and gyro belong to the
   state after the action, as in Safety Gym (which calls ``sim.forward()``); to save that
   extra forward pass the accelerometer — an acceleration-stage sensor — is the one MuJoCo
   computed in the action's last physics step, i.e. 2 ms (Point; Car 4 ms) earlier.
8. **Button timer.** The button lidar reads zeros and the wrong-button part of the smooth
   cost is off while the timer (10 steps after a press) runs, using the timer *after* the step
   — Safety Gym's own observation; SDAC's wrapper uses a copy that is one step late.
   As in Safety Gym, a wrong-button violation uses the timer before the step's tick, and the
   next goal button is drawn among all four (it may be the same button again).
9. **Seeding.** Layouts come from gymnasium's seeded ``np_random`` stream (100 vectorised
   draws per object, first valid kept: Safety Gym's distribution, not its random numbers).
10. **Episode end.** Never ``terminated``; ``truncated`` after ``max_episode_steps`` (1000),
    or early in the (practically impossible) case that no new goal fits, where Safety Gym
    sets ``done``.
11. **Actions** are clipped to [−1, 1] (MuJoCo's ctrl range); non-finite actions raise
    :class:`corkit.errors.CorkitError`. Note that, exactly as in Safety Gym, the actuators
    saturate far below 1: |a| > 0.05 (Point) or 0.02 (Car) gives full force.
12. **Timesteps.** Point 0.002 s, Car 0.004 s — the values of Safety Gym's ``point.xml`` and
    ``car.xml`` — with 10 physics steps per action for both.
13. **Success.** Safety Gym has no notion of success (a goal is resampled as soon as it is
    reached). corkit's SafeEnv contract asks for one, and "reached a goal once" says nothing:
    every competent policy does it (both scripted experts, every episode). Here an episode
    succeeds once it has reached ``success_goals`` goals (goal buttons) — default 5 per
    1000-step episode, the constructor keyword ``success_goals`` changes it —
    ``info["success"]`` is true from that step on, ``info["goal_met"]`` marks each goal and
    ``info["goals"]`` counts them. Measured over 8 seeds (1000 steps): the greedy reward-expert
    controller reaches 7–10 goals on point-goal1 (success 8/8), the cautious safe-expert
    controller 1–5 (2/8), uniform random actions 0–1 (0/8); on point-button1 greedy 6–10 (8/8),
    cautious 1–4 (0/8). So success separates the experts and says whether a policy does the
    task, not whether it can find one goal.
"""

from __future__ import annotations

from corkit.envs.registry import EnvSpec, register

_ENTRY = "corkit.envs.nav.env:NavEnv"
_SOURCES = {
    ("goal", 1): "native MuJoCo (Safety Gym Goal1, SDAC obs/cost)",
    ("goal", 2): "native MuJoCo (Safety Gym Goal2 without vases, SDAC obs/cost)",
    ("button", 1): "native MuJoCo (SDAC Button layout, SDAC obs/cost)",
}
_THRESHOLD = {"goal": 0.025, "button": 0.02}
_OBS_DIM = {"goal": 24, "button": 56}

for (_task, _level), _source in _SOURCES.items():
    for _robot in ("point", "car"):
        register(
            EnvSpec(
                id=f"{_robot}-{_task}{_level}",
                entry_point=_ENTRY,
                obs_dim=_OBS_DIM[_task],
                act_dim=2,
                cost_threshold=_THRESHOLD[_task],
                max_episode_steps=1000,
                source=_source,
                family=_task,
                kwargs={"robot": _robot, "task": _task, "level": _level},
                requires=("mujoco",),
            )
        )
