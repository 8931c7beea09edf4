"""Drive a plan on the simulated robot in simulated time, and measure how close it came."""

from __future__ import annotations

import asyncio
import math
import random
from collections.abc import Sequence
from dataclasses import dataclass, replace

from gridcourier.decoder import Move, decode_steps
from gridcourier.grid import Cell, Direction, directions_to_cells
from gridcourier.runtime.config import DriveConfig, SensorConfig
from gridcourier.runtime.hardware.sim import SimParams, SimRobot
from gridcourier.runtime.hardware.sim_world import Appearances, SimWorld
from gridcourier.runtime.motion.clock import SimulatedClock
from gridcourier.runtime.motion.control import DriveController
from gridcourier.runtime.motion.drive import drive_with
from gridcourier.runtime.motion.fusion import Lost
from gridcourier.runtime.motion.odometry import HEADING_RAD, Pose


@dataclass(frozen=True)
class SimDriveReport:
    """How a simulated drive really went (from the simulator's true pose)."""

    arrived: bool
    final_error_cells: float
    max_cell_error_cells: float
    heading_error_deg: float
    seconds: float
    moves: int
    sensors: tuple[str, ...] = ()
    """The optional sensors driven with (the encoders are always used)."""
    estimate_error_cells: float = 0.0
    """How far the robot's own estimate was from where it really ended."""
    estimate_heading_error_deg: float = 0.0
    """How far the estimated heading was from the real one at the end."""
    lost: str | None = None
    """Why the drive stopped short with the robot lost (its line fixes disagreed), else None."""
    cell_m: float = 0.30
    """The cell side driven on, metres."""
    mean_speed_m_s: float = 0.0
    """The route's length over the time from the first motion to the end (simulated)."""
    min_clearance_m: float | None = None
    """The closest the body came to a wall or an appearing obstacle (None: no world)."""
    contacts: int = 0
    """Touches of a wall or an appearing obstacle."""
    blocked_events: int = 0
    """Times something in the way held the robot up."""
    obstacles: int = 0
    """Obstacles that appeared in front of it."""
    people: int = 0
    """People who walked across its way."""
    contacts_standing: int = 0
    """Of the contacts, those while the robot stood (someone walked into it)."""

    def to_dict(self) -> dict[str, object]:
        """For ``--json``."""
        clearance = None if self.min_clearance_m is None or math.isinf(self.min_clearance_m) \
            else round(self.min_clearance_m, 4)
        return {"arrived": self.arrived, "final_error_m": round(self.final_error_cells * self.cell_m, 4),
                "mean_speed_m_s": round(self.mean_speed_m_s, 4), "min_clearance_m": clearance,
                "contacts": self.contacts, "blocked_events": self.blocked_events,
                "obstacles": self.obstacles, "people": self.people,
                "contacts_standing": self.contacts_standing, "cell_m": self.cell_m,
                "final_error_cells": round(self.final_error_cells, 4),
                "max_cell_error_cells": round(self.max_cell_error_cells, 4),
                "heading_error_deg": round(self.heading_error_deg, 3),
                "seconds": round(self.seconds, 3), "moves": self.moves, "sensors": list(self.sensors),
                "estimate_error_cells": round(self.estimate_error_cells, 4),
                "estimate_heading_error_deg": round(self.estimate_heading_error_deg, 3), "lost": self.lost}


def _angle_error_deg(actual: float, wanted: float) -> float:
    d = (actual - wanted + math.pi) % (2 * math.pi) - math.pi
    return abs(math.degrees(d))


def measure(sim: SimRobot, cells: Sequence[Cell], final_heading: Direction, seconds: float,
            moves: int, estimate: Pose | None = None) -> SimDriveReport:
    """Compare the simulator's true trajectory with the plan's cells (and the robot's estimate)."""
    trail = [*sim.pose.trail, (sim.pose.x, sim.pose.y)]
    # the trail's points by the cell they lie in: a cell's closest point is in the 3x3 cells
    # around it whenever it is within 1.5 cell of the centre (else every point is looked at)
    near: dict[tuple[int, int], list[tuple[float, float]]] = {}
    for x, y in trail:
        near.setdefault((math.floor(y), math.floor(x)), []).append((x, y))
    worst = 0.0
    for r, c in cells:
        cx, cy = c + 0.5, r + 0.5
        around = [p for dr in (-1, 0, 1) for dc in (-1, 0, 1) for p in near.get((r + dr, c + dc), ())]
        closest = min((math.hypot(x - cx, y - cy) for x, y in around), default=math.inf)
        if closest > 1.5:
            closest = min(math.hypot(x - cx, y - cy) for x, y in trail)
        worst = max(worst, closest)
    end_r, end_c = cells[-1]
    final = math.hypot(sim.pose.x - (end_c + 0.5), sim.pose.y - (end_r + 0.5))
    heading_err = _angle_error_deg(sim.pose.heading_rad, HEADING_RAD[final_heading])
    est_err = est_heading = 0.0
    if estimate is not None:
        est_err = math.hypot(sim.pose.x - estimate.x, sim.pose.y - estimate.y)
        est_heading = _angle_error_deg(sim.pose.heading_rad, estimate.heading_rad)
    return SimDriveReport(arrived=final < 0.5, final_error_cells=final, max_cell_error_cells=worst,
                          heading_error_deg=heading_err, seconds=seconds, moves=moves,
                          estimate_error_cells=est_err, estimate_heading_error_deg=est_heading)


def drive_simulated(directions: Sequence[int], start: Cell, heading: Direction, *, seed: int = 0,
                    use_pid: bool = True, config: DriveConfig | None = None,
                    params: SimParams | None = None, sensors: SensorConfig | None = None,
                    world: SimWorld | None = None, obstacles: int = 0, smooth: bool = True,
                    people: int = 0) -> SimDriveReport:
    """Drive ``directions`` on a simulated robot in simulated time (no wall-clock waits).

    ``world``: the walls (and room for the ``obstacles`` that appear ahead of the robot at random
    moments, and the ``people`` who walk across its way); ``smooth=False`` drives every move as a
    motion of its own, stopping at each cell (as earlier releases did: the benchmarks' baseline).
    """

    async def go() -> SimDriveReport:
        clock = SimulatedClock()
        steps = decode_steps(directions, heading)
        turns = sum(1 for d in steps if d.move is not Move.FORWARD)
        cfg = config or DriveConfig()
        p = params or SimParams(cell_m=cfg.cell_m)
        chosen = sensors or SensorConfig()
        # the whole true trail is kept, to measure how close the robot came to every cell
        sim = SimRobot(clock, cell=start, heading=heading, params=p, seed=seed,
                       trail_points=100 + 60 * len(directions) + 20 * turns, world=world, sensors=chosen)
        forward = len(steps) - turns
        expected_s = forward * cfg.cell_m / cfg.max_speed_m_s + 1.5 * turns + 1.0
        if world is not None and obstacles:
            sim.appearances = Appearances(world, obstacles, expected_s, random.Random(f"obstacles-{seed}"),
                                          cell_m=p.cell_m, body_radius_m=p.body_radius_m)
        if world is not None and people:
            sim.walkers = Appearances(world, people, expected_s, random.Random(f"people-{seed}"),
                                      cell_m=p.cell_m, body_radius_m=p.body_radius_m, walking=True)
        cells = directions_to_cells(start, directions)
        moves = len(steps)
        walls = world.field() if world is not None and chosen.range else None
        controller = DriveController(sim, clock, cfg, use_pid=use_pid, start=Pose.at(start, heading),
                                     sensors=chosen, walls=walls)
        lost = None
        facing = heading
        # a drive that cannot finish (held up for good) ends: a generous limit in simulated time
        limit_s = 10.0 + 4 * expected_s + 10.0 * (obstacles + people) + 3 * chosen.stuck_s

        async def watchdog() -> None:
            while clock.now() < limit_s:  # (in steps: a sleeper far ahead would pull the clock there)
                await clock.sleep_until(clock.now() + 1.0)

        ended: list[float] = []

        def moved(_: object) -> None:
            ended[:] = [clock.now()]

        async def drive() -> Direction:
            return (await drive_with(controller, directions, start, heading, moved, smooth=smooth))[1]

        driving = asyncio.ensure_future(drive())
        timer = asyncio.ensure_future(watchdog())
        await asyncio.wait({driving, timer}, return_when=asyncio.FIRST_COMPLETED)
        timer.cancel()
        if not driving.done():
            driving.cancel()
            lost = f"gave up after {limit_s:.0f} s of simulated time (held up for good?)"
        try:
            facing = await driving
        except Lost as exc:
            lost = str(exc)
        except asyncio.CancelledError:
            pass
        end = ended[0] if ended else clock.now()
        report = measure(sim, cells, facing, end, moves, controller.pose)
        began = sim.first_moved_s if sim.first_moved_s is not None else end
        spent = max(end - began, 1e-9)
        return replace(report, sensors=tuple(chosen.names), lost=lost,
                       arrived=report.arrived and lost is None,
                       cell_m=p.cell_m, mean_speed_m_s=forward * p.cell_m / spent,
                       min_clearance_m=sim.min_clearance_m if world is not None else None,
                       contacts=sim.contacts, blocked_events=controller.blocked_events,
                       obstacles=sim.appearances.appeared if sim.appearances is not None else 0,
                       people=sim.walkers.appeared if sim.walkers is not None else 0,
                       contacts_standing=sim.contacts_standing)

    return asyncio.run(go())
