"""``gridcourier fleet sim``: the coordinator and N kinematic robots through a real MQTT broker.

Every robot is its own MQTT client, speaking the robot's contract: retained ``availability`` and
``state``, ``move_start``/``move_done`` events (QoS 1), releases in. An observer on the broker
rebuilds every cell's occupancy from the move events alone and counts each breach, and a feeder
publishes tasks to the coordinator as robots free up. Ticks run as fast as the machine keeps
up: a tick starts once everything the last one caused has been delivered (the coordinator has
taken in every event and its releases have reached the robots), so a run is the same run on a
loaded machine, only slower.
"""

from __future__ import annotations

import asyncio
import logging
import random
import time
from collections.abc import Awaitable, Callable, Collection
from typing import Any, Protocol

from gridcourier.coordinator.service import Coordinator, CoordinatorConfig
from gridcourier.errors import FleetError, PlanError
from gridcourier.fleet.instance import Graph
from gridcourier.fleet.kinematic import KinematicRobot, Occupancy
from gridcourier.fleet.simulate import (
    FleetView,
    SimConfig,
    TaskFeed,
    Watch,
    heading_table,
    percentile,
    placements,
)
from gridcourier.grid import Direction
from gridcourier.mqtt import connection, last_will, publish, subscribe
from gridcourier.mqtt_url import BrokerAddress, Brokers
from gridcourier.protocol import (
    MAX_MESSAGE_BYTES,
    FleetTask,
    Release,
    RobotEvent,
    RobotState,
    fleet_topic,
    parse_robot_message,
    topic,
    utc_now_iso,
)
from gridcourier.untrusted import load_json

log = logging.getLogger(__name__)

#: How long the robots have to join the coordinator before a run gives up.
JOIN_TIMEOUT_S = 60.0


#: The most robots one simulation over MQTT runs (each is a broker connection).
MAX_MQTT_ROBOTS = 1000


class CoordinatorSide(FleetView, Protocol):
    """The coordinator as a simulation sees it: its counters (the barrier between ticks waits on
    them), the cells no task may use, and its run. :class:`SimCoordinator` is the coordinator in
    this process; another side may run it in a process of its own and mirror these."""

    progress: asyncio.Condition
    """notified whenever the counters below move"""
    handled: int
    flushed: int
    sent: dict[str, int]
    events_sent: int
    dropped: int
    release_ms: list[float]

    @property
    def joined(self) -> int:
        """Robots taking part so far."""

    @property
    def blocked(self) -> Collection[int]:
        """Cells no task may start or end on (what robots out for good hold)."""

    async def run(self, address: BrokerAddress | Brokers, *, ready: Callable[[], None]) -> None:
        """Serve until cancelled; ``ready`` once it takes messages."""


class SimCoordinator(Coordinator):
    """The coordinator in this process, with the views a simulation asks of it."""

    @property
    def joined(self) -> int:
        return len(self.core.names)

    @property
    def blocked(self) -> Collection[int]:
        return self.core.planner.blocked

    def moves_planned(self, name: str) -> bool:
        return self.core.moves_planned(name)

    def out(self, name: str) -> bool:
        return self.core.out(name)


class _Robot:
    """A kinematic robot's MQTT side: what it publishes, what it has been released."""

    def __init__(self, name: str, model: KinematicRobot, graph: Graph) -> None:
        self.name = name
        self.model = model
        self.graph = graph
        self.epoch: str | None = None
        self.received = 0
        self.refused = 0
        self.client: Any = None

    def state(self) -> RobotState:
        return RobotState(robot_id=self.name, ts=utc_now_iso(), state="idle",
                          cell=self.graph.cells[self.model.cell], heading=Direction(self.model.heading))

    def take(self, payload: bytes) -> None:
        self.received += 1
        try:
            release = Release.from_json(payload)
        except PlanError as exc:
            self.refused += 1
            log.warning("%s: refused a release: %s", self.name, exc)
            return
        if release.robot_id != self.name:
            self.refused += 1
            return
        if release.epoch != self.epoch:
            if release.first != 0 or self.model.moving or self.model.released:
                self.refused += 1  # a release of another time in the fleet
                return
            self.epoch = release.epoch
            self.model.next_seq = 0
        cells = []
        for cell in release.cells:
            v = self.graph.index.get(cell)
            if v is None:  # the robot's own map wins over any message
                break
            cells.append(v)
        self.model.release(release.first, cells)

    def event(self, kind: str, seq: int, a: int, b: int) -> str:
        cells = self.graph.cells
        if kind == "move_start":
            event = RobotEvent(event=kind, robot_id=self.name, ts=utc_now_iso(micro=True), move=seq,
                               plan_id=self.epoch, from_cell=cells[a], to=cells[b])
        else:
            event = RobotEvent(event=kind, robot_id=self.name, ts=utc_now_iso(micro=True), move=seq,
                               plan_id=self.epoch, cell=cells[a])
        return event.to_json()


class Observer:
    """Occupancy from the robots' states and move events on the broker, and the tasks done from
    the fleet's events: nothing from the coordinator's own memory."""

    @property
    def tasks_done(self) -> int:
        return len(self.done_ids)

    def __init__(self, graph: Graph, names: set[str]) -> None:
        self.graph = graph
        self.names = names
        self.occupancy = Occupancy()
        self.events = 0
        self.fleet_events = 0
        self.done_ids: set[str] = set()
        self.malformed = 0

    def take(self, name: str, payload: bytes) -> None:
        """One message; a malformed one is counted in :attr:`malformed`, never raised."""
        try:
            self._take(name, payload)
        except (PlanError, KeyError) as exc:
            self.malformed += 1
            log.warning("observer: a malformed message on %r: %s", name[:100], exc)

    def _take(self, name: str, payload: bytes) -> None:
        parts = name.split("/")
        if parts[0] != "gridcourier":
            self.fleet_events += 1
            data = load_json(payload, "fleet event", max_bytes=MAX_MESSAGE_BYTES, max_depth=4)
            if isinstance(data, dict) and data.get("event") == "task_done":
                self.done_ids.add(str(data.get("id"))[:64])
            return
        if len(parts) != 3 or parts[1] not in self.names:
            return
        report = parse_robot_message(parts[2], payload)
        if isinstance(report, RobotState):
            if report.cell is not None and parts[1] not in self.occupancy.at:
                self.occupancy.place(parts[1], self.graph.index[report.cell])
            return
        if not isinstance(report, RobotEvent) or report.event not in ("move_start", "move_done"):
            return
        self.events += 1
        index = self.graph.index
        if report.event == "move_start" and report.from_cell and report.to:
            self.occupancy.start(parts[1], index[report.from_cell], index[report.to])
        elif report.cell:
            self.occupancy.done(parts[1], index[report.cell])


async def observe(address: BrokerAddress | Brokers, observer: Observer, *, fleet: str = "fleet",
                  ready: Callable[[], None] | None = None,
                  after: Callable[[], Awaitable[None]] | None = None) -> None:
    """Feed ``observer`` every robot's state and events and the fleet's events, until cancelled
    (``ready`` once subscribed; ``after`` awaited after each message)."""
    async with connection(address, logger=log, keepalive=30) as client:
        for which in ("state", "event"):
            await subscribe(client, f"gridcourier/+/{which}", qos=1)
        await subscribe(client, fleet_topic(fleet, "events"), qos=1)
        if ready is not None:
            ready()
        async for message in client.messages:
            observer.take(str(message.topic), message.payload if isinstance(message.payload, bytes) else b"")
            if after is not None:
                await after()


async def run_fleet_sim(graph: Graph, config: SimConfig, url: str, *, prefix: str = "robot",
                        clock: Callable[[], float] = time.perf_counter,
                        side: Callable[[CoordinatorConfig], CoordinatorSide] | None = None,
                        tick_s: float | None = None) -> dict[str, Any]:
    """Run ``config`` (its tasks or steps, delays, seed) through the broker at ``url``, robots
    ``<prefix>-1..N``; the JSON summary. ``side`` makes the coordinator from its configuration
    (by default :class:`SimCoordinator`, in this process). ``tick_s``: a tick takes at least this
    long, and each robot reports its tick's moves at a random moment in its first half, as robots
    on their own clocks do (by default ticks follow one another as fast as they settle, and every
    robot reports at once)."""
    if config.robots > MAX_MQTT_ROBOTS:
        raise FleetError(f"--robots must be at most {MAX_MQTT_ROBOTS} over MQTT, got {config.robots}")
    address = Brokers.parse(url)
    rng = random.Random(config.seed)
    starts, cells = placements(graph, config.robots, rng)
    heading_of = heading_table(graph)
    robots = [_Robot(f"{prefix}-{k + 1}",
                     KinematicRobot(cell, rng.randrange(4), heading_of=heading_of,
                                    quarter_turn_ticks=config.quarter_turn_ticks), graph)
              for k, cell in enumerate(starts)]
    await _clear_retained(address, [r.name for r in robots])
    settings = CoordinatorConfig(robot_prefix=f"{prefix}-", robots=frozenset(r.name for r in robots),
                                 lookahead=config.lookahead, quarter_turn_steps=config.quarter_turn_ticks,
                                 seed=config.seed, state_interval_s=1.0)
    coordinator: CoordinatorSide = SimCoordinator(graph, settings) if side is None else side(settings)
    observer = Observer(graph, {r.name for r in robots})
    progress = coordinator.progress
    feed = TaskFeed(cells, config.robots, config.tasks, random.Random(config.seed + 1))
    delay_rng = random.Random(config.seed + 2)
    pace_rng = random.Random(config.seed + 3)
    published = 0
    watch = Watch({r.name: r.model for r in robots})

    async def poke() -> None:
        async with progress:
            progress.notify_all()

    async def robot_session(robot: _Robot, ready: asyncio.Event) -> None:
        will = last_will(topic(robot.name, "availability"), b"offline")
        async with connection(address, logger=log, keepalive=30, will=will) as client:
            robot.client = client
            await subscribe(client, topic(robot.name, "release"), qos=1)
            await publish(client, topic(robot.name, "availability"), "online", qos=1, retain=True)
            await publish(client, topic(robot.name, "state"), robot.state().to_json(), qos=1, retain=True)
            ready.set()
            mine = topic(robot.name, "release")
            async for message in client.messages:
                if str(message.topic) == mine:  # a broker may hand a client more than it asked for
                    robot.take(message.payload if isinstance(message.payload, bytes) else b"")
                    await poke()

    def quiet() -> bool:
        return (coordinator.flushed >= handled_target and observer.events >= published
                and observer.fleet_events >= coordinator.events_sent
                and all(r.received >= coordinator.sent.get(r.name, 0) for r in robots))

    async with asyncio.TaskGroup() as group:
        coordinator_ready = asyncio.Event()
        tasks = [group.create_task(coordinator.run(address, ready=coordinator_ready.set))]
        await coordinator_ready.wait()
        seen = asyncio.Event()
        tasks.append(group.create_task(observe(address, observer, ready=seen.set, after=poke)))
        await seen.wait()
        for robot in robots:
            up = asyncio.Event()
            tasks.append(group.create_task(robot_session(robot, up)))
            await up.wait()
        try:
            async with asyncio.timeout(JOIN_TIMEOUT_S), progress:  # every robot has joined
                # and everything taken in so far answered: the barrier's count starts from here
                await progress.wait_for(lambda: coordinator.joined == config.robots
                                        and coordinator.flushed == coordinator.handled)
        except TimeoutError:
            raise FleetError(f"only {coordinator.joined} of {config.robots} robots joined the "
                             f"coordinator within {JOIN_TIMEOUT_S:g} s") from None
        feeder = robots[0].client
        handled_target = coordinator.handled
        began = clock()
        ticks = idle = deadlocks = 0
        settle_ms: list[float] = []
        """per tick with events: its last event out to the last release (and news) it caused in"""
        stall = config.stall_ticks or 2000 + 10 * config.delays.max_ticks
        while True:
            open_tasks = feed.fed - observer.tasks_done
            for task_id, start, goal in feed.more(open_tasks, coordinator.blocked):
                errand = FleetTask(id=task_id, start=graph.cells[start], goal=graph.cells[goal])
                await publish(feeder, fleet_topic("fleet", "tasks"), errand.to_json(), qos=1)
                handled_target += 1
            async with progress:
                await progress.wait_for(quiet)
            if config.tasks is not None and observer.tasks_done >= config.tasks:
                break
            if config.steps is not None and ticks >= config.steps:
                break
            if watch.deadlocked(coordinator):
                deadlocks = 1
                break
            ticks += 1
            before = observer.tasks_done
            acts = [(robot, robot.model.tick(config.delays, delay_rng)) for robot in robots]
            count = sum(len(events) for _, events in acts)
            published += count
            handled_target += count
            tick_began = clock()
            await asyncio.gather(*(_report(robot, events, pace_rng.uniform(0, tick_s / 2) if tick_s else 0.0)
                                   for robot, events in acts if events))
            reported = clock()
            async with progress:
                await progress.wait_for(quiet)
            if count:
                settle_ms.append(1000 * (clock() - reported))
            if tick_s:  # the robots' own pace: a tick is a move's time
                await asyncio.sleep(max(0.0, tick_began + tick_s - clock()))
            watch.tick(coordinator)
            idle = 0 if observer.tasks_done > before else idle + 1
            if idle >= stall:
                break
        seconds = clock() - began
        for running in tasks:
            running.cancel()
    latencies, settles = sorted(coordinator.release_ms), sorted(settle_ms)
    return {"robots": config.robots, "tasks_done": observer.tasks_done, "tasks": config.tasks, "ticks": ticks,
            "seconds": round(seconds, 3), "collisions": len(observer.occupancy.collisions),
            "deadlocks": deadlocks, "stalled": idle >= stall, "max_wait_ticks": watch.longest,
            "p99_release_ms": round(percentile(latencies, 0.99), 3),
            "median_release_ms": round(percentile(latencies, 0.5), 3),
            "p99_settle_ms": round(percentile(settles, 0.99), 3),
            "median_settle_ms": round(percentile(settles, 0.5), 3), "events": observer.events,
            "dropped": coordinator.dropped, "refused": sum(r.refused for r in robots),
            "first_collision": observer.occupancy.collisions[0] if observer.occupancy.collisions else None}


async def _clear_retained(address: BrokerAddress | Brokers, names: list[str]) -> None:
    """Clear what an earlier run on this broker left retained for these robots."""
    async with connection(address, logger=log, keepalive=30) as client:
        for name in names:
            for which in ("state", "availability"):
                await publish(client, topic(name, which), b"", qos=1, retain=True)


async def _report(robot: _Robot, events: list[tuple[str, int, int, int]], after_s: float) -> None:
    """One robot's events of a tick, in order, ``after_s`` into the tick (the robots of a tick
    report side by side)."""
    if after_s:
        await asyncio.sleep(after_s)
    for kind, seq, a, b in events:
        await publish(robot.client, topic(robot.name, "event"), robot.event(kind, seq, a, b), qos=1)
