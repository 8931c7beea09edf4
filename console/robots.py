"""What the console knows of each robot on the broker, built from its messages (pure, clock passed in)."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from gridcourier.grid import Cell, Direction
from gridcourier.protocol import RobotEvent, RobotReport, RobotState, Telemetry

#: Samples kept per sparkline.
SERIES_LEN = 120
#: Cells kept in a robot's trail.
TRAIL_LEN = 2000


@dataclass(frozen=True)
class JobStatus:
    """A robot's current job, as its retained state shows it."""

    job_id: str
    stop: int
    stops: int
    place: str
    waiting: str | None
    """``confirm`` or ``time`` while it waits at the stop; None while it drives there."""
    wait_left_s: float | None
    queued: int


@dataclass
class RobotView:
    """One robot as the console sees it."""

    robot_id: str
    online: bool | None = None
    """From the retained availability topic (``offline`` is also the robot's last will)."""
    last_seen: float | None = None
    """Console clock time of the robot's last message."""
    state: str = "unknown"
    cell: Cell | None = None
    next_cell: Cell | None = None
    """The cell the robot reaches at its next cell boundary (where a new plan may start)."""
    heading: Direction | None = None
    move: int = 0
    moves: int = 0
    plan_id: str | None = None
    revision: int | None = None
    ticks: tuple[int, int] = (0, 0)
    duty: tuple[float, float] = (0.0, 0.0)
    fault: str | None = None
    signed_plans: bool | None = None
    pose: tuple[float, float, float] | None = None
    """The robot's pose estimate ``(x, y, heading_deg)``, cells."""
    pose_sigma: tuple[float, float] | None = None
    """The estimate's one sigma ``(cells, degrees)``, from robots that report it."""
    sensors: str | None = None
    """The optional sensors the robot drives with (``gyro,lines``, ..., ``none``)."""
    trail: list[Cell] = field(default_factory=list)
    duty_left: deque[float] = field(default_factory=lambda: deque(maxlen=SERIES_LEN))
    duty_right: deque[float] = field(default_factory=lambda: deque(maxlen=SERIES_LEN))
    pid_error: deque[float] = field(default_factory=lambda: deque(maxlen=SERIES_LEN))
    events: deque[RobotEvent] = field(default_factory=lambda: deque(maxlen=50))
    job: JobStatus | None = None
    """The robot's current job, from its retained state."""
    waiting: str | None = None
    """What the robot waits for at a stop (``confirm``, ``time``): its job's, or its fleet task's."""
    jobs_ended: deque[tuple[str, str, float]] = field(default_factory=lambda: deque(maxlen=20))
    """``(job_id, job_done | job_cancelled | job_rejected, console time)``, newest last."""

    def age_s(self, now: float) -> float | None:
        """Seconds since the last message, None if none came."""
        return None if self.last_seen is None else max(0.0, now - self.last_seen)

    def _place(self, msg: Telemetry | RobotState) -> None:
        if msg.cell is not None:
            if msg.cell != self.cell and (not self.trail or self.trail[-1] != msg.cell):
                self.trail.append(msg.cell)
                del self.trail[:-TRAIL_LEN]
            self.cell = msg.cell
        if msg.heading is not None:
            self.heading = msg.heading
        if msg.state is not None:
            self.state = msg.state
        if msg.move is not None:
            self.move = msg.move
        if msg.moves is not None:
            self.moves = msg.moves
        if msg.plan_id is not None or isinstance(msg, RobotState):
            self.plan_id = msg.plan_id

    def apply(self, msg: RobotReport, now: float) -> None:
        """Take one message (parsed by :func:`gridcourier.protocol.parse_robot_message`)."""
        self.last_seen = now
        if isinstance(msg, str):
            self.online = msg == "online"
            return
        self.online = True if self.online is None else self.online
        if isinstance(msg, Telemetry):
            self._place(msg)
            self.next_cell = msg.next_cell or self.cell
            if msg.ticks is not None:
                self.ticks = msg.ticks
            if msg.duty is not None:
                self.duty = msg.duty
                self.duty_left.append(abs(msg.duty[0]))
                self.duty_right.append(abs(msg.duty[1]))
            if msg.pid_error is not None:
                self.pid_error.append(max(abs(e) for e in msg.pid_error))
            if msg.pose is not None:
                self.pose = msg.pose
            if msg.pose_sigma is not None:
                self.pose_sigma = msg.pose_sigma
        elif isinstance(msg, RobotState):
            self._place(msg)
            if msg.revision is not None:
                self.revision = msg.revision
            self.fault = msg.fault
            if msg.signed_plans is not None:
                self.signed_plans = msg.signed_plans
            if msg.sensors is not None:
                self.sensors = msg.sensors
            self.waiting = msg.waiting
            self.job = None if msg.job_id is None else JobStatus(
                msg.job_id, msg.stop or 0, msg.stops or 0, msg.place or "?", msg.waiting, msg.wait_left_s,
                msg.jobs_queued or 0)
        else:
            self.events.append(msg)
            if msg.event in ("job_done", "job_cancelled", "job_rejected") and msg.job_id:
                self.jobs_ended.append((msg.job_id, msg.event, now))

    def reset_trail(self) -> None:
        """Forget the trail (a new plan starts a new one)."""
        self.trail = [self.cell] if self.cell is not None else []


class RobotBook:
    """Every robot seen, by id."""

    def __init__(self) -> None:
        self.robots: dict[str, RobotView] = {}

    def get(self, robot_id: str) -> RobotView:
        """The view of ``robot_id``, created empty when first asked for."""
        view = self.robots.get(robot_id)
        if view is None:
            view = self.robots[robot_id] = RobotView(robot_id)
        return view

    def apply(self, robot_id: str, msg: RobotReport, now: float) -> RobotView:
        """Take one message from ``robot_id``; returns its view."""
        view = self.get(robot_id)
        view.apply(msg, now)
        return view

    def ids(self) -> list[str]:
        """Robot ids, sorted."""
        return sorted(self.robots)
