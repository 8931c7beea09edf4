"""A fleet problem: a 4-connected grid graph, and one start and one goal per robot.

Read from our courses (JSON or text map), MovingAI ``.map`` files, MovingAI ``.scen`` scenarios
and our robots files, every one through a bounded reader: a malformed file is one
:class:`~gridcourier.errors.FleetError` line naming it.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gridcourier.errors import CourseError, FleetError
from gridcourier.untrusted import load_json_file, read_bounded

MAX_MAP_BYTES = 16_000_000
MAX_SIDE = 2048
MAX_CELLS = 1_100_000
"""the most cells a map may have (MovingAI's largest MAPF map, orz900d, has 978,000): about 320 MB
of graph in Python"""
MAX_ROBOTS = 10_000
MAX_SCEN_BYTES = 32_000_000
MAX_ROBOTS_BYTES = 8_000_000
FREE_CHARS = frozenset(".G")
BLOCKED_CHARS = frozenset("@OTSW")

Cell = tuple[int, int]
STEP = 64
"""A move's cost in the units of :attr:`Graph.extra` (a clearance cost to a 64th of a move)."""


@dataclass(frozen=True, eq=False)
class Graph:
    """The free cells of a ``rows`` x ``cols`` grid as vertices ``0..V-1`` (row-major order)."""

    rows: int
    cols: int
    cells: list[Cell]
    """vertex -> (row, col)"""
    index: dict[Cell, int]
    """(row, col) -> vertex"""
    nbrs: list[list[int]]
    """vertex -> the free vertices one step up, left, right or down"""
    name: str = ""
    extra: list[int] | None = None
    """vertex -> what a move into it costs beyond the move, in :data:`STEP` units (a floor plan's
    clearance, :mod:`gridcourier.rl.clearance`); None: every move costs the same"""

    @classmethod
    def from_free(cls, free: Sequence[Sequence[bool]], name: str = "",
                  costs: Sequence[Sequence[float]] | None = None) -> Graph:
        rows = len(free)
        cols = len(free[0]) if rows else 0
        if rows * cols > MAX_CELLS:
            raise FleetError(f"{name or 'the map'} is {rows}x{cols} cells; the most is {MAX_CELLS:,}")
        cells = [(r, c) for r in range(rows) for c in range(cols) if free[r][c]]
        index = {cell: v for v, cell in enumerate(cells)}
        nbrs = []
        for r, c in cells:
            around = ((r - 1, c), (r, c - 1), (r, c + 1), (r + 1, c))
            nbrs.append([index[n] for n in around if n in index])
        extra = None if costs is None else [round(STEP * float(costs[r][c])) for r, c in cells]
        if extra is not None and not any(extra):
            extra = None
        return cls(rows=rows, cols=cols, cells=cells, index=index, nbrs=nbrs, name=name, extra=extra)

    @property
    def size(self) -> int:
        return len(self.cells)

    def vertex(self, cell: Cell, what: str) -> int:
        """The vertex of ``cell``; FleetError naming ``what`` if it is off the map or blocked."""
        r, c = cell
        if not (0 <= r < self.rows and 0 <= c < self.cols):
            raise FleetError(f"{what} {[r, c]} is off the {self.rows}x{self.cols} map")
        v = self.index.get(cell)
        if v is None:
            raise FleetError(f"{what} {[r, c]} is on an obstacle")
        return v

    def components(self) -> list[int]:
        """The connected component of each vertex (labels 0, 1, ...)."""
        label = [-1] * self.size
        count = 0
        for s in range(self.size):
            if label[s] >= 0:
                continue
            label[s] = count
            queue = [s]
            for u in queue:
                for w in self.nbrs[u]:
                    if label[w] < 0:
                        label[w] = count
                        queue.append(w)
            count += 1
        return label


@dataclass(frozen=True, eq=False)
class Instance:
    """Robots ``ids`` on ``graph``: robot ``i`` from vertex ``starts[i]`` to ``goals[i]``."""

    graph: Graph
    starts: list[int]
    goals: list[int]
    ids: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not self.ids:
            self.ids.extend(str(i) for i in range(len(self.starts)))

    @property
    def agents(self) -> int:
        return len(self.starts)

    @classmethod
    def build(cls, graph: Graph, robots: Sequence[tuple[str, Cell, Cell]]) -> Instance:
        """Check ``robots`` (id, start, goal) against ``graph``: on the map, free, no two on one
        start or one goal, ids unique."""
        if not robots:
            raise FleetError("there are no robots to plan")
        if len(robots) > MAX_ROBOTS:
            raise FleetError(f"{len(robots)} robots; the most is {MAX_ROBOTS}")
        starts, goals, ids = [], [], []
        seen_start: dict[int, str] = {}
        seen_goal: dict[int, str] = {}
        seen_id: set[str] = set()
        for rid, start, goal in robots:
            if rid in seen_id:
                raise FleetError(f"two robots are called {rid!r}")
            seen_id.add(rid)
            s = graph.vertex(start, f"robot {rid!r}'s start")
            g = graph.vertex(goal, f"robot {rid!r}'s goal")
            if s in seen_start:
                raise FleetError(f"robots {seen_start[s]!r} and {rid!r} start on one cell {list(start)}")
            if g in seen_goal:
                raise FleetError(f"robots {seen_goal[g]!r} and {rid!r} have one goal {list(goal)}")
            seen_start[s], seen_goal[g] = rid, rid
            starts.append(s)
            goals.append(g)
            ids.append(rid)
        return cls(graph=graph, starts=starts, goals=goals, ids=ids)

    def unreachable(self) -> str | None:
        """Why the instance cannot be solved by any plan, if a robot's goal is not connected to its
        start; None otherwise."""
        label = self.graph.components()
        for i, (s, g) in enumerate(zip(self.starts, self.goals, strict=True)):
            if label[s] != label[g]:
                return (f"robot {self.ids[i]!r} cannot reach its goal {list(self.graph.cells[g])} "
                        f"from {list(self.graph.cells[s])}: no path on the map")
        return None


# -- readers --------------------------------------------------------------------------------------

def _text(path: str | Path, what: str, max_bytes: int) -> str:
    raw = read_bounded(path, what, max_bytes, FleetError)
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise FleetError(f"{what} {str(path)!r} is not UTF-8 text (byte {exc.start})") from None


def parse_movingai_map(text: str, name: str = "map") -> Graph:
    """A MovingAI ``.map``: ``type octile``, ``height H``, ``width W``, ``map``, then H rows."""
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    header: dict[str, str] = {}
    at = 0
    while at < len(lines) and lines[at].strip() != "map":
        line = lines[at].strip()
        at += 1
        if not line:
            continue
        key, _, value = line.partition(" ")
        if key not in ("type", "height", "width") or key in header:
            raise FleetError(f"{name}: line {at} {line[:40]!r} is not a MovingAI map header line")
        header[key] = value.strip()
        if len(header) > 3:
            break
    if at >= len(lines):
        raise FleetError(f"{name}: no 'map' line: not a MovingAI map")
    for key in ("type", "height", "width"):
        if key not in header:
            raise FleetError(f"{name}: the header has no {key!r} line")
    if header["type"] != "octile":
        raise FleetError(f"{name}: map type {header['type'][:20]!r}; only 'octile' grids are read")
    height, width = (_side(header[k], k, name) for k in ("height", "width"))
    if height * width > MAX_CELLS:
        raise FleetError(f"{name} is {height}x{width} cells; the most is {MAX_CELLS:,}")
    body = lines[at + 1:at + 1 + height]
    if len(body) < height:
        raise FleetError(f"{name}: the header says {height} rows; the file has {len(body)}")
    free: list[list[bool]] = []
    for r, row in enumerate(body):
        row = row.rstrip()
        if len(row) != width:
            raise FleetError(f"{name}: row {r} has {len(row)} cells; the header says {width}")
        bad = set(row) - FREE_CHARS - BLOCKED_CHARS
        if bad:
            raise FleetError(f"{name}: row {r} has {sorted(bad)[0]!r}, which is no MovingAI terrain")
        free.append([ch in FREE_CHARS for ch in row])
    if any(line.strip() for line in lines[at + 1 + height:]):
        raise FleetError(f"{name}: text after the {height} rows the header gives")
    return Graph.from_free(free, name)


def _side(value: str, key: str, name: str) -> int:
    if not re.fullmatch(r"[0-9]{1,6}", value):
        raise FleetError(f"{name}: {key} {value[:20]!r} is not a whole number")
    side = int(value)
    if not 1 <= side <= MAX_SIDE:
        raise FleetError(f"{name}: {key} {side} is out of range (1 to {MAX_SIDE})")
    return side


def read_map(path: str | Path) -> Graph:
    """A MovingAI map or one of our courses (JSON or text map), told apart by content."""
    p = Path(path)
    text = _text(p, "map", MAX_MAP_BYTES)
    stripped = text.lstrip()
    if stripped.startswith("type "):
        return parse_movingai_map(text, p.name)
    if stripped.startswith("{"):
        from gridcourier.grid import Course
        from gridcourier.untrusted import load_json

        try:
            course = Course.from_dict(load_json(text, "course", max_bytes=MAX_MAP_BYTES, max_depth=4,
                                                error=CourseError))
        except CourseError as exc:
            raise FleetError(f"{p.name}: {exc}") from None
        from gridcourier.rl.clearance import cell_costs

        costs = cell_costs(course)
        return Graph.from_free([[(r, c) not in course.obstacles for c in range(course.cols)]
                                for r in range(course.rows)], p.name,
                               None if costs is None else costs.tolist())
    return parse_text_map(text, p.name)


def parse_text_map(text: str, name: str = "map") -> Graph:
    """Our text map: '#' a wall; '.', and the 'S' and 'D' a course may have, free."""
    rows = [line.strip() for line in text.splitlines() if line.strip() and not line.lstrip().startswith(";")]
    if not rows:
        raise FleetError(f"{name} is empty: neither a course nor a MovingAI map")
    width = len(rows[0])
    if len(rows) > MAX_SIDE or width > MAX_SIDE:
        raise FleetError(f"{name} is {len(rows)}x{width}; the most is {MAX_SIDE} a side")
    for r, row in enumerate(rows):
        if len(row) != width:
            raise FleetError(f"{name}: row {r} has {len(row)} cells, row 0 has {width}")
        bad = set(row) - set(".#SsDd")
        if bad:
            raise FleetError(f"{name}: row {r} has {sorted(bad)[0]!r}: neither a course nor a MovingAI map")
    return Graph.from_free([[ch != "#" for ch in row] for row in rows], name)


def _whole(value: str, what: str) -> int:
    if not re.fullmatch(r"-?[0-9]{1,7}", value.strip()):
        raise FleetError(f"{what} {value[:20]!r} is not a whole number")
    return int(value)


def read_scen(path: str | Path, graph: Graph, agents: int) -> list[tuple[str, Cell, Cell]]:
    """The first ``agents`` robots of a MovingAI ``.scen`` (x is the column, y the row)."""
    p = Path(path)
    if agents < 1:
        raise FleetError(f"--agents must be at least 1, got {agents}")
    lines = [line for line in _text(p, "scenario", MAX_SCEN_BYTES).splitlines() if line.strip()]
    if not lines or not re.fullmatch(r"version\s+1(\.0)?", lines[0].strip()):
        raise FleetError(f"{p.name}: the first line is not 'version 1': not a MovingAI scenario")
    entries = lines[1:]
    if agents > len(entries):
        raise FleetError(f"{p.name} has {len(entries)} robots; --agents asked for {agents}")
    robots = []
    for n, line in enumerate(entries[:agents], start=2):
        fields = line.split("\t")
        if len(fields) != 9:
            fields = line.split()
        if len(fields) != 9:
            raise FleetError(f"{p.name}: line {n} has {len(fields)} fields; a scenario line has 9")
        where = f"{p.name}: line {n}:"
        width, height = _whole(fields[2], f"{where} width"), _whole(fields[3], f"{where} height")
        if (height, width) != (graph.rows, graph.cols):
            raise FleetError(f"{where} the scenario is for a {width}x{height} map; the map is "
                             f"{graph.cols}x{graph.rows}")
        sx, sy, gx, gy = (_whole(f, f"{where} coordinate") for f in fields[4:8])
        robots.append((str(n - 2), (sy, sx), (gy, gx)))
    return robots


def read_robots(path: str | Path) -> list[tuple[str, Cell, Cell]]:
    """A robots file: ``[{"id": ..., "start": [row, col], "goal": [row, col]}, ...]``."""
    p = Path(path)
    doc: Any = load_json_file(p, "robots", max_bytes=MAX_ROBOTS_BYTES, error=FleetError)
    if not isinstance(doc, list):
        raise FleetError(f"{p.name}: a robots file is a JSON list of robots")
    if len(doc) > MAX_ROBOTS:
        raise FleetError(f"{p.name}: {len(doc)} robots; the most is {MAX_ROBOTS}")
    robots = []
    for n, item in enumerate(doc):
        if not isinstance(item, dict) or set(item) - {"id"} != {"start", "goal"}:
            raise FleetError(f"{p.name}: robot {n} must be an object with 'start', 'goal' and an "
                             "optional 'id', nothing else")
        rid = item.get("id", str(n))
        if isinstance(rid, bool) or not isinstance(rid, (str, int)) or not str(rid) or len(str(rid)) > 64:
            raise FleetError(f"{p.name}: robot {n}'s id must be a string or number of 1-64 characters")
        robots.append((str(rid), _cell(item["start"], f"{p.name}: robot {n}'s start"),
                       _cell(item["goal"], f"{p.name}: robot {n}'s goal")))
    return robots


def _cell(value: Any, what: str) -> Cell:
    if (not isinstance(value, list) or len(value) != 2
            or not all(isinstance(x, int) and not isinstance(x, bool) for x in value)
            or not all(abs(x) <= 10 * MAX_SIDE for x in value)):
        raise FleetError(f"{what} must be [row, col], two whole numbers")
    return (value[0], value[1])


def random_robots(graph: Graph, agents: int, seed: int) -> list[tuple[str, Cell, Cell]]:
    """``agents`` robots with starts and goals drawn at random (all distinct) in the map's largest
    connected region, as MovingAI's random scenarios are made."""
    import random

    label = graph.components()
    counts: dict[int, int] = {}
    for x in label:
        counts[x] = counts.get(x, 0) + 1
    biggest = max(counts, key=counts.__getitem__)
    region = [v for v in range(graph.size) if label[v] == biggest]
    if agents > len(region):
        raise FleetError(f"{agents} robots do not fit the {len(region)} cells of the map's largest region")
    rng = random.Random(seed)
    starts, goals = rng.sample(region, agents), rng.sample(region, agents)
    pairs = zip(starts, goals, strict=True)
    return [(str(i), graph.cells[s], graph.cells[g]) for i, (s, g) in enumerate(pairs)]


def scen_text(graph: Graph, robots: Sequence[tuple[str, Cell, Cell]], map_name: str) -> str:
    """``robots`` as a MovingAI ``.scen`` (its last column: the 4-connected shortest length)."""
    from gridcourier.fleet.distance import distances_to

    lines = ["version 1"]
    for n, (_, start, goal) in enumerate(robots):
        length = distances_to(graph, graph.index[goal])[graph.index[start]]
        lines.append(f"{n // 10}\t{map_name}\t{graph.cols}\t{graph.rows}\t{start[1]}\t{start[0]}\t"
                     f"{goal[1]}\t{goal[0]}\t{length}")
    return "\n".join(lines) + "\n"


MAX_PATHS_BYTES = 64_000_000


def read_paths(path: str | Path, graph: Graph) -> dict[str, Any]:
    """A PATHS.json written by ``gridcourier fleet solve``, checked against ``graph``: each path a
    list of free cells on the map, one step (or a wait) at a time."""
    p = Path(path)
    doc: Any = load_json_file(p, "paths", max_bytes=MAX_PATHS_BYTES, max_depth=6, error=FleetError)
    if not isinstance(doc, dict) or not isinstance(doc.get("paths"), list):
        raise FleetError(f"{p.name}: not a fleet solution: no 'paths' list")
    paths: list[list[Cell]] = []
    for n, cells in enumerate(doc["paths"]):
        if not isinstance(cells, list) or not cells:
            raise FleetError(f"{p.name}: path {n} is not a list of [row, col]")
        steps = [_cell(c, f"{p.name}: path {n}, step {t},") for t, c in enumerate(cells)]
        for t, cell in enumerate(steps):
            graph.vertex(cell, f"{p.name}: path {n}, step {t}:")
            if t and abs(cell[0] - steps[t - 1][0]) + abs(cell[1] - steps[t - 1][1]) > 1:
                raise FleetError(f"{p.name}: path {n} jumps from {list(steps[t - 1])} to {list(cell)} "
                                 f"at step {t}")
        paths.append(steps)
    ids = doc.get("ids")
    if not (isinstance(ids, list) and len(ids) == len(paths) and all(isinstance(i, str) for i in ids)):
        ids = [str(i) for i in range(len(paths))]
    kinds = {"solved": bool, "sum_of_costs": int, "makespan": int, "lower_bound": int, "solver": str}
    summary = {k: doc[k] for k, kind in kinds.items()
               if isinstance(doc.get(k), kind) and (kind is bool or not isinstance(doc[k], bool))}
    return {"paths": paths, "ids": ids, **summary}
