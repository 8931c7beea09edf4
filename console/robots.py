"""What the console knows of each robot on the broker, built from its messages (pure, clock passed in)."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any

from gridcourier.grid import Cell, Direction

#: Samples kept per sparkline.
SERIES_LEN = 120
#: Cells kept in a robot's trail.
TRAIL_LEN = 2000


def _cell(value: Any) -> Cell | None:
    if (isinstance(value, list) and len(value) == 2
            and all(isinstance(v, int) and not isinstance(v, bool) for v in value)):
        return (value[0], value[1])
    return None


def _numbers(value: Any) -> list[float] | None:
    """A short list of finite numbers, else None (a robot's message is not trusted to be well formed)."""
    if not isinstance(value, list) or len(value) > 8:
        return None
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and abs(v) < 1e12 for v in value):
        return None
    return [float(v) for v in value]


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
    trail: list[Cell] = field(default_factory=list)
    duty_left: deque[float] = field(default_factory=lambda: deque(maxlen=SERIES_LEN))
    duty_right: deque[float] = field(default_factory=lambda: deque(maxlen=SERIES_LEN))
    pid_error: deque[float] = field(default_factory=lambda: deque(maxlen=SERIES_LEN))
    events: deque[dict[str, Any]] = field(default_factory=lambda: deque(maxlen=50))

    def age_s(self, now: float) -> float | None:
        """Seconds since the last message, None if none came."""
        return None if self.last_seen is None else max(0.0, now - self.last_seen)

    def _place(self, data: dict[str, Any]) -> None:
        cell = _cell(data.get("cell"))
        if cell is not None:
            if cell != self.cell and (not self.trail or self.trail[-1] != cell):
                self.trail.append(cell)
                del self.trail[:-TRAIL_LEN]
            self.cell = cell
        heading = data.get("heading")
        if isinstance(heading, int) and 0 <= heading <= 3:
            self.heading = Direction(heading)
        if isinstance(data.get("state"), str):
            self.state = data["state"]
        for name in ("move", "moves"):
            if isinstance(data.get(name), int):
                setattr(self, name, data[name])
        if "plan_id" in data and (data["plan_id"] is None or isinstance(data["plan_id"], str)):
            self.plan_id = data["plan_id"]

    def apply(self, name: str, data: Any, now: float) -> None:
        """Take one message of topic ``name``."""
        self.last_seen = now
        if name == "availability":
            self.online = data == "online"
            return
        if not isinstance(data, dict):
            return
        self.online = True if self.online is None else self.online
        if name == "telemetry":
            self._place(data)
            self.next_cell = _cell(data.get("next_cell")) or self.cell
            ticks, duty, error = _numbers(data.get("ticks")), _numbers(data.get("duty")), \
                _numbers(data.get("pid_error"))
            if ticks is not None and len(ticks) == 2:
                self.ticks = (int(ticks[0]), int(ticks[1]))
            if duty is not None and len(duty) == 2:
                self.duty = (duty[0], duty[1])
                self.duty_left.append(abs(duty[0]))
                self.duty_right.append(abs(duty[1]))
            if error:
                self.pid_error.append(max(abs(e) for e in error))
        elif name == "state":
            self._place(data)
            if isinstance(data.get("revision"), int):
                self.revision = data["revision"]
            self.fault = data.get("fault") if isinstance(data.get("fault"), str) else None
            if isinstance(data.get("signed_plans"), bool):
                self.signed_plans = data["signed_plans"]
        elif name == "event":
            self.events.append(data)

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

    def apply(self, robot_id: str, name: str, data: Any, now: float) -> RobotView:
        """Take one message from ``robot_id``; returns its view."""
        view = self.get(robot_id)
        view.apply(name, data, now)
        return view

    def ids(self) -> list[str]:
        """Robot ids, sorted."""
        return sorted(self.robots)
