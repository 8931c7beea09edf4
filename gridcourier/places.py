"""Where a course lies in a building and what its cells are called (stdlib only).

A course imported from a floor plan keeps the plan's frame, so cells map back to metres::

      y (m)                                 row 0 (top)
      ^     +---+---+---+---+               ...
      |     |   |   |   |   |
      |     +---+---+---+---+               row rows-1
      |     |   |   |   |   |
      |     o---+---+---+---+-----> x (m)
      |     origin: the grid's lower-left corner (x, y, yaw) in the map's frame
      +-- map frame

The origin is ROS map_server's: the pose of the lower-left corner of the map, yaw counter-clockwise.
Named places are cells with a name (``kitchen``, ``lab 2``); wherever a cell is asked for, a place
name or ``ROW,COL`` is accepted (:func:`resolve_where`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

from gridcourier.errors import CourseError

#: A ``(row, col)`` cell (:data:`gridcourier.grid.Cell`; spelt out here: the course model imports
#: this module, never the other way round).
Cell = tuple[int, int]


class Course(Protocol):
    """What places need of a course (:class:`gridcourier.grid.Course` has it)."""

    @property
    def rows(self) -> int:
        """Rows of the grid."""
        ...

    @property
    def cols(self) -> int:
        """Columns of the grid."""
        ...

    @property
    def obstacles(self) -> frozenset[Cell]:
        """The blocked cells."""
        ...

    def in_bounds(self, cell: Cell) -> bool:
        """Whether ``cell`` lies on the grid."""
        ...

    def place_map(self) -> dict[str, Cell]:
        """Place name -> cell."""
        ...

#: Most named places one course may have.
MAX_PLACES = 1000

#: Longest place name, in characters.
MAX_PLACE_NAME = 40


def check_place_name(name: object) -> str:
    """``name`` if it can name a place: 1-40 printable characters, no comma, no edge spaces."""
    if (not isinstance(name, str) or not 1 <= len(name) <= MAX_PLACE_NAME or not name.isprintable()
            or "," in name or name != name.strip() or _is_integer(name)):
        raise CourseError(f"a place name must be 1-{MAX_PLACE_NAME} printable characters, not a number, "
                          f"without a comma or spaces at the ends, got {name!r:.60}")
    return name


def _is_integer(text: str) -> bool:
    try:
        int(text.strip())
    except ValueError:
        return False
    return True


def split_stops(text: str) -> list[str]:
    """``"kitchen,3,4,lab 2"`` as ``["kitchen", "3,4", "lab 2"]``: two numbers in a row are a cell."""
    tokens = [t.strip() for t in text.split(",")]
    out: list[str] = []
    i = 0
    while i < len(tokens):
        token = tokens[i]
        if not token:
            raise CourseError(f"stops {text!r:.80} has an empty entry")
        if _is_integer(token):
            if i + 1 >= len(tokens) or not _is_integer(tokens[i + 1]):
                raise CourseError(f"stops {text!r:.80}: {token} is half a cell; write ROW,COL")
            out.append(f"{int(token)},{int(tokens[i + 1])}")
            i += 2
        else:
            out.append(token)
            i += 1
    return out


def _number(value: object, name: str, low: float, high: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or not low <= value <= high:
        raise CourseError(f"{name} must be a number from {low:g} to {high:g}, got {value!r:.40}")
    return float(value)


@dataclass(frozen=True, kw_only=True)
class MapFrame:
    """How a course's cells lie in the map's frame (metres)."""

    cell_m: float
    """Side of one cell, metres."""
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """``(x, y, yaw)`` of the grid's lower-left corner in the map's frame: metres, radians."""
    image: str | None = None
    """The floor-plan image the course was made from, relative to the course file (for pictures)."""
    resolution_m: float | None = None
    """Side of one pixel of that image, metres."""
    clearance_m: float | None = None
    """How far routes keep from obstacles where there is room (each move into a cell nearer an
    obstacle than this costs more, as Nav2's inflation cost falls off with distance); None or 0:
    routes are the shortest, whatever they pass."""

    def __post_init__(self) -> None:
        _number(self.cell_m, "map cell_m", 1e-3, 100.0)
        if self.clearance_m is not None:
            object.__setattr__(self, "clearance_m", _number(self.clearance_m, "map clearance_m", 0.0, 10.0))
        if not isinstance(self.origin, (tuple, list)) or len(self.origin) != 3:
            raise CourseError(f"map origin must be [x, y, yaw], got {self.origin!r:.60}")
        origin = tuple(_number(v, "map origin", -1e6, 1e6) for v in self.origin)
        object.__setattr__(self, "origin", origin)
        if self.resolution_m is not None:
            _number(self.resolution_m, "map resolution_m", 1e-4, 100.0)
        if self.image is not None and (not isinstance(self.image, str) or not 1 <= len(self.image) <= 500
                                       or not self.image.isprintable()):
            raise CourseError(f"map image must be a file name, got {self.image!r:.60}")

    def centre_of(self, cell: Cell, rows: int) -> tuple[float, float]:
        """The map-frame ``(x, y)`` of the centre of ``cell`` on a grid of ``rows`` rows."""
        return self.point_of(cell[1] + 0.5, cell[0] + 0.5, rows)

    def point_of(self, col: float, row: float, rows: int) -> tuple[float, float]:
        """The map-frame ``(x, y)`` of a point ``col`` cells right of the grid's left edge and
        ``row`` cells below its top edge (a robot's pose; a cell's centre is at ``+ 0.5``)."""
        lx, ly = col * self.cell_m, (rows - row) * self.cell_m
        x0, y0, yaw = self.origin
        return (x0 + lx * math.cos(yaw) - ly * math.sin(yaw), y0 + lx * math.sin(yaw) + ly * math.cos(yaw))

    def cell_at(self, x: float, y: float, rows: int) -> Cell:
        """The cell (perhaps off the grid) that holds the map-frame point ``(x, y)``."""
        x0, y0, yaw = self.origin
        dx, dy = x - x0, y - y0
        lx, ly = dx * math.cos(yaw) + dy * math.sin(yaw), -dx * math.sin(yaw) + dy * math.cos(yaw)
        return (rows - 1 - math.floor(ly / self.cell_m), math.floor(lx / self.cell_m))

    def to_dict(self) -> dict[str, Any]:
        """As the course file's ``map`` object."""
        data: dict[str, Any] = {"cell_m": self.cell_m, "origin": list(self.origin)}
        if self.image is not None:
            data["image"] = self.image
        if self.resolution_m is not None:
            data["resolution_m"] = self.resolution_m
        if self.clearance_m:
            data["clearance_m"] = self.clearance_m
        return data

    @classmethod
    def from_dict(cls, data: object) -> MapFrame:
        """Read the course file's ``map`` object, naming the field at fault."""
        if not isinstance(data, Mapping):
            raise CourseError(f"course map must be an object, got {type(data).__name__}")
        unknown = sorted(set(data) - {"cell_m", "origin", "image", "resolution_m", "clearance_m"})
        if unknown:
            raise CourseError(f"course map has unknown field {unknown[0]!r:.60}")
        if "cell_m" not in data:
            raise CourseError("course map is missing field 'cell_m'")
        return cls(cell_m=data["cell_m"], origin=data.get("origin", (0.0, 0.0, 0.0)),
                   image=data.get("image"), resolution_m=data.get("resolution_m"),
                   clearance_m=data.get("clearance_m"))


def parse_cell_text(text: str) -> Cell | None:
    """``(row, col)`` from ``"ROW,COL"``; None when ``text`` is not of that form."""
    parts = text.split(",")
    if len(parts) != 2:
        return None
    try:
        row, col = int(parts[0].strip()), int(parts[1].strip())
    except ValueError:
        return None
    return (row, col)


def resolve_where(course: Course, where: str, label: str = "place") -> Cell:
    """The free cell of ``course`` that ``where`` names: ``ROW,COL`` or a place name.

    A name matches exactly, else without regard to case when that is unambiguous.
    """
    cell = parse_cell_text(where)
    if cell is None:
        places = course.place_map()
        cell = places.get(where)
        if cell is None:
            folded = [name for name in places if name.casefold() == where.strip().casefold()]
            if len(folded) == 1:
                cell = places[folded[0]]
        if cell is None:
            known = ", ".join(list(places)[:12]) + (", ..." if len(places) > 12 else "")
            hint = f" (places: {known})" if places else " (it has no named places; give ROW,COL)"
            raise CourseError(f"{label} {where!r:.60} is neither ROW,COL nor a place of this course{hint}")
    if not course.in_bounds(cell):
        raise CourseError(f"{label} {list(cell)} is outside the {course.rows}x{course.cols} grid")
    if cell in course.obstacles:
        raise CourseError(f"{label} {list(cell)} is on an obstacle")
    return cell


def read_places(data: object, course: Course, frame: MapFrame | None) -> tuple[tuple[str, Cell], ...]:
    """Places from a places document: ``{"name": {"x": M, "y": M} | {"cell": [r, c]} | [r, c]}``.

    Positions in metres need the course's map frame; each place must be a free cell.
    """
    if not isinstance(data, Mapping):
        raise CourseError(f"places must be an object of name: position, got {type(data).__name__}")
    if len(data) > MAX_PLACES:
        raise CourseError(f"{len(data)} places; the most is {MAX_PLACES}")
    out: list[tuple[str, Cell]] = []
    for name, where in data.items():
        check_place_name(name)
        if isinstance(where, Mapping) and set(where) <= {"x", "y"} and {"x", "y"} <= set(where):
            if frame is None:
                raise CourseError(f"place {name!r} is given in metres, but the course has no map frame "
                                  "(give a cell: [row, col])")
            x = _number(where["x"], f"place {name!r} x", -1e6, 1e6)
            y = _number(where["y"], f"place {name!r} y", -1e6, 1e6)
            cell = frame.cell_at(x, y, course.rows)
            described = f"at x={x:g} m, y={y:g} m (cell {list(cell)})"
        else:
            raw = where.get("cell") if isinstance(where, Mapping) and set(where) == {"cell"} else where
            if (not isinstance(raw, (list, tuple)) or len(raw) != 2
                    or not all(isinstance(v, int) and not isinstance(v, bool) for v in raw)):
                raise CourseError(f"place {name!r} must be {{\"x\": M, \"y\": M}}, {{\"cell\": [row, col]}} "
                                  f"or [row, col], got {where!r:.60}")
            cell = (raw[0], raw[1])
            described = f"at cell {list(cell)}"
        if not course.in_bounds(cell):
            raise CourseError(f"place {name!r} {described} is outside the {course.rows}x{course.cols} grid")
        if cell in course.obstacles:
            raise CourseError(f"place {name!r} {described} is not free (an obstacle, or too close to one "
                              "for the robot)")
        out.append((name, cell))
    return tuple(out)
