"""Deliveries on the robot: a queue of jobs, each driven leg by leg and waited at stop by stop.

::

    job (MQTT, bytes) --> submit_payload --> checker process (bounded parse, signature, the
        robot's course, every leg) --> take(): robot id, replay, where it starts --> queue
    queue head, stop k:
        driving  --(leg plan "<job_id>/<k>" arrives)--> arrived_at k --> waiting
        waiting  --(confirm command | wait_s elapsed)--> k+1 driving ... last stop: job_done
        a stop, e-stop or fault mid-leg: the leg waits; resume takes it up from where it stopped
        cancel: the motors stop, job_cancelled, the next job (if any) begins

Each leg is an ordinary plan for the service's executor, so the encoder-PID, the e-stop and the
crash-safe plan progress are the ones every plan has. The job's own progress (which stop, waiting
or driving) is written at each change (:mod:`runtime.jobs.job_store`); after a restart the leg goes on
from the last move done, and no stop is reported arrived twice.
"""

from __future__ import annotations

import asyncio
import logging
import re
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC, datetime
from typing import Any, Protocol

from gridcourier.errors import PlanError
from gridcourier.grid import Cell
from gridcourier.jobs import Job
from gridcourier.protocol import MAX_PLAN_BYTES, Command, Plan, future_problem, parse_time
from gridcourier.runtime.hardware.hardware import Clock, sleep_or_wake
from gridcourier.runtime.jobs.job_store import JobProgress, JobStore, job_document
from gridcourier.runtime.jobs.refusals import Refusals, job_key
from gridcourier.runtime.jobs.state_store import SavedState

log = logging.getLogger(__name__)

#: Jobs a robot holds: the current one and those queued behind it.
MAX_QUEUE = 8

#: Job documents that may wait to be checked; more, and the oldest are dropped.
MAX_PENDING = 4


class JobHost(Protocol):
    """What the job runner needs of the robot service."""

    cell: Cell
    state: str
    fault_from_state: str | None
    link_problem: str | None
    refusals: Refusals

    @property
    def latest_created(self) -> datetime | None: ...

    @property
    def robot_id(self) -> str: ...

    @property
    def in_fleet(self) -> bool: ...

    def submit_plan(self, plan: Plan, source: str, *, trusted: bool = ...) -> bool: ...

    def halt(self) -> None: ...

    def report(self, event: str, **fields: Any) -> None: ...


class JobRunner:
    """The robot's job queue (one per service)."""

    def __init__(self, host: JobHost, clock: Clock, store: JobStore | None,
                 writer: ThreadPoolExecutor | None, check: Callable[[bytes], Any]) -> None:
        """``check``: awaitable check of a job document (the plan checker's ``check_job``)."""
        self.host = host
        self.clock = clock
        self.store = store
        self._writer = writer
        self._check = check
        self.progress = JobProgress()
        self.jobs: dict[str, Job] = {}
        self._incoming: deque[bytes] = deque()
        self._checking = False
        self._wake = asyncio.Event()
        self._leg_running = False
        self._deadline: float | None = None
        """Monotonic (``clock``) time a timed wait ends."""
        if store is not None:
            self.progress, self.jobs = store.load()
            self._deadline = self._monotonic(self.progress.wait_until)

    # -- what the service asks ---------------------------------------------------------------
    @property
    def current(self) -> Job | None:
        """The job being done, if any."""
        return self.jobs[self.progress.queue[0]] if self.progress.queue else None

    def owns(self, plan_id: str) -> bool:
        """Whether ``plan_id`` is a leg of the current job."""
        job = self.current
        return job is not None and plan_id.startswith(job.job_id + "/")

    def status_fields(self) -> dict[str, Any]:
        """The job's part of the robot's retained state."""
        job = self.current
        if job is None:
            return {}
        p = self.progress
        fields: dict[str, Any] = {"job_id": job.job_id, "stop": p.stop, "stops": len(job.stops),
                                  "place": job.stops[p.stop].label, "jobs_queued": len(p.queue) - 1}
        if p.phase == "waiting":
            fields["waiting"] = job.stops[p.stop].wait
            if self._deadline is not None:
                fields["wait_left_s"] = round(max(0.0, self._deadline - self.clock.now()), 1)
        return fields

    def resume_leg(self, saved: SavedState | None) -> None:
        """After a restart: settle a leg the state file says ended while the job file did not hear."""
        job = self.current
        if job is None or saved is None or self.progress.phase != "driving":
            return
        leg_id = f"{job.job_id}/{self.progress.stop}"
        if saved.plan_id != leg_id or saved.revision != self.progress.leg_revision or not saved.finished:
            return
        if saved.done >= saved.moves and self.host.cell == job.stops[self.progress.stop].cell:
            self._arrived(job)
        else:  # stopped part way (an e-stop, then the restart): take the leg up again from here
            self.progress.leg_done += saved.done
            self.progress.leg_revision += 1
            self._save()

    # -- intake --------------------------------------------------------------------------------
    def submit_payload(self, payload: bytes) -> None:
        """Queue a job document for checking off the loop (a few at most; the oldest goes first)."""
        if len(payload) > MAX_PLAN_BYTES:
            self.host.report("job_rejected",
                             reason=f"job is {len(payload)} bytes; the most is {MAX_PLAN_BYTES}")
            return
        if len(self._incoming) >= MAX_PENDING:
            dropped = self._incoming.popleft()
            self.host.report("job_rejected", job_id=_named_job_id(dropped),
                             reason="a job document was dropped unread: they came faster than they could be "
                                    "checked; send it again")
        self._incoming.append(payload)
        self.wake()

    @property
    def intake_idle(self) -> bool:
        """Whether every job document handed in has been checked."""
        return not self._incoming and not self._checking

    async def _intake_once(self) -> None:
        while self._incoming:
            payload = self._incoming.popleft()
            self._checking = True
            try:
                job = await self._check(payload)
            except PlanError as exc:
                self.host.report("job_rejected", reason=str(exc))
                continue
            finally:
                self._checking = False
            self.take(job, payload)

    def take(self, job: Job, document: bytes | None = None) -> bool:
        """Queue a checked job if it is new, for this robot, and starts where the robot will be."""
        p = self.progress
        if job.job_id in self.jobs or job.job_id in p.finished:
            log.debug("job %s is known already; ignored", job.job_id)
            return False
        before = self.host.refusals.reason(job_key(job))
        if before is not None:
            self.host.report("job_rejected", job_id=job.job_id, reason=f"refused before: {before}")
            return False
        if self.host.in_fleet:  # not remembered: out of the fleet, the same job may be taken
            self.host.report("job_rejected", job_id=job.job_id,
                             reason="the robot drives for a fleet coordinator or a VDA 5050 master: give "
                                    "the delivery to the fleet")
            return False
        reason = None
        if job.robot_id not in (None, self.host.robot_id):
            reason = f"job is for robot {job.robot_id!r}, this is {self.host.robot_id!r}"
        elif self.host.fault_from_state is not None:
            reason = self.host.fault_from_state
        elif (future := future_problem(job.created_at, datetime.now(UTC), "job")) is not None:
            reason = future
        elif len(p.queue) >= MAX_QUEUE:
            reason = f"{len(p.queue)} jobs are queued already; the most is {MAX_QUEUE}"
        else:
            created, latest = parse_time(job.created_at), self.host.latest_created
            if created is not None and latest is not None and created < latest:
                reason = f"job was made at {job.created_at}, before the current plan (replayed or stale job)"
        if reason is None:
            last = self.jobs[p.queue[-1]] if p.queue else None
            expected = last.stops[-1].cell if last is not None else self.host.cell
            if last is None and self.host.state == "driving":
                reason = "the robot is driving a plan: stop it or let it arrive, then send the job"
            elif job.start != expected:
                where = "the last queued job ends at" if last is not None else "the robot is at"
                reason = f"job starts at {list(job.start)} but {where} {list(expected)}"
        if reason is not None:
            self.host.refusals.add(job_key(job), reason)  # never taken when it comes again
            self.host.report("job_rejected", job_id=job.job_id, reason=reason)
            return False
        if self.store is not None and self._writer is not None:
            self._writer.submit(_quietly, self.store.add, job.job_id, document or job_document(job))
        first = not p.queue
        self.jobs[job.job_id] = job
        p.queue.append(job.job_id)
        if first:
            self._begin()
        self._save()
        self.host.report("job_accepted", job_id=job.job_id, stops=len(job.stops))
        return True

    # -- the loop ------------------------------------------------------------------------------
    def wake(self) -> None:
        """Something the queue may act on happened (a job, a command, a leg's end, a resume)."""
        self._wake.set()

    async def run(self) -> None:
        """Check incoming jobs, start legs, end waits: when woken, or at a timed wait's end (an idle
        robot's queue costs its loop nothing)."""
        while True:
            self._wake.clear()
            await self._intake_once()
            self.step()
            if self._wake.is_set() or self._incoming:
                continue
            if self.progress.phase == "waiting" and self._deadline is not None:
                await sleep_or_wake(self.clock, self._deadline, self._wake)
            else:
                await self._wake.wait()

    def step(self) -> None:
        """Move the current job on if it can: a leg to start, a timed wait that is over."""
        job = self.current
        if job is None or self.host.state not in ("idle",) or self.host.link_problem is not None:
            return  # stopped, e-stopped, faulted, cut off (or driving a leg): the job waits
        p = self.progress
        if p.phase == "driving" and not self._leg_running:
            leg = job.leg_plan(p.stop, done=p.leg_done, revision=p.leg_revision)
            self._leg_running = True
            if not self.host.submit_plan(leg, "job", trusted=True):
                self._leg_running = False
                self._cancel(job, "its leg could not start (see the plan_rejected event)")
        elif p.phase == "waiting" and self._deadline is not None and self.clock.now() >= self._deadline:
            self._advance(job)

    def plan_ended(self, plan: Plan, arrived: bool, done: int) -> None:
        """The service's executor is done with ``plan``: arrived, or stopped after ``done`` moves."""
        job = self.current
        if job is None or plan.plan_id != f"{job.job_id}/{self.progress.stop}":
            return
        self._leg_running = False
        self.wake()
        if arrived:
            self._arrived(job)
        else:
            self.progress.leg_done += done
            self.progress.leg_revision += 1
            self._save()

    def command(self, cmd: Command) -> str | None:
        """``confirm`` (go on from the stop waited at) or ``cancel`` (end the current job); None
        when done, else why not (the service answers the sender)."""
        self.wake()
        job = self.current
        if job is None:
            return f"{cmd.command}: the robot has no job"
        if cmd.job_id is not None and cmd.job_id != job.job_id:
            return f"{cmd.command}: job {cmd.job_id} is not the current job {job.job_id}"
        if cmd.command == "cancel":
            self._cancel(job, "cancelled")
            return None
        p = self.progress
        if p.phase != "waiting" or job.stops[p.stop].wait != "confirm":
            return (f"confirm: the job is not waiting for a confirmation (stop {p.stop} "
                    f"is {'being driven to' if p.phase == 'driving' else 'a timed wait'})")
        if cmd.stop is not None and cmd.stop != p.stop:
            return f"confirm: stop {cmd.stop} is not the stop waited at ({p.stop})"
        self._advance(job)
        return None

    # -- moving on -----------------------------------------------------------------------------
    def _begin(self) -> None:
        """The head of the queue starts at its first stop."""
        p = self.progress
        p.stop, p.phase, p.leg_revision, p.leg_done, p.wait_until = 0, "driving", 1, 0, None
        self._deadline = None
        self._leg_running = False

    def _arrived(self, job: Job) -> None:
        p = self.progress
        stop = job.stops[p.stop]
        p.phase = "waiting"
        if stop.wait == "time":
            p.wait_until = time.time() + stop.wait_s
            self._deadline = self.clock.now() + stop.wait_s
        log.info("job %s: arrived at stop %d of %d (%s)", job.job_id, p.stop + 1, len(job.stops), stop.label)
        fields = {"job_id": job.job_id, "stop": p.stop, "stops": len(job.stops), "place": stop.label,
                  "cell": stop.cell, "waiting": stop.wait}
        # said only once it is on disk: a restart, however sudden, must not report the stop again
        self._save(then=lambda: self.host.report("arrived_at", **fields))

    def _advance(self, job: Job) -> None:
        self.wake()  # the next leg (or the next job) starts at the next step
        p = self.progress
        if p.stop + 1 < len(job.stops):
            p.stop, p.phase, p.leg_revision, p.leg_done, p.wait_until = p.stop + 1, "driving", 1, 0, None
            self._deadline = None
            self._save()
            return
        self._finish(job, "job_done", stops=len(job.stops))

    def _cancel(self, job: Job, reason: str) -> None:
        if self.progress.phase == "driving":
            self.host.halt()
        self._leg_running = False
        self._finish(job, "job_cancelled", reason=reason, stop=self.progress.stop)

    def _finish(self, job: Job, event: str, **fields: Any) -> None:
        self.wake()
        p = self.progress
        p.queue.pop(0)
        del self.jobs[job.job_id]
        p.finished.append(job.job_id)
        del p.finished[:-200]
        if p.queue:
            self._begin()
        else:
            p.phase, p.wait_until, self._deadline = "driving", None, None
        log.info("job %s: %s", job.job_id, event)
        # said once on disk, after the last stop's arrived_at (which waits for its own save)
        self._save([job.job_id], then=lambda: self.host.report(event, job_id=job.job_id, **fields))

    def _save(self, drop: list[str] | None = None, then: Callable[[], None] | None = None) -> None:
        """Queue the progress for writing (on the writer thread, after the state it follows);
        ``then`` runs on the loop once it is written (at once without a store)."""
        if self.store is None or self._writer is None:
            if then is not None:
                then()
            return
        written = self._writer.submit(_quietly, self.store.save, self.progress.to_json(), drop or [])
        if then is not None:
            loop = asyncio.get_running_loop()
            written.add_done_callback(lambda _: loop.call_soon_threadsafe(then))

    def _monotonic(self, wall: float | None) -> float | None:
        if wall is None:
            return None
        return self.clock.now() + max(0.0, wall - time.time())


#: Where a job document names its id, looked for in its first bytes only.
_JOB_ID = re.compile(rb'"job_id"\s*:\s*"([A-Za-z0-9_.:-]{1,64})"')


def _named_job_id(document: bytes) -> str | None:
    """The id a job document dropped unread names for itself, so its sender hears of the drop
    (a label for the answer only: nothing else is taken from a document that was not checked)."""
    found = _JOB_ID.search(document[:4096])
    return found.group(1).decode("ascii") if found else None


def _quietly(func: Callable[..., None], *args: Any) -> None:
    """Run a save on the writer thread; a failing disk is logged, never raised."""
    try:
        func(*args)
    except OSError as exc:
        log.error("cannot save the job queue: %s", exc)
