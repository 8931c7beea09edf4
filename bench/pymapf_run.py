"""One pymapf run, in a process of its own so that a hard timeout can end it: prints one JSON
line, ``{"paths": [[[row, col], ...], ...] | null, "seconds": float}``.

Run: python bench/pymapf_run.py MAP SCEN N SOLVER TIME_LIMIT   (SOLVER: lacam, lns, pibt)
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import pymapf


def main() -> None:
    map_path, scen_path, count, solver, limit = sys.argv[1:6]
    lines = Path(map_path).read_text().splitlines()
    height = int(lines[1].split()[1])
    grid = [[0 if ch in ".G" else 1 for ch in row] for row in lines[4:4 + height]]
    rows = [line.split("\t") for line in Path(scen_path).read_text().splitlines()[1:] if line.strip()]
    agents = [pymapf.Agent(f"a{i}", (int(f[5]), int(f[4])), (int(f[7]), int(f[6])))
              for i, f in enumerate(rows[:int(count)])]
    problem = pymapf.MAPFProblem(pymapf.GridMap(grid), agents)
    make = {"lacam": lambda: pymapf.LaCAM(time_limit=float(limit)),
            "lns": lambda: pymapf.LargeNeighborhoodSearch(time_limit=float(limit), initial="lacam"),
            "pibt": lambda: pymapf.PIBT()}[solver]
    began = time.perf_counter()
    solution = make().solve(problem)
    seconds = time.perf_counter() - began
    paths = None
    if solution is not None and solution.paths:
        paths = [[list(c) for c in solution.paths[a.name]] for a in agents]
    print(json.dumps({"paths": paths, "seconds": seconds}))


if __name__ == "__main__":
    main()
