"""``gridcourier demo``: the whole system on one laptop.

::

    +-------------------- background thread (its own event loop) ---------------------+
    | embedded MQTT broker (amqtt)  <-->  simulated robot runtime(s) (RobotService)     |
    +-----------------------------------------------------------------------------------+
    | blob server (uvicorn thread, jsonblob API, in-memory SQLite)                      |
    +-----------------------------------------------------------------------------------+
    main thread: the console (Textual), publishing to the broker and the blob server

The operator trains, presses ``p``, and watches the simulated robot drive. ``--headless`` does
the same without a screen (train, publish, wait for ``arrived``) and prints one JSON object.
With ``--robots N`` (N > 1) the robots start on distinct cells and a fleet coordinator drives
them: deliveries go to the fleet (the console's screen shows them driving errands without end;
``--headless`` sends two per robot and waits for them all), and an observer on the broker checks
that no two ever hold one cell. Everything is stopped on exit: robots announce ``offline``, the
servers close.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import math
import sys
import threading
import time
from collections.abc import Callable
from contextlib import ExitStack
from importlib import resources
from types import TracebackType
from typing import Any

from gridcourier.errors import ConfigError, GridcourierError
from gridcourier.grid import Course
from gridcourier.protocol import topic

log = logging.getLogger(__name__)

#: The demo's default course, shipped in the wheel as package data.
EXAMPLE = "warehouse.txt"


class DemoBackend:
    """Broker (unless one is given), blob server and simulated robots, run in the background."""

    def __init__(self, course: Course, robots: list[str], mqtt_url: str | None = None,
                 speed: float = 1.0, *, errands: bool = False) -> None:
        """``errands``: with a fleet, keep it busy with random deliveries (the console's demo)."""
        self.speed = speed
        self.fleet = len(robots) > 1
        """Several robots: on distinct cells, driven by a coordinator."""
        self.errands = errands
        """The simulated robots' speed, as a factor of the calibrated cruise and turn speeds."""
        self.course = course
        self.robots = robots
        self.mqtt_url = mqtt_url or ""
        self._given_mqtt = mqtt_url
        self.blob_url = ""
        self._stack = ExitStack()
        self._ready = threading.Event()
        self._failure: BaseException | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._thread = threading.Thread(target=self._run, name="demo-backend", daemon=True)

    def __enter__(self) -> DemoBackend:
        from gridcourier.hub.blob_server import running

        self.blob_url = self._stack.enter_context(running(":memory:")) + "/api/jsonBlob"
        self._thread.start()
        if not self._ready.wait(timeout=20) or self._failure is not None:
            self.__exit__(None, None, None)
            if isinstance(self._failure, GridcourierError):
                raise self._failure
            raise ConfigError(f"demo backend did not start: {self._failure or 'timed out'}")
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if self._loop is not None and self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        if self._thread.is_alive():
            self._thread.join(timeout=15)
        self._stack.close()

    def _run(self) -> None:
        try:
            asyncio.run(self._main())
        except BaseException as exc:  # reported to the starting thread
            self._failure = exc
            self._ready.set()

    async def _main(self) -> None:
        from gridcourier.hub.broker import embedded_broker
        from gridcourier.launch.robot import run_service
        from gridcourier.runtime.config import DriveConfig, RuntimeConfig

        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        async with contextlib.AsyncExitStack() as stack:
            if not self._given_mqtt:
                self.mqtt_url = await stack.enter_async_context(embedded_broker())
            drive = DriveConfig().faster(self.speed)
            starts = fleet_starts(self.course, len(self.robots)) if self.fleet else [self.course.source]
            # a fleet's robots carry the course (their own knowledge checks every release); a lone
            # robot believes its plan's, as it always has
            tasks = [asyncio.create_task(run_service(RuntimeConfig(
                robot_id=robot, mqtt_url=self.mqtt_url, start_cell=starts[k] if self.fleet else starts[0],
                drive=drive, course=self.course if self.fleet else None)),
                name=f"robot-{robot}") for k, robot in enumerate(self.robots)]
            if self.fleet:
                tasks += await self._start_fleet()
            await self._wait_online()
            self._ready.set()
            log.info("demo backend ready: broker %s, blobs %s", self.mqtt_url, self.blob_url)
            await self._stop.wait()
            for task in tasks:
                task.cancel()
            for task in tasks:
                with contextlib.suppress(asyncio.CancelledError):
                    await task

    async def _start_fleet(self) -> list[asyncio.Task[None]]:
        """The coordinator (and, for the console, a stream of errands), once every robot has joined."""
        from gridcourier.coordinator.service import Coordinator, CoordinatorConfig
        from gridcourier.mqtt_url import Brokers

        coordinator = Coordinator(course_graph(self.course), CoordinatorConfig(robots=frozenset(self.robots)))
        address = Brokers.parse(self.mqtt_url)
        started = [asyncio.create_task(coordinator.run(address), name="coordinator")]
        try:
            async with asyncio.timeout(30), coordinator.progress:
                await coordinator.progress.wait_for(lambda: len(coordinator.core.names) == len(self.robots))
        except TimeoutError:
            raise ConfigError(f"only {len(coordinator.core.names)} of the demo's {len(self.robots)} "
                              "robots joined the fleet coordinator") from None
        if self.errands:
            errands = _errands(self.course, address, len(self.robots))
            started.append(asyncio.create_task(errands, name="errands"))
        return started

    async def _wait_online(self) -> None:
        """Until every robot has announced itself online on the broker."""
        from gridcourier.mqtt import MqttError

        for attempt in range(5):
            try:
                await self._wait_online_once()
                return
            except MqttError as exc:  # the embedded broker can drop a connection as it opens
                if attempt == 4:
                    raise ConfigError(f"the demo's robots did not come online: {exc}") from exc
                await asyncio.sleep(0.3)

    async def _wait_online_once(self) -> None:
        from gridcourier.mqtt import connection
        from gridcourier.mqtt_url import Brokers

        waiting = set(self.robots)
        async with asyncio.timeout(15), connection(Brokers.parse(self.mqtt_url)) as client:
            for robot in self.robots:
                await client.subscribe(topic(robot, "availability"), qos=1)
            async for msg in client.messages:
                if msg.payload == b"online":
                    waiting.discard(str(msg.topic).split("/")[1])
                if not waiting:
                    return


def fleet_starts(course: Course, robots: int) -> list[tuple[int, int]]:
    """Distinct start cells for a fleet: the source, then the free cells nearest it."""
    from gridcourier.fleet.simulate import largest_component

    graph = course_graph(course)
    order = [graph.cells[v] for v in largest_component(graph)]
    order.sort(key=lambda c: (abs(c[0] - course.source[0]) + abs(c[1] - course.source[1]), c))
    if len(order) < 2 * robots:
        raise ConfigError(f"{robots} robots do not fit on {course.name or 'the course'}: it has "
                          f"{len(order)} connected free cells (a fleet needs twice as many as robots)")
    return order[:robots]


def course_graph(course: Course) -> Any:
    """The fleet planner's graph of the course's free cells."""
    from gridcourier.fleet.instance import Graph

    return Graph.from_free([[course.is_free((r, c)) for c in range(course.cols)] for r in range(course.rows)],
                           course.name or "course")


def _errand_cells(course: Course) -> list[tuple[int, int]]:
    from gridcourier.fleet.simulate import largest_component

    graph = course_graph(course)
    return [graph.cells[v] for v in largest_component(graph)]


async def _send_errands(client: Any, cells: list[tuple[int, int]], rng: Any, first: int,
                        count: int) -> list[str]:
    from gridcourier.mqtt import publish
    from gridcourier.protocol import FleetTask, fleet_topic

    ids = []
    for k in range(first, first + count):
        start, goal = rng.sample(cells, 2)
        ids.append(f"demo-{k}")
        task = FleetTask(id=ids[-1], start=start, goal=goal)
        await publish(client, fleet_topic("fleet", "tasks"), task.to_json(), qos=1)
    return ids


async def _errands(course: Course, address: Any, robots: int) -> None:
    """Keep the fleet busy: a new random delivery each time one is done, ``robots`` open at once."""
    import random

    from gridcourier.mqtt import connection, subscribe
    from gridcourier.protocol import fleet_topic

    cells, rng = _errand_cells(course), random.Random(0)
    async with connection(address) as client:
        await subscribe(client, fleet_topic("fleet", "events"), qos=1)
        sent = len(await _send_errands(client, cells, rng, 1, robots))
        async for msg in client.messages:
            if isinstance(msg.payload, bytes) and b'"task_done"' in msg.payload:
                sent += len(await _send_errands(client, cells, rng, sent + 1, 1))


async def _deliver_and_watch(course: Course, backend: DemoBackend, count: int,
                             timeout_s: float) -> dict[str, Any]:
    """Send ``count`` random deliveries to the fleet; wait until they are done, watching occupancy."""
    import random

    from gridcourier.coordinator.sim import Observer
    from gridcourier.mqtt import connection, subscribe
    from gridcourier.mqtt_url import Brokers
    from gridcourier.protocol import fleet_topic

    graph = course_graph(course)
    observer = Observer(graph, set(backend.robots))
    t0 = time.perf_counter()
    async with connection(Brokers.parse(backend.mqtt_url)) as client:
        for which in ("state", "event"):
            await subscribe(client, f"gridcourier/+/{which}", qos=1)
        await subscribe(client, fleet_topic("fleet", "events"), qos=1)
        ids: set[str] = set()
        try:
            async with asyncio.timeout(timeout_s):
                async for msg in client.messages:
                    observer.take(str(msg.topic), msg.payload if isinstance(msg.payload, bytes) else b"")
                    if not ids and len(observer.occupancy.at) == len(backend.robots):  # every robot seen
                        cells = _errand_cells(course)
                        ids = set(await _send_errands(client, cells, random.Random(0), 1, count))
                    if ids and ids <= observer.done_ids:
                        break
        except TimeoutError:
            pass
    done = len(ids & observer.done_ids)
    return {"robots": len(backend.robots), "tasks": count, "tasks_done": done,
            "collisions": len(observer.occupancy.collisions), "arrived": done == count and not
            observer.occupancy.collisions, "drive_s": round(time.perf_counter() - t0, 2)}


def run_headless_fleet(course: Course, backend: DemoBackend, timeout_s: float,
                       say: Callable[[str], None] = lambda line: None) -> dict[str, Any]:
    """Deliveries to the fleet, two per robot; the JSON summary once they are all done."""
    count = 2 * len(backend.robots)
    say(f"{count} deliveries sent to the fleet of {len(backend.robots)} (at most {timeout_s:g} s)")
    summary: dict[str, Any] = {"course": course.name, "mqtt": backend.mqtt_url}
    return summary | asyncio.run(_deliver_and_watch(course, backend, count, timeout_s))


async def _publish_and_wait(plan: Any, backend: DemoBackend, robot: str, timeout_s: float) -> dict[str, Any]:
    from gridcourier.console.links import publish_blob, publish_mqtt
    from gridcourier.mqtt import connection
    from gridcourier.mqtt_url import Brokers

    t0 = time.perf_counter()
    async with connection(Brokers.parse(backend.mqtt_url)) as client:
        await client.subscribe(topic(robot, "event"), qos=1)
        await publish_mqtt(plan, backend.mqtt_url, robot)
        blob = await publish_blob(plan, backend.blob_url)
        async with asyncio.timeout(timeout_s):
            async for msg in client.messages:
                if str(msg.topic) != topic(robot, "event") or not isinstance(msg.payload, bytes):
                    continue  # the embedded broker can deliver retained messages of other topics
                event = json.loads(msg.payload)
                if event.get("event") == "plan_rejected":
                    raise ConfigError(f"the robot rejected the plan: {event.get('reason')}")
                if event.get("event") == "arrived" and event.get("plan_id") == plan.plan_id:
                    return {"arrived": True, "cell": event["cell"], "blob_url": blob,
                            "drive_s": round(time.perf_counter() - t0, 2)}
    raise ConfigError("no arrival")  # pragma: no cover - the timeout raises first


def run_headless(course: Course, backend: DemoBackend, algo: str, robot: str,
                 timeout_s: float, say: Callable[[str], None] = lambda line: None) -> dict[str, Any]:
    """Train, publish to the broker and the blob server, wait for the robot to arrive; ``say`` hears
    each step as it begins (the JSON summary is the result)."""
    from gridcourier.protocol import Plan
    from gridcourier.rl.cli import run_training

    say(f"training {algo} on {course.name or 'the course'} ({course.rows}x{course.cols})")
    result, _ = run_training(course, algo, 0, None, False)
    if result.path is None:
        raise ConfigError(f"{algo} found no path")
    plan = Plan.for_path(course, result.path, algo=algo, robot_id=robot)
    summary: dict[str, Any] = {"course": course.name, "algo": algo, "moves": result.path_length,
                               "shortest": result.bfs_length, "optimal": result.optimal,
                               "train_s": round(result.seconds, 4), "plan_id": plan.plan_id,
                               "mqtt": backend.mqtt_url, "robot": robot}
    from gridcourier.mqtt import MqttError

    say(f"plan of {result.path_length} moves published; {robot} is driving it (at most {timeout_s:g} s)")
    for attempt in range(3):
        try:
            summary |= asyncio.run(_publish_and_wait(plan, backend, robot, timeout_s))
            break
        except TimeoutError:
            summary |= {"arrived": False}
            break
        except MqttError as exc:  # the embedded broker can drop a connection as it opens
            log.warning("MQTT problem (%s); trying again", exc)
            if attempt == 2:
                raise ConfigError(f"cannot talk to the broker at {backend.mqtt_url}: {exc}") from exc
            time.sleep(0.5)
    return summary


def cmd_demo(args: argparse.Namespace) -> int:
    """``gridcourier demo``: broker, blob server, simulated robot(s) and the console, together."""
    from gridcourier.rl.course import load_course

    if args.course:
        course = load_course(args.course)
    else:
        with resources.as_file(resources.files("gridcourier.examples") / EXAMPLE) as example:
            course = load_course(example)
    if not 1 <= args.robots <= 8:
        raise ConfigError(f"--robots must be 1-8, got {args.robots}")
    if not math.isfinite(args.timeout) or not 0 < args.timeout <= 86_400:
        raise ConfigError(f"--timeout must be between 0 and 86400 seconds, got {args.timeout}")
    robots = [f"courier-{i + 1}" for i in range(args.robots)]
    if not math.isfinite(args.speed) or not 0.1 <= args.speed <= 3.0:
        raise ConfigError(f"--speed must be between 0.1 and 3, got {args.speed}")
    if args.headless:
        def say(line: str) -> None:  # progress on stderr, so stdout stays one JSON object
            if not (args.quiet or getattr(args, "quiet_after", False)):
                print(f"demo: {line}", file=sys.stderr, flush=True)

        say(f"starting {'the embedded broker, ' if not args.mqtt else ''}the blob server and "
            f"{len(robots)} simulated robot{'s' if len(robots) > 1 else ''}")
        with DemoBackend(course, robots, args.mqtt, args.speed) as backend:
            say(f"broker {backend.mqtt_url}, blob server {backend.blob_url}: {', '.join(robots)} online")
            if backend.fleet:
                summary = run_headless_fleet(course, backend, args.timeout, say)
            else:
                summary = run_headless(course, backend, args.algo, robots[0], args.timeout, say)
        print(json.dumps(summary))
        return 0 if summary.get("arrived") else 1

    from gridcourier.console.app import ConsoleApp
    from gridcourier.console.settings import ConsoleSettings, log_to_file

    log_file = log_to_file()
    with DemoBackend(course, robots, args.mqtt, args.speed, errands=True) as backend:
        settings = ConsoleSettings(mqtt=backend.mqtt_url, robot=robots[0], jsonblob=backend.blob_url)
        app = ConsoleApp(course, settings=settings, course_path=args.course)
        app.run()
    print(f"demo stopped (log: {log_file})")
    return 0
