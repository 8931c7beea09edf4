"""The course being edited: a mutable draft with undo and redo, turned into a validated Course on demand.

A draft may be briefly invalid while the operator draws (the destination walled off, say); the
learners and the publisher take :meth:`CourseDraft.course`, which validates and names the problem.
"""

from __future__ import annotations

from collections.abc import Set as AbstractSet
from dataclasses import dataclass

from gridcourier.errors import CourseError
from gridcourier.grid import MAX_SIDE, Cell, Course
from gridcourier.rl.course import require_solvable

#: Undo steps kept.
MAX_UNDO = 500


@dataclass(frozen=True)
class Change:
    """One undoable edit, stored as what it changed (not a copy of the course: a 200x200 course
    has thousands of obstacles, and the undo history keeps hundreds of edits)."""

    added: frozenset[Cell] = frozenset()
    """Obstacles the edit put down."""
    removed: frozenset[Cell] = frozenset()
    """Obstacles the edit took away."""
    source: tuple[Cell, Cell] | None = None
    """(before, after) of the source, if it moved."""
    destination: tuple[Cell, Cell] | None = None
    """(before, after) of the destination, if it moved."""
    whole: tuple[Course, Course] | None = None
    """(before, after) for a replaced course (new, random, opened)."""


class CourseDraft:
    """Edits of one course, with undo and redo."""

    def __init__(self, course: Course) -> None:
        self._load(course)
        self._undo: list[Change] = []
        self._redo: list[Change] = []
        self.revision = 0
        """Bumped on every change, so views know to redraw and results know they are stale."""

    def _load(self, course: Course) -> None:
        self.rows, self.cols = course.rows, course.cols
        self.source, self.destination = course.source, course.destination
        self._obstacles: set[Cell] = set(course.obstacles)
        self.name = course.name
        self.places = dict(course.places)
        """Named places (name to cell); kept free: a place cannot be blocked."""
        self.place_at = {cell: name for name, cell in course.places}
        """The place on each named cell."""
        self.frame = course.frame

    # -- reading -------------------------------------------------------------------------------
    @property
    def obstacles(self) -> AbstractSet[Cell]:
        """The blocked cells (a live view: read it, change it through the edit methods)."""
        return self._obstacles

    def snapshot(self) -> Course:
        """The draft as a course, checked for structure only (it may be unsolvable)."""
        return Course(rows=self.rows, cols=self.cols, source=self.source, destination=self.destination,
                      obstacles=frozenset(self._obstacles), name=self.name, places=tuple(self.places.items()),
                      frame=self.frame)

    def course(self) -> Course:
        """The draft as a validated, solvable course (CourseError naming the problem otherwise)."""
        return require_solvable(self.snapshot())

    # -- editing -------------------------------------------------------------------------------
    def _apply(self, change: Change, forward: bool = True) -> None:
        added, removed = (change.added, change.removed) if forward else (change.removed, change.added)
        pick = 1 if forward else 0
        if change.whole is not None:
            self._load(change.whole[pick])
        self._obstacles.difference_update(removed)
        self._obstacles.update(added)
        if change.source is not None:
            self.source = change.source[pick]
        if change.destination is not None:
            self.destination = change.destination[pick]
        self.revision += 1

    def _do(self, change: Change) -> None:
        self._apply(change)
        self._undo.append(change)
        del self._undo[:-MAX_UNDO]
        self._redo.clear()

    def toggle_obstacle(self, cell: Cell) -> bool:
        """Block or free ``cell``; the source and destination cannot be blocked. True if it is now blocked."""
        if cell in (self.source, self.destination):
            what = "source" if cell == self.source else "destination"
            raise CourseError(f"cell {list(cell)} is the {what}; move it before blocking the cell")
        if cell in self.place_at:
            raise CourseError(f"cell {list(cell)} is the place {self.place_at[cell]!r}; a place stays free")
        blocked = cell not in self._obstacles
        self._do(Change(added=frozenset({cell})) if blocked else Change(removed=frozenset({cell})))
        return blocked

    def set_source(self, cell: Cell) -> None:
        """Put the source on ``cell`` (freeing it if blocked)."""
        if cell == self.destination:
            raise CourseError(f"cell {list(cell)} is the destination")
        if cell != self.source:
            freed = frozenset({cell} & self._obstacles)
            self._do(Change(removed=freed, source=(self.source, cell)))

    def set_destination(self, cell: Cell) -> None:
        """Put the destination on ``cell`` (freeing it if blocked)."""
        if cell == self.source:
            raise CourseError(f"cell {list(cell)} is the source")
        if cell != self.destination:
            freed = frozenset({cell} & self._obstacles)
            self._do(Change(removed=freed, destination=(self.destination, cell)))

    def replace(self, course: Course) -> None:
        """Replace the whole course (new, random or opened); undoable."""
        self._do(Change(whole=(self.snapshot(), course)))

    def undo(self) -> bool:
        """Go back one change; False when there is nothing to undo."""
        if not self._undo:
            return False
        change = self._undo.pop()
        self._apply(change, forward=False)
        self._redo.append(change)
        return True

    def redo(self) -> bool:
        """Redo an undone change; False when there is nothing to redo."""
        if not self._redo:
            return False
        change = self._redo.pop()
        self._apply(change)
        self._undo.append(change)
        return True


def blank_course(rows: int, cols: int, name: str | None = None) -> Course:
    """An obstacle-free course with the source top-left and the destination bottom-right."""
    for label, side in (("rows", rows), ("cols", cols)):
        if not 1 <= side <= MAX_SIDE:
            raise CourseError(f"{label} must be between 1 and {MAX_SIDE}, got {side}")
    return Course(rows=rows, cols=cols, source=(0, 0), destination=(rows - 1, cols - 1), name=name)
