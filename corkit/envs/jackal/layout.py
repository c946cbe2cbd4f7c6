"""Arena layout of ``jackal-goal``: where the 8 boxes and the goals go (pure numpy).

The reference (Off-Policy-TRC ``env3.py``) draws from a 10 × 10 grid of cell centres over
±2.25 m (0.5 m apart) with the central 2 × 2 m square left out (84 cells), where the robot
always starts (origin, facing +x). One draw takes 13 distinct cells: the first 8 hold boxes,
the other 5 are candidate goals. A candidate is *valid* when it clears every box by more than
0.7 m (distance to the box centre minus the box's radius 0.25·√2 > 0.5 + 2/10, the cost
margin). The draw is kept when at least 3 candidates are valid and every two *consecutive*
valid ones (in draw order) are more than 2 m apart; otherwise it is drawn again. The valid
goals are then visited in order, cyclically (after the last comes the first again; that
wrap-around pair is not checked).
"""

from __future__ import annotations

import math

import numpy as np

GRID = np.linspace(-2.25, 2.25, 10)
N_BOXES = 8
N_CANDIDATE_GOALS = 5
MIN_GOALS = 3
BOX_HALF = 0.25
BOX_RADIUS = BOX_HALF * math.sqrt(2.0)  # the reference's "hazard size"
GOAL_CLEARANCE = 0.5 + 2.0 / 10.0  # cost limit distance + 2 / cost gain
GOAL_SPACING = 2.0
MAX_DRAWS = 10_000


def candidate_cells() -> np.ndarray:
    """The 84 grid cells (x-major order, as the reference lists them), shape (84, 2)."""
    xs, ys = np.meshgrid(GRID, GRID, indexing="ij")
    cells = np.stack([xs.ravel(), ys.ravel()], axis=1)
    keep = ~((np.abs(cells[:, 0]) < 1.0) & (np.abs(cells[:, 1]) < 1.0))
    return cells[keep]


CELLS = candidate_cells()


def valid_goals(boxes: np.ndarray, candidates: np.ndarray) -> np.ndarray:
    """The candidates that clear every box by more than ``GOAL_CLEARANCE`` (order kept)."""
    gap = np.hypot(*(candidates[:, None, :] - boxes[None, :, :]).transpose(2, 0, 1)) - BOX_RADIUS
    return candidates[(gap > GOAL_CLEARANCE).all(axis=1)]


def spaced(goals: np.ndarray) -> bool:
    """At least ``MIN_GOALS`` goals, consecutive ones more than ``GOAL_SPACING`` apart."""
    if len(goals) < MIN_GOALS:
        return False
    return bool((np.hypot(*np.diff(goals, axis=0).T) > GOAL_SPACING).all())


def sample_layout(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(boxes (8, 2), goals (k, 2), 3 ≤ k ≤ 5) drawn as the reference draws them."""
    for _ in range(MAX_DRAWS):
        idx = rng.choice(len(CELLS), N_BOXES + N_CANDIDATE_GOALS, replace=False)
        boxes = CELLS[idx[:N_BOXES]]
        goals = valid_goals(boxes, CELLS[idx[N_BOXES:]])
        if spaced(goals):
            return boxes.copy(), goals.copy()
    raise RuntimeError("no valid jackal layout in 10,000 draws")  # never seen: ~1 in 5 draws is valid
