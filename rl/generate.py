"""Seeded random courses that are always solvable."""

from __future__ import annotations

import random
from collections import deque

from gridcourier.errors import CourseError
from gridcourier.grid import MAX_SIDE, Cell, Course, step
from gridcourier.rl.bfs import shortest_length

#: Highest obstacle density the generator accepts.
MAX_DENSITY = 0.9


def _fewest_obstacles_path(rows: int, cols: int, blocked: set[Cell], a: Cell, b: Cell) -> list[Cell]:
    """The path from a to b that crosses the fewest cells of ``blocked`` (0-1 BFS)."""
    inf = rows * cols + 1
    cost = {a: 0}
    parent: dict[Cell, Cell] = {}
    dq: deque[Cell] = deque([a])
    while dq:
        cell = dq.popleft()
        for direction in range(4):
            nxt = step(cell, direction)
            if not (0 <= nxt[0] < rows and 0 <= nxt[1] < cols):
                continue
            w = 1 if nxt in blocked else 0
            if cost[cell] + w < cost.get(nxt, inf):
                cost[nxt] = cost[cell] + w
                parent[nxt] = cell
                (dq.append if w else dq.appendleft)(nxt)
    path = [b]
    while path[-1] != a:
        path.append(parent[path[-1]])
    return path[::-1]


def random_course(
    rows: int,
    cols: int,
    density: float,
    seed: int,
    *,
    source: Cell | None = None,
    destination: Cell | None = None,
    name: str | None = None,
) -> Course:
    """A solvable course with ``density`` of its other cells blocked, the same for the same seed.

    Source and destination default to the top-left and bottom-right corners. Obstacles are drawn
    uniformly; if a few draws all cut the destination off, the fewest-obstacle path between the two is
    kept clear and the obstacles are drawn from the remaining cells, so the density is still met.
    """
    for label, side in (("rows", rows), ("cols", cols)):
        if not 1 <= side <= MAX_SIDE:
            raise CourseError(f"{label} must be between 1 and {MAX_SIDE}, got {side}")
    if not 0.0 <= density <= MAX_DENSITY:
        raise CourseError(f"density must be between 0 and {MAX_DENSITY}, got {density}")
    src = source if source is not None else (0, 0)
    dst = destination if destination is not None else (rows - 1, cols - 1)
    rng = random.Random(seed)
    others = [(r, c) for r in range(rows) for c in range(cols) if (r, c) not in (src, dst)]
    count = round(density * len(others))

    def make(obstacles: set[Cell]) -> Course:
        return Course(rows=rows, cols=cols, source=src, destination=dst,
                      obstacles=frozenset(obstacles), name=name)

    for _ in range(8):
        course = make(set(rng.sample(others, count)))
        if shortest_length(course) is not None:
            return course
    order = rng.sample(others, len(others))
    keep_clear = set(_fewest_obstacles_path(rows, cols, set(order[:count]), src, dst))
    free_to_block = [c for c in order if c not in keep_clear]
    if count > len(free_to_block):
        raise CourseError(f"density {density} leaves no room for a path on a {rows}x{cols} grid")
    return make(set(free_to_block[:count]))
