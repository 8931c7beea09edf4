"""Readers of a plan's fields and the checks of where its route goes (stdlib only).

Used by :mod:`gridcourier.protocol` to read untrusted documents, and by the robot to check a
route against the course it knows. Every failure is a one-line :class:`PlanError` that shows at
most a few characters of what was sent.
"""

from __future__ import annotations

from collections.abc import Sequence

from gridcourier.errors import PlanError
from gridcourier.grid import MAX_SIDE, Cell, Course, Direction, step


def check_fits(course: Course, start: Cell, directions: Sequence[int]) -> None:
    """Raise PlanError unless walking ``directions`` from ``start`` stays on ``course``'s free cells."""
    problem = course.walk_error(start, directions)
    if problem is not None:
        raise PlanError(f"plan does not fit the course: {problem}")


def check_on_grid(start: Cell, directions: Sequence[int]) -> None:
    """PlanError unless the walk stays on cells a grid can have (rows and columns 0..MAX_SIDE-1).

    For a robot that knows no course and a plan that brings none: it still never drives to a
    negative cell, or past the largest grid there is.
    """
    row, col = start
    if not (0 <= row < MAX_SIDE and 0 <= col < MAX_SIDE):
        raise PlanError(f"plan starts at {[row, col]}, a cell no grid has")
    for i, d in enumerate(directions):
        row, col = step((row, col), d)
        if not (0 <= row < MAX_SIDE and 0 <= col < MAX_SIDE):
            raise PlanError(f"plan move {i} ({Direction(d).name}) leaves every grid, to {[row, col]}")


def same_map(a: Course, b: Course) -> bool:
    """Whether two courses are the same floor: size and obstacles (source and destination may differ)."""
    return (a.rows, a.cols) == (b.rows, b.cols) and a.obstacles == b.obstacles


def parse_array(value: object, max_moves: int) -> tuple[Direction, ...]:
    if not isinstance(value, Sequence) or isinstance(value, (str, bytes)):
        raise PlanError(f"plan array must be a list of direction codes, got {type(value).__name__}")
    if len(value) > max_moves:
        raise PlanError(f"plan array has {len(value)} moves; the most is {max_moves}")
    out = []
    for i, item in enumerate(value):
        if isinstance(item, bool) or not isinstance(item, (int, str)):
            raise PlanError(f"plan array[{i}] must be 0-3 as a digit string or integer, got {item!r:.60}")
        if isinstance(item, str) and item not in ("0", "1", "2", "3"):
            raise PlanError(f"plan array[{i}] is not a direction code 0-3: {item!r:.60}")
        if isinstance(item, int) and not 0 <= item <= 3:
            raise PlanError(f"plan array[{i}] is not a direction code 0-3: {item!r:.60}")
        out.append(Direction(int(item)))
    return tuple(out)


def optional_cell(value: object, name: str) -> Cell | None:
    if value is None:
        return None
    if (not isinstance(value, (list, tuple)) or len(value) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) for v in value)):
        raise PlanError(f"plan {name} must be a [row, col] pair of integers, got {value!r:.60}")
    return (value[0], value[1])


def text_field(value: object, name: str) -> str | None:
    if value is None:
        return None
    if not isinstance(value, str) or len(value) > 200:
        raise PlanError(f"plan {name} must be a string of at most 200 characters, got {value!r:.60}")
    return value


def integer_field(value: object, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise PlanError(f"plan {name} must be an integer, got {value!r:.60}")
    return value
