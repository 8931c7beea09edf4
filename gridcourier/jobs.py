"""Deliveries on the wire: a job is a list of stops, each with its leg and what to do there
(stdlib only, versioned with the rest of the contract).

A job travels on ``gridcourier/<robot>/job`` (QoS 1, retained)::

    {"version": 1, "kind": "job", "job_id": "7c2e…", "robot_id": "courier-1", "start": [4, 2],
     "course_digest": "sha256:…", "created_at": "2026-12-15T19:00:00.000Z",
     "stops": [{"name": "kitchen", "cell": [4, 9], "wait": "confirm", "array": ["2", "2", …]},
               {"name": "lab", "cell": [1, 30], "wait": 30, "array": ["1", "2", …]}],
     "signature": "hmac-sha256:…"}

Each stop carries the paper's direction array of the leg that reaches it, from the job's start or
the stop before. ``wait`` is ``"confirm"`` (wait for a ``confirm`` command) or seconds.
The robot answers with events (``job_accepted``, ``arrived_at`` once per stop, ``job_done``,
``job_cancelled``, ``job_rejected``) and shows the job in its retained state.
"""

from __future__ import annotations

import json
import math
import os
import uuid
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from gridcourier.errors import PlanError
from gridcourier.fields import optional_cell, parse_array, text_field
from gridcourier.grid import Cell, Direction, directions_to_cells
from gridcourier.places import check_place_name
from gridcourier.protocol import (
    MAX_PLAN_BYTES,
    MAX_PLAN_MOVES,
    PROTOCOL_VERSION,
    Plan,
    digest_field,
    load_document,
)
from gridcourier.untrusted import load_json

#: Most stops one job may have.
MAX_STOPS = 64

#: Longest timed wait at a stop, seconds (a day).
MAX_WAIT_S = 86_400.0

#: The ways a stop can be waited at.
WAITS = ("confirm", "time")

_JOB_FIELDS = {"version", "kind", "job_id", "robot_id", "start", "course_digest", "created_at", "stops",
               "signature"}
_STOP_FIELDS = {"name", "cell", "wait", "array"}


def leg_end(start: Cell, directions: tuple[Direction, ...]) -> Cell:
    """Where ``directions`` from ``start`` end (counted, not walked: cheap for a long leg)."""
    count = directions.count
    return (start[0] + count(Direction.DOWN) - count(Direction.UP),
            start[1] + count(Direction.RIGHT) - count(Direction.LEFT))


@dataclass(frozen=True, kw_only=True)
class Stop:
    """One stop of a job: where, what to wait for there, and the leg that reaches it."""

    cell: Cell
    """The stop's cell."""
    directions: tuple[Direction, ...]
    """The leg from the previous stop (or the job's start) to here."""
    wait: str = "confirm"
    """``confirm``: wait for a ``confirm`` command; ``time``: wait ``wait_s`` seconds."""
    wait_s: float = 0.0
    """Seconds to wait when ``wait`` is ``time``."""
    name: str | None = None
    """The place's name, when the stop is a named place."""

    def __post_init__(self) -> None:
        if self.wait not in WAITS:
            raise PlanError(f"stop wait must be confirm or a number of seconds, got {self.wait!r:.40}")
        if not (math.isfinite(self.wait_s) and 0 <= self.wait_s <= MAX_WAIT_S):
            raise PlanError(f"stop wait must be 0-{MAX_WAIT_S:g} seconds, got {self.wait_s!r:.40}")
        if self.name is not None:
            try:
                check_place_name(self.name)
            except ValueError as exc:
                raise PlanError(f"stop name: {exc}") from None

    @property
    def label(self) -> str:
        """The place's name, else ``ROW,COL``."""
        return self.name or f"{self.cell[0]},{self.cell[1]}"

    def to_dict(self) -> dict[str, Any]:
        """As the job's JSON."""
        data: dict[str, Any] = {}
        if self.name is not None:
            data["name"] = self.name
        data["cell"] = list(self.cell)
        data["wait"] = "confirm" if self.wait == "confirm" else self.wait_s
        data["array"] = [str(int(d)) for d in self.directions]
        return data

    @classmethod
    def from_dict(cls, data: object, index: int, max_moves: int) -> Stop:
        """Read one stop, naming it in any error."""
        if not isinstance(data, Mapping):
            raise PlanError(f"job stop {index} must be an object, got {type(data).__name__}")
        unknown = sorted(set(data) - _STOP_FIELDS)
        if unknown:
            raise PlanError(f"job stop {index} has unknown field {unknown[0]!r:.40}")
        for name in ("cell", "array"):
            if name not in data:
                raise PlanError(f"job stop {index} is missing field {name!r}")
        cell = optional_cell(data["cell"], f"stop {index} cell")
        if cell is None:
            raise PlanError(f"job stop {index} cell must be a [row, col] pair, got null")
        wait = data.get("wait", "confirm")
        if wait == "confirm":
            kind, seconds = "confirm", 0.0
        elif isinstance(wait, (int, float)) and not isinstance(wait, bool):
            kind, seconds = "time", float(wait)
        else:
            raise PlanError(f"job stop {index} wait must be \"confirm\" or seconds, got {wait!r:.40}")
        try:
            return cls(cell=cell, directions=parse_array(data["array"], max_moves), wait=kind, wait_s=seconds,
                       name=text_field(data.get("name"), f"stop {index} name"))
        except PlanError as exc:
            raise PlanError(f"job stop {index}: {exc}") from None


@dataclass(frozen=True, kw_only=True)
class Job:
    """A delivery: stops driven to in order, each waited at before going on."""

    stops: tuple[Stop, ...]
    """The stops, in order (1 to MAX_STOPS)."""
    start: Cell
    """Where the first leg begins: where the robot is when it takes the job."""
    job_id: str = field(default_factory=lambda: uuid.uuid4().hex)
    """Identifies the job; a job redelivered with a known id is ignored."""
    robot_id: str | None = None
    """The robot the job is for; None for any."""
    course_digest: str | None = None
    """:attr:`Course.digest` of the course the legs were planned on."""
    created_at: str | None = None
    """When the job was made, ISO 8601 UTC."""
    signature: str | None = None
    """``hmac-sha256:<hex>`` over the rest of the job (:mod:`gridcourier.signing`), or None."""

    KIND = "job"

    def __post_init__(self) -> None:
        if not 1 <= len(self.stops) <= MAX_STOPS:
            raise PlanError(f"a job has 1-{MAX_STOPS} stops, this one {len(self.stops)}")
        total = sum(len(s.directions) for s in self.stops)
        if total > MAX_PLAN_MOVES:
            raise PlanError(f"job has {total} moves in all; the most is {MAX_PLAN_MOVES}")
        if not self.job_id or len(self.job_id) > 200 or "/" in self.job_id or not self.job_id.isprintable():
            raise PlanError(f"job_id must be 1-200 printable characters without '/', got {self.job_id!r:.60}")
        here = self.start
        for i, stop in enumerate(self.stops):
            end = leg_end(here, stop.directions)
            if end != stop.cell:
                raise PlanError(f"job stop {i}: its leg from {list(here)} ends at {list(end)}, "
                                f"not at the stop {list(stop.cell)}")
            here = stop.cell

    def leg_start(self, index: int) -> Cell:
        """Where the leg to stop ``index`` begins."""
        return self.start if index == 0 else self.stops[index - 1].cell

    def leg_plan(self, index: int, *, done: int = 0, revision: int = 1) -> Plan:
        """The leg to stop ``index`` as a plan the robot drives, its first ``done`` moves left out."""
        start = directions_to_cells(self.leg_start(index), self.stops[index].directions[:done])[-1]
        return Plan(directions=self.stops[index].directions[done:], plan_id=f"{self.job_id}/{index}",
                    revision=revision, robot_id=self.robot_id, start=start, created_at=self.created_at)

    def to_dict(self) -> dict[str, Any]:
        """The job as a JSON object, omitting unset optional fields."""
        data: dict[str, Any] = {"version": PROTOCOL_VERSION, "kind": self.KIND, "job_id": self.job_id}
        if self.robot_id is not None:
            data["robot_id"] = self.robot_id
        data["start"] = list(self.start)
        if self.course_digest is not None:
            data["course_digest"] = self.course_digest
        if self.created_at is not None:
            data["created_at"] = self.created_at
        data["stops"] = [s.to_dict() for s in self.stops]
        if self.signature is not None:
            data["signature"] = self.signature
        return data

    def to_json(self) -> str:
        """As compact JSON."""
        return json.dumps(self.to_dict(), separators=(",", ":"))

    @classmethod
    def from_dict(cls, data: object) -> Job:
        """Read a job object, naming the field at fault."""
        if not isinstance(data, Mapping):
            raise PlanError(f"a job must be a JSON object, got {type(data).__name__}")
        unknown = sorted(set(data) - _JOB_FIELDS)
        if unknown:
            raise PlanError(f"job has unknown field {unknown[0]!r:.60}")
        if data.get("version", PROTOCOL_VERSION) != PROTOCOL_VERSION:
            raise PlanError(f"job version {data.get('version')!r:.20} is not supported "
                            f"(this is {PROTOCOL_VERSION})")
        if data.get("kind", cls.KIND) != cls.KIND:
            raise PlanError(f"a {data.get('kind')!r:.40} message on the job topic")
        for name in ("job_id", "start", "stops"):
            if name not in data:
                raise PlanError(f"job is missing field {name!r}")
        stops_data = data["stops"]
        if not isinstance(stops_data, list) or not 1 <= len(stops_data) <= MAX_STOPS:
            raise PlanError(f"job stops must be a list of 1-{MAX_STOPS} stops")
        start = optional_cell(data["start"], "start")
        if start is None:
            raise PlanError("job start must be a [row, col] pair, got null")
        stops = tuple(Stop.from_dict(s, i, MAX_PLAN_MOVES) for i, s in enumerate(stops_data))
        job_id = text_field(data["job_id"], "job_id")
        return cls(stops=stops, start=start, job_id=job_id or "",
                   robot_id=text_field(data.get("robot_id"), "robot_id"),
                   course_digest=digest_field(data.get("course_digest")),
                   created_at=text_field(data.get("created_at"), "created_at"),
                   signature=text_field(data.get("signature"), "signature"))

    @classmethod
    def from_json(cls, text: str | bytes) -> Job:
        """Parse a job from untrusted JSON text (bounded: :mod:`gridcourier.untrusted`)."""
        return cls.from_dict(load_json(text, "job", max_bytes=MAX_PLAN_BYTES, max_depth=4))


def load_job(path: str | os.PathLike[str]) -> Job:
    """Read a job file (as ``gridcourier deliver --out`` writes it), naming the file in any error."""
    return load_document(path, "job", Job.from_json)
