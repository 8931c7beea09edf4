"""Plans: the paper's direction array and what it was made for (the wire contract's plan part).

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
import os
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, TypeVar

from gridcourier.errors import CourseError, PlanError
from gridcourier.fields import check_fits, integer_field, optional_cell, parse_array, text_field
from gridcourier.grid import Cell, Course, Direction, cells_to_directions
from gridcourier.untrusted import load_json, read_bounded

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


def utc_now_iso(*, micro: bool = False) -> str:
    """The current UTC time as an ISO 8601 string with a ``Z`` suffix, to the millisecond (to
    the microsecond with ``micro``: move events, which an observer orders across robots)."""
    text = datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%S.%f")
    return (text if micro else text[:-3]) + "Z"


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

