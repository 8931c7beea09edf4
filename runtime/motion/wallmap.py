"""The robot's map of its floor: how far each point is from the nearest wall, signed, on the plan's pixels.

What the localiser (:mod:`runtime.motion.fusion`) compares range readings with: a beam that ends
on a wall is where the map says the robot is; one that ends short of it or beyond says by how
much the pose is off, and which way (the gradient). This is the likelihood field of Thrun,
Burgard and Fox's *Probabilistic Robotics*, 6.4, used as a measurement of an EKF rather than as
particle weights. In cells (x = column, y = row, as the pose), pure Python, built once::

    occupancy pixels  -->  each pixel's nearest wall pixel, and each wall pixel's nearest free
                           one (two raster passes each, Danielsson's 8SSEDT)
                      -->  signed distance at every pixel centre (negative inside a wall),
                           read between centres bilinearly, with its gradient

The same nearest-pixel transform gives the simulator its exact clearance (:mod:`sim_world`).
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Callable

#: A pixel with no source pixel found (the transform's "far").
FAR = -1


def nearest(width: int, height: int, source: Callable[[int], bool]) -> list[int]:
    """Each pixel's nearest pixel ``p`` (a flat index) with ``source(p)``, or FAR where none is."""
    w, h = width, height
    near = [p if source(p) else FAR for p in range(w * h)]

    def d2(p: int, q: int) -> int:
        di, dj = p // w - q // w, p % w - q % w
        return di * di + dj * dj

    def relax(p: int, n: int) -> None:
        q = near[n]
        if q != FAR and (near[p] == FAR or d2(p, q) < d2(p, near[p])):
            near[p] = q

    for i in range(h):
        base = i * w
        for j in range(w):
            p = base + j
            if i:
                relax(p, p - w)
                if j:
                    relax(p, p - w - 1)
                if j + 1 < w:
                    relax(p, p - w + 1)
            if j:
                relax(p, p - 1)
        for j in range(w - 2, -1, -1):
            relax(base + j, base + j + 1)
    for i in range(h - 1, -1, -1):
        base = i * w
        for j in range(w - 1, -1, -1):
            p = base + j
            if i + 1 < h:
                relax(p, p + w)
                if j + 1 < w:
                    relax(p, p + w + 1)
                if j:
                    relax(p, p + w - 1)
            if j + 1 < w:
                relax(p, p + 1)
        for j in range(1, w):
            relax(base + j, base + j - 1)
    return near


def cone_rays(cone: float) -> tuple[float, ...]:
    """The rays of a range sensor whose field of view is ``cone`` radians either side: its centre
    and both edges (the nearest of them is what it reads), or the centre alone."""
    return (0.0, -cone, cone) if cone else (0.0,)


class WallField:
    """Signed distance to the nearest wall, cells, over an occupancy grid placed in cell units."""

    def __init__(self, width: int, height: int, px_per_cell: float, occupied: bytes | bytearray, *,
                 top_y: float = 0.0, left_x: float = 0.0, cap_cells: float = 20.0) -> None:
        """``occupied``: ``width * height`` bytes from the top row, nonzero at a wall; ``top_y`` and
        ``left_x``: the cell coordinates of the grid's top and left edges; distances are capped at
        ``cap_cells`` (further than any beam reaches)."""
        if len(occupied) != width * height or width <= 0 or height <= 0 or px_per_cell <= 0:
            raise ValueError("the occupancy grid's size does not match its bytes")
        self.width, self.height, self.k, self.top_y, self.left_x = width, height, px_per_cell, top_y, left_x
        w = width
        to_wall = nearest(width, height, lambda p: bool(occupied[p]))
        to_free = nearest(width, height, lambda p: not occupied[p])
        cap = cap_cells * px_per_cell
        field = array("f", bytes(4 * width * height))
        for p in range(width * height):
            if occupied[p]:
                q = to_free[p]
                sign, q = -1.0, q
            else:
                q = to_wall[p]
                sign = 1.0
            if q == FAR:
                field[p] = sign * cap
                continue
            di, dj = p // w - q // w, p % w - q % w
            # centre to centre, less half a pixel: about the distance to the pixel's edge
            field[p] = sign * min(cap, max(0.0, math.sqrt(di * di + dj * dj) - 0.5))
        self._field = field

    def cast(self, x: float, y: float, heading: float, max_cells: float) -> float:
        """How far a ray from (x, y) along ``heading`` goes before the map has a wall, cells
        (sphere tracing the distance field, to a quarter of a pixel); ``math.inf`` beyond
        ``max_cells``."""
        dx, dy = math.cos(heading), math.sin(heading)
        least = 0.25 / self.k
        t = 0.0
        while t <= max_cells:
            gap = self.value(x + t * dx, y + t * dy)[0]
            if gap <= least:
                return t
            t += gap
        return math.inf

    def cast_cone(self, x: float, y: float, heading: float, cone: float, max_cells: float) -> float:
        """:meth:`cast` of a sensor whose field of view is ``cone`` either side: the nearest of its
        rays (:func:`cone_rays`), what it should read by this map."""
        return min(self.cast(x, y, heading + off, max_cells) for off in cone_rays(cone))

    def value(self, x: float, y: float) -> tuple[float, float, float]:
        """The signed distance at a point (cells) and its gradient ``(d/dx, d/dy)``; off the grid
        reads as inside a wall."""
        k = self.k
        u, v = (x - self.left_x) * k - 0.5, (y - self.top_y) * k - 0.5
        j, i = math.floor(u), math.floor(v)
        if not (0 <= i < self.height - 1 and 0 <= j < self.width - 1):
            return -1.0 / k, 0.0, 0.0
        fu, fv = u - j, v - i
        w, f = self.width, self._field
        p = i * w + j
        a, b, c, d = f[p], f[p + 1], f[p + w], f[p + w + 1]
        top = a + (b - a) * fu
        bottom = c + (d - c) * fu
        value = top + (bottom - top) * fv
        gx = ((b - a) * (1 - fv) + (d - c) * fv) * k
        gy = (bottom - top) * k
        return value / k, gx / k, gy / k
