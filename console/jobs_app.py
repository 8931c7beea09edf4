"""The deliveries side of the console: go to a place, plan and send a job, confirm, cancel; with
a fleet, deliveries given to it and the fleet's view (the Fleet tab, the watched robot's route).

A base class of :class:`console.app.ConsoleApp` (as :mod:`console.course_files` is), so the app
module keeps to training, publishing and robots. Legs are learned in a worker thread with the
Q-learning panel's configuration; the job goes out on an async worker; both only post messages.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import uuid
from collections.abc import Callable
from functools import partial
from itertools import pairwise
from typing import Any

from textual import work
from textual.css.query import NoMatches
from textual.message import Message

from gridcourier.console.course_files import CourseFilesApp
from gridcourier.console.deliveries import StopRequest, fleet_task_of, plan_job, stop_requests
from gridcourier.console.fleet_panel import FleetPanel
from gridcourier.console.job_dialog import JobDialog
from gridcourier.console.jobs_panel import SentJob, SentTask
from gridcourier.console.links import (
    PublishError,
    RobotWatcher,
    fleet_task,
    publish_job,
    send_command,
    watch_fleet,
)
from gridcourier.console.path_dialog import PathDialog
from gridcourier.console.robots import RobotBook, RobotView
from gridcourier.console.settings import ConsoleSettings
from gridcourier.errors import GridcourierError
from gridcourier.grid import Cell, Course, directions_to_cells
from gridcourier.jobs import Job
from gridcourier.places import resolve_where
from gridcourier.protocol import FleetState, FleetTask
from gridcourier.rl.qlearning import QConfig

log = logging.getLogger(__name__)

#: How long the console follows a task it gave a fleet (a delivery may wait hours for its confirms).
FOLLOW_TASK_S = 8 * 3600.0


class JobPlanned(Message):
    """Every leg of a job was learned; the job is ready to send."""

    def __init__(self, job: Job, stops: tuple[str, ...]) -> None:
        super().__init__()
        self.job = job
        self.stops = stops


class JobFailed(Message):
    """A job could not be planned or sent."""

    def __init__(self, reason: str) -> None:
        super().__init__()
        self.reason = reason


def job_route(job: Job) -> list[Cell]:
    """The cells ``job`` drives through, leg after leg, from its start."""
    route = [job.start]
    for i, stop in enumerate(job.stops):
        route.extend(directions_to_cells(job.leg_start(i), stop.directions)[1:])
    return route


class JobsApp(CourseFilesApp):
    """Places and deliveries."""

    settings: ConsoleSettings
    book: RobotBook
    watcher: RobotWatcher | None
    clock: Callable[[], float]
    _robot_dirty: bool

    def __init__(self, course: Course, course_path: str | None) -> None:
        super().__init__(course, course_path)
        self.sent_jobs: list[SentJob] = []
        """Jobs sent from this console, oldest first."""
        self.sent_tasks: list[SentTask] = []
        """Deliveries given to the fleet from this console, oldest first."""
        self.fleet_state: FleetState | None = None
        """The fleet coordinator's newest retained state (with a fleet given)."""
        self.fleet_link = "connecting"
        self._last_job = ("", "confirm")

    def watched(self) -> RobotView | None:
        """The robot being watched, if it has been seen."""
        return self.book.robots.get(self.settings.robot)

    def jobs_changed(self) -> None:
        """Hook: redraw the jobs view."""

    def learner_config(self) -> QConfig:
        """Hook: the Q-learning configuration legs are learned with (the Q panel's)."""
        return QConfig()

    # -- places ---------------------------------------------------------------------------------
    def action_goto(self) -> None:
        """Move the cursor to a place (by name) or a cell (ROW,COL)."""

        def chosen(where: str | None) -> None:
            if not where:
                return
            try:
                cell = resolve_where(self.draft.snapshot(), where)
            except GridcourierError as exc:
                self.notify(str(exc), severity="warning")
                return
            self.grid.move_cursor(cell)
            self.grid.focus()

        self.push_screen(PathDialog("Go to a place or ROW,COL"), chosen)

    # -- jobs -------------------------------------------------------------------------------------
    def _job_start(self, course: Course) -> Cell:
        """Where the job begins: the watched robot's cell (if it is a free cell), else the source."""
        view = self.watched()
        if view is not None and view.cell is not None and course.is_free(view.cell):
            return view.cell
        return course.source

    def action_new_job(self) -> None:
        """Ask for stops and a wait; learn the legs; send the job to the watched robot (with a
        fleet: give the pickup and the drop-off to the fleet, which picks the robot)."""
        if not self.settings.mqtt:
            self.notify("cannot send a job: no broker configured (o)", severity="error")
            return

        def chosen(answer: tuple[str, str] | None) -> None:
            if answer is None:
                return
            self._last_job = answer
            if self.settings.fleet:
                try:
                    task = fleet_task_of(self.draft.course(), answer[0], answer[1], uuid.uuid4().hex[:16])
                except GridcourierError as exc:
                    self.notify(str(exc), severity="error")
                    return
                self._give_fleet(task, answer[0])
                return
            try:
                course = self.draft.course()
                requests = stop_requests(course, answer[0], answer[1])
                config = self.learner_config()
            except GridcourierError as exc:
                self.notify(str(exc), severity="error")
                return
            start = self._job_start(course)
            self.notify(f"learning {len(requests)} legs from {list(start)}")
            work = partial(self._plan_thread, course, start, requests, config, self.settings.robot)
            self.run_worker(work, thread=True, group="job", name="plan-job", exit_on_error=False)

        self.push_screen(JobDialog(list(self.draft.places), *self._last_job), chosen)

    def _plan_thread(self, course: Course, start: Cell, requests: list[StopRequest], config: QConfig,
                     robot: str) -> None:
        from gridcourier.rl import qlearning

        def learn(leg: Course) -> list[Cell] | None:
            result, _ = qlearning.train(leg, config)
            return result.path

        try:
            job = plan_job(course, start, requests, learn, robot_id=robot)
        except GridcourierError as exc:
            self.post_message(JobFailed(str(exc)))
            return
        except Exception as exc:  # a planning thread must report, not vanish
            log.exception("planning a job failed")
            self.post_message(JobFailed(f"{type(exc).__name__}: {exc}"))
            return
        self.post_message(JobPlanned(job, tuple(r.where for r in requests)))

    def on_job_planned(self, event: JobPlanned) -> None:
        """Send the planned job."""
        self._send_job(event.job, event.stops)

    def on_job_failed(self, event: JobFailed) -> None:
        """Say why."""
        self.notify(f"job not sent: {event.reason}", severity="error")

    @work(group="job-send", exit_on_error=False)
    async def _send_job(self, job: Job, stops: tuple[str, ...]) -> None:
        robot = job.robot_id or self.settings.robot
        try:
            await publish_job(job, self.settings.mqtt, robot, timeout_s=5.0,
                              ca_file=self.settings.ca_file or None)
        except (PublishError, GridcourierError) as exc:
            self.notify(f"job NOT sent: {exc}", severity="error")
            return
        self.sent_jobs.append(SentJob(job.job_id, robot, stops, sum(len(s.directions) for s in job.stops),
                                      self.clock(), tuple(job_route(job))))
        del self.sent_jobs[:-50]
        self.notify(f"job of {len(job.stops)} stops sent to {robot}")
        self.jobs_changed()

    @work(group="fleet-task", exit_on_error=False)
    async def _give_fleet(self, task: FleetTask, stops: str) -> None:
        """Give ``task`` to the fleet and follow what the coordinator says of it until it is done."""
        entry = SentTask(task.id, self.settings.fleet, stops)
        self.sent_tasks.append(entry)
        del self.sent_tasks[:-50]
        heard = asyncio.Event()

        def said(event: dict[str, Any]) -> None:
            name = str(event.get("event"))
            heard.set()
            if name == "task_rejected":
                entry.status = f"refused: {str(event.get('reason', ''))[:200]}"
                self.notify(f"fleet {entry.fleet} refused the delivery: {event.get('reason', '')!s:.200}",
                            severity="error")
            else:
                entry.status = name.removeprefix("task_")
            if event.get("robot") is not None:
                entry.robot = str(event["robot"])[:64]
            self.jobs_changed()

        follow = asyncio.ensure_future(fleet_task(self.settings.mqtt, entry.fleet, task,
                                                  ("task_done", "task_rejected"), timeout_s=FOLLOW_TASK_S,
                                                  ca_file=self.settings.ca_file or None, on_event=said))
        answered = asyncio.ensure_future(heard.wait())
        self.jobs_changed()
        try:  # a first word within 5 s, else a warning (the broker's refusal is said as it comes)
            await asyncio.wait({follow, answered}, timeout=5.0, return_when=asyncio.FIRST_COMPLETED)
            if not heard.is_set() and not follow.done():
                self.notify(f"fleet {entry.fleet} has not answered (is fleet serve running on this broker?)",
                            severity="warning")
            await follow
        except (PublishError, GridcourierError) as exc:
            entry.status = f"NOT sent: {exc}"
            self.notify(f"delivery NOT given to fleet {entry.fleet}: {exc}", severity="error")
            self.jobs_changed()
        finally:
            follow.cancel()
            answered.cancel()

    # -- the fleet's view (with a fleet given) -------------------------------------------------
    async def _watch_fleet(self) -> None:
        """Follow the fleet coordinator's retained state for the Fleet tab."""

        def state(got: FleetState) -> None:
            self.fleet_state = got
            self._show_fleet()

        def link(connected: bool, detail: str) -> None:
            self.fleet_link = "connected" if connected else "OFFLINE (retrying)"
            self._show_fleet()

        await watch_fleet(self.settings.mqtt, self.settings.fleet, state, link,
                          ca_file=self.settings.ca_file or None)

    def fleet_route(self) -> list[Cell]:
        """The watched robot's released moves, then its horizon, as its fleet's coordinator has them
        (drawn as its route); nothing when they leave this course or do not join up."""
        state = self.fleet_state
        robot = state.robots.get(self.settings.robot) if state is not None else None
        if robot is None or not (robot.released or robot.horizon):
            return []
        cells = [robot.cell, *robot.released, *robot.horizon]
        inside = all(0 <= r < self.draft.rows and 0 <= c < self.draft.cols for r, c in cells)
        steps = all(abs(a[0] - b[0]) + abs(a[1] - b[1]) == 1 for a, b in pairwise(cells))
        return cells if inside and steps else []

    def _show_fleet(self) -> None:
        self._robot_dirty = True  # its route on the grid
        with contextlib.suppress(NoMatches):
            self.query_one("#fleet", FleetPanel).show(self.fleet_state, self.fleet_link, self.settings.robot)

    def action_confirm(self) -> None:
        """Confirm the stop the watched robot's job (or fleet task) waits at."""
        view = self.watched()
        job = view.job if view is not None else None
        if job is None and view is not None and view.waiting == "confirm":  # a fleet robot
            self._job_command("confirm", None, None)
            return
        if job is None or job.waiting != "confirm":
            self.notify("the robot is not waiting for a confirmation", severity="warning")
            return
        self._job_command("confirm", job.job_id, job.stop)

    def action_cancel_job(self) -> None:
        """Cancel the watched robot's current job."""
        view = self.watched()
        if view is None or view.job is None:
            self.notify("the robot has no job", severity="warning")
            return
        self._job_command("cancel", view.job.job_id, None)

    @work(group="command", exit_on_error=False)
    async def _job_command(self, name: str, job_id: str | None, stop: int | None) -> None:
        await self.send_to_robot(name, job_id=job_id, stop=stop)

    async def send_to_robot(self, name: str, *, job_id: str | None = None, stop: int | None = None) -> None:
        """Send command ``name`` to the watched robot and say how it went: on the watcher's
        connection, or, with that down, at once on one of its own (then with the robot's answer)."""
        robot = self.settings.robot
        try:
            if self.watcher is not None and self.watcher.connected:
                await self.watcher.command(robot, name, job_id=job_id, stop=stop)
                self.notify(f"{name} sent to {robot}")
                return
            answer = await send_command(self.settings.mqtt, robot, name, timeout_s=2.0, job_id=job_id,
                                        stop=stop, ca_file=self.settings.ca_file or None)
        except (PublishError, GridcourierError) as exc:
            self.notify(f"{name} NOT sent: {exc}", severity="error")
            return
        if answer is None:
            self.notify(f"{name} sent to {robot}, but it did not answer (offline, or another robot id?)",
                        severity="error")
        elif answer.event == "command_accepted":
            self.notify(f"{name} taken by {robot}")
        else:
            self.notify(f"{robot} refused {name}: {answer.reason}", severity="error")
