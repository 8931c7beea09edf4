"""The drive's accuracy over seeds on a 10-move course with five turns: PID against open loop, and
the encoders alone against the gyro and line sensors, on the calibrated and the default floor.

The calibrated floor is the one the robot was calibrated on (earlier releases' only floor: their
figures are the encoder rows on it); the default floor is at least as hard as a real one (3%
systematic and 2% random turn slip, 0.5% rolling error).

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
from gridcourier.runtime.config import SensorConfig
from gridcourier.runtime.hardware.sim import sim_params_for
from gridcourier.runtime.hardware.sim_drive import drive_simulated
from gridcourier.runtime.hardware.sim_sensors import FLOORS

ROUTE = [2, 2, 3, 3, 2, 2, 1, 2, 3, 3]
#: (label, floor, sensors, PID)
RUNS = (("PID, encoders", "calibrated", "none", True), ("open loop", "calibrated", "none", False),
        ("PID, encoders", "default", "none", True), ("PID, gyro", "default", "gyro", True),
        ("PID, gyro + lines", "default", "gyro,lines", True),
        ("PID, gyro + lines", "calibrated", "gyro,lines", True))


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", type=int, default=20)
    args = parser.parse_args()
    rows = []
    t0 = time.perf_counter()
    for label, floor, names, use_pid in RUNS:
        sensors = SensorConfig.of(names)
        for seed in range(args.seeds):
            r = drive_simulated(ROUTE, (2, 0), Direction.RIGHT, seed=seed, use_pid=use_pid, sensors=sensors,
                                params=sim_params_for(sensors, floor=FLOORS[floor]))
            rows.append([label, floor, seed, r.arrived, r.final_error_cells, r.max_cell_error_cells,
                         r.heading_error_deg, r.seconds])
    wall = time.perf_counter() - t0
    write_csv("drive.csv", ["controller", "floor", "seed", "arrived", "final_error_cells",
                            "max_cell_error_cells", "heading_error_deg", "sim_seconds"], rows)
    print(f"# Drive accuracy on the 10-move course, {args.seeds} seeds, +-10% motor imbalance, {machine()}")
    print("| controller | floor | arrived | within 0.2 of every cell | final <= 0.1 cell and <= 5 deg | "
          "final median | mean final error | worst final | worst heading |")
    print("|---|---|---|---|---|---|---|---|---|")
    for label, floor, _, _ in RUNS:
        sel = [r for r in rows if r[0] == label and r[1] == floor]
        within = sum(r[5] <= 0.2 for r in sel)
        landed = sum(r[4] <= 0.1 and r[6] <= 5.0 for r in sel)
        finals = [r[4] for r in sel]
        print(f"| {label} | {floor} | {sum(r[3] for r in sel)}/{len(sel)} | {within}/{len(sel)} | "
              f"{landed}/{len(sel)} | {statistics.median(finals):.3f} | {statistics.mean(finals):.3f} | "
              f"{max(finals):.3f} | {max(r[6] for r in sel):.1f} |")
    print(f"\n{len(rows)} simulated drives took {wall:.1f}s of wall time")
    return 0


if __name__ == "__main__":
    sys.exit(main())
