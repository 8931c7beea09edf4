"""An independent check of fleet solutions: it reads the files itself and shares no code with the
planner (``gridcourier.fleet``), so a bug there cannot hide here.

``check(map_text, robots, doc, rotations)`` returns a list of problems (empty when the solution is
valid): paths from each start to each goal over free 4-connected cells, one cell a step, no two
robots on a cell at once (a robot that has arrived stays on its goal), no swaps, with
``rotations=False`` no cycle of robots moving into each other's cells, and the reported sum of
costs, makespan and lower bound right.
"""

from __future__ import annotations

from collections import deque
from typing import Any

Cell = tuple[int, int]


def free_cells(map_text: str) -> set[Cell]:
    """The free cells of a MovingAI map or of one of our text maps ('#' a wall)."""
    lines = map_text.splitlines()
    if lines and lines[0].startswith("type"):
        height = int(lines[1].split()[1])
        rows = lines[4:4 + height]
        return {(r, c) for r, row in enumerate(rows) for c, ch in enumerate(row) if ch in ".G"}
    return {(r, c) for r, row in enumerate(lines) for c, ch in enumerate(row) if ch != "#"}


def bfs_length(free: set[Cell], start: Cell, goal: Cell) -> int | None:
    seen = {start: 0}
    queue = deque([start])
    while queue:
        cell = queue.popleft()
        if cell == goal:
            return seen[cell]
        r, c = cell
        for nxt in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
            if nxt in free and nxt not in seen:
                seen[nxt] = seen[cell] + 1
                queue.append(nxt)
    return None


def check(free: set[Cell], robots: list[tuple[Cell, Cell]], doc: dict[str, Any], *,
          rotations: bool = True) -> list[str]:
    problems: list[str] = []
    paths = [[(int(r), int(c)) for r, c in p] for p in doc["paths"]]
    if len(paths) != len(robots):
        return [f"{len(paths)} paths for {len(robots)} robots"]
    for i, (path, (start, goal)) in enumerate(zip(paths, robots, strict=True)):
        if not path or path[0] != start:
            problems.append(f"robot {i} does not begin at its start {start}")
        if not path or path[-1] != goal:
            problems.append(f"robot {i} does not end at its goal {goal}")
        for t, cell in enumerate(path):
            if cell not in free:
                problems.append(f"robot {i} is on a blocked cell {cell} at {t}")
        for t in range(len(path) - 1):
            (r1, c1), (r2, c2) = path[t], path[t + 1]
            if abs(r1 - r2) + abs(c1 - c2) > 1:
                problems.append(f"robot {i} jumps from {path[t]} to {path[t + 1]} at {t}")
    if problems:
        return problems
    span = max(len(p) for p in paths)

    def at(i: int, t: int) -> Cell:
        return paths[i][min(t, len(paths[i]) - 1)]

    for t in range(span + 1):
        seen: dict[Cell, int] = {}
        for i in range(len(paths)):
            cell = at(i, t)
            if cell in seen:
                problems.append(f"robots {seen[cell]} and {i} are both on {cell} at {t}")
            seen[cell] = i
        if t == span:
            break
        nxt = {i: at(i, t + 1) for i in range(len(paths))}
        for i in range(len(paths)):
            j = seen.get(nxt[i])
            if j is not None and j != i and nxt[j] == at(i, t) and nxt[i] != at(i, t):
                problems.append(f"robots {i} and {j} swap between {t} and {t + 1}")
        if not rotations:
            for s in range(len(paths)):
                walk, i = [], s
                while at(i, t) != nxt[i] and i not in walk:
                    walk.append(i)
                    k = seen.get(nxt[i])
                    if k is None:
                        break
                    i = k
                else:
                    if i in walk and len(walk) - walk.index(i) >= 3 and i == s:
                        problems.append(f"robots {walk} rotate between {t} and {t + 1}")
        if len(problems) > 20:
            return problems
    costs = []
    for path, (_, goal) in zip(paths, robots, strict=True):
        end = len(path) - 1
        while end > 0 and path[end - 1] == goal:
            end -= 1
        costs.append(end)
    if doc["sum_of_costs"] != sum(costs):
        problems.append(f"sum_of_costs {doc['sum_of_costs']}, the paths say {sum(costs)}")
    if doc["makespan"] != max(costs):
        problems.append(f"makespan {doc['makespan']}, the paths say {max(costs)}")
    lengths = [bfs_length(free, s, g) for s, g in robots]
    shortest = sum(x or 0 for x in lengths)
    if doc["lower_bound"] != shortest:
        problems.append(f"lower_bound {doc['lower_bound']}, shortest paths say {shortest}")
    return problems
