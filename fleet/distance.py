"""Distance tables: each robot's shortest number of moves to its goal from every vertex."""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from gridcourier.fleet.instance import Graph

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
