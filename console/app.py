"""The operator console: edit a course, train Q-learning and DQN, publish the plan, watch the robot.

Layout (80x24 and up)::

    +- header ---------------------------------------------------------------+
    | course grid (scrolls)           | [Q-learning][DQN][Result][Robot]     |
    |                                 |  the selected panel                  |
    +- status line: course, cursor, links -----------------------------------+
    +- footer: main keys ----------------------------------------------------+

Training runs in worker threads and network I/O in async workers; both only post messages
(:mod:`console.messages`) that the handlers here turn into widget updates.
"""

from __future__ import annotations

import contextlib
import importlib.util
import logging
import time
from collections.abc import Callable, Iterable
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Any

from textual import on, work
from textual.app import ComposeResult, SystemCommand
from textual.binding import Binding
from textual.containers import Horizontal, VerticalScroll
from textual.css.query import NoMatches
from textual.message import Message
from textual.screen import Screen
from textual.widgets import Footer, Header, TabbedContent, TabPane

from gridcourier.console.course_grid import CourseGrid
from gridcourier.console.fleet_panel import FleetPanel
from gridcourier.console.help_screen import HelpScreen
from gridcourier.console.jobs_app import JobsApp
from gridcourier.console.jobs_panel import JobsPanel
from gridcourier.console.links import RobotWatcher
from gridcourier.console.messages import (
    FromOutside,
    LinkChanged,
    Published,
    RobotMessage,
    TrainDone,
    TrainFailed,
    TrainProgress,
)
from gridcourier.console.operator import NotNow, Operator, run_training
from gridcourier.console.palette import palette_actions
from gridcourier.console.result_panel import ResultPanel
from gridcourier.console.robots import RobotBook
from gridcourier.console.settings import ConsoleSettings, save_settings
from gridcourier.console.settings_dialog import SettingsDialog
from gridcourier.console.status_line import StatusLine
from gridcourier.console.telemetry_panel import TelemetryPanel
from gridcourier.console.train_panel import TrainPanel
from gridcourier.errors import GridcourierError
from gridcourier.grid import Cell, Course
from gridcourier.protocol import Plan, RobotEvent, RobotReport
from gridcourier.rl.generate import random_course
from gridcourier.rl.qlearning import QConfig
from gridcourier.rl.training import Cancel, Progress, TrainResult

log = logging.getLogger(__name__)

TORCH_MISSING = "torch is not installed here, so DQN is unavailable (pip install 'gridcourier[dqn]')"


class ConsoleApp(JobsApp):
    """The gridcourier operator console."""

    TITLE = "gridcourier"
    CSS = """
    #body { height: 1fr; }
    #grid { width: 1fr; min-width: 20; border: round $primary-darken-2; }
    #grid:focus { border: round $accent; }
    #side { width: 42; }
    #side TabPane { padding: 0; }
    """
    BINDINGS = [
        Binding("1", "train('q')", "Q-learn"),
        Binding("2", "train('dqn')", "DQN"),
        Binding("p", "publish", "Publish"),
        Binding("c", "cancel", "Cancel", show=False),
        Binding("x", "robot('stop')", "Stop"),
        Binding("e", "robot('estop')", "E-stop"),
        Binding("r", "robot('resume')", "Resume", show=False),
        Binding("t", "next_robot", "Next robot", show=False),
        Binding("n", "new_course", "New", show=False),
        Binding("u", "undo", "Undo", show=False),
        Binding("y", "redo", "Redo", show=False),
        Binding("o", "settings", "Settings", show=False),
        Binding("ctrl+o", "open", "Open", show=False),
        Binding("ctrl+s", "save", "Save", show=False),
        Binding("ctrl+e", "export", "Export", show=False),
        Binding("ctrl+r", "replan", "Replan", show=False),
        Binding("g", "goto", "Go to", show=False),
        Binding("a", "new_job", "Job", show=False),
        Binding("f", "confirm", "Confirm", show=False),
        Binding("ctrl+x", "cancel_job", "Cancel job", show=False),
        Binding("question_mark", "help", "Help"),
        Binding("right_square_bracket", "tab(1)", "Tabs", key_display="[ ]"),
        Binding("left_square_bracket", "tab(-1)", "Previous tab", show=False),
        Binding("F", "follow", "Follow", show=False),
        Binding("escape", "focus_grid", "Grid", show=False),
        Binding("ctrl+q", "quit", "Quit"),
    ]

    def __init__(self, course: Course, *, settings: ConsoleSettings | None = None,
                 course_path: str | None = None, settings_path: Path | None = None,
                 clock: Callable[[], float] = time.monotonic, torch_present: bool | None = None) -> None:
        super().__init__(course, course_path)
        self.settings = settings or ConsoleSettings()
        self.settings_path = settings_path
        self.clock = clock
        if torch_present is None:
            torch_present = importlib.util.find_spec("torch") is not None
        self.dqn_unavailable = None if torch_present else TORCH_MISSING
        self.operator = Operator()
        """Results, plans and publishing: the work behind the keys."""
        self._cancels: dict[str, Cancel] = {}
        self.book = RobotBook()
        self.watcher: RobotWatcher | None = None
        self.link_text = "mqtt: not configured" if not self.settings.mqtt else "mqtt: connecting"
        self._robot_dirty = False
        self.following = False
        """Whether the grid keeps the watched robot in its middle (``F``)."""

    @property
    def results(self) -> dict[str, TrainResult]:
        """The latest result of each learner."""
        return self.operator.results

    @property
    def plan(self) -> Plan | None:
        """The last plan published."""
        return self.operator.plan

    @property
    def blob_url(self) -> str | None:
        """The blob the plan went to."""
        return self.operator.blob_url

    @property
    def publish_status(self) -> dict[str, str]:
        """Each publish target's last outcome."""
        return self.operator.publish_status

    # -- layout -------------------------------------------------------------------------------
    def compose(self) -> ComposeResult:
        """Header, grid and panels, status line, footer."""
        yield Header(show_clock=False, icon="")
        with Horizontal(id="body"):
            yield CourseGrid(self.draft, id="grid")
            with TabbedContent(id="side", initial="tab-q"):
                with TabPane("Q", id="tab-q"), VerticalScroll():
                    yield TrainPanel("q", id="panel-q")
                with TabPane("DQN", id="tab-dqn"), VerticalScroll():
                    yield TrainPanel("dqn", available=self.dqn_unavailable, id="panel-dqn")
                with TabPane("Result", id="tab-result"), VerticalScroll():
                    yield ResultPanel(id="result")
                with TabPane("Robot", id="tab-robot"), VerticalScroll():
                    yield TelemetryPanel(id="telemetry")
                with TabPane("Jobs", id="tab-jobs"), VerticalScroll():
                    yield JobsPanel(id="jobs")
                if self.settings.fleet:
                    with TabPane("Fleet", id="tab-fleet"), VerticalScroll():
                        yield FleetPanel(self.settings.fleet, id="fleet")
        yield StatusLine(id="status")
        yield Footer()

    async def _on_message(self, message: Message) -> None:
        # A training thread, the broker watcher or a publish can report while the app is closing and
        # its panels are being torn down: there is nothing left to show that on.
        if isinstance(message, FromOutside) and self._exit:
            return
        await super()._on_message(message)

    def on_mount(self) -> None:
        """Focus the grid, start watching the broker, start the telemetry redraw timer."""
        self.grid.focus()
        self._update_status()
        self.set_interval(0.25, self._redraw_robot)
        if self.settings.mqtt:
            self._start_watcher()
            if self.settings.fleet:
                self.run_worker(self._watch_fleet(), group="fleet", name="fleet", exit_on_error=False)
        if not self.dqn_unavailable:
            # Loading torch's libraries holds the GIL for a while: do it now, not when 2 is pressed.
            self.run_worker(_import_torch, thread=True, group="warm-up", exit_on_error=False)

    def panel(self, algo: str) -> TrainPanel:
        """The training panel of ``algo``."""
        return self.query_one(f"#panel-{algo}", TrainPanel)

    def _update_status(self) -> None:
        d = self.draft
        name = f" {d.name!r}" if d.name else ""
        r, c = self.grid.cursor
        place = d.place_at.get((r, c))
        here = f"[{r},{c}] {place}" if place else f"[{r},{c}]"
        parts = [f"{d.rows}x{d.cols}{name}", here, self.link_text, f"robot {self.settings.robot}"]
        if self.blob_url:
            parts.append(f"blob {self.blob_url}")
        self.query_one("#status", StatusLine).show("  ".join(parts))

    # -- course editing -----------------------------------------------------------------------
    def course_replaced(self) -> None:
        """Redraw the grid, the result (now stale) and the status after a whole-course change."""
        super().course_replaced()
        self._show_current()
        self._update_status()

    def export_layers(self) -> tuple[list[Cell], list[Cell]]:
        """The current plan's path and the watched robot's trail."""
        result = self.operator.current_result()
        view = self.watched()
        return (result.path or []) if result else [], view.trail if view else []

    @on(CourseGrid.Edited)
    def _on_edited(self, event: CourseGrid.Edited) -> None:
        self._show_current()
        self._update_status()
        if event.what == "obstacle" and self.operator.blocked(self.watched(), self.draft.obstacles):
            self.notify("an obstacle is on the robot's path: replanning from its next cell")
            self.action_replan()

    @on(CourseGrid.CursorMoved)
    def _on_cursor_moved(self) -> None:
        self._update_status()

    def action_focus_grid(self) -> None:
        """Back to the grid."""
        self.grid.focus()

    # -- training -----------------------------------------------------------------------------
    def action_train(self, algo: str, purpose: str = "train", course: Course | None = None) -> None:
        """Train ``algo`` on the current course in a worker thread."""
        panel = self.panel(algo)
        if purpose == "train":
            self.query_one("#side", TabbedContent).active = f"tab-{algo}"
        if panel.running:
            self.notify(f"{algo} is already training (c cancels)", severity="warning")
            return
        try:
            course = course or self.draft.course()
            config = panel.config()
        except GridcourierError as exc:
            panel.failed(str(exc))
            self.notify(str(exc), severity="error")
            return
        cancel = self._cancels[algo] = Cancel()
        panel.started()
        job = partial(self._train_thread, algo, course, config, cancel, purpose, self.draft.revision)
        self.run_worker(job, thread=True, group=f"train-{algo}", name=f"train-{algo}", exit_on_error=False)

    def _train_thread(self, algo: str, course: Course, config: Any, cancel: Cancel, purpose: str,
                      revision: int) -> None:
        try:
            def report(p: Progress) -> None:
                self.post_message(TrainProgress(p))

            result = run_training(algo, course, config, cancel, report)
        except GridcourierError as exc:
            self.post_message(TrainFailed(algo, str(exc)))
            return
        except Exception as exc:  # a training thread must report, not vanish
            log.exception("training %s failed", algo)
            self.post_message(TrainFailed(algo, f"{type(exc).__name__}: {exc}"))
            return
        self.post_message(TrainDone(result, purpose, revision))

    def action_cancel(self) -> None:
        """Cancel any training run."""
        running = [a for a, c in self._cancels.items() if self.panel(a).running and not c.is_set()]
        for algo in running:
            self._cancels[algo].set()
        self.notify("cancelling " + ", ".join(running) if running else "nothing is training")

    @on(TrainProgress)
    def _on_progress(self, event: TrainProgress) -> None:
        self.panel(event.progress.algo).progress(event.progress)

    @on(TrainFailed)
    def _on_failed(self, event: TrainFailed) -> None:
        self.panel(event.algo).failed(event.reason)
        self.notify(event.reason, severity="error")

    @on(TrainDone)
    def _on_done(self, event: TrainDone) -> None:
        result = event.result
        self.panel(result.algo).finished(result)
        if event.purpose == "replan":
            self._replanned(result)
            return
        self.show_result(result, trained_on=event.revision)
        if result.path is None:
            self.notify(f"{result.algo}: no path found", severity="warning")

    def show_result(self, result: TrainResult, trained_on: int | None = None) -> None:
        """Make ``result`` the current plan; ``trained_on`` is the course revision it was trained
        on (default: the current one)."""
        self.operator.record(result, self.draft.revision if trained_on is None else trained_on)
        self._show_current()
        self.query_one("#result", ResultPanel).compare(self.results)

    def _show_current(self) -> None:
        result = self.operator.current_result()
        if result is None:
            self.grid.set_path(None)
            return
        stale = self.operator.stale(result.algo, self.draft.revision)
        self.grid.set_path(None if stale else result.path)
        view = self.watched()
        heading = view.heading if view is not None and view.cell == self.draft.source else None
        self.query_one("#result", ResultPanel).show(result, stale=stale, heading=heading)

    # -- publishing ---------------------------------------------------------------------------
    def action_publish(self) -> None:
        """Publish the current plan to the broker and the blob server."""
        try:
            plan = self.operator.plan_to_publish(self.draft.revision, self.settings)
        except NotNow as exc:
            self.notify(str(exc), severity="warning")
            return
        self._publish(plan)

    @work(group="publish", exit_on_error=False)
    async def _publish(self, plan: Plan) -> None:
        self.query_one("#side", TabbedContent).active = "tab-result"
        async for outcome in self.operator.publish(plan, self.settings, self.watcher):
            self.post_message(Published(outcome.target, outcome.ok, outcome.detail))

    @on(Published)
    def _on_published(self, event: Published) -> None:
        self.query_one("#result", ResultPanel).published(self.publish_status)
        self._update_status()
        if event.ok:
            self.notify(f"published to {event.target}")
        else:
            self.notify(f"{event.target}: {event.detail} (the plan is kept; p retries)", severity="error")

    # -- replanning ---------------------------------------------------------------------------
    def action_replan(self) -> None:
        """Retrain (Q-learning) from the robot's next cell and publish a new revision of the plan."""
        try:
            course = self.operator.replan_course(self.draft.course(), self.watched())
        except GridcourierError as exc:
            self.notify(str(exc), severity="error" if self.plan is not None else "warning")
            return
        self.action_train("q", purpose="replan", course=course)

    def _replanned(self, result: TrainResult) -> None:
        try:
            plan = self.operator.replanned(result)
        except NotNow as exc:
            self.notify(str(exc), severity="error")
            return
        self.grid.set_path(result.path)
        self._publish(plan)

    # -- robots -------------------------------------------------------------------------------
    def _start_watcher(self) -> None:
        def on_message(robot: str, name: str, data: RobotReport) -> None:
            self.post_message(RobotMessage(robot, name, data))

        def on_link(connected: bool, detail: str) -> None:
            self.post_message(LinkChanged(connected, detail))

        try:
            self.watcher = RobotWatcher(self.settings.mqtt, on_message, on_link,
                                        ca_file=self.settings.ca_file or None)
        except GridcourierError as exc:
            self.link_text = f"mqtt: {exc}"
            return
        self.run_worker(self.watcher.run(), group="watch", name="watch", exclusive=True, exit_on_error=False)

    @on(LinkChanged)
    def _on_link(self, event: LinkChanged) -> None:
        was = self.link_text
        self.link_text = "mqtt: connected" if event.connected else "mqtt: OFFLINE (retrying)"
        if not event.connected:
            # nothing can be heard from the robots now; each announces itself again on reconnect
            for view in self.book.robots.values():
                view.online = False
            self._robot_dirty = True
        if was != self.link_text and not event.connected:
            self.notify(f"broker lost: {event.detail}", severity="warning")
        self._update_status()

    @on(RobotMessage)
    def _on_robot_message(self, event: RobotMessage) -> None:
        msg = event.data
        self.book.apply(event.robot_id, msg, self.clock())
        if event.robot_id == self.settings.robot:
            bad = ("plan_rejected", "fault", "job_rejected", "lost")
            if isinstance(msg, RobotEvent) and msg.event in bad:
                hint = ""
                if msg.event == "plan_rejected" and "plan starts at" in (msg.reason or ""):
                    hint = " (ctrl+r replans from where the robot is)"
                self.notify(f"{event.robot_id}: {msg.event}: {msg.reason}{hint}", severity="error")
            if isinstance(msg, RobotEvent) and msg.event == "arrived_at":
                then = "f confirms" if msg.waiting == "confirm" else "it goes on after its wait"
                self.notify(f"{event.robot_id} arrived at {msg.place} (stop {(msg.stop or 0) + 1} of "
                            f"{msg.stops}): {then}")
            if isinstance(msg, RobotEvent) and msg.event == "arrived":
                self.notify(f"{event.robot_id} arrived at {list(msg.cell) if msg.cell else '?'}")
            if isinstance(msg, RobotEvent) and msg.event == "stuck":
                self._robot_stuck(event.robot_id, msg)
            self._robot_dirty = True

    def _robot_stuck(self, robot_id: str, msg: RobotEvent) -> None:
        """The watched robot has been held up by something in its way for ``stuck_s``: where that
        is on our plan's path, it becomes an obstacle of the draft, and the edit replans round it
        (the robot gives way to a new plan from the cell it stands on)."""
        text = f"{robot_id} is stuck: {msg.reason}"
        where = msg.to
        if where is None or not self.operator.blocked(self.watched(), {where}):
            self.notify(text, severity="warning")
            return
        try:
            self.grid.block(where)
        except GridcourierError as exc:
            self.notify(f"{text}; {exc}", severity="warning")
            return
        self.notify(f"{text}: cell {list(where)} marked as an obstacle (u undoes it)", severity="warning")

    def _redraw_robot(self) -> None:
        # NoMatches: the panels are not composed yet, or are being torn down at exit
        with contextlib.suppress(NoMatches):
            self._redraw_robot_now()

    def _redraw_robot_now(self) -> None:
        view = self.watched()
        self.query_one("#telemetry", TelemetryPanel).show(view, self.clock(), len(self.book.robots) - 1
                                                           if view else len(self.book.robots))
        self.query_one("#jobs", JobsPanel).show(view, self.sent_jobs, self.clock(), self.sent_tasks)
        if self._robot_dirty:
            self._robot_dirty = False
            robot = (view.cell, view.heading) if view and view.cell is not None and view.heading is not None \
                else None
            self.grid.set_robot(robot, view.trail if view else [])
            self.grid.set_others([(v.cell, v.heading) for rid, v in self.book.robots.items()
                                  if rid != self.settings.robot and v.online and v.cell is not None
                                  and v.heading is not None
                                  and 0 <= v.cell[0] < self.draft.rows and 0 <= v.cell[1] < self.draft.cols])
            running = view.job.job_id if view is not None and view.job is not None else None
            sent = next((s for s in reversed(self.sent_jobs) if s.job_id == running), None)
            self.grid.set_legs(list(sent.route) if sent else self.fleet_route() or None)
            if self.following and robot is not None:
                self.grid.centre_on(robot[0])

    def action_tab(self, step: int) -> None:
        """The previous (-1) or next (1) panel tab: Q, DQN, Result, Robot, Jobs."""
        tabs = self.query_one("#side", TabbedContent)
        ids = [pane.id for pane in tabs.query(TabPane) if pane.id]
        now = ids.index(tabs.active) if tabs.active in ids else 0
        tabs.active = ids[(now + step) % len(ids)]

    def action_follow(self) -> None:
        """Keep the watched robot in the middle of the grid, or stop doing so."""
        self.following = not self.following
        self.notify("following the robot" if self.following else "no longer following the robot")
        self._robot_dirty = True
        self._redraw_robot_now()

    def action_next_robot(self) -> None:
        """Watch the next robot seen on the broker."""
        ids = self.book.ids()
        if not ids:
            self.notify("no robots seen yet")
            return
        i = ids.index(self.settings.robot) + 1 if self.settings.robot in ids else 0
        self.settings = replace(self.settings, robot=ids[i % len(ids)])
        self._robot_dirty = True
        self._redraw_robot_now()
        self._update_status()
        self.query_one("#side", TabbedContent).active = "tab-robot"

    def action_robot(self, command: str) -> None:
        """Send ``stop``, ``estop`` or ``resume`` to the watched robot."""
        self._command(command)

    @work(group="command", exit_on_error=False)
    async def _command(self, command: str) -> None:
        if not self.settings.mqtt:
            self.notify(f"cannot send {command}: no broker configured (o)", severity="error")
            return
        await self.send_to_robot(command)

    def jobs_changed(self) -> None:
        """Show the jobs view."""
        self.query_one("#side", TabbedContent).active = "tab-jobs"
        self._redraw_robot()

    def learner_config(self) -> QConfig:
        """The Q panel's configuration."""
        config = self.panel("q").config()
        if not isinstance(config, QConfig):
            raise GridcourierError("the Q-learning panel's configuration is not a Q-learning one")
        return config

    # -- settings, help, palette --------------------------------------------------------------
    def action_settings(self) -> None:
        """Edit the connection settings."""

        def done(new: ConsoleSettings | None) -> None:
            if new is None:
                return
            old, self.settings = self.settings, new
            try:
                where = save_settings(new, self.settings_path)
                self.notify(f"settings saved to {where}")
            except OSError as exc:
                self.notify(f"settings applied but not saved: {exc}", severity="warning")
            self.operator.settings_changed(old, new)
            if new.mqtt != old.mqtt:
                self.workers.cancel_group(self, "watch")
                self.watcher = None
                self.link_text = "mqtt: connecting" if new.mqtt else "mqtt: not configured"
                if new.mqtt:
                    self._start_watcher()
            self._update_status()

        self.push_screen(SettingsDialog(self.settings), done)

    def action_help(self) -> None:
        """Show every key."""
        self.push_screen(HelpScreen())

    def get_system_commands(self, screen: Screen[Any]) -> Iterable[SystemCommand]:
        """Every console action in the command palette."""
        yield from super().get_system_commands(screen)
        for title, help_text, callback in palette_actions(self):
            yield SystemCommand(title, help_text, callback)


def _import_torch() -> None:
    from gridcourier.rl.dqn import torch_available

    torch_available()


def default_course() -> Course:
    """The course the console opens with when none is given."""
    return random_course(10, 14, 0.2, seed=1, name="sample")
