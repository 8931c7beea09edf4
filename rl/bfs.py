"""Breadth-first search: the shortest-path oracle that tests and benchmarks compare learners against."""

from __future__ import annotations

from collections import deque

from gridcourier.grid import Cell, Course, step


def distances_from(course: Course, origin: Cell) -> dict[Cell, int]:
    """Move counts from ``origin`` to every free cell it can reach (moves are symmetric)."""
    dist = {origin: 0}
    queue = deque([origin])
    while queue:
        cell = queue.popleft()
        d = dist[cell] + 1
        for direction in range(4):
            nxt = step(cell, direction)
            if nxt not in dist and course.is_free(nxt):
                dist[nxt] = d
                queue.append(nxt)
    return dist


def shortest_path(course: Course) -> list[Cell] | None:
    """One shortest path from source to destination as cells (both ends included), or None."""
    dist = distances_from(course, course.destination)
    if course.source not in dist:
        return None
    path = [course.source]
    while path[-1] != course.destination:
        here = path[-1]
        # Step to any neighbour one move closer to the destination; direction order makes it stable.
        for direction in range(4):
            nxt = step(here, direction)
            if dist.get(nxt) == dist[here] - 1:
                path.append(nxt)
                break
    return path


def shortest_length(course: Course) -> int | None:
    """The number of moves on a shortest path from source to destination, or None if unreachable."""
    return distances_from(course, course.destination).get(course.source)


def connected(course: Course) -> bool:
    """Whether the destination can be reached from the source (a flat breadth-first flood that
    stops on arrival: what loading a course checks, a few times faster than :func:`distances_from`
    on a building's course; the benchmarks keep the plain search as their floor)."""
    rows, cols = course.rows, course.cols
    width = cols + 2  # a blocked border: no move needs a bounds check
    open_ = bytearray(b"\x01") * ((rows + 2) * width)
    open_[:width] = open_[-width:] = bytes(width)
    for r in range(1, rows + 1):
        open_[r * width] = open_[r * width + width - 1] = 0
    for r, c in course.obstacles:
        open_[(r + 1) * width + c + 1] = 0
    start = (course.source[0] + 1) * width + course.source[1] + 1
    goal = (course.destination[0] + 1) * width + course.destination[1] + 1
    if start == goal:
        return True
    open_[start] = 0
    frontier = [start]
    while frontier:
        nxt = []
        for i in frontier:
            for j in (i - width, i + width, i - 1, i + 1):
                if open_[j]:
                    if j == goal:
                        return True
                    open_[j] = 0
                    nxt.append(j)
        frontier = nxt
    return False
