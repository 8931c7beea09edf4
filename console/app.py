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
import os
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
from textual.screen import Screen
from textual.widgets import Footer, Header, TabbedContent, TabPane

from console.course_files import CourseFilesApp
from console.course_grid import CourseGrid
from console.help_screen import HelpScreen
from console.links import PublishError, RobotWatcher, publish_blob, publish_mqtt
from console.messages import LinkChanged, Published, RobotMessage, TrainDone, TrainFailed, TrainProgress
from console.palette import palette_actions
from console.result_panel import ResultPanel
from console.robots import RobotBook, RobotView
from console.settings import ConsoleSettings, save_settings
from console.settings_dialog import SettingsDialog
from console.status_line import StatusLine
from console.telemetry_panel import TelemetryPanel
from console.train_panel import TrainPanel
from gridcourier.errors import GridcourierError
from gridcourier.grid import Cell, Course, cells_to_directions, directions_to_cells
from gridcourier.protocol import Plan, utc_now_iso
from gridcourier.signing import load_key, sign
from rl.generate import random_course
from rl.training import Cancel, Progress, TrainResult

log = logging.getLogger(__name__)

#: Most progress reports a training thread posts per second (the rest are dropped, not queued).
PROGRESS_HZ = 20.0
TORCH_MISSING = "torch is not installed here, so DQN is unavailable (pip install 'gridcourier[dqn]')"


class ConsoleApp(CourseFilesApp):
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
        Binding("question_mark", "help", "Help"),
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
        self.results: dict[str, TrainResult] = {}
        self._trained_on: dict[str, int] = {}
        self.current: str | None = None
        """The learner whose result is the current plan."""
        self._cancels: dict[str, Cancel] = {}
        self.plan: Plan | None = None
        """The last plan published (its id and revision carry over to replans)."""
        self.blob_url: str | None = None
        """The blob the plan went to (POST once, PUT after)."""
        self.publish_status: dict[str, str] = {}
        self.book = RobotBook()
        self.watcher: RobotWatcher | None = None
        self.link_text = "mqtt: not configured" if not self.settings.mqtt else "mqtt: connecting"
        self._robot_dirty = False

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
        yield StatusLine(id="status")
        yield Footer()

    def on_mount(self) -> None:
        """Focus the grid, start watching the broker, start the telemetry redraw timer."""
        self.grid.focus()
        self._update_status()
        self.set_interval(0.25, self._redraw_robot)
        if self.settings.mqtt:
            self._start_watcher()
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
        parts = [f"{d.rows}x{d.cols}{name}", f"[{r},{c}]", self.link_text, f"robot {self.settings.robot}"]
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
        result = self.results.get(self.current or "")
        view = self.watched()
        return (result.path or []) if result else [], view.trail if view else []

    @on(CourseGrid.Edited)
    def _on_edited(self, event: CourseGrid.Edited) -> None:
        self._show_current()
        self._update_status()
        if event.what == "obstacle" and self._plan_blocked():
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
        last = [0.0]

        def report(p: Progress) -> None:
            now = time.perf_counter()
            if now - last[0] >= 1.0 / PROGRESS_HZ:
                last[0] = now
                self.post_message(TrainProgress(p))

        try:
            if algo == "q":
                from rl import qlearning

                result, _ = qlearning.train(course, config, on_progress=report, cancel=cancel)
            else:
                from rl import dqn

                result, _ = dqn.train(course, config, on_progress=report, cancel=cancel)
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
        self._trained_on[result.algo] = self.draft.revision if trained_on is None else trained_on
        self.results[result.algo] = result
        self.current = result.algo
        self._show_current()
        self.query_one("#result", ResultPanel).compare(self.results)

    def _stale(self, algo: str) -> bool:
        return self._trained_on.get(algo) != self.draft.revision

    def _show_current(self) -> None:
        result = self.results.get(self.current or "")
        if result is None:
            self.grid.set_path(None)
            return
        stale = self._stale(result.algo)
        self.grid.set_path(None if stale else result.path)
        view = self.watched()
        heading = view.heading if view is not None and view.cell == self.draft.source else None
        self.query_one("#result", ResultPanel).show(result, stale=stale, heading=heading)

    # -- publishing ---------------------------------------------------------------------------
    def action_publish(self) -> None:
        """Publish the current plan to the broker and the blob server."""
        result = self.results.get(self.current or "")
        if result is None or result.path is None:
            self.notify("no plan to publish: train first (1 or 2)", severity="warning")
            return
        if self._stale(result.algo):
            self.notify("the course changed since training: retrain before publishing", severity="warning")
            return
        if not (self.settings.mqtt or self.settings.jsonblob):
            self.notify("nowhere to publish: set a broker or jsonblob URL (o)", severity="warning")
            return
        course = result.course  # not stale: the course as it is now, validated when training began
        directions = tuple(cells_to_directions(result.path))
        self.plan = Plan(directions=directions, robot_id=self.settings.robot, course=course,
                         start=course.source, heading=directions[0] if directions else None,
                         algo=result.algo, created_at=utc_now_iso())
        self._publish(self.plan)

    @work(group="publish", exit_on_error=False)
    async def _publish(self, plan: Plan) -> None:
        self.query_one("#side", TabbedContent).active = "tab-result"
        if self.settings.key_file:
            try:
                plan = sign(plan, load_key(self.settings.key_file))
            except GridcourierError as exc:
                self.post_message(Published("signing", False, str(exc)))
                return
        if self.settings.mqtt:
            try:
                if self.watcher is not None and self.watcher.connected:
                    await self.watcher.publish_plan(plan, self.settings.robot)
                else:
                    await publish_mqtt(plan, self.settings.mqtt, self.settings.robot,
                                       ca_file=self.settings.ca_file or None)
                self.post_message(Published("mqtt", True, f"plan {plan.plan_id[:8]} r{plan.revision} "
                                                          f"retained for {self.settings.robot}"))
            except (PublishError, GridcourierError) as exc:
                self.post_message(Published("mqtt", False, str(exc)))
        if self.settings.jsonblob:
            try:
                url = await publish_blob(plan, self.blob_url or self.settings.jsonblob,
                                         token=os.environ.get("GRIDCOURIER_BLOB_TOKEN") or None)
                self.blob_url = url
                self.post_message(Published("jsonblob", True, url))
            except (PublishError, GridcourierError) as exc:
                self.post_message(Published("jsonblob", False, str(exc)))

    @on(Published)
    def _on_published(self, event: Published) -> None:
        self.publish_status[event.target] = ("ok " if event.ok else "FAILED ") + event.detail
        self.query_one("#result", ResultPanel).published(self.publish_status)
        self._update_status()
        if event.ok:
            self.notify(f"published to {event.target}")
        else:
            self.notify(f"{event.target}: {event.detail} (the plan is kept; p retries)", severity="error")

    # -- replanning ---------------------------------------------------------------------------
    def _plan_blocked(self) -> bool:
        """Whether the watched robot is driving our plan and the course now blocks it."""
        view, plan = self.watched(), self.plan
        if view is None or plan is None or view.state != "driving" or view.plan_id != plan.plan_id:
            return False
        cells = directions_to_cells(plan.start_cell, plan.directions)
        return any(cell in self.draft.obstacles for cell in cells)

    def action_replan(self) -> None:
        """Retrain (Q-learning) from the robot's next cell and publish a new revision of the plan."""
        view = self.watched()
        if self.plan is None or view is None or view.cell is None:
            self.notify("nothing to replan: publish a plan to a robot first", severity="warning")
            return
        start = view.next_cell or view.cell
        try:
            course = self.draft.course().with_changes(source=start)
        except GridcourierError as exc:
            self.notify(f"cannot replan from {list(start)}: {exc}", severity="error")
            return
        self.action_train("q", purpose="replan", course=course)

    def _replanned(self, result: TrainResult) -> None:
        if result.path is None or self.plan is None:
            self.notify("replanning found no path", severity="error")
            return
        directions = tuple(cells_to_directions(result.path))
        # result.course is the edited course with the source moved to the robot's next cell: the
        # course the path was learned on, so it fits it even if the draft changed meanwhile
        self.plan = replace(self.plan, directions=directions, revision=self.plan.revision + 1,
                            course=result.course, start=result.course.source,
                            heading=None, algo=result.algo, created_at=utc_now_iso())
        self.grid.set_path(result.path)
        self._publish(self.plan)

    # -- robots -------------------------------------------------------------------------------
    def _start_watcher(self) -> None:
        def on_message(robot: str, name: str, data: Any) -> None:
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
        self.book.apply(event.robot_id, event.name, event.data, self.clock())
        if event.robot_id == self.settings.robot:
            if event.name == "event" and event.data.get("event") in ("plan_rejected", "fault"):
                self.notify(f"{event.robot_id}: {event.data.get('event')}: {event.data.get('reason')}",
                            severity="error")
            if event.name == "event" and event.data.get("event") == "arrived":
                self.notify(f"{event.robot_id} arrived at {event.data.get('cell')}")
            self._robot_dirty = True

    def watched(self) -> RobotView | None:
        """The robot being watched, if it has been seen."""
        return self.book.robots.get(self.settings.robot)

    def _redraw_robot(self) -> None:
        # NoMatches: the panels are not composed yet, or are being torn down at exit
        with contextlib.suppress(NoMatches):
            self._redraw_robot_now()

    def _redraw_robot_now(self) -> None:
        view = self.watched()
        self.query_one("#telemetry", TelemetryPanel).show(view, self.clock(), len(self.book.robots) - 1
                                                           if view else len(self.book.robots))
        if self._robot_dirty:
            self._robot_dirty = False
            robot = (view.cell, view.heading) if view and view.cell is not None and view.heading is not None \
                else None
            self.grid.set_robot(robot, view.trail if view else [])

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
        if self.watcher is None:
            self.notify(f"cannot send {command}: no broker configured (o)", severity="error")
            return
        try:
            await self.watcher.command(self.settings.robot, command)
        except (PublishError, GridcourierError) as exc:
            self.notify(str(exc), severity="error")
            return
        self.notify(f"{command} sent to {self.settings.robot}")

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
            if new.jsonblob != old.jsonblob:
                self.blob_url = None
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
    from rl.dqn import torch_available

    torch_available()


def default_course() -> Course:
    """The course the console opens with when none is given."""
    return random_course(10, 14, 0.2, seed=1, name="sample")
