"""Commands and topics: what the console sends a robot, and the names both sides share.

Each robot's topics are ``gridcourier/<robot-id>/<name>``; a command on ``cmd`` is answered on
``event`` with ``command_accepted`` or ``command_rejected`` carrying its ``id``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from gridcourier.errors import PlanError
from gridcourier.fields import text_field
from gridcourier.grid import Direction
from gridcourier.protocol.plans import PROTOCOL_VERSION
from gridcourier.untrusted import load_json

#: Topic names under ``gridcourier/<robot-id>/``.
TOPICS = ("plan", "telemetry", "state", "availability", "cmd", "event", "job", "release")

#: Commands a robot accepts on its ``cmd`` topic: ``confirm`` lets a job go on from the stop it
#: waits at, ``cancel`` ends the current job (the next queued one then begins), ``relocate``
#: tells a robot (lost, or put down by hand) where it is: ``at`` a place or cell of its course.
COMMANDS = ("stop", "resume", "estop", "confirm", "cancel", "relocate")

#: The farthest a relocation's guess may be from where the robot is, metres.
MAX_RELOCATE_RADIUS_M = 5.0

#: Events a robot reports on its ``event`` topic.
EVENTS = ("plan_accepted", "plan_rejected", "move_start", "move_done", "arrived", "fault", "stopped",
          "command_accepted", "command_rejected", "job_accepted", "job_rejected", "arrived_at", "waiting",
          "job_done", "job_cancelled", "lost", "blocked", "stuck", "clear", "relocated")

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
    at: str | None = None
    """``relocate``: where the robot is, a place of its course or ``ROW,COL`` (required)."""
    heading: Direction | None = None
    """``relocate``: the way it faces (needed without range sensors, else narrows the search)."""
    radius_m: float | None = None
    """``relocate``: how far from ``at`` it may be (a range-sensing robot searches that far; 0:
    exactly there, as placed by hand)."""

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
        at = text_field(data.get("at"), "at")
        if data["command"] == "relocate" and not at:
            raise PlanError("relocate needs 'at': a place of the robot's course or ROW,COL")
        heading = None
        if data.get("heading") is not None:
            try:
                heading = Direction.parse(data["heading"])
            except ValueError as exc:
                raise PlanError(f"command heading: {exc}") from None
        radius = data.get("radius_m")
        if radius is not None and (isinstance(radius, bool) or not isinstance(radius, (int, float))
                                   or not math.isfinite(radius) or not 0 <= radius <= MAX_RELOCATE_RADIUS_M):
            raise PlanError(f"command radius_m must be 0-{MAX_RELOCATE_RADIUS_M:g} metres, "
                            f"got {radius!r:.40}")
        return cls(command=data["command"], id=text_field(data.get("id"), "id"),
                   job_id=text_field(data.get("job_id"), "job_id"), stop=stop, at=at, heading=heading,
                   radius_m=None if radius is None else float(radius))

    def to_json(self) -> str:
        """As JSON."""
        data: dict[str, Any] = {"command": self.command, "version": PROTOCOL_VERSION}
        for name in ("id", "job_id", "stop", "at", "radius_m"):
            if getattr(self, name) is not None:
                data[name] = getattr(self, name)
        if self.heading is not None:
            data["heading"] = self.heading.name
        return json.dumps(data)


