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
