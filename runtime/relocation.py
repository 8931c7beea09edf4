"""``relocate``: telling a robot where it is, a base class of :class:`runtime.service.RobotService`.

::

    cmd relocate at=PLACE|ROW,COL [heading] [radius_m]   (resolved against the robot's own course)
        no range sensors, or radius_m 0: placed there, as by hand (the heading is needed)
        range sensors: a scan where it stands (one slow turn), then a search of the floor plan
        within radius_m of the place (1 m by default; every heading, or the given one's quarter)
            found      -> turned to the nearest grid heading; ``relocated`` (cell, heading, fit)
            not found  -> ``lost`` with why (nothing fits, or two places fit alike); the robot
                          stays where it is, still lost

The search is pure Python on a thread: the control loop keeps its period, the motors at rest.
"""

from __future__ import annotations

import asyncio
import logging
import math
from typing import Any

from gridcourier.decoder import Move
from gridcourier.errors import CourseError
from gridcourier.grid import Cell, Direction
from gridcourier.places import resolve_where
from gridcourier.protocol import Command, Plan
from gridcourier.runtime.config import RuntimeConfig
from gridcourier.runtime.hardware.hardware import HardwareError
from gridcourier.runtime.motion.control import DriveController, EStopError, StallError
from gridcourier.runtime.motion.fusion import Lost
from gridcourier.runtime.motion.odometry import HEADING_RAD, Pose
from gridcourier.runtime.motion.relocalise import Found, search

log = logging.getLogger(__name__)

#: How far from the place given a range-sensing robot looks for itself, by default (metres).
DEFAULT_RADIUS_M = 1.0


class Relocation:
    """Taking ``relocate``: placing the robot by hand, or by a scan against its floor plan."""

    config: RuntimeConfig
    controller: DriveController
    state: str
    cell: Cell
    heading: Direction
    fault: str | None
    fault_from_state: str | None
    _pending: Plan | None
    _wake: asyncio.Event
    _relocation: tuple[Command, Cell] | None
    _relocation_wake: asyncio.Event

    def _event(self, event: str, **fields: Any) -> None:
        raise NotImplementedError

    def _relocate(self, cmd: Command) -> str | None:
        """Take ``cmd`` (a ``relocate``) or say why not; a scan goes on after the answer."""
        course = self.config.course
        if course is None:
            return "relocate needs the robot's own course (course_file), to know its places"
        try:
            cell = resolve_where(course, cmd.at or "", "relocate at")
        except CourseError as exc:
            return f"relocate: {exc}"
        if self.state in ("driving", "estop") or self._pending is not None or self._relocation is not None:
            return f"relocate: the robot is {'busy' if self.state != 'estop' else 'e-stopped'}; stop it first"
        radius = DEFAULT_RADIUS_M if cmd.radius_m is None else cmd.radius_m
        if self.controller.walls is None or radius == 0:
            if cmd.heading is None:
                return "relocate: give the heading (without range sensors the robot cannot find it)"
            self.controller.relocate(Pose.at(cell, cmd.heading))
            self._placed(cmd, cell, cmd.heading, f"placed by hand at {cmd.at}")
            return None
        self._relocation = (cmd, cell)
        self._relocation_wake.set()
        return None

    def _placed(self, cmd: Command, cell: Cell, heading: Direction, reason: str) -> None:
        self.cell, self.heading = cell, heading
        self.fault = self.fault_from_state = None
        self.state = "idle"
        log.info("relocated at %s facing %s: %s", list(cell), heading.name, reason)
        self._event("relocated", cell=cell, heading=heading, reason=reason, command="relocate",
                    command_id=cmd.id)
        self._wake.set()

    async def _relocator(self) -> None:
        """Scan and search for each ``relocate`` taken, one at a time."""
        while True:
            await self._relocation_wake.wait()
            self._relocation_wake.clear()
            if self._relocation is None:
                continue
            cmd, cell = self._relocation
            try:
                await self._scan_and_place(cmd, cell)
            except EStopError:
                pass  # the e-stop's own answer has been given; the robot waits for resume
            except (StallError, HardwareError, Lost) as exc:  # the robot stays lost, stopped
                log.warning("relocate ended: %s", exc)
                self.state = "lost" if self.controller.lost is not None else "stopped"
                self._event("lost" if self.state == "lost" else "stopped", reason=f"relocate ended: {exc}",
                            command="relocate", command_id=cmd.id)
            finally:
                self._relocation = None

    async def _scan_and_place(self, cmd: Command, cell: Cell) -> None:
        controller, sensors = self.controller, self.config.sensors
        walls = controller.walls
        assert walls is not None
        was = self.state
        self.state = "lost"  # it turns where it stands, not knowing where that is: plans wait
        est = controller.estimator
        start = (est.x, est.y, est.h)
        scan = await controller.scan()
        cell_m = controller.cfg.cell_m
        guess = (cell[1] + 0.5, cell[0] + 0.5)
        heading = None if cmd.heading is None else HEADING_RAD[cmd.heading]
        mounts = [(a / cell_m, left / cell_m, yaw) for a, left, yaw in sensors.range_mounts]
        radius = DEFAULT_RADIUS_M if cmd.radius_m is None else cmd.radius_m
        # (a candidate must stand clear of the map's walls by half a cell: its own cell is free)
        found = await asyncio.to_thread(
            search, walls, scan, mounts, guess=guess, radius_m=radius, body_m=0.5 * cell_m, cell_m=cell_m,
            cone=math.radians(sensors.range_cone_deg), heading=heading)
        if not isinstance(found, Found):
            self.state = "lost" if controller.lost is not None or was == "lost" else was
            self._event("lost", reason=f"relocate at {cmd.at}: {found.reason}", command="relocate",
                        command_id=cmd.id)
            return
        # the pose found is the scan's start: carry the turn (and any creep) made since over to it
        turn = found.h - start[2]
        c, s = math.cos(turn), math.sin(turn)
        dx, dy = est.x - start[0], est.y - start[1]
        pose = Pose(found.x + dx * c - dy * s, found.y + dx * s + dy * c, est.h + turn)
        controller.relocate(pose, max(0.1 * found.fit_cells, 0.02), math.radians(1.0))
        nearest = min(Direction, key=lambda d: abs(_wrap(HEADING_RAD[d] - pose.heading_rad)))
        course = self.config.course
        assert course is not None
        # the cell it stands on; a centre in a cell the course blocks (a wall's inflation) is
        # taken to be in the nearest free one beside it
        row, col = math.floor(pose.y), math.floor(pose.x)
        around = [(row + dr, col + dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1)]
        free = [c for c in around if course.is_free(c)] or [(row, col)]
        where = min(free, key=lambda c: math.hypot(c[1] + 0.5 - pose.x, c[0] + 0.5 - pose.y))
        await controller.execute(Move.LEFT, Pose(pose.x, pose.y, HEADING_RAD[nearest]))
        moved = math.hypot(pose.x - guess[0], pose.y - guess[1]) * cell_m
        self._placed(cmd, where, nearest, f"found {moved:.2f} m from {cmd.at} (the walls fit to "
                                          f"{found.fit_cells * cell_m * 1000:.0f} mm RMS)")


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi
