"""Fleet execution: seeded runs with random delays, none may collide or deadlock, every task done.

    python bench/bench_fleet_exec.py --runs 1000            # the target: 1,000 runs, 50 robots
    python bench/bench_fleet_exec.py --runs 20 --robots 50  # a sample

Each run is the in-process simulation (``fleet.simulate``: the coordinator's core, kinematic
robots, the occupancy check from move events) on warehouse-10-20-10-2-1, with the delay
probability and the longest delay drawn per run (P up to 0.02, delays up to 200 ticks, the
League of Robot Runners' model). One JSON line per run, then a summary.
"""

from __future__ import annotations

import argparse
import json
import random
import statistics
import sys
from pathlib import Path

from gridcourier.fleet.instance import read_map
from gridcourier.fleet.kinematic import Delays
from gridcourier.fleet.simulate import SimConfig, simulate

MAPS = Path(__file__).resolve().parent / "mapf"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--robots", type=int, default=50)
    parser.add_argument("--tasks", type=int, default=100)
    parser.add_argument("--map", default="warehouse-10-20-10-2-1")
    parser.add_argument("--first-seed", type=int, default=0)
    args = parser.parse_args(argv)
    graph = read_map(MAPS / f"{args.map}.map")
    bad = 0
    seconds, ticks = [], []
    for seed in range(args.first_seed, args.first_seed + args.runs):
        draw = random.Random(seed)
        delays = Delays(p=round(draw.uniform(0.0, 0.02), 4), max_ticks=draw.randint(1, 200))
        result = simulate(graph, SimConfig(robots=args.robots, tasks=args.tasks, delays=delays, seed=seed))
        ok = result["collisions"] == 0 and result["deadlocks"] == 0 and result["tasks_done"] == args.tasks
        bad += not ok
        seconds.append(result["seconds"])
        ticks.append(result["ticks"])
        print(json.dumps({"seed": seed, "p": delays.p, "max_ticks": delays.max_ticks, "ok": ok, **result}),
              flush=True)
    print(json.dumps({"runs": args.runs, "failed": bad, "median_seconds": statistics.median(seconds),
                      "median_ticks": statistics.median(ticks)}))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
