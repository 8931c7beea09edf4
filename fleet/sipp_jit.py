"""The safe-interval search of :func:`~gridcourier.fleet.lns.plan_one`, compiled with numba.

Imported only where numba is installed (``pip install gridcourier[fleet]``); without it the
planner runs the same search in Python, each search some forty times slower (5 ms against 0.11 ms
on maze-32-32-2 with 100 robots; ``bench/RESULTS.md``). The
search is the same one, state for state: a state is a cell and one of its intervals free of
others, reached as early as possible. What it reads is kept beside the Python table, in arrays:
for every cell the times someone is on it, sorted, and who; a cell's intervals are the gaps
between those times (the gap before its ``k``-th time is interval ``k``, empty ones never
reached), and a robot that has arrived for good closes its goal's last gap.

Compiled once and cached on disk (numba's ``cache=True``): the first call on a machine takes
about 8 s (``make setup`` makes it, :func:`warm`), later processes load it in about 0.45 s.
"""

from __future__ import annotations

import heapq
from collections.abc import Sequence
from itertools import chain
from typing import Any

import numba
import numpy as np

FOREVER = 1 << 40


@numba.njit(cache=True, nogil=True)
def _first_after(times: Any, n: Any, t: Any) -> int:
    """How many of the first ``n`` sorted ``times`` are at most ``t``."""
    lo, hi = 0, n
    while lo < hi:
        mid = (lo + hi) >> 1
        if times[mid] <= t:
            lo = mid + 1
        else:
            hi = mid
    return lo


@numba.njit(cache=True, nogil=True)
def _gaps(times: Any, count: Any, hold: Any, v: int) -> int:
    """How many intervals cell ``v`` has: one before each time someone is on it, and one after the
    last unless a robot holds it from then on."""
    c = count[v]
    if hold[v] < 0:
        return c + 1
    return _first_after(times[v], c, hold[v] - 1) + 1  # gaps up to the one that ends at the hold


@numba.njit(cache=True, nogil=True)
def _sipp(ptr: Any, idx: Any, start: int, goal: int, dist: Any, times: Any, robots: Any, count: Any,
          hold: Any, bound: int, step_limit: int) -> Any:
    size = count.shape[0]
    offset = np.empty(size + 1, np.int64)  # state = offset[v] + interval
    total = 0
    for v in range(size):
        offset[v] = total
        total += count[v] + 1
    offset[size] = total
    best = np.full(total, FOREVER, np.int64)
    parent = np.full(total, -1, np.int64)
    closed = np.zeros(total, np.bool_)
    cell = np.empty(total, np.int32)
    none = np.empty(0, np.int32)
    if count[start] > 0 and times[start, 0] == 0:
        return none
    s0 = offset[start]
    best[s0] = 0
    cell[s0] = start
    h0 = np.int64(dist[start])
    heap = [(h0, h0, np.int64(0), np.int64(s0))]
    expanded = 0
    while heap:
        _, _, t, state = heapq.heappop(heap)
        if closed[state]:
            continue
        closed[state] = True
        v = cell[state]
        k = state - offset[v]
        cv = count[v]
        end = times[v, k] - 1 if k < cv else FOREVER
        if v == goal and end == FOREVER:
            n = 0  # unfold: the cell at every time step, waits filled in
            s = state
            while s != -1:
                n += 1
                s = parent[s]
            chain = np.empty(n, np.int64)
            s = state
            for m in range(n - 1, -1, -1):
                chain[m] = s
                s = parent[s]
            path = np.empty(best[state] + 1, np.int32)
            filled = 0
            for m in range(n):
                until = best[chain[m + 1]] if m + 1 < n else best[chain[m]] + 1
                while filled < until:
                    path[filled] = cell[chain[m]]
                    filled += 1
            return path
        expanded += 1
        if expanded > step_limit:
            return none
        leave_by = end + 1
        t1 = t + 1
        for e in range(ptr[v], ptr[v + 1]):
            w = idx[e]
            hw = np.int64(dist[w])
            if t1 + hw > bound:
                continue
            cw = count[w]
            gaps = _gaps(times, count, hold, w)
            k2 = _first_after(times[w], cw, t1)  # the first gap still open at t1
            while k2 < gaps:
                opens = times[w, k2 - 1] + 1 if k2 > 0 else 0
                if opens > leave_by:
                    break
                closes = times[w, k2] - 1 if k2 < cw else FOREVER
                t2 = t1 if t1 > opens else opens
                last = closes if closes < leave_by else leave_by
                if t2 == opens and k2 > 0 and t2 <= last and k < cv and times[v, k] == t2 \
                        and robots[v, k] == robots[w, k2 - 1]:
                    t2 += 1  # the one leaving w as we arrive is coming the other way: not a swap
                if t2 <= last and t2 + hw <= bound:
                    nxt = offset[w] + k2
                    if not closed[nxt] and best[nxt] > t2:
                        best[nxt] = t2
                        parent[nxt] = state
                        cell[nxt] = w
                        heapq.heappush(heap, (t2 + hw, hw, np.int64(t2), np.int64(nxt)))
                k2 += 1
    return none


@numba.njit(cache=True, nogil=True)
def _vacate(times: Any, robots: Any, count: Any, path: Any, n: int) -> None:
    """Takes the first ``n`` steps of ``path`` out of the arrays."""
    for t in range(n):
        v = path[t]
        c = count[v]
        at = _first_after(times[v], c, t) - 1
        for m in range(at, c - 1):
            times[v, m] = times[v, m + 1]
            robots[v, m] = robots[v, m + 1]
        count[v] = c - 1


@numba.njit(cache=True, nogil=True)
def _occupy(times: Any, robots: Any, count: Any, path: Any, robot: int) -> bool:
    """Puts ``path`` into the arrays, each cell's times kept sorted; False (and nothing put in)
    when a cell has no room left."""
    cap = times.shape[1]
    for t in range(path.shape[0]):
        v = path[t]
        c = count[v]
        if c == cap:
            _vacate(times, robots, count, path, t)
            return False
        at = _first_after(times[v], c, t)
        for m in range(c, at, -1):
            times[v, m] = times[v, m - 1]
            robots[v, m] = robots[v, m - 1]
        times[v, at] = t
        robots[v, at] = robot
        count[v] = c + 1
    return True


@numba.njit(cache=True, nogil=True)
def _last_visit(times: Any, count: Any, v: int) -> int:
    return times[v, count[v] - 1] if count[v] else -1


@numba.njit(cache=True, nogil=True)
def _replan(ptr: Any, idx: Any, dists: Any, times: Any, robots: Any, count: Any, hold: Any, group: Any,
            starts: Any, goals: Any, old: Any, old_at: Any, horizon: int, step_limit: int) -> Any:
    """:meth:`~gridcourier.fleet.lns.Refiner._replan`'s planning: the ``group``'s paths (``old``,
    robot ``m``'s from ``old_at[m]`` to ``old_at[m + 1]``) taken out and planned again one by one,
    in the group's order, each within what the group's old paths cost less what the others still
    need at least. The new paths go in and are returned, flat, with where each begins (the last
    entry the total), after a status of 0; where one cannot be planned (1), or a cell has no room
    left (-1), the old paths go back in."""
    n = group.shape[0]
    before = 0
    rest = 0
    for m in range(n):
        path = old[old_at[m]:old_at[m + 1]]
        _vacate(times, robots, count, path, path.shape[0])
        hold[path[-1]] = -1
        before += path.shape[0] - 1
        rest += dists[group[m], starts[m]]
    new_at = np.zeros(n + 1, np.int64)
    found = []
    after = 0
    failed = 0
    for m in range(n):
        i = group[m]
        dist = dists[i]
        rest -= dist[starts[m]]
        bound = max(horizon, _last_visit(times, count, goals[m]) + 1) + 1
        limit = before - after - rest
        if limit < bound:
            bound = limit
        if dist[starts[m]] > bound:
            failed = 1
            break
        path = _sipp(ptr, idx, starts[m], goals[m], dist, times, robots, count, hold, bound, step_limit)
        if path.shape[0] == 0:
            failed = 1
            break
        if not _occupy(times, robots, count, path, i):
            failed = -1
            break
        hold[goals[m]] = path.shape[0] - 1
        found.append(path)
        after += path.shape[0] - 1
        new_at[m + 1] = new_at[m] + path.shape[0]
    if failed:
        for m in range(len(found)):
            _vacate(times, robots, count, found[m], found[m].shape[0])
            hold[goals[m]] = -1
        for m in range(n):
            path = old[old_at[m]:old_at[m + 1]]
            _occupy(times, robots, count, path, group[m])  # room: they were there before
            hold[path[-1]] = path.shape[0] - 1
        return failed, np.empty(0, np.int32), new_at
    flat = np.empty(new_at[n], np.int32)
    for m in range(n):
        flat[new_at[m]:new_at[m + 1]] = found[m]
    return 0, flat, new_at


class Occupancy:
    """Who is on every cell when, as the compiled search reads it (kept beside
    :class:`~gridcourier.fleet.lns.Table`, which calls :meth:`add` and :meth:`remove`)."""

    def __init__(self, size: int) -> None:
        self.times = np.zeros((size, 8), np.int32)
        self.robots = np.zeros((size, 8), np.int32)
        self.count = np.zeros(size, np.int32)
        self.hold = np.full(size, -1, np.int64)
        self._graph: tuple[object, Any, Any] | None = None
        self._dists: dict[int, tuple[object, Any]] = {}
        self._tables: tuple[object, Any] | None = None  # every robot's distance table, as one array

    def add(self, i: int, path: Sequence[int]) -> None:
        cells = np.asarray(path, np.int32)
        while not _occupy(self.times, self.robots, self.count, cells, i):
            self._grow()
        self.hold[path[-1]] = len(path) - 1

    def _grow(self) -> None:
        """Twice the room for every cell's times."""
        grown = 2 * self.times.shape[1]
        for name in ("times", "robots"):
            old = getattr(self, name)
            new = np.zeros((old.shape[0], grown), np.int32)
            new[:, :old.shape[1]] = old
            setattr(self, name, new)

    def remove(self, path: Sequence[int]) -> None:
        _vacate(self.times, self.robots, self.count, np.asarray(path, np.int32), len(path))
        self.hold[path[-1]] = -1

    def _csr(self, nbrs: Sequence[Sequence[int]]) -> tuple[Any, Any]:
        graph = self._graph
        if graph is None or graph[0] is not nbrs:
            ptr = np.zeros(len(nbrs) + 1, np.int64)
            ptr[1:] = np.cumsum([len(n) for n in nbrs])
            idx = np.asarray([w for n in nbrs for w in n], np.int64)
            graph = self._graph = (nbrs, ptr, idx)
        return graph[1], graph[2]

    def replan(self, nbrs: Sequence[Sequence[int]], dist: Sequence[Sequence[int]], group: Sequence[int],
               goals: Sequence[int], old: Sequence[Sequence[int]], horizon: int,
               step_limit: int) -> list[list[int]] | None:
        """The ``group``'s paths (``old``) planned again in its order, each round everyone else
        and those of the group before it, their sum at most the old one's: the new paths (put in),
        or None (the old ones left in)."""
        tables = self._tables
        if tables is None or tables[0] is not dist:
            tables = self._tables = (dist, np.asarray(dist, np.int32))
        ptr, idx = self._csr(nbrs)
        at = np.zeros(len(group) + 1, np.int64)
        at[1:] = np.cumsum([len(p) for p in old])
        flat = np.asarray(list(chain.from_iterable(old)), np.int32)
        members = np.asarray(group, np.int32)
        starts = np.asarray([p[0] for p in old], np.int32)
        ends = np.asarray([goals[i] for i in group], np.int32)
        while True:
            status, got, where = _replan(ptr, idx, tables[1], self.times, self.robots, self.count, self.hold,
                                         members, starts, ends, flat, at, horizon, step_limit)
            if status != -1:
                break
            self._grow()
        if status:
            return None
        cells = got.tolist()
        return [cells[where[m]:where[m + 1]] for m in range(len(group))]

    def plan(self, nbrs: Sequence[Sequence[int]], start: int, goal: int, dist: Sequence[int], bound: int,
             step_limit: int) -> list[int] | None:
        ptr, idx = self._csr(nbrs)
        known = self._dists.get(id(dist))
        if known is None or known[0] is not dist:
            known = self._dists[id(dist)] = (dist, np.asarray(dist, np.int32))
        path = _sipp(ptr, idx, start, goal, known[1], self.times, self.robots, self.count,
                     self.hold, bound, step_limit)
        return path.tolist() if len(path) else None


def warm() -> None:
    """Compiles every kernel (or loads it from numba's cache): a robot and another round it on a
    1x3 line, planned once and again."""
    nbrs = [[1], [0, 2], [1]]
    occupancy = Occupancy(3)
    occupancy.add(0, [2])
    dist = [[2, 1, 0], [0, 1, 2]]
    path = occupancy.plan(nbrs, 0, 0, dist[1], 8, 100)
    assert path == [0]
    occupancy.add(1, [0, 1, 0])
    assert occupancy.replan(nbrs, dist, [1], [2, 0], [[0, 1, 0]], 8, 100) == [[0]]
