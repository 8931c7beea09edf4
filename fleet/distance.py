"""Distance tables: each robot's shortest number of moves to its goal from every vertex."""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Iterable, Sequence

from gridcourier.fleet.instance import STEP, Graph

UNREACHABLE = 1 << 30


def distances_to(graph: Graph, goal: int) -> list[int]:
    """Moves from every vertex to ``goal`` (:data:`UNREACHABLE` where there is no path)."""
    dist = [UNREACHABLE] * graph.size
    dist[goal] = 0
    queue = [goal]
    nbrs = graph.nbrs
    for u in queue:  # the list grows while it is walked: a breadth-first queue without popping
        du = dist[u] + 1
        for w in nbrs[u]:
            if dist[w] == UNREACHABLE:
                dist[w] = du
                queue.append(w)
    return dist


def tables(graph: Graph, goals: Sequence[int]) -> list[list[int]]:
    return [distances_to(graph, g) for g in goals]


def sum_of_costs(paths: Iterable[Sequence[int]]) -> int:
    """Each robot's moves to its last arrival, summed (paths trimmed there, as every planner keeps them)."""
    return sum(len(p) - 1 for p in paths)


def costs_to(nbrs: Sequence[Sequence[int]], extra: Sequence[int], goal: int, *,
             ranked: bool = False) -> list[int]:
    """What the cheapest way from every vertex to ``goal`` costs on a graph with clearance costs,
    in :data:`~gridcourier.fleet.instance.STEP` units: each move ``STEP`` plus the ``extra`` of the
    vertex it enters (Dijkstra; :data:`UNREACHABLE` where there is no way).

    ``ranked``: counted instead from where a move into each vertex begins (its own ``extra`` in),
    so that of a robot's neighbours the one with the least is the one to move to; the goal still
    reads 0 (PIBT ranks its candidates so)."""
    dist = [UNREACHABLE] * len(nbrs)
    dist[goal] = 0
    heap = [(0, goal)]
    while heap:
        du, u = heapq.heappop(heap)
        if du > dist[u]:
            continue
        dw = du + STEP + extra[u]  # a move from a neighbour into u
        for w in nbrs[u]:
            if dw < dist[w]:
                dist[w] = dw
                heapq.heappush(heap, (dw, w))
    if not ranked:
        return dist
    at_goal = extra[goal]
    return [d if d == UNREACHABLE else d + e - at_goal for d, e in zip(dist, extra, strict=True)]


def path_cost(path: Sequence[int], extra: Sequence[int]) -> int:
    """A path's cost in STEP units: ``STEP`` for every time step (a wait too), plus the ``extra``
    of every vertex it moves into."""
    return STEP * (len(path) - 1) + sum(extra[w] for v, w in itertools.pairwise(path) if w != v)
