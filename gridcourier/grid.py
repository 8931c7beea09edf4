"""Grid geometry shared by the planner and the robot: directions, cells and the course (stdlib only).

Cells are ``(row, col)`` with row 0 at the top. The four directions keep the paper's codes::

             UP (1)
               ^
    LEFT (0) <   > RIGHT (2)
               v
            DOWN (3)

This module checks a course's *structure* (sizes, bounds, obstacles under the endpoints). Whether
the destination can be reached is a search problem and lives in :mod:`rl.course`.
"""

from __future__ import annotations

import enum
import functools
import hashlib
import itertools
import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from gridcourier.errors import CourseError
from gridcourier.places import MAX_PLACES, MapFrame, check_place_name, read_places
from gridcourier.untrusted import first_repeated

Cell = tuple[int, int]

#: Largest number of rows or columns a course may have.
MAX_SIDE = 1024

#: Largest course file read, in bytes (a 1024x1024 JSON course listing every cell is under this).
MAX_COURSE_BYTES = 16_000_000


class Direction(enum.IntEnum):
    """A move on the grid, numbered as in the paper's direction array."""

    LEFT = 0
    UP = 1
    RIGHT = 2
    DOWN = 3

    @property
    def delta(self) -> Cell:
        """The ``(drow, dcol)`` this direction moves by."""
        return _DELTAS[self]

    @classmethod
    def parse(cls, value: object) -> Direction:
        """Read a direction from its code (``2``, ``"2"``) or name (``"right"``)."""
        if isinstance(value, bool):
            raise ValueError(f"direction must be 0-3 or a name, got {value!r:.60}")
        if isinstance(value, int):
            if 0 <= value <= 3:
                return cls(value)
        elif isinstance(value, str):
            text = value.strip()
            if text in ("0", "1", "2", "3"):
                return cls(int(text))
            try:
                return cls[text.upper()]
            except KeyError:
                pass
        raise ValueError(f"direction must be 0-3 or left/up/right/down, got {value!r:.60}")


_DELTAS: dict[int, Cell] = {0: (0, -1), 1: (-1, 0), 2: (0, 1), 3: (1, 0)}


def step(cell: Cell, direction: int) -> Cell:
    """The cell one move from ``cell`` in ``direction`` (no bounds check)."""
    dr, dc = _DELTAS[direction]
    return (cell[0] + dr, cell[1] + dc)


def direction_between(a: Cell, b: Cell) -> Direction:
    """The direction that moves from ``a`` to the adjacent cell ``b``."""
    delta = (b[0] - a[0], b[1] - a[1])
    for code, d in _DELTAS.items():
        if d == delta:
            return Direction(code)
    raise ValueError(f"cells {list(a)} and {list(b)} are not neighbours")


def cells_to_directions(cells: Sequence[Cell]) -> list[Direction]:
    """The direction array that walks the path ``cells`` (one fewer entry than cells)."""
    return [direction_between(a, b) for a, b in itertools.pairwise(cells)]


def directions_to_cells(start: Cell, directions: Iterable[int]) -> list[Cell]:
    """The cells visited walking ``directions`` from ``start``, ``start`` included."""
    cells = [start]
    for d in directions:
        cells.append(step(cells[-1], d))
    return cells


def _side(value: object, name: str) -> int:
    if not isinstance(value, int) or isinstance(value, bool):
        raise CourseError(f"{name} must be an integer, got {value!r:.40}")
    if not 1 <= value <= MAX_SIDE:
        raise CourseError(f"{name} must be between 1 and {MAX_SIDE}, got {value}")
    return value


def _cell(value: object, name: str) -> Cell:
    if (
        not isinstance(value, (list, tuple))
        or len(value) != 2
        or not all(isinstance(v, int) and not isinstance(v, bool) for v in value)
    ):
        raise CourseError(f"{name} must be a [row, col] pair of integers, got {value!r:.60}")
    return (int(value[0]), int(value[1]))


@dataclass(frozen=True, kw_only=True)
class Course:
    """A rectangular course: its size, the source and destination cells and static obstacles."""

    rows: int
    """Number of rows, 1..MAX_SIDE; row 0 is the top."""
    cols: int
    """Number of columns, 1..MAX_SIDE; column 0 is the left."""
    source: Cell
    """Where the robot starts, ``(row, col)``."""
    destination: Cell
    """Where the robot must end, ``(row, col)``."""
    obstacles: frozenset[Cell] = field(default_factory=frozenset)
    """Cells the robot may not enter."""
    name: str | None = None
    """Optional human-readable name."""
    places: tuple[tuple[str, Cell], ...] = ()
    """Named free cells (``("kitchen", (3, 4))``), in the order they were given."""
    frame: MapFrame | None = None
    """Where the grid lies in a floor plan's frame (metres), for an imported course."""

    def __post_init__(self) -> None:
        for attr in ("rows", "cols"):
            value = getattr(self, attr)
            if not isinstance(value, int) or isinstance(value, bool):
                raise CourseError(f"{attr} must be an integer, got {value!r:.60}")
            if not 1 <= value <= MAX_SIDE:
                raise CourseError(f"{attr} must be between 1 and {MAX_SIDE}, got {value}")
        object.__setattr__(self, "source", _cell(self.source, "source"))
        object.__setattr__(self, "destination", _cell(self.destination, "destination"))
        obstacles = frozenset(_cell(c, "obstacle") for c in self.obstacles)
        object.__setattr__(self, "obstacles", obstacles)
        for label, cell in (("source", self.source), ("destination", self.destination)):
            if not self.in_bounds(cell):
                raise CourseError(f"{label} {list(cell)} is outside the {self.rows}x{self.cols} grid")
            if cell in obstacles:
                raise CourseError(f"{label} {list(cell)} is on an obstacle")
        for cell in sorted(obstacles):
            if not self.in_bounds(cell):
                raise CourseError(f"obstacle {list(cell)} is outside the {self.rows}x{self.cols} grid")
        if self.name is not None and (not isinstance(self.name, str) or len(self.name) > 200):
            raise CourseError(f"name must be a string of at most 200 characters, got {self.name!r:.60}")
        if self.frame is not None and not isinstance(self.frame, MapFrame):
            raise CourseError(f"frame must be a MapFrame, got {type(self.frame).__name__}")
        places = tuple((check_place_name(n), _cell(c, f"place {n!r}")) for n, c in self.places)
        if len(places) > MAX_PLACES:
            raise CourseError(f"{len(places)} places; the most is {MAX_PLACES}")
        seen: set[str] = set()
        for place, cell in places:
            if place in seen:
                raise CourseError(f"place {place!r} is named twice")
            seen.add(place)
            if not self.in_bounds(cell) or cell in obstacles:
                raise CourseError(f"place {place!r} at {list(cell)} is not a free cell of the course")
        object.__setattr__(self, "places", places)

    def place_map(self) -> dict[str, Cell]:
        """The named places, name to cell."""
        return dict(self.places)

    def grid_only(self) -> Course:
        """This course without its places and map frame: what a robot needs to check a route."""
        if not self.places and self.frame is None:
            return self
        return self.with_changes(places=(), frame=None)

    @functools.cached_property
    def digest(self) -> str:
        """``sha256:<hex>`` of the floor (size and obstacles): equal exactly when the floors are."""
        floor = {"rows": self.rows, "cols": self.cols, "obstacles": sorted(self.obstacles)}
        text = json.dumps(floor, separators=(",", ":"))
        return "sha256:" + hashlib.sha256(text.encode("ascii")).hexdigest()[:32]

    def in_bounds(self, cell: Cell) -> bool:
        """Whether ``cell`` lies on the grid."""
        return 0 <= cell[0] < self.rows and 0 <= cell[1] < self.cols

    def is_free(self, cell: Cell) -> bool:
        """Whether the robot may stand on ``cell``."""
        return self.in_bounds(cell) and cell not in self.obstacles

    def walk_error(self, start: Cell, directions: Sequence[int]) -> str | None:
        """Describe the first move from ``start`` that leaves the grid or hits an obstacle, else None."""
        if not self.is_free(start):
            return f"start {list(start)} is not a free cell of the course"
        cell = start
        for i, d in enumerate(directions):
            nxt = step(cell, d)
            if not self.in_bounds(nxt):
                return f"move {i} ({Direction(d).name}) from {list(cell)} leaves the grid"
            if nxt in self.obstacles:
                return f"move {i} ({Direction(d).name}) from {list(cell)} enters obstacle {list(nxt)}"
            cell = nxt
        return None

    def with_changes(self, **changes: Any) -> Course:
        """A copy of this course with some fields replaced (validated again)."""
        data: dict[str, Any] = {
            "rows": self.rows,
            "cols": self.cols,
            "source": self.source,
            "destination": self.destination,
            "obstacles": self.obstacles,
            "name": self.name,
            "places": self.places,
            "frame": self.frame,
        }
        data.update(changes)
        return Course(**data)

    def to_dict(self) -> dict[str, Any]:
        """The course in its JSON form (obstacles sorted, so equal courses serialise equally)."""
        data: dict[str, Any] = {
            "rows": self.rows,
            "cols": self.cols,
            "source": list(self.source),
            "destination": list(self.destination),
            "obstacles": [list(c) for c in sorted(self.obstacles)],
        }
        if self.name is not None:
            data["name"] = self.name
        if self.places:
            data["places"] = {name: list(cell) for name, cell in self.places}
        if self.frame is not None:
            data["map"] = self.frame.to_dict()
        return data

    @classmethod
    def from_dict(cls, data: object) -> Course:
        """Build a course from its JSON form, naming the field at fault on any problem."""
        if not isinstance(data, Mapping):
            raise CourseError(f"a course must be a JSON object, got {type(data).__name__}")
        missing = [k for k in ("rows", "cols", "source", "destination") if k not in data]
        if missing:
            raise CourseError(f"course is missing field {missing[0]!r:.60}")
        unknown = sorted(set(data) - {"rows", "cols", "source", "destination", "obstacles", "name", "places",
                                      "map"})
        if unknown:
            raise CourseError(f"course has unknown field {unknown[0]!r:.60}")
        rows, cols = _side(data["rows"], "rows"), _side(data["cols"], "cols")
        obstacles = data.get("obstacles", [])
        if not isinstance(obstacles, list):
            raise CourseError(f"obstacles must be a list of [row, col] pairs, got {type(obstacles).__name__}")
        # cheap before expensive: a list longer than the grid is padding, refused before it is read
        if len(obstacles) > rows * cols:
            raise CourseError(f"{len(obstacles)} obstacles listed for a {rows}x{cols} grid of "
                              f"{rows * cols} cells")
        cells = [_cell(c, "obstacle") for c in obstacles]
        unique = frozenset(cells)
        if len(unique) != len(cells):
            raise CourseError(f"obstacle {list(first_repeated(cells) or ())} is listed twice")
        frame = MapFrame.from_dict(data["map"]) if data.get("map") is not None else None
        course = cls(rows=rows, cols=cols, source=data["source"], destination=data["destination"],
                     obstacles=unique, name=data.get("name"), frame=frame)
        if data.get("places"):
            # a course file lists its places by cell; metres were turned into cells at import
            places = data["places"]
            if not isinstance(places, Mapping) or not all(
                    isinstance(v, list) for v in places.values()):
                raise CourseError("course places must be an object of name: [row, col]")
            course = course.with_changes(places=read_places(places, course, None))
        return course
