"""The fleet planner's optimal mode (``--optimal``, CBS): random 16x16 courses, 2 to 8 robots.

Courses with 0-30% of their cells blocked at random, robots' starts and goals drawn in the largest
connected region (``gridcourier.fleet.instance.random_robots``); every solution checked by
``tests/mapf_check.py``, and against the fast planner's (which may never be cheaper than a proven
optimum). Targets (issue 24): the proven optimum within 10 s for up to 8 robots.

Run: python bench/bench_fleet_optimal.py [--instances 20]
"""

from __future__ import annotations

import argparse
import random
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))
sys.path.insert(0, str(HERE))

from common import machine, median, write_csv  # noqa: E402
from mapf_check import check, free_cells  # noqa: E402

from gridcourier.fleet.instance import Graph, Instance, random_robots  # noqa: E402
from gridcourier.fleet.solve import solve  # noqa: E402

LIMIT = 10.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--instances", type=int, default=20, help="instances per robot count and rule set")
    args = parser.parse_args()
    print(machine(), flush=True)
    rows = []
    print("\n| robots | rules | proven optimal within 10 s | median s | worst s "
          "| median optimum / lower bound |")
    print("|---|---|---|---|---|---|")
    for count in (2, 4, 6, 8):
        for rotations in (True, False):
            times, ratios, solved = [], [], 0
            for k in range(args.instances):
                rng = random.Random(1000 * count + k)
                density = (0.0, 0.1, 0.2, 0.3)[k % 4]
                text = "\n".join("".join("#" if rng.random() < density else "." for _ in range(16))
                                 for _ in range(16))
                graph = Graph.from_free([[ch != "#" for ch in row] for row in text.splitlines()])
                robots = random_robots(graph, count, k)
                instance = Instance.build(graph, robots)
                result = solve(instance, optimal=True, time_limit=LIMIT, rotations=rotations)
                good = result.solved and result.optimal
                if good:
                    doc = result.to_dict()
                    pairs = [(s, g) for _, s, g in robots]
                    assert check(free_cells(text), pairs, doc, rotations=rotations) == [], (count, k)
                    fast = solve(instance, time_limit=0.5, rotations=rotations, seed=k)
                    assert fast.sum_of_costs >= result.sum_of_costs, (count, k)
                    solved += 1
                    times.append(result.seconds)
                    ratios.append(result.sum_of_costs / max(result.lower_bound, 1))
                rows.append([count, rotations, k, density, good, result.seconds,
                             result.sum_of_costs])
            rules = "standard" if rotations else "no rotations"
            print(f"| {count} | {rules} | {solved}/{args.instances} | {median(times):.3f} | "
                  f"{max(times):.3f} | {median(ratios):.3f} |", flush=True)
    header = ["robots", "rotations", "instance", "density", "optimal", "seconds", "soc"]
    write_csv("fleet_optimal.csv", header, rows)


if __name__ == "__main__":
    main()
