"""The fleet's part of the wire: releases to a robot, and the coordinator's own topics.

A coordinator drives a robot by *releases*, never by plans (a robot without a fleet goes on
taking plans exactly as before). A release says which moves the robot may drive::

    gridcourier/<robot-id>/release   QoS 1, not retained
    {"version": 1, "kind": "release", "robot_id": "courier-2", "epoch": "9f1c…",
     "first": 12, "cells": [[3, 4], [3, 5]], "created_at": "…", "signature": "hmac-sha256:…"}

Moves are numbered from when the robot joined the fleet (``epoch``): ``cells[k]`` is the cell
move ``first + k`` enters. Each release repeats every released move the robot has not reported
done, so a lost or repeated one does no harm and a robot that restarts picks up where it was;
the robot drives the moves in order, then holds at the last one and waits for more. Releases are
never revoked. A release may end at a stop that waits for a person (``"wait": "confirm"``): the
robot holds there, reports ``arrived_at`` with ``"waiting": "confirm"``, and goes on only after a
``confirm`` command, whose ``command_accepted`` names the epoch (``plan_id``) and the move count
(``move``) it was given at; the coordinator releases nothing past the stop until it hears it. It
reports each move on its ``event`` topic as ``move_start``
(``{"from": [r, c], "to": [r, c], "move": n, "plan_id": epoch}``) and ``move_done``
(``{"cell": [r, c], ...}``), ISO time stamps to the microsecond.

The coordinator's own topics sit beside the robots' (``gridcourier-fleet/<name>``, its name a
robot-id-like word): ``tasks`` (errands in, QoS 1), ``events`` (``task_assigned``, ``task_done``,
out) and ``state`` (retained: what it knows, for dashboards and the console).

Coordinators that fail over to one another (``fleet serve --failover``, one per host) share two
more, both retained and QoS 1, both signed with the release key when there is one:

    gridcourier-fleet/<name>/lease        {"kind": "lease", "holder": "hostb-1f2e", "term": 7,
                                           "state": "active" | "lost", "created_at": "..."}
    gridcourier-fleet/<name>/checkpoint   {"kind": "checkpoint", "holder": ..., "term": 7, "seq": 412,
                                           "state": {...the coordinator's state file...}}

The holder renews its lease every quarter of the lease time; ``lost`` is every instance's last
will (a standby's own will is no news: only the holder's frees the lease). The checkpoint is
published, and acknowledged, before the releases it covers are sent.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from gridcourier.errors import PlanError
from gridcourier.fields import text_field
from gridcourier.grid import Cell
from gridcourier.protocol.commands import MAX_MESSAGE_BYTES, check_robot_id
from gridcourier.protocol.plans import PROTOCOL_VERSION
from gridcourier.untrusted import load_json

#: The most moves one release carries (a coordinator releases a few steps ahead, never thousands).
MAX_RELEASE_MOVES = 1000

#: What a release's end or a task's stop may wait for (a person's ``confirm``; a task's stop may
#: also wait a number of seconds, up to :data:`MAX_WAIT_S`).
WAITS = ("confirm",)

MAX_WAIT_S = 86_400

#: The coordinator's topics, under ``gridcourier-fleet/<name>/``.
FLEET_TOPICS = ("tasks", "events", "state", "lease", "checkpoint")

FLEET_ROOT = "gridcourier-fleet"


def fleet_topic(name: str, which: str) -> str:
    """The topic ``gridcourier-fleet/<name>/<which>``."""
    if which not in FLEET_TOPICS:
        raise ValueError(f"unknown fleet topic {which!r}; they are {', '.join(FLEET_TOPICS)}")
    return f"{FLEET_ROOT}/{check_robot_id(name)}/{which}"


def _cell(value: object, what: str) -> Cell:
    if (isinstance(value, list) and len(value) == 2
            and all(isinstance(v, int) and not isinstance(v, bool) and 0 <= v < 65536 for v in value)):
        return (value[0], value[1])
    raise PlanError(f"{what} must be a [row, col] pair of small integers, got {value!r:.60}")


def _check_wait(value: object, what: str) -> str | None:
    if value is None or (isinstance(value, str) and value in WAITS):
        return value
    raise PlanError(f"{what} must be null or one of {', '.join(WAITS)}, got {value!r:.40}")


def _check_stop_wait(value: object, what: str) -> str | float | None:
    """A task stop's wait: null, ``confirm``, or seconds (0 is no wait)."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if not 0 <= value <= MAX_WAIT_S:  # NaN fails both
            raise PlanError(f"{what} must be 0 to {MAX_WAIT_S} seconds, got {value!r:.40}")
        return float(value) or None
    return _check_wait(value, what)


def _count(value: object, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < 2**53:
        raise PlanError(f"{what} must be a whole number 0 or more, got {value!r:.40}")
    return value


def _object(payload: bytes | str, what: str, fields: set[str]) -> Mapping[str, Any]:
    data = load_json(payload, what, max_bytes=MAX_MESSAGE_BYTES, max_depth=4)
    if not isinstance(data, Mapping):
        raise PlanError(f"a {what} must be a JSON object, got {type(data).__name__}")
    if data.get("version", PROTOCOL_VERSION) != PROTOCOL_VERSION:
        raise PlanError(f"{what} version {data.get('version')!r:.20} is not supported")
    unknown = sorted(set(data) - fields)
    if unknown:
        raise PlanError(f"{what} has unknown field {unknown[0]!r:.60}")
    return data


def _stamped(data: dict[str, Any], message: Any) -> dict[str, Any]:
    """``data`` with ``message``'s ``created_at`` and ``signature`` where it has them."""
    for name in ("created_at", "signature"):
        value = getattr(message, name)
        if value is not None:
            data[name] = value
    return data


@dataclass(frozen=True, kw_only=True)
class Release:
    """Moves a coordinator lets one robot drive: ``cells[k]`` is what move ``first + k`` enters."""

    robot_id: str
    epoch: str
    """Names the robot's time in the fleet: a release of another epoch is not for this robot now."""
    first: int
    cells: tuple[Cell, ...]
    wait: str | None = None
    """``confirm``: the robot waits at the last released cell until a person confirms."""
    created_at: str | None = None
    signature: str | None = None

    KIND = "release"

    def __post_init__(self) -> None:
        check_robot_id(self.robot_id)
        if len(self.cells) > MAX_RELEASE_MOVES:
            raise PlanError(f"a release has {len(self.cells)} moves; the most is {MAX_RELEASE_MOVES}")
        for a, b in zip(self.cells, self.cells[1:], strict=False):
            if abs(a[0] - b[0]) + abs(a[1] - b[1]) != 1:
                raise PlanError(f"released cells {list(a)} and {list(b)} are not neighbours")
        _check_wait(self.wait, "release wait")

    @property
    def end(self) -> int:
        """The number of the first move not released."""
        return self.first + len(self.cells)

    def to_dict(self) -> dict[str, Any]:
        data: dict[str, Any] = {"version": PROTOCOL_VERSION, "kind": self.KIND, "robot_id": self.robot_id,
                                "epoch": self.epoch, "first": self.first,
                                "cells": [list(c) for c in self.cells]}
        if self.wait is not None:
            data["wait"] = self.wait
        return _stamped(data, self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), separators=(",", ":"))

    @classmethod
    def from_json(cls, payload: bytes | str) -> Release:
        """Parse a release from untrusted bytes, bounded; PlanError names the field at fault."""
        data = _object(payload, "release", {"version", "kind", "robot_id", "epoch", "first", "cells",
                                            "wait", "created_at", "signature"})
        if data.get("kind", cls.KIND) != cls.KIND:
            raise PlanError(f"a {data.get('kind')!r:.40} message on the release topic")
        cells = data.get("cells")
        if not isinstance(cells, list) or len(cells) > MAX_RELEASE_MOVES:
            raise PlanError(f"release cells must be a list of at most {MAX_RELEASE_MOVES} cells")
        epoch = text_field(data.get("epoch"), "epoch")
        if not epoch:
            raise PlanError("release has no epoch")
        return cls(robot_id=check_robot_id(data.get("robot_id")), epoch=epoch,
                   first=_count(data.get("first"), "release first"),
                   cells=tuple(_cell(c, "released cell") for c in cells),
                   wait=_check_wait(data.get("wait"), "release wait"),
                   created_at=text_field(data.get("created_at"), "created_at"),
                   signature=text_field(data.get("signature"), "signature"))


@dataclass(frozen=True, kw_only=True)
class FleetTask:
    """An errand for the fleet: go to ``start``, then to ``goal`` (``gridcourier-fleet/<name>/tasks``)."""

    id: str
    start: Cell
    goal: Cell
    waits: tuple[str | float | None, str | float | None] = (None, None)
    """What the robot waits for at the start and at the goal: ``confirm``, seconds, or None (it
    goes on)."""

    def __post_init__(self) -> None:
        for wait in self.waits:
            _check_stop_wait(wait, "task wait")

    def to_json(self) -> str:
        data: dict[str, Any] = {"version": PROTOCOL_VERSION, "id": self.id, "start": list(self.start),
                                "goal": list(self.goal)}
        if self.waits != (None, None):
            data["waits"] = list(self.waits)
        return json.dumps(data, separators=(",", ":"))

    @classmethod
    def from_json(cls, payload: bytes | str) -> FleetTask:
        data = _object(payload, "task", {"version", "id", "start", "goal", "waits"})
        task_id = text_field(data.get("id"), "id")
        if not task_id or len(task_id) > 64 or not task_id.isprintable():
            raise PlanError(f"task id must be 1-64 printable characters, got {data.get('id')!r:.60}")
        waits = data.get("waits", [None, None])
        if not isinstance(waits, list) or len(waits) != 2:
            raise PlanError("task waits must be a list of two: the start's and the goal's (null, confirm or "
                            "seconds)")
        return cls(id=task_id, start=_cell(data.get("start"), "task start"),
                   goal=_cell(data.get("goal"), "task goal"),
                   waits=(_check_stop_wait(waits[0], "task start wait"),
                          _check_stop_wait(waits[1], "task goal wait")))


#: What a lease says of its holder: it serves now, or its connection died (its last will).
LEASE_STATES = ("active", "lost")

#: The largest checkpoint accepted (a coordinator of 200 robots writes about 60 kB).
MAX_CHECKPOINT_BYTES = 16_000_000


def _instance(value: object, what: str) -> str:
    """A coordinator instance's name: robot-id-like (it sits in logs and in the lease)."""
    try:
        return check_robot_id(value)
    except PlanError:
        raise PlanError(f"{what} must be 1-64 printable characters without spaces, '/', '+' or '#', "
                        f"got {value!r:.40}") from None


@dataclass(frozen=True, kw_only=True)
class Lease:
    """Which coordinator instance serves the fleet now (``gridcourier-fleet/<name>/lease``).

    Of two live claims the greater ``(term, holder)`` wins: every instance that has heard both
    agrees which."""

    holder: str
    term: int = 0
    state: str = "active"
    created_at: str | None = None
    signature: str | None = None

    KIND = "lease"

    def __post_init__(self) -> None:
        _instance(self.holder, "lease holder")
        if self.state not in LEASE_STATES:
            raise PlanError(f"lease state must be one of {', '.join(LEASE_STATES)}, got {self.state!r:.40}")

    @property
    def rank(self) -> tuple[int, str]:
        return (self.term, self.holder)

    def to_dict(self) -> dict[str, Any]:
        data: dict[str, Any] = {"version": PROTOCOL_VERSION, "kind": self.KIND, "holder": self.holder,
                                "term": self.term, "state": self.state}
        return _stamped(data, self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), separators=(",", ":"))

    @classmethod
    def from_json(cls, payload: bytes | str) -> Lease:
        """Parse a lease from untrusted bytes, bounded; PlanError names the field at fault."""
        data = _object(payload, "lease", {"version", "kind", "holder", "term", "state", "created_at",
                                          "signature"})
        if data.get("kind", cls.KIND) != cls.KIND:
            raise PlanError(f"a {data.get('kind')!r:.40} message on the lease topic")
        return cls(holder=_instance(data.get("holder"), "lease holder"),
                   term=_count(data.get("term", 0), "term"),
                   state=text_field(data.get("state"), "state") or "active",
                   created_at=text_field(data.get("created_at"), "created_at"),
                   signature=text_field(data.get("signature"), "signature"))


@dataclass(frozen=True, kw_only=True)
class Checkpoint:
    """A coordinator's whole state as its lease holder last sent it, for the one that takes over
    (``gridcourier-fleet/<name>/checkpoint``); ``state`` is checked where it is used."""

    holder: str
    term: int
    seq: int
    state: Mapping[str, Any]
    created_at: str | None = None
    signature: str | None = None

    KIND = "checkpoint"

    @property
    def rank(self) -> tuple[int, int]:
        return (self.term, self.seq)

    def to_dict(self) -> dict[str, Any]:
        data: dict[str, Any] = {"version": PROTOCOL_VERSION, "kind": self.KIND, "holder": self.holder,
                                "term": self.term, "seq": self.seq, "state": self.state}
        return _stamped(data, self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), separators=(",", ":"))

    @classmethod
    def from_json(cls, payload: bytes | str) -> Checkpoint:
        """Parse a checkpoint from untrusted bytes, bounded; PlanError names the field at fault."""
        data = load_json(payload, "checkpoint", max_bytes=MAX_CHECKPOINT_BYTES, max_depth=9)
        if not isinstance(data, Mapping):
            raise PlanError(f"a checkpoint must be a JSON object, got {type(data).__name__}")
        if data.get("version", PROTOCOL_VERSION) != PROTOCOL_VERSION:
            raise PlanError(f"checkpoint version {data.get('version')!r:.20} is not supported")
        if data.get("kind") != cls.KIND:
            raise PlanError(f"a {data.get('kind')!r:.40} message on the checkpoint topic")
        unknown = sorted(set(data) - {"version", "kind", "holder", "term", "seq", "state", "created_at",
                                      "signature"})
        if unknown:
            raise PlanError(f"checkpoint has unknown field {unknown[0]!r:.60}")
        state = data.get("state")
        if not isinstance(state, Mapping):
            raise PlanError("checkpoint state must be an object")
        return cls(holder=_instance(data.get("holder"), "checkpoint holder"),
                   term=_count(data.get("term"), "term"), seq=_count(data.get("seq"), "seq"), state=state,
                   created_at=text_field(data.get("created_at"), "created_at"),
                   signature=text_field(data.get("signature"), "signature"))


#: The largest fleet state accepted (a coordinator of a few hundred robots sends tens of kB).
MAX_FLEET_STATE_BYTES = 2_000_000

#: The most robots a fleet state may list.
MAX_FLEET_ROBOTS = 10_000


@dataclass(frozen=True, kw_only=True)
class FleetRobot:
    """One robot as the coordinator's retained state shows it."""

    cell: Cell
    released: tuple[Cell, ...] = ()
    """the cells of the moves it may drive now, in order"""
    horizon: tuple[Cell, ...] = ()
    """the cells planned after those, not yet released"""
    waits_for: str | None = None
    """the robot its next planned move waits for"""
    task: str | None = None
    failed: bool = False
    """stopped for good: an obstacle the others are planned around"""
    confirm: bool = False
    """its released moves end at a stop of its task that waits for a person's confirm"""


@dataclass(frozen=True, kw_only=True)
class FleetState:
    """The coordinator's retained state (``gridcourier-fleet/<name>/state``), read bounded."""

    name: str
    robots: dict[str, FleetRobot]
    tasks_open: int = 0
    tasks_waiting: int = 0
    tasks_done: int = 0
    ts: str | None = None

    @classmethod
    def from_json(cls, payload: bytes | str) -> FleetState:
        """Parse the state from untrusted bytes; PlanError names the field at fault."""
        data = load_json(payload, "fleet state", max_bytes=MAX_FLEET_STATE_BYTES, max_depth=5)
        if not isinstance(data, Mapping):
            raise PlanError(f"a fleet state must be a JSON object, got {type(data).__name__}")
        robots = data.get("robots")
        if not isinstance(robots, Mapping) or len(robots) > MAX_FLEET_ROBOTS:
            raise PlanError(f"fleet state robots must be an object of at most {MAX_FLEET_ROBOTS} robots")
        parsed = {}
        for robot_id, view in robots.items():
            check_robot_id(robot_id)
            if not isinstance(view, Mapping):
                raise PlanError(f"fleet state robot {robot_id!r:.40} is not an object")
            parsed[robot_id] = FleetRobot(
                cell=_cell(view.get("cell"), f"{robot_id:.40} cell"),
                released=_cells(view.get("released", []), f"{robot_id:.40} released"),
                horizon=_cells(view.get("horizon", []), f"{robot_id:.40} horizon"),
                waits_for=text_field(view.get("waits_for"), "waits_for"),
                task=text_field(view.get("task"), "task"),
                failed=view.get("failed") is True, confirm=view.get("confirm") is True)
        name = text_field(data.get("name"), "name") or ""
        return cls(name=name, robots=parsed, tasks_open=_count(data.get("tasks_open", 0), "tasks_open"),
                   tasks_waiting=_count(data.get("tasks_waiting", 0), "tasks_waiting"),
                   tasks_done=_count(data.get("tasks_done", 0), "tasks_done"),
                   ts=text_field(data.get("ts"), "ts"))


def _cells(value: object, what: str) -> tuple[Cell, ...]:
    if not isinstance(value, list) or len(value) > MAX_RELEASE_MOVES:
        raise PlanError(f"{what} must be a list of at most {MAX_RELEASE_MOVES} cells")
    return tuple(_cell(c, what) for c in value)
