"""Drive a plan on the simulated robot in simulated time, and measure how close it came."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Sequence
from dataclasses import dataclass

from gridcourier.decoder import decode_steps
from gridcourier.grid import Cell, Direction, step
from gridcourier.runtime.clock import SimulatedClock
from gridcourier.runtime.config import DriveConfig
from gridcourier.runtime.drive import drive
from gridcourier.runtime.odometry import HEADING_RAD
from gridcourier.runtime.sim import SimParams, SimRobot


@dataclass(frozen=True)
class SimDriveReport:
    """How a simulated drive really went (from the simulator's true pose)."""

    arrived: bool
    final_error_cells: float
    max_cell_error_cells: float
    heading_error_deg: float
    seconds: float
    moves: int

    def to_dict(self) -> dict[str, object]:
        """For ``--json``."""
        return {"arrived": self.arrived, "final_error_cells": round(self.final_error_cells, 4),
                "max_cell_error_cells": round(self.max_cell_error_cells, 4),
                "heading_error_deg": round(self.heading_error_deg, 3),
                "seconds": round(self.seconds, 3), "moves": self.moves}


def _angle_error_deg(actual: float, wanted: float) -> float:
    d = (actual - wanted + math.pi) % (2 * math.pi) - math.pi
    return abs(math.degrees(d))


def measure(sim: SimRobot, cells: Sequence[Cell], final_heading: Direction, seconds: float,
            moves: int) -> SimDriveReport:
    """Compare the simulator's true trajectory with the plan's cells."""
    trail = [*sim.pose.trail, (sim.pose.x, sim.pose.y)]
    worst = 0.0
    for r, c in cells:
        cx, cy = c + 0.5, r + 0.5
        worst = max(worst, min(math.hypot(x - cx, y - cy) for x, y in trail))
    end_r, end_c = cells[-1]
    final = math.hypot(sim.pose.x - (end_c + 0.5), sim.pose.y - (end_r + 0.5))
    heading_err = _angle_error_deg(sim.pose.heading_rad, HEADING_RAD[final_heading])
    return SimDriveReport(arrived=final < 0.5, final_error_cells=final, max_cell_error_cells=worst,
                          heading_error_deg=heading_err, seconds=seconds, moves=moves)


def drive_simulated(directions: Sequence[int], start: Cell, heading: Direction, *, seed: int = 0,
                    use_pid: bool = True, config: DriveConfig | None = None,
                    params: SimParams | None = None) -> SimDriveReport:
    """Drive ``directions`` on a simulated robot in simulated time (no wall-clock waits)."""

    async def go() -> SimDriveReport:
        clock = SimulatedClock()
        sim = SimRobot(clock, cell=start, heading=heading, params=params, seed=seed)
        cfg = config or DriveConfig()
        cells = [start]
        for d in directions:
            cells.append(step(cells[-1], d))
        _, facing, _ = await drive(sim, clock, cfg, directions, start, heading, use_pid=use_pid)
        moves = len(decode_steps(directions, heading))
        return measure(sim, cells, facing, clock.now(), moves)

    return asyncio.run(go())
