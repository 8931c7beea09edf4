"""What a robot reports: telemetry, its retained state, events and availability, parsed bounded.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from gridcourier.errors import PlanError
from gridcourier.grid import Cell, Direction
from gridcourier.protocol.commands import EVENTS, MAX_MESSAGE_BYTES
from gridcourier.protocol.plans import PROTOCOL_VERSION, parse_time
from gridcourier.untrusted import load_json

#: What a robot can be doing, as its telemetry and state report it.
STATES = ("idle", "driving", "stopped", "estop", "fault", "lost")

#: The two words of the retained ``availability`` topic (``offline`` is also the last will).
AVAILABILITY = ("online", "offline")


def _integer(value: Any) -> int | None:
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) < 2**53:
        return value
    return None


def _finite(value: Any) -> float | None:
    if (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
            and abs(value) < 1e12):
        return float(value)
    return None


def _pair(read: Callable[[Any], Any]) -> Callable[[Any], tuple[Any, Any] | None]:
    def pair(value: Any) -> tuple[Any, Any] | None:
        if isinstance(value, list) and len(value) == 2:
            first, second = read(value[0]), read(value[1])
            if first is not None and second is not None:
                return (first, second)
        return None

    return pair


def _pose(value: Any) -> tuple[float, float, float] | None:
    if isinstance(value, Mapping):
        x, y, heading = _finite(value.get("x")), _finite(value.get("y")), _finite(value.get("heading_deg"))
        if x is not None and y is not None and heading is not None:
            return (x, y, heading)
    return None


#: kind -> the value read as that kind, None when it is not one (a robot sends ten a second, and a
#: console reads them from hundreds: each kind's check is one call)
_READERS: dict[str, Callable[[Any], Any]] = {
    "int": _integer, "float": _finite,
    "bool": lambda value: value if isinstance(value, bool) else None,
    "text": lambda value: value if isinstance(value, str) and len(value) <= 500 else None,
    "state": lambda value: value if isinstance(value, str) and value in STATES else None,
    "time": lambda value: (value if isinstance(value, str) and len(value) <= 40
                           and parse_time(value) is not None else None),
    "heading": lambda value: (Direction(value) if isinstance(value, int) and not isinstance(value, bool)
                              and 0 <= value <= 3 else None),
    "cell": _pair(_integer), "ints": _pair(_integer), "floats": _pair(_finite), "pose": _pose}


def _robot_field(data: Mapping[str, Any], name: str, kind: str) -> Any:
    """Field ``name`` of a robot message read as ``kind``, None when absent; PlanError if malformed."""
    value = data.get(name)
    if value is None:
        return None
    read = _READERS[kind](value)
    if read is None:
        raise PlanError(f"field {name!r} is not {_KIND_NAMES[kind]}: {value!r:.60}")
    return read


_KIND_NAMES = {"int": "an integer", "float": "a finite number", "bool": "true or false",
               "text": "a string of at most 500 characters", "state": "one of " + ", ".join(STATES),
               "heading": "a heading 0-3", "cell": "a [row, col] pair", "time": "an ISO 8601 time",
               "ints": "two integers", "floats": "two numbers", "pose": "an {x, y, heading_deg} object"}


def _wire(value: Any) -> Any:
    """A field value in its JSON form (cells and pairs as lists, headings as codes)."""
    if isinstance(value, Direction):
        return int(value)
    if isinstance(value, tuple):
        return [_wire(v) for v in value]
    return value


class _RobotMessage:
    """What telemetry, state and events share: a kind, typed optional fields, one parser."""

    KIND: ClassVar[str]
    #: field name -> kind, as :func:`_robot_field` reads it
    FIELDS: ClassVar[dict[str, str]]
    #: wire name -> attribute, where the wire's name is a Python keyword (``from``)
    ATTRS: ClassVar[dict[str, str]] = {}

    def fields(self) -> dict[str, Any]:
        """The fields that are set, in their JSON form."""
        values = {k: getattr(self, self.ATTRS.get(k, k)) for k in self.FIELDS}
        return {k: _wire(v) for k, v in values.items() if v is not None}

    def to_json(self) -> str:
        """The message as compact JSON, with its version and kind."""
        return json.dumps({"version": PROTOCOL_VERSION, "kind": self.KIND, **self.fields()},
                          separators=(",", ":"))

    @classmethod
    def from_dict(cls, data: object) -> Any:
        """Read the message from its JSON object; PlanError names the first malformed field."""
        if not isinstance(data, Mapping):
            raise PlanError(f"{cls.KIND} message must be a JSON object, got {type(data).__name__}")
        if data.get("version", PROTOCOL_VERSION) != PROTOCOL_VERSION:
            raise PlanError(f"{cls.KIND} message version {data.get('version')!r:.20} is not supported")
        if data.get("kind", cls.KIND) != cls.KIND:
            raise PlanError(f"a {data.get('kind')!r:.40} message on the {cls.KIND} topic")
        return cls(**{cls.ATTRS.get(name, name): _robot_field(data, name, kind)
                      for name, kind in cls.FIELDS.items()})


@dataclass(frozen=True, kw_only=True)
class Telemetry(_RobotMessage):
    """The robot's fast-changing numbers (``telemetry``, QoS 0, 10 Hz); every field optional."""

    KIND: ClassVar[str] = "telemetry"
    FIELDS: ClassVar[dict[str, str]] = {
        "robot_id": "text", "ts": "time", "t": "float", "state": "state", "cell": "cell", "next_cell": "cell",
        "heading": "heading", "pose": "pose", "ticks": "ints", "duty": "floats",
        "speed_ticks_s": "floats", "pid_error": "floats", "move": "int", "moves": "int",
        "plan_id": "text", "pose_sigma": "floats", "fixes": "int"}

    robot_id: str | None = None
    ts: str | None = None
    """When, on the robot's wall clock: ISO 8601 UTC (``utc_now_iso``)."""
    t: float | None = None
    """The robot's monotonic clock, seconds."""
    state: str | None = None
    cell: Cell | None = None
    next_cell: Cell | None = None
    """Where the robot is at its next cell boundary: a new plan must start there."""
    heading: Direction | None = None
    pose: tuple[float, float, float] | None = None
    """The pose estimate ``(x, y, heading_deg)``, in cells from the grid's top-left corner: the
    encoders' odometry fused with the gyro and the line fixes where the robot has them."""
    pose_sigma: tuple[float, float] | None = None
    """The estimate's uncertainty, one sigma: ``[position_cells, heading_deg]`` (the position's
    larger axis)."""
    fixes: int | None = None
    """Line fixes taken since the robot started."""
    ticks: tuple[int, int] | None = None
    duty: tuple[float, float] | None = None
    speed_ticks_s: tuple[float, float] | None = None
    pid_error: tuple[float, float] | None = None
    move: int | None = None
    """Directions of the plan done."""
    moves: int | None = None
    """Directions in the plan."""
    plan_id: str | None = None

    def fields(self) -> dict[str, Any]:
        """As the base, with the pose as the ``{x, y, heading_deg}`` object it travels as."""
        out = super().fields()
        if self.pose is not None:
            out["pose"] = dict(zip(("x", "y", "heading_deg"), self.pose, strict=True))
        return out


@dataclass(frozen=True, kw_only=True)
class RobotState(_RobotMessage):
    """The robot's retained state for dashboards (``state``, QoS 1, retained)."""

    KIND: ClassVar[str] = "state"
    FIELDS: ClassVar[dict[str, str]] = {
        "robot_id": "text", "ts": "time", "state": "state", "cell": "cell", "heading": "heading",
        "plan_id": "text", "revision": "int", "move": "int", "moves": "int", "fault": "text",
        "signed_plans": "bool", "backend": "text", "state_problem": "text", "job_id": "text", "stop": "int",
        "stops": "int", "place": "text", "waiting": "text", "wait_left_s": "float", "jobs_queued": "int",
        "sensors": "text", "held": "text", "fleet_epoch": "text", "fleet_done": "int"}

    robot_id: str | None = None
    ts: str | None = None
    """When, on the robot's wall clock: ISO 8601 UTC (``utc_now_iso``)."""
    state: str | None = None
    cell: Cell | None = None
    heading: Direction | None = None
    plan_id: str | None = None
    revision: int | None = None
    move: int | None = None
    moves: int | None = None
    fault: str | None = None
    signed_plans: bool | None = None
    """Whether the robot takes only signed plans."""
    backend: str | None = None
    state_problem: str | None = None
    """Why the crash-safe state file could not be used, when it could not."""
    job_id: str | None = None
    """The job being done, if any."""
    stop: int | None = None
    """The stop (0-based) the job is driving to or waiting at."""
    stops: int | None = None
    """Stops in the job."""
    place: str | None = None
    """That stop's place name, else ``ROW,COL``."""
    waiting: str | None = None
    """``confirm`` or ``time`` while the job waits at its stop."""
    wait_left_s: float | None = None
    """Seconds left of a timed wait."""
    jobs_queued: int | None = None
    """Jobs waiting behind the current one."""
    sensors: str | None = None
    """The optional sensors the robot drives with, ``gyro,lines``, a subset, or ``none``."""
    held: str | None = None
    """While something in its way holds the robot up: ``blocked``, then ``stuck`` after
    ``stuck_s`` (the events say where)."""
    fleet_epoch: str | None = None
    """The fleet epoch whose releases the robot drives (a coordinator's robots only)."""
    fleet_done: int | None = None
    """The moves of that epoch done: a coordinator that missed some ``move_done`` (it was down)
    learns from the retained state where the robot is."""

    def fields(self) -> dict[str, Any]:
        """As the base, but ``plan_id``, ``revision`` and ``fault`` are sent even when null."""
        return {"plan_id": None, "revision": None, "fault": None} | super().fields()


@dataclass(frozen=True, kw_only=True)
class RobotEvent(_RobotMessage):
    """Something that happened (``event``, QoS 1): ``event`` names it, the rest say more."""

    KIND: ClassVar[str] = "event"
    FIELDS: ClassVar[dict[str, str]] = {
        "robot_id": "text", "ts": "time", "event": "text", "plan_id": "text", "revision": "int",
        "source": "text",
        "reason": "text", "moves": "int", "move": "int", "cell": "cell", "heading": "heading",
        "resumed_from": "int", "job_id": "text", "stop": "int", "stops": "int", "place": "text",
        "waiting": "text", "command": "text", "command_id": "text", "from": "cell", "to": "cell"}
    ATTRS: ClassVar[dict[str, str]] = {"from": "from_cell"}

    event: str
    robot_id: str | None = None
    ts: str | None = None
    """When, on the robot's wall clock: ISO 8601 UTC (``utc_now_iso``)."""
    plan_id: str | None = None
    revision: int | None = None
    source: str | None = None
    """Where the plan came from: ``mqtt`` or ``jsonblob``."""
    reason: str | None = None
    moves: int | None = None
    move: int | None = None
    cell: Cell | None = None
    heading: Direction | None = None
    resumed_from: int | None = None
    """Directions already done when a restart took the plan up again."""
    job_id: str | None = None
    stop: int | None = None
    """The stop (0-based) of the job the event is about."""
    stops: int | None = None
    place: str | None = None
    """That stop's place name, else ``ROW,COL``."""
    waiting: str | None = None
    """``confirm`` or ``time``: what the robot waits for at the stop."""
    command: str | None = None
    """``command_accepted``/``command_rejected``: the command answered."""
    command_id: str | None = None
    """That command's ``id``: the sender waits for the answer that carries it."""
    from_cell: Cell | None = None
    """``move_start``: the cell the move leaves (``from`` on the wire)."""
    to: Cell | None = None
    """``move_start``: the cell the move enters (``cell`` is ``move_done``'s)."""

    def __post_init__(self) -> None:
        if self.event not in EVENTS:
            raise PlanError(f"event must be one of {', '.join(EVENTS)}, got {self.event!r:.60}")


RobotReport = Telemetry | RobotState | RobotEvent | str

_MESSAGE_TYPES: dict[str, type[_RobotMessage]] = {"telemetry": Telemetry, "state": RobotState,
                                                  "event": RobotEvent}


def parse_robot_message(name: str, payload: bytes) -> RobotReport:
    """A robot's message on topic ``name``: typed, or ``online``/``offline`` for availability."""
    if len(payload) > MAX_MESSAGE_BYTES:
        raise PlanError(f"{name} message is {len(payload)} bytes; the most is {MAX_MESSAGE_BYTES}")
    if name == "availability":
        word = payload.strip()
        if word.decode("ascii", "replace") not in AVAILABILITY:
            raise PlanError(f"availability must be online or offline, got {word[:40]!r}")
        return word.decode()
    kind = _MESSAGE_TYPES.get(name)
    if kind is None:
        raise PlanError(f"{name!r:.40} is not a robot topic")
    data = load_json(payload, f"{name} message", max_bytes=MAX_MESSAGE_BYTES, max_depth=4)
    result: RobotReport = kind.from_dict(data)  # an event without a known name: RobotEvent refuses it
    return result


