"""Plans into the robot: queued cheaply, checked off the control loop, then judged on the loop.

A base class of :class:`runtime.service.RobotService` (the service keeps its tasks, commands and
reports); it owns what decides whether a plan is driven: the intake queue, the replay memory,
the robot's position and the plan a restart interrupted.
"""

from __future__ import annotations

import asyncio
import logging
from collections import OrderedDict, deque
from collections.abc import Sequence
from dataclasses import replace
from datetime import UTC, datetime
from typing import Any

from gridcourier.errors import PlanError
from gridcourier.grid import Cell, Course
from gridcourier.protocol import MAX_PLAN_BYTES, Plan, future_problem, parse_time
from gridcourier.runtime.config import RuntimeConfig
from gridcourier.runtime.jobs.jobs import JobRunner
from gridcourier.runtime.jobs.refusals import Refusals, plan_key
from gridcourier.runtime.jobs.state_store import SavedState
from gridcourier.runtime.link.intake import PlanChecker, check_route, parse_and_check
from gridcourier.runtime.link.releases import Releases
from gridcourier.runtime.link.vda5050 import VdaVehicle

log = logging.getLogger(__name__)

#: Plan documents that may wait to be checked; more, and the oldest are dropped (and counted).
MAX_PENDING = 8


class PlanIntake:
    """Taking plans: what the service's executor drives next, and why a plan is refused."""

    config: RuntimeConfig
    state: str
    cell: Cell
    next_cell: Cell
    course: Course | None
    fault_from_state: str | None
    link_problem: str | None
    _relocation: object | None
    jobs: JobRunner
    releases: Releases
    vda: VdaVehicle | None
    refusals: Refusals
    dropped: int
    _key: bytes | None
    _checker: PlanChecker
    _resume: SavedState | None
    _latest_created: datetime | None
    _revisions: OrderedDict[str, int]
    _incoming: deque[tuple[bytes | Any, str]]
    _intake_wake: asyncio.Event
    _checking: bool
    _pending: Plan | None
    _pending_offset: int
    _wake: asyncio.Event

    def _event(self, event: str, **fields: Any) -> None:
        raise NotImplementedError

    # -- intake ------------------------------------------------------------------------------
    #
    #   MQTT plan (bytes) --> submit_payload (O(1); at most MAX_PENDING wait) --> intake task
    #       --> checker process: bounded parse, signature, the robot's course, the walk
    #       --> loop: replay, robot id, start cell --> the executor
    #   blob document (decoded by the poller) --> the same, checked in a thread
    #   MQTT cmd (a connection of its own) --> command() at once, never behind a plan
    #
    def submit_payload(self, payload: bytes | Any, source: str) -> None:
        """Queue a plan document (raw bytes or decoded JSON) for checking off the control loop.

        Cheap on purpose: at most MAX_PENDING documents wait, the oldest is dropped for a newer one,
        so a flood of plans costs the loop nothing but this, and the e-stop never waits behind it.
        """
        if isinstance(payload, bytes) and len(payload) > MAX_PLAN_BYTES:
            self._event("plan_rejected", source=source,
                        reason=f"plan is {len(payload)} bytes; the most is {MAX_PLAN_BYTES}")
            return
        if len(self._incoming) >= MAX_PENDING:
            self._incoming.popleft()
            self.dropped += 1
        self._incoming.append((payload, source))
        self._intake_wake.set()

    def submit_document(self, document: Any, source: str) -> None:
        """Take a decoded plan document (the blob poller's); checked like every other."""
        self.submit_payload(document, source)

    @property
    def intake_idle(self) -> bool:
        """Whether every plan document handed in has been checked."""
        return not self._incoming and not self._checking

    async def _intake(self) -> None:
        while True:
            await self._intake_wake.wait()
            self._intake_wake.clear()
            while self._incoming:
                payload, source = self._incoming.popleft()
                self._checking = True
                try:
                    for _ in range(3):  # a plan with no start of its own starts where the robot is
                        here = self.next_cell if self.state == "driving" else self.cell
                        plan, start = await self._check_elsewhere(payload, here)
                        now = self.next_cell if self.state == "driving" else self.cell
                        if plan.start is not None or start is None or start == now:
                            break
                    else:
                        raise PlanError("the robot kept moving while the plan was checked; send it again")
                except PlanError as exc:
                    self._event("plan_rejected", source=source, reason=str(exc))
                    continue
                finally:
                    self._checking = False
                self.submit_plan(plan, source, checked_from=start)
            if self.dropped:
                self._event("plan_rejected", reason=f"{self.dropped} plan documents were dropped unread: "
                                                    "they came faster than they could be checked")
                self.dropped = 0

    async def _check_elsewhere(self, payload: bytes | Any, here: Cell) -> tuple[Plan, Cell | None]:
        """The plan in ``payload``, checked off the loop, and the start it was checked from.

        Raw bytes (MQTT: anyone on the broker) go to the checker's own process; a document the
        blob poller decoded is checked in a thread. The plan a restart interrupted comes back
        unchecked (start None): :meth:`submit_plan` checks the route left, once.
        """
        saved = self._resume
        resume = None
        if saved is not None and saved.plan_id is not None and saved.revision is not None:
            resume = (saved.plan_id, saved.revision)
        if isinstance(payload, bytes):
            checked = await self._checker.check(payload, here, resume)
            if checked is not None:
                return checked, checked.start if checked.start is not None else here
        plan, resuming = await asyncio.to_thread(parse_and_check, payload, here, self._key, self.course,
                                                 resume)
        return plan, None if resuming else (plan.start if plan.start is not None else here)

    def check_plan(self, plan: Plan, start: Cell, directions: Sequence[int] | None = None, *,
                   trusted: bool = False) -> None:
        """PlanError unless ``plan`` is signed as required and ``directions`` (default: the plan's)
        from ``start`` stay on the robot's known grid: its own course, else the plan's.
        ``trusted``: a leg of a job, whose signature was checked on the whole job."""
        check_route(plan, start, plan.directions if directions is None else directions,
                    None if trusted else self._key, self.course)

    def submit_plan(self, plan: Plan, source: str, *, checked_from: Cell | None = None,
                    trusted: bool = False) -> bool:
        """Validate ``plan`` against the robot's position; queue it if good. Returns acceptance.

        ``checked_from``: :meth:`check_plan` has passed already from this start cell (the intake
        ran it off the loop); it runs again here only if the robot has moved since. ``trusted``: a
        leg of the current job (:mod:`runtime.jobs.jobs`), signed as part of it.
        """
        here = self.next_cell if self.state == "driving" else self.cell
        start = plan.start if plan.start is not None else here
        key = None if trusted else plan_key(plan)  # a job's leg: the job's
        before = None if key is None else self.refusals.reason(key)
        if before is not None:
            self._event("plan_rejected", plan_id=plan.plan_id, source=source,
                        reason=f"refused before: {before}")
            return False
        if not trusted and self.releases.epoch is not None:  # in a fleet
            self._refuse(None, plan.plan_id, source,
                         reason="the robot drives for a fleet coordinator: it takes no plan of its own "
                                "(an e-stop takes it out of the fleet)")
            return False
        if not trusted and self.vda is not None and self.vda.active:
            self._refuse(None, plan.plan_id, source,
                         reason=f"the robot drives VDA 5050 order {self.vda.order_id!r:.40}: it takes no "
                                "plan of its own until the order is done or cancelled")
            return False
        if not trusted and self.jobs.current is not None:
            self._refuse(key, plan.plan_id, source,
                         reason=f"the robot is doing job {self.jobs.current.job_id}: cancel it first")
            return False
        resume = self._resume
        if resume is not None and (plan.plan_id, plan.revision) == (resume.plan_id, resume.revision):
            return self._resume_plan(plan, resume, source, trusted)
        if checked_from != start:
            try:
                self.check_plan(plan, start, trusted=trusted)
            except PlanError as exc:  # what the plan itself says: refused again whenever it comes
                self._refuse(None, plan.plan_id, source, reason=str(exc))
                return False
        finding = "the robot is finding where it is (relocate): send the plan once it is placed" \
            if self._relocation is not None else None
        refusal = self.fault_from_state or self.link_problem or finding or future_problem(
            plan.created_at, datetime.now(UTC), "plan")
        if refusal is not None:
            self._refuse(key, plan.plan_id, source, reason=refusal)
            return False
        known = self._revisions.get(plan.plan_id)
        if known is not None and plan.revision == known:
            log.debug("plan %s revision %d already taken; ignored", plan.plan_id, plan.revision)
            return False
        created = parse_time(plan.created_at)
        if (known is None and created is not None and self._latest_created is not None
                and created < self._latest_created):
            self._refuse(key, plan.plan_id, source,
                          reason=f"plan was made at {plan.created_at}, before the current plan "
                                "(replayed or stale plan)")
            return False
        if known is not None and plan.revision < known:
            self._refuse(key, plan.plan_id, source,
                          reason=f"revision {plan.revision} is older than revision {known} already taken "
                                "(replayed or stale plan)")
            return False
        if plan.robot_id not in (None, self.config.robot_id):
            self._refuse(None, plan.plan_id, source,
                         reason=f"plan is for robot {plan.robot_id!r}, this is {self.config.robot_id!r}")
            return False
        # While driving, a new plan takes over at the next cell boundary, so it must start there.
        if start != here:
            where = "will be at" if self.state == "driving" else "is at"
            self._refuse(key, plan.plan_id, source,
                         reason=f"plan starts at {list(start)} but the robot {where} {list(here)}")
            return False
        self._take(plan, 0)
        self._event("plan_accepted", plan_id=plan.plan_id, revision=plan.revision, source=source,
                    moves=len(plan.directions))
        return True

    def _refuse(self, key: str | None, plan_id: str, source: str, *, reason: str) -> None:
        """Refuse a checked plan; with ``key`` (a refusal for what the robot was doing then, which
        may not hold later) remember it: it is never taken when it comes again."""
        if key is not None:
            self.refusals.add(key, reason)
        self._event("plan_rejected", plan_id=plan_id, source=source, reason=reason)

    def _take(self, plan: Plan, offset: int) -> None:
        self._resume = None
        self._revisions[plan.plan_id] = plan.revision
        self._revisions.move_to_end(plan.plan_id)
        while len(self._revisions) > 1000:
            self._revisions.popitem(last=False)
        created = parse_time(plan.created_at)
        if created is not None and (self._latest_created is None or created > self._latest_created):
            self._latest_created = created
        self._pending, self._pending_offset = plan, offset
        self._wake.set()

    def _resume_plan(self, plan: Plan, saved: SavedState, source: str, trusted: bool = False) -> bool:
        """The plan a restart interrupted: drive only the directions not yet done, from here."""
        if saved.done >= len(plan.directions) or saved.moves != len(plan.directions):
            self._resume = None
            return False
        rest = replace(plan, directions=plan.directions[saved.done:], start=self.cell, course=None)
        try:  # the signature covers the whole plan; the route left must fit from where the robot is
            self.check_plan(plan, self.cell, rest.directions, trusted=trusted)
        except PlanError as exc:
            self._resume = None
            self._event("plan_rejected", plan_id=plan.plan_id, source=source,
                        reason=f"cannot resume after the restart: {exc}")
            return False
        self._take(rest, saved.done)
        self._event("plan_accepted", plan_id=plan.plan_id, revision=plan.revision, source=source,
                    moves=len(plan.directions), resumed_from=saved.done)
        return True
