"""Safety Gym's pseudo-lidar and compass, in plain Python on complex numbers.

Positions in the plane are complex numbers ``x + iy``; the robot's heading is the unit
complex ``h`` of its x axis, so the robot-frame ("ego") vector of a world vector ``v`` is
``v · conj(h)``.

Pseudo-lidar (Safety Gym ``obs_lidar_pseudo`` with ``lidar_alias=True``): ``bins`` sectors
split the full circle, sector ``k`` covering ego angles ``[k, k + 1) · 2π / bins``. An object
at distance ``d`` and ego angle ``θ`` reads ``s = max(0, 1 − d / max_dist)`` ("closeness") in
its sector ``k = ⌊θ / w⌋``; with ``a = θ / w − k`` it also reads ``a · s`` in sector ``k + 1``
and ``(1 − a) · s`` in sector ``k − 1`` (aliasing). Each sector keeps the maximum over
objects. Distances are measured centre to centre.

Why Python and not numpy: with at most a dozen objects, one numpy call costs about as much
as the whole loop (~1 µs per object here), and the env must step at ≥ 10,000 steps/s.
"""

from __future__ import annotations

import math

TWO_PI = 2.0 * math.pi


def pseudo_lidar(objects: list[complex], robot: complex, heading_conj: complex,
                 bins: int = 16, max_dist: float = 3.0,
                 scale: float = 1.0, offset: float = 0.0) -> tuple[list[float], float]:
    """``offset + scale · closeness`` per sector, and the distance to the nearest object
    (inf when there is none). ``scale > 0``; the affine map lets the env read the lidar
    already normalised without a second pass over the bins."""
    out = [offset] * bins
    per_rad = bins / TWO_PI
    inv_max = 1.0 / max_dist
    nearest = math.inf
    atan2 = math.atan2
    nxt, prv = _NEIGHBOURS.get(bins) or _neighbours(bins)
    for obj in objects:
        v = obj - robot
        dist = abs(v)
        if dist < nearest:
            nearest = dist
        s = 1.0 - dist * inv_max
        if s <= 0.0:
            continue
        v *= heading_conj
        f = atan2(v.imag, v.real) * per_rad
        if f < 0.0:
            f += bins
        k = int(f)
        s *= scale
        a = (f - k) * s  # share of the next sector
        if k >= bins:  # f rounded up to exactly ``bins``: angle 2π is angle 0
            k = 0
        b = s + offset
        if b > out[k]:
            out[k] = b
        b = a + offset
        j = nxt[k]
        if b > out[j]:
            out[j] = b
        b = s - a + offset
        j = prv[k]
        if b > out[j]:
            out[j] = b
    return out, nearest


_NEIGHBOURS: dict[int, tuple[tuple[int, ...], tuple[int, ...]]] = {}


def _neighbours(bins: int) -> tuple[tuple[int, ...], tuple[int, ...]]:
    pair = (tuple((k + 1) % bins for k in range(bins)), tuple((k - 1) % bins for k in range(bins)))
    _NEIGHBOURS[bins] = pair
    return pair


def compass(target: complex, robot: complex, heading_conj: complex) -> tuple[float, float]:
    """Safety Gym ``obs_compass``: the ego direction to ``target``, divided by (distance + 0.001)."""
    v = (target - robot) * heading_conj
    n = abs(v) + 0.001
    return v.real / n, v.imag / n
