"""Drive one plan: the executor hands decoded moves to the encoder-PID task, both in one TaskGroup.

The executor knows only the hardware interface; driving on the simulator, with the report of how
close it came, is :mod:`gridcourier.runtime.hardware.sim_drive`.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from gridcourier.decoder import Move, Step, decode_steps, heading_after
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
                       on_begin: Callable[[Cell, Direction], None] | None = None, *, smooth: bool = True,
                       max_ahead: int | None = None,
                       give_way: Callable[[], bool] | None = None) -> tuple[Cell, Direction, bool]:
    """Run the decoded moves through ``controller``, each run of moves forward as one motion
    (``smooth=False``: each move a motion of its own, stopping at every cell; ``max_ahead``: at
    most this many moves begun and not yet done, see :meth:`DriveController.execute`).

    Returns the final cell and heading, and whether every move ran: ``interrupt`` is asked at
    each cell boundary (before a move, and as a motion passes a centre) and a True answer ends
    the plan at the first cell the robot can stop on. ``give_way`` is asked while something in the
    way holds a motion: True ends it on the cell centre the robot stands nearest, so that a plan
    replacing this one can go round what holds it. ``on_begin`` is told, as the robot commits
    to each move, the cell and heading it can stop on next (a motion forward commits to a cell
    once it needs that cell to brake in); ``on_move`` as each one ends (a centre passed counts).
    """
    cell, facing = start, heading
    steps = decode_steps(directions, heading)
    k = 0
    while k < len(steps):
        if interrupt is not None and interrupt():
            return cell, facing, False
        s = steps[k]
        if s.move is not Move.FORWARD:
            nxt_facing = heading_after(facing, s.move)
            if on_begin is not None:
                on_begin(cell, nxt_facing)
            await controller.execute(s.move, Pose.at(cell, nxt_facing))
            facing = nxt_facing
            log.info("move %d %s done: at %s facing %s", s.index, s.move.value, list(cell), facing.name)
            if on_move is not None:
                on_move(Progress(s.index, s.move, cell, facing))
            k += 1
            continue
        run = [s]
        while smooth and k + len(run) < len(steps) and steps[k + len(run)].move is Move.FORWARD:
            run.append(steps[k + len(run)])
        cells = [step(cell, facing)]
        for _ in run[1:]:
            cells.append(step(cells[-1], facing))
        if on_begin is not None:
            on_begin(cells[0], facing)

        def arrived(i: int, cells: list[Cell] = cells, run: list[Step] = run,
                    facing: Direction = facing) -> None:
            nonlocal cell
            cell = cells[i]
            log.info("move %d F done: at %s facing %s", run[i].index, list(cell), facing.name)
            if on_move is not None:
                on_move(Progress(run[i].index, Move.FORWARD, cell, facing))

        refused = False

        def commit(j: int, cells: list[Cell] = cells, facing: Direction = facing) -> bool:
            nonlocal refused
            if interrupt is not None and interrupt():
                refused = True
                return False
            if on_begin is not None:
                on_begin(cells[j], facing)
            return True

        poses = [Pose.at(c, facing) for c in cells]
        last = await controller.execute(Move.FORWARD, poses[-1], via=poses[:-1], on_pass=arrived,
                                        on_commit=commit, max_ahead=max_ahead,
                                        give_way=give_way)
        if last < 0:  # held up before the first centre, and gave way: it stands on the cell it left
            return cell, facing, False
        arrived(last)
        k += last + 1
        if refused and k < len(steps):  # (one stopped short for its horizon goes on with the next)
            return cell, facing, False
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
                     heading: Direction, on_move: OnMove | None = None, *, smooth: bool = True
                     ) -> tuple[Cell, Direction, DriveController]:
    """Drive ``directions`` with ``controller``'s loop running beside; motors stopped however it ends."""
    hardware = controller.hw
    try:
        async with asyncio.TaskGroup() as tg:
            loop_task = tg.create_task(controller.run(), name="encoder-pid")
            try:
                cell, facing, _ = await execute_plan(controller, directions, start, heading, on_move,
                                                     smooth=smooth)
            finally:
                loop_task.cancel()
    except BaseExceptionGroup as group:
        raise unwrap_group(group) from None
    finally:
        hardware.stop()
    return cell, facing, controller
