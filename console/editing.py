"""The course being edited: a mutable draft with undo and redo, turned into a validated Course on demand.

A draft may be briefly invalid while the operator draws (the destination walled off, say); the
learners and the publisher take :meth:`CourseDraft.course`, which validates and names the problem.
"""

from __future__ import annotations

from dataclasses import dataclass

from gridcourier.errors import CourseError
from gridcourier.grid import MAX_SIDE, Cell, Course
from rl.course import require_solvable

#: Undo steps kept.
MAX_UNDO = 500


@dataclass(frozen=True)
class Snapshot:
    """One undoable state of the draft."""

    rows: int
    cols: int
    source: Cell
    destination: Cell
    obstacles: frozenset[Cell]
    name: str | None


class CourseDraft:
    """Edits of one course, with undo and redo."""

    def __init__(self, course: Course) -> None:
        self._state = self._snap(course)
        self._undo: list[Snapshot] = []
        self._redo: list[Snapshot] = []
        self.revision = 0
        """Bumped on every change, so views know to redraw and results know they are stale."""

    @staticmethod
    def _snap(course: Course) -> Snapshot:
        return Snapshot(course.rows, course.cols, course.source, course.destination,
                        frozenset(course.obstacles), course.name)

    # -- reading -------------------------------------------------------------------------------
    @property
    def rows(self) -> int:
        """Number of rows."""
        return self._state.rows

    @property
    def cols(self) -> int:
        """Number of columns."""
        return self._state.cols

    @property
    def source(self) -> Cell:
        """The source cell."""
        return self._state.source

    @property
    def destination(self) -> Cell:
        """The destination cell."""
        return self._state.destination

    @property
    def obstacles(self) -> frozenset[Cell]:
        """The blocked cells."""
        return self._state.obstacles

    @property
    def name(self) -> str | None:
        """The course's name."""
        return self._state.name

    def course(self) -> Course:
        """The draft as a validated, solvable course (CourseError naming the problem otherwise)."""
        s = self._state
        return require_solvable(Course(rows=s.rows, cols=s.cols, source=s.source,
                                       destination=s.destination, obstacles=s.obstacles, name=s.name))

    # -- editing -------------------------------------------------------------------------------
    def _apply(self, new: Snapshot) -> None:
        if new == self._state:
            return
        self._undo.append(self._state)
        del self._undo[:-MAX_UNDO]
        self._redo.clear()
        self._state = new
        self.revision += 1

    def toggle_obstacle(self, cell: Cell) -> bool:
        """Block or free ``cell``; the source and destination cannot be blocked. True if it is now blocked."""
        s = self._state
        if cell in (s.source, s.destination):
            what = "source" if cell == s.source else "destination"
            raise CourseError(f"cell {list(cell)} is the {what}; move it before blocking the cell")
        blocked = cell not in s.obstacles
        obstacles = s.obstacles | {cell} if blocked else s.obstacles - {cell}
        self._apply(Snapshot(s.rows, s.cols, s.source, s.destination, obstacles, s.name))
        return blocked

    def set_source(self, cell: Cell) -> None:
        """Put the source on ``cell`` (freeing it if blocked)."""
        s = self._state
        if cell == s.destination:
            raise CourseError(f"cell {list(cell)} is the destination")
        self._apply(Snapshot(s.rows, s.cols, cell, s.destination, s.obstacles - {cell}, s.name))

    def set_destination(self, cell: Cell) -> None:
        """Put the destination on ``cell`` (freeing it if blocked)."""
        s = self._state
        if cell == s.source:
            raise CourseError(f"cell {list(cell)} is the source")
        self._apply(Snapshot(s.rows, s.cols, s.source, cell, s.obstacles - {cell}, s.name))

    def replace(self, course: Course) -> None:
        """Replace the whole course (new, random or opened); undoable."""
        self._apply(self._snap(course))

    def undo(self) -> bool:
        """Go back one change; False when there is nothing to undo."""
        if not self._undo:
            return False
        self._redo.append(self._state)
        self._state = self._undo.pop()
        self.revision += 1
        return True

    def redo(self) -> bool:
        """Redo an undone change; False when there is nothing to redo."""
        if not self._redo:
            return False
        self._undo.append(self._state)
        self._state = self._redo.pop()
        self.revision += 1
        return True


def blank_course(rows: int, cols: int, name: str | None = None) -> Course:
    """An obstacle-free course with the source top-left and the destination bottom-right."""
    for label, side in (("rows", rows), ("cols", cols)):
        if not 1 <= side <= MAX_SIDE:
            raise CourseError(f"{label} must be between 1 and {MAX_SIDE}, got {side}")
    return Course(rows=rows, cols=cols, source=(0, 0), destination=(rows - 1, cols - 1), name=name)
