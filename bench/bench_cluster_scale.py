"""Telemetry at scale on a clustered broker: 500 robots at 10 Hz over three NATS nodes.

    python bench/bench_cluster_scale.py --robots 500 --hz 10 --seconds 30

A three-node NATS cluster (``gridcourier cluster``'s nodes, MQTT on each); simulated robots, each
its own MQTT client as a robot's runtime is (its availability and state retained, its last will,
then the runtime's telemetry message at ``--hz``, QoS 0, each robot at its own phase), spread
round-robin over the nodes (robot k's ``--mqtt`` list starts at node k mod 3), in ``--procs``
processes; the console's own watcher (:class:`gridcourier.console.links.RobotWatcher`, what its
robot table runs on) in a process of its own on the first node, subscribed to every robot's
topics. Measured: every telemetry message's end-to-end latency, from the time stamp the robot put
in it (to the microsecond, taken just before it is sent) to its arrival at the watcher, after a
warm-up; median and p99, over all and for the robots on the other two nodes alone; how many
robots the console saw and how many messages it missed; the CPU each side used. Then the same
robots and console on one mosquitto, in the same run, for comparison. Target (issue 28): p99
under 100 ms on the cluster, every robot seen, on 2 cores.
"""

from __future__ import annotations

import argparse
import array
import asyncio
import contextlib
import json
import os
import random
import socket
import sys
import time
from datetime import UTC, datetime
from pathlib import Path
from tempfile import TemporaryDirectory
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "bench"))

from common import machine, percentile  # noqa: E402
from mosquitto import mosquitto, mosquitto_pid  # noqa: E402

from gridcourier.console.links import RobotWatcher  # noqa: E402
from gridcourier.hub.cluster import Cluster  # noqa: E402
from gridcourier.mqtt_url import BrokerAddress  # noqa: E402
from gridcourier.protocol import RobotState, Telemetry, parse_time, topic, utc_now_iso  # noqa: E402

#: Robots connect this many at a time (a cluster writes each MQTT session to its replicated store).
CONNECT_AT_ONCE = 25


def robot_name(k: int) -> str:
    return f"tele-{k + 1}"


def rotated(urls: list[str], k: int) -> str:
    """Robot ``k``'s broker list: every node, starting at node ``k mod len(urls)``."""
    start = k % len(urls)
    return ",".join(urls[start:] + urls[:start])


def cpu_seconds(pid: int) -> float:
    """User and system CPU of process ``pid`` and its waited-for children, seconds."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return sum(int(v) for v in fields[11:15]) / os.sysconf("SC_CLK_TCK")


# -- the robots' process


#: A number the template's ``t`` holds, replaced by the robot's clock in each message.
_T = 123456.789


def telemetry_template(name: str, k: int) -> str:
    """A robot's telemetry as the runtime sends it, its ``ts`` and ``t`` to be filled in."""
    cell = (k % 20, (k // 20) % 20)
    return Telemetry(robot_id=name, ts="@TS@", t=_T, state="driving", cell=cell,
                     next_cell=(cell[0], cell[1] + 1), heading=2, pose=(cell[1] + 0.5, cell[0] + 0.5, 0.0),
                     pose_sigma=(0.02, 0.4), fixes=k,
                     ticks=(4000 + k, 4001 + k), duty=(0.61, 0.6), speed_ticks_s=(400.0, 401.0),
                     pid_error=(0.4, -0.3), move=3, moves=12, plan_id="bench").to_json()


def _string(text: str) -> bytes:
    data = text.encode()
    return len(data).to_bytes(2, "big") + data


def _packet(kind: int, body: bytes) -> bytes:
    """An MQTT 3.1.1 packet: its fixed header (``kind``, the remaining length) and ``body``."""
    length, header = len(body), bytearray([kind])
    while True:
        byte, length = length % 128, length // 128
        header.append(byte | (0x80 if length else 0))
        if not length:
            return bytes(header) + body


class LiteRobot:
    """A simulated robot's MQTT 3.1.1 connection, written on the wire by hand: the load generator
    must cost little beside what it loads (paho and aiomqtt take about 300 us a message), and
    speaks to the broker as the runtime does (a session of its own, the same last will, its
    availability and state retained at QoS 1, telemetry at QoS 0)."""

    def __init__(self, name: str, url: str) -> None:
        self.name, self.url = name, url
        self.reader: asyncio.StreamReader | None = None
        self.writer: asyncio.StreamWriter | None = None
        self._pid = 0

    async def connect(self) -> None:
        where = BrokerAddress.parse(self.url)
        self.reader, self.writer = await asyncio.open_connection(where.host, where.port)
        sock = self.writer.get_extra_info("socket")
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        flags = 0x02 | 0x04 | 0x08 | 0x20  # clean session; a will, QoS 1, retained
        body = (_string("MQTT") + bytes([4, flags]) + (30).to_bytes(2, "big") + _string(f"bench-{self.name}")
                + _string(topic(self.name, "availability")) + _string("offline"))
        self.writer.write(_packet(0x10, body))
        connack = await asyncio.wait_for(self.reader.readexactly(4), 10)
        if connack[0] != 0x20 or connack[3] != 0:
            raise SystemExit(f"{self.name}: the broker refused the connection: {connack!r}")
        await self.publish_acked(topic(self.name, "availability"), b"online")
        await self.publish_acked(topic(self.name, "state"),
                                 RobotState(robot_id=self.name, state="driving", cell=(0, 0), heading=2)
                                 .to_json().encode())

    async def publish_acked(self, name: str, payload: bytes) -> None:
        """A retained QoS 1 publish, once the broker acknowledged it."""
        assert self.reader is not None and self.writer is not None
        self._pid += 1
        self.writer.write(_packet(0x33, _string(name) + self._pid.to_bytes(2, "big") + payload))
        ack = await asyncio.wait_for(self.reader.readexactly(4), 10)
        if ack[0] != 0x40 or int.from_bytes(ack[2:], "big") != self._pid:
            raise SystemExit(f"{self.name}: no PUBACK for {name}: {ack!r}")

    def publish(self, name: str, payload: bytes) -> None:
        """A QoS 0 publish."""
        assert self.writer is not None
        self.writer.write(_packet(0x30, _string(name) + payload))

    def ping(self) -> None:
        assert self.writer is not None
        self.writer.write(b"\xc0\x00")

    async def drain(self) -> None:
        """Whatever the broker sends now (ping answers) is read and dropped."""
        assert self.reader is not None
        while await self.reader.read(4096):
            pass

    async def close(self) -> None:
        assert self.writer is not None
        self.writer.write(b"\xe0\x00")  # DISCONNECT: a goodbye, no will
        with contextlib.suppress(OSError):
            await self.writer.drain()
        self.writer.close()


async def robots_child(spec: dict[str, Any]) -> None:
    """``--robots-child SPEC``: connect every robot of the spec, say ``ready``, send telemetry from
    the ``go`` line on stdin for the spec's seconds, then print each robot's count. Each robot
    sends at its own phase, on its own timer (sending robots in bunches, a wake-up for several,
    made the console's arrivals bursty and its p99 ten times longer)."""
    numbers: list[int] = spec["robots"]
    links = {k: LiteRobot(robot_name(k), spec["urls"][k].split(",")[0]) for k in numbers}
    gate = asyncio.Semaphore(CONNECT_AT_ONCE)
    period = 1.0 / spec["hz"]
    sent = dict.fromkeys((robot_name(k) for k in numbers), 0)
    go = asyncio.Event()

    async def connect(link: LiteRobot) -> None:
        async with gate:
            await link.connect()

    async def robot(k: int, link: LiteRobot) -> None:
        subject, template = topic(link.name, "telemetry"), telemetry_template(link.name, k)
        await go.wait()
        began = time.monotonic()
        end = began + spec["seconds"]
        await asyncio.sleep(random.Random(k).uniform(0, period))  # its own phase
        beat = pinged = time.monotonic()
        while (now := time.monotonic()) < end:
            if now - pinged > 10:  # the keep-alive is 30 s
                link.ping()
                pinged = now
            link.publish(subject, template.replace("@TS@", utc_now_iso(micro=True))
                         .replace(str(_T), f"{now - began:.3f}").encode())
            sent[link.name] += 1
            beat += period
            await asyncio.sleep(max(0.0, beat - time.monotonic()))

    await asyncio.gather(*(connect(link) for link in links.values()))
    readers = [asyncio.create_task(link.drain()) for link in links.values()]
    print("ready", flush=True)
    line = await asyncio.get_running_loop().run_in_executor(None, sys.stdin.readline)
    if line.strip() != "go":
        raise SystemExit("no go")
    cpu = time.process_time()
    go.set()
    await asyncio.gather(*(robot(k, link) for k, link in links.items()))
    cpu = time.process_time() - cpu
    for reader in readers:
        reader.cancel()
    await asyncio.gather(*(link.close() for link in links.values()))
    print(json.dumps({"sent": sent, "cpu_s": cpu}), flush=True)


# -- the console's process


async def console_child(url: str) -> None:
    """``--console-child URL``: the console's watcher; on SIGTERM one JSON line of what it heard."""
    # per telemetry message: its robot's number, when it was sent (epoch seconds), its latency
    # (ms); in arrays, not a list of tuples: 150,000 tuples made the collector's full passes
    # pause the watcher for longer and longer (the console keeps no such list)
    robot_of, sent_at, lag_ms = array.array("l"), array.array("d"), array.array("d")
    robots: set[str] = set()

    def seen(robot_id: str, name: str, report: object) -> None:
        robots.add(robot_id)
        if isinstance(report, Telemetry) and report.ts:
            sent = parse_time(report.ts)
            if sent is not None:
                now = datetime.now(UTC)
                robot_of.append(int(robot_id.rsplit("-", 1)[1]) - 1)
                sent_at.append(sent.timestamp())
                lag_ms.append((now - sent).total_seconds() * 1000)

    watcher = RobotWatcher(url, seen, lambda up, where: None)
    task = asyncio.create_task(watcher.run())
    stop = asyncio.Event()
    asyncio.get_running_loop().add_signal_handler(15, stop.set)
    while not watcher.connected:
        await asyncio.sleep(0.05)
    print("ready", flush=True)
    await stop.wait()
    task.cancel()
    await asyncio.gather(task, return_exceptions=True)
    print(json.dumps({"robot": robot_of.tolist(), "at": sent_at.tolist(), "lag": lag_ms.tolist(),
                      "robots": sorted(robots), "dropped": watcher.dropped}), flush=True)


# -- the run


async def _child(*args: str) -> asyncio.subprocess.Process:
    child = await asyncio.create_subprocess_exec(sys.executable, __file__, *args,
                                                 stdin=asyncio.subprocess.PIPE,
                                                 stdout=asyncio.subprocess.PIPE,
                                                 limit=1 << 28)
    assert child.stdout is not None
    line = await child.stdout.readline()
    if line.strip() != b"ready":
        raise SystemExit(f"a child of {args[0]} did not start: {line!r}")
    return child


async def one_broker(name: str, node_urls: list[str], broker_pids: list[int], robots: int, hz: float,
                     seconds: float, warmup_s: float, procs: int) -> dict[str, Any]:
    """The robots spread over ``node_urls``, the console on the first; the figures."""
    console = await _child("--console-child", ",".join(node_urls))
    fleets: list[asyncio.subprocess.Process] = []
    try:
        connect_began = time.perf_counter()
        for p in range(procs):
            mine = list(range(p, robots, procs))
            spec = {"robots": mine, "urls": {k: rotated(node_urls, k) for k in mine}, "hz": hz,
                    "seconds": seconds}
            fleets.append(await _child("--robots-child", json.dumps(spec)))
        connect_s = time.perf_counter() - connect_began
        cpu_before = {pid: cpu_seconds(pid) for pid in [*broker_pids, console.pid]}
        began = time.time()
        for fleet in fleets:
            assert fleet.stdin is not None
            fleet.stdin.write(b"go\n")
            await fleet.stdin.drain()
        sent: dict[str, int] = {}
        fleet_cpu = 0.0
        for fleet in fleets:
            out, _ = await fleet.communicate()
            counts = json.loads(out.splitlines()[-1])
            sent |= counts["sent"]
            fleet_cpu += counts["cpu_s"]
        wall = time.time() - began
        cpu = {pid: cpu_seconds(pid) - before for pid, before in cpu_before.items()}
    finally:
        for fleet in fleets:
            if fleet.returncode is None:
                fleet.kill()
        console.terminate()
        out, _ = await console.communicate()
    heard_by = json.loads(out.splitlines()[-1])
    start = began + warmup_s
    steady = [(robot, lag) for robot, at, lag in zip(heard_by["robot"], heard_by["at"], heard_by["lag"],
                                                    strict=True) if at >= start]
    lags = sorted(lag for _, lag in steady)
    apart = sorted(lag for robot, lag in steady if robot % len(node_urls) != 0)
    telemetry_heard = len(heard_by["lag"])
    return {"broker": name, "nodes": len(node_urls), "robots": robots, "hz": hz, "seconds": seconds,
            "connect_s": round(connect_s, 1), "sent": sum(sent.values()), "heard": telemetry_heard,
            "missed": sum(sent.values()) - telemetry_heard, "robots_seen": len(heard_by["robots"]),
            "dropped": heard_by["dropped"], "measured": len(lags),
            "lag_median_ms": round(percentile(lags, 0.5), 2) if lags else None,
            "lag_p99_ms": round(percentile(lags, 0.99), 2) if lags else None,
            "lag_max_ms": round(lags[-1], 2) if lags else None,
            "lag_p99_other_nodes_ms": round(percentile(apart, 0.99), 2) if apart else None,
            "cpu_share": {"broker": round(sum(cpu[p] for p in broker_pids) / wall, 3),
                          "robots": round(fleet_cpu / wall, 3), "console": round(cpu[console.pid] / wall, 3)}}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=500)
    parser.add_argument("--hz", type=float, default=10.0)
    parser.add_argument("--seconds", type=float, default=30.0, help="how long the robots send telemetry")
    parser.add_argument("--warmup-s", type=float, default=5.0,
                        help="messages sent before this long are not measured")
    parser.add_argument("--procs", type=int, default=2, help="processes the robots run in")
    parser.add_argument("--nodes", type=int, default=3)
    parser.add_argument("--robots-child", metavar="SPEC", help=argparse.SUPPRESS)
    parser.add_argument("--console-child", metavar="URL", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.robots_child:
        spec = json.loads(args.robots_child)
        spec["urls"] = {int(k): v for k, v in spec["urls"].items()}
        asyncio.run(robots_child(spec))
        return 0
    if args.console_child:
        asyncio.run(console_child(args.console_child))
        return 0
    if args.robots < 1 or args.hz <= 0 or args.seconds <= args.warmup_s or args.procs < 1:
        parser.error("--robots and --procs at least 1, --hz above 0, --seconds above --warmup-s")
    results = []
    load = (args.robots, args.hz, args.seconds, args.warmup_s, args.procs)
    began = time.perf_counter()
    with TemporaryDirectory() as tmp:
        cluster = Cluster(Path(tmp) / "cluster", args.nodes)
        cluster.start()
        try:
            asyncio.run(cluster.replicated())
            pids = [n.proc.pid for n in cluster.nodes if n.proc is not None]
            urls = [n.url for n in cluster.nodes]
            results.append(asyncio.run(one_broker("nats cluster", urls, pids, *load)))
        finally:
            cluster.stop()
        print(json.dumps(results[-1]), file=sys.stderr)
        with mosquitto(Path(tmp)) as port:
            results.append(asyncio.run(one_broker("one mosquitto", [f"mqtt://127.0.0.1:{port}"],
                                                  [mosquitto_pid(Path(tmp))], *load)))
        print(json.dumps(results[-1]), file=sys.stderr)
    summary = {"machine": machine(), "cpus": os.cpu_count(), "wall_s": round(time.perf_counter() - began, 1),
               "runs": results}
    print(json.dumps(summary))
    cluster_run = results[0]
    ok = (cluster_run["robots_seen"] == args.robots and cluster_run["lag_p99_ms"] is not None
          and cluster_run["lag_p99_ms"] < 100)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
