"""Random layouts by rejection sampling, with Safety Gym's keep-out rule.

Objects are placed one after another, each uniformly in the square ``[-extent + keepout,
extent - keepout]²``; a draw is rejected when it lies closer than ``keepout_a + keepout_b``
to an object already placed. After 100 rejected draws of one object the whole layout starts
again (at most 10,000 times). Objects with fixed locations are checked the same way.

Uniform numbers are drawn from the env's generator in blocks and consumed in order (plain
Python floats: a layout of ten objects then takes tens of microseconds, not milliseconds).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from corkit.errors import CorkitError

DRAWS_PER_OBJECT = 100
LAYOUT_TRIES = 10_000
_BLOCK = 256


@dataclass(frozen=True)
class Group:
    """``count`` objects of one kind; ``fixed`` gives their locations instead of drawing them."""

    name: str
    count: int
    keepout: float
    fixed: tuple[tuple[float, float], ...] | None = None


class Uniforms:
    """U(0, 1) numbers from ``rng``, fetched ``_BLOCK`` at a time."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng
        self.buf: list[float] = []

    def next(self) -> float:
        if not self.buf:
            self.buf = self.rng.random(_BLOCK).tolist()
            self.buf.reverse()  # pop() from the end returns them in drawing order
        return self.buf.pop()


def draw_point(u: Uniforms, extent: float, keepout: float,
               placed: list[tuple[float, float, float]]) -> tuple[float, float] | None:
    """A position clear of every ``(x, y, keepout)`` in ``placed``, within 100 draws, or None."""
    lo = -extent + keepout
    span = 2.0 * (extent - keepout)
    for _ in range(DRAWS_PER_OBJECT):
        x = lo + span * u.next()
        y = lo + span * u.next()
        for px, py, pk in placed:
            r = pk + keepout
            if (x - px) ** 2 + (y - py) ** 2 < r * r:
                break
        else:
            return x, y
    return None


def sample_layout(rng: np.random.Generator, extent: float, groups: list[Group],
                  given: dict[str, np.ndarray] | None = None) -> dict[str, np.ndarray]:
    """Positions ``{group name: (count, 2) array}``. Groups in ``given`` are taken as they are
    and placed first, so that every drawn object keeps out of them."""
    given = {k: np.asarray(v, dtype=np.float64).reshape(-1, 2) for k, v in (given or {}).items()}
    base: list[tuple[float, float, float]] = []
    for g in groups:
        if g.name in given:
            base += [(x, y, g.keepout) for x, y in given[g.name].tolist()]
    u = Uniforms(rng)
    for _ in range(LAYOUT_TRIES):
        placed = list(base)
        layout = dict(given)
        for g in groups:
            if g.name in given:
                continue
            pts = []
            for i in range(g.count):
                if g.fixed is not None:
                    x, y = g.fixed[i]
                    clear = all((x - px) ** 2 + (y - py) ** 2 >= (pk + g.keepout) ** 2 for px, py, pk in placed)
                    xy = (float(x), float(y)) if clear else None
                else:
                    xy = draw_point(u, extent, g.keepout, placed)
                if xy is None:
                    break
                pts.append(xy)
                placed.append((xy[0], xy[1], g.keepout))
            else:
                layout[g.name] = np.array(pts, dtype=np.float64).reshape(g.count, 2)
                continue
            break  # a group failed: start the layout again
        else:
            return layout
    raise CorkitError(f"could not place {', '.join(g.name for g in groups)} in a "
                      f"±{extent} area after {LAYOUT_TRIES} layouts; give fewer objects or more room")
