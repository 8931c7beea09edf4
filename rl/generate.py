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
    _check_density(density)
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



def _course_of(rows: int, cols: int, carved: set[Cell], source: Cell, destination: Cell,
               name: str | None) -> Course:
    walls = frozenset((r, c) for r in range(rows) for c in range(cols) if (r, c) not in carved)
    return Course(rows=rows, cols=cols, source=source, destination=destination, obstacles=walls,
                  name=name)


def _check_density(density: float) -> None:
    if not 0.0 <= density <= MAX_DENSITY:
        raise CourseError(f"density must be between 0 and {MAX_DENSITY}, got {density}")


def _walls_and_scatter(size: int, walls: set[Cell], spare: list[Cell], source: Cell, destination: Cell,
                       density: float, rng: random.Random, name: str | None) -> Course:
    """``walls`` plus ``density`` of the ``spare`` cells blocked, drawn until the destination is
    reachable (8 draws), else the walls alone."""
    _check_density(density)

    def make(blocked: set[Cell]) -> Course:
        return Course(rows=size, cols=size, source=source, destination=destination,
                      obstacles=frozenset(blocked), name=name)

    for _ in range(8):
        course = make(walls | set(rng.sample(spare, round(density * len(spare)))))
        if shortest_length(course) is not None:
            return course
    return make(walls)


def _check_side(kind: str, size: int, least: int) -> None:
    if not least <= size <= MAX_SIDE:
        raise CourseError(f"a {kind} needs a side between {least} and {MAX_SIDE}, got {size}")


def spiral_course(size: int, *, name: str | None = None) -> Course:
    """A square spiral: one corridor a cell wide, walls a cell thick, from the top-left corner to
    the spiral's end near the centre.

    The straight line (and the Manhattan distance) to the destination crosses every wall: the
    course where a distance heuristic is most wrong. The only path is the corridor.
    """
    _check_side("spiral", size, 3)
    here: Cell = (0, 0)
    carved = {here}
    heading = 2  # RIGHT; turning clockwise is heading + 1 (LEFT=0, UP=1, RIGHT=2, DOWN=3)

    def inside(cell: Cell) -> bool:
        return 0 <= cell[0] < size and 0 <= cell[1] < size

    turns = 0
    while turns < 2:
        ahead = step(here, heading)
        beyond = step(ahead, heading)
        if inside(ahead) and ahead not in carved and beyond not in carved:
            here = ahead
            carved.add(here)
            turns = 0
        else:
            heading = (heading + 1) % 4
            turns += 1
    return _course_of(size, size, carved, (0, 0), here, name)


def maze_course(size: int, seed: int, *, name: str | None = None) -> Course:
    """A perfect maze (one path between any two cells: a depth-first backtracker's), corridors a
    cell wide on the even rows and columns, from the top-left corner to the far corner."""
    _check_side("maze", size, 3)
    rng = random.Random(seed)
    last = 2 * ((size - 1) // 2)
    start: Cell = (0, 0)
    carved = {start}
    stack = [start]
    while stack:
        r, c = stack[-1]
        options = [(r + dr, c + dc, dr, dc) for dr, dc in ((0, 2), (2, 0), (0, -2), (-2, 0))
                   if 0 <= r + dr <= last and 0 <= c + dc <= last and (r + dr, c + dc) not in carved]
        if not options:
            stack.pop()
            continue
        nr, nc, dr, dc = rng.choice(options)
        carved.add((r + dr // 2, c + dc // 2))
        carved.add((nr, nc))
        stack.append((nr, nc))
    return _course_of(size, size, carved, start, (last, last), name)


def room_course(size: int, seed: int, *, density: float = 0.1, name: str | None = None) -> Course:
    """A room with one door, the destination inside, the door on the side away from the source.

    The walls make a square of half the course's side around its centre; the door is one cell
    of the bottom or the right wall (the seed chooses which and where), so from the source in the
    top-left corner the way in is round the back: a U whose opening faces away. ``density`` of
    the cells outside the room are obstacles besides, drawn so that the door stays reachable.
    """
    _check_side("room", size, 8)
    rng = random.Random(seed)
    lo, hi = size // 4, size - 1 - size // 4
    wall = {(r, c) for r in range(lo, hi + 1) for c in range(lo, hi + 1)
            if r in (lo, hi) or c in (lo, hi)}
    inner = {(r, c) for r in range(lo + 1, hi) for c in range(lo + 1, hi)}
    along = rng.randrange(lo + 1, hi)
    door = (hi, along) if rng.random() < 0.5 else (along, hi)
    wall.discard(door)
    destination = (lo + 1, lo + 1)  # the room's corner nearest the source, farthest from the door
    outside = [(r, c) for r in range(size) for c in range(size)
               if (r, c) not in wall and (r, c) not in inner and (r, c) not in ((0, 0), door)]
    return _walls_and_scatter(size, wall, outside, (0, 0), destination, density, rng, name)


def u_trap_course(size: int, seed: int, *, density: float = 0.1, name: str | None = None) -> Course:
    """The source inside a U-shaped dead end whose opening faces away from the destination.

    The U is three walls of a square of half the course's side around its centre; its open side
    is the top or the left (the seed chooses), the destination is the far corner, beyond the U's
    closed corner, and the source sits in that corner on the inside, where both moves towards the
    destination meet a wall. The way out is back through the opening, against the Manhattan
    distance all the way, and round the outside. ``density`` of the other cells are obstacles
    besides, drawn so that the destination stays reachable.
    """
    _check_side("U-shaped dead end", size, 8)
    rng = random.Random(seed)
    lo, hi = size // 4, size - 1 - size // 4
    open_top = rng.random() < 0.5
    wall = {(r, c) for r in range(lo, hi + 1) for c in range(lo, hi + 1)
            if r == hi or c == hi or (c == lo if open_top else r == lo)}
    source: Cell = (hi - 1, hi - 1)
    destination: Cell = (size - 1, size - 1)
    others = [(r, c) for r in range(size) for c in range(size)
              if (r, c) not in wall and (r, c) not in (source, destination)]
    return _walls_and_scatter(size, wall, others, source, destination, density, rng, name)
