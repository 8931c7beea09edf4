"""Simulated robot services for tests: build them, run them until they arrive."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator, Coroutine
from dataclasses import dataclass
from typing import Any

from gridcourier.launch.robot import Robot, assemble
from gridcourier.mqtt import Backoff
from gridcourier.runtime.config import DriveConfig, RuntimeConfig
from gridcourier.runtime.hardware.sim import SimParams, SimRobot
from gridcourier.runtime.link.mqtt_link import MqttLink
from gridcourier.runtime.motion.clock import MonotonicClock
from gridcourier.runtime.service import RobotService

#: The simulated robots of the tests drive 1.7 times the calibrated speeds: the same moves and
#: checks, less waiting (a test that needs the calibrated robot passes ``drive=``).
BRISK = DriveConfig().faster(1.7)


def make_linked(robot: str = "courier-1", mqtt_url: str | None = None, *, seed: int = 3,
                backoff: Backoff | None = None, **config: Any) -> Robot:
    """A real-time service on a simulated robot, wired to its links as ``gridcourier runtime`` wires it."""
    clock = MonotonicClock()
    course = config.get("course")
    # the simulated robot is calibrated for its course's cells (its wheels are known exactly)
    config.setdefault("drive", BRISK.for_cell(course.frame.cell_m) if course and course.frame else BRISK)
    sim = SimRobot(clock, seed=seed, params=SimParams(cell_m=config["drive"].cell_m))
    return assemble(RuntimeConfig(robot_id=robot, mqtt_url=mqtt_url, **config), sim, clock, backoff=backoff)


def make_robot(robot: str = "courier-1", mqtt_url: str | None = None, *, seed: int = 3,
               **config: Any) -> tuple[RobotService, list[Coroutine[Any, Any, None]]]:
    """A real-time service on a simulated robot, and the link tasks to run beside it."""
    linked = make_linked(robot, mqtt_url, seed=seed, **config)
    return linked.service, linked.tasks


@dataclass
class OnBroker:
    """A robot running on a broker: its service, simulated hardware, link and task."""

    service: RobotService
    sim: SimRobot
    link: MqttLink
    task: asyncio.Task[None]


async def start_on_broker(port: int, robot: str, *, seed: int = 0, telemetry_hz: float = 10,
                          record_periods: bool = False, timeout_s: float = 10) -> OnBroker:
    """A real-time simulated robot on the broker at ``port``, running, with both of its connections
    subscribed (so a plan or a command sent now is heard). Tests and benchmarks start robots here."""
    clock = MonotonicClock()
    sim = SimRobot(clock, seed=seed)
    config = RuntimeConfig(robot_id=robot, mqtt_url=f"mqtt://127.0.0.1:{port}", telemetry_hz=telemetry_hz)
    linked = assemble(config, sim, clock)
    assert linked.link is not None
    linked.service.controller.record_periods = record_periods
    task = asyncio.create_task(linked.service.run(linked.tasks))
    await asyncio.wait_for(linked.link.subscribed.wait(), timeout_s)
    return OnBroker(linked.service, sim, linked.link, task)


def has_event(service: RobotService, *names: str) -> bool:
    """Whether ``service`` has reported any of the events ``names``."""
    return any(e["event"] in names for e in service.events)


@contextlib.asynccontextmanager
async def running(services: list[tuple[RobotService, list[Any]] | Robot],
                  timeout_s: float = 10) -> AsyncIterator[list[RobotService]]:
    """Run each service with its extra tasks inside the block; stop them all after it.

    A :class:`Robot` with an MQTT link is waited for until both its connections are subscribed,
    so a plan or a command sent inside the block is heard.
    """
    pairs = [(s.service, s.tasks) if isinstance(s, Robot) else s for s in services]
    tasks = [asyncio.create_task(s.run(extra)) for s, extra in pairs]
    try:
        for robot in services:
            if isinstance(robot, Robot) and robot.link is not None:
                await asyncio.wait_for(robot.link.subscribed.wait(), timeout_s)
        yield [s for s, _ in pairs]
    finally:
        for t in tasks:
            t.cancel()
        for t in tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await t


async def run_until_arrived(services: list[tuple[RobotService, list[Any]]], timeout_s: float = 30) -> None:
    """Run each service with its extra tasks until all report ``arrived``; then stop them all."""
    async with running(services), asyncio.timeout(timeout_s):
        while not all(has_event(s, "arrived") for s, _ in services):
            await asyncio.sleep(0.02)
