"""The wire contract between the console and the robot (stdlib only, versioned).

A plan is the paper's direction array plus metadata::

    {"array": ["2", "2", "3"], "version": 1, "plan_id": "9f1c…", "revision": 1,
     "robot_id": "courier-1", "course": {...}, "start": [0, 0], "heading": 2,
     "algo": "q", "created_at": "2026-12-13T01:00:00.000Z", "signature": "hmac-sha256:…"}

Directions travel as digit strings, exactly as the paper's Pi reads them. The bare paper form
``{"array": ["1", "2"]}`` (strings or integers) is a valid plan too: every other field is optional.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, ClassVar, TypeVar

from gridcourier.errors import CourseError, PlanError
from gridcourier.fields import check_fits, integer_field, optional_cell, parse_array, text_field
from gridcourier.grid import Cell, Course, Direction, cells_to_directions
from gridcourier.untrusted import load_json, read_bounded

#: Version of the message formats in this module.
PROTOCOL_VERSION = 1

#: Most directions a plan may carry (a serpentine over the largest course stays well below).
MAX_PLAN_MOVES = 65_536

#: Largest plan document accepted, in bytes: a plan of MAX_PLAN_MOVES moves (about 0.26 MB) with a
#: 256x256 course a third blocked (about 0.2 MB) fits with room to spare.
MAX_PLAN_BYTES = 1_000_000

#: Deepest nesting in a plan document (``{"course": {"obstacles": [[r, c]]}}`` is 4).
MAX_PLAN_DEPTH = 6

_PLAN_FIELDS = {"array", "version", "plan_id", "revision", "robot_id", "course", "course_digest", "start",
                "heading", "algo", "created_at", "signature"}

#: A plan carries its course when the course has at most this many obstacles (about 0.5 MB of
#: JSON); past that (a building's floor plan) it carries the course's digest, and the robot checks
#: the route against the course installed on it.
MAX_PLAN_COURSE_OBSTACLES = 40_000


def utc_now_iso() -> str:
    """The current UTC time as an ISO 8601 string with a ``Z`` suffix, to the millisecond."""
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"


def parse_time(text: str | None) -> datetime | None:
    """Read an ISO 8601 time (``Z`` or an offset; naive means UTC), None if absent or unreadable."""
    if not text:
        return None
    try:
        moment = datetime.fromisoformat(text)
    except ValueError:
        return None
    return moment if moment.tzinfo else moment.replace(tzinfo=UTC)


#: How far ahead of the robot's clock a plan's or job's ``created_at`` may be (seconds): clocks
#: differ a little; a document dated further ahead would make every later one look like a replay.
MAX_CLOCK_SKEW_S = 300.0


def future_problem(created_at: str | None, now: datetime, what: str) -> str | None:
    """Why ``created_at`` cannot be believed at ``now`` (dated beyond the skew), else None."""
    created = parse_time(created_at)
    if created is None or (created - now).total_seconds() <= MAX_CLOCK_SKEW_S:
        return None
    return (f"{what} is dated {created_at:.40}, more than {MAX_CLOCK_SKEW_S:g} s after this robot's "
            f"clock ({now.strftime('%Y-%m-%dT%H:%M:%SZ')}): check the sender's clock")


@dataclass(frozen=True, kw_only=True)
class Plan:
    """A path for one robot: the direction array and what it was made for."""

    directions: tuple[Direction, ...]
    """The moves, in order."""
    plan_id: str = field(default_factory=lambda: uuid.uuid4().hex)
    """Identifies the plan; a redelivered plan with a known id and revision is ignored."""
    revision: int = 1
    """Bumped each time the plan is replaced (live replanning)."""
    robot_id: str | None = None
    """The robot the plan is for; None for any."""
    course: Course | None = None
    """The course the plan was made for, so the robot can check it."""
    course_digest: str | None = None
    """:attr:`Course.digest` of that course, sent instead of the course when it is large."""
    start: Cell | None = None
    """The cell the path starts from; the course's source when omitted."""
    heading: Direction | None = None
    """The robot's heading at the start; the robot's own when omitted."""
    algo: str | None = None
    """The learner that made the plan (``q`` or ``dqn``)."""
    created_at: str | None = None
    """When the plan was made, ISO 8601 UTC."""
    signature: str | None = None
    """``hmac-sha256:<hex>`` over the rest of the plan (:mod:`gridcourier.signing`), or None."""

    def __post_init__(self) -> None:
        if len(self.directions) > MAX_PLAN_MOVES:
            raise PlanError(f"plan has {len(self.directions)} moves; the most is {MAX_PLAN_MOVES}")
        if self.revision < 0:
            raise PlanError(f"revision must be 0 or more, got {self.revision}")
        if self.course is not None:
            check_fits(self.course, self.start_cell, self.directions)

    @classmethod
    def for_path(cls, course: Course, path: Sequence[Cell], *, algo: str | None,
                 robot_id: str | None) -> Plan:
        """The plan that walks ``path`` (cells from the course's source) on ``course``, made now.

        The heading is the first move's (the robot is taken to face its way); the console, the
        ``train``/``path`` commands and the demo all make their plans here.
        """
        directions = tuple(cells_to_directions(path))
        floor, digest = course_reference(course)
        return cls(directions=directions, robot_id=robot_id, course=floor, course_digest=digest,
                   start=path[0] if path else course.source,
                   heading=directions[0] if directions else None, algo=algo, created_at=utc_now_iso())

    @property
    def start_cell(self) -> Cell:
        """Where the path begins: ``start``, else the course's source."""
        if self.start is not None:
            return self.start
        if self.course is not None:
            return self.course.source
        raise PlanError("plan has neither a start cell nor a course")

    def start_on(self, course: Course) -> Cell:
        """The plan's start on ``course`` (its own start, else the source), checked to fit it."""
        start = self.start if self.start is not None else course.source
        check_fits(course, start, self.directions)
        return start

    @property
    def array(self) -> list[str]:
        """The direction array as the paper's digit strings."""
        return [str(int(d)) for d in self.directions]

    def to_dict(self) -> dict[str, Any]:
        """The plan as a JSON object, ``array`` first, omitting unset optional fields."""
        data: dict[str, Any] = {"array": self.array, "version": PROTOCOL_VERSION,
                                "plan_id": self.plan_id, "revision": self.revision}
        if self.robot_id is not None:
            data["robot_id"] = self.robot_id
        if self.course is not None:
            data["course"] = self.course.to_dict()
        if self.course_digest is not None:
            data["course_digest"] = self.course_digest
        if self.start is not None:
            data["start"] = list(self.start)
        if self.heading is not None:
            data["heading"] = int(self.heading)
        if self.algo is not None:
            data["algo"] = self.algo
        if self.created_at is not None:
            data["created_at"] = self.created_at
        if self.signature is not None:
            data["signature"] = self.signature
        return data

    def to_json(self) -> str:
        """The plan as compact JSON text."""
        return json.dumps(self.to_dict(), separators=(",", ":"))

    @classmethod
    def from_dict(cls, data: object) -> Plan:
        """Read a plan object, bare (``{"array": [...]}``) or full, naming the field at fault."""
        if not isinstance(data, Mapping):
            raise PlanError(f"a plan must be a JSON object, got {type(data).__name__}")
        if "array" not in data:
            raise PlanError("plan is missing field 'array'")
        unknown = sorted(set(data) - _PLAN_FIELDS)
        if unknown:
            raise PlanError(f"plan has unknown field {unknown[0]!r:.60}")
        version = data.get("version", PROTOCOL_VERSION)
        if version != PROTOCOL_VERSION:
            raise PlanError(f"plan version {version!r:.60} is not supported (this is {PROTOCOL_VERSION})")
        directions = parse_array(data["array"], MAX_PLAN_MOVES)
        try:
            course = Course.from_dict(data["course"]) if data.get("course") is not None else None
        except CourseError as exc:
            raise PlanError(f"plan course: {exc}") from exc
        start = optional_cell(data.get("start"), "start")
        heading = data.get("heading")
        try:
            parsed_heading = Direction.parse(heading) if heading is not None else None
        except ValueError as exc:
            raise PlanError(f"plan heading: {exc}") from exc
        return cls(
            directions=directions,
            plan_id=text_field(data.get("plan_id"), "plan_id") or content_id(data),
            revision=integer_field(data.get("revision", 1), "revision"),
            robot_id=text_field(data.get("robot_id"), "robot_id"),
            course=course,
            course_digest=digest_field(data.get("course_digest")),
            start=start,
            heading=parsed_heading,
            algo=text_field(data.get("algo"), "algo"),
            created_at=text_field(data.get("created_at"), "created_at"),
            signature=text_field(data.get("signature"), "signature"),
        )

    @classmethod
    def from_json(cls, text: str | bytes) -> Plan:
        """Parse a plan from untrusted JSON text (bounded: :mod:`gridcourier.untrusted`)."""
        return cls.from_dict(load_json(text, "plan", max_bytes=MAX_PLAN_BYTES, max_depth=MAX_PLAN_DEPTH))


def course_reference(course: Course) -> tuple[Course | None, str | None]:
    """How a plan or a job names ``course``: the floor itself when it is small, else its digest."""
    if len(course.obstacles) > MAX_PLAN_COURSE_OBSTACLES:
        return None, course.digest
    return course.grid_only(), None


def digest_field(value: object) -> str | None:
    """A ``course_digest`` field read: None, or ``sha256:`` and 32 hex digits."""
    if value is None:
        return None
    if (not isinstance(value, str) or not value.startswith("sha256:") or len(value) != 39
            or any(c not in "0123456789abcdef" for c in value[7:])):
        raise PlanError(f"course_digest must be sha256:<32 hex digits>, got {value!r:.60}")
    return value


def content_id(data: Mapping[str, Any]) -> str:
    """The id of a plan that came without one: a digest of what it asks the robot to do.

    The same bare ``{"array": [...]}`` redelivered (retained, after a reconnect or a restart) gets
    the same id, so the robot knows it has driven it already; a random id would make it look new.
    """
    keys = ("array", "robot_id", "course", "start", "heading", "revision", "created_at")
    fields = {k: data.get(k) for k in keys}
    if data.get("course_digest") is not None:
        fields["course_digest"] = data["course_digest"]
    body = json.dumps(fields, sort_keys=True, separators=(",", ":"),
                      ensure_ascii=True, default=str)
    return CONTENT_ID_PREFIX + hashlib.sha256(body.encode("ascii")).hexdigest()[:30]


#: How the id of a plan that came without one begins (see :func:`content_id`).
CONTENT_ID_PREFIX = "c-"


# -- robot messages --------------------------------------------------------------------------
#: Topic names under ``gridcourier/<robot-id>/``.
TOPICS = ("plan", "telemetry", "state", "availability", "cmd", "event", "job")

#: Commands a robot accepts on its ``cmd`` topic: ``confirm`` lets a job go on from the stop it
#: waits at, ``cancel`` ends the current job (the next queued one then begins).
COMMANDS = ("stop", "resume", "estop", "confirm", "cancel")

#: Events a robot reports on its ``event`` topic.
EVENTS = ("plan_accepted", "plan_rejected", "move_done", "arrived", "fault", "stopped",
          "command_accepted", "command_rejected", "job_accepted", "job_rejected", "arrived_at", "waiting",
          "job_done", "job_cancelled", "lost")

MAX_MESSAGE_BYTES = 64_000


def check_robot_id(robot_id: object) -> str:
    """``robot_id`` if it can stand as one level of an MQTT topic, else PlanError.

    1-64 printable characters, none of them whitespace, a topic separator (``/``) or a wildcard
    (``+``, ``#``); so no NUL, tab or other control character, which brokers refuse or which
    would end up in logs and on the operator's screen.
    """
    if (not isinstance(robot_id, str) or not 1 <= len(robot_id) <= 64 or not robot_id.isprintable()
            or any(c.isspace() or c in "/+#" for c in robot_id)):
        raise PlanError("robot id must be 1-64 printable characters without spaces, '/', '+' or '#', "
                        f"got {robot_id!r:.80}")
    return robot_id


def topic(robot_id: str, name: str) -> str:
    """The MQTT topic ``gridcourier/<robot_id>/<name>``."""
    if name not in TOPICS:
        raise ValueError(f"unknown topic {name!r}; topics are {', '.join(TOPICS)}")
    return f"gridcourier/{check_robot_id(robot_id)}/{name}"


@dataclass(frozen=True, kw_only=True)
class Command:
    """An operator command: ``stop`` (finish nothing more), ``resume``, ``estop`` (motors off now).

    The robot answers each on its ``event`` topic, ``command_accepted`` or ``command_rejected``
    with the command's ``id`` (``command_id``), so a sender knows the robot took it. Commands are
    never retained: the robot refuses one that arrives retained (it would replay at every
    reconnect: a retained ``resume`` would undo each later e-stop).
    """

    command: str
    id: str | None = None
    """Chosen by the sender (``uuid4().hex``); echoed in the robot's answer."""
    job_id: str | None = None
    """``confirm``/``cancel``: the job meant; refused when the robot's current job is another."""
    stop: int | None = None
    """``confirm``: the stop (0-based) meant; refused when the job waits at another."""

    @classmethod
    def from_json(cls, payload: bytes | str) -> Command:
        """Parse ``{"command": "estop"}`` (or the bare word ``estop``), bounded like every input."""
        raw = payload.encode("utf-8", "surrogatepass") if isinstance(payload, str) else payload
        if len(raw) > MAX_MESSAGE_BYTES:
            raise PlanError(f"command is {len(raw)} bytes; the most is {MAX_MESSAGE_BYTES}")
        stripped = raw.strip()
        for word in COMMANDS:  # the bare word, checked before any parsing: an e-stop is cheap
            if stripped == word.encode():
                return cls(command=word)
        data = load_json(stripped, "command", max_bytes=MAX_MESSAGE_BYTES, max_depth=4)
        if not isinstance(data, Mapping) or data.get("command") not in COMMANDS:
            got = data.get("command") if isinstance(data, Mapping) else data
            raise PlanError(f"command must be one of {', '.join(COMMANDS)}, got {got!r:.60}")
        stop = data.get("stop")
        if stop is not None and (isinstance(stop, bool) or not isinstance(stop, int) or not 0 <= stop < 1000):
            raise PlanError(f"command stop must be a stop number, got {stop!r:.40}")
        return cls(command=data["command"], id=text_field(data.get("id"), "id"),
                   job_id=text_field(data.get("job_id"), "job_id"), stop=stop)

    def to_json(self) -> str:
        """As JSON."""
        data: dict[str, Any] = {"command": self.command, "version": PROTOCOL_VERSION}
        for name in ("id", "job_id", "stop"):
            if getattr(self, name) is not None:
                data[name] = getattr(self, name)
        return json.dumps(data)


# -- robot to console: telemetry, state, events, availability -------------------------------
#: What a robot can be doing, as its telemetry and state report it.
STATES = ("idle", "driving", "stopped", "estop", "fault", "lost")

#: The two words of the retained ``availability`` topic (``offline`` is also the last will).
AVAILABILITY = ("online", "offline")


def _robot_field(data: Mapping[str, Any], name: str, kind: str) -> Any:
    """Field ``name`` of a robot message read as ``kind``, None when absent; PlanError if malformed."""
    value = data.get(name)
    if value is None:
        return None
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if kind == "int" and isinstance(value, int) and not isinstance(value, bool) and abs(value) < 2**53:
        return value
    if kind == "float" and number and math.isfinite(value) and abs(value) < 1e12:
        return float(value)
    if kind == "bool" and isinstance(value, bool):
        return value
    if kind == "text" and isinstance(value, str) and len(value) <= 500:
        return value
    if kind == "state" and value in STATES:
        return value
    if kind == "time" and isinstance(value, str) and len(value) <= 40 and parse_time(value) is not None:
        return value
    if kind == "heading" and isinstance(value, int) and not isinstance(value, bool) and 0 <= value <= 3:
        return Direction(value)
    if kind in ("cell", "ints", "floats") and isinstance(value, list) and len(value) == 2:
        items = [_robot_field({"v": v}, "v", "float" if kind == "floats" else "int") for v in value]
        if None not in items:
            return (items[0], items[1])
    if kind == "pose" and isinstance(value, Mapping):
        pose = tuple(_robot_field(value, k, "float") for k in ("x", "y", "heading_deg"))
        if None not in pose:
            return pose
    raise PlanError(f"field {name!r} is not {_KIND_NAMES[kind]}: {value!r:.60}")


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

    def fields(self) -> dict[str, Any]:
        """The fields that are set, in their JSON form."""
        return {k: _wire(getattr(self, k)) for k in self.FIELDS if getattr(self, k) is not None}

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
        return cls(**{name: _robot_field(data, name, kind) for name, kind in cls.FIELDS.items()})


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
        "sensors": "text"}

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
        "waiting": "text", "command": "text", "command_id": "text"}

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


_Doc = TypeVar("_Doc")


def load_document(path: str | os.PathLike[str], what: str, parse: Callable[[bytes], _Doc]) -> _Doc:
    """Read a plan or job file through ``parse`` (its bounded JSON parser), naming the file in any error."""
    raw = read_bounded(path, what, MAX_PLAN_BYTES, PlanError)
    try:
        return parse(raw)
    except PlanError as exc:
        raise PlanError(f"{Path(path).name}: {exc}") from exc


def load_plan(path: str | os.PathLike[str]) -> Plan:
    """Read a plan file (the bare paper array or a full plan), naming the file in any error."""
    return load_document(path, "plan", Plan.from_json)
