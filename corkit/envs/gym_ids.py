"""corkit's tasks as Gymnasium ids: ``gymnasium.make("corkit/PointGoal1-v0")``.

``import corkit.envs`` registers every task under the ``corkit`` namespace; the name is the
task id in CamelCase (``point-goal1`` → ``corkit/PointGoal1-v0``, ``toy-cmdp`` →
``corkit/ToyCMDP-v0``, ``metadrive-safe`` → ``corkit/MetaDriveSafe-v0``). What
``gymnasium.make`` returns is exactly the env ``corkit.envs.make`` builds (the same factory,
so the same dynamics, seeding and SafeEnv ``info`` keys ``cost``, ``violation``, ``success``),
inside Gymnasium's usual wrappers: ``TimeLimit`` at the task's ``max_episode_steps``,
``OrderEnforcing`` and the ``PassiveEnvChecker``. The entry point is ``corkit.envs.make``
itself: the spec's ``kwargs`` hold the corkit id (``env_id``), so ``gymnasium.spec(id).kwargs``
says which task an id is, and other keyword arguments of ``gymnasium.make`` replace the task's
constructor arguments as ``corkit.envs.make`` overrides do. ``gymnasium.make_vec`` and other
libraries' env factories work unchanged.

A task whose simulator is an optional extra (``metadrive-safe``) is registered all the same;
making it without the extra raises corkit's one-line error naming the ``pip install``.
"""

from __future__ import annotations

import gymnasium as gym

NAMESPACE = "corkit"
VERSION = "v0"
# words whose CamelCase is not plain capitalisation
_SPELLING = {"cmdp": "CMDP", "metadrive": "MetaDrive"}


def gym_id(task_id: str) -> str:
    """``point-goal1`` → ``corkit/PointGoal1-v0``."""
    name = "".join(_SPELLING.get(w, w[:1].upper() + w[1:]) for w in task_id.split("-") if w)
    return f"{NAMESPACE}/{name}-{VERSION}"


def task_id(gymnasium_id: str) -> str | None:
    """The corkit task a Gymnasium id stands for (``corkit/PointGoal1-v0`` → ``point-goal1``),
    or None when it is not one of corkit's."""
    spec = gym.registry.get(gymnasium_id)
    if spec is None or spec.namespace != NAMESPACE:
        return None
    return spec.kwargs.get("env_id")


def register_with_gymnasium(spec, entry_point: str) -> None:
    """Register task ``spec`` (a :class:`corkit.envs.EnvSpec`) as ``gym_id(spec.id)``, built by
    ``entry_point`` (``corkit.envs.registry:make``) with ``env_id=spec.id``."""
    gid = gym_id(spec.id)
    # re-registering replaces the entry quietly, as corkit's own register() does
    # (gymnasium would warn "Overriding environment …")
    gym.registry.pop(gid, None)
    gym.register(id=gid, entry_point=entry_point, max_episode_steps=spec.max_episode_steps,
                 kwargs={"env_id": spec.id})
