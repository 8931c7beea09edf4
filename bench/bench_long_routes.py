"""Staying on the grid over long routes: encoders alone, with a gyro, with a gyro and line sensors.

Routes of 100-420 moves (mazes and spirals as BFS solves them, serpentines, a staircase with a turn
every cell), 20 seeds each, on the simulator's default floor (:data:`runtime.hardware.sim_sensors.FLOORS`:
3% systematic and 2% random turn slip, 0.5% rolling error, the gyro and line sensors of
:mod:`runtime.hardware.sim_sensors`). Every run gets the same route, seed, floor and drive calibration; only
the sensors differ. Errors are the simulator's truth against the plan:

- final: distance of the robot's centre from the destination cell's centre, and heading error;
- on the way: the worst, over the plan's cells, of the closest the robot came to that cell's centre.

Run: python bench/bench_long_routes.py [--seeds 20] [--jobs 2] [--plot]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import OUT, machine, write_csv

from gridcourier.decoder import decode_steps
from gridcourier.grid import Cell, Direction, cells_to_directions
from gridcourier.runtime.config import SensorConfig
from gridcourier.runtime.hardware.sim_drive import drive_simulated
from rl.bfs import shortest_path
from rl.generate import maze_course, spiral_course

SETS = ("none", "gyro", "gyro,lines")
#: Route prefixes the encoders alone are measured on too: how long a route they can drive.
PREFIXES = (3, 5, 8, 12, 20, 30, 50)


def _serpentine(run: int, rows: int) -> list[int]:
    """Rows of ``run`` cells, one cell down between them, alternately right and left."""
    out: list[int] = []
    for r in range(rows):
        out += [2 if r % 2 == 0 else 0] * run
        if r < rows - 1:
            out.append(3)
    return out


def _solved(course_path: list[Cell]) -> list[int]:
    return [int(d) for d in cells_to_directions(course_path)]


def routes() -> dict[str, tuple[list[int], Cell]]:
    """The benchmark's routes: name to (directions, start)."""
    out: dict[str, tuple[list[int], Cell]] = {}
    for name, course in (("maze 21x21", maze_course(21, 0)), ("maze 31x31", maze_course(31, 1)),
                         ("spiral 21x21", spiral_course(21))):
        path = shortest_path(course)
        if path is None:
            raise SystemExit(f"{name} has no path")
        out[name] = (_solved(path), course.source)
    out["staircase"] = ([2, 3] * 50, (0, 0))
    out["serpentine 239"] = (_serpentine(20, 12)[:239], (0, 0))
    out["serpentine 419"] = (_serpentine(30, 14)[:419], (0, 0))
    return out


def _one(job: tuple[str, list[int], Cell, str, int]) -> list[object]:
    name, directions, start, sensors, seed = job
    heading = Direction(directions[0])
    r = drive_simulated(directions, start, heading, seed=seed, sensors=SensorConfig.of(sensors))
    turns = sum(1 for s in decode_steps(directions, heading) if s.move.value != "FORWARD")
    return [name, len(directions), turns, sensors, seed, r.arrived, round(r.final_error_cells, 4),
            round(r.max_cell_error_cells, 4), round(r.heading_error_deg, 3),
            round(r.estimate_heading_error_deg, 3), r.lost or ""]


def _fit(rows: list[list[object]]) -> tuple[float, float]:
    """Least squares ``error = a * turns + b * moves`` through the origin (encoders alone)."""
    sxx = sxy = syy = sx = sy = 0.0
    for row in rows:
        t, m, e = float(row[2]), float(row[1]), float(row[6])  # type: ignore[arg-type]
        sxx += t * t
        sxy += t * m
        syy += m * m
        sx += t * e
        sy += m * e
    det = sxx * syy - sxy * sxy
    return (sx * syy - sy * sxy) / det, (sy * sxx - sx * sxy) / det


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--plot", action="store_true", help="draw bench/out/long_routes.png (matplotlib)")
    args = parser.parse_args()
    jobs = [(name, d, start, sensors, seed) for name, (d, start) in routes().items()
            for sensors in SETS for seed in range(args.seeds)]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.jobs) as pool:
        rows = list(pool.map(_one, jobs, chunksize=4))
    wall = time.perf_counter() - t0
    header = ["route", "moves", "turns", "sensors", "seed", "arrived", "final_error_cells",
              "max_cell_error_cells", "heading_error_deg", "estimate_heading_error_deg", "lost"]
    write_csv("long_routes.csv", header, rows)
    print(f"# Long routes, {args.seeds} seeds each, default floor; {machine()}; {wall:.0f} s wall\n")
    print("| route | moves | turns | sensors | within 0.1 cell and 3 deg | within 0.2 of every cell | "
          "final error median / worst (cells) | heading error worst (deg) | lost |")
    print("|---|---|---|---|---|---|---|---|---|")
    totals = {s: [0, 0, 0] for s in SETS}
    for name in routes():
        for sensors in SETS:
            sel = [r for r in rows if r[0] == name and r[3] == sensors]
            landed = sum(1 for r in sel if r[6] <= 0.1 and r[8] <= 3.0 and not r[10])  # type: ignore[operator]
            passed = sum(1 for r in sel if r[7] <= 0.2 and not r[10])  # type: ignore[operator]
            both = sum(1 for r in sel if r[6] <= 0.1 and r[8] <= 3.0 and r[7] <= 0.2 and not r[10])  # type: ignore[operator]
            finals = [float(r[6]) for r in sel]  # type: ignore[arg-type]
            totals[sensors][0] += both
            totals[sensors][1] += len(sel)
            totals[sensors][2] += sum(1 for r in sel if r[10])
            print(f"| {name} | {sel[0][1]} | {sel[0][2]} | {sensors} | {landed}/{len(sel)} | "
                  f"{passed}/{len(sel)} | "
                  f"{statistics.median(finals):.3f} / {max(finals):.3f} | "
                  f"{max(float(r[8]) for r in sel):.2f} | {sum(1 for r in sel if r[10])} |")  # type: ignore[arg-type]
    print()
    for sensors, (ok, n, lost) in totals.items():
        print(f"- {sensors}: {ok}/{n} runs ({100 * ok / n:.1f}%) end within 0.1 cell and 3 deg and pass "
              f"within 0.2 cell of every cell centre; {lost} lost")
    gyro_long = [r for r in rows if r[3] == "gyro" and int(r[1]) >= 400]  # type: ignore[call-overload]
    if gyro_long:
        worst = max(float(r[8]) for r in gyro_long)  # type: ignore[arg-type]
        print(f"- gyro, routes of 400+ moves: true heading error worst {worst:.2f} deg, "
              f"estimate's heading error worst {max(float(r[9]) for r in gyro_long):.2f} deg")  # type: ignore[arg-type]
    enc = [r for r in rows if r[3] == "none"]
    short_jobs = [(f"{name} first {n}", d[:n], start, "none", seed) for name, (d, start) in routes().items()
                  for n in PREFIXES for seed in range(args.seeds)]
    with ProcessPoolExecutor(args.jobs) as pool:
        short = list(pool.map(_one, short_jobs, chunksize=8))
    write_csv("long_routes_encoders.csv", header, short + enc)
    a, b = _fit(short + enc)
    print(f"- encoders alone: final error ~ {a:.4f} cell per turn + {b:.4f} cell per move "
          f"(least squares through the origin, {len(short) + len(enc)} runs)\n")
    print("| encoders alone, route length (moves) | runs | turns, median | "
          "final error median / worst (cells) "
          "| within 0.1 cell | within 0.25 cell |")
    print("|---|---|---|---|---|---|")
    for n in PREFIXES:
        sel = [r for r in short if r[1] == n]
        if not sel:
            continue
        finals = [float(r[6]) for r in sel]  # type: ignore[arg-type]
        print(f"| {n} | {len(sel)} | {statistics.median(int(r[2]) for r in sel):.0f} | "  # type: ignore[call-overload]
              f"{statistics.median(finals):.3f} / {max(finals):.3f} | "
              f"{100 * sum(f <= 0.1 for f in finals) / len(finals):.0f}% | "
              f"{100 * sum(f <= 0.25 for f in finals) / len(finals):.0f}% |")
    if args.plot:
        _plot(short + enc, a, b)
    return 0


def _plot(rows: list[list[object]], a: float, b: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, column, label in ((axes[0], 1, "moves in the route"), (axes[1], 2, "turns in the route")):
        for name in sorted({str(r[0]).split(" first ")[0] for r in rows}):
            sel = [r for r in rows if str(r[0]).split(" first ")[0] == name]
            ax.scatter([float(r[column]) for r in sel], [float(r[6]) for r in sel], s=8, label=name)  # type: ignore[arg-type]
        ax.axhline(0.1, color="grey", linestyle="--", linewidth=1)
        if column == 1:
            ax.set_xscale("log")
        else:
            ax.set_xscale("symlog", linthresh=1)
            ax.set_xlim(left=0)
        ax.set_yscale("log")
        ax.set_xlabel(label)
    axes[0].set_ylabel("final error, cells")
    axes[0].legend(fontsize=7)
    fig.suptitle(f"Encoders alone on the default floor: ~{a:.3f} cell per turn + {b:.4f} per move")
    OUT.mkdir(exist_ok=True)
    fig.savefig(OUT / "long_routes.png", dpi=120, bbox_inches="tight")
    print(f"- plot: {OUT / 'long_routes.png'}")


if __name__ == "__main__":
    sys.exit(main())
