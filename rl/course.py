"""Reading, checking, writing and drawing courses.

Two formats are read. JSON::

    {"rows": 6, "cols": 6, "source": [0, 5], "destination": [5, 0], "obstacles": [[1, 1], [3, 3]]}

and a plain-text map for hand editing, one line per row: ``.`` free, ``#`` obstacle, ``S`` source,
``D`` destination (blank lines and lines starting with ``;`` are ignored).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path

from gridcourier.errors import CourseError
from gridcourier.fileio import atomic_write_text
from gridcourier.grid import MAX_COURSE_BYTES, MAX_SIDE, Cell, Course
from gridcourier.rl.bfs import connected
from gridcourier.untrusted import load_json, read_bounded

GLYPHS = {"free": ".", "obstacle": "#", "source": "S", "destination": "D", "path": "*"}


def require_solvable(course: Course) -> Course:
    """Return ``course`` if its destination is reachable from its source, else raise CourseError."""
    if not connected(course):
        names = course.place_map()
        here = {cell: name for name, cell in names.items()}

        def named(cell: Cell) -> str:
            return f"{list(cell)} ({here[cell]})" if cell in here else str(list(cell))

        raise CourseError(f"no path from {named(course.source)} to {named(course.destination)}: they lie in "
                          "parts of the course that no free cell joins")
    return course


def parse_text_map(text: str, name: str | None = None) -> Course:
    """Build a course from a text map of ``.``, ``#``, ``S`` and ``D``."""
    lines = [ln.rstrip() for ln in text.splitlines()]
    rows = [ln.strip() for ln in lines if ln.strip() and not ln.lstrip().startswith(";")]
    if not rows:
        raise CourseError("text map is empty")
    width = len(rows[0])
    if len(rows) > MAX_SIDE or width > MAX_SIDE:
        raise CourseError(f"text map is {len(rows)}x{width}; the most is {MAX_SIDE}x{MAX_SIDE}")
    source: Cell | None = None
    destination: Cell | None = None
    obstacles: set[Cell] = set()
    for r, row in enumerate(rows):
        if len(row) != width:
            raise CourseError(f"text map row {r} has {len(row)} cells, row 0 has {width}")
        for c, ch in enumerate(row):
            if ch == "#":
                obstacles.add((r, c))
            elif ch in "Ss":
                if source is not None:
                    raise CourseError(f"text map has a second source at [{r}, {c}]")
                source = (r, c)
            elif ch in "Dd":
                if destination is not None:
                    raise CourseError(f"text map has a second destination at [{r}, {c}]")
                destination = (r, c)
            elif ch != ".":
                raise CourseError(f"text map has unknown character {ch!r} at [{r}, {c}]")
    if source is None:
        raise CourseError("text map has no source 'S'")
    if destination is None:
        raise CourseError("text map has no destination 'D'")
    return Course(rows=len(rows), cols=width, source=source, destination=destination,
                  obstacles=frozenset(obstacles), name=name)


def parse_course(text: str, name: str | None = None) -> Course:
    """Parse a course from JSON or a text map, and check that it can be solved."""
    stripped = text.lstrip()
    if stripped.startswith(("{", "[")):
        data = load_json(text, "course", max_bytes=MAX_COURSE_BYTES, max_depth=4, error=CourseError)
        course = Course.from_dict(data)
    else:
        course = parse_text_map(text, name=name)
    return require_solvable(course)


def load_course(path: str | os.PathLike[str]) -> Course:
    """Read and check a course file (JSON or text map)."""
    p = Path(path)
    raw = read_bounded(p, "course", MAX_COURSE_BYTES, CourseError)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise CourseError(f"course file {str(p)!r} is not UTF-8 text") from exc
    try:
        return parse_course(text, name=p.stem)
    except CourseError as exc:
        raise CourseError(f"{p.name}: {exc}") from exc


def course_json(course: Course) -> str:
    """The course as compact, stable JSON text with a trailing newline."""
    return json.dumps(course.to_dict(), separators=(", ", ": ")) + "\n"


def save_course(path: str | os.PathLike[str], course: Course) -> None:
    """Write ``course`` atomically: as a text map if the name ends in ``.txt``, else as JSON."""
    text = render_map(course) if str(path).endswith(".txt") else course_json(course)
    atomic_write_text(path, text)


def render_map(course: Course, path: Sequence[Cell] = ()) -> str:
    """Draw the course as a text map, marking the cells of ``path`` (if any) with ``*``."""
    on_path = set(path)
    out = []
    for r in range(course.rows):
        line = []
        for c in range(course.cols):
            cell = (r, c)
            if cell == course.source:
                line.append(GLYPHS["source"])
            elif cell == course.destination:
                line.append(GLYPHS["destination"])
            elif cell in course.obstacles:
                line.append(GLYPHS["obstacle"])
            elif cell in on_path:
                line.append(GLYPHS["path"])
            else:
                line.append(GLYPHS["free"])
        out.append("".join(line))
    return "\n".join(out) + "\n"
