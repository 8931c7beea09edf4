"""Fleet scale: many kinematic robots on one mosquitto, the coordinator, and a console watching.

    python bench/bench_fleet_scale.py --robots 200 --steps 200

Every robot is its own MQTT client (``gridcourier fleet sim``'s robots); the console's own
watcher (:class:`gridcourier.console.links.RobotWatcher`, what the console's robot table runs on)
subscribes to every robot's telemetry, state and events beside them. Reported: the coordinator's
release latency (first message of a batch in, last release of it out: median and p99), and the
console watcher's lag (a move event's time stamp to its arrival at the watcher: median, p99).
Target: p99 release latency under 50 ms at 200 robots.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from datetime import UTC, datetime
from pathlib import Path
from tempfile import TemporaryDirectory

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "bench"))

from common import machine, percentile  # noqa: E402
from mosquitto import mosquitto  # noqa: E402

from gridcourier.console.links import RobotWatcher  # noqa: E402
from gridcourier.coordinator.sim import run_fleet_sim  # noqa: E402
from gridcourier.fleet.instance import read_map  # noqa: E402
from gridcourier.fleet.simulate import SimConfig  # noqa: E402
from gridcourier.protocol import RobotEvent, parse_time  # noqa: E402


async def run(url: str, robots: int, steps: int, map_name: str) -> dict[str, object]:
    graph = read_map(ROOT / "bench" / "mapf" / f"{map_name}.map")
    lags: list[float] = []

    def seen(robot_id: str, name: str, report: object) -> None:
        if isinstance(report, RobotEvent) and report.event == "move_done" and report.ts:
            sent = parse_time(report.ts)
            if sent is not None:
                lags.append((datetime.now(UTC) - sent).total_seconds() * 1000)

    watcher = RobotWatcher(url, seen, lambda up, where: None)
    console = asyncio.create_task(watcher.run())
    try:
        config = SimConfig(robots=robots, steps=steps, seed=1)
        result = await run_fleet_sim(graph, config, url, prefix="scale")
    finally:
        console.cancel()
        await asyncio.gather(console, return_exceptions=True)
    if not lags:
        raise SystemExit("the console's watcher saw no move event")
    return result | {"console_events": len(lags), "console_lag_median_ms": round(percentile(lags, 0.5), 2),
                     "console_lag_p99_ms": round(percentile(lags, 0.99), 2),
                     "console_dropped": watcher.dropped}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=200)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--map", default="warehouse-10-20-10-2-1")
    args = parser.parse_args(argv)
    with TemporaryDirectory() as tmp, mosquitto(Path(tmp)) as port:
        result = asyncio.run(run(f"mqtt://127.0.0.1:{port}", args.robots, args.steps, args.map))
    print(json.dumps({"machine": machine(), "map": args.map, **result}))
    ok = result["collisions"] == 0 and result["deadlocks"] == 0
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
