"""Environments that honour corkit's SafeEnv contract.

SafeEnv contract (DESIGN.md): a gymnasium ≥ 1.0 ``Env`` whose observations are float32
vectors and whose ``step`` returns the standard 5-tuple with ``info`` always holding

* ``cost`` — float ≥ 0, the per-step cost the constraint is written on;
* ``violation`` — 0 or 1, whether a binary constraint violation happened this step;
* ``success`` — bool, whether the episode has met the task's success criterion (at this step
  or before; evaluation counts an episode as a success if it is true at any step). The
  criterion is the task's: the navigation tasks need ``success_goals`` goals in one episode
  (:mod:`corkit.envs.nav`, item 13), the driving tasks reaching the destination, the toy CMDP
  ending near its safe optimum;

plus task counters where they apply (``goal_met`` and ``goals``, ``crash``, ``out_of_road``). ``reset``
returns ``info`` with the same keys (cost 0). Seeding is deterministic.

Use :func:`make` (``corkit.envs.make("point-goal1", seed=0)``) and :func:`ids`. Importing
this package also registers every task with Gymnasium (``gymnasium.make("corkit/PointGoal1-v0")``,
:mod:`corkit.envs.gym_ids`); :mod:`corkit.envs.safety_gymnasium` gives them the six-value
Safety-Gymnasium step API; and ``make`` / ``spec`` accept ``module:factory`` for a user's own
Gymnasium env whose info carries ``cost`` (:mod:`corkit.envs.external`).
"""

from corkit.envs.registry import EnvSpec, ids, make, register, spec, specs
from corkit.envs.seeding import episode_seed

INFO_KEYS = ("cost", "violation", "success")


def step_cv(info: dict) -> int:
    """The constraint violations (CV) a step counts: its 0/1 ``violation`` plus, when a task
    ends the episode on contact (Jackal), the ``terminal_violations`` of the steps it cut off."""
    return int(info.get("violation", 0)) + int(info.get("terminal_violations", 0))

register(
    EnvSpec(
        id="toy-cmdp",
        entry_point="corkit.envs.toy:ToyCMDP",
        obs_dim=2,
        act_dim=1,
        cost_threshold=0.25,
        max_episode_steps=50,
        source="corkit toy CMDP (numpy, no physics)",
        family="toy",
    )
)

# The native MuJoCo Safety-Gym tasks register here too; importing the package stays cheap
# (factories load MuJoCo only when a task is made).
import corkit.envs.nav  # noqa: E402,F401
import corkit.envs.jackal  # noqa: E402,F401  (pybullet: loaded when a task is made)
import corkit.envs.driving  # noqa: E402,F401  (highway-env, MetaDrive: loaded when made)

__all__ = ["EnvSpec", "INFO_KEYS", "episode_seed", "step_cv", "ids", "make", "register", "spec", "specs"]
