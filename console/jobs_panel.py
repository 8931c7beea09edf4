"""The jobs view: what the watched robot is delivering, what this console sent, what has ended."""

from __future__ import annotations

from dataclasses import dataclass

from textual.app import ComposeResult
from textual.containers import Vertical
from textual.widgets import Static

from gridcourier.console.literal import literal
from gridcourier.console.robots import RobotView
from gridcourier.grid import Cell


@dataclass(frozen=True)
class SentJob:
    """A job this console planned and sent."""

    job_id: str
    robot_id: str
    stops: tuple[str, ...]
    """Each stop as the operator named it."""
    moves: int
    at: float
    """Console clock time it was sent."""
    route: tuple[Cell, ...] = ()
    """Every cell of its legs, one after another (drawn on the grid while it runs)."""


@dataclass
class SentTask:
    """A delivery this console gave a fleet coordinator, and what the coordinator said of it since."""

    task_id: str
    fleet: str
    stops: str
    """The pickup and the drop-off as the operator named them."""
    status: str = "sent"
    """``sent``, ``queued``, ``done``, ``refused: ...``, ``NOT sent: ...``"""
    robot: str | None = None
    """The robot that did it (the coordinator names it when it is done)."""


def _short(job_id: str) -> str:
    return literal(job_id[:12], oneline=True)


def describe_jobs(view: RobotView | None, sent: list[SentJob], now: float,
                  tasks: list[SentTask] | None = None) -> str:
    """The panel's text."""
    lines = []
    job = view.job if view is not None else None
    if view is None:
        lines.append("no robot seen yet")
    elif job is None and view.waiting == "confirm":  # a fleet robot at a stop of its task
        lines.append(f"{literal(view.robot_id, oneline=True, limit=64)}: at a fleet task's stop")
        lines.append("WAITING for confirmation (f confirms)")
    elif job is None:
        lines.append(f"{literal(view.robot_id, oneline=True, limit=64)}: no job")
    else:
        place = literal(job.place, oneline=True, limit=40)
        lines.append(f"{literal(view.robot_id, oneline=True, limit=64)}: job {_short(job.job_id)}")
        lines.append(f"stop {job.stop + 1} of {job.stops}: {place}")
        if job.waiting == "confirm":
            lines.append("WAITING for confirmation (f confirms)")
        elif job.waiting == "time":
            lines.append(f"waiting {job.wait_left_s or 0:.0f} s more")
        else:
            lines.append(f"driving there ({view.state})")
        if job.queued:
            lines.append(f"{job.queued} more job{'s' if job.queued > 1 else ''} queued on the robot")
    ended = {job_id: event for job_id, event, _ in (view.jobs_ended if view else ())}
    mine = [j for j in sent if view is None or j.robot_id == view.robot_id]
    if mine:
        lines.append("")
        lines.append("sent from here:")
        for j in mine[-8:]:
            if j.job_id in ended:
                status = ended[j.job_id].removeprefix("job_")
            elif job is not None and job.job_id == j.job_id:
                status = "current"
            else:
                status = "queued"
            stops = literal(" > ".join(j.stops), oneline=True, limit=40)
            lines.append(f" {_short(j.job_id)} {status:9} {stops} ({j.moves} moves, {now - j.at:.0f}s ago)")
    if tasks:
        lines.append("")
        lines.append(f"given to fleet {literal(tasks[-1].fleet, oneline=True, limit=40)}:")
        for t in tasks[-8:]:
            by = f" by {literal(t.robot, oneline=True, limit=40)}" if t.robot else ""
            lines.append(f" {_short(t.task_id)} {literal(t.stops, oneline=True, limit=40)}: "
                         f"{literal(t.status, oneline=True, limit=80)}{by}")
    lines.append("")
    lines.append("a new job  f confirm  ctrl+x cancel job")
    return "\n".join(lines)


class JobsPanel(Vertical):
    """The robot's deliveries."""

    DEFAULT_CSS = """
    JobsPanel { height: auto; padding: 0 1; }
    JobsPanel #jobs-status { height: auto; }
    """

    def compose(self) -> ComposeResult:
        """One text block."""
        yield Static(describe_jobs(None, [], 0.0), id="jobs-status", markup=False)

    def show(self, view: RobotView | None, sent: list[SentJob], now: float,
             tasks: list[SentTask] | None = None) -> None:
        """Redraw."""
        self.query_one("#jobs-status", Static).update(describe_jobs(view, sent, now, tasks))
