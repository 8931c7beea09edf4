"""Drive one plan: the executor hands decoded moves to the encoder-PID task, both in one TaskGroup."""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from gridcourier.grid import Cell, Direction, step
from runtime.clock import SimulatedClock
from runtime.config import DriveConfig
from runtime.control import DriveController
from runtime.decoder import Move, decode_steps, heading_after
from runtime.hardware import Clock, Hardware
from runtime.odometry import HEADING_RAD, Pose
from runtime.sim import SimParams, SimRobot

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Progress:
    """Where the executor is after a move."""

    move_index: int
    """Index of the plan direction being executed."""
    move: Move
    cell: Cell
    """The cell the robot should now be on."""
    heading: Direction


OnMove = Callable[[Progress], None]


def unwrap_group(exc: BaseExceptionGroup[BaseException]) -> BaseException:
    """The first real failure inside a TaskGroup's exception group."""
    for inner in exc.exceptions:
        if isinstance(inner, BaseExceptionGroup):
            return unwrap_group(inner)
        if not isinstance(inner, asyncio.CancelledError):
            return inner
    return exc


async def execute_plan(controller: DriveController, directions: Sequence[int], start: Cell,
                       heading: Direction, on_move: OnMove | None = None,
                       interrupt: Callable[[], bool] | None = None,
                       on_begin: Callable[[Cell, Direction], None] | None = None
                       ) -> tuple[Cell, Direction, bool]:
    """Run each decoded move through ``controller``.

    Returns the final cell and heading, and whether every move ran: ``interrupt`` is asked
    before each move (at a cell boundary) and a True answer ends the plan there. ``on_begin``
    is told, as each move starts, the cell and heading it will end on (the next boundary).
    """
    cell, facing = start, heading
    for s in decode_steps(directions, heading):
        if interrupt is not None and interrupt():
            return cell, facing, False
        nxt_cell, nxt_facing = cell, facing
        if s.move is Move.FORWARD:
            nxt_cell = step(cell, facing)
        else:
            nxt_facing = heading_after(facing, s.move)
        if on_begin is not None:
            on_begin(nxt_cell, nxt_facing)
        await controller.execute(s.move, Pose.at(nxt_cell, nxt_facing))
        cell, facing = nxt_cell, nxt_facing
        log.info("move %d %s done: at %s facing %s", s.index, s.move.value, list(cell), facing.name)
        if on_move is not None:
            on_move(Progress(s.index, s.move, cell, facing))
    return cell, facing, True


async def drive(hardware: Hardware, clock: Clock, config: DriveConfig, directions: Sequence[int],
                start: Cell, heading: Direction, *, use_pid: bool = True,
                on_move: OnMove | None = None) -> tuple[Cell, Direction, DriveController]:
    """Drive ``directions`` with a fresh controller; motors are stopped however it ends."""
    controller = DriveController(hardware, clock, config, use_pid=use_pid, start=Pose.at(start, heading))
    try:
        async with asyncio.TaskGroup() as tg:
            loop_task = tg.create_task(controller.run(), name="encoder-pid")
            try:
                cell, facing, _ = await execute_plan(controller, directions, start, heading, on_move)
            finally:
                loop_task.cancel()
    except BaseExceptionGroup as group:
        raise unwrap_group(group) from None
    finally:
        hardware.stop()
    return cell, facing, controller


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
