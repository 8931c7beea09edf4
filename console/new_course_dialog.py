"""The "new course" dialog (the paper's Generate Maze): rows, columns, obstacle density and seed."""

from __future__ import annotations

from dataclasses import dataclass

from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Grid, Vertical
from textual.screen import ModalScreen
from textual.widgets import Input, Label, Static

from gridcourier.errors import CourseError
from gridcourier.grid import MAX_SIDE
from gridcourier.rl.generate import MAX_DENSITY


@dataclass(frozen=True)
class NewCourse:
    """What the dialog asks for."""

    rows: int
    cols: int
    density: float
    seed: int


class NewCourseDialog(ModalScreen[NewCourse | None]):
    """Ask for a course size; density 0 gives an empty course, above 0 a random solvable one."""

    BINDINGS = [Binding("escape", "cancel", "Cancel")]
    DEFAULT_CSS = """
    NewCourseDialog { align: center middle; }
    NewCourseDialog > Vertical { width: 44; height: auto; border: round $accent; padding: 0 1;
                                  background: $panel; }
    NewCourseDialog Grid { grid-size: 2; grid-columns: 12 1fr; height: auto; grid-rows: 1; }
    NewCourseDialog #error { color: $error; height: auto; }
    """

    def __init__(self, rows: int, cols: int, density: float) -> None:
        super().__init__()
        self.initial = (rows, cols, density)

    def compose(self) -> ComposeResult:
        """Four fields and a hint."""
        rows, cols, density = self.initial
        with Vertical():
            yield Static("New course (enter accepts, escape cancels)")
            with Grid():
                for name, value in (("rows", rows), ("cols", cols), ("density", density), ("seed", 0)):
                    yield Label(name)
                    yield Input(str(value), id=f"new-{name}", compact=True)
            yield Static("", id="error", markup=False)

    def on_input_submitted(self, event: Input.Submitted) -> None:
        """Enter in any field: validate and close."""
        try:
            result = self._read()
        except CourseError as exc:
            self.query_one("#error", Static).update(str(exc))
            return
        self.dismiss(result)

    def _read(self) -> NewCourse:
        names = ("rows", "cols", "density", "seed")
        values = {n: self.query_one(f"#new-{n}", Input).value.strip() for n in names}
        try:
            rows, cols, seed = int(values["rows"]), int(values["cols"]), int(values["seed"])
        except ValueError:
            raise CourseError("rows, cols and seed must be whole numbers") from None
        try:
            density = float(values["density"])
        except ValueError:
            raise CourseError(f"density must be a number, got {values['density']!r}") from None
        for label, side in (("rows", rows), ("cols", cols)):
            if not 1 <= side <= MAX_SIDE:
                raise CourseError(f"{label} must be between 1 and {MAX_SIDE}, got {side}")
        if not 0.0 <= density <= MAX_DENSITY:
            raise CourseError(f"density must be between 0 and {MAX_DENSITY}, got {density}")
        return NewCourse(rows, cols, density, seed)

    def action_cancel(self) -> None:
        """Close without a change."""
        self.dismiss(None)
