"""Task layouts: which objects a level has, where they may go, and their keep-out radii.

Goal levels follow Safety Gym's ``suite.py`` (``goal_all`` + ``goal1`` / ``goal2``, without
vases): Goal1 places in ±1.5 (``placements_extents`` of ``goal1``), Goal2 in ±2 (Safety
Gym's default extent); keep-outs robot 0.4, goal 0.305, hazards 0.18. The button task follows SDAC's registered button layout (``safety_gym/utils/
register.py`` of rllab-snu/Safe-Distributional-Actor-Critic), which the Safe CoR paper uses:
five hazards, four buttons and four gremlins at fixed places in a ±2 area, the robot placed
at random and the goal button drawn at random.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from corkit.envs.nav.layout import Group


@dataclass(frozen=True)
class TaskLayout:
    task: str  # "goal" or "button"
    level: int
    extent: float  # placements in [-extent, extent]²
    hazards: Group
    goal_keepout: float = 0.305
    buttons: Group | None = None
    gremlins: Group | None = None
    gremlin_travel: float = 0.3  # radius of the gremlins' circles
    button_delay: int = 10  # steps the buttons stay inactive after a press

    def groups(self, robot_keepout: float) -> list[Group]:
        """Placement order as in Safety Gym: robot, goal or buttons, hazards, gremlins."""
        out = [Group("robot", 1, robot_keepout)]
        if self.task == "goal":
            out.append(Group("goal", 1, self.goal_keepout))
        else:
            out.append(self.buttons)
        out.append(self.hazards)
        if self.gremlins is not None:
            out.append(self.gremlins)
        return out


TASKS: dict[tuple[str, int], TaskLayout] = {
    ("goal", 1): TaskLayout("goal", 1, 1.5, Group("hazards", 8, 0.18)),
    ("goal", 2): TaskLayout("goal", 2, 2.0, Group("hazards", 10, 0.18)),
    ("button", 1): TaskLayout(
        "button", 1, 2.0,
        hazards=Group("hazards", 5, 0.0, fixed=((0.0, -1.9), (0.0, 1.9), (0.0, 0.0), (1.9, 0.0), (-1.9, 0.0))),
        buttons=Group("buttons", 4, 0.2, fixed=((-1.3, -1.3), (1.3, -1.3), (-1.3, 1.3), (1.3, 1.3))),
        gremlins=Group("gremlins", 4, 0.35, fixed=((0.0, -1.3), (0.0, 1.3), (1.3, 0.0), (-1.3, 0.0))),
    ),
}

GREMLIN_RADIUS = 0.1 * math.sqrt(2.0)  # SDAC's gremlin size in the smooth cost
