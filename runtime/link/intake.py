"""Plan documents are parsed and checked in a process of their own, never beside the encoder-PID loop.

Measured on 2 cores: a plan of 1 MB takes about 70 ms to parse and check in Python. In a thread
of the robot's process it still holds the interpreter's lock in long C stretches (the JSON
scanner, frozenset), and the PID loop's period error reached 25 ms (p99) behind a flood of such
plans. A worker process shares no lock with the loop: only the raw bytes go to it and only a
compact answer comes back::

    loop:   payload (bytes) ----------------------> worker process: bounded parse (untrusted.py),
            <-- ("ok", fields, direction bytes)               signature, the robot's course, the walk
            <-- ("error", one-line reason)
            <-- ("resume", ...) the plan a restart interrupted: checked on the loop, against
                                the route left (once per restart)

The worker is started once (``spawn``: nothing of the running loop is inherited) with the key and
the course; if it dies it is started again and the plan is rejected with the reason.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import multiprocessing
import os
import sys
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from gridcourier.errors import PlanError
from gridcourier.fields import check_fits, check_on_grid, same_map
from gridcourier.grid import Cell, Course, Direction
from gridcourier.jobs import Job, Stop
from gridcourier.protocol import Plan
from gridcourier.protocol.vda5050 import VALIDATION_ERROR, Order, VdaError
from gridcourier.signing import verify

log = logging.getLogger(__name__)

_DIRECTIONS = tuple(Direction)

#: How much lower the checker's CPU priority is than the robot's (``nice``).
NICENESS = 10


def check_route(plan: Plan, start: Cell, route: Sequence[int], key: bytes | None,
                course: Course | None) -> None:
    """PlanError unless ``plan`` is signed as ``key`` requires and ``route`` from ``start`` stays on
    the robot's known grid: its own ``course``, else the plan's, else at least on some grid."""
    if key is not None:
        verify(plan, key)
    if plan.course_digest is not None and course is not None and plan.course_digest != course.digest:
        raise PlanError(f"plan was made for another course (digest {plan.course_digest}) than this "
                        f"robot's ({course.digest})")
    if course is not None:
        if plan.course is not None and not same_map(plan.course, course):
            raise PlanError(f"plan was made for another course ({plan.course.rows}x{plan.course.cols}, "
                            f"{len(plan.course.obstacles)} obstacles) than this robot's "
                            f"({course.rows}x{course.cols}, {len(course.obstacles)} obstacles)")
        check_fits(course, start, route)
    elif plan.course is not None:
        check_fits(plan.course, start, route)
    else:
        check_on_grid(start, route)


def parse_and_check(payload: bytes | Any, here: Cell, key: bytes | None, course: Course | None,
                    resume: tuple[str, int] | None) -> tuple[Plan, bool]:
    """The plan in ``payload``, checked from its start (else ``here``); True when it is the plan a
    restart interrupted (``resume``), which is left for the caller to check against the route left."""
    plan = Plan.from_json(payload) if isinstance(payload, (bytes, str)) else Plan.from_dict(payload)
    if resume is not None and (plan.plan_id, plan.revision) == resume:
        return plan, True
    check_route(plan, plan.start if plan.start is not None else here, plan.directions, key, course)
    return plan, False


def parse_and_check_job(payload: bytes | Any, key: bytes | None, course: Course | None) -> Job:
    """The job in ``payload``: signed as ``key`` requires, made for the robot's course, and every
    leg on it (or at least on some grid, for a robot that knows no course)."""
    job = Job.from_json(payload) if isinstance(payload, (bytes, str)) else Job.from_dict(payload)
    if key is not None:
        verify(job, key)
    if course is not None and job.course_digest is not None and job.course_digest != course.digest:
        raise PlanError(f"job was made for another course (digest {job.course_digest}) than this robot's "
                        f"({course.digest})")
    places = course.place_map() if course is not None else {}
    for i, stop in enumerate(job.stops):
        # a course that names its places wins: a stop may not call a cell by another place's name
        # (a course without names cannot judge one)
        if places and stop.name is not None and places.get(stop.name) != stop.cell:
            where = places.get(stop.name)
            has = f"has it at {list(where)}" if where is not None else "has no place by that name"
            raise PlanError(f"job stop {i} is named {stop.name!r} at {list(stop.cell)}, but this robot's "
                            f"course {has}")
        try:
            if course is not None:
                check_fits(course, job.leg_start(i), stop.directions)
            else:
                check_on_grid(job.leg_start(i), stop.directions)
        except PlanError as exc:
            raise PlanError(f"job stop {i} ({stop.label}): {exc}") from None
    return job


def _compact_job(job: Job) -> tuple[Any, ...]:
    fields = {"job_id": job.job_id, "start": job.start, "robot_id": job.robot_id,
              "course_digest": job.course_digest, "created_at": job.created_at, "signature": job.signature}
    stops = [(s.cell, s.wait, s.wait_s, s.name, bytes(s.directions)) for s in job.stops]
    return ("ok", fields, stops)


def _job_from_compact(answer: tuple[Any, ...]) -> Job:
    stops = tuple(Stop(cell=cell, wait=wait, wait_s=wait_s, name=name,
                       directions=tuple(map(_DIRECTIONS.__getitem__, moves)))
                  for cell, wait, wait_s, name, moves in answer[2])
    return Job(stops=stops, **answer[1])


# -- the worker process ------------------------------------------------------------------------
_worker_key: bytes | None = None
_worker_course: Course | None = None


_worker_watched = False


def _start_worker(key: bytes | None, course: Course | None) -> None:
    """In the worker, once: take the key and the course; let go of the robot's terminal or
    journal; and end when the robot's process ends, even by SIGKILL (nothing else would tell it)."""
    global _worker_key, _worker_course, _worker_watched
    _worker_key, _worker_course = key, course
    if _worker_watched:
        return
    _worker_watched = True
    devnull = os.open(os.devnull, os.O_RDWR)
    for fd in (0, 1, 2):  # a pipe the parent's caller waits on must close when the parent dies
        os.dup2(devnull, fd)
    # below the robot's own process: on a busy Pi the encoder-PID loop and the e-stop come first
    with contextlib.suppress(OSError):
        os.nice(NICENESS)
    parent = os.getppid()

    def watch() -> None:
        while True:
            time.sleep(0.25)
            if os.getppid() != parent:
                os._exit(0)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _work(payload: bytes, here: Cell, resume: tuple[str, int] | None) -> tuple[Any, ...]:
    """In the worker: a compact answer (no Course, directions as bytes) or the reason for refusal."""
    try:
        plan, resuming = parse_and_check(payload, here, _worker_key, _worker_course, resume)
    except PlanError as exc:
        return ("error", str(exc))
    if resuming:
        return ("resume",)
    fields = {"plan_id": plan.plan_id, "revision": plan.revision, "robot_id": plan.robot_id,
              "course_digest": plan.course_digest,
              "start": plan.start, "heading": plan.heading, "algo": plan.algo,
              "created_at": plan.created_at, "signature": plan.signature}
    return ("ok", fields, bytes(plan.directions))


def _work_job(payload: bytes) -> tuple[Any, ...]:
    """In the worker: a job's compact form, or the reason it is refused."""
    try:
        return _compact_job(parse_and_check_job(payload, _worker_key, _worker_course))
    except PlanError as exc:
        return ("error", str(exc))


def _work_vda(payload: bytes) -> tuple[Any, ...]:
    """In the worker: a VDA 5050 order parsed and its structure checked, or why it is refused."""
    try:
        return ("ok", Order.from_json(payload))
    except VdaError as exc:
        return ("refused", exc.error_type, str(exc), exc.references)
    except PlanError as exc:
        return ("refused", VALIDATION_ERROR, str(exc), ())


def _start_resource_tracker() -> None:
    """Start multiprocessing's resource tracker with a real standard error.

    The tracker hands ``sys.stderr``'s descriptor to its own process; inside a Textual app (the
    console, a test driving it) ``sys.stderr`` is a capture whose ``fileno()`` is -1, and the start
    fails with "bad value(s) in fds_to_keep". The real stream stands in for that moment only.
    """
    from multiprocessing import resource_tracker

    stream = sys.stderr
    try:
        usable = stream is not None and stream.fileno() >= 0
    except (AttributeError, OSError, ValueError):
        usable = False
    if usable or sys.__stderr__ is None:
        resource_tracker.ensure_running()
        return
    sys.stderr = sys.__stderr__
    try:
        resource_tracker.ensure_running()
    finally:
        sys.stderr = stream


class PlanChecker:
    """Checks plan documents in one worker process; ``await check(...)`` from the loop."""

    #: Whether :meth:`start` has work to do (the service runs it in a thread before its loops).
    needs_start = True

    def __init__(self, key: bytes | None, course: Course | None) -> None:
        self.key = key
        self.course = course
        self._pool: ProcessPoolExecutor | None = None

    def _executor(self) -> ProcessPoolExecutor:
        if self._pool is None:
            _start_resource_tracker()
            self._pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"),
                                             initializer=_start_worker, initargs=(self.key, self.course))
        return self._pool

    def start(self) -> None:
        """Start the worker now (a second or so on a Pi), not when the first plan arrives."""
        self._executor().submit(_start_worker, self.key, self.course).result(timeout=60)

    async def _in_worker(self, what: str, work: Callable[..., tuple[Any, ...]],
                         *args: Any) -> tuple[Any, ...]:
        """``work(*args)`` in the worker: its answer, or PlanError (a refusal, or a worker that
        failed or died: it is started again for the next document)."""
        loop = asyncio.get_running_loop()
        try:
            answer = await loop.run_in_executor(self._executor(), work, *args)
        except BrokenProcessPool:
            log.error("the plan checker's process died; starting it again")
            self.close()
            raise PlanError(f"the {what} could not be checked (its checker process died)") from None
        except Exception as exc:  # the boundary: whatever went wrong there, the robot goes on
            log.exception("the %s checker failed", what)
            raise PlanError(f"the {what} could not be checked ({type(exc).__name__})") from None
        if answer[0] == "error":
            raise PlanError(answer[1])
        return answer

    async def check(self, payload: bytes, here: Cell, resume: tuple[str, int] | None) -> Plan | None:
        """The checked plan (its course left out: it was checked), or None for the plan a restart
        interrupted (the caller parses and checks that one); PlanError with the reason otherwise."""
        answer = await self._in_worker("plan", _work, payload, here, resume)
        if answer[0] == "resume":
            return None
        directions = tuple(map(_DIRECTIONS.__getitem__, answer[2]))
        return Plan(directions=directions, **answer[1])

    async def check_job(self, payload: bytes) -> Job:
        """The checked job; PlanError with the reason otherwise."""
        return _job_from_compact(await self._in_worker("job", _work_job, payload))

    async def check_vda_order(self, payload: bytes) -> Order:
        """The VDA 5050 order in ``payload``, its structure checked (its cells are the vehicle's to
        judge); VdaError with the standard's error type otherwise."""
        answer = await self._in_worker("order", _work_vda, payload)
        if answer[0] == "refused":
            raise VdaError(answer[1], answer[2], answer[3])
        order: Order = answer[1]
        return order

    def close(self) -> None:
        """Stop the worker."""
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None


class ThreadChecker(PlanChecker):
    """The same checks in a thread of this process: for tests that make many short-lived robots
    (no process to start for each), never for a robot on a broker (it shares the loop's lock)."""

    needs_start = False

    def start(self) -> None:
        """Nothing to start."""

    async def check(self, payload: bytes, here: Cell, resume: tuple[str, int] | None) -> Plan | None:
        """As :meth:`PlanChecker.check`, in a thread."""
        plan, resuming = await asyncio.to_thread(parse_and_check, payload, here, self.key, self.course,
                                                 resume)
        return None if resuming else plan

    async def check_job(self, payload: bytes) -> Job:
        """As :meth:`PlanChecker.check_job`, in a thread."""
        return await asyncio.to_thread(parse_and_check_job, payload, self.key, self.course)

    async def check_vda_order(self, payload: bytes) -> Order:
        """As :meth:`PlanChecker.check_vda_order`, in a thread."""
        return await asyncio.to_thread(Order.from_json, payload)
