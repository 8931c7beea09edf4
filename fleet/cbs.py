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

from gridcourier.fleet.distance import sum_of_costs

Constraint = tuple[int, int, int]
"""(t, u, v): no move from ``u`` at ``t`` to ``v`` at ``t + 1``; ``u == -1`` forbids ``v`` at ``t``."""


@dataclass(frozen=True)
class Conflict:
    agents: tuple[int, ...]
    constraints: tuple[Constraint, ...]
    """one per robot in ``agents``: what its child forbids it"""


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
    # the robot cannot stop before `finish`: max(t + dist, finish) bounds its cost, so the states
    # that could only wait out the time before it are not all opened first
    heap = [(max(dist[start], finish), 0, dist[start], 0, start)]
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
            heapq.heappush(heap, (max(nt + dist[w], finish), conflicts + extra, dist[w], nt, w))
    return None


@dataclass
class CbsOutcome:
    paths: list[list[int]] | None
    exhausted: bool
    nodes: int


def all_conflicts(paths: Sequence[Sequence[int]], rotations: bool) -> list[tuple[int, Conflict]]:
    """The first conflict of every pair of robots that has one (and with ``rotations=False`` the
    first cycle of moves), each with its time."""
    span = max(len(p) for p in paths)
    agents = range(len(paths))
    padded = [[*p, *[p[-1]] * (span - len(p))] for p in paths]  # each robot waits at its end
    found: dict[tuple[int, ...], tuple[int, Conflict]] = {}
    cycle_seen = False
    for t in range(span):
        where: dict[int, int] = {}
        for i in agents:
            v = padded[i][t]
            j = where.get(v)
            if j is not None and (j, i) not in found:
                found[(j, i)] = (t, Conflict((j, i), ((t, -1, v), (t, -1, v))))
            where[v] = i
        if t + 1 >= span:
            break
        moves = {i: (padded[i][t], padded[i][t + 1]) for i in agents}
        for i in agents:
            u, v = moves[i]
            if u == v:
                continue
            j = where.get(v)
            if j is not None and j > i and moves[j] == (v, u) and (i, j) not in found:
                found[(i, j)] = (t, Conflict((i, j), ((t, u, v), (t, v, u))))
        if not rotations and not cycle_seen:
            cycle = _cycle(moves, where)
            if cycle:
                cycle_seen = True
                found[tuple(cycle)] = (t, Conflict(tuple(cycle), tuple((t, *moves[i]) for i in cycle)))
    return list(found.values())


def mdd(nbrs: Sequence[Sequence[int]], start: int, goal: int, dist: Sequence[int],
        constraints: Sequence[Constraint], cost: int) -> list[set[int]]:
    """The cells each step of some path of ``cost`` moves keeping ``constraints`` may be on (a
    multi-valued decision diagram, level by level)."""
    size = len(nbrs)
    banned_at = {t * size + v for t, u, v in constraints if u == -1}
    banned_move = {(t, u, v) for t, u, v in constraints if u != -1}
    forward = [{start}]
    for t in range(cost):
        level = set()
        for v in forward[-1]:
            for w in (*nbrs[v], v):
                if (dist[w] <= cost - t - 1 and (t + 1) * size + w not in banned_at
                        and (t, v, w) not in banned_move):
                    level.add(w)
        forward.append(level)
    levels: list[set[int]] = [set() for _ in range(cost + 1)]
    levels[cost] = {goal} & forward[cost]
    for t in range(cost - 1, -1, -1):
        after = levels[t + 1]
        levels[t] = {v for v in forward[t] if any(w in after and (t, v, w) not in banned_move
                                                  for w in (*nbrs[v], v))}
    return levels


def _vertex_cover(edges: list[tuple[int, int]], budget: int) -> int:
    """The size of a smallest vertex cover of ``edges`` (at most ``budget``; more: ``budget + 1``)."""
    if not edges:
        return 0
    if budget <= 0:
        return 1
    a, b = edges[0]
    best = budget + 1
    for pick in (a, b):
        rest = [e for e in edges if pick not in e]
        best = min(best, 1 + _vertex_cover(rest, min(best - 2, budget - 1)))
    return best


def cbs(nbrs: Sequence[Sequence[int]], starts: Sequence[int], goals: Sequence[int],
        dist: Sequence[Sequence[int]], *, deadline: float, rotations: bool = True,
        clock: Callable[[], float] = time.perf_counter) -> CbsOutcome:
    """Optimal paths (sum of costs) before ``deadline``; ``exhausted`` when there are none.

    Improved CBS (Boyarski et al., IJCAI 2015): conflicts that raise a robot's cost whichever way
    they are split (cardinal, told by each robot's MDD) are split first; and the cardinal conflicts'
    graph gives an admissible heuristic, its smallest vertex cover (Felner et al., ICAPS 2018).
    """
    agents = len(starts)
    root_paths: list[list[int]] = []
    for i in range(agents):
        path = low_level(nbrs, starts[i], goals[i], dist[i], (), root_paths)
        if path is None:
            return CbsOutcome(None, True, 0)
        root_paths.append(path)
    mdds: dict[tuple[int, tuple[Constraint, ...], int], list[set[int]]] = {}

    def diagram(i: int, constraints: tuple[Constraint, ...], path: Sequence[int]) -> list[set[int]]:
        key = (i, constraints, len(path) - 1)
        got = mdds.get(key)
        if got is None:
            got = mdds[key] = mdd(nbrs, starts[i], goals[i], dist[i], constraints, len(path) - 1)
        return got

    def sides(conflict: Conflict, t: int, constraints: tuple[tuple[Constraint, ...], ...],
              paths: list[list[int]]) -> int:
        """How many of the conflict's robots must pay for any way round it (0, 1 or 2)."""
        if len(conflict.agents) != 2:
            return 0
        count = 0
        for i, (_, u, v) in zip(conflict.agents, conflict.constraints, strict=True):
            path = paths[i]
            if t >= len(path) - 1 and u == -1:
                count += 1  # it sits on its goal there: any way round ends later
                continue
            levels = diagram(i, constraints[i], path)
            if u == -1:
                count += t < len(levels) and levels[t] == {v}
            else:
                count += t + 1 < len(levels) and levels[t] == {u} and levels[t + 1] == {v}
        return count

    def evaluate(constraints: tuple[tuple[Constraint, ...], ...], paths: list[list[int]]
                 ) -> tuple[int, Conflict | None]:
        """The node's heuristic and the conflict to split on (None: no conflict)."""
        found = all_conflicts(paths, rotations)
        if not found:
            return 0, None
        ranked = []
        cardinal_edges = []
        for t, conflict in found:
            kind = sides(conflict, t, constraints, paths)
            if kind == 2:
                cardinal_edges.append((conflict.agents[0], conflict.agents[1]))
            ranked.append((-kind, t, conflict.agents, conflict))
        ranked.sort(key=lambda r: r[:3])
        h = _vertex_cover(cardinal_edges, len(cardinal_edges)) if cardinal_edges else 0
        return h, ranked[0][3]

    tie = itertools.count()
    no_constraints: tuple[tuple[Constraint, ...], ...] = tuple(() for _ in range(agents))
    h, split = evaluate(no_constraints, root_paths)
    root_cost = sum_of_costs(root_paths)
    heap = [(root_cost + h, root_cost, next(tie), no_constraints, root_paths, split)]
    nodes = 0
    while heap:
        nodes += 1
        if nodes % 16 == 1 and clock() > deadline:
            return CbsOutcome(None, False, nodes)
        _, _, _, constraints, paths, conflict = heapq.heappop(heap)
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
            h, split = evaluate(child_constraints, child_paths)
            cost = sum_of_costs(child_paths)
            heapq.heappush(heap, (cost + h, cost, next(tie), child_constraints, child_paths, split))
    return CbsOutcome(None, True, nodes)
