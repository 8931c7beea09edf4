"""Fleet scale: many kinematic robots on one mosquitto, the coordinator, and a console watching.

    python bench/bench_fleet_scale.py --robots 200 --steps 150 [--together]

Every robot is its own MQTT client (``gridcourier fleet sim``'s robots); the console's own
watcher (:class:`gridcourier.console.links.RobotWatcher`, what the console's robot table runs on)
subscribes to every robot's telemetry, state and events beside them. As deployed, the coordinator
runs in a process of its own (as ``gridcourier fleet serve`` does, saving its state file after
every batch) and so does the console; the robots (all of them, on one event loop: a building's
robots would each have their own computer) run in this one. ``--together`` runs all of it in one
process, as the first measurement did.

Reported: the coordinator's release latency (first message of a batch in, last release of it out:
median and p99), the tick's round trip as the robots see it (their last move event of a tick out,
the last release it caused in: median and p99), and the console watcher's lag (a move event's time
stamp to its arrival at the watcher: median, p99). Target: p99 release latency under 50 ms at 200
robots, the console responsive.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import sys
import time
from collections.abc import Callable, Collection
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
from gridcourier.coordinator.failover import FailoverConfig  # noqa: E402
from gridcourier.coordinator.service import Coordinator, CoordinatorConfig  # noqa: E402
from gridcourier.coordinator.sim import run_fleet_sim  # noqa: E402
from gridcourier.fleet.instance import read_map  # noqa: E402
from gridcourier.fleet.simulate import SimConfig  # noqa: E402
from gridcourier.mqtt_url import BrokerAddress, Brokers  # noqa: E402
from gridcourier.protocol import RobotEvent, parse_time  # noqa: E402

# -- the coordinator in a process of its own


async def coordinator_child(spec: dict[str, Any]) -> None:
    """The coordinator (``--coordinator SPEC``): serve, and after every change write its counters
    to stdout as one JSON line (only what moved)."""
    if spec.get("cpus"):
        os.sched_setaffinity(0, spec["cpus"])
    graph = read_map(spec["map"])
    failover = spec.get("failover")
    config = CoordinatorConfig(robot_prefix=spec["prefix"], robots=frozenset(spec["robots"]),
                               lookahead=spec["lookahead"], quarter_turn_steps=spec["quarter_turn_steps"],
                               seed=spec["seed"], state_interval_s=spec["state_interval_s"],
                               state_path=Path(spec["state"]) if spec.get("state") else None,
                               failover=FailoverConfig(**failover) if failover else None)
    coordinator = Coordinator(graph, config)
    told: dict[str, Any] = {"sent": {}, "planned": {}, "out": [], "blocked": [], "release_ms": 0}

    def report(**extra: Any) -> None:
        line: dict[str, Any] = {"handled": coordinator.handled, "flushed": coordinator.flushed,
                                "events_sent": coordinator.events_sent, "dropped": coordinator.dropped,
                                "joined": len(coordinator.core.names), "cpu_s": time.process_time(),
                                "role": coordinator.role, **extra}
        core = coordinator.core  # a standby that takes over takes up another
        sent = {k: v for k, v in coordinator.sent.items() if told["sent"].get(k) != v}
        planned = {name: core.moves_planned(name) for name in core.names}
        planned = {k: v for k, v in planned.items() if told["planned"].get(k) != v}
        out = sorted(name for name in core.names if core.out(name))
        blocked = sorted(core.planner.blocked)
        line |= {"sent": sent, "planned": planned, "release_ms": coordinator.release_ms[told["release_ms"]:]}
        if out != told["out"]:
            line["out"] = out
        if blocked != told["blocked"]:
            line["blocked"] = blocked
        told["sent"].update(sent)
        told["planned"].update(planned)
        told["out"], told["blocked"], told["release_ms"] = out, blocked, len(coordinator.release_ms)
        sys.stdout.write(json.dumps(line) + "\n")
        sys.stdout.flush()

    async def reporter() -> None:
        async with coordinator.progress:
            while True:
                await coordinator.progress.wait()
                report()

    watching = asyncio.create_task(reporter())
    try:
        await coordinator.run(Brokers.parse(spec["url"]), ready=lambda: report(ready=True))
    finally:
        watching.cancel()


class ProcessSide:
    """The coordinator in a child process (this file, ``--coordinator``), mirrored from the
    counters it writes: what :func:`run_fleet_sim` asks of a coordinator's side."""

    def __init__(self, config: CoordinatorConfig, map_path: Path, url: str, state: Path | None,
                 cpus: list[int] | None = None, *, failover: dict[str, Any] | None = None,
                 progress: asyncio.Condition | None = None) -> None:
        """``failover``: the instance's FailoverConfig fields; ``progress``: notify this one (a
        pair's) instead of its own."""
        self.spec = {"map": str(map_path), "url": url, "state": str(state) if state else None, "cpus": cpus,
                     "failover": failover,
                     "prefix": config.robot_prefix,
                     "robots": sorted(config.robots or ()), "lookahead": config.lookahead,
                     "quarter_turn_steps": config.quarter_turn_steps, "seed": config.seed,
                     "state_interval_s": config.state_interval_s}
        self.progress = progress or asyncio.Condition()
        self.role = "starting"
        self.ready_at: float | None = None
        """when it first served (monotonic)"""
        self.proc: asyncio.subprocess.Process | None = None
        self.killed = False
        self.handled = self.flushed = self.events_sent = self.dropped = 0
        self.sent: dict[str, int] = {}
        self.release_ms: list[float] = []
        self.release_at: list[float] = []
        """when each batch's figure came in (monotonic)"""
        self._joined = 0
        self.cpu_s = 0.0
        """the coordinator process's CPU seconds so far"""
        self._blocked: set[int] = set()
        self._planned: dict[str, bool] = {}
        self._out: set[str] = set()

    @property
    def joined(self) -> int:
        return self._joined

    @property
    def blocked(self) -> Collection[int]:
        return self._blocked

    def moves_planned(self, name: str) -> bool:
        return self._planned.get(name, False)

    def out(self, name: str) -> bool:
        return name in self._out

    async def run(self, address: BrokerAddress | Brokers, *, ready: Callable[[], None]) -> None:
        self.proc = proc = await asyncio.create_subprocess_exec(
            sys.executable, __file__, "--coordinator", json.dumps(self.spec), stdout=asyncio.subprocess.PIPE,
            limit=1 << 24)
        assert proc.stdout is not None
        try:
            async for raw in proc.stdout:
                line = json.loads(raw)
                self.handled, self.flushed = line["handled"], line["flushed"]
                self.events_sent, self.dropped = line["events_sent"], line["dropped"]
                self._joined, self.cpu_s, self.role = line["joined"], line["cpu_s"], line["role"]
                self.sent.update(line["sent"])
                self._planned.update(line["planned"])
                self.release_ms += line["release_ms"]
                self.release_at += [time.monotonic()] * len(line["release_ms"])
                if "out" in line:
                    self._out = set(line["out"])
                if "blocked" in line:
                    self._blocked = set(line["blocked"])
                if line.get("ready"):
                    self.ready_at = time.monotonic()
                    ready()
                async with self.progress:
                    self.progress.notify_all()
            status = await proc.wait()
            if not self.killed:
                raise RuntimeError(f"the coordinator's process ended (status {status})")
        finally:
            with contextlib.suppress(ProcessLookupError):
                proc.terminate()
            await proc.wait()


# -- the console's watcher in a process of its own


def lag_recorder(lags: list[float]) -> Callable[[str, str, object], None]:
    """A watcher's callback that adds to ``lags`` each move event's age when it came (ms)."""

    def seen(robot_id: str, name: str, report: object) -> None:
        if isinstance(report, RobotEvent) and report.event == "move_done" and report.ts:
            sent = parse_time(report.ts)
            if sent is not None:
                lags.append((datetime.now(UTC) - sent).total_seconds() * 1000)

    return seen


async def console_child(url: str) -> None:
    """The console's watcher (``--console URL``): on SIGTERM, one JSON line of its lags."""
    if os.environ.get("GRIDCOURIER_BENCH_CPUS"):
        os.sched_setaffinity(0, [int(c) for c in os.environ["GRIDCOURIER_BENCH_CPUS"].split(",")])
    lags: list[float] = []
    watcher = RobotWatcher(url, lag_recorder(lags), lambda up, where: None)
    task = asyncio.create_task(watcher.run())
    stop = asyncio.Event()
    asyncio.get_running_loop().add_signal_handler(15, stop.set)
    print("ready", flush=True)
    await stop.wait()
    task.cancel()
    await asyncio.gather(task, return_exceptions=True)
    print(json.dumps({"lags": lags, "dropped": watcher.dropped}), flush=True)


def lag_figures(lags: list[float], dropped: int) -> dict[str, object]:
    if not lags:
        raise SystemExit("the console's watcher saw no move event")
    return {"console_events": len(lags), "console_lag_median_ms": round(percentile(lags, 0.5), 2),
            "console_lag_p99_ms": round(percentile(lags, 0.99), 2), "console_dropped": dropped}


# -- the run


async def run(url: str, robots: int, steps: int, map_name: str, together: bool, tmp: Path,
              tick_s: float | None, warmup_s: float, split_cpus: bool) -> dict[str, object]:
    map_path = ROOT / "bench" / "mapf" / f"{map_name}.map"
    graph = read_map(map_path)
    config = SimConfig(robots=robots, steps=steps, seed=1)
    if together:
        lags: list[float] = []
        watcher = RobotWatcher(url, lag_recorder(lags), lambda up, where: None)
        console = asyncio.create_task(watcher.run())
        try:
            result = await run_fleet_sim(graph, config, url, prefix="scale", tick_s=tick_s)
        finally:
            console.cancel()
            await asyncio.gather(console, return_exceptions=True)
        return result | lag_figures(lags, watcher.dropped)
    env = dict(os.environ, GRIDCOURIER_BENCH_CPUS="1") if split_cpus else None
    child = await asyncio.create_subprocess_exec(sys.executable, __file__, "--console", url,
                                                 stdout=asyncio.subprocess.PIPE, limit=1 << 26, env=env)
    assert child.stdout is not None
    try:
        await child.stdout.readline()  # "ready"
        sides: list[ProcessSide] = []

        def side(c: CoordinatorConfig) -> ProcessSide:
            sides.append(ProcessSide(c, map_path, url, tmp / "fleet-state.json", [0] if split_cpus else None))
            return sides[-1]

        began = time.perf_counter()
        result = await run_fleet_sim(graph, config, url, prefix="scale", side=side, tick_s=tick_s)
        result["coordinator_cpu_share"] = round(sides[0].cpu_s / (time.perf_counter() - began), 3)
        coordinator = sides[0]
        warm = coordinator.release_at[0] + warmup_s if coordinator.release_at else 0.0
        steady = sorted(ms for ms, at in zip(coordinator.release_ms, coordinator.release_at, strict=True)
                        if at >= warm)
        result |= {"warmup_s": warmup_s, "batches_after_warmup": len(steady),
                   "median_release_ms_after_warmup": round(percentile(steady, 0.5), 3) if steady else None,
                   "p99_release_ms_after_warmup": round(percentile(steady, 0.99), 3) if steady else None}
    finally:
        child.terminate()
        out, _ = await child.communicate()
    seen_by_console = json.loads(out.splitlines()[-1])
    return result | lag_figures(seen_by_console["lags"], seen_by_console["dropped"])


def pin_broker(folder: Path, cpu: int) -> None:
    """Keep the mosquitto started in ``folder`` on ``cpu``."""
    os.sched_setaffinity(mosquitto_pid(folder), [cpu])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=200)
    parser.add_argument("--steps", type=int, default=150)
    parser.add_argument("--map", default="warehouse-10-20-10-2-1")
    parser.add_argument("--together", action="store_true", help="the coordinator and the console's watcher "
                        "in this process, beside the robots")
    parser.add_argument("--tick-ms", type=float, default=None, help="a tick takes at least this long and "
                        "each robot reports at a random moment in its first half (robots on their own "
                        "clocks; a move of ours takes about 1,000 ms); by default as fast as it goes, "
                        "every robot at once")
    parser.add_argument("--warmup-s", type=float, default=10.0, help="also the release latency after this "
                        "long from the first batch (the first tasks, every distance table new)")
    parser.add_argument("--split-cpus", action="store_true", help="the coordinator and mosquitto on CPU 0, "
                        "the robots and the console on CPU 1 (as a server beside the building's robots)")
    parser.add_argument("--coordinator", metavar="SPEC", help=argparse.SUPPRESS)
    parser.add_argument("--console", metavar="URL", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.coordinator:
        with contextlib.suppress(KeyboardInterrupt):
            asyncio.run(coordinator_child(json.loads(args.coordinator)))
        return 0
    if args.console:
        asyncio.run(console_child(args.console))
        return 0
    if args.split_cpus and (args.together or len(os.sched_getaffinity(0)) < 2):
        parser.error("--split-cpus needs two CPUs and the processes apart")
    with TemporaryDirectory() as tmp, mosquitto(Path(tmp)) as port:
        if args.split_cpus:
            pin_broker(Path(tmp), 0)
            os.sched_setaffinity(0, [1])
        began = time.perf_counter()
        result = asyncio.run(run(f"mqtt://127.0.0.1:{port}", args.robots, args.steps, args.map, args.together,
                                 Path(tmp), args.tick_ms / 1000 if args.tick_ms else None, args.warmup_s,
                                 args.split_cpus))
    layout = "one process" if args.together else "coordinator, console and robots in processes of their own"
    if args.split_cpus:
        layout += "; coordinator and mosquitto on CPU 0, robots and console on CPU 1"
    print(json.dumps({"machine": machine(), "cpus": os.cpu_count(), "map": args.map, "layout": layout,
                      "tick_ms": args.tick_ms,
                      "wall_s": round(time.perf_counter() - began, 1), **result}))
    ok = result["collisions"] == 0 and result["deadlocks"] == 0
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
