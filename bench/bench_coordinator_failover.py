"""Coordinator failover: ``kill -9`` of the serving coordinator in the middle of ``fleet sim``.

    python bench/bench_coordinator_failover.py --robots 50 --tasks 300 --kills 2

Coordinators, one more than there are kills, each a process of its own as ``gridcourier fleet
serve --failover`` runs on a host of its own (``bench_fleet_scale.py``'s coordinator child, which
also writes its counters for the mirror), share a fleet of kinematic robots (``fleet sim``'s, each
its own MQTT client) on one mosquitto. Each time the serving one has taken in another
``--kill-every`` messages it is killed (SIGKILL: no goodbye, its last will tells); the standbys
both claim the lease at once, and one of them serves. With ``--freeze`` the first kill is a
SIGSTOP instead (a host that froze: no last will, the standby waits out the lease), and the frozen
one is woken once the standby serves, to see that it stands down without sending anything.

A watcher on the broker keeps every release: a move released twice with two different cells
would show as a conflict; the sim's observer counts collisions from the robots' own reports.
Reported: how long from each kill until the standby served (it had sent every outstanding
release again), collisions, conflicts, tasks done. Each run has a mosquitto of its own (a run's
retained lease and checkpoint are of its fleet only), or with ``--cluster`` a three-node NATS
cluster of its own: coordinator k's broker list starts at node k mod 3, the robots are on the
second node. (No node is killed: the sim's own robots, observer and task feeder hold one
connection each, and killing the first node, where the serving coordinator was, also dropped the
connections of the sim's robots on the second: the sim ended there.)
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import sys
import time
from collections.abc import Callable, Collection
from pathlib import Path
from tempfile import TemporaryDirectory
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "bench"))

from bench_fleet_scale import ProcessSide  # noqa: E402
from common import machine, median  # noqa: E402
from mosquitto import mosquitto  # noqa: E402

from gridcourier.coordinator.service import CoordinatorConfig  # noqa: E402
from gridcourier.coordinator.sim import run_fleet_sim  # noqa: E402
from gridcourier.fleet.instance import read_map  # noqa: E402
from gridcourier.fleet.simulate import Delays, SimConfig  # noqa: E402
from gridcourier.hub.cluster import Cluster  # noqa: E402
from gridcourier.mqtt import connection, subscribe  # noqa: E402
from gridcourier.mqtt_url import BrokerAddress, Brokers  # noqa: E402
from gridcourier.protocol import Release  # noqa: E402

MAPS = ROOT / "bench" / "mapf"


class FailoverPair:
    """Coordinator processes, one serving, one for each kill standing by, seen by
    :func:`run_fleet_sim` as one coordinator: the counters of the one serving (a kill's gap shows
    the dead one's, frozen, so the sim's barrier waits through it), releases and events summed
    over all."""

    def __init__(self, config: CoordinatorConfig, map_path: Path, urls: list[str], *, lease_s: float,
                 kill_every: int, kills: int, freeze: bool = False) -> None:
        """``urls``: instance k's broker list is ``urls[k % len(urls)]``. ``freeze``: the first kill
        is a SIGSTOP (a host that froze: no last will, the broker keeps its connection), and once
        the standby serves it is woken to see that it stands down."""
        self.config, self.map_path, self.urls = config, map_path, urls
        self.lease_s, self.kill_every, self.kills, self.freeze = lease_s, kill_every, kills, freeze
        self.stood_down_s: float | None = None
        """with ``freeze``: from waking the frozen one until it stood by again"""
        self.progress = asyncio.Condition()
        self.sides: list[ProcessSide] = []
        self.current: ProcessSide | None = None
        self.takeover_s: list[float] = []
        """per kill: from the kill until the standby had served (sent every release again)"""
        self._runs: list[asyncio.Task[None]] = []

    # -- the coordinator as the sim sees it

    @property
    def _now(self) -> ProcessSide:
        assert self.current is not None
        return self.current

    @property
    def handled(self) -> int:
        return self._now.handled

    @property
    def flushed(self) -> int:
        return self._now.flushed

    @property
    def sent(self) -> dict[str, int]:
        total: dict[str, int] = {}
        for side in self.sides:
            for robot, count in side.sent.items():
                total[robot] = total.get(robot, 0) + count
        return total

    @property
    def events_sent(self) -> int:
        return sum(side.events_sent for side in self.sides)

    @property
    def dropped(self) -> int:
        return sum(side.dropped for side in self.sides)

    @property
    def release_ms(self) -> list[float]:
        return [ms for side in self.sides for ms in side.release_ms]

    @property
    def joined(self) -> int:
        return self._now.joined

    @property
    def blocked(self) -> Collection[int]:
        return self._now.blocked

    def moves_planned(self, name: str) -> bool:
        return self._now.moves_planned(name)

    def out(self, name: str) -> bool:
        return self._now.out(name)

    # -- the pair

    async def _until(self, check: Callable[[], bool]) -> None:
        async with self.progress:
            await self.progress.wait_for(check)

    def _start(self, address: BrokerAddress | Brokers) -> ProcessSide:
        k = len(self.sides)
        side = ProcessSide(self.config, self.map_path, self.urls[k % len(self.urls)], None,
                           progress=self.progress,
                           failover={"instance": f"coordinator-{k + 1}", "lease_s": self.lease_s})
        self.sides.append(side)
        self._runs.append(asyncio.create_task(side.run(address, ready=lambda: None)))
        return side

    async def run(self, address: BrokerAddress | Brokers, *, ready: Callable[[], None]) -> None:
        """The first instance serves, then the others stand by (before any robot is there: each
        counts what it takes in as the one serving does); then the kills."""
        try:
            first = self._start(address)
            await self._until(lambda: first.ready_at is not None)
            self.current = first
            for _ in range(self.kills):
                standby = self._start(address)
                await self._until(lambda s=standby: s.role == "standby")  # type: ignore[misc]
            ready()
            for _ in range(self.kills):
                serving = self.current
                mark = serving.handled + self.kill_every
                await self._until(lambda s=serving, m=mark: s.handled >= m)  # type: ignore[misc]
                assert serving.proc is not None
                serving.killed = True
                frozen = self.freeze and not self.takeover_s
                serving.proc.send_signal(signal.SIGSTOP if frozen else signal.SIGKILL)
                killed_at = time.monotonic()

                def taken_over(at: float = killed_at) -> bool:
                    return any(s.ready_at is not None and s.ready_at > at for s in self.sides if not s.killed)

                await self._until(taken_over)
                self.current = next(s for s in self.sides
                                    if not s.killed and s.ready_at is not None and s.ready_at > killed_at)
                assert self.current.ready_at is not None
                self.takeover_s.append(self.current.ready_at - killed_at)
                async with self.progress:
                    self.progress.notify_all()
                if frozen:
                    woken = time.monotonic()
                    serving.role = "frozen"
                    serving.proc.send_signal(signal.SIGCONT)
                    await self._until(lambda s=serving: s.role == "standby")  # type: ignore[misc]
                    self.stood_down_s = time.monotonic() - woken
                    serving.proc.send_signal(signal.SIGKILL)  # it might win a later claim: the
                    # mirror follows only the instances that stood by from the start
            await asyncio.gather(*self._runs)
        finally:
            for task in self._runs:
                task.cancel()
            await asyncio.gather(*self._runs, return_exceptions=True)


class ReleaseWatch:
    """Every release on the broker: a move released again must name the same cell."""

    def __init__(self) -> None:
        self.cells: dict[tuple[str, str, int], tuple[int, int]] = {}
        self.releases = 0
        self.conflicts: list[str] = []

    def take(self, payload: bytes) -> None:
        release = Release.from_json(payload)
        self.releases += 1
        for k, cell in enumerate(release.cells):
            key = (release.robot_id, release.epoch, release.first + k)
            if self.cells.setdefault(key, cell) != cell:
                self.conflicts.append(f"{key}: {self.cells[key]} then {cell}")


async def watch_releases(address: BrokerAddress | Brokers, watch: ReleaseWatch, ready: asyncio.Event) -> None:
    async with connection(address, keepalive=30) as client:
        await subscribe(client, "gridcourier/+/release", qos=1)
        ready.set()
        async for message in client.messages:
            watch.take(message.payload if isinstance(message.payload, bytes) else b"")


async def failover_run(urls: list[str], robots_url: str, graph_path: Path, robots: int, tasks: int, seed: int,
                       *, lease_s: float, kill_every: int, kills: int, freeze: bool = False,
                       prefix: str = "fo") -> dict[str, Any]:
    """One sim with ``kills`` kills of the serving coordinator (instance k on ``urls[k % len]``,
    the robots, the sim's observer and the release watcher on ``robots_url``); its summary, the
    takeovers and the release conflicts."""
    graph = read_map(graph_path)
    address = Brokers.parse(robots_url)
    pairs: list[FailoverPair] = []

    def side(config: CoordinatorConfig) -> FailoverPair:
        pairs.append(FailoverPair(config, graph_path, urls, lease_s=lease_s, kill_every=kill_every,
                                  kills=kills, freeze=freeze))
        return pairs[-1]

    watch, listening = ReleaseWatch(), asyncio.Event()
    watcher = asyncio.create_task(watch_releases(address, watch, listening))
    heard = asyncio.create_task(listening.wait())
    await asyncio.wait([watcher, heard], return_when=asyncio.FIRST_COMPLETED)
    if not listening.is_set():
        heard.cancel()
        watcher.result()  # its error
        raise SystemExit("the release watcher stopped before it listened")
    try:
        config = SimConfig(robots=robots, tasks=tasks, seed=seed, delays=Delays(p=0.05, max_ticks=5))
        result = await run_fleet_sim(graph, config, robots_url, prefix=prefix, side=side)
    finally:
        watcher.cancel()
        await asyncio.gather(watcher, return_exceptions=True)
    pair = pairs[0]
    return {**result, "kills": len(pair.takeover_s), "takeover_s": [round(t, 3) for t in pair.takeover_s],
            "frozen_stood_down_s": round(pair.stood_down_s, 3) if pair.stood_down_s is not None else None,
            "releases": watch.releases, "release_conflicts": len(watch.conflicts),
            "first_conflict": watch.conflicts[0] if watch.conflicts else None}


def one_run(args: argparse.Namespace, run: int, tmp: Path) -> dict[str, Any]:
    """A run on a mosquitto of its own, or with ``--cluster`` on a three-node NATS cluster of its own
    (coordinator k's list starting at node k mod 3, the robots on the second node alone)."""

    def go(urls: list[str], robots_url: str) -> dict[str, Any]:
        return asyncio.run(failover_run(urls, robots_url, MAPS / f"{args.map}.map", args.robots, args.tasks,
                                        run, lease_s=args.lease, kill_every=args.kill_every, kills=args.kills,
                                        freeze=args.freeze))

    if not args.cluster:
        with mosquitto(tmp) as port:
            return go([f"mqtt://127.0.0.1:{port}"], f"mqtt://127.0.0.1:{port}")
    cluster = Cluster(tmp / "cluster", 3)
    cluster.start()
    try:
        asyncio.run(cluster.replicated())
        nodes = [n.url for n in cluster.nodes]
        return go([",".join(nodes[k:] + nodes[:k]) for k in range(3)], nodes[1])
    finally:
        cluster.stop()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=50)
    parser.add_argument("--tasks", type=int, default=300)
    parser.add_argument("--kills", type=int, default=2)
    parser.add_argument("--kill-every", type=int, default=3000, help="messages the serving coordinator "
                        "takes in between kills")
    parser.add_argument("--lease", type=float, default=3.0)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--freeze", action="store_true", help="the first kill of each run a SIGSTOP (a "
                        "frozen host: no last will), woken once the standby serves")
    parser.add_argument("--map", default="warehouse-10-20-10-2-1")
    parser.add_argument("--cluster", action="store_true", help="on a three-node NATS cluster (a run's own)")
    args = parser.parse_args(argv)
    runs = []
    began = time.perf_counter()
    for run in range(args.runs):
        with TemporaryDirectory() as tmp:
            result = one_run(args, run, Path(tmp))
        print(json.dumps(result), file=sys.stderr)
        runs.append(result)
    takeovers = sorted(t for r in runs for t in r["takeover_s"])
    summary = {"machine": machine(), "cpus": os.cpu_count(), "map": args.map, "robots": args.robots,
               "tasks": args.tasks, "lease_s": args.lease, "runs": len(runs), "freeze": args.freeze,
               "broker": "nats cluster, 3 nodes" if args.cluster else "mosquitto",
               "frozen_stood_down_s": [r["frozen_stood_down_s"] for r in runs],
               "kills": sum(r["kills"] for r in runs), "takeover_s_median": round(median(takeovers), 3),
               "takeover_s_max": max(takeovers), "collisions": sum(r["collisions"] for r in runs),
               "deadlocks": sum(r["deadlocks"] for r in runs),
               "release_conflicts": sum(r["release_conflicts"] for r in runs),
               "tasks_done": [r["tasks_done"] for r in runs], "refused": sum(r["refused"] for r in runs),
               "wall_s": round(time.perf_counter() - began, 1)}
    print(json.dumps(summary))
    ok = summary["collisions"] == summary["deadlocks"] == summary["release_conflicts"] == 0 and all(
        r["tasks_done"] == args.tasks for r in runs)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
