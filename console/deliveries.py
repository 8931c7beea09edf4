"""Deliveries from the operator's side: stops named on a course become a job of learned legs.

Each leg is learned by the same learner and configuration as any plan (Q-learning by default) on
the course with its source and destination moved to the leg's ends; no planner's answer is used.
A leg the learner cannot finish makes the whole job fail, naming the stop.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from gridcourier.errors import CourseError
from gridcourier.grid import Cell, Course, cells_to_directions
from gridcourier.jobs import Job, Stop
from gridcourier.places import resolve_where, split_stops
from gridcourier.protocol import FleetTask, course_reference, utc_now_iso
from gridcourier.rl.course import require_solvable

#: A learner: the cells of a path from the course's source to its destination, or None.
Learner = Callable[[Course], "list[Cell] | None"]


@dataclass(frozen=True)
class StopRequest:
    """A stop asked for: what the operator wrote, the cell it names, and how to wait there."""

    where: str
    cell: Cell
    name: str | None
    wait: str = "confirm"
    wait_s: float = 0.0


def parse_wait(text: str) -> tuple[str, float]:
    """``confirm`` or a number of seconds (``30``, ``2.5``)."""
    if text.strip().lower() == "confirm":
        return "confirm", 0.0
    try:
        seconds = float(text)
    except ValueError:
        raise CourseError(f"--wait must be confirm or a number of seconds, got {text!r:.40}") from None
    if not 0 <= seconds <= 86_400:
        raise CourseError(f"--wait must be 0 to 86400 seconds, got {text!r:.40}")
    return "time", seconds


def parse_waits(text: str, stops: int) -> list[tuple[str, float]]:
    """How to wait at each of ``stops`` stops: one wait for all (``confirm``, ``30``), or one per
    stop, comma-separated (``confirm,10,0``)."""
    parts = [part.strip() for part in text.split(",")]
    if len(parts) == 1:
        return [parse_wait(parts[0])] * stops
    if len(parts) != stops:
        raise CourseError(f"--wait gives {len(parts)} waits for {stops} stops: give one for all, or one "
                          "per stop (confirm,10,0)")
    return [parse_wait(part) for part in parts]


def fleet_task_of(course: Course, stops: str, wait: str, task_id: str) -> FleetTask:
    """A fleet delivery: ``stops`` a pickup and a drop-off on ``course`` (places or ROW,COL), each
    waiting for a confirm, some seconds, or not at all (``wait``: ``confirm``, ``30``, ``0``, or one
    each: ``confirm,0``)."""
    wheres = split_stops(stops)
    if len(wheres) != 2:
        raise CourseError(f"a fleet delivery is two stops, a pickup and a drop-off; got {len(wheres)}")
    waits = [kind if kind == "confirm" else seconds or None for kind, seconds in parse_waits(wait, 2)]
    start, goal = (resolve_where(course, w, f"stop {k + 1}") for k, w in enumerate(wheres))
    return FleetTask(id=task_id, start=start, goal=goal, waits=(waits[0], waits[1]))


def stop_requests(course: Course, stops: str | Sequence[str], wait: str = "confirm") -> list[StopRequest]:
    """The stops of ``"kitchen,4,9,lab"`` (or a list of WHEREs) on ``course``, each checked, and how
    to wait at each (:func:`parse_waits`)."""
    wheres = split_stops(stops) if isinstance(stops, str) else list(stops)
    if not wheres:
        raise CourseError("a job needs at least one stop")
    waits = parse_waits(wait, len(wheres))
    names = {cell: name for name, cell in course.places}
    out = []
    for i, (where, (kind, seconds)) in enumerate(zip(wheres, waits, strict=True)):
        cell = resolve_where(course, where, f"stop {i + 1}")
        out.append(StopRequest(where, cell, names.get(cell), kind, seconds))
    return out


def plan_job(course: Course, start: Cell, requests: Sequence[StopRequest], learner: Learner, *,
             robot_id: str | None) -> Job:
    """Learn each leg (``start`` to the first stop, then stop to stop) and make the job."""
    stops: list[Stop] = []
    here = start
    for i, request in enumerate(requests):
        if request.cell == here:
            cells = [here]
        else:
            try:
                leg = require_solvable(course.with_changes(source=here, destination=request.cell))
            except CourseError:
                came_from = requests[i - 1].where if i else "the start"
                raise CourseError(f"stop {i + 1} ({request.where}) cannot be reached from {came_from} "
                                  f"{list(here)}: no path (a door narrower than the robot?)") from None
            path = learner(leg)
            if path is None:
                raise CourseError(f"the learner found no path to stop {i + 1} ({request.where}) "
                                  f"from {list(here)}")
            cells = path
        stops.append(Stop(cell=request.cell, directions=tuple(cells_to_directions(cells)), wait=request.wait,
                          wait_s=request.wait_s, name=request.name))
        here = request.cell
    _, digest = course_reference(course)
    return Job(stops=tuple(stops), start=start, robot_id=robot_id, course_digest=digest or course.digest,
               created_at=utc_now_iso())
