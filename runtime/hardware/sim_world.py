"""The simulated robot's surroundings: the floor plan's walls, and people and objects that appear.

What the simulated range sensors see and what the robot's body can touch. Positions are in cells
(x = column, y = row, as in :mod:`runtime.hardware.sim`)::

    walls     an occupancy grid of square pixels: the floor plan's own pixels where the course was
              imported from one (its real walls, not the inflated cells), else the course's
              obstacle cells; off the grid is a wall
    movers    discs (a person, a chair) that appear at a moment and clear at another

Two queries, each cheap enough to ask every few milliseconds of simulated time:

- :meth:`SimWorld.cast`: how far a ray goes before it meets a wall pixel or a disc (a grid walk,
  one pixel at a time, the way a ray crosses them: Amanatides and Woo);
- :meth:`SimWorld.clearance`: how far a point is from the nearest wall pixel and disc. The walls'
  part comes from a distance transform made once (:func:`runtime.motion.wallmap.nearest`),
  refined exactly among the neighbours.
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence
from dataclasses import dataclass

from gridcourier.grid import Course
from gridcourier.runtime.motion.wallmap import FAR, WallField, nearest


@dataclass
class Mover:
    """A disc in the way from ``appear_s`` to ``clear_s`` (simulated seconds): standing at
    ``(x, y)``, or walking from there at ``(vx, vy)`` cells a second (a person crossing)."""

    x: float
    y: float
    radius: float
    appear_s: float
    clear_s: float
    closest_m: float = math.inf
    """The closest the robot's body came to it, metres (the simulator measures it)."""
    vx: float = 0.0
    vy: float = 0.0

    def present(self, t: float) -> bool:
        """Whether it is there at time ``t``."""
        return self.appear_s <= t < self.clear_s

    def at(self, t: float) -> tuple[float, float]:
        """Where its centre is at time ``t``."""
        gone = t - self.appear_s
        return self.x + self.vx * gone, self.y + self.vy * gone


class SimWorld:
    """Walls on a pixel grid in cell units, and the movers among them."""

    def __init__(self, width: int, height: int, px_per_cell: float, occupied: bytearray, *,
                 top_y: float = 0.0) -> None:
        """``occupied``: ``width * height`` bytes, row-major from the top, nonzero where a wall is;
        ``top_y``: the cell ``y`` of the grid's top edge (its left edge is at ``x`` 0)."""
        if len(occupied) != width * height or width <= 0 or height <= 0 or px_per_cell <= 0:
            raise ValueError("the occupancy grid's size does not match its bytes")
        self.width, self.height, self.k, self.top_y = width, height, px_per_cell, top_y
        self.occupied = occupied
        self.movers: list[Mover] = []
        self._nearest = self._transform()

    @classmethod
    def of_course(cls, course: Course, pixels: tuple[int, int, Sequence[bytes]] | None = None) -> SimWorld:
        """The world of ``course``: its floor plan's pixels (``(width, height, rows)`` of 0/1
        bytes, row 0 at the top, as the import read them) where given, else its obstacle cells."""
        if pixels is not None and course.frame is not None and course.frame.resolution_m:
            width, height, rows = pixels
            k = course.frame.cell_m / course.frame.resolution_m
            grid = bytearray(b"".join(rows))
            # the grid is anchored at the image's lower-left corner: its top is above row 0's
            return cls(width, height, k, grid, top_y=course.rows - height / k)
        grid = bytearray(course.rows * course.cols)
        for r, c in course.obstacles:
            grid[r * course.cols + c] = 1
        return cls(course.cols, course.rows, 1.0, grid)

    # -- walls -------------------------------------------------------------------------------
    def _wall(self, i: int, j: int) -> bool:
        """Whether pixel (row ``i``, column ``j``) is a wall (off the grid is)."""
        if 0 <= i < self.height and 0 <= j < self.width:
            return bool(self.occupied[i * self.width + j])
        return True

    def _transform(self) -> list[int]:
        """Each pixel's nearest wall pixel (a flat index; off-grid walls are handled apart)."""
        occupied = self.occupied
        return nearest(self.width, self.height, lambda p: bool(occupied[p]))

    def field(self) -> WallField:
        """The robot's map of these walls (without the movers: no map knows them), the grid's
        edge a wall too, as here: a border of wall pixels around it."""
        w, h = self.width, self.height
        rows = [b"\x01" * (w + 2)]
        rows += [b"\x01" + bytes(self.occupied[i * w:(i + 1) * w]) + b"\x01" for i in range(h)]
        rows.append(b"\x01" * (w + 2))
        return WallField(w + 2, h + 2, self.k, b"".join(rows), top_y=self.top_y - 1 / self.k,
                         left_x=-1 / self.k)

    def _square_distance(self, px: float, py: float, i: int, j: int) -> float:
        """From a point (pixel units) to pixel (i, j)'s square, pixels."""
        dx = max(j - px, 0.0, px - (j + 1))
        dy = max(i - py, 0.0, py - (i + 1))
        return math.hypot(dx, dy)

    def wall_clearance(self, x: float, y: float) -> float:
        """How far the point (cells) is from the nearest wall, cells (0 inside one)."""
        px, py = x * self.k, (y - self.top_y) * self.k
        # the grid's edge is a wall too
        best = min(px, py, self.width - px, self.height - py)
        if best <= 0:
            return 0.0
        ci, cj = math.floor(py), math.floor(px)
        w = self.width
        for i in range(max(0, ci - 1), min(self.height, ci + 2)):
            for j in range(max(0, cj - 1), min(w, cj + 2)):
                q = self._nearest[i * w + j]
                if q != FAR:
                    best = min(best, self._square_distance(px, py, q // w, q % w))
        return best / self.k

    def clearance(self, x: float, y: float, t: float) -> float:
        """How far the point is from the nearest wall or mover present at ``t``, cells."""
        best = self.wall_clearance(x, y)
        for m in self.movers:
            if m.present(t):
                mx, my = m.at(t)
                best = min(best, max(0.0, math.hypot(x - mx, y - my) - m.radius))
        return best

    # -- rays --------------------------------------------------------------------------------
    def cast(self, x: float, y: float, heading: float, max_cells: float, t: float) -> float:
        """How far a ray from (x, y) along ``heading`` goes before it hits something, cells;
        ``math.inf`` when nothing is within ``max_cells``."""
        hit = self._cast_walls(x, y, heading, max_cells)
        dx, dy = math.cos(heading), math.sin(heading)
        for m in self.movers:
            if not m.present(t):
                continue
            # the ray's first crossing of the disc, if any
            mx, my = m.at(t)
            fx, fy = x - mx, y - my
            b = fx * dx + fy * dy
            c = fx * fx + fy * fy - m.radius * m.radius
            disc = b * b - c
            if disc < 0:
                continue
            s = -b - math.sqrt(disc)
            if s < 0 <= c:
                continue  # the disc is behind
            hit = min(hit, max(0.0, s))
        return hit if hit <= max_cells else math.inf

    def _cast_walls(self, x: float, y: float, heading: float, max_cells: float) -> float:
        k = self.k
        px, py = x * k, (y - self.top_y) * k
        dx, dy = math.cos(heading), math.sin(heading)
        j, i = math.floor(px), math.floor(py)
        if self._wall(i, j):
            return 0.0
        step_j = 1 if dx > 0 else -1
        step_i = 1 if dy > 0 else -1
        inf = math.inf
        t_dj = abs(1.0 / dx) if dx else inf
        t_di = abs(1.0 / dy) if dy else inf
        next_j = ((j + 1 - px) if dx > 0 else (px - j)) * t_dj if dx else inf
        next_i = ((i + 1 - py) if dy > 0 else (py - i)) * t_di if dy else inf
        limit = max_cells * k
        while True:
            if next_j < next_i:
                s, next_j = next_j, next_j + t_dj
                j += step_j
            else:
                s, next_i = next_i, next_i + t_di
                i += step_i
            if s > limit:
                return inf
            if self._wall(i, j):
                return s / k


class Appearances:
    """People and objects that step into the robot's way: ``count`` of them, one at a random
    moment in each equal share of ``expected_s``, while the robot drives forward, at 0.3-2 m from
    its body's front along its heading (where a disc of that size fits among the walls); each
    clears again after 2-6 s. ``walking``: people who cross its way instead, from 1-2 m to one
    side of the spot, at 0.8-1.4 m/s square to its heading, gone once across (where their way is
    clear of walls)."""

    def __init__(self, world: SimWorld, count: int, expected_s: float, rng: random.Random, *,
                 cell_m: float, body_radius_m: float, near_m: float = 0.3, far_m: float = 2.0,
                 walking: bool = False) -> None:
        self.world, self.count, self.rng = world, count, rng
        self.cell_m, self.body_m = cell_m, body_radius_m
        self.near_m, self.far_m = near_m, far_m
        self.walking = walking
        share = expected_s / max(count, 1)
        self._due = [(i + rng.uniform(0.1, 0.9)) * share for i in range(count)]
        self.appeared = 0
        self.gaps_m: list[float] = []
        """For each appearance, how far ahead of the body it stood, metres."""

    def tick(self, t: float, x: float, y: float, heading: float, speed_m_s: float) -> None:
        """Place the next one if it is due and the robot is driving forward."""
        if self.appeared >= self.count or t < self._due[self.appeared] or speed_m_s < 0.1:
            return
        rng, cell = self.rng, self.cell_m
        gap = rng.uniform(self.near_m, self.far_m)
        radius = rng.uniform(0.10, 0.25)
        along = (self.body_m + gap + radius) / cell
        mx, my = x + along * math.cos(heading), y + along * math.sin(heading)
        if self.walking:
            side = rng.choice((-1.0, 1.0)) * rng.uniform(1.0, 2.0) / cell
            sx, sy = -math.sin(heading), math.cos(heading)  # square to the heading
            start = (mx - side * sx, my - side * sy)
            path = [(start[0] + k / 10 * 2 * side * sx, start[1] + k / 10 * 2 * side * sy) for k in range(11)]
            if any(self.world.wall_clearance(px, py) * cell <= radius for px, py in path):
                self._due[self.appeared] = t + 0.1  # no clear way across there: a little later
                return
            speed = rng.uniform(0.8, 1.4) / cell
            vx, vy = math.copysign(speed, side) * sx, math.copysign(speed, side) * sy
            self.world.movers.append(Mover(start[0], start[1], radius / cell, t, t + 2 * abs(side) / speed,
                                           vx=vx, vy=vy))
        else:
            if self.world.wall_clearance(mx, my) * cell <= radius:
                self._due[self.appeared] = t + 0.1  # no room there: a little later
                return
            self.world.movers.append(Mover(mx, my, radius / cell, t, t + rng.uniform(2.0, 6.0)))
        self.gaps_m.append(gap)
        self.appeared += 1
