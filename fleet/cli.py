"""``gridcourier fleet``: plan many robots on one map at once (``solve``), make scenarios (``scen``)."""

from __future__ import annotations

import argparse
import json
import math
import sys

from gridcourier.errors import FleetError
from gridcourier.fileio import atomic_write_text
from gridcourier.fleet.instance import Instance, random_robots, read_map, read_robots, read_scen, scen_text
from gridcourier.fleet.solve import solve

MAX_TIME_LIMIT_S = 3600.0


def cmd_fleet_solve(args: argparse.Namespace) -> int:
    """``gridcourier fleet solve``: write PATHS.json; exit 0 solved, timed out or proven unsolvable."""
    if not math.isfinite(args.time_limit) or not 0 < args.time_limit <= MAX_TIME_LIMIT_S:
        raise FleetError(f"--time-limit must be above 0 and at most {MAX_TIME_LIMIT_S:g} seconds, "
                         f"got {args.time_limit}")
    graph = read_map(args.map)
    robots = read_robots(args.robots) if args.robots is not None else read_scen(args.scen, graph, args.agents)
    instance = Instance.build(graph, robots)
    result = solve(instance, time_limit=args.time_limit, optimal=args.optimal,
                   rotations=not args.no_rotations, seed=args.seed)
    doc = result.to_dict() | {"ids": instance.ids}
    atomic_write_text(args.out, json.dumps(doc, separators=(",", ":")) + "\n")
    summary = {k: v for k, v in doc.items() if k not in ("paths", "ids")} | {"robots": instance.agents,
                                                                          "out": args.out}
    if args.json:
        print(json.dumps(summary))
    if result.unsolvable is not None:
        print(f"gridcourier: unsolvable: {result.unsolvable}", file=sys.stderr)
    elif not result.solved:
        print(f"gridcourier: no solution within {args.time_limit:g} s ({instance.agents} robots); "
              f"raise --time-limit", file=sys.stderr)
    elif not args.json:
        ratio = result.sum_of_costs / result.lower_bound if result.lower_bound else 1.0
        print(f"{result.solver}: {instance.agents} robots, sum of costs {result.sum_of_costs} "
              f"({ratio:.3f}x the lower bound{', optimal' if result.optimal else ''}), makespan "
              f"{result.makespan}, {result.seconds:.2f}s -> {args.out}", file=sys.stderr)
    return 0


def cmd_fleet_scen(args: argparse.Namespace) -> int:
    """``gridcourier fleet scen``: a MovingAI scenario of random starts and goals for a map."""
    graph = read_map(args.map)
    if args.agents < 1:
        raise FleetError(f"--agents must be at least 1, got {args.agents}")
    robots = random_robots(graph, args.agents, args.seed)
    atomic_write_text(args.out, scen_text(graph, robots, graph.name))
    if args.json:
        print(json.dumps({"robots": len(robots), "out": args.out}))
    return 0
