"""The help screen: every key of the console, from the same table the bindings are built from."""

from __future__ import annotations

from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import VerticalScroll
from textual.screen import ModalScreen
from textual.widgets import Static

#: (keys, what they do), grouped; the app's bindings and this screen both read it.
KEYS: list[tuple[str, list[tuple[str, str]]]] = [
    ("Course editor", [
        ("arrows / h j k l", "move the cursor"),
        ("page up / page down", "move the cursor 10 rows"),
        ("home / end", "to the start / end of the row"),
        ("space", "toggle an obstacle"),
        ("s / d", "put the source / destination under the cursor"),
        ("n", "new course: rows, cols, density (0: empty), seed"),
        ("u / y", "undo / redo"),
        ("ctrl+o / ctrl+s", "open / save a course (.json or .txt map)"),
        ("g", "go to a place (by name) or ROW,COL"),
    ]),
    ("View", [
        ("- / + or =", "zoom out / in (zoomed out, each character shows a block of cells)"),
        ("0", "the whole map"),
        (".", "centre on the cursor"),
        ("F", "follow the watched robot (again: stop following)"),
        ("[ / ]", "the previous / next panel: Q, DQN, Result, Robot, Jobs"),
    ]),
    ("Training", [
        ("1 / 2", "train Q-learning / DQN on the course"),
        ("c", "cancel training"),
        ("tab", "between the grid and the hyperparameters"),
        ("escape", "back to the grid"),
    ]),
    ("Plan and robot", [
        ("p", "publish the plan (MQTT retained plan and jsonblob)"),
        ("x / e / r", "stop / e-stop / resume the robot"),
        ("t", "watch the next robot on the broker"),
        ("ctrl+r", "replan from the robot's next cell, publish it"),
        ("ctrl+e", "export course, path and driven trail (.svg, or .png over the floor plan)"),
        ("o", "connection settings (broker, robot, jsonblob)"),
    ]),
    ("Deliveries", [
        ("a", "new job: stops (places or ROW,COL) and the wait at each"),
        ("f", "confirm the stop the robot waits at"),
        ("ctrl+x", "cancel the robot's current job"),
    ]),
    ("App", [
        ("?", "this help"),
        ("ctrl+p", "command palette (every action)"),
        ("ctrl+q", "quit"),
    ]),
]


def help_text() -> str:
    """The key table as plain text."""
    out: list[str] = []
    for group, keys in KEYS:
        out.append(f"[b]{group}[/b]")
        out.extend(f"  {k:<20} {what}" for k, what in keys)
        out.append("")
    return "\n".join(out)


class HelpScreen(ModalScreen[None]):
    """Lists every key."""

    BINDINGS = [Binding("escape,q,question_mark", "close", "Close")]
    DEFAULT_CSS = """
    HelpScreen { align: center middle; }
    HelpScreen > VerticalScroll { width: 90; max-width: 100%; height: 90%; border: round $accent;
                                   padding: 0 1; background: $panel; }
    """

    def compose(self) -> ComposeResult:
        """The key table."""
        with VerticalScroll():
            yield Static("gridcourier console keys (escape closes)\n\n" + help_text(), markup=True)

    def action_close(self) -> None:
        """Close the help."""
        self.dismiss(None)
