"""Conflict-based search: the least sum of costs, proven, for a few robots.

Each robot is planned alone (space-time A*); the first conflict between two plans (one cell at one
time, a swap, or with ``rotations=False`` a cycle of moves) splits the search into children that
each forbid one robot its part in it; the cheapest node without a conflict is optimal (Sharon et
al., *Conflict-based search for optimal multi-agent pathfinding*, AIJ 2015). Ties go to the node
and the path with fewer conflicts (a conflict-avoidance table), which keeps the tree small.
"""

from __future__ import annotations

import heapq
import itertools
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

Constraint = tuple[int, int, int]
"""(t, u, v): no move from ``u`` at ``t`` to ``v`` at ``t + 1``; ``u == -1`` forbids ``v`` at ``t``."""


@dataclass(frozen=True)
class Conflict:
    agents: tuple[int, ...]
    constraints: tuple[Constraint, ...]
    """one per robot in ``agents``: what its child forbids it"""


def _at(path: Sequence[int], t: int) -> int:
    return path[t] if t < len(path) else path[-1]


def first_conflict(paths: Sequence[Sequence[int]], rotations: bool) -> Conflict | None:
    """The earliest conflict between ``paths`` (each robot waits at its end for ever)."""
    span = max(len(p) for p in paths)
    agents = range(len(paths))
    for t in range(span):
        where: dict[int, int] = {}
        for i in agents:
            v = _at(paths[i], t)
            j = where.get(v)
            if j is not None:
                return Conflict((j, i), ((t, -1, v), (t, -1, v)))
            where[v] = i
        if t + 1 >= span:
            break
        moves = {i: (_at(paths[i], t), _at(paths[i], t + 1)) for i in agents}
        for i in agents:
            u, v = moves[i]
            if u == v:
                continue
            j = where.get(v)
            if j is not None and moves[j] == (v, u):
                return Conflict((i, j), ((t, u, v), (t, v, u)))
        if not rotations:
            cycle = _cycle(moves, where)
            if cycle:
                return Conflict(tuple(cycle), tuple((t, *moves[i]) for i in cycle))
    return None


def _cycle(moves: dict[int, tuple[int, int]], where: dict[int, int]) -> list[int]:
    done: set[int] = set()
    for s in moves:
        walk: list[int] = []
        on: set[int] = set()
        i: int | None = s
        while i is not None and i not in done and i not in on and moves[i][0] != moves[i][1]:
            on.add(i)
            walk.append(i)
            i = where.get(moves[i][1])
        if i is not None and i in on:
            return walk[walk.index(i):]
        done.update(walk)
    return []


def low_level(nbrs: Sequence[Sequence[int]], start: int, goal: int, dist: Sequence[int],
              constraints: Sequence[Constraint], others: Sequence[Sequence[int]]) -> list[int] | None:
    """The shortest path keeping ``constraints``, ties to fewest cells shared with ``others``."""
    size = len(nbrs)
    banned_at = {t * size + v for t, u, v in constraints if u == -1}
    banned_move = {(t, u, v) for t, u, v in constraints if u != -1}
    finish = max((t + 1 for t, u, v in constraints if u == -1 and v == goal), default=0)
    last = max((t for t, _, _ in constraints), default=0)
    horizon = last + size + 1
    cat: dict[int, int] = {}
    hold: dict[int, int] = {}
    for path in others:
        for t, v in enumerate(path):
            cat[t * size + v] = cat.get(t * size + v, 0) + 1
        hold[path[-1]] = len(path) - 1
    heap = [(dist[start], 0, dist[start], 0, start)]
    parent = {start: -1}
    while heap:
        _, conflicts, _, t, v = heapq.heappop(heap)
        if v == goal and t >= finish:
            path = []
            key = t * size + v
            while key != -1:
                path.append(key % size)
                key = parent[key]
            return path[::-1]
        if t >= horizon:
            continue
        nt = t + 1
        for w in (*nbrs[v], v):
            key = nt * size + w
            if key in parent or key in banned_at or (t, v, w) in banned_move:
                continue
            parent[key] = t * size + v
            held = hold.get(w)
            extra = cat.get(key, 0) + (1 if held is not None and held < nt else 0)
            heapq.heappush(heap, (nt + dist[w], conflicts + extra, dist[w], nt, w))
    return None


@dataclass
class CbsOutcome:
    paths: list[list[int]] | None
    exhausted: bool
    nodes: int


def cbs(nbrs: Sequence[Sequence[int]], starts: Sequence[int], goals: Sequence[int],
        dist: Sequence[Sequence[int]], *, deadline: float, rotations: bool = True,
        clock: Callable[[], float] = time.perf_counter) -> CbsOutcome:
    """Optimal paths (sum of costs) before ``deadline``; ``exhausted`` when there are none."""
    agents = len(starts)
    root_paths: list[list[int]] = []
    for i in range(agents):
        path = low_level(nbrs, starts[i], goals[i], dist[i], (), root_paths)
        if path is None:
            return CbsOutcome(None, True, 0)
        root_paths.append(path)
    tie = itertools.count()
    no_constraints: tuple[tuple[Constraint, ...], ...] = tuple(() for _ in range(agents))
    heap = [(_cost(root_paths), 0, next(tie), no_constraints, root_paths)]
    nodes = 0
    while heap:
        nodes += 1
        if nodes % 16 == 1 and clock() > deadline:
            return CbsOutcome(None, False, nodes)
        _, _, _, constraints, paths = heapq.heappop(heap)
        conflict = first_conflict(paths, rotations)
        if conflict is None:
            return CbsOutcome(paths, False, nodes)
        for i, rule in zip(conflict.agents, conflict.constraints, strict=True):
            mine = (*constraints[i], rule)
            others = paths[:i] + paths[i + 1:]
            path = low_level(nbrs, starts[i], goals[i], dist[i], mine, others)
            if path is None:
                continue
            child_paths = [*paths[:i], path, *paths[i + 1:]]
            child_constraints = (*constraints[:i], mine, *constraints[i + 1:])
            heapq.heappush(heap, (_cost(child_paths), _count(child_paths), next(tie), child_constraints,
                                  child_paths))
    return CbsOutcome(None, True, nodes)


def _cost(paths: Sequence[Sequence[int]]) -> int:
    return sum(len(p) - 1 for p in paths)


def _count(paths: Sequence[Sequence[int]]) -> int:
    """How many robot pairs share a cell at some time (the tie-break between equal costs)."""
    span = max(len(p) for p in paths)
    clashes = 0
    for t in range(span):
        cells = [_at(p, t) for p in paths]
        clashes += len(cells) - len(set(cells))
    return clashes
