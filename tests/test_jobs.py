"""Deliveries: the job message, and the simulated robot driving jobs stop by stop (simulated time).

The end-to-end run over a real broker, with the runtime restarted between stops, is in
``test_deliveries.py``.
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import Awaitable, Callable
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Any

import pytest

from gridcourier.errors import PlanError
from gridcourier.grid import Course, Direction, directions_to_cells
from gridcourier.jobs import MAX_STOPS, Job, Stop
from gridcourier.protocol import Command, RobotEvent, parse_robot_message
from gridcourier.runtime.config import RuntimeConfig
from gridcourier.runtime.hardware.sim import SimRobot
from gridcourier.runtime.link.intake import ThreadChecker
from gridcourier.runtime.motion.clock import SimulatedClock
from gridcourier.runtime.service import RobotService
from gridcourier.signing import sign

R, D, L, U = Direction.RIGHT, Direction.DOWN, Direction.LEFT, Direction.UP
COURSE = Course(rows=4, cols=6, source=(0, 0), destination=(3, 5), obstacles=frozenset({(1, 1), (2, 3)}))


def three_stops(waits: tuple[str, str, str] = ("confirm", "time", "confirm"), wait_s: float = 2.0) -> Job:
    """(0,0) -> (0,3) -> (3,3)... a job of three legs on COURSE."""
    legs = [((0, 3), (R, R, R)), ((3, 4), (R, D, D, D)), ((3, 0), (L, L, L, L))]
    stops = tuple(Stop(cell=cell, directions=moves, wait=w, wait_s=wait_s if w == "time" else 0.0,
                       name=f"p{i}") for i, ((cell, moves), w) in enumerate(zip(legs, waits, strict=True)))
    return Job(stops=stops, start=(0, 0), robot_id="courier-1", created_at="2026-12-15T19:00:00.000Z",
               course_digest=COURSE.digest)


# -- the wire contract ---------------------------------------------------------------------------
def test_a_job_round_trips_and_each_leg_ends_at_its_stop() -> None:
    job = three_stops()
    again = Job.from_json(job.to_json())
    assert again == job
    assert job.to_dict()["stops"][1]["wait"] == 2.0 and job.to_dict()["stops"][0]["wait"] == "confirm"
    for i, stop in enumerate(job.stops):
        assert directions_to_cells(job.leg_start(i), stop.directions)[-1] == stop.cell
    leg = job.leg_plan(1, done=2, revision=3)
    assert (leg.plan_id, leg.revision, leg.start, leg.directions) == (f"{job.job_id}/1", 3, (1, 4), (D, D))


@pytest.mark.parametrize(("change", "message"), [
    (lambda d: d["stops"][0].update(cell=[0, 2]), "ends at [0, 3], not at the stop [0, 2]"),
    (lambda d: d["stops"][0].update(wait="soon"), "wait must be"),
    (lambda d: d["stops"][0].update(wait=-1), "0-86400 seconds"),
    (lambda d: d["stops"][0].update(wait=float("inf")), "not a JSON number"),
    (lambda d: d["stops"][0].update(array=["9"]), "not a direction code"),
    (lambda d: d["stops"][0].update(extra=1), "unknown field 'extra'"),
    (lambda d: d.update(stops=[]), "1-64 stops"),
    (lambda d: d.update(stops=d["stops"] * 30), "1-64 stops"),
    (lambda d: d.update(version=2), "version 2 is not supported"),
    (lambda d: d.update(kind="plan"), "message on the job topic"),
    (lambda d: d.pop("start"), "missing field 'start'"),
    (lambda d: d.update(job_id="a/b"), "without '/'"),
    (lambda d: d["stops"][0].update(name="a,b"), "without a comma"),
    (lambda d: d.update(course_digest="md5:x"), "course_digest must be"),
])
def test_a_malformed_job_is_one_line_naming_the_problem(change: Callable[[dict[str, Any]], None],
                                                       message: str) -> None:
    data = three_stops().to_dict()
    change(data)
    with pytest.raises(PlanError, match=message.replace("[", r"\[").replace("]", r"\]")) as info:
        Job.from_json(json.dumps(data))
    assert "\n" not in str(info.value)
    assert MAX_STOPS == 64


def test_job_commands_and_events_are_part_of_the_contract() -> None:
    cmd = Command.from_json(Command(command="confirm", job_id="j1", stop=2).to_json())
    assert (cmd.command, cmd.job_id, cmd.stop) == ("confirm", "j1", 2)
    with pytest.raises(PlanError, match="stop must be a stop number"):
        Command.from_json(b'{"command": "confirm", "stop": true}')
    event = parse_robot_message("event", RobotEvent(event="arrived_at", job_id="j1", stop=0, stops=3,
                                                    place="kitchen", waiting="confirm").to_json().encode())
    assert isinstance(event, RobotEvent) and (event.place, event.stop) == ("kitchen", 0)


# -- the robot -----------------------------------------------------------------------------------
class Robot:
    """A service on the simulator in simulated time, with helpers to wait for its events."""

    def __init__(self, state_file: Path | None = None, key: Path | None = None,
                 cell: tuple[int, int] = (0, 0), course: Course | None = COURSE) -> None:
        self.clock = SimulatedClock()
        self.sim = SimRobot(self.clock, seed=1)
        config = RuntimeConfig(course=course, state_file=str(state_file) if state_file else None,
                               plan_key_file=str(key) if key else None, start_cell=cell)
        self.service = RobotService(config, self.sim, self.clock, checker=ThreadChecker)
        self.task: asyncio.Task[None] | None = None

    def names(self) -> list[str]:
        return [e["event"] for e in self.service.events]

    def of(self, name: str) -> list[dict[str, Any]]:
        return [e for e in self.service.events if e["event"] == name]

    async def until(self, check: Callable[[], bool], limit_s: float = 120.0) -> None:
        end = self.clock.now() + limit_s
        while not check():
            assert self.clock.now() < end, f"timed out; events {self.names()}"
            await self.clock.sleep_until(self.clock.now() + 0.05)

    async def __aenter__(self) -> Robot:
        self.task = asyncio.create_task(self.service.run())
        await self.clock.sleep_until(self.clock.now() + 0.05)
        return self

    async def __aexit__(self, *_: object) -> None:
        assert self.task is not None
        self.task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await self.task


def answered(robot: Robot, count: int) -> bool:
    return len(robot.of("job_accepted")) + len(robot.of("job_rejected")) >= count


def run(coro: Callable[[], Awaitable[None]]) -> None:
    asyncio.run(coro())


def test_a_job_of_three_stops_is_driven_stop_by_stop_and_waits_at_each() -> None:
    job = three_stops()

    async def go() -> None:
        async with Robot() as robot:
            service = robot.service
            await service.on_mqtt("job", job.to_json().encode())
            await robot.until(lambda: bool(robot.of("arrived_at")))
            assert robot.of("job_accepted")[0]["stops"] == 3
            first = robot.of("arrived_at")[0]
            assert (first["stop"], first["place"], first["cell"], first["waiting"]) == \
                (0, "p0", [0, 3], "confirm")
            state = service.status()
            assert (state.job_id, state.stop, state.waiting, state.place) == (job.job_id, 0, "confirm", "p0")
            assert "waiting for a confirmation at p0" in service.summary()
            # it waits: no confirmation, no move
            await robot.clock.sleep_until(robot.clock.now() + 3)
            assert len(robot.of("arrived_at")) == 1 and service.cell == (0, 3)
            # a confirmation for another stop or another job is refused, and says why
            await service.on_mqtt("cmd", Command(command="confirm", stop=1).to_json().encode())
            await service.on_mqtt("cmd", Command(command="confirm", job_id="other").to_json().encode())
            reasons = [e["reason"] for e in robot.of("command_rejected")]
            assert "stop 1 is not the stop waited at (0)" in reasons[0]
            assert "is not the current job" in reasons[1]
            # a plan from elsewhere is refused while the job runs
            from gridcourier.protocol import Plan
            assert not service.submit_plan(Plan(directions=(D,), start=(0, 3)), "mqtt")
            assert "cancel it first" in robot.of("plan_rejected")[-1]["reason"]
            right = Command(command="confirm", job_id=job.job_id, stop=0)
            await service.on_mqtt("cmd", right.to_json().encode())
            # stop 1 is a timed wait of 2 s: it goes on by itself
            await robot.until(lambda: len(robot.of("arrived_at")) == 2)
            arrived_1 = robot.clock.now()
            assert service.status().waiting == "time" and 0 < (service.status().wait_left_s or 0) <= 2
            await robot.until(lambda: len(robot.of("arrived_at")) == 3)
            assert robot.clock.now() - arrived_1 >= 2.0
            assert service.cell == (3, 0)
            await service.on_mqtt("cmd", b'{"command": "confirm"}')
            await robot.until(lambda: bool(robot.of("job_done")))
            assert service.status().job_id is None and service.state == "idle"
            # the same job again (a redelivered retained message) is not done twice
            await service.on_mqtt("job", job.to_json().encode())
            await robot.clock.sleep_until(robot.clock.now() + 1)
            assert len(robot.of("job_accepted")) == 1

    run(go)


def test_a_cancel_mid_leg_stops_the_motors_and_ends_the_job() -> None:
    job = three_stops()

    async def go() -> None:
        async with Robot() as robot:
            await robot.service.on_mqtt("job", job.to_json().encode())
            await robot.until(lambda: robot.service.state == "driving")
            await robot.clock.sleep_until(robot.clock.now() + 0.5)
            await robot.service.on_mqtt("cmd", b'{"command": "cancel"}')
            await robot.clock.sleep_until(robot.clock.now() + 0.1)
            assert robot.sim.duty == (0.0, 0.0)
            cancelled = robot.of("job_cancelled")
            assert cancelled and cancelled[0]["job_id"] == job.job_id and cancelled[0]["stop"] == 0
            await robot.clock.sleep_until(robot.clock.now() + 2)
            assert robot.service.state == "idle" and not robot.of("arrived_at")
            assert robot.service.status().job_id is None

    run(go)


def test_an_estop_mid_leg_pauses_the_job_and_resume_finishes_the_leg() -> None:
    job = three_stops()

    async def go() -> None:
        async with Robot() as robot:
            await robot.service.on_mqtt("job", job.to_json().encode())
            await robot.until(lambda: bool(robot.of("move_done")))
            await robot.service.on_mqtt("cmd", b"estop")
            await robot.clock.sleep_until(robot.clock.now() + 1)
            assert robot.sim.duty == (0.0, 0.0) and not robot.of("arrived_at")
            stopped_at = robot.service.cell
            await robot.service.on_mqtt("cmd", b"resume")
            await robot.until(lambda: bool(robot.of("arrived_at")))
            assert robot.service.cell == (0, 3) and stopped_at != (0, 3)

    run(go)


@pytest.mark.parametrize("problem", ["start", "robot", "course", "queue", "leg", "signature"])
def test_a_job_the_robot_cannot_do_is_rejected_with_the_reason(tmp_path: Path, problem: str) -> None:
    job = three_stops()
    key = tmp_path / "key"
    key.write_bytes(b"k" * 32)
    key.chmod(0o600)
    expected = {"start": "job starts at [1, 0] but the robot is at [0, 0]",
                "robot": "job is for robot 'other'", "course": "made for another course",
                "queue": "jobs are queued already", "leg": "enters obstacle [1, 1]",
                "signature": "job is not signed"}[problem]
    from dataclasses import replace

    if problem == "start":
        job = replace(job, start=(1, 0), stops=(Stop(cell=(2, 0), directions=(D,)),))
    elif problem == "robot":
        job = replace(job, robot_id="other")
    elif problem == "course":
        job = replace(job, course_digest="sha256:" + "0" * 32)
    elif problem == "leg":
        job = replace(job, stops=(Stop(cell=(2, 1), directions=(R, D, D)),))

    async def go() -> None:
        async with Robot(key=key if problem == "signature" else None) as robot:
            if problem == "queue":  # eight jobs queue up behind one another; a ninth is refused
                here = (0, 0)
                for i in range(9):
                    nxt = (0, 1) if here == (0, 0) else (0, 0)
                    move = R if here == (0, 0) else L
                    queued = Job(stops=(Stop(cell=nxt, directions=(move,)),), start=here, job_id=f"j{i}")
                    await robot.service.on_mqtt("job", queued.to_json().encode())
                    await robot.until(partial(answered, robot, i + 1))
                    here = nxt
            else:
                await robot.service.on_mqtt("job", job.to_json().encode())
                await robot.until(lambda: bool(robot.of("job_rejected")))
            assert expected in robot.of("job_rejected")[-1]["reason"], robot.of("job_rejected")
            assert robot.sim.duty == (0.0, 0.0) or problem == "queue"

    run(go)


def test_a_signed_job_is_taken_by_a_robot_with_the_key(tmp_path: Path) -> None:
    key = tmp_path / "key"
    key.write_bytes(b"k" * 32)
    key.chmod(0o600)
    job = sign(three_stops(), b"k" * 32)

    async def go() -> None:
        async with Robot(key=key) as robot:
            await robot.service.on_mqtt("job", job.to_json().encode())
            await robot.until(lambda: bool(robot.of("arrived_at")))
            tampered = json.loads(job.to_json())
            tampered["job_id"] = "another"
            await robot.service.on_mqtt("job", json.dumps(tampered).encode())
            await robot.until(lambda: bool(robot.of("job_rejected")))
            assert "signature does not match" in robot.of("job_rejected")[0]["reason"]

    run(go)


def test_the_job_survives_restarts_and_no_stop_is_reported_twice(tmp_path: Path) -> None:
    state = tmp_path / "state.json"
    job = three_stops(("confirm", "confirm", "confirm"))
    arrivals: list[int] = []

    async def go() -> None:
        # run 1: arrive at stop 0, then the runtime ends while it waits for the confirmation
        async with Robot(state) as robot:
            await robot.service.on_mqtt("job", job.to_json().encode())
            await robot.until(lambda: bool(robot.of("arrived_at")))
            arrivals.extend(e["stop"] for e in robot.of("arrived_at"))
        # run 2: still waiting at stop 0 (nothing said twice); confirm, and stop it mid-leg
        async with Robot(state, cell=(3, 5)) as robot:
            status = robot.service.status()
            assert (status.job_id, status.stop, status.waiting, status.cell) == \
                (job.job_id, 0, "confirm", (0, 3))
            await robot.service.on_mqtt("job", job.to_json().encode())  # the retained job, redelivered
            await robot.service.on_mqtt("cmd", b'{"command": "confirm"}')
            await robot.until(lambda: len(robot.of("move_done")) >= 2)
            mid_leg = robot.service.cell
            assert not robot.of("arrived_at") and not robot.of("job_accepted")
        # run 3: the leg goes on from where it stopped, to stops 1 and 2
        async with Robot(state) as robot:
            assert robot.service.cell == mid_leg
            await robot.until(lambda: bool(robot.of("arrived_at")))
            assert robot.of("plan_accepted")[0].get("resumed_from", 0) >= 2
            await robot.service.on_mqtt("cmd", b'{"command": "confirm"}')
            await robot.until(lambda: len(robot.of("arrived_at")) == 2)
            await robot.service.on_mqtt("cmd", b'{"command": "confirm"}')
            await robot.until(lambda: bool(robot.of("job_done")))
            arrivals.extend(e["stop"] for e in robot.of("arrived_at"))
            assert robot.service.cell == (3, 0)
        # run 4: the job is done; it stays done
        async with Robot(state) as robot:
            await robot.service.on_mqtt("job", job.to_json().encode())
            await robot.clock.sleep_until(robot.clock.now() + 1)
            assert robot.service.status().job_id is None and not robot.of("job_accepted")

    run(go)
    assert arrivals == [0, 1, 2]


def test_a_corrupt_jobs_file_is_moved_aside_and_the_robot_starts_without_jobs(tmp_path: Path) -> None:
    state = tmp_path / "state.json"
    folder = tmp_path / "state.json.jobs"
    folder.mkdir()
    (folder / "progress.json").write_text('{"version": 1, "queue": ["gone"], "stop": 0}')

    async def go() -> None:
        async with Robot(state) as robot:
            status = robot.service.status()
            assert status.job_id is None and "jobs file" in (status.state_problem or "")
            assert (folder / "progress.json.corrupt").exists()

    run(go)


def test_jobs_dropped_in_a_burst_are_refused_by_their_own_id() -> None:
    """A job dropped unread in a burst was refused without its job_id: its sender never heard."""
    from gridcourier.runtime.jobs.jobs import MAX_PENDING

    async def go() -> None:
        async with Robot() as robot:
            jobs = [replace(three_stops(), job_id=f"burst-{i}") for i in range(MAX_PENDING + 2)]
            for job in jobs:  # all at once: the checker sees the first only after the burst
                robot.service.jobs.submit_payload(job.to_json().encode())
            await robot.until(lambda: answered(robot, len(jobs)))
            dropped = [e for e in robot.of("job_rejected") if "dropped unread" in e["reason"]]
            assert [e["job_id"] for e in dropped] == ["burst-0", "burst-1"]

    run(go)
