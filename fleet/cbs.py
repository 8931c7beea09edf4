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

from gridcourier.fleet.distance import UNREACHABLE, sum_of_costs

Constraint = tuple[int, int, int]
"""(t, u, v): no move from ``u`` at ``t`` to ``v`` at ``t + 1``; ``u == -1`` forbids ``v`` at ``t``;
``u == LONGER`` (``v`` the robot's goal): it arrives for good after ``t``; ``u == NEVER_FROM``:
``v`` forbidden from ``t`` on."""

LONGER = -2
NEVER_FROM = -3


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


def _never_from(constraints: Sequence[Constraint]) -> dict[int, int]:
    """Cell -> the time from which it is forbidden for good."""
    banned: dict[int, int] = {}
    for t, u, v in constraints:
        if u == NEVER_FROM and t < banned.get(v, t + 1):
            banned[v] = t
    return banned


def _around(nbrs: Sequence[Sequence[int]], goal: int, banned: set[int]) -> list[int]:
    """Moves to ``goal`` from every cell without entering ``banned`` (:data:`UNREACHABLE`: none)."""
    dist = [UNREACHABLE] * len(nbrs)
    dist[goal] = 0
    queue = [goal]
    for u in queue:
        for w in nbrs[u]:
            if dist[w] == UNREACHABLE and w not in banned:
                dist[w] = dist[u] + 1
                queue.append(w)
    return dist


def low_level(nbrs: Sequence[Sequence[int]], start: int, goal: int, dist: Sequence[int],
              constraints: Sequence[Constraint], others: Sequence[Sequence[int]]) -> list[int] | None:
    """The shortest path keeping ``constraints``, ties to fewest cells shared with ``others``."""
    size = len(nbrs)
    banned_at = {t * size + v for t, u, v in constraints if u == -1}
    banned_move = {(t, u, v) for t, u, v in constraints if u >= 0}
    banned_from = _never_from(constraints)
    finish = max((t + 1 for t, u, v in constraints if u in (-1, LONGER) and v == goal), default=0)
    last = max((t for t, _, _ in constraints), default=0)
    horizon = last + size + 1
    cat: dict[int, int] = {}
    hold: dict[int, int] = {}
    for path in others:
        for t, v in enumerate(path):
            cat[t * size + v] = cat.get(t * size + v, 0) + 1
        hold[path[-1]] = len(path) - 1
    # cells forbidden for good from some time on: from then the way to the goal goes round them
    # (or there is none, and the states that could only wait are not opened)
    stages: list[tuple[int, Sequence[int]]] = [(0, dist)]
    for since in sorted(set(banned_from.values())):
        stages.append((since, _around(nbrs, goal, {v for v, t in banned_from.items() if t <= since})))
    if start == goal and finish == 0:
        return [start]
    # an entry is a state, t * size + cell, or the arrival for good at the goal at t: -1 - (t * size + goal)
    # (a robot that has waited on its goal since before `finish` has not arrived after it). The robot
    # cannot stop before `finish`: max(t + dist, finish) bounds its cost, so the states that could
    # only wait out the time before it are not all opened first
    heap = [(max(dist[start], finish), 0, dist[start], 0, start)]
    parent = {start: -1}
    while heap:
        _, conflicts, _, t, key = heapq.heappop(heap)
        if key < 0:
            path = []
            key = parent[key]
            while key != -1:
                path.append(key % size)
                key = parent[key]
            return [*path[::-1], goal]
        v = key % size
        if t >= horizon:
            continue
        nt = t + 1
        togo = dist
        for since, table in stages:
            if since <= nt:
                togo = table
        for w in (*nbrs[v], v):
            nxt = nt * size + w
            if nxt in banned_at or (t, v, w) in banned_move or togo[w] == UNREACHABLE:
                continue
            if banned_from.get(w, nt + 1) <= nt:
                continue
            held = hold.get(w)
            extra = cat.get(nxt, 0) + (1 if held is not None and held < nt else 0)
            if w == goal and v != goal and nt >= finish and -1 - nxt not in parent:
                parent[-1 - nxt] = key
                heapq.heappush(heap, (nt, conflicts + extra, 0, nt, -1 - nxt))
            if nxt in parent:
                continue
            parent[nxt] = key
            heapq.heappush(heap, (max(nt + togo[w], finish), conflicts + extra, togo[w], nt, nxt))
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
                found[(j, i)] = (t, _vertex_conflict(paths, j, i, t, v))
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


def _vertex_conflict(paths: Sequence[Sequence[int]], j: int, i: int, t: int, v: int) -> Conflict:
    """Robots ``j`` and ``i`` both on ``v`` at ``t``. Where one of them is there for good (``v`` its
    goal, its path over), a target conflict (Li et al., *Pairwise symmetry reasoning for
    multi-agent path finding search*, AIJ 2021): either it arrives for good after ``t``, or the
    other is never on ``v`` from ``t`` on; one split instead of one for every time step the other
    might pass."""
    for a, b in ((j, i), (i, j)):
        if t >= len(paths[a]) - 1 and paths[a][-1] == v:
            return Conflict((a, b), ((t, LONGER, v), (t, NEVER_FROM, v)))
    return Conflict((j, i), ((t, -1, v), (t, -1, v)))


def mdd(nbrs: Sequence[Sequence[int]], start: int, goal: int, dist: Sequence[int],
        constraints: Sequence[Constraint], cost: int) -> list[set[int]]:
    """The cells each step of some path of ``cost`` moves keeping ``constraints`` may be on (a
    multi-valued decision diagram, level by level)."""
    size = len(nbrs)
    banned_at = {t * size + v for t, u, v in constraints if u == -1}
    banned_move = {(t, u, v) for t, u, v in constraints if u >= 0}
    banned_from = _never_from(constraints)
    forward = [{start}]
    for t in range(cost):
        level = set()
        for v in forward[-1]:
            for w in (*nbrs[v], v):
                if (dist[w] <= cost - t - 1 and (t + 1) * size + w not in banned_at
                        and (t, v, w) not in banned_move and banned_from.get(w, t + 2) > t + 1):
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


def _matching(edges: list[tuple[int, int, int]]) -> int:
    """The weight of robot pairs that share no robot, taken heaviest first: what their conflicts
    add at least (each pair's robots pay their part apart from every other pair's)."""
    used: set[int] = set()
    total = 0
    for w, a, b in sorted(edges, reverse=True):
        if w > 0 and a not in used and b not in used:
            used.update((a, b))
            total += w
    return total


def cbs(nbrs: Sequence[Sequence[int]], starts: Sequence[int], goals: Sequence[int],
        dist: Sequence[Sequence[int]], *, deadline: float, rotations: bool = True,
        clock: Callable[[], float] = time.perf_counter) -> CbsOutcome:
    """Optimal paths (sum of costs) before ``deadline``; ``exhausted`` when there are none.

    Improved CBS (Boyarski et al., IJCAI 2015): conflicts that raise a robot's cost whichever way
    they are split (cardinal, told by each robot's MDD) are split first; and the cardinal conflicts'
    graph gives an admissible heuristic, its smallest vertex cover (Felner et al., ICAPS 2018),
    with an edge too for every pair that cannot keep both costs (their MDDs give no two paths clear
    of each other: the dependency graph); a node whose child is as cheap with fewer conflicts takes
    the child's path instead of splitting (bypass). A robot on its goal in another's way is a
    target conflict, split once for good (see :func:`_vertex_conflict`); what such a conflict
    costs its pair at least (the one arrives after the other passes, or the other goes round)
    weighs its edge, and the heaviest pairs that share no robot bound the node from below too.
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
            if u == LONGER or (t >= len(path) - 1 and u == -1):
                count += 1  # it sits on its goal there: any way round ends later
                continue
            levels = diagram(i, constraints[i], path)
            if u in (-1, NEVER_FROM):
                count += t < len(levels) and levels[t] == {v}
            else:
                count += t + 1 < len(levels) and levels[t] == {u} and levels[t + 1] == {v}
        return count

    def evaluate(constraints: tuple[tuple[Constraint, ...], ...], paths: list[list[int]]
                 ) -> tuple[int, Conflict | None, int]:
        """The node's heuristic, the conflict to split on (None: no conflict) and how many pairs
        of robots conflict."""
        found = all_conflicts(paths, rotations)
        if not found:
            return 0, None, 0
        ranked = []
        cardinal_edges = []
        weighted: list[tuple[int, int, int]] = []
        for t, conflict in found:
            kind = sides(conflict, t, constraints, paths)
            a, b = conflict.agents[0], conflict.agents[-1]
            costly = kind == 2 or (len(conflict.agents) == 2 and dependent(a, b, constraints, paths))
            if costly:
                cardinal_edges.append((a, b))
            if conflict.constraints[0][1] == LONGER:
                weighted.append((target_weight(conflict, t, constraints, paths), a, b))
            elif costly:
                weighted.append((1, a, b))
            ranked.append((-kind, t, conflict.agents, conflict))
        ranked.sort(key=lambda r: r[:3])
        h = _vertex_cover(cardinal_edges, len(cardinal_edges)) if cardinal_edges else 0
        return max(h, _matching(weighted)), ranked[0][3], len(found)

    passing: dict[tuple[int, tuple[Constraint, ...]], int] = {}
    pairs: dict[tuple[int, tuple[Constraint, ...], int, int, tuple[Constraint, ...], int], bool] = {}

    def dependent(i: int, j: int, constraints: tuple[tuple[Constraint, ...], ...],
                  paths: list[list[int]]) -> bool:
        """Whether robots ``i`` and ``j`` cannot both keep their costs, whatever the others do:
        no two paths of their MDDs keep clear of each other (Li et al., *Improved heuristics for
        multi-agent path finding with conflict-based search*, IJCAI 2019). Above a budget of
        pairs of cells looked at, taken as not (the heuristic stays admissible)."""
        key = (i, constraints[i], len(paths[i]), j, constraints[j], len(paths[j]))
        got = pairs.get(key)
        if got is not None:
            return got
        mi, mj = diagram(i, constraints[i], paths[i]), diagram(j, constraints[j], paths[j])
        span = max(len(mi), len(mj))
        frontier = {(starts[i], starts[j])}
        budget = 20_000
        for t in range(span - 1):
            ahead_i = mi[t + 1] if t + 1 < len(mi) else {goals[i]}
            ahead_j = mj[t + 1] if t + 1 < len(mj) else {goals[j]}
            step: set[tuple[int, int]] = set()
            for u, v in frontier:
                budget -= 1
                if budget < 0:
                    pairs[key] = False
                    return False
                for u2 in (u, *nbrs[u]):
                    if u2 not in ahead_i:
                        continue
                    for v2 in (v, *nbrs[v]):
                        if v2 in ahead_j and v2 != u2 and (u2 != v or v2 != u):
                            step.add((u2, v2))
            frontier = step
            if not frontier:
                break
        pairs[key] = not frontier
        return not frontier

    def target_weight(conflict: Conflict, t: int, constraints: tuple[tuple[Constraint, ...], ...],
                      paths: list[list[int]]) -> int:
        """What a target conflict adds to its two robots' costs at least: the one on its goal
        arrives for good after ``t``, or the other pays to keep off that goal from ``t`` on (its
        cheapest path so, alone)."""
        a, b = conflict.agents
        mine = (*constraints[b], conflict.constraints[1])
        cost = passing.get((b, mine))
        if cost is None:
            path = low_level(nbrs, starts[b], goals[b], dist[b], mine, ())
            cost = passing[(b, mine)] = len(path) - 1 if path is not None else UNREACHABLE
        return max(0, min(t + 1 - (len(paths[a]) - 1), cost - (len(paths[b]) - 1)))

    tie = itertools.count()
    no_constraints: tuple[tuple[Constraint, ...], ...] = tuple(() for _ in range(agents))
    h, split, count = evaluate(no_constraints, root_paths)
    root_cost = sum_of_costs(root_paths)
    heap = [(root_cost + h, count, next(tie), no_constraints, root_paths, split)]
    nodes = 0
    while heap:
        nodes += 1
        if nodes % 16 == 1 and clock() > deadline:
            return CbsOutcome(None, False, nodes)
        _, count, _, constraints, paths, conflict = heapq.heappop(heap)
        if conflict is None:
            return CbsOutcome(paths, False, nodes)
        cost = sum_of_costs(paths)
        children = []
        for i, rule in zip(conflict.agents, conflict.constraints, strict=True):
            mine = (*constraints[i], rule)
            others = paths[:i] + paths[i + 1:]
            path = low_level(nbrs, starts[i], goals[i], dist[i], mine, others)
            if path is None:
                continue
            child_paths = [*paths[:i], path, *paths[i + 1:]]
            child_constraints = (*constraints[:i], mine, *constraints[i + 1:])
            h, split, conflicts = evaluate(child_constraints, child_paths)
            child_cost = sum_of_costs(child_paths)
            if child_cost == cost and conflicts < count:
                # bypass (Boyarski et al., SoCS 2015): a path as cheap with fewer conflicts keeps
                # the node's own constraints too, so the node takes it instead of splitting
                h, split, conflicts = evaluate(constraints, child_paths)
                children = [(cost + h, conflicts, next(tie), constraints, child_paths, split)]
                break
            children.append((child_cost + h, conflicts, next(tie), child_constraints, child_paths, split))
        for child in children:
            heapq.heappush(heap, child)
    return CbsOutcome(None, True, nodes)
