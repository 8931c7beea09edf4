"""Floor plans at building scale (issue 15): import, planning between rooms, and the console.

For each seed, a 60 m x 40 m office (bench/floorplans.py) at 0.05 m a pixel (1200x800) is written
as map_server writes maps (YAML + PGM) and imported at 0.1 m cells (600x400) for a robot of radius
0.18 m with a 0.05 m margin. In the same run:

- import: the whole ``course import`` (read, inflate, reduce, places, ends), against reading the
  course it wrote back from its JSON file (what opening the course costs) as the baseline;
- planning: Q-learning between two rooms picked by the seed, against BFS (pure Python) on the same
  course and ends; every path must be optimal;
- the console: keypress-to-repaint while scrolling the 600x400 course (page down, page up, row end,
  row start, and cursor moves), against the same keys on a 10x10 course.

Targets: import under 1 s; Q / BFS at most 50x (issue 14's); keypress-to-repaint median under 30 ms.

Run: python bench/bench_floorplan.py [--seeds 5] [--presses 120]
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
from bench_console import keypress_to_repaint  # noqa: E402
from common import machine, write_csv  # noqa: E402
from common import percentile as pct  # noqa: E402
from floorplans import building, write_ros_map  # noqa: E402

from gridcourier.rl import qlearning  # noqa: E402
from gridcourier.rl.bfs import shortest_length  # noqa: E402
from gridcourier.rl.course import load_course, save_course  # noqa: E402
from gridcourier.rl.floorplan import import_map  # noqa: E402

ORIGIN = (-5.0, -3.0, 0.0)
#: Scrolling keys from the middle of the 600x400 course: down 8 pages, to the row's end, up 8 pages,
#: to its start (each press moves the cursor, most scroll the view).
SCROLL_KEYS = ["pagedown"] * 8 + ["end", "h", "j"] + ["pageup"] * 8 + ["home", "l", "k"]
#: The same kinds of keys on the 10x10 baseline, each of which moves its cursor there too.
SMALL_KEYS = ["pagedown", "pageup", "end", "h", "home", "l", "j", "k"]


def one(seed: int, folder: Path) -> dict[str, float | int | bool | str]:
    img, rooms = building(60.0, 40.0, 0.05, seed)
    yaml = write_ros_map(folder, f"office{seed}", img, 0.05, ORIGIN)
    places = {name: {"x": x + ORIGIN[0], "y": y + ORIGIN[1]} for name, (x, y) in rooms.items()}
    begun = time.perf_counter()
    report = import_map(yaml, cell_m=0.1, robot_radius_m=0.18, margin_m=0.05, places=places,
                        course_dir=folder)
    import_s = time.perf_counter() - begun
    course = report.course
    out = folder / f"office{seed}.json"
    save_course(out, course)
    begun = time.perf_counter()
    load_course(out)
    load_s = time.perf_counter() - begun
    rng = np.random.default_rng(seed)
    reachable = []
    names = [n for n, _ in course.places]
    while len(reachable) < 2:  # two rooms the robot can get between (a door may be too narrow)
        a, b = (str(v) for v in rng.choice(names, size=2, replace=False))
        leg = course.with_changes(source=course.place_map()[a], destination=course.place_map()[b])
        if shortest_length(leg) is not None:
            reachable = [a, b]
    begun = time.perf_counter()
    bfs = shortest_length(leg)
    bfs_s = time.perf_counter() - begun
    result, _ = qlearning.train(leg, qlearning.QConfig(seed=seed))
    return {"seed": seed, "rows": course.rows, "cols": course.cols, "blocked": len(course.obstacles),
            "import_s": import_s, "load_s": load_s, "from": reachable[0], "to": reachable[1],
            "moves": result.path_length or -1, "bfs_moves": bfs or -1, "optimal": result.path_length == bfs,
            "q_s": result.seconds, "bfs_s": bfs_s, "course": str(out)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--presses", type=int, default=120)
    args = parser.parse_args()
    print(f"machine: {machine()}")
    with tempfile.TemporaryDirectory() as tmp:
        runs = [one(seed, Path(tmp)) for seed in range(1, args.seeds + 1)]
        print("\nseed  cells     blocked  import   load (base)  ratio   route                      moves  "
              "optimal  Q s    BFS s   Q/BFS")
        for r in runs:
            print(f"{r['seed']:>4}  {r['rows']}x{r['cols']}  {r['blocked']:>7}  {r['import_s']:6.3f}s "
                  f"{r['load_s']:6.3f}s     {float(r['import_s']) / float(r['load_s']):5.2f}x  "
                  f"{r['from']:>10} -> {r['to']:<10}  {r['moves']:>5}  {r['optimal']!s:>7}  "
                  f"{r['q_s']:5.2f}  {r['bfs_s']:6.3f}  {float(r['q_s']) / float(r['bfs_s']):5.1f}x")
        imports = [float(r["import_s"]) for r in runs]
        ratios = [float(r["q_s"]) / float(r["bfs_s"]) for r in runs]
        print(f"\nimport median {statistics.median(imports):.3f} s (max {max(imports):.3f}); "
              f"target < 1 s: {'met' if max(imports) < 1 else 'NOT met'}")
        print(f"Q / BFS median {statistics.median(ratios):.1f}x (max {max(ratios):.1f}); all optimal: "
              f"{all(r['optimal'] for r in runs)}; "
              f"target <= 50x: {'met' if max(ratios) <= 50 else 'NOT met'}")
        write_csv("floorplan.csv", list(runs[0]), [list(r.values()) for r in runs])
        big = load_course(str(runs[0]["course"]))
        small = asyncio.run(keypress_to_repaint(10, args.presses, keys=SMALL_KEYS))
        large = asyncio.run(keypress_to_repaint(0, args.presses, course=big, keys=SCROLL_KEYS))
    print(f"\nkeypress to repaint, scrolling (ms; presses timed {len(small)} and {len(large)} of "
          f"{args.presses})  median    p90    p99")
    for name, values in (("10x10 (baseline)", small), (f"{big.rows}x{big.cols} floor plan", large)):
        p50, p90, p99 = statistics.median(values), pct(values, 0.9), pct(values, 0.99)
        print(f"  {name:<32} {p50:7.2f} {p90:6.2f} {p99:6.2f}")
    verdict = "met" if statistics.median(large) < 30 else "NOT met"
    ratio = statistics.median(large) / statistics.median(small)
    print(f"  ratio {ratio:.2f}; target median < 30 ms: {verdict}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
