"""The robot service: one TaskGroup of plan intake, executor, encoder-PID, telemetry, state, links.

::

    MQTT plan / blob poll --> submit_plan --> pending --> executor --> controller.execute(move)
    MQTT cmd -------------> command (stop, resume, estop)                    |
    telemetry (10 Hz), state (1 Hz, retained), events (QoS 1)  <-------------+
    encoder-PID loop (50 Hz), systemd watchdog (pinged while the loop is healthy)

Safety: the motors stop on SIGTERM/SIGINT (the TaskGroup is cancelled and every loop that drives
them stops them in ``finally``), on any task failure, on e-stop and on a stall.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections import OrderedDict, deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from datetime import datetime
from pathlib import Path
from typing import Any

from gridcourier.decoder import Move
from gridcourier.grid import Cell, Direction
from gridcourier.protocol import (
    Command,
    Plan,
    RobotEvent,
    RobotState,
    Telemetry,
    parse_time,
    utc_now_iso,
)
from gridcourier.runtime.commands import CommandDesk
from gridcourier.runtime.config import RuntimeConfig
from gridcourier.runtime.hardware.hardware import Clock, Hardware
from gridcourier.runtime.jobs.job_store import JobStore
from gridcourier.runtime.jobs.jobs import JobRunner
from gridcourier.runtime.jobs.refusals import Refusals
from gridcourier.runtime.jobs.state_store import SavedState, StateStore
from gridcourier.runtime.link.intake import PlanChecker
from gridcourier.runtime.link.plan_intake import PlanIntake
from gridcourier.runtime.link.releases import Releases
from gridcourier.runtime.link.systemd import notify, watchdog_interval_s
from gridcourier.runtime.link.vda5050 import VdaVehicle
from gridcourier.runtime.motion.control import DriveController, EStopError, StallError
from gridcourier.runtime.motion.drive import Progress, execute_plan
from gridcourier.runtime.motion.fusion import Lost
from gridcourier.runtime.motion.odometry import Pose
from gridcourier.runtime.motion.wallmap import WallField
from gridcourier.runtime.relocation import Relocation
from gridcourier.signing import load_key

log = logging.getLogger(__name__)

#: How often the state is looked at for a change to publish (seconds).
STATE_LOOK_S = 0.1

#: Signature of the sink for outgoing messages: (topic name, JSON payload, QoS, retain).
Publish = Callable[[str, str, int, bool], None]


class RobotService(PlanIntake, Relocation, CommandDesk):
    """The robot: takes plans and commands, drives, and reports.

    It builds no link: the composition root (:mod:`gridcourier.launch.robot`) hands it ``publish``
    (the sink for everything it reports) and feeds it through :meth:`on_mqtt` and
    :meth:`submit_document`.
    """

    def __init__(self, config: RuntimeConfig, hardware: Hardware, clock: Clock, *,
                 publish: Publish | None = None, store: StateStore | None = None,
                 saved: SavedState | None = None, checker: type[PlanChecker] = PlanChecker,
                 walls: WallField | None = None) -> None:
        """``store`` and ``saved``: the state file, already read (else read here when configured);
        ``checker``: where plan documents are checked (a process of their own by default);
        ``walls``: the robot's map of its floor, to localise on with its range sensors."""
        self.walls = walls
        self.config = config
        self.hw = hardware
        self.clock = clock
        self.cell: Cell = config.start_cell
        self.next_cell: Cell = self.cell
        """Where the robot is at its next cell boundary: a new plan must start there."""
        self.heading = Direction(config.start_heading)
        self.controller = self._controller()
        self.state = "idle"
        self.plan: Plan | None = None
        self.move_index = 0
        self.moves_total = 0
        self.fault: str | None = None
        self.course = config.course
        """The robot's own course: it wins over anything a plan claims."""
        self._pending: Plan | None = None
        self._gives_way = False
        """The plan being driven is the robot's own (not a coordinator's): held up, it gives way."""
        self._committed: Cell | None = None
        """Where the robot was committed to stop before something held it up (``next_cell`` is
        then where it stands)."""
        self._pending_offset = 0
        self._wake = asyncio.Event()
        # Plan documents wait here, a few at most, to be parsed and checked off the control loop.
        self._incoming: deque[tuple[bytes | Any, str]] = deque()
        self._intake_wake = asyncio.Event()
        self._checking = False
        self.dropped = 0
        """Plan documents dropped unread since the last report: they came faster than they could be
        checked (a flood); reported in one ``plan_rejected`` event once the intake catches up."""
        # Highest revision taken of each recent plan id (bounded): a redelivered revision is
        # ignored, an older one is rejected as a replay.
        self._revisions: OrderedDict[str, int] = OrderedDict()
        self._stop_requested = False
        self._link_down_since: float | None = None
        """When (``clock``) the commands' connection went down; None while it is up, or with no link."""
        self.link_problem: str | None = None
        """Why the robot stopped and takes no plan: its commands' connection is down too long."""
        self._link_changed = asyncio.Event()
        self._relocation: tuple[Command, Cell] | None = None
        """a ``relocate`` being carried out (its scan and search)"""
        self._relocation_wake = asyncio.Event()
        self._restate = False
        self.publish: Publish = publish or (lambda *_: None)
        # The latest events, newest last; bounded, since the service runs for months.
        self.events: deque[dict[str, Any]] = deque(maxlen=1000)
        self._key = load_key(config.plan_key_file) if config.plan_key_file else None
        self._checker = checker(self._key, self.course)
        self._latest_created: datetime | None = None
        """``created_at`` of the newest plan taken: an older plan with another id is a replay."""
        self._resume: SavedState | None = None
        self.fault_from_state: str | None = None
        """Why the saved position cannot be believed; plans wait for ``resume`` until it is cleared."""
        self.store = store
        if self.store is None and config.state_file:
            self.store = StateStore(config.state_file)
            saved = self.store.load()
        # Saves fsync, which can take tens of ms on an SD card: they run on one thread of their own
        # (in order), never on the event loop that also runs the 50 Hz encoder-PID task.
        self._writer = ThreadPoolExecutor(1, thread_name_prefix="state") if self.store else None
        if self._key is not None and self.store is None:
            log.warning("plans must be signed, but there is no state file: after a restart this robot "
                        "cannot tell a replayed signed plan from a new one (set state_file)")
        self._restore(saved)
        self.refusals = Refusals(Path(config.state_file + ".refused") if config.state_file else None,
                                 self._in_writer)
        """Plans and jobs refused, by what they are: never taken when they come again."""
        self.releases = Releases(self)
        """Moves a fleet coordinator released (a robot without a fleet never hears of one)."""
        self.vda: VdaVehicle | None = None
        """The VDA 5050 vehicle interface, when ``vda5050`` names this robot (its link's ``publish``
        is wired by the composition root)."""
        if config.vda5050:
            manufacturer, serial = config.vda5050_identity
            self.vda = VdaVehicle(self, manufacturer, serial,
                                  visualization_hz=config.vda5050_visualization_hz,
                                  state_interval_s=config.state_interval_s)
        job_store = JobStore(config.state_file) if config.state_file else None
        self.jobs = JobRunner(self, clock, job_store, self._writer, self._checker.check_job)
        """The delivery queue: jobs of stops, each leg driven as a plan."""
        self.jobs.resume_leg(saved)

    # -- what the job runner needs (runtime.jobs.jobs.JobHost) ---------------------------------------
    @property
    def robot_id(self) -> str:
        """This robot's id."""
        return self.config.robot_id

    @property
    def in_fleet(self) -> bool:
        """Whether a fleet coordinator or a VDA 5050 master drives this robot now (it takes no plan
        or job of its own)."""
        return self.releases.epoch is not None or (self.vda is not None and self.vda.active)

    @property
    def latest_created(self) -> datetime | None:
        """``created_at`` of the newest plan taken (older jobs and plans are replays)."""
        return self._latest_created

    def report(self, event: str, **fields: Any) -> None:
        """Publish an event (and keep it in :attr:`events`)."""
        self._event(event, **fields)

    def halt(self) -> None:
        """Stop the motors and drop the plan, and be idle (a job's cancel)."""
        self._halt_now()
        if self.state not in ("estop", "fault", "lost"):
            self.state = "idle"

    def stop_now(self, reason: str) -> None:
        """Halt now, dropping the plan (not latched): ``stopped`` until a resume or a new plan."""
        self._halt_now()
        self.state = "stopped"
        self._event("stopped", reason=reason)

    def _controller(self) -> DriveController:
        """The encoder-PID controller, its pose at the robot's cell and heading, the button wired."""
        controller = DriveController(self.hw, self.clock, self.config.drive,
                                     start=Pose.at(self.cell, self.heading), sensors=self.config.sensors,
                                     walls=self.walls)
        controller.on_button = lambda: self._latch_estop("estop button")
        controller.on_blocked = self._blocked
        return controller

    def _blocked(self, what: str) -> None:
        """Something in the way holds the robot up (``blocked``, then ``stuck`` after ``stuck_s``, so a
        console, a job or a coordinator can replan), or the way is ``clear`` again."""
        controller = self.controller
        front = controller.front_m
        seen = "the front range sensor is silent" if front is None else f"something {front:.2f} m ahead"
        if what == "clear":
            if self._committed is not None:  # held no more: committed where it was before
                self.next_cell, self._committed = self._committed, None
            self._event(what, cell=self.cell, reason="the way is clear")
            return
        if what == "blocked" and self._gives_way:
            standing = controller.standing_cell()
            if standing is not None and self.course is not None and self.course.is_free(standing):
                # a plan that replaces this one starts where the robot can stop now
                self._committed, self.next_cell = self.next_cell, standing
        where = controller.obstruction_cell()
        on_course = where is not None and self.course is not None and self.course.in_bounds(where)
        self._event(what, cell=self.cell, reason=seen, to=where if on_course else None)

    def _restore(self, saved: SavedState | None) -> None:
        """Take the cell, heading and plan progress of the last run."""
        if saved is None:
            return
        # what was taken before is remembered whatever happened to the position (replays)
        if saved.plan_id is not None and saved.revision is not None:
            self._revisions[saved.plan_id] = saved.revision
        self._latest_created = parse_time(saved.created_at)
        if self.course is not None and not self.course.is_free(saved.cell):
            self.fault_from_state = (f"the saved position {list(saved.cell)} is not a free cell of this "
                                     f"robot's course: place the robot at {list(self.cell)} and send resume")
            self.state, self.fault = "fault", self.fault_from_state
            log.error("%s", self.fault_from_state)
            return
        self.cell = self.next_cell = saved.cell
        self.heading = Direction(saved.heading)
        self.controller = self._controller()
        if saved.plan_id is not None and saved.revision is not None and not saved.finished:
            self._resume = saved
        log.info("restored state: at %s facing %s, plan %s %d/%d directions done", list(self.cell),
                 self.heading.name, saved.plan_id, saved.done, saved.moves)

    def _in_writer(self, write: Callable[[], None]) -> None:
        """Run ``write`` on the writer thread, after every save queued before it."""
        if self._writer is not None:
            self._writer.submit(_logged, write)

    def _save(self, plan: Plan, done: int, finished: bool) -> None:
        """Queue the state after ``done`` directions of ``plan`` for writing."""
        if self._writer is None or self.store is None:
            return
        state = SavedState(cell=self.cell, heading=int(self.heading), plan_id=plan.plan_id,
                           revision=plan.revision, done=done, moves=self.moves_total,
                           created_at=plan.created_at, finished=finished, robot_id=self.config.robot_id)
        self._writer.submit(_write_state, self.store, state)

    async def on_mqtt(self, name: str, payload: bytes, retained: bool = False) -> None:
        """Handle a message from the robot's ``plan``, ``job`` or ``cmd`` topic; ``retained``: the
        broker kept it from before this connection (it comes again at every reconnect)."""
        if name == "cmd":
            self.on_command(payload, retained)
        elif not payload:
            return  # a cleared retained plan or job
        elif name == "release":
            self.releases.on_payload(payload, retained)
        elif retained and self.store is None:
            # nothing on disk says whether this robot drove it already: it would be driven again
            # after every restart
            reason = (f"a retained {name} is not taken by a robot without a state file: it cannot "
                      f"tell a {name} it drove before a restart from a new one (set state_file)")
            log.warning("%s", reason)
            self._event("plan_rejected" if name == "plan" else "job_rejected", source="mqtt", reason=reason)
        elif name == "plan":
            self.submit_payload(payload, "mqtt")
        elif name == "job":
            self.jobs.submit_payload(payload)

    # -- the tasks ---------------------------------------------------------------------------
    async def run(self, extra: list[Any] | None = None) -> None:
        """Run every task until cancelled; the motors are stopped however it ends."""
        try:
            # the plan checker's process first (a second on a Pi), so the first plan does not wait
            # for it; the motors are still at rest, and no link is up yet
            if self._checker.needs_start:
                await asyncio.to_thread(self._checker.start)
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self.controller.run(), name="encoder-pid")
                tg.create_task(self._executor(), name="executor")
                tg.create_task(self._intake(), name="intake")
                tg.create_task(self._telemetry(), name="telemetry")
                tg.create_task(self._state_loop(), name="state")
                tg.create_task(self.jobs.run(), name="jobs")
                tg.create_task(self._link_guard(), name="link-guard")
                tg.create_task(self._relocator(), name="relocate")
                interval = watchdog_interval_s()
                if interval:
                    tg.create_task(self._watchdog(interval), name="watchdog")
                if self.vda is not None:
                    tg.create_task(self.vda.run(), name="vda5050")
                for coro in extra or []:
                    tg.create_task(coro)
                notify("READY=1")
                log.info("robot %s ready at %s facing %s", self.config.robot_id, list(self.cell),
                         self.heading.name)
        finally:
            self.hw.stop()
            notify("STOPPING=1")
            self._checker.close()
            if self._writer is not None:
                self._writer.shutdown(wait=True)  # the last state reaches the disk before exit

    async def _executor(self) -> None:
        while True:
            await self._wake.wait()
            self._wake.clear()
            if self._pending is None or self.state in ("estop", "lost"):
                continue  # a plan waits for resume
            plan, self._pending = self._pending, None
            await self._drive(plan, self._pending_offset)

    async def _drive(self, plan: Plan, offset: int) -> None:
        """Drive ``plan``, whose first ``offset`` directions were done before a restart."""
        self.plan, self.state, self.fault = plan, "driving", None
        self._stop_requested = False
        self.moves_total, self.move_index = offset + len(plan.directions), offset
        self._save(plan, offset, finished=False)
        fleet = plan.plan_id == self.releases.epoch  # released moves: each one's start is reported
        vda = self.vda if self.vda is not None and plan.plan_id == self.vda.plan_id else None
        # a plan of its own gives way when held up (a coordinator's moves never: it has reserved
        # the cells ahead, and replans itself)
        self._gives_way = own = not fleet and vda is None
        self._committed = None

        def moved(p: Progress) -> None:
            self.cell, self.heading = p.cell, p.heading
            done = offset + p.move_index + (1 if p.move is Move.FORWARD else 0)
            self._save(plan, done, finished=False)
            if p.move is Move.FORWARD:
                self.move_index = done
                self._event("move_done", plan_id=plan.plan_id, move=done - 1, cell=p.cell)
                if fleet:
                    self.releases.moved(done - 1, p.cell)
                if vda is not None:
                    vda.moved(p.cell)

        def interrupted() -> bool:
            return self._pending is not None or self._stop_requested

        def gives_way() -> bool:
            # only once it has offered where it stands (blocked: next_cell), which a replacement
            # plan was checked from (a robot without a course offers none)
            return self._committed is not None and interrupted()

        def begin(cell: Cell, heading: Direction) -> None:
            if fleet and cell != self.cell:
                self._event("move_start", plan_id=plan.plan_id, move=self.move_index, from_cell=self.cell,
                            to=cell)
            if vda is not None:  # an edge's maxSpeed holds while the robot drives it
                self.controller.speed_factor = vda.speed_factor(cell) if cell != self.cell else 1.0
            self.next_cell = cell

        try:
            try:
                # a coordinator counts one move in flight at a time: fleet robots commit to one
                # cell ahead (at 0.30 m cells that costs no speed; at 0.10 m they slow at each)
                _, _, completed = await execute_plan(self.controller, plan.directions, self.cell,
                                                     self.heading, moved, interrupted, begin,
                                                     max_ahead=None if own else 1,
                                                     give_way=gives_way if own else None)
            finally:
                self.controller.speed_factor = 1.0  # every plan starts at the robot's own speeds
        except EStopError:
            self.next_cell = self.cell
            self._save(plan, self.move_index, finished=True)
            self.jobs.plan_ended(plan, False, self.move_index)
            return  # the stop or e-stop command has set the state (and a resume may follow it)
        except StallError as exc:
            self.next_cell = self.cell
            self._save(plan, self.move_index, finished=True)
            self.state, self.fault = "fault", str(exc)
            self.releases.forget()
            self._event("fault", reason=str(exc), plan_id=plan.plan_id)
            self.jobs.plan_ended(plan, False, self.move_index)
            return
        except Lost as exc:  # the motors are at zero; the estimate cannot be believed
            self.next_cell = self.cell
            self._save(plan, self.move_index, finished=True)
            where = f"put the robot on cell {list(self.cell)} facing {self.heading.name} and send resume"
            self.state, self.fault = "lost", f"{exc}; {where}"[:500]
            self.releases.forget()
            self._event("lost", reason=self.fault, plan_id=plan.plan_id, cell=self.cell)
            self.jobs.plan_ended(plan, False, self.move_index)
            return
        if not completed:
            log.info("plan %s replaced or stopped at %s", plan.plan_id, list(self.cell))
            self.jobs.plan_ended(plan, False, self.move_index)
            self._wake.set()
            return
        self.state = "idle"
        self._save(plan, self.moves_total, finished=True)
        self._event("arrived", plan_id=plan.plan_id, revision=plan.revision, cell=self.cell,
                    heading=self.heading)
        self.jobs.plan_ended(plan, True, self.moves_total)

    async def _telemetry(self) -> None:
        period = 1.0 / self.config.telemetry_hz
        next_t = self.clock.now()
        while True:
            next_t += period
            await self.clock.sleep_until(next_t)
            self.publish("telemetry", self.telemetry().to_json(), 0, False)

    async def _state_loop(self) -> None:
        """The retained ``state``: at once when it changes (looked at every 0.1 s), else as a
        heartbeat every ``state_interval_s``; and the same news for ``systemctl status``."""
        last: dict[str, Any] | None = None
        beat = next_t = self.clock.now()
        while True:
            current = self.status()
            fields, now = current.fields(), self.clock.now()
            changed = fields != last
            if changed or self._restate or now - beat >= self.config.state_interval_s:
                self._restate = False
                if changed:
                    notify(f"STATUS={self.summary()}")
                last, beat = fields, now
                self.publish("state", replace(current, ts=utc_now_iso()).to_json(), 1, True)
            next_t += STATE_LOOK_S
            await self.clock.sleep_until(next_t)

    def committed_in(self, cells: list[Cell]) -> int:
        """How many of ``cells`` (the cells ahead, in order) the robot must still drive before it
        can stop: a motion forward is committed to ``next_cell``, one or more cells on."""
        if self.next_cell == self.cell or self.next_cell not in cells:
            return 0
        return cells.index(self.next_cell) + 1

    def restate(self) -> None:
        """Send the retained state at the next look (a new broker connection: it may not hold it)."""
        self._restate = True

    def summary(self) -> str:
        """One line for ``systemctl status``: what the robot is doing."""
        where = f"at [{self.cell[0]}, {self.cell[1]}]"
        if self.state == "driving":
            return f"driving move {self.move_index + 1} of {self.moves_total}, {where}"
        if self.state in ("fault", "lost"):
            return f"{self.state}: {self.fault}"[:200]
        if self.state == "estop":
            return f"e-stop {where}; resume to go on"
        status = self.jobs.status_fields()
        if status.get("waiting") == "confirm":
            return f"job: waiting for a confirmation at {status['place']}, {where}"[:200]
        if status.get("waiting") == "time":
            return f"job: waiting {status.get('wait_left_s', 0):.0f} s at {status['place']}, {where}"[:200]
        return f"{self.state} {where}"

    async def _watchdog(self, interval_s: float) -> None:
        period = 1.0 / self.config.drive.loop_hz
        while True:
            await asyncio.sleep(interval_s)
            healthy = self.controller.healthy_at
            if healthy is not None and self.clock.now() - healthy < 5 * period:
                notify("WATCHDOG=1")
            else:
                log.warning("control loop not healthy: watchdog not pinged")

    # -- reports -----------------------------------------------------------------------------
    def telemetry(self) -> Telemetry:
        """The fast-changing numbers."""
        c = self.controller
        sigma = c.estimator.sigma()
        return Telemetry(robot_id=self.config.robot_id, ts=utc_now_iso(), t=round(self.clock.now(), 3),
                         state=self.state,
                         cell=self.cell, next_cell=self.next_cell, heading=self.heading,
                         pose=(round(c.pose.x, 4), round(c.pose.y, 4),
                               round(math.degrees(c.pose.heading_rad), 2)),
                         ticks=(c.ticks[0], c.ticks[1]), duty=(round(c.duty[0], 3), round(c.duty[1], 3)),
                         speed_ticks_s=(round(c.speed[0], 2), round(c.speed[1], 2)),
                         pid_error=(round(c.error[0], 2), round(c.error[1], 2)),
                         move=self.move_index, moves=self.moves_total,
                         plan_id=self.plan.plan_id if self.plan else None,
                         pose_sigma=(round(sigma[0], 4), round(sigma[1], 3)), fixes=c.estimator.fixes)

    def status(self) -> RobotState:
        """The retained state for dashboards."""
        held = ("stuck" if self.controller.stuck else "blocked") if self.controller.held else None
        return RobotState(robot_id=self.config.robot_id, state=self.state, cell=self.cell,
                          heading=self.heading, plan_id=self.plan.plan_id if self.plan else None,
                          revision=self.plan.revision if self.plan else None, move=self.move_index,
                          moves=self.moves_total, fault=self.fault, signed_plans=self._key is not None,
                          backend=self.config.backend, state_problem=self._state_problem(),
                          sensors=",".join(self.config.sensors.names) or "none",
                          held=held,
                          **{**self.jobs.status_fields(), **self.releases.status_fields()})

    def _state_problem(self) -> str | None:
        problems = [p for p in (self.store.problem if self.store else None,
                                self.jobs.store.problem if self.jobs.store else None) if p]
        return "; ".join(problems) or None

    def _event(self, event: str, **fields: Any) -> None:
        report = RobotEvent(event=event, robot_id=self.config.robot_id, ts=utc_now_iso(micro=True), **fields)
        record = report.fields()
        del record["robot_id"]
        self.events.append(record)
        log.info("event %s %s", event, fields)
        self.publish("event", report.to_json(), 1, False)


def _write_state(store: StateStore, state: SavedState) -> None:
    """Write one state (on the writer thread); a failing disk is logged, never raised."""
    try:
        store.save(state)
    except OSError as exc:  # a full or read-only disk must not stop the robot mid-move
        log.error("cannot save the runtime state to %s: %s", store.path, exc)


def _logged(write: Callable[[], None]) -> None:
    """A write on the writer thread: a failing disk is logged, never raised into nowhere."""
    try:
        write()
    except OSError as exc:
        log.error("cannot save: %s", exc)
