"""``gridcourier fleet watch``: a fleet coordinator's robots, live, on the map (Textual).

Every robot is drawn where the coordinator's retained state has it; the one picked shows its
released segment (the path it may drive now) and its horizon (planned, not yet released, drawn
as a route beyond). The status line says whom the picked robot waits for, its task, and the task
queue. Keys: t the next robot, - + 0 zoom, q quit. Robot ids and task ids come from the broker
and are shown literally.
"""

from __future__ import annotations

from rich.text import Text
from textual import work
from textual.app import App, ComposeResult
from textual.widgets import Footer, Static

from gridcourier.console.course_grid import CourseGrid
from gridcourier.console.editing import CourseDraft
from gridcourier.console.fleet_panel import robot_doing
from gridcourier.console.fleet_view import MAP_BINDINGS, MAP_CSS, MapKeys, course_of
from gridcourier.console.links import watch_fleet
from gridcourier.console.literal import literal
from gridcourier.fleet.instance import Graph
from gridcourier.grid import Direction, direction_between
from gridcourier.protocol import FleetRobot, FleetState


def heading(robot: FleetRobot) -> Direction:
    """The way a robot drives next (up when nothing is planned for it)."""
    ahead = (robot.released or robot.horizon)[:1]
    return direction_between(robot.cell, ahead[0]) if ahead else Direction.UP


class FleetWatchApp(MapKeys, App[None]):
    BINDINGS = [*MAP_BINDINGS]
    CSS = MAP_CSS

    def __init__(self, graph: Graph, url: str, fleet: str = "fleet", *, ca_file: str | None = None) -> None:
        super().__init__()
        self.graph = graph
        self.url = url
        self.fleet = fleet
        self.ca_file = ca_file
        self.state: FleetState | None = None
        self.picked: str | None = None
        self.link = "connecting"
        self.dropped = 0
        """states naming cells off this map"""
        self.grid = CourseGrid(CourseDraft(course_of(graph, None)), id="grid")
        self.grid.can_focus = False

    def compose(self) -> ComposeResult:
        yield Static(id="status")
        yield self.grid
        yield Footer()

    def on_mount(self) -> None:
        self.show()
        self.listen()

    @work(exclusive=True)
    async def listen(self) -> None:
        """The coordinator's states as they come (the worker posts nothing: it runs on this loop)."""
        await watch_fleet(self.url, self.fleet, self.take, self.linked, ca_file=self.ca_file)

    def linked(self, up: bool, where: str) -> None:
        self.link = "connected" if up else f"broker lost ({literal(where, oneline=True, limit=80)})"
        self.show()

    def take(self, state: FleetState) -> None:
        """A new state; one that names a cell off this map is the wrong map's, and is dropped."""
        free = self.graph.index
        for robot in state.robots.values():
            if any(c not in free for c in (robot.cell, *robot.released, *robot.horizon)):
                self.dropped += 1
                return
        self.state = state
        if self.picked not in state.robots:
            self.picked = next(iter(sorted(state.robots)), None)
        self.show()

    def show(self) -> None:
        state, picked = self.state, self.picked
        head = f"fleet {literal(self.fleet, oneline=True, limit=40)} · {self.link}"
        if state is None or picked is None:
            self.grid.set_others([])
            self.query_one("#status", Static).update(Text(f"{head} · no state yet"))
            return
        self.grid.set_others([(r.cell, heading(r)) for name, r in state.robots.items() if name != picked])
        robot = state.robots[picked]
        self.grid.set_robot((robot.cell, heading(robot)), [])
        self.grid.set_path([robot.cell, *robot.released] if robot.released else None)
        beyond = robot.released[-1] if robot.released else robot.cell
        self.grid.set_legs([beyond, *robot.horizon] if robot.horizon else None)
        what = robot_doing(robot)
        task = f", task {literal(robot.task, oneline=True, limit=40)}" if robot.task else ", idle"
        line = (f"{head} · {len(state.robots)} robots · tasks {state.tasks_open} open "
                f"({state.tasks_waiting} waiting), {state.tasks_done} done · "
                f"{literal(picked, oneline=True, limit=40)}: {what}{task}")
        self.query_one("#status", Static).update(Text(line))

    def action_next_robot(self) -> None:
        if self.state is None or not self.state.robots:
            return
        names = sorted(self.state.robots)
        at = names.index(self.picked) if self.picked in names else -1
        self.picked = names[(at + 1) % len(names)]
        self.grid.centre_on(self.state.robots[self.picked].cell)
        self.show()

