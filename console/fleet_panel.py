"""The console's Fleet tab: what the fleet coordinator says of every robot and of its tasks.

Shown when the console is given a fleet (``console --fleet NAME``): the coordinator's retained
state (``gridcourier-fleet/<name>/state``), a line a robot (its cell, how many moves it has
released and planned, whom it waits for, its task; a robot at a stop that waits for a confirm,
or out of the fleet, says so) and the task queue. Ids come from the broker and are shown literally.
"""

from __future__ import annotations

from textual.app import ComposeResult
from textual.containers import Vertical
from textual.widgets import Static

from gridcourier.console.literal import literal
from gridcourier.protocol import FleetRobot, FleetState

#: Robots listed (the rest are counted).
SHOWN = 30


def robot_doing(robot: FleetRobot) -> str:
    """What a fleet robot does now, as the coordinator says: out, at a stop, waiting, or driving."""
    if robot.failed:
        return "out (an obstacle)"
    if robot.confirm:
        return "at a stop, waits for a confirm"
    if robot.waits_for:
        return f"waits for {literal(robot.waits_for, oneline=True, limit=40)}"
    return f"{len(robot.released)} released, {len(robot.horizon)} planned"


def describe_fleet(fleet: str, state: FleetState | None, link: str, watched: str | None = None) -> str:
    """The tab's text: the fleet, its tasks, then a line a robot (the watched one first)."""
    name = literal(fleet, oneline=True, limit=40)
    if state is None:
        return f"fleet {name}: no state from its coordinator yet ({link})"
    lines = [f"fleet {name}: {len(state.robots)} robots; tasks {state.tasks_open} open "
             f"({state.tasks_waiting} waiting), {state.tasks_done} done",
             f"coordinator's state of {literal(state.ts or '?', oneline=True, limit=40)} ({link})", ""]
    ids = sorted(state.robots, key=lambda r: (r != watched, r))
    for robot_id in ids[:SHOWN]:
        robot = state.robots[robot_id]
        task = f", task {literal(robot.task, oneline=True, limit=24)}" if robot.task else ""
        mark = ">" if robot_id == watched else " "
        lines.append(f"{mark}{literal(robot_id, oneline=True, limit=32)} at {list(robot.cell)}: "
                     f"{robot_doing(robot)}{task}")
    if len(ids) > SHOWN:
        lines.append(f" ... and {len(ids) - SHOWN} more")
    return "\n".join(lines)


class FleetPanel(Vertical):
    """The fleet coordinator's view of its robots."""

    DEFAULT_CSS = """
    FleetPanel { height: auto; padding: 0 1; }
    FleetPanel #fleet-status { height: auto; }
    """

    def __init__(self, fleet: str, *, id: str | None = None) -> None:
        super().__init__(id=id)
        self.fleet = fleet

    def compose(self) -> ComposeResult:
        """One text block."""
        yield Static(describe_fleet(self.fleet, None, "connecting"), id="fleet-status", markup=False)

    def show(self, state: FleetState | None, link: str, watched: str | None) -> None:
        """Redraw."""
        self.query_one("#fleet-status", Static).update(describe_fleet(self.fleet, state, link, watched))
