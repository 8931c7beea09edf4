"""Soak: one simulated robot drives random plans back to back while mosquitto is restarted every
minute; reports plans completed, faults, events lost (sent by the robot but never delivered to a
persistent QoS 1 subscriber) and memory growth.

Baseline in the same run: the first restart interval's memory, against which growth is measured.

Run: python bench/bench_soak.py [--minutes 10] [--restart-every 60]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import random
import sys
import tempfile
import time
import tracemalloc
from collections import Counter
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(ROOT))

import aiomqtt  # noqa: E402
from common import machine  # noqa: E402
from mosquitto import Broker  # noqa: E402

from gridcourier.grid import Course, cells_to_directions  # noqa: E402
from gridcourier.launch.robot import assemble  # noqa: E402
from gridcourier.mqtt import Backoff  # noqa: E402
from gridcourier.protocol import Plan, topic  # noqa: E402
from gridcourier.rl import qlearning  # noqa: E402
from gridcourier.rl.bfs import shortest_length  # noqa: E402
from gridcourier.runtime.config import RuntimeConfig  # noqa: E402
from gridcourier.runtime.hardware.sim import SimRobot  # noqa: E402
from gridcourier.runtime.motion.clock import MonotonicClock  # noqa: E402

SIDE = 6
ROBOT = "soak-1"


def rss_mib() -> float:
    """Resident memory of this process, MiB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return 0.0


def next_plan(rng: random.Random, here: tuple[int, int]) -> Plan:
    """A Q-learning plan from ``here`` to a random free cell of a random course."""
    while True:
        obstacles = {(r, c) for r in range(SIDE) for c in range(SIDE) if rng.random() < 0.15} - {here}
        dest = (rng.randrange(SIDE), rng.randrange(SIDE))
        if dest == here or dest in obstacles:
            continue
        course = Course(rows=SIDE, cols=SIDE, source=here, destination=dest, obstacles=obstacles)
        if shortest_length(course) is None:
            continue
        result, _ = qlearning.train(course, qlearning.QConfig(seed=rng.randrange(10**6)))
        assert result.path is not None
        return Plan(directions=tuple(cells_to_directions(result.path)), robot_id=ROBOT, course=course,
                    start=here)


async def publish(broker: Broker, plan: Plan) -> None:
    """Publish, retrying while the broker is being restarted."""
    while True:
        try:
            async with aiomqtt.Client("127.0.0.1", broker.port, timeout=3) as client:
                await client.publish(topic(ROBOT, "plan"), plan.to_json(), qos=1, retain=True)
                return
        except aiomqtt.MqttError:
            await asyncio.sleep(0.5)


async def dashboard(broker: Broker, received: Counter[str], stop: asyncio.Event) -> None:
    """A persistent-session subscriber: counts the events delivered to it, across restarts."""
    while not stop.is_set():
        try:
            async with aiomqtt.Client("127.0.0.1", broker.port, identifier="soak-dashboard",
                                      clean_session=False, timeout=3) as client:
                await client.subscribe(topic(ROBOT, "event"), qos=1)
                async for msg in client.messages:
                    event = json.loads(msg.payload)  # type: ignore[arg-type]
                    received[json.dumps([event.get("event"), event.get("plan_id"), event.get("move")])] += 1
        except aiomqtt.MqttError:
            await asyncio.sleep(0.3)


async def soak(minutes: float, restart_every_s: float) -> dict[str, Any]:
    folder = Path(tempfile.mkdtemp(prefix="gridcourier-soak-"))
    broker = Broker(folder)
    broker.start()
    clock = MonotonicClock()
    robot_ = assemble(RuntimeConfig(robot_id=ROBOT, mqtt_url=broker.url), SimRobot(clock, seed=5), clock,
                      backoff=Backoff(initial_s=0.5, max_s=2.0))
    service, link = robot_.service, robot_.link
    assert link is not None
    sent: Counter[str] = Counter()
    original = service._event

    def counting(event: str, **fields: Any) -> None:
        if event in ("plan_accepted", "move_done", "arrived", "fault", "plan_rejected"):
            sent[json.dumps([event, fields.get("plan_id"), fields.get("move")])] += 1
        original(event, **fields)

    service._event = counting  # type: ignore[method-assign]
    received: Counter[str] = Counter()
    stop = asyncio.Event()
    rng = random.Random(11)
    tasks = [asyncio.create_task(service.run(robot_.tasks)),
             asyncio.create_task(dashboard(broker, received, stop))]
    tracemalloc.start()
    rss0, heap0 = rss_mib(), 0.0
    t0 = time.monotonic()
    end = t0 + minutes * 60
    next_restart = t0 + restart_every_s
    restarts = completed = 0
    marks: list[tuple[float, float, float]] = []
    try:
        while time.monotonic() < end:
            plan = next_plan(rng, service.cell)
            await publish(broker, plan)
            while time.monotonic() < end:
                arrivals = (e for e in service.events if e.get("event") == "arrived")
                if any(e.get("plan_id") == plan.plan_id for e in arrivals):
                    completed += 1
                    break
                if service.state == "fault":
                    service.command("resume")
                    break
                if time.monotonic() >= next_restart:
                    broker.stop()
                    await asyncio.sleep(1.0)
                    broker.start()
                    restarts += 1
                    next_restart += restart_every_s
                    heap = tracemalloc.get_traced_memory()[0] / 2**20
                    if restarts == 1:
                        rss0, heap0 = rss_mib(), heap
                    marks.append((time.monotonic() - t0, rss_mib(), heap))
                await asyncio.sleep(0.05)
        await asyncio.sleep(5)  # let the last events through
    finally:
        stop.set()
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        broker.stop()
    top = tracemalloc.take_snapshot().statistics("lineno")[:5]
    lost = sum((sent - received).values())
    heap_end = tracemalloc.get_traced_memory()[0] / 2**20
    return {"minutes": minutes, "restarts": restarts, "plans_completed": completed,
            "faults": sum(n for k, n in sent.items() if '"fault"' in k),
            "events_sent": sum(sent.values()), "events_lost": lost,
            "rss_mib_after_first_restart": round(rss0, 1), "rss_mib_end": round(rss_mib(), 1),
            "python_heap_mib_after_first_restart": round(heap0, 2), "python_heap_mib_end": round(heap_end, 2),
            "marks (s, rss MiB, heap MiB)": [(round(t), round(r, 1), round(h, 2)) for t, r, h in marks],
            "largest allocation sites": [f"{s.traceback[0].filename.rsplit('/', 2)[-1]}:"
                                         f"{s.traceback[0].lineno} {s.size / 1024:.0f} KiB" for s in top]}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--restart-every", type=float, default=60.0, help="seconds between broker restarts")
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    print(f"machine: {machine()}")
    report = asyncio.run(soak(args.minutes, args.restart_every))
    for key, value in report.items():
        print(f"  {key}: {value}")
    return 0 if report["events_lost"] == 0 and report["faults"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
