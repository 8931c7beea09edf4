"""``gridcourier fleet show``: a fleet solution on its map, stepping through time (Textual).

Every robot is drawn where it is at the current step (pointing the way it moves next); the one
picked is the console's robot, its path ahead drawn and its trail behind. Keys: left/right a step,
home/end the first/last step, space plays and pauses, t the next robot (as in the console), - + 0
zoom.
"""

from __future__ import annotations

from typing import Any

from rich.text import Text
from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.widgets import Footer, Static

from gridcourier.console.course_grid import CourseGrid
from gridcourier.console.editing import CourseDraft
from gridcourier.errors import FleetError
from gridcourier.fleet.instance import Cell, Graph
from gridcourier.grid import Course, Direction, cells_to_directions

PLAY_S = 0.25


def course_of(graph: Graph, first: list[Cell] | None) -> Course:
    """The map as a course to draw (its ends: the first robot's start and goal, where it has two)."""
    obstacles = frozenset((r, c) for r in range(graph.rows) for c in range(graph.cols)
                          if (r, c) not in graph.index)
    if graph.size < 2:
        raise FleetError(f"{graph.name or 'the map'} has fewer than two free cells: nothing to show")
    ends = [first[0], first[-1]] if first and first[0] != first[-1] else graph.cells[:2]
    return Course(rows=graph.rows, cols=graph.cols, source=ends[0], destination=ends[1],
                  obstacles=obstacles, name=graph.name)


#: The keys of a fleet on its map (here and in ``fleet watch``): the next robot, zoom, quit.
MAP_BINDINGS = [
    Binding("t", "next_robot", "Next robot"),
    Binding("minus", "zoom(1)", "Zoom out", show=False),
    Binding("plus,equals_sign", "zoom(-1)", "Zoom in", show=False),
    Binding("0", "fit", "Whole map", show=False),
    Binding("q,ctrl+q", "quit", "Quit"),
]

#: A status line over the map.
MAP_CSS = "#status { height: 1; } CourseGrid { height: 1fr; }"


class MapKeys:
    """Zoom and whole-map for an app that shows a fleet on its ``grid``."""

    grid: CourseGrid

    def action_zoom(self, step: int) -> None:
        self.grid.action_zoom(step)

    def action_fit(self) -> None:
        self.grid.action_fit()


class FleetApp(MapKeys, App[None]):
    BINDINGS = [
        Binding("right,l", "step(1)", "Step"),
        Binding("left,h", "step(-1)", "Back"),
        Binding("home", "jump(0)", "Start", show=False),
        Binding("end", "jump(-1)", "End", show=False),
        Binding("space", "play", "Play/pause"),
        *MAP_BINDINGS,
    ]
    CSS = MAP_CSS

    def __init__(self, graph: Graph, solution: dict[str, Any]) -> None:
        super().__init__()
        self.paths: list[list[Cell]] = solution["paths"]
        self.ids: list[str] = solution["ids"]
        self.solution = solution
        self.span = max((len(p) - 1 for p in self.paths), default=0)
        self.t = 0
        self.picked = 0
        self.playing = False
        self._headings = [self._ways(p) for p in self.paths]
        course = course_of(graph, self.paths[0] if self.paths else None)
        self.grid = CourseGrid(CourseDraft(course), id="grid")
        self.grid.can_focus = False  # a view: its keys (editing, the cursor) are not this app's

    def compose(self) -> ComposeResult:
        yield Static(id="status")
        yield self.grid
        yield Footer()

    def on_mount(self) -> None:
        self.set_interval(PLAY_S, self._tick)
        self.show()

    def where(self, i: int, t: int) -> Cell:
        path = self.paths[i]
        return path[min(t, len(path) - 1)]

    def heading(self, i: int, t: int) -> Direction:
        """The way robot ``i`` moves next from step ``t`` (else the way it last moved; else up)."""
        ways = self._headings[i]
        return ways[min(t, len(ways) - 1)]

    @staticmethod
    def _ways(path: list[Cell]) -> list[Direction]:
        ways: list[Direction | None] = [None] * len(path)
        ahead: Direction | None = None
        for n in range(len(path) - 2, -1, -1):
            if path[n + 1] != path[n]:
                ahead = cells_to_directions([path[n], path[n + 1]])[0]
            ways[n] = ahead
        behind = Direction.UP
        out = []
        for n, way in enumerate(ways):
            if n and path[n] != path[n - 1]:
                behind = cells_to_directions([path[n - 1], path[n]])[0]
            out.append(way if way is not None else behind)
        return out

    def show(self) -> None:
        t = self.t
        others = [(self.where(i, t), self.heading(i, t)) for i in range(len(self.paths)) if i != self.picked]
        self.grid.set_others(others)
        if self.paths:
            path = self.paths[self.picked]
            here = min(t, len(path) - 1)
            self.grid.set_robot((path[here], self.heading(self.picked, t)), path[:here + 1])
            self.grid.set_path(path[here:])
        s = self.solution
        ratio = (f" ({s['sum_of_costs'] / s['lower_bound']:.3f}x the lower bound)"
                 if s.get("lower_bound") and isinstance(s.get("sum_of_costs"), int) else "")
        cost = f"sum of costs {s['sum_of_costs']}{ratio}" if "sum_of_costs" in s else ""
        picked = f"robot {self.ids[self.picked]}" if self.paths else "no robots"
        line = Text(f"step {t}/{self.span} · {len(self.paths)} robots · {picked} · {cost}"
                    f"{' · playing' if self.playing else ''}")
        self.query_one("#status", Static).update(line)

    def _tick(self) -> None:
        if self.playing:
            if self.t >= self.span:
                self.playing = False
            else:
                self.t += 1
            self.show()

    def action_step(self, by: int) -> None:
        self.t = max(0, min(self.span, self.t + by))
        self.show()

    def action_jump(self, to: int) -> None:
        self.t = self.span if to < 0 else 0
        self.show()

    def action_play(self) -> None:
        if self.t >= self.span:
            self.t = 0
        self.playing = not self.playing
        self.show()

    def action_next_robot(self) -> None:
        if self.paths:
            self.picked = (self.picked + 1) % len(self.paths)
            self.grid.centre_on(self.where(self.picked, self.t))
            self.show()
