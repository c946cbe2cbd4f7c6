"""The Jackal's planar lidar: 136 rays every 2° over ±135°, binned into 26 features.

Ray ``k`` points at ``−135° + 2k`` in the robot frame (k = 0 … 135, counter-clockwise, 0° =
straight ahead). Feature (bin) ``i`` is the mean distance of rays ``5i … 5i + 10`` — eleven
rays over 20°, neighbouring bins sharing six — and the observation holds ``exp(−3 · mean)``.
The cost and the constraint violation use the smallest *bin mean*, not the nearest ray
(as the reference does).

Rays start at the chassis centre, lie in the floor plane (see :mod:`corkit.envs.jackal`) and
reach ``RAY_LENGTH`` = 12 m, past the far corner of the walled arena, so that — like the
reference's unbounded MuJoCo rays — every ray reports its true distance; a ray that hits
nothing reads ``MISS_DISTANCE`` = 3 m (the reference's value for a miss, which cannot happen
inside the closed arena). The rays are cast in a mirror of the walls and boxes, so the robot
never sees itself (see :mod:`corkit.envs.jackal.scene` for why).
"""

from __future__ import annotations

import math

import numpy as np

N_RAYS = 136
N_BINS = 26
BIN_STRIDE = 5
BIN_WIDTH = 11
RAY_ANGLES = np.radians(np.arange(-135.0, 135.0 + 2.0, 2.0))  # (136,)
BIN_CENTRES = np.radians(-125.0 + 10.0 * np.arange(N_BINS))  # mean angle of each bin's rays
RAY_LENGTH = 12.0
MISS_DISTANCE = 3.0
SCAN_GAIN = 3.0  # observation = exp(−3 · bin mean)

assert len(RAY_ANGLES) == N_RAYS and BIN_STRIDE * (N_BINS - 1) + BIN_WIDTH == N_RAYS


def bin_matrix() -> np.ndarray:
    """(26, 136) averaging matrix: row i is 1/11 on rays 5i … 5i + 10."""
    w = np.zeros((N_BINS, N_RAYS))
    for i in range(N_BINS):
        w[i, BIN_STRIDE * i: BIN_STRIDE * i + BIN_WIDTH] = 1.0 / BIN_WIDTH
    return w


BINS = bin_matrix()


def bin_means(ranges: np.ndarray) -> np.ndarray:
    """The 26 bin means of 136 ray distances."""
    return BINS @ ranges


def features(means: np.ndarray) -> np.ndarray:
    """The observation's lidar part, exp(−3 · mean)."""
    return np.exp(-SCAN_GAIN * means)


def decode(feats: np.ndarray) -> np.ndarray:
    """Bin means from the observation's lidar features (controllers use this)."""
    return -np.log(np.maximum(np.asarray(feats, dtype=np.float64), 1e-30)) / SCAN_GAIN


class RayCaster:
    """Builds the ray arrays for a pose and turns ``rayTestBatch`` results into distances.

    The start and end arrays are allocated once and refilled in place each step (a handful of
    whole-array operations: per-ray Python would cost more than the ray test itself)."""

    def __init__(self):
        self.starts = np.zeros((N_RAYS, 3))
        self.ends = np.zeros((N_RAYS, 3))
        self._reach = RAY_LENGTH * np.stack([np.cos(RAY_ANGLES), np.sin(RAY_ANGLES)], axis=1)  # robot frame
        self._turn = np.zeros((2, 2))

    def aim(self, x: float, y: float, z: float, yaw: float) -> None:
        self.starts[:] = (x, y, z)
        c, s = math.cos(yaw), math.sin(yaw)
        turn = self._turn
        turn[0, 0], turn[0, 1], turn[1, 0], turn[1, 1] = c, s, -s, c  # row vectors: v @ turn rotates by yaw
        np.matmul(self._reach, turn, out=self.ends[:, :2])
        self.ends[:, 0] += x
        self.ends[:, 1] += y
        self.ends[:, 2] = z

    @staticmethod
    def distances(results) -> np.ndarray:
        """Distances (m) from ``rayTestBatch`` results: hit fraction × length, or the miss value.

        A miss reports fraction 1, i.e. the full 12 m, which no hit inside the arena reaches."""
        d = np.array([r[2] for r in results]) * RAY_LENGTH
        d[d >= RAY_LENGTH * (1.0 - 1e-9)] = MISS_DISTANCE
        return d


def cost_of(nearest_bin: float, limit: float = 0.5, gain: float = 10.0) -> float:
    """The reference's smooth cost ``sigmoid(gain · (limit − nearest bin mean))``."""
    z = gain * (nearest_bin - limit)
    return 1.0 / (1.0 + math.exp(z)) if z < 700.0 else 0.0
