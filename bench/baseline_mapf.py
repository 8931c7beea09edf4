"""The baseline fleet planner most projects use: prioritized planning with space-time A*.

Written apart from ``gridcourier.fleet`` (it shares none of its code): robots planned one at a time
in the scenario's order, each with A* over (cell, time) around a reservation table of the robots
before it (cells, swaps, and each earlier robot's goal from its arrival on); a robot may stop on
its goal only once no earlier robot passes it later. When a robot finds no path the whole plan
starts again in a random order, until the time limit.

Run: python bench/baseline_mapf.py (used by bench_fleet.py)
"""

from __future__ import annotations

import heapq
import random
import time
from collections import deque

Cell = tuple[int, int]


def bfs(free: set[Cell], goal: Cell) -> dict[Cell, int]:
    dist = {goal: 0}
    queue = deque([goal])
    while queue:
        r, c = queue.popleft()
        for nxt in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
            if nxt in free and nxt not in dist:
                dist[nxt] = dist[(r, c)] + 1
                queue.append(nxt)
    return dist


def space_time_astar(free: set[Cell], start: Cell, goal: Cell, h: dict[Cell, int],
                     taken: dict[tuple[Cell, int], int], parked: dict[Cell, int], last_seen: dict[Cell, int],
                     horizon: int, deadline: float) -> list[Cell] | None:
    earliest_stop = last_seen.get(goal, -1) + 1
    expanded = 0
    heap = [(h[start], 0, start)]
    came: dict[tuple[Cell, int], tuple[Cell, int] | None] = {(start, 0): None}
    while heap:
        _, t, cell = heapq.heappop(heap)
        if cell == goal and t >= earliest_stop:
            path = []
            key: tuple[Cell, int] | None = (cell, t)
            while key is not None:
                path.append(key[0])
                key = came[key]
            return path[::-1]
        expanded += 1
        if expanded % 1000 == 0 and time.perf_counter() > deadline:
            return None
        if t >= horizon:
            continue
        r, c = cell
        for nxt in ((r, c), (r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
            if nxt not in free or nxt not in h or (nxt, t + 1) in came:
                continue
            if (nxt, t + 1) in taken or parked.get(nxt, 1 << 30) <= t + 1:
                continue
            other = taken.get((nxt, t))
            if other is not None and taken.get((cell, t + 1)) == other:
                continue
            came[(nxt, t + 1)] = (cell, t)
            heapq.heappush(heap, (t + 1 + h[nxt], t + 1, nxt))
    return None


def prioritized(free: set[Cell], robots: list[tuple[Cell, Cell]], time_limit: float,
                seed: int = 0) -> list[list[Cell]] | None:
    """Paths for ``robots`` (start, goal), or None within ``time_limit`` seconds."""
    deadline = time.perf_counter() + time_limit
    rng = random.Random(seed)
    tables = [bfs(free, g) for _, g in robots]
    order = list(range(len(robots)))
    horizon = len(free) + max(tables[i][s] for i, (s, _) in enumerate(robots))
    while time.perf_counter() < deadline:
        taken: dict[tuple[Cell, int], int] = {}
        parked: dict[Cell, int] = {}
        last_seen: dict[Cell, int] = {}
        paths: list[list[Cell] | None] = [None] * len(robots)
        for i in order:
            if time.perf_counter() > deadline:
                return None
            start, goal = robots[i]
            path = space_time_astar(free, start, goal, tables[i], taken, parked, last_seen, horizon, deadline)
            if path is None:
                break
            for t, cell in enumerate(path):
                taken[(cell, t)] = i
                last_seen[cell] = max(last_seen.get(cell, -1), t)
            parked[goal] = len(path) - 1
            paths[i] = path
        else:
            return [p for p in paths if p is not None]
        rng.shuffle(order)
    return None
