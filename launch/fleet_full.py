"""``fleet sim --runtime full``: the coordinator and the real runtime on the simulator backend.

A handful of robots, each a whole :class:`~gridcourier.runtime.service.RobotService` with its
encoder-PID loop, its MQTT link and a simulated chassis, in real time (a move takes what the
robot takes). A tick is a tenth of a second; a delay holds a robot with ``stop`` and lets it go
with ``resume`` (the robot keeps what it was released through a stop). The same observer as the
kinematic simulation rebuilds occupancy from the robots' own messages.
"""

from __future__ import annotations

import asyncio
import random
import time
from typing import Any

from gridcourier.coordinator.service import Coordinator, CoordinatorConfig
from gridcourier.coordinator.sim import Observer, observe
from gridcourier.errors import FleetError
from gridcourier.fleet.instance import Graph
from gridcourier.fleet.simulate import SimConfig, TaskFeed, percentile, placements
from gridcourier.grid import Course, Direction
from gridcourier.launch.robot import assemble
from gridcourier.mqtt import connection, publish
from gridcourier.mqtt_url import Brokers
from gridcourier.protocol import Command, FleetTask, fleet_topic, topic
from gridcourier.runtime.config import RuntimeConfig
from gridcourier.runtime.hardware.sim import SimRobot
from gridcourier.runtime.motion.clock import MonotonicClock

#: A tick of the full simulation, in seconds of real time.
TICK_S = 0.1

#: The most real runtimes one simulation runs (each is a 50 Hz control loop on this machine).
MAX_FULL_ROBOTS = 12


#: Ticks (real time) with nothing driving, nobody held, and planned moves none of which is released,
#: after which a run counts as deadlocked: far longer than a release takes to arrive.
DEADLOCK_TICKS = 50


def _waiting(coordinator: Coordinator, robots: list[Any], held: dict[str, int]) -> set[str]:
    """Robots not held or driving whose planned moves are none of them released."""
    core, out = coordinator.core, set()
    sched = core.schedule
    for robot in robots:
        name = robot.service.robot_id
        r = core.index.get(name)
        if (r is None or r in core.failed or name in held or robot.service.state == "driving"
                or not sched.pending[r] or sched.released[r] > sched.done[r]):
            continue
        out.add(name)
    return out


async def _command(client: Any, robot: str, name: str) -> None:
    await publish(client, topic(robot, "cmd"), Command(command=name).to_json(), qos=1)


def course_of(graph: Graph) -> Course:
    """The course the robots carry: the map's size and walls (source and destination are unused)."""
    walls = frozenset((r, c) for r in range(graph.rows) for c in range(graph.cols)
                      if (r, c) not in graph.index)
    return Course(rows=graph.rows, cols=graph.cols, source=graph.cells[0], destination=graph.cells[-1],
                  obstacles=walls)


async def run_full(graph: Graph, config: SimConfig, url: str, *, prefix: str = "robot",
                   clock: Any = time.perf_counter) -> dict[str, Any]:
    """Run ``config`` with real runtimes through the broker at ``url``; the JSON summary."""
    if config.robots > MAX_FULL_ROBOTS:
        raise FleetError(f"--runtime full runs at most {MAX_FULL_ROBOTS} robots, got {config.robots}")
    address = Brokers.parse(url)
    rng = random.Random(config.seed)
    starts, cells = placements(graph, config.robots, rng)
    course = course_of(graph)
    names = [f"{prefix}-{k + 1}" for k in range(config.robots)]
    robots = []
    for k, (name, cell) in enumerate(zip(names, starts, strict=True)):
        heading = rng.randrange(4)
        motors = MonotonicClock()
        robots.append(assemble(RuntimeConfig(robot_id=name, mqtt_url=url, start_cell=graph.cells[cell],
                                             start_heading=heading, course=course),
                               SimRobot(motors, cell=graph.cells[cell], heading=Direction(heading), seed=k),
                               motors))
    coordinator = Coordinator(graph, CoordinatorConfig(robots=frozenset(names), seed=config.seed))
    observer = Observer(graph, set(names))
    feed = TaskFeed(cells, config.robots, config.tasks, random.Random(config.seed + 1))
    delays = random.Random(config.seed + 2)
    held: dict[str, int] = {}
    stall = config.stall_ticks or 600 + 10 * config.delays.max_ticks

    async with asyncio.TaskGroup() as group:
        background = [group.create_task(observe(address, observer)),
                      group.create_task(coordinator.run(address))]
        background += [group.create_task(r.service.run(r.tasks)) for r in robots]
        async with connection(address, keepalive=30) as client:
            async with asyncio.timeout(60):
                while min(len(coordinator.core.names), len(observer.occupancy.at)) < config.robots:
                    await asyncio.sleep(TICK_S)
            began = clock()
            ticks = idle = quiet = deadlocks = longest = 0
            done_before = 0
            waits = dict.fromkeys(names, 0)
            while True:
                blocked = coordinator.core.planner.blocked
                for task_id, start, goal in feed.more(feed.fed - observer.tasks_done, blocked):
                    errand = FleetTask(id=task_id, start=graph.cells[start], goal=graph.cells[goal])
                    await publish(client, fleet_topic("fleet", "tasks"), errand.to_json(), qos=1)
                if config.tasks is not None and observer.tasks_done >= config.tasks:
                    break
                if config.steps is not None and ticks >= config.steps:
                    break
                await asyncio.sleep(TICK_S)  # the simulation's own clock: real time
                ticks += 1
                for name in names:
                    if name in held:
                        held[name] -= 1
                        if held[name] == 0:
                            del held[name]
                            await _command(client, name, "resume")
                    elif config.delays.p > 0 and delays.random() < config.delays.p:
                        held[name] = delays.randint(1, config.delays.max_ticks)
                        await _command(client, name, "stop")
                waiting = _waiting(coordinator, robots, held)
                for name in names:
                    waits[name] = waits[name] + 1 if name in waiting else 0
                    longest = max(longest, waits[name])
                # nobody held or driving, and robots with planned moves have none released, for
                # DEADLOCK_TICKS in a row: nothing will ever be released again
                stuck = bool(waiting) and not held and all(r.service.state != "driving" for r in robots)
                quiet = quiet + 1 if stuck else 0
                if quiet >= DEADLOCK_TICKS:
                    deadlocks = 1
                    break
                idle = 0 if observer.tasks_done > done_before else idle + 1
                done_before = observer.tasks_done
                if idle >= stall:
                    break
            seconds = clock() - began
        for running in background:
            running.cancel()
    latencies = sorted(coordinator.release_ms)
    return {"robots": config.robots, "runtime": "full", "tasks_done": observer.tasks_done,
            "tasks": config.tasks,
            "ticks": ticks, "seconds": round(seconds, 3), "collisions": len(observer.occupancy.collisions),
            "deadlocks": deadlocks, "stalled": idle >= stall, "max_wait_ticks": longest,
            "p99_release_ms": round(percentile(latencies, 0.99), 3),
            "median_release_ms": round(percentile(latencies, 0.5), 3), "events": observer.events,
            "dropped": coordinator.dropped, "malformed": observer.malformed,
            "first_collision": observer.occupancy.collisions[0] if observer.occupancy.collisions else None}
