"""Simulated robot services for tests: build them, run them until they arrive."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator, Coroutine
from typing import Any

from gridcourier.launch.robot import Robot, assemble
from gridcourier.mqtt import Backoff
from gridcourier.runtime.clock import MonotonicClock
from gridcourier.runtime.config import RuntimeConfig
from gridcourier.runtime.service import RobotService
from gridcourier.runtime.sim import SimRobot


def make_linked(robot: str = "courier-1", mqtt_url: str | None = None, *, seed: int = 3,
                backoff: Backoff | None = None, **config: Any) -> Robot:
    """A real-time service on a simulated robot, wired to its links as ``gridcourier runtime`` wires it."""
    clock = MonotonicClock()
    return assemble(RuntimeConfig(robot_id=robot, mqtt_url=mqtt_url, **config), SimRobot(clock, seed=seed),
                    clock, backoff=backoff)


def make_robot(robot: str = "courier-1", mqtt_url: str | None = None, *, seed: int = 3,
               **config: Any) -> tuple[RobotService, list[Coroutine[Any, Any, None]]]:
    """A real-time service on a simulated robot, and the link tasks to run beside it."""
    linked = make_linked(robot, mqtt_url, seed=seed, **config)
    return linked.service, linked.tasks


def has_event(service: RobotService, *names: str) -> bool:
    """Whether ``service`` has reported any of the events ``names``."""
    return any(e["event"] in names for e in service.events)


@contextlib.asynccontextmanager
async def running(services: list[tuple[RobotService, list[Any]]]) -> AsyncIterator[list[RobotService]]:
    """Run each service with its extra tasks inside the block; stop them all after it."""
    tasks = [asyncio.create_task(s.run(extra)) for s, extra in services]
    try:
        yield [s for s, _ in services]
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
