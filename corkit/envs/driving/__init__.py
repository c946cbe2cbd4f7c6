"""Safe driving tasks (highway-env, MetaDrive); placeholder docstring, rewritten below."""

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
                     kwargs={"task": _task}))
