"""The drive's accuracy over seeds: PID against open loop on a 10-move course with five turns.

Run: python bench/bench_drive.py [--seeds 20]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import machine, write_csv

from gridcourier.grid import Direction
from gridcourier.runtime.sim_drive import drive_simulated

ROUTE = [2, 2, 3, 3, 2, 2, 1, 2, 3, 3]


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", type=int, default=20)
    args = parser.parse_args()
    rows = []
    t0 = time.perf_counter()
    for seed in range(args.seeds):
        for use_pid in (True, False):
            r = drive_simulated(ROUTE, (2, 0), Direction.RIGHT, seed=seed, use_pid=use_pid)
            rows.append([seed, use_pid, r.arrived, r.final_error_cells, r.max_cell_error_cells,
                         r.heading_error_deg, r.seconds])
    wall = time.perf_counter() - t0
    write_csv("drive.csv", ["seed", "pid", "arrived", "final_error_cells", "max_cell_error_cells",
                            "heading_error_deg", "sim_seconds"], rows)
    print(f"# Drive accuracy, {args.seeds} seeds, +-10% motor imbalance, {machine()}")
    print("| controller | arrived | within 0.2 of every cell | final <= 0.1 cell and <= 5 deg | "
          "mean final error | worst final | worst heading |")
    print("|---|---|---|---|---|---|---|")
    means = {}
    for use_pid in (True, False):
        sel = [r for r in rows if r[1] is use_pid]
        within = sum(r[4] <= 0.2 for r in sel)
        landed = sum(r[3] <= 0.1 and r[5] <= 5.0 for r in sel)
        means[use_pid] = statistics.mean(r[3] for r in sel)
        print(f"| {'PID' if use_pid else 'open loop'} | {sum(r[2] for r in sel)}/{len(sel)} | "
              f"{within}/{len(sel)} | {landed}/{len(sel)} | {means[use_pid]:.3f} | "
              f"{max(r[3] for r in sel):.3f} | {max(r[5] for r in sel):.1f} |")
    print(f"\nopen loop ends {means[False] / means[True]:.1f}x further off on average; "
          f"{2 * args.seeds} simulated drives took {wall:.1f}s of wall time")
    return 0


if __name__ == "__main__":
    sys.exit(main())
