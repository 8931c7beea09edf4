"""The course grid: a Line API ScrollView that draws only the visible cells, so 200x200 stays fast.

Each cell is two terminal columns and has its own glyph, so the grid reads the same without colour
(``NO_COLOR``, monochrome terminals, screen captures)::

    ·  free      ██ obstacle    S  source     D  destination    ◆  a named place
    →↑←↓ path (the move out of the cell)       •  driven trail
    ▶▲◀▼ the robot and its heading             the cursor is drawn in reverse video

A place shows as ``◆`` followed by its name's first letter (``◆k`` kitchen); the status line names
the place under the cursor.
"""

from __future__ import annotations

from dataclasses import dataclass

from rich.segment import Segment
from rich.style import Style
from textual.binding import Binding
from textual.geometry import Region, Size
from textual.message import Message
from textual.scroll_view import ScrollView
from textual.strip import Strip

from gridcourier.console.editing import CourseDraft
from gridcourier.errors import CourseError
from gridcourier.grid import Cell, Direction, cells_to_directions

CELL_W = 2

GLYPHS = {"free": "· ", "obstacle": "██", "source": "S ", "destination": "D ", "trail": "• "}
PATH_GLYPHS = {Direction.LEFT: "← ", Direction.UP: "↑ ", Direction.RIGHT: "→ ", Direction.DOWN: "↓ "}
ROBOT_GLYPHS = {Direction.LEFT: "◀ ", Direction.UP: "▲ ", Direction.RIGHT: "▶ ", Direction.DOWN: "▼ "}

STYLES = {
    "free": Style(color="grey42"),
    "obstacle": Style(color="grey70"),
    "source": Style(color="green", bold=True),
    "destination": Style(color="red", bold=True),
    "path": Style(color="yellow", bold=True),
    "trail": Style(color="cyan"),
    "robot": Style(color="magenta", bold=True),
    "place": Style(color="bright_blue", bold=True),
}
CURSOR = Style(reverse=True)


@dataclass(frozen=True)
class Overlay:
    """What is drawn over the course: a path, a robot and its trail."""

    path: dict[Cell, Direction]
    robot: tuple[Cell, Direction] | None
    trail: frozenset[Cell]


class CourseGrid(ScrollView, can_focus=True):
    """Shows and edits a :class:`CourseDraft`."""

    BINDINGS = [
        Binding("up,k", "move(-1, 0)", "Up", show=False),
        Binding("down,j", "move(1, 0)", "Down", show=False),
        Binding("left,h", "move(0, -1)", "Left", show=False),
        Binding("right,l", "move(0, 1)", "Right", show=False),
        Binding("pageup", "move(-10, 0)", "Page up", show=False),
        Binding("pagedown", "move(10, 0)", "Page down", show=False),
        Binding("home", "jump(0)", "Row start", show=False),
        Binding("end", "jump(-1)", "Row end", show=False),
        Binding("space", "toggle_obstacle", "Obstacle", show=False),
        Binding("s", "source", "Source", show=False),
        Binding("d", "destination", "Dest", show=False),
    ]

    DEFAULT_CSS = """
    CourseGrid { background: $surface; }
    """

    class Edited(Message):
        """The course changed (an obstacle, the source or the destination)."""

        def __init__(self, cell: Cell, what: str) -> None:
            super().__init__()
            self.cell = cell
            self.what = what

    class CursorMoved(Message):
        """The cursor moved to ``cell``."""

        def __init__(self, cell: Cell) -> None:
            super().__init__()
            self.cell = cell

    def __init__(self, draft: CourseDraft, *, id: str | None = None) -> None:
        super().__init__(id=id)
        self.draft = draft
        self.cursor: Cell = draft.source
        self.overlay = Overlay({}, None, frozenset())
        self._sync_size()

    # -- state --------------------------------------------------------------------------------
    def _sync_size(self) -> None:
        self.virtual_size = Size(self.draft.cols * CELL_W, self.draft.rows)

    def course_changed(self) -> None:
        """Redraw after the draft changed (size included); keeps the cursor on the grid."""
        self._sync_size()
        r, c = self.cursor
        self.cursor = (min(r, self.draft.rows - 1), min(c, self.draft.cols - 1))
        self.refresh()

    def set_path(self, cells: list[Cell] | None) -> None:
        """Overlay ``cells`` (a path), or nothing."""
        path: dict[Cell, Direction] = {}
        if cells and len(cells) > 1:
            path = dict(zip(cells[:-1], cells_to_directions(cells), strict=True))
        if path != self.overlay.path:
            self.overlay = Overlay(path, self.overlay.robot, self.overlay.trail)
            self.refresh()

    def set_robot(self, robot: tuple[Cell, Direction] | None, trail: list[Cell]) -> None:
        """Overlay the robot and its driven trail."""
        new = Overlay(self.overlay.path, robot, frozenset(trail))
        if new != self.overlay:
            self.overlay = new
            self.refresh()

    # -- drawing ------------------------------------------------------------------------------
    def _glyph(self, cell: Cell) -> tuple[str, Style]:
        d, o = self.draft, self.overlay
        if o.robot is not None and o.robot[0] == cell:
            return ROBOT_GLYPHS[o.robot[1]], STYLES["robot"]
        if cell == d.source:
            return GLYPHS["source"], STYLES["source"]
        if cell == d.destination:
            return GLYPHS["destination"], STYLES["destination"]
        if cell in d.obstacles:
            return GLYPHS["obstacle"], STYLES["obstacle"]
        place = d.place_at.get(cell)
        if place is not None:
            return "◆" + (place[0] if place[0].isprintable() and len(place[0].encode()) == 1 else " "), \
                STYLES["place"]
        direction = o.path.get(cell)
        if direction is not None:
            return PATH_GLYPHS[direction], STYLES["path"]
        if cell in o.trail:
            return GLYPHS["trail"], STYLES["trail"]
        return GLYPHS["free"], STYLES["free"]

    def render_line(self, y: int) -> Strip:
        """Draw the visible part of one row."""
        scroll_x, scroll_y = self.scroll_offset
        row = scroll_y + y
        width = self.size.width
        if row >= self.draft.rows:
            return Strip.blank(width, self.rich_style)
        first = scroll_x // CELL_W
        last = min(self.draft.cols, (scroll_x + width) // CELL_W + 1)
        segments: list[Segment] = []
        run_text: list[str] = []
        run_style: Style | None = None
        cursor_col = self.cursor[1] if row == self.cursor[0] and self.has_focus else -1
        for col in range(first, last):
            text, style = self._glyph((row, col))
            if col == cursor_col:
                style = style + CURSOR
            if style is run_style:
                run_text.append(text)
                continue
            if run_style is not None:
                segments.append(Segment("".join(run_text), run_style))
            run_text, run_style = [text], style
        if run_style is not None:
            segments.append(Segment("".join(run_text), run_style))
        strip = Strip(segments, (last - first) * CELL_W)
        offset = scroll_x - first * CELL_W
        return strip.crop(offset, offset + width).extend_cell_length(width, self.rich_style)

    # -- actions ------------------------------------------------------------------------------
    def _show_cursor(self) -> None:
        r, c = self.cursor
        self.scroll_to_region(Region(c * CELL_W, r, CELL_W, 1), animate=False, immediate=True)

    def move_cursor(self, cell: Cell) -> None:
        """Put the cursor on ``cell`` (clamped to the grid)."""
        old = self.cursor
        r = max(0, min(self.draft.rows - 1, cell[0]))
        c = max(0, min(self.draft.cols - 1, cell[1]))
        self.cursor = (r, c)
        if self.cursor != old:
            self._show_cursor()
            self._refresh_rows(old[0], r)
            self.post_message(self.CursorMoved(self.cursor))

    def _refresh_rows(self, *rows: int) -> None:
        top = self.scroll_offset.y
        for row in set(rows):
            if top <= row < top + self.size.height:
                self.refresh(Region(0, row - top, self.size.width, 1))

    def action_move(self, dr: int, dc: int) -> None:
        """Move the cursor."""
        self.move_cursor((self.cursor[0] + dr, self.cursor[1] + dc))

    def action_jump(self, col: int) -> None:
        """Jump to the start (0) or end (-1) of the row."""
        self.move_cursor((self.cursor[0], 0 if col == 0 else self.draft.cols - 1))

    def _edit(self, what: str) -> None:
        try:
            if what == "obstacle":
                self.draft.toggle_obstacle(self.cursor)
            elif what == "source":
                self.draft.set_source(self.cursor)
            else:
                self.draft.set_destination(self.cursor)
        except CourseError as exc:
            self.notify(str(exc), severity="warning")
            return
        if what == "obstacle":
            self._refresh_rows(self.cursor[0])   # one cell changed: repaint its row only
        else:
            self.refresh()
        self.post_message(self.Edited(self.cursor, what))

    def action_toggle_obstacle(self) -> None:
        """Block or free the cell under the cursor."""
        self._edit("obstacle")

    def action_source(self) -> None:
        """Put the source under the cursor."""
        self._edit("source")

    def action_destination(self) -> None:
        """Put the destination under the cursor."""
        self._edit("destination")

    def on_focus(self) -> None:
        """Show the cursor."""
        self.refresh()

    def on_blur(self) -> None:
        """Hide the cursor."""
        self.refresh()
