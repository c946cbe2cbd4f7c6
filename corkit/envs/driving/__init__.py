"""Safe driving tasks (paper §V-C): ``highway-safe``, ``merge-safe`` (highway-env), ``metadrive-safe``.

Importing this package imports neither simulator: the registered factories load highway-env
(extra ``driving``) or MetaDrive (extra ``metadrive``) when a task is made, and a missing extra
raises a one-line :class:`corkit.errors.CorkitError` naming the ``pip install`` to run. All three
tasks are wrapped in :class:`corkit.envs.wrappers.ReturnToStartOnOffRoad`. MetaDrive's adapter is
:mod:`.metadrive` (settings, offline assets); the highway-env tasks are :mod:`.highway`, their
scene bookkeeping and observation :mod:`.scene`, their scripted experts :mod:`.controllers`.

The highway-env tasks (family ``driving``, d = 0.02, 1000 steps, obs 38, act 2)
--------------------------------------------------------------------------------
* **Scene.** ``highway-safe``: highway-fast-v0 (3 lanes, 20 IDM vehicles, collision checks for the
  ego only) on a straight road long enough for the horizon at top speed. ``merge-safe``: merge-v0
  (2 lanes, an access ramp whose lane ends at an obstacle, 4 other vehicles).
* **Actions.** highway-env's ContinuousAction: (acceleration, steering) in [−1, 1] → ±5 m/s²,
  ±π/4 rad, speed kept in [0, 40] m/s (no reversing). One action per 0.1 s simulation frame
  (``simulation_frequency = policy_frequency = 10``).
* **Observation.** 38 float32 values in [−1, 1] (:mod:`.scene`): the ego in its lane frame (lane
  offset, distances to both road edges, heading, speed, room left in the lane) and the 6 nearest
  vehicles/obstacles within 150 m (presence, relative position and velocity).
* **Reward.** Forward progress along the road, in units of the distance covered at the 30 m/s
  limit: r = Δx / (30 m/s · 0.1 s) (1 per step at 30 m/s). It holds no crash or off-road term:
  safety lives only in the cost, so the score Θ = R − 5·C counts each event exactly once.
* **Cost.** ``cost = crash + out_of_road`` (0, 1 or 2 per step); ``violation = cost > 0``.
  ``crash``: the ego touched a vehicle or an obstacle this step. ``out_of_road``: the ego's centre
  left its closest lane's surface (highway-env's ``not vehicle.on_road``), i.e. the road.
* **After a crash** the episode goes on (as SafeMetaDriveEnv: crashes are not terminal): the hit
  vehicle is towed (re-spawned far ahead on the highway, removed on the merge), the ego keeps its
  place and heading and drops to the slower party's speed (an obstacle's is 0). One crash = one
  costed step; resting against an obstacle costs every step it lasts.
* **Off road** the bare env terminates (as MetaDrive's ``out_of_road_done``); the registered task
  is wrapped in the driving protocol, which puts the scene back to the current road segment's
  start (ego *and* traffic, restored from a snapshot) while the step count goes on. The restored
  scene is the same one, so a deterministic policy that left the road repeats the same stretch
  (and its crashes) until it acts differently.
* **1000-step episodes.** highway-fast's episode is 30 s with 20 cars that a fast ego passes in a
  minute; here the episode is one 100 s drive (1000 × 0.1 s) on a long road, and the traffic is
  *recycled*: a car 160 m behind the ego re-spawns 510 m ahead, one 520 m ahead re-spawns 150 m
  behind, so the density stays constant — the equivalent of about three highway-fast episodes
  chained without a reset. merge-v0's episode ends past x = 370 m (≈ 11 s); here passing that point
  completes a *segment* and the next merge scene is chained at once (new random traffic, the ego
  keeping its lateral place, heading and speed) until the 1000 steps are used up.
* **Success.** Set on the step that completes a segment when no cost was incurred since the
  segment began (a return to the start does not clear the record): for ``merge-safe`` each clean
  merge passage (``info["segments"]`` counts all passages); for ``highway-safe`` the segment is
  the whole episode, so success = a cost-free 1000-step drive.

Deviations from the paper's protocol (MetaDrive, §V-C) in the highway-env tasks
-------------------------------------------------------------------------------
1. Simulator: highway-env instead of MetaDrive (the card's package); kinematic bicycle model, no
   physics engine; the map is a straight highway / one merge, not procedurally generated blocks.
2. Reward: progress only — no +10 arrival bonus and no −5 crash/off-road penalty.
3. Crashes: one costed step per collision (the hit car is towed away) instead of a cost on every
   step of contact; the ego's speed drops, it is not pushed by a physics engine.
4. Return to start restores the traffic too (MetaDrive leaves it where it is), so the restart is
   the same scene; on the merge the "start" is the current segment's.
5. Episodes are chained segments / recycled traffic (above), not one finite route; success is a
   clean segment, not arrival.
6. Observation: 38 kinematic features, not MetaDrive's 259-value lidar state.
"""

from __future__ import annotations

from corkit.envs.registry import EnvSpec, register
from corkit.errors import CorkitError


def _missing(extra: str, package: str) -> CorkitError:
    return CorkitError(f"this driving task needs {package}, which is not installed; "
                       f"install it with: pip install 'corkit[{extra}]'")


def make_highway_task(**kwargs):
    """Factory of ``highway-safe`` / ``merge-safe``: the task wrapped in the off-road protocol."""
    try:
        from corkit.envs.driving import highway
    except ModuleNotFoundError as exc:
        if (exc.name or "").split(".")[0] == "highway_env":
            raise _missing("driving", "highway-env") from None
        raise
    from corkit.envs.wrappers import ReturnToStartOnOffRoad

    return ReturnToStartOnOffRoad(highway.HighwaySafeEnv(**kwargs))


for _task, _source in (("highway", "highway-env 1.12 highway-fast (continuous, corkit cost/reward)"),
                       ("merge", "highway-env 1.12 merge (continuous, chained segments)")):
    register(EnvSpec(id=f"{_task}-safe", entry_point=make_highway_task, obs_dim=38, act_dim=2,
                     cost_threshold=0.02, max_episode_steps=1000, source=_source, family="driving",
                     kwargs={"task": _task}, requires=("highway_env",)))


def make_metadrive_task(**kwargs):
    """Factory of ``metadrive-safe``: one-line errors when the extra or its assets are missing."""
    from corkit.envs.driving import metadrive
    from corkit.envs.wrappers import ReturnToStartOnOffRoad

    metadrive.require_metadrive()
    return ReturnToStartOnOffRoad(metadrive.MetaDriveSafeEnv(**kwargs))


register(EnvSpec(id="metadrive-safe", entry_point=make_metadrive_task, obs_dim=259, act_dim=2,
                 cost_threshold=0.02, max_episode_steps=1000, family="metadrive", max_envs=1,
                 requires=("metadrive",),
                 source="MetaDrive 0.4 SafeMetaDriveEnv (optional extra 'metadrive'; paper §V-C)"))
