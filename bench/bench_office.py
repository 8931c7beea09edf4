"""The office robot on floor plans it has never seen: speed, arrival, clearance, obstacles, localiser CPU.

Each floor plan is generated (:mod:`floorplans`, a new seed per run: corridor, rooms, doors, desks),
imported at 0.1 m cells with the robot's radius and a margin, and a route found between two random
free cells 200-500 moves apart: with ``--clearance`` (0.5 m, course import's default) the cheapest
one, which keeps its distance from walls where there is room (:mod:`rl.clearance`); with 0 the
shortest (breadth-first). The simulated robot drives it with
encoders, gyro and three range sensors, no line sensors, on the default floor (slip), among the
plan's own pixels::

    speed       straight runs of 10-40 cells: one motion each, against the same robot stopping at
                every cell (the same profile, accelerations and stop rule: earlier releases' way)
    routes      final error, heading error, closest approach of the body to a wall (true pose)
    obstacles   a corridor; one person or object appears 0.3-2 m ahead of the body at cruise speed;
                contacts and the gap it stopped at
    people      a hall; one person walks across the robot's way: contacts (and those while it stood)
    localiser   the time the range fixes take, per 50 Hz control period (2 cores here)

Run: ``python bench/bench_office.py [--routes N] [--trials N]``; figures go to bench/RESULTS.md.
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import median, percentile
from floorplans import building, write_ros_map

from gridcourier.grid import Course, Direction, cells_to_directions
from gridcourier.launch.drive import floor_plan_world
from gridcourier.places import MapFrame
from gridcourier.rl.bfs import distances_from
from gridcourier.rl.clearance import cheapest_path
from gridcourier.rl.floorplan import import_map
from gridcourier.runtime.config import DriveConfig, SensorConfig
from gridcourier.runtime.hardware.sim import sim_params_for
from gridcourier.runtime.hardware.sim_drive import drive_simulated
from gridcourier.runtime.hardware.sim_world import SimWorld
from gridcourier.runtime.motion import fusion

CELL_M = 0.1
ROBOT_RADIUS_M = 0.13
SENSORS = SensorConfig.of("gyro,range")
DRIVE = DriveConfig().for_cell(CELL_M)


def route(course: Course, rng: random.Random, least: int = 200,
          most: int = 500) -> list[tuple[int, int]] | None:
    """A shortest route of ``least``-``most`` moves between two random free cells, or None."""
    free = [(r, c) for r in range(course.rows) for c in range(course.cols) if course.is_free((r, c))]
    for _ in range(50):
        a = rng.choice(free)
        dist = distances_from(course, a)
        far = [cell for cell, d in dist.items() if least <= d <= most]
        if not far:
            continue
        b = rng.choice(far)
        path = [b]
        while path[-1] != a:  # walk back down the distances
            r, c = path[-1]
            path.append(min(((r + dr, c + dc) for dr, dc in ((0, 1), (1, 0), (0, -1), (-1, 0))
                             if (r + dr, c + dc) in dist), key=lambda cell: dist[cell]))
        return path[::-1]
    return None


def office_routes(count: int, folder: Path, clearance_m: float = 0.5) -> list[dict[str, object]]:
    results = []
    seed = 0
    while len(results) < count:
        seed += 1
        img, _ = building(20.0, 15.0, 0.05, 1000 + seed)
        yaml = write_ros_map(folder / str(seed), "office", img, 0.05)
        course = import_map(yaml, cell_m=CELL_M, robot_radius_m=ROBOT_RADIUS_M + 0.02, margin_m=0.05,
                            clearance_m=clearance_m, course_dir=yaml.parent).course
        cells = route(course, random.Random(seed))
        if cells is None:
            continue
        course = course.with_changes(source=cells[0], destination=cells[-1])
        if clearance_m:  # the route that keeps its distance between the same two cells
            cells = cheapest_path(course) or cells
        path = folder / str(seed) / "course.json"
        path.write_text(json.dumps(course.to_dict()))
        world = floor_plan_world(course, str(path))
        directions = [int(d) for d in cells_to_directions(cells)]
        began = time.perf_counter()
        report = drive_simulated(directions, cells[0], Direction(directions[0]), seed=seed, config=DRIVE,
                                 sensors=SENSORS, params=sim_params_for(SENSORS, cell_m=CELL_M), world=world)
        results.append({"seed": seed, "moves": report.moves, "arrived": report.arrived,
                        "final_error_m": report.final_error_cells * CELL_M,
                        "heading_error_deg": report.heading_error_deg,
                        "min_clearance_m": report.min_clearance_m, "contacts": report.contacts,
                        "wall_s": time.perf_counter() - began, "sim_s": report.seconds})
        print(f"route {len(results)}: {results[-1]}", file=sys.stderr)
    return results


def corridor(length: int) -> Course:
    walls = {(0, c) for c in range(length)} | {(8, c) for c in range(length)}
    return Course(rows=9, cols=length, source=(4, 1), destination=(4, length - 5),
                  obstacles=frozenset(walls), frame=MapFrame(cell_m=CELL_M))


def straight_speeds(lengths: list[int]) -> tuple[list[float], list[float]]:
    smooth, stepwise = [], []
    for i, n in enumerate(lengths):
        course = corridor(n + 6)
        for out, flag in ((smooth, True), (stepwise, False)):
            report = drive_simulated([2] * n, course.source, Direction.RIGHT, seed=i, config=DRIVE,
                                     sensors=SENSORS, params=sim_params_for(SENSORS, cell_m=CELL_M),
                                     world=SimWorld.of_course(course), smooth=flag)
            out.append(report.mean_speed_m_s)
    return smooth, stepwise


def obstacle_trials(count: int) -> dict[str, object]:
    contacts = 0
    gaps: list[float] = []
    held = 0
    for seed in range(count):
        course = corridor(60)
        world = SimWorld.of_course(course)
        report = drive_simulated([2] * 54, course.source, Direction.RIGHT, seed=seed, config=DRIVE,
                                 sensors=SENSORS, params=sim_params_for(SENSORS, cell_m=CELL_M), world=world,
                                 obstacles=1)
        contacts += report.contacts
        held += report.blocked_events > 0
        # how close the body came to each (the report's clearance counts the walls too)
        gaps.extend(mover.closest_m for mover in world.movers)
    return {"trials": count, "contacts": contacts, "held_up": held,
            "least_gap_m": min(gaps) if gaps else None, "median_gap_m": median(gaps) if gaps else None}


def people_trials(count: int) -> dict[str, object]:
    """A 4 m wide hall, 11 m of it driven; one person walks across the robot's way 0.3-2 m ahead
    of it, from 1-2 m to one side, at 0.8-1.4 m/s: contacts, and how many came while it stood."""
    rows, cols = 40, 120
    walls = frozenset({(0, c) for c in range(cols)} | {(rows - 1, c) for c in range(cols)})
    hall = Course(rows=rows, cols=cols, source=(20, 1), destination=(20, 115), obstacles=walls,
                  frame=MapFrame(cell_m=CELL_M))
    contacts = standing = crossed = held = 0
    for seed in range(count):
        report = drive_simulated([2] * 110, hall.source, Direction.RIGHT, seed=seed, config=DRIVE,
                                 sensors=SENSORS, params=sim_params_for(SENSORS, cell_m=CELL_M),
                                 world=SimWorld.of_course(hall), people=1)
        contacts += report.contacts
        standing += report.contacts_standing
        crossed += report.people
        held += report.blocked_events > 0
    return {"people_trials": count, "crossed": crossed, "contacts": contacts,
            "contacts_while_standing": standing, "held_up": held}


def localiser_cpu(periods: int = 3000) -> float:
    """Microseconds of range fixes per 50 Hz control period, driving a room-sized loop."""
    spent = [0.0]
    calls = [0]
    original = fusion.Estimator.range_fix

    def timed(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        t = time.perf_counter()
        try:
            return original(self, *args, **kwargs)
        finally:
            spent[0] += time.perf_counter() - t
            calls[0] += 1

    fusion.Estimator.range_fix = timed  # type: ignore[method-assign]
    try:
        course = corridor(80)
        report = drive_simulated([2] * 70, course.source, Direction.RIGHT, seed=1, config=DRIVE,
                                 sensors=SENSORS, params=sim_params_for(SENSORS, cell_m=CELL_M),
                                 world=SimWorld.of_course(course))
    finally:
        fusion.Estimator.range_fix = original  # type: ignore[method-assign]
    return spent[0] / (report.seconds * DRIVE.loop_hz) * 1e6


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--routes", type=int, default=100)
    ap.add_argument("--trials", type=int, default=1000)
    ap.add_argument("--people", type=int, default=200, help="trials with a person walking across")
    ap.add_argument("--clearance", type=float, default=0.5, help="the courses' clearance, metres (as "
                    "course import's default; 0: the shortest routes)")
    args = ap.parse_args()
    smooth, stepwise = straight_speeds([10, 15, 20, 25, 30, 40])
    print(json.dumps({"straight_smooth_m_s": median(smooth), "straight_stepwise_m_s": median(stepwise),
                      "ratio": median(smooth) / median(stepwise), "vs_5_5_cm_s": median(smooth) / 0.055}))
    cpu_us = localiser_cpu()
    print(json.dumps({"localiser_us_per_period": round(cpu_us, 1),
                      "share_of_core": round(cpu_us / 20_000, 4)}))
    trials = obstacle_trials(args.trials)
    print(json.dumps(trials))
    print(json.dumps(people_trials(args.people)))
    with tempfile.TemporaryDirectory() as tmp:
        runs = office_routes(args.routes, Path(tmp), args.clearance)
    good = [r for r in runs if r["arrived"] and r["final_error_m"] <= 0.05  # type: ignore[operator]
            and r["heading_error_deg"] <= 3.0 and r["contacts"] == 0  # type: ignore[operator]
            and r["min_clearance_m"] >= ROBOT_RADIUS_M / 2]  # type: ignore[operator]
    def column(name: str) -> list[float]:
        return [float(r[name]) for r in runs]  # type: ignore[arg-type]

    finals = column("final_error_m")
    print(json.dumps({"routes": len(runs), "clearance_m": args.clearance, "within_targets": len(good),
                      "final_error_m_median": median(finals), "final_error_m_p95": percentile(finals, 0.95),
                      "heading_error_deg_max": max(column("heading_error_deg")),
                      "min_clearance_m": min(column("min_clearance_m")),
                      "moves_median": median(column("moves")), "wall_s_median": median(column("wall_s"))}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
