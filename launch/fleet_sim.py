"""``gridcourier fleet sim``: the coordinator and simulated robots on a broker (embedded by default)."""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from typing import Any

from gridcourier.coordinator.sim import run_fleet_sim
from gridcourier.fleet.instance import Graph, read_map
from gridcourier.fleet.kinematic import Delays
from gridcourier.fleet.simulate import SimConfig
from gridcourier.hub.broker import embedded_broker
from gridcourier.launch.fleet_full import run_full
from gridcourier.protocol import check_robot_id


async def _run(graph: Graph, config: SimConfig, url: str | None, prefix: str, runtime: str) -> dict[str, Any]:
    run = run_full if runtime == "full" else run_fleet_sim
    if url is not None:
        return await run(graph, config, url, prefix=prefix)
    async with embedded_broker() as embedded:
        return await run(graph, config, embedded, prefix=prefix)


def cmd_fleet_sim(args: argparse.Namespace) -> int:
    """Run the fleet simulation; one JSON object on stdout (``--json``) or a line on stderr."""
    graph = read_map(args.map)
    check_robot_id(f"{args.robot_prefix}-{args.robots}")
    config = SimConfig(robots=args.robots, tasks=args.tasks, steps=args.steps,
                       delays=Delays(p=args.delay_p, max_ticks=args.delay_max), seed=args.seed)
    result = asyncio.run(_run(graph, config, args.mqtt, args.robot_prefix, args.runtime))
    if args.json:
        print(json.dumps(result))
    else:
        print(f"fleet sim: {result['robots']} robots, {result['tasks_done']} tasks done in {result['ticks']} "
              f"ticks ({result['seconds']:.1f} s), {result['collisions']} collisions, "
              f"{result['deadlocks']} deadlocks, release p99 {result['p99_release_ms']} ms", file=sys.stderr)
    return 0 if result["collisions"] == 0 and result["deadlocks"] == 0 else 1
