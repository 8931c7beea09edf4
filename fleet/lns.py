"""Large neighbourhood search: a solution's sum of costs improved while time is left.

A few robots' paths are taken out (a neighbourhood of 4 or 8: robots chosen at random, around the
most delayed robot, around a junction of the map, or a robot and those passing its goal after it
arrives; each choice drawn in proportion to how well it has paid), planned again one by one with
safe-interval path planning around everyone else, and the new paths kept unless their sum is
larger (Li et al., *Anytime multi-agent path finding via large neighborhood search*, IJCAI 2021;
lacam3 refines its solutions the same way).
"""

from __future__ import annotations

import heapq
import os
import random
import time
from bisect import bisect_left
from collections.abc import Callable, Sequence

from gridcourier.fleet.distance import UNREACHABLE, path_cost
from gridcourier.fleet.instance import STEP

STEP_LIMIT = 20_000
"""space-time states one replan may expand before it gives up (the neighbourhood is then kept)"""


FOREVER = 1 << 40
DECAY = 0.9
"""how much of a neighbourhood kind's weight stays after each use (the rest is what it just paid)"""

_compiled: object = None  # the compiled search's module once looked for; False where there is none


def compiled() -> object | None:
    """:mod:`gridcourier.fleet.sipp_jit` where numba is installed and ``GRIDCOURIER_FLEET_JIT``
    is not ``0``; else None (the search in Python)."""
    global _compiled
    if _compiled is None:
        _compiled = False
        if os.environ.get("GRIDCOURIER_FLEET_JIT", "1") != "0":
            try:
                from gridcourier.fleet import sipp_jit
            except ImportError:
                pass
            else:
                _compiled = sipp_jit
    return _compiled or None


class Table:
    """Who is where when: every robot's path, and its goal held from its arrival on."""

    def __init__(self, size: int, agents: int, *, arrays: bool = True) -> None:
        """``arrays=False``: no :attr:`occupancy` even where the compiled search is installed (a
        caller that plans with :func:`plan_weighted`, which reads the Python table alone)."""
        self.size = size
        self.hold: dict[int, int] = {}  # v -> the time from which a finished robot sits on it
        self.times: list[dict[int, int]] = [{} for _ in range(size)]  # v -> t -> robot
        self.paths: list[list[int]] = [[] for _ in range(agents)]
        self.safe_cache: dict[int, tuple[list[int], list[int]]] = {}  # v -> its safe intervals (see safe)
        fast = compiled() if arrays else None
        self.occupancy = fast.Occupancy(size) if fast is not None else None  # type: ignore[attr-defined]
        """the same, as the compiled search reads it (None: the search runs in Python)"""

    def add(self, i: int, path: list[int]) -> None:
        if self.occupancy is not None:
            self.occupancy.add(i, path)
        self.index(i, path)

    def remove(self, i: int) -> None:
        if self.occupancy is not None:
            self.occupancy.remove(self.paths[i])
        self.unindex(i)

    def index(self, i: int, path: list[int]) -> None:
        """As :meth:`add`, leaving :attr:`occupancy` alone (the compiled search has put ``path``
        there itself)."""
        self.paths[i] = path
        times = self.times
        if self.occupancy is not None:
            for t, v in enumerate(path):
                times[v][t] = i
        else:
            drop = self.safe_cache.pop
            for t, v in enumerate(path):
                times[v][t] = i
                drop(v, None)
        self.hold[path[-1]] = len(path) - 1

    def unindex(self, i: int) -> None:
        """As :meth:`remove`, leaving :attr:`occupancy` alone."""
        path = self.paths[i]
        times = self.times
        if self.occupancy is not None:
            for t, v in enumerate(path):
                del times[v][t]
        else:
            drop = self.safe_cache.pop
            for t, v in enumerate(path):
                del times[v][t]
                drop(v, None)
        del self.hold[path[-1]]
        self.paths[i] = []

    def visitors(self, v: int) -> dict[int, None]:
        """Every robot that is ever on ``v``."""
        return dict.fromkeys(self.times[v].values())

    def where(self, j: int, t: int) -> int:
        path = self.paths[j]
        return path[t] if t < len(path) else path[-1]

    def who(self, t: int, v: int) -> int | None:
        j = self.times[v].get(t)
        if j is not None:
            return j
        start = self.hold.get(v)
        if start is not None and start <= t:
            return self.times[v][start]
        return None

    def last_visit(self, v: int) -> int:
        """The last time anyone is on ``v`` (-1 if nobody ever is)."""
        times = self.times[v]
        return max(times) if times else -1

    def safe(self, v: int) -> tuple[list[int], list[int]]:
        """The safe intervals of ``v``, times nobody is on it: their first and their last times
        (the last interval ends at :data:`FOREVER` unless a finished robot sits on ``v`` for good)."""
        got = self.safe_cache.get(v)
        if got is not None:
            return got
        held = self.hold.get(v)
        firsts: list[int] = []
        lasts: list[int] = []
        free_from = 0
        for t in sorted(self.times[v]):
            if t > free_from:
                firsts.append(free_from)
                lasts.append(t - 1)
            free_from = t + 1
            if held is not None and t >= held:
                break
        else:
            firsts.append(free_from)
            lasts.append(FOREVER)
        got = self.safe_cache[v] = (firsts, lasts)
        return got


def plan_one(nbrs: Sequence[Sequence[int]], start: int, goal: int, dist: Sequence[int], table: Table,
             horizon: int, limit: int | None = None, deadline: float | None = None,
             clock: Callable[[], float] = time.perf_counter) -> list[int] | None:
    """The cheapest path from ``start`` to ``goal`` through everyone in ``table`` (no shared cell,
    no swap, nobody's held goal), ending where nobody passes later; None if it would cost more than
    ``limit`` moves, past the horizon or the step limit, or when the ``deadline`` passes.

    Safe-interval path planning (Phillips and Likhachev, ICRA 2011): a state is a cell and one of
    its intervals free of others, reached as early as possible, so waiting costs no states. A state
    is the number ``interval * size + cell``. Where the table has an :attr:`~Table.occupancy` the
    same search runs compiled, without looking at the ``deadline`` (the step limit bounds it to a
    few milliseconds; callers look at the deadline between searches).
    """
    size = table.size
    times = table.times
    bound = max(horizon, table.last_visit(goal) + 1) + 1
    if limit is not None and limit < bound:
        bound = limit
    if dist[start] > bound:
        return None
    if table.occupancy is not None:
        return table.occupancy.plan(nbrs, start, goal, dist, bound, STEP_LIMIT)
    safe = table.safe
    cached = table.safe_cache  # the hot loop reads the cache itself
    firsts0, _ = safe(start)
    if not firsts0 or firsts0[0] != 0:
        return None
    best = {start: 0}  # state -> earliest arrival
    parent = {start: -1}
    closed = set()
    heap = [(dist[start], dist[start], 0, start)]
    pop, push = heapq.heappop, heapq.heappush
    expanded = 0
    while heap:
        _, _, t, state = pop(heap)
        if state in closed:
            continue
        closed.add(state)
        k, v = divmod(state, size)
        end = (cached.get(v) or safe(v))[1][k]
        if v == goal and end == FOREVER:
            return _unfold(state, size, best, parent)
        expanded += 1
        if expanded > STEP_LIMIT or (not expanded & 255 and deadline is not None and clock() > deadline):
            return None
        leave_by = end + 1
        t1 = t + 1
        for w in nbrs[v]:
            hw = dist[w]
            if t1 + hw > bound:
                continue
            firsts, lasts = cached.get(w) or safe(w)
            for k2 in range(bisect_left(lasts, t1), len(firsts)):
                t2 = firsts[k2]
                if t2 > leave_by:
                    break
                if t2 < t1:
                    t2 = t1
                last = lasts[k2]
                if last > leave_by:
                    last = leave_by
                while t2 <= last:  # leaving v at t2 - 1 for w: not while someone comes the other way
                    j = times[w].get(t2 - 1)
                    if j is None or times[v].get(t2) != j:
                        break
                    t2 += 1
                if t2 > last or t2 + hw > bound:
                    continue
                nxt = k2 * size + w
                if best.get(nxt, FOREVER) <= t2 or nxt in closed:
                    continue
                best[nxt] = t2
                parent[nxt] = state
                push(heap, (t2 + hw, hw, t2, nxt))
    return None


def plan_weighted(nbrs: Sequence[Sequence[int]], start: int, goal: int, costs: Sequence[int],
                  extra: Sequence[int], table: Table, horizon: int, limit: int | None = None,
                  deadline: float | None = None,
                  clock: Callable[[], float] = time.perf_counter) -> list[int] | None:
    """As :func:`plan_one` on a graph with clearance costs: the path of least cost (``STEP`` a time
    step, waits too, plus the ``extra`` of every vertex moved into) through everyone in ``table``;
    ``costs``: the cheapest cost to the goal from every vertex (:func:`~gridcourier.fleet.distance.costs_to`).

    A* over cells and time steps (a wait is a state of its own here: what a step costs depends on
    where it goes, so safe intervals reached as early as possible are not enough)."""
    size, who = table.size, table.who
    passed = table.last_visit(goal)  # someone passes the goal until then: no stopping on it before
    bound = max(horizon, passed + 1) + 1
    if who(0, start) is not None or costs[start] == UNREACHABLE:
        return None
    best = {start: 0}  # t * size + v -> least cost
    parent = {start: -1}
    heap = [(costs[start], 0, start)]
    pop, push = heapq.heappop, heapq.heappush
    expanded = 0
    while heap:
        _, g, state = pop(heap)
        if g > best[state]:
            continue
        t, v = divmod(state, size)
        if v == goal and t > passed:
            chain = []
            while state != -1:
                chain.append(state % size)
                state = parent[state]
            return chain[::-1]
        expanded += 1
        if expanded > STEP_LIMIT or (not expanded & 255 and deadline is not None and clock() > deadline):
            return None
        if t + 1 > bound:
            continue
        for w in (v, *nbrs[v]):
            if who(t + 1, w) is not None:
                continue
            if w != v:
                j = who(t, w)
                if j is not None and who(t + 1, v) == j:  # swapping cells with someone
                    continue
            g2 = g + STEP + (extra[w] if w != v else 0)
            if limit is not None and g2 + costs[w] > limit:
                continue
            nxt = (t + 1) * size + w
            if g2 < best.get(nxt, FOREVER):
                best[nxt] = g2
                parent[nxt] = state
                push(heap, (g2 + costs[w], g2, nxt))
    return None


def _unfold(state: int, size: int, best: dict[int, int], parent: dict[int, int]) -> list[int]:
    """The cell at every time step along the states ending at ``state`` (waits filled in)."""
    chain = []
    at = state
    while at != -1:
        chain.append(at)
        at = parent[at]
    chain.reverse()
    path: list[int] = []
    for n, here in enumerate(chain):
        until = best[chain[n + 1]] if n + 1 < len(chain) else best[here] + 1
        path.extend([here % size] * (until - len(path)))
    return path


def rotation_free(table: Table, i: int) -> bool:
    """Whether no move of robot ``i`` is part of a cycle of robots moving into each other's cells."""
    path = table.paths[i]
    for t in range(len(path) - 1):
        here, nxt = path[t], path[t + 1]
        if here == nxt:
            continue
        cell = nxt
        for _ in range(len(table.paths)):
            j = table.who(t, cell)
            if j is None:
                break
            after = table.where(j, t + 1)
            if after == cell:
                break
            if after == here:
                return False
            cell = after
    return True


def prioritized(nbrs: Sequence[Sequence[int]], starts: Sequence[int], goals: Sequence[int],
                dist: Sequence[Sequence[int]], *, rotations: bool,
                deadline: float, clock: Callable[[], float] = time.perf_counter) -> list[list[int]] | None:
    """Prioritized planning: robots planned one after another, each around those before it (longest
    first; a robot that cannot be planned goes first next time, until an order works or the
    deadline passes: in a maze's corridors random orders seldom work, this one within a few
    dozen tries)."""
    agents = len(starts)
    order = sorted(range(agents), key=lambda i: -dist[i][starts[i]])
    horizon = len(nbrs) + max(dist[i][starts[i]] for i in range(agents))
    while clock() < deadline:
        table = Table(len(nbrs), agents)
        for i in order:
            if clock() > deadline:
                return None
            path = plan_one(nbrs, starts[i], goals[i], dist[i], table, horizon, deadline=deadline,
                            clock=clock)
            if path is None:
                break
            table.add(i, path)
            if not rotations and not rotation_free(table, i):
                break
        else:
            return table.paths
        order.remove(i)
        order.insert(0, i)
    return None


class Refiner:
    """Improves ``paths`` (each robot's, trimmed at its last arrival) until ``deadline``."""

    def __init__(self, nbrs: Sequence[Sequence[int]], goals: Sequence[int], dist: Sequence[Sequence[int]],
                 paths: list[list[int]], *, rotations: bool, seed: int, neighbourhood: int = 8,
                 extra: Sequence[int] | None = None, costs: Sequence[Sequence[int]] | None = None) -> None:
        """``extra`` and ``costs`` (a graph with clearance costs, and each robot's cheapest cost to
        its goal): the paths' cost in STEP units is what is lowered (:func:`plan_weighted`), not
        their moves."""
        self.nbrs, self.goals, self.dist = nbrs, goals, dist
        self.extra, self.costs = extra, costs
        self.rotations = rotations
        self.rng = random.Random(seed)
        self.sizes = sorted({max(2, min(n, len(goals))) for n in (neighbourhood // 2, neighbourhood)})
        self.k = self.sizes[-1]
        self.table = Table(len(nbrs), len(goals), arrays=extra is None or costs is None)
        for i, path in enumerate(paths):
            self.table.add(i, path)
        self.junctions = [v for v, n in enumerate(nbrs) if len(n) >= 3] or list(range(len(nbrs)))
        self.arms = [(choice, k) for choice in range(4) for k in self.sizes]
        """how a neighbourhood is chosen (at random, round the most delayed robot, round a junction,
        those passing a robot's goal) and its size; each drawn in proportion to the gain a second
        it has paid lately"""
        self.arm_weights = [1.0] * len(self.arms)
        self.iterations = 0
        self.improvements = 0
        self.deadline: float | None = None
        self.clock: Callable[[], float] = time.perf_counter

    @property
    def paths(self) -> list[list[int]]:
        return self.table.paths

    def run(self, deadline: float, clock: Callable[[], float] = time.perf_counter) -> None:
        self.deadline, self.clock = deadline, clock
        agents = len(self.goals)
        if agents < 2:
            return
        gained = True  # since the lower bound was last looked for
        while clock() < deadline:
            if gained and all(self._cost(i, p) == self._least(i, p[0])
                              for i, p in enumerate(self.table.paths)):
                return  # every robot on a shortest path: the lower bound, nothing to gain
            gained = False
            self.iterations += 1
            arm = self.rng.choices(range(len(self.arms)), weights=self.arm_weights)[0]
            choice, self.k = self.arms[arm]
            began = clock()
            group = (self._random, self._delayed, self._junction, self._passed)[choice]()
            if len(group) < 2:
                continue
            gain = self._replan(group, ordered=choice == 3)
            per_ms = max(gain, 0.0) / max(1000 * (clock() - began), 0.05)
            self.arm_weights[arm] = DECAY * self.arm_weights[arm] + (1 - DECAY) * per_ms + 0.01
            if gain > 0:
                self.improvements += 1
                gained = True

    def _cost(self, i: int, path: list[int]) -> int:
        """What robot ``i``'s path costs: its moves, or on a graph with clearance costs its cost."""
        return len(path) - 1 if self.extra is None or self.costs is None else path_cost(path, self.extra)

    def _least(self, i: int, v: int) -> int:
        """The least robot ``i`` can cost from ``v``, in :meth:`_cost`'s units."""
        return self.dist[i][v] if self.extra is None or self.costs is None else self.costs[i][v]

    def _plan(self, i: int, start: int, table: Table, horizon: int, limit: int) -> list[int] | None:
        if self.extra is None or self.costs is None:
            return plan_one(self.nbrs, start, self.goals[i], self.dist[i], table, horizon, limit=limit,
                            deadline=self.deadline, clock=self.clock)
        return plan_weighted(self.nbrs, start, self.goals[i], self.costs[i], self.extra, table, horizon,
                             limit=limit, deadline=self.deadline, clock=self.clock)

    def _replan(self, group: list[int], ordered: bool = False) -> float:
        table = self.table
        old = {i: table.paths[i] for i in group}
        before = sum(self._cost(i, old[i]) for i in group)
        if ordered:  # the first robot first, the rest in random order
            others = group[1:]
            self.rng.shuffle(others)
            group = [group[0], *others]
        else:
            self.rng.shuffle(group)
        horizon = max(map(len, table.paths)) + len(self.nbrs)  # (the limit below is what binds)
        if table.occupancy is not None:  # (none on a graph with clearance costs)
            return self._replan_compiled(group, old, before, horizon)
        for i in group:
            table.remove(i)
        done: list[int] = []
        ok = True
        after = 0
        rest = sum(self._least(i, old[i][0]) for i in group)  # what the robots still to plan cost at least
        for i in group:
            rest -= self._least(i, old[i][0])
            path = self._plan(i, old[i][0], table, horizon, before - after - rest)
            if path is None:
                ok = False
                break
            table.add(i, path)
            done.append(i)
            after += self._cost(i, path)
        if ok and not self.rotations:
            ok = all(rotation_free(table, i) for i in group)
        if ok:
            return float(before - after)
        for i in done:
            table.remove(i)
        for i in group:
            table.add(i, old[i])
        return 0.0

    def _replan_compiled(self, group: list[int], old: dict[int, list[int]], before: int,
                         horizon: int) -> float:
        """:meth:`_replan`'s search in one compiled call: a group that cannot do better (most of
        them) costs the Python table nothing."""
        table = self.table
        assert table.occupancy is not None
        new = table.occupancy.replan(self.nbrs, self.dist, group, self.goals, [old[i] for i in group],
                                     horizon, STEP_LIMIT)
        if new is None:
            return 0.0
        for i in group:
            table.unindex(i)
        for i, path in zip(group, new, strict=True):
            table.index(i, path)
        if not self.rotations and not all(rotation_free(table, i) for i in group):
            for i in group:
                table.remove(i)
            for i in group:
                table.add(i, old[i])
            return 0.0
        return float(before - sum(self._cost(i, p) for i, p in zip(group, new, strict=True)))

    def _random(self) -> list[int]:
        return self.rng.sample(range(len(self.goals)), self.k)

    def _delayed(self) -> list[int]:
        """The robot furthest behind its shortest path, and the robots in the way of one: on its
        cells when it would be there, sitting on them, or passing its goal after it arrives."""
        table = self.table
        delays = [self._cost(i, p) - self._least(i, p[0]) for i, p in enumerate(table.paths)]
        if max(delays) <= 0:
            return []
        a = self.rng.choices(range(len(delays)), weights=[d + 0.01 if d > 0 else 0.0 for d in delays])[0]
        group = [a]
        found = {a}

        def meet(j: int | None) -> bool:
            if j is not None and j not in found:
                found.add(j)
                group.append(j)
            return len(group) >= self.k

        path = table.paths[a]
        for t, j in table.times[path[-1]].items():  # whoever passes its goal keeps it from stopping
            if t >= len(path) - 1 and meet(j):
                return group
        # a shortest path of its own, and who stands on it when it would pass
        dist, v = self.dist[a], path[0]
        for t in range(dist[path[0]] + 1):
            for dt in (0, 1):
                if meet(table.who(t + dt, v)):
                    return group
            start = table.hold.get(v)
            if start is not None and meet(table.who(start, v)):
                return group
            if dist[v] == 0:
                break
            v = self.rng.choice([w for w in self.nbrs[v] if dist[w] < dist[v]])
        cells = list(dict.fromkeys(path))
        self.rng.shuffle(cells)
        for v in cells:
            for w in (v, *self.nbrs[v]):
                for j in table.visitors(w):
                    if meet(j):
                        return group
        return group

    def _passed(self) -> list[int]:
        """A robot kept from stopping on its goal by others passing it later, and those others: it
        is planned first, so they must pass earlier or go round."""
        table = self.table
        waits = []
        for i, path in enumerate(table.paths):
            goal, end = path[-1], len(path) - 1
            first = path.index(goal)
            waits.append(end - first if end > first and self.dist[i][path[0]] < end else 0)
        if max(waits) <= 0:
            return []
        a = self.rng.choices(range(len(waits)), weights=[float(w) for w in waits])[0]
        path = table.paths[a]
        first = path.index(path[-1])
        passers = sorted({j for t, j in table.times[path[-1]].items() if t > first and j != a})
        self.rng.shuffle(passers)
        return [a, *passers[:self.k - 1]]

    def _junction(self) -> list[int]:
        """Robots that pass near a junction of the map, found outwards from it."""
        start = self.rng.choice(self.junctions)
        group: set[int] = set()
        seen = {start}
        queue = [start]
        for v in queue:
            for j in self.table.visitors(v):
                group.add(j)
                if len(group) >= self.k:
                    return list(group)
            if len(seen) > 4 * self.k * self.k:
                break
            for w in self.nbrs[v]:
                if w not in seen:
                    seen.add(w)
                    queue.append(w)
        return list(group)
