"""The fleet planner on the MovingAI benchmark: success within 10 s and sum of costs / lower bound.

Maps (bench/mapf/, MovingAI's, as lacam3 ships them): random-32-32-10, random-32-32-20,
room-32-32-4, maze-32-32-2, warehouse-10-20-10-2-1. Scenarios: MovingAI's random-32-32-10-random-1
(the one public scenario file at hand) and, for the rest, scenarios drawn the way MovingAI's random
ones are (``gridcourier fleet scen``: starts and goals uniform over the largest connected region,
seeds 1001-1025); the first N robots of each, N from 50 to the most MovingAI's scenario files for
that map hold.

In the same run, on the same instances and the same 10 s: ours (``gridcourier.fleet.solve``: the
first solution, and the sum of costs after the time limit), with the standard rules and with
``--no-rotations``; prioritized planning with space-time A* (``bench/baseline_mapf.py``); pymapf's
LaCAM and its LNS (in processes of their own, ended 5 s past the limit when they overrun it).
Every solution is checked by ``tests/mapf_check.py``, which shares no code with the planner.

Run: python bench/bench_fleet.py [--scens 5] [--workers 2] [--quality-at 100] [--quick]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from collections import defaultdict
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))
sys.path.insert(0, str(HERE))

from baseline_mapf import prioritized  # noqa: E402
from common import machine, median, write_csv  # noqa: E402
from mapf_check import bfs_length, check, free_cells  # noqa: E402

from gridcourier.fleet import lns  # noqa: E402
from gridcourier.fleet.instance import Instance, random_robots, read_map, read_scen, scen_text  # noqa: E402
from gridcourier.fleet.lns import compiled  # noqa: E402
from gridcourier.fleet.solve import solve  # noqa: E402

MAPS = HERE / "mapf"
SCENS = HERE / "out" / "mapf-scen"
LIMIT = 10.0

#: map -> robot counts (the last: the most MovingAI's scenarios for it hold, warehouse capped at 500)
COUNTS = {
    "random-32-32-10": [50, 100, 200, 300, 400, 461],
    "random-32-32-20": [50, 100, 200, 300, 409],
    "room-32-32-4": [50, 100, 150, 200, 300, 341],
    "maze-32-32-2": [50, 100, 150, 200, 333],
    "warehouse-10-20-10-2-1": [50, 100, 200, 300, 500],
}


def scenario(name: str, k: int) -> Path:
    """The k-th scenario of a map (1-based): MovingAI's own where we have it, else one drawn."""
    public = MAPS / f"{name}-random-{k}.scen"
    if public.exists():
        return public
    SCENS.mkdir(parents=True, exist_ok=True)
    path = SCENS / f"{name}-drawn-{k}.scen"
    if not path.exists():
        graph = read_map(MAPS / f"{name}.map")
        robots = random_robots(graph, max(COUNTS[name]), 1000 + k)
        path.write_text(scen_text(graph, robots, f"{name}.map"))
    return path


def robots_of(scen: Path, n: int) -> list[tuple[tuple[int, int], tuple[int, int]]]:
    rows = [line.split("\t") for line in scen.read_text().splitlines()[1:n + 1]]
    return [((int(f[5]), int(f[4])), (int(f[7]), int(f[6]))) for f in rows]


def costs_doc(free: set, robots: list, paths: list) -> dict[str, Any]:
    """The validator's document for paths from another planner (costs counted to the last arrival)."""
    costs = []
    for path, (_, goal) in zip(paths, robots, strict=True):
        end = len(path) - 1
        while end > 0 and tuple(path[end - 1]) == goal:
            end -= 1
        costs.append(end)
    bound = sum(bfs_length(free, s, g) or 0 for s, g in robots)
    return {"paths": paths, "sum_of_costs": sum(costs), "makespan": max(costs), "lower_bound": bound}


def run_job(job: dict[str, Any]) -> dict[str, Any]:
    name, k, n, kind = job["map"], job["scen"], job["n"], job["kind"]
    map_path = MAPS / f"{name}.map"
    scen = scenario(name, k)
    free = free_cells(map_path.read_text())
    robots = robots_of(scen, n)
    out: dict[str, Any] = {**job, "solved": False, "seconds": None, "ratio": None, "valid": None,
                           "iterations": None}
    if kind.startswith("ours"):
        rotations = not kind.endswith("norot")
        graph = read_map(map_path)
        instance = Instance.build(graph, read_scen(scen, graph, n))
        saved = lns._compiled
        if kind.endswith("python"):  # the same planner with its search in Python (as without numba)
            lns._compiled = False
        try:
            result = solve(instance, time_limit=LIMIT, rotations=rotations, refine=job["refine"], seed=k)
        finally:
            lns._compiled = saved
        doc = result.to_dict()
        out["iterations"] = result.first.get("lns_iterations")
        out["seconds"] = result.first.get("first_seconds", result.seconds)
        if result.solved:
            problems = check(free, robots, doc, rotations=rotations)
            ratio = doc["sum_of_costs"] / doc["lower_bound"]
            out.update(solved=not problems, valid=not problems, ratio=ratio)
        return out
    if kind == "pp":
        began = time.perf_counter()
        paths = prioritized(free, robots, LIMIT, seed=k)
        out["seconds"] = time.perf_counter() - began
    else:
        solver = kind.split("-")[1]
        try:
            command = [sys.executable, str(HERE / "pymapf_run.py"), str(map_path), str(scen), str(n), solver,
                       str(LIMIT)]
            run = subprocess.run(command, capture_output=True, text=True, timeout=LIMIT + 5)
            answer = json.loads(run.stdout) if run.returncode == 0 else {"paths": None, "seconds": None}
        except subprocess.TimeoutExpired:
            answer = {"paths": None, "seconds": None, "overran": True}
        paths, out["seconds"] = answer["paths"], answer["seconds"]
        out["overran"] = answer.get("overran", False)
        if answer["seconds"] is not None and answer["seconds"] > LIMIT:
            paths = None
    if paths is not None:
        doc = costs_doc(free, robots, [[list(c) for c in p] for p in paths])
        problems = check(free, robots, doc)
        out.update(solved=not problems, valid=not problems, ratio=doc["sum_of_costs"] / doc["lower_bound"])
    return out


def warm() -> None:
    """Loads the planner's compiled search, where numba is installed (what a long-running
    coordinator has done before its first plan)."""
    fast = compiled()
    if fast is not None:
        fast.warm()  # type: ignore[attr-defined]


def print_tables(results: list[dict[str, Any]], counts: dict[str, list[int]], quality_at: list[int]) -> None:
    """Two tables: success and time to the first solution at every N; quality where it was run."""
    table: dict[tuple[str, int, str], list[dict[str, Any]]] = defaultdict(list)
    for r in results:
        table[(r["map"], r["n"], r["kind"])].append(r)

    def cell(name: str, n: int, kind: str, what: str) -> str:
        rows = table.get((name, n, kind), [])
        good = [r for r in rows if r["solved"]]
        if not rows:
            return "-"
        if what == "solved":
            return f"{len(good)}/{len(rows)}"
        if not good:
            return "-"
        if what == "iterations":
            good = [r for r in good if r.get("iterations") not in (None, "")]
            return f"{median(float(r[what]) for r in good):.1f}" if good else "-"
        return f"{median(float(r[what]) for r in good):.{2 if what == 'seconds' else 3}f}"

    print("\n| map | N | ours solved | median s to the first | no rotations solved | median s | "
          "prioritized solved | median s | pymapf LaCAM solved | median s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, ns in counts.items():
        for n in ns:
            cells = [cell(name, n, k, w) for k in ("ours", "ours-norot", "pp", "pymapf-lacam")
                     for w in ("solved", "seconds")]
            print(f"| {name} | {n} | " + " | ".join(cells) + " |")
    print("\n| map | N | ours first | ours after 10 s | no rotations after 10 s | prioritized | "
          "pymapf LaCAM | pymapf LNS (solved) |")
    print("|---|---|---|---|---|---|---|---|")
    quality = [(name, n) for name, ns in counts.items() for n in ns if n in quality_at]
    for name, n in quality:
        kinds = ("ours", "ours-10s", "ours-10s-norot", "pp", "pymapf-lacam")
        cells = [cell(name, n, k, "ratio") for k in kinds]
        other = f"{cell(name, n, 'pymapf-lns', 'ratio')} ({cell(name, n, 'pymapf-lns', 'solved')})"
        print(f"| {name} | {n} | " + " | ".join(cells) + f" | {other} |")
    print("\n| map | N | compiled: after 10 s | groups replanned | search in Python: after 10 s | groups "
          "replanned | groups, compiled / Python |")
    print("|---|---|---|---|---|---|---|")
    for name, n in quality:
        fast, slow = (cell(name, n, k, "iterations") for k in ("ours-10s", "ours-10s-python"))
        ratio = f"{float(fast) / float(slow):.1f}x" if "-" not in (fast, slow) else "-"
        print(f"| {name} | {n} | {cell(name, n, 'ours-10s', 'ratio')} | {fast.split('.')[0]} | "
              f"{cell(name, n, 'ours-10s-python', 'ratio')} | {slow.split('.')[0]} | {ratio} |")


def from_csv() -> list[dict[str, Any]]:
    """The last run's results, read back from bench/out/fleet.csv."""
    import csv

    path = HERE / "out" / "fleet.csv"
    if not path.exists():
        return []
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    for r in rows:
        r["n"], r["scen"] = int(r["n"]), int(r["scen"])
        r["solved"] = r["solved"] == "True"
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scens", type=int, default=5)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--quality-at", type=int, nargs="*", default=[100])
    parser.add_argument("--quick", action="store_true", help="two scenarios, N up to 200, no pymapf")
    parser.add_argument("--tables", action="store_true", help="only print the last run's tables again")
    parser.add_argument("--quality-only", action="store_true",
                        help="only ours after 10 s at --quality-at (merged into the last run's results)")
    args = parser.parse_args()
    counts = {m: [n for n in ns if n <= 200] for m, ns in COUNTS.items()} if args.quick else COUNTS
    if args.tables:
        print_tables(from_csv(), counts, args.quality_at)
        return
    scens = range(1, (2 if args.quick else args.scens) + 1)
    jobs = []
    if args.quality_only:
        counts = {m: [n for n in ns if n in args.quality_at] for m, ns in counts.items()}
    for name, ns in counts.items():
        for n in ns:
            for k in scens:
                base = {"map": name, "n": n, "scen": k, "refine": False}
                if not args.quality_only:
                    jobs += [{**base, "kind": "ours"}, {**base, "kind": "ours-norot"}, {**base, "kind": "pp"}]
                if not args.quick and not args.quality_only:
                    jobs.append({**base, "kind": "pymapf-lacam"})
                if n in args.quality_at:
                    jobs += [{**base, "kind": "ours-10s", "refine": True},
                             {**base, "kind": "ours-10s-norot", "refine": True},
                             {**base, "kind": "ours-10s-python", "refine": True}]
                    if not args.quick and not args.quality_only:
                        jobs.append({**base, "kind": "pymapf-lns"})
    print(f"{machine()}; {len(jobs)} runs on {args.workers} workers", flush=True)
    began = time.perf_counter()
    results = []
    warm()  # the compiled search built (or found in numba's cache) before any run's clock starts
    with ProcessPoolExecutor(args.workers, initializer=warm) as pool:
        for r in pool.map(run_job, jobs):
            results.append(r)
            print(json.dumps({k: r[k] for k in ("map", "n", "scen", "kind", "solved", "seconds", "ratio")}),
                  file=sys.stderr, flush=True)
    print(f"{time.perf_counter() - began:.0f} s", flush=True)
    if args.quality_only:  # the new runs replace their kind's in the last run's results
        fresh = {(r["map"], r["n"], r["scen"], r["kind"]) for r in results}
        results += [r for r in from_csv() if (r["map"], r["n"], r["scen"], r["kind"]) not in fresh]
        counts = COUNTS
    write_csv("fleet.csv", ["map", "n", "scen", "kind", "solved", "seconds", "ratio", "valid", "iterations"],
              [[r["map"], r["n"], r["scen"], r["kind"], r["solved"], r["seconds"], r["ratio"], r["valid"],
                r.get("iterations")] for r in results])
    print_tables(results, counts, args.quality_at)
    invalid = [r for r in results if r["valid"] is False]
    print(f"\ninvalid solutions: {len(invalid)}", invalid[:5])


if __name__ == "__main__":
    main()
