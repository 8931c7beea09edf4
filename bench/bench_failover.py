"""Broker failover: ``kill -9`` of the node a robot and a console are on.

    python bench/bench_failover.py --runs 6

A three-node NATS cluster (``gridcourier cluster``'s nodes, MQTT on each); a real robot service
on a simulated robot and the console's own watcher (``console.links.RobotWatcher``), both given
the three nodes (``--mqtt URL,URL,URL``) and both on the node that is killed. Right after the
kill a plan is sent to the robot through the other nodes as the console sends one (QoS 1,
retained), by a client that retries until the cluster acknowledges it; the robot has a state
file, as a robot under systemd has (without one it takes no retained plan). Reported per run:
how long until the robot is subscribed on another node, until the console's link is up again and
it has heard the robot on it, until
the cluster acknowledged the plan, and whether the robot drove it (an acknowledged message lost
would show here). The victims rotate over the three
nodes. The same kill of a single mosquitto, for comparison: whether anyone is back within the
wait, and whether the robot, cut off from its commands, stopped.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path
from tempfile import TemporaryDirectory
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "bench"))

from aiomqtt import MqttError  # noqa: E402
from common import machine, median, percentile  # noqa: E402
from mosquitto import Broker  # noqa: E402
from robots import make_linked, running  # noqa: E402

from gridcourier.console.links import RobotWatcher  # noqa: E402
from gridcourier.hub.cluster import Cluster  # noqa: E402
from gridcourier.mqtt import connection, publish, subscribe  # noqa: E402
from gridcourier.mqtt_url import Brokers  # noqa: E402
from gridcourier.protocol import Plan, topic  # noqa: E402

WAIT_S = 60.0
"""The longest anyone is waited for after the kill."""


async def _until(check: Callable[[], bool], timeout_s: float) -> float | None:
    """Seconds until ``check()`` holds (looked at every 10 ms), None if it never did."""
    began = time.monotonic()
    while not check():
        if time.monotonic() - began > timeout_s:
            return None
        await asyncio.sleep(0.01)
    return time.monotonic() - began


async def _send_plan(urls: str, robot: str) -> float:
    """Send a plan through ``urls`` until the broker acknowledges it; when that was, monotonic."""
    plan = Plan(directions=(2, 2), plan_id="after-the-kill").to_json()
    while True:
        try:
            async with connection(Brokers.parse(urls)) as client:
                await publish(client, topic(robot, "plan"), plan, qos=1, retain=True)
            return time.monotonic()
        except MqttError:
            await asyncio.sleep(0.1)


async def one_run(cluster: Cluster, run: int, folder: Path) -> dict[str, Any]:
    """The robot and the console on node ``run % 3``; that node killed."""
    nodes = cluster.nodes
    victim = nodes[run % len(nodes)]
    order = [victim, *[n for n in nodes if n is not victim]]
    urls = ",".join(n.url for n in order)
    name = f"fo-{run}"
    robot = make_linked(name, urls, state_file=str(folder / f"{name}.json"))  # the runtime's own backoff
    heard: list[float] = []
    def seen(robot_id: str, what: str, data: object) -> None:
        if robot_id == name:
            heard.append(time.monotonic())

    ups: list[float] = []  # when the watcher's link came up
    watcher = RobotWatcher(urls, seen, lambda up, why: ups.append(time.monotonic()) if up else None)
    watching = asyncio.create_task(watcher.run())
    try:
        async with running([robot]) as (service,):
            link = robot.link
            assert link is not None
            if await _until(lambda: bool(heard) and link.subscribed.is_set(), WAIT_S) is None:
                raise SystemExit("the robot and the console never met on the cluster")
            assert link.address.current.port == victim.mqtt_port == watcher.address.current.port
            assert victim.proc is not None
            os.killpg(victim.proc.pid, signal.SIGKILL)
            killed = time.monotonic()
            heard.clear()
            ups.clear()
            others = ",".join(n.url for n in nodes if n is not victim)
            sender = asyncio.create_task(_send_plan(others, name))
            robot_s = await _until(lambda: link.subscribed.is_set()
                                   and link.address.current.port != victim.mqtt_port, WAIT_S)
            # the console: its link up again (on another node), and the robot heard on it since
            await _until(lambda: bool(ups) and any(t >= ups[0] for t in heard), WAIT_S)
            console = min((t for t in heard if ups and t >= ups[0]), default=None)
            acked = await asyncio.wait_for(sender, WAIT_S)
            driven = await _until(lambda: service.cell == (0, 2) and service.state == "idle", WAIT_S)
            kept = None if driven is not None else await _retained(others, topic(name, "plan"))
            return {"victim": victim.name, "robot_back_s": _rounded(robot_s),
                    "console_back_s": None if console is None else round(console - killed, 3),
                    "plan_acked_s": round(acked - killed, 3), "plan_driven": driven is not None,
                    **({} if driven is not None else {"events": list(service.events)[-6:],
                                                      "plan_still_retained": kept})}
    finally:
        watching.cancel()
        await asyncio.gather(watching, return_exceptions=True)


async def _retained(urls: str, name: str) -> bool:
    """Whether the cluster still holds a retained message on ``name`` (asked of a fresh client)."""
    try:
        async with asyncio.timeout(10), connection(Brokers.parse(urls)) as client:
            await subscribe(client, name, qos=1)
            async for message in client.messages:
                return bool(message.payload)
    except (TimeoutError, MqttError):
        return False
    return False


def _rounded(value: float | None) -> float | None:
    return None if value is None else round(value, 3)


async def single_mosquitto(folder: Path, wait_s: float) -> dict[str, Any]:
    """The same kill of the only broker: is anyone back within ``wait_s``; did the robot stop."""
    broker = Broker(folder, persistent=False)
    broker.start()
    robot = make_linked("fo-m", broker.url)
    heard: list[float] = []
    watcher = RobotWatcher(broker.url, lambda r, what, data: heard.append(time.monotonic()),
                           lambda up, why: None)
    watching = asyncio.create_task(watcher.run())
    try:
        async with running([robot]) as (service,):
            link = robot.link
            assert link is not None
            await _until(lambda: bool(heard) and link.subscribed.is_set(), WAIT_S)
            service.submit_plan(Plan(directions=tuple([2] * 40), plan_id="long"), "bench")
            await _until(lambda: service.state == "driving", WAIT_S)
            broker.kill()
            heard.clear()
            await _until(lambda: not link.subscribed.is_set(), wait_s)
            back = await _until(lambda: link.subscribed.is_set(), wait_s)
            stopped = await _until(lambda: service.state != "driving", 1.0)
            return {"back_within_s": wait_s, "robot_back": back is not None, "console_back": bool(heard),
                    "robot_stopped": stopped is not None, "robot_state": service.state}
    finally:
        watching.cancel()
        await asyncio.gather(watching, return_exceptions=True)
        broker.stop()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=6)
    args = parser.parse_args(argv)
    runs = []
    with TemporaryDirectory() as tmp:
        for run in range(args.runs):
            cluster = Cluster(Path(tmp) / f"cluster-{run}", 3)
            cluster.start()
            try:
                asyncio.run(cluster.replicated(WAIT_S))
                runs.append(asyncio.run(one_run(cluster, run, Path(tmp))))
            finally:
                cluster.stop()
            print(json.dumps(runs[-1]), file=sys.stderr, flush=True)
        single = asyncio.run(single_mosquitto(Path(tmp), 10.0))
    backs = [r["robot_back_s"] for r in runs if r["robot_back_s"] is not None]
    consoles = [r["console_back_s"] for r in runs if r["console_back_s"] is not None]
    summary = {"machine": machine(), "runs": len(runs),
               "robot_back_median_s": round(median(backs), 2) if backs else None,
               "robot_back_max_s": round(max(backs), 2) if backs else None,
               "robot_back_p99_s": round(percentile(backs, 0.99), 2) if len(backs) > 1 else None,
               "console_back_median_s": round(median(consoles), 2) if consoles else None,
               "console_back_max_s": round(max(consoles), 2) if consoles else None,
               "plans_driven": sum(r["plan_driven"] for r in runs), "per_run": runs,
               "single_mosquitto": single}
    print(json.dumps(summary))
    return 0 if summary["plans_driven"] == len(runs) and len(backs) == len(runs) else 1


if __name__ == "__main__":
    sys.exit(main())
