"""The course-file side of the console: undo and redo, new, open, save and export.

A base class of :class:`console.app.ConsoleApp`, so the app module keeps to training, publishing
and robots. It owns the draft and the file it came from; the app is told of whole-course
changes through :meth:`course_replaced` and supplies what an export draws.
"""

from __future__ import annotations

from pathlib import Path

from textual.app import App
from textual.notifications import SeverityLevel

from gridcourier.console.course_grid import CourseGrid
from gridcourier.console.editing import CourseDraft, blank_course
from gridcourier.console.export import export_svg
from gridcourier.console.literal import literal
from gridcourier.console.new_course_dialog import NewCourse, NewCourseDialog
from gridcourier.console.path_dialog import PathDialog
from gridcourier.errors import GridcourierError
from gridcourier.fileio import atomic_write_bytes
from gridcourier.grid import Cell, Course
from gridcourier.rl.course import load_course, save_course
from gridcourier.rl.generate import random_course


class CourseFilesApp(App[None]):
    """Course editing actions that replace, store or picture the whole course."""

    def __init__(self, course: Course, course_path: str | None) -> None:
        super().__init__()
        self.draft = CourseDraft(course)
        self.course_path = course_path

    def notify(self, message: str, *, title: str = "", severity: SeverityLevel = "information",
               timeout: float | None = None, markup: bool = False) -> None:
        """A notification, always literal: its text often holds what a robot or a server sent."""
        super().notify(literal(message), title=literal(title, oneline=True), severity=severity,
                       timeout=timeout, markup=False)

    @property
    def grid(self) -> CourseGrid:
        """The course grid."""
        return self.query_one("#grid", CourseGrid)

    def course_replaced(self) -> None:
        """Hook: the whole course changed (undo, redo, new, open); redraw what depends on it."""
        self.grid.course_changed()

    def export_layers(self) -> tuple[list[Cell], list[Cell]]:
        """Hook: the planned path and the driven trail an export draws over the course."""
        return [], []

    def _course_replaced(self) -> None:
        self.course_replaced()

    def action_undo(self) -> None:
        """Undo the last course change."""
        if self.draft.undo():
            self._course_replaced()
        else:
            self.notify("nothing to undo")

    def action_redo(self) -> None:
        """Redo an undone course change."""
        if self.draft.redo():
            self._course_replaced()
        else:
            self.notify("nothing to redo")

    def action_new_course(self) -> None:
        """Ask for a size and density; make an empty or random course."""

        def made(answer: NewCourse | None) -> None:
            if answer is None:
                return
            try:
                if answer.density <= 0:
                    course = blank_course(answer.rows, answer.cols)
                else:
                    course = random_course(answer.rows, answer.cols, answer.density, answer.seed)
            except GridcourierError as exc:
                self.notify(str(exc), severity="error")
                return
            self.draft.replace(course)
            self.course_path = None
            self._course_replaced()

        self.push_screen(NewCourseDialog(self.draft.rows, self.draft.cols, 0.2), made)

    def action_open(self) -> None:
        """Open a course file."""

        def chosen(path: str | None) -> None:
            if not path:
                return
            try:
                course = load_course(path)
            except (GridcourierError, OSError) as exc:
                self.notify(f"cannot open {path}: {exc}", severity="error")
                return
            self.draft.replace(course)
            self.course_path = path
            self._course_replaced()
            self.notify(f"opened {path}")

        self.push_screen(PathDialog("Open course", self.course_path or ""), chosen)

    def action_save(self) -> None:
        """Save the course (to the file it came from, else ask)."""
        if self.course_path:
            self._save_to(self.course_path)
            return
        self.push_screen(PathDialog("Save course as", f"{self.draft.name or 'course'}.json"),
                         lambda path: self._save_to(path) if path else None)

    def _save_to(self, path: str) -> None:
        try:
            save_course(path, self.draft.course())
        except (GridcourierError, OSError) as exc:
            self.notify(f"not saved: {exc}", severity="error")
            return
        self.course_path = path
        self.notify(f"saved {path}")

    def action_export(self) -> None:
        """Export the course, the plan's path and the driven trail as SVG, or PNG (over the floor plan)."""
        default = f"{self.draft.name or 'course'}-run.svg"

        def chosen(path: str | None) -> None:
            if not path:
                return
            try:
                plan, trail = self.export_layers()
                if path.lower().endswith(".png"):
                    from gridcourier.rl.picture import draw_course

                    here = Path(self.course_path).parent if self.course_path else None
                    picture = draw_course(self.draft.course(), route=plan, course_dir=here,
                                          trail=[(r + 0.5, c + 0.5) for r, c in trail])
                    atomic_write_bytes(path, picture.png)
                else:
                    export_svg(path, self.draft.course(), plan, trail)
            except (GridcourierError, OSError) as exc:
                self.notify(f"not exported: {exc}", severity="error")
                return
            self.notify(f"exported {path}")

        self.push_screen(PathDialog("Export to (.svg or .png)", default), chosen)

