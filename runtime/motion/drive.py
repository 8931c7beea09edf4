"""Drive one plan: the executor hands decoded moves to the encoder-PID task, both in one TaskGroup.

The executor knows only the hardware interface; driving on the simulator, with the report of how
close it came, is :mod:`gridcourier.runtime.hardware.sim_drive`.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from gridcourier.decoder import Move, decode_steps, heading_after
from gridcourier.grid import Cell, Direction, step
from gridcourier.runtime.config import DriveConfig, SensorConfig
from gridcourier.runtime.hardware.hardware import Clock, Hardware
from gridcourier.runtime.motion.control import DriveController
from gridcourier.runtime.motion.odometry import Pose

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
                on_move: OnMove | None = None, sensors: SensorConfig | None = None
                ) -> tuple[Cell, Direction, DriveController]:
    """Drive ``directions`` with a fresh controller; motors are stopped however it ends."""
    controller = DriveController(hardware, clock, config, use_pid=use_pid, start=Pose.at(start, heading),
                                 sensors=sensors)
    return await drive_with(controller, directions, start, heading, on_move)


async def drive_with(controller: DriveController, directions: Sequence[int], start: Cell,
                     heading: Direction, on_move: OnMove | None = None
                     ) -> tuple[Cell, Direction, DriveController]:
    """Drive ``directions`` with ``controller``'s loop running beside; motors stopped however it ends."""
    hardware = controller.hw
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
