"""Clearance: what a move into each cell costs beyond the step itself, so that routes keep away
from obstacles where there is room.

A floor plan's course already blocks every cell where the robot would touch something (the
import's inflation by its radius); a free cell next to a blocked one is legal but close. Nav2's
inflation layer puts a cost on such cells that falls off with distance; here, on a course whose
map frame sets ``clearance_m``::

    extra  = distance from the cell's centre to the nearest blocked cell (or the grid's edge),
             less half a cell: the room the robot has beyond the least the course allows, metres
    cost   = WEIGHT * (1 - extra / clearance_m) ** 2   while extra < clearance_m, else 0

so a move next to a wall costs about two moves, one ``clearance_m`` away from every obstacle costs
one, and a route takes a detour to keep its distance only where the detour is worth it. A door
narrower than ``2 * clearance_m`` costs more to pass, but it costs the same on every way through
it: routes still fit through it. Courses without a map frame (drawn by an operator, the paper's
grids) have no clearance: their routes stay the shortest.

Every planner that honours clearance (the learners' rewards, the cheapest-route oracle, the fleet
planner's guidance) reads these same costs.
"""

from __future__ import annotations

import heapq
import math

import numpy as np

from gridcourier.grid import Cell, Course, step

#: What a move into a cell right against an obstacle costs on top of the move, in moves.
WEIGHT = 1.0


def clearance_m(course: Course) -> float:
    """The clearance the course asks for, metres (0: none)."""
    return float(course.frame.clearance_m or 0.0) if course.frame is not None else 0.0


def cell_costs(course: Course) -> np.ndarray | None:
    """The extra cost of a move into each cell, float64 ``(rows, cols)`` (0 far from obstacles,
    blocked cells included: nothing moves into them); None when the course asks for no clearance."""
    want = clearance_m(course)
    if want <= 0.0 or course.frame is None:
        return None
    cell = course.frame.cell_m
    reach = math.ceil(want / cell + 0.5)  # cells beyond which no obstacle adds a cost
    rows, cols = course.rows, course.cols
    blocked = np.ones((rows + 2, cols + 2), dtype=bool)  # the grid's edge counts as an obstacle
    inner = np.zeros((rows, cols), dtype=bool)
    if course.obstacles:
        r, c = zip(*course.obstacles, strict=True)
        inner[list(r), list(c)] = True
    blocked[1:-1, 1:-1] = inner
    d = np.sqrt(_squared_distance(blocked, reach))[1:-1, 1:-1]
    extra = np.maximum(d - 0.5, 0.0) * cell
    cost = WEIGHT * np.clip(1.0 - extra / want, 0.0, None) ** 2
    cost[inner] = 0.0
    return cost


def _squared_distance(blocked: np.ndarray, reach: int) -> np.ndarray:
    """Squared distance, in cells, from each cell's centre to the nearest blocked cell's centre,
    exact up to ``reach`` cells (farther ones read as at least ``(reach + 1) ** 2``): the distance
    along each row first, then the nearest of the rows within ``reach`` (a truncated form of the
    separable Euclidean distance transform)."""
    rows, cols = blocked.shape
    far = reach + 1
    idx = np.arange(cols)
    left = np.maximum.accumulate(np.where(blocked, idx, -(10 * cols + far)), axis=1)
    right = np.minimum.accumulate(np.where(blocked, idx, 11 * cols + far)[:, ::-1], axis=1)[:, ::-1]
    along = np.minimum(np.minimum(idx - left, right - idx), far).astype(np.int64) ** 2
    best = along.copy()
    for dr in range(1, min(reach, rows - 1) + 1):
        np.minimum(best[dr:], along[:-dr] + dr * dr, out=best[dr:])
        np.minimum(best[:-dr], along[dr:] + dr * dr, out=best[:-dr])
    return best


def route_cost(course: Course, path: list[Cell], costs: np.ndarray | None = None) -> float:
    """What ``path`` (cells, both ends) costs: one per move plus each entered cell's extra."""
    costs = cell_costs(course) if costs is None else costs
    moves = max(len(path) - 1, 0)
    if costs is None:
        return float(moves)
    return float(moves + sum(costs[r, c] for r, c in path[1:]))


def cheapest_cost(course: Course, costs: np.ndarray | None = None) -> float | None:
    """The least :func:`route_cost` from source to destination, None if unreachable: the oracle
    the learners are checked against on a course with clearance."""
    found = _dijkstra(course, costs)
    return None if found is None else found[0]


def cheapest_path(course: Course, costs: np.ndarray | None = None) -> list[Cell] | None:
    """One cheapest route from source to destination (cells, both ends), None if unreachable."""
    found = _dijkstra(course, costs)
    return None if found is None else found[1]


def _dijkstra(course: Course, costs: np.ndarray | None) -> tuple[float, list[Cell]] | None:
    costs = cell_costs(course) if costs is None else costs
    extra = costs if costs is not None else np.zeros((course.rows, course.cols))
    goal = course.destination
    best = {course.source: 0.0}
    came: dict[Cell, Cell] = {}
    heap = [(0.0, course.source)]
    while heap:
        d, here = heapq.heappop(heap)
        if here == goal:
            path = [here]
            while path[-1] != course.source:
                path.append(came[path[-1]])
            return d, path[::-1]
        if d > best[here]:
            continue
        for direction in range(4):
            nxt = step(here, direction)
            if not course.is_free(nxt):
                continue
            nd = d + 1.0 + float(extra[nxt[0], nxt[1]])
            if nd < best.get(nxt, math.inf):
                best[nxt] = nd
                came[nxt] = here
                heapq.heappush(heap, (nd, nxt))
    return None
