"""The course grid: a Line API ScrollView that draws only the visible cells, so 200x200 stays fast.

Each cell is two terminal columns and has its own glyph, so the grid reads the same without colour
(``NO_COLOR``, monochrome terminals, screen captures)::

    ·  free      ██ obstacle    S  source     D  destination    ◆  a named place
    →↑←↓ path (the move out of the cell)       •  driven trail
    ▶▲◀▼ the robot and its heading             the cursor is drawn in reverse video

A place shows as ``◆`` followed by its name's first letter (``◆k`` kitchen); the status line names
the place under the cursor. Other robots heard on the broker are ``▷△◁▽``; the watched robot's job
legs are drawn as its path is, in blue.

Zoomed out, as map viewers do, one character cell shows a block of ``zoom`` x ``zoom`` cells (zoom
1, 2, 4, ... up to the whole map on screen)::

    the most telling thing in the block wins: a robot, the source or destination, a place, the path
    or a leg, the trail; else how much of it is blocked: ██ all, ▓▓ most, ▒▒ some, ░░ a little, · none
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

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
OTHER_GLYPHS = {Direction.LEFT: "◁ ", Direction.UP: "△ ", Direction.RIGHT: "▷ ", Direction.DOWN: "▽ "}
#: A zoomed-out block by the share of its cells that are blocked: (at least this share, glyph).
SHADES = ((1.0, "██"), (0.5, "▓▓"), (0.2, "▒▒"), (1e-9, "░░"))

#: Cells a side of one character block, from close up to far out.
ZOOMS = (1, 2, 4, 8, 16, 32, 64, 128, 256, 512)

STYLES = {
    "free": Style(color="grey42"),
    "obstacle": Style(color="grey70"),
    "source": Style(color="green", bold=True),
    "destination": Style(color="red", bold=True),
    "path": Style(color="yellow", bold=True),
    "trail": Style(color="cyan"),
    "robot": Style(color="magenta", bold=True),
    "other": Style(color="bright_magenta"),
    "place": Style(color="bright_blue", bold=True),
    "leg": Style(color="blue", bold=True),
}
CURSOR = Style(reverse=True)


@dataclass(frozen=True)
class Overlay:
    """What is drawn over the course: a path, a robot and its trail, other robots, a job's legs."""

    path: dict[Cell, Direction]
    robot: tuple[Cell, Direction] | None
    trail: frozenset[Cell]
    others: dict[Cell, Direction] = field(default_factory=dict)
    legs: dict[Cell, Direction] = field(default_factory=dict)


#: A zoomed-out view's overlay glyphs by block, and what they were made for (zoom, course revision, overlay).
_Marks = tuple[tuple[int, int, "Overlay"], dict[tuple[int, int], tuple[str, Style]]]
#: Its shades by block row, and the (zoom, course revision) they were made for.
_Shades = tuple[tuple[int, int], list[list[str]]]


def _moves(cells: list[Cell] | None) -> dict[Cell, Direction]:
    """Each cell of a path and the move out of it."""
    if not cells or len(cells) < 2:
        return {}
    return dict(zip(cells[:-1], cells_to_directions(cells), strict=True))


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
        Binding("minus", "zoom(1)", "Zoom out", show=False),
        Binding("plus,equals_sign", "zoom(-1)", "Zoom in", show=False),
        Binding("0", "fit", "Whole map", show=False),
        Binding("full_stop", "centre", "Centre", show=False),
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
        self.zoom = 1
        """Cells a side of each character block (:data:`ZOOMS`)."""
        self._fitted = False
        self._marks: _Marks | None = None
        self._shades: _Shades | None = None
        self._sync_size()

    # -- state --------------------------------------------------------------------------------
    def _sync_size(self) -> None:
        z = self.zoom
        self.virtual_size = Size(math.ceil(self.draft.cols / z) * CELL_W, math.ceil(self.draft.rows / z))

    def course_changed(self) -> None:
        """Redraw after the draft changed (size included); keeps the cursor on the grid."""
        self._sync_size()
        r, c = self.cursor
        self.cursor = (min(r, self.draft.rows - 1), min(c, self.draft.cols - 1))
        self.refresh()

    def _set_overlay(self, new: Overlay) -> None:
        if new != self.overlay:
            self.overlay = new
            self.refresh()

    def set_path(self, cells: list[Cell] | None) -> None:
        """Overlay ``cells`` (a path), or nothing."""
        o = self.overlay
        self._set_overlay(Overlay(_moves(cells), o.robot, o.trail, o.others, o.legs))

    def set_robot(self, robot: tuple[Cell, Direction] | None, trail: list[Cell]) -> None:
        """Overlay the robot and its driven trail."""
        o = self.overlay
        self._set_overlay(Overlay(o.path, robot, frozenset(trail), o.others, o.legs))

    def set_others(self, robots: list[tuple[Cell, Direction]]) -> None:
        """Overlay the other robots heard on the broker."""
        o = self.overlay
        self._set_overlay(Overlay(o.path, o.robot, o.trail, dict(robots), o.legs))

    def set_legs(self, cells: list[Cell] | None) -> None:
        """Overlay the watched robot's job: its legs, one after another, as one route."""
        o = self.overlay
        self._set_overlay(Overlay(o.path, o.robot, o.trail, o.others, _moves(cells)))

    # -- zoom and view --------------------------------------------------------------------------
    def set_zoom(self, zoom: int) -> None:
        """Show ``zoom`` x ``zoom`` cells per character block, keeping the cursor in view."""
        zoom = min(ZOOMS, key=lambda z: abs(z - zoom))
        if zoom != self.zoom:
            self.zoom = zoom
            self._sync_size()
            self.refresh()
            self.call_after_refresh(self.centre_on, self.cursor)

    def fitting_zoom(self) -> int:
        """The closest zoom that shows the whole map in the grid's size now."""
        width, height = max(1, self.size.width), max(1, self.size.height)
        for z in ZOOMS:
            if math.ceil(self.draft.cols / z) * CELL_W <= width and math.ceil(self.draft.rows / z) <= height:
                return z
        return ZOOMS[-1]

    def centre_on(self, cell: Cell) -> None:
        """Scroll so that ``cell`` is in the middle of the view (as far as the edges allow)."""
        z = self.zoom
        x = (cell[1] // z) * CELL_W - self.size.width // 2
        y = cell[0] // z - self.size.height // 2
        self.scroll_to(max(0, x), max(0, y), animate=False, immediate=True)

    def on_resize(self) -> None:
        """At the first layout, a course larger than the view opens zoomed out to show all of it."""
        if not self._fitted and self.size.width > 0 and self.size.height > 0:
            self._fitted = True
            self.set_zoom(self.fitting_zoom())

    def action_zoom(self, step: int) -> None:
        """Zoom out (``step`` 1) or in (-1) one level."""
        i = ZOOMS.index(self.zoom) + step
        if 0 <= i < len(ZOOMS) and (step < 0 or self.zoom < self.fitting_zoom()):
            self.set_zoom(ZOOMS[i])

    def action_fit(self) -> None:
        """Show the whole map."""
        self.set_zoom(self.fitting_zoom())

    def action_centre(self) -> None:
        """Centre the view on the cursor."""
        self.centre_on(self.cursor)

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
            return _place_glyph(place), STYLES["place"]
        direction = o.path.get(cell)
        if direction is not None:
            return PATH_GLYPHS[direction], STYLES["path"]
        heading = o.others.get(cell)
        if heading is not None:
            return OTHER_GLYPHS[heading], STYLES["other"]
        direction = o.legs.get(cell)
        if direction is not None:
            return PATH_GLYPHS[direction], STYLES["leg"]
        if cell in o.trail:
            return GLYPHS["trail"], STYLES["trail"]
        return GLYPHS["free"], STYLES["free"]

    def _block_layers(self) -> tuple[dict[tuple[int, int], tuple[str, Style]], list[list[str]]]:
        """At the zoom now: each block's most telling overlay glyph, and every block's shade; each
        made again only when what it shows changed (never per line: a robot's move costs the marks,
        the course's obstacles are counted again only after an edit or a zoom)."""
        z, d, o = self.zoom, self.draft, self.overlay
        if self._shades is None or self._shades[0] != (z, d.revision):
            self._shades = ((z, d.revision), _shades(d, z))
        if self._marks is None or self._marks[0][:2] != (z, d.revision) or self._marks[0][2] is not o:
            self._marks = ((z, d.revision, o), _marks(d, o, z))
        return self._marks[1], self._shades[1]

    def render_line(self, y: int) -> Strip:
        """Draw the visible part of one row (of cells, or of blocks when zoomed out)."""
        scroll_x, scroll_y = self.scroll_offset
        row = scroll_y + y
        width = self.size.width
        z = self.zoom
        rows, cols = math.ceil(self.draft.rows / z), math.ceil(self.draft.cols / z)
        if row >= rows:
            return Strip.blank(width, self.rich_style)
        first = scroll_x // CELL_W
        last = min(cols, (scroll_x + width) // CELL_W + 1)
        segments: list[Segment] = []
        run_text: list[str] = []
        run_style: Style | None = None
        cursor_col = self.cursor[1] // z if row == self.cursor[0] // z and self.has_focus else -1
        if z > 1:
            marks, shades = self._block_layers()
            shade_row = shades[row]
        for col in range(first, last):
            if z == 1:
                text, style = self._glyph((row, col))
            else:
                shade = shade_row[col]
                text, style = marks.get((row, col)) or (
                    shade, STYLES["free"] if shade == GLYPHS["free"] else STYLES["obstacle"])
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
        z = self.zoom
        self.scroll_to_region(Region((c // z) * CELL_W, r // z, CELL_W, 1), animate=False, immediate=True)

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
        for row in {r // self.zoom for r in rows}:
            if top <= row < top + self.size.height:
                self.refresh(Region(0, row - top, self.size.width, 1))

    def action_move(self, dr: int, dc: int) -> None:
        """Move the cursor (a block at a time when zoomed out)."""
        z = self.zoom
        self.move_cursor((self.cursor[0] + dr * z, self.cursor[1] + dc * z))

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
        if what == "obstacle" and self.zoom == 1:
            self._refresh_rows(self.cursor[0])   # one cell changed: repaint its row only
        else:
            self.refresh()
        self.post_message(self.Edited(self.cursor, what))

    def block(self, cell: Cell) -> None:
        """Mark ``cell`` an obstacle (what a robot found in its way), as an edit of the operator's
        is (undone by undo; :class:`Edited` follows); CourseError where it cannot be blocked."""
        if cell in self.draft.obstacles:
            return
        self.draft.toggle_obstacle(cell)
        self.refresh()
        self.post_message(self.Edited(cell, "obstacle"))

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


def _place_glyph(name: str) -> str:
    """``◆`` and the place name's first letter (a space for one that is not a plain character)."""
    return "◆" + (name[0] if name[0].isprintable() and len(name[0].encode()) == 1 else " ")


def _shades(d: CourseDraft, z: int) -> list[list[str]]:
    """Each ``z`` x ``z`` block's glyph by the share of it that is blocked (past the edge counts)."""
    counts: dict[tuple[int, int], int] = {}
    for r, c in d.obstacles:
        block = (r // z, c // z)
        counts[block] = counts.get(block, 0) + 1
    shades = []
    for br in range(math.ceil(d.rows / z)):
        height = min(z, d.rows - br * z)
        line = []
        for bc in range(math.ceil(d.cols / z)):
            inside = height * min(z, d.cols - bc * z)
            share = (counts.get((br, bc), 0) + z * z - inside) / (z * z)
            line.append(next((g for at, g in SHADES if share >= at), GLYPHS["free"]))
        shades.append(line)
    return shades


def _marks(d: CourseDraft, o: Overlay, z: int) -> dict[tuple[int, int], tuple[str, Style]]:
    """The overlay's glyph in each ``z`` x ``z`` block that has one: the first in this order wins."""
    marks: dict[tuple[int, int], tuple[str, Style]] = {}

    def mark(cell: Cell, glyph: str, style: Style) -> None:
        marks.setdefault((cell[0] // z, cell[1] // z), (glyph, style))

    if o.robot is not None:
        mark(o.robot[0], ROBOT_GLYPHS[o.robot[1]], STYLES["robot"])
    for cell, heading in o.others.items():
        mark(cell, OTHER_GLYPHS[heading], STYLES["other"])
    mark(d.source, GLYPHS["source"], STYLES["source"])
    mark(d.destination, GLYPHS["destination"], STYLES["destination"])
    for cell, name in d.place_at.items():
        mark(cell, _place_glyph(name), STYLES["place"])
    for cell, direction in o.path.items():
        mark(cell, PATH_GLYPHS[direction], STYLES["path"])
    for cell, direction in o.legs.items():
        mark(cell, PATH_GLYPHS[direction], STYLES["leg"])
    for cell in o.trail:
        mark(cell, GLYPHS["trail"], STYLES["trail"])
    return marks
