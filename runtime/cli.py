"""Handlers of the robot-side subcommands that need no network: ``decode`` and ``drive``."""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from typing import TYPE_CHECKING

from gridcourier.decoder import decode
from gridcourier.errors import PlanError
from gridcourier.fields import check_fits
from gridcourier.grid import Cell, Course, Direction
from gridcourier.protocol import Plan, load_plan
from gridcourier.runtime.config import DriveConfig, SensorConfig, load_course_json

if TYPE_CHECKING:
    from gridcourier.runtime.hardware.sim_world import SimWorld


def start_heading(plan: Plan, given: Direction | None) -> Direction:
    """The heading to decode from: the flag, else the plan's, else facing the first move."""
    if given is not None:
        return given
    if plan.heading is not None:
        return plan.heading
    return plan.directions[0] if plan.directions else Direction.RIGHT


def cmd_decode(args: argparse.Namespace) -> int:
    """``gridcourier decode``: print the robot moves of a plan, one per line."""
    plan = load_plan(args.plan)
    for move in decode(plan.directions, start_heading(plan, args.heading)):
        print(move.value)
    return 0


def cmd_drive(args: argparse.Namespace, world_of: Callable[[Course, str], SimWorld] | None = None) -> int:
    """``gridcourier drive``: drive one plan on the simulated robot, no network.

    ``world_of(course, course_file)``: the simulated walls of a course read from a file (the
    composition root reads a floor plan's image); without it, the course's obstacle cells.
    """
    from gridcourier.runtime.hardware.sim import sim_params_for
    from gridcourier.runtime.hardware.sim_drive import drive_simulated
    from gridcourier.runtime.hardware.sim_sensors import FLOORS
    from gridcourier.runtime.hardware.sim_world import SimWorld

    sensors = SensorConfig.of(args.sensors)
    plan = load_plan(args.plan)
    course = load_course_json(args.course) if args.course else plan.course
    start: Cell
    if args.course and course is not None:
        start = course.source
    elif plan.start is not None:
        start = plan.start
    elif course is not None:
        start = course.source
    else:
        start = (0, 0)
    if course is not None:
        check_fits(course, start, plan.directions)
    obstacles = args.sim_obstacles
    if obstacles is not None and not 0 <= obstacles <= 10_000:
        raise PlanError(f"--sim-obstacles must be between 0 and 10000, got {obstacles}")
    if obstacles and course is None:
        raise PlanError("--sim-obstacles needs a course (--course, or a plan that carries one)")
    people = getattr(args, "sim_people", None)
    if people is not None and not 0 <= people <= 10_000:
        raise PlanError(f"--sim-people must be between 0 and 10000, got {people}")
    if people and course is None:
        raise PlanError("--sim-people needs a course (--course, or a plan that carries one)")
    # the simulated robot is calibrated for the course's cells (its wheels are known exactly)
    config = DriveConfig()
    if course is not None and course.frame is not None:
        config = config.for_cell(course.frame.cell_m)
    sensors.check_drive(config)
    if args.speed is not None:
        if not 0.1 <= args.speed <= 3.0:
            raise PlanError(f"--speed must be between 0.1 and 3, got {args.speed}")
        config = config.faster(args.speed)
    world = None
    if course is not None:
        world = world_of(course, args.course) if world_of is not None and args.course \
            else SimWorld.of_course(course)
    heading = start_heading(plan, args.heading)
    report = drive_simulated(list(plan.directions), start, heading, seed=args.seed,
                             use_pid=not args.no_pid, config=config, sensors=sensors,
                             params=sim_params_for(sensors, floor=FLOORS[args.floor], cell_m=config.cell_m),
                             world=world, obstacles=obstacles or 0, people=people or 0)
    if args.json:
        print(json.dumps(report.to_dict()))
    else:
        state = "arrived" if report.arrived else "did NOT arrive"
        print(f"{state}: {report.moves} moves in {report.seconds:.1f}s simulated with "
              f"{'encoders, ' + ', '.join(report.sensors) if report.sensors else 'encoders only'}, "
              f"{report.final_error_cells * report.cell_m:.3f} m from the destination, worst "
              f"{report.max_cell_error_cells:.3f} cell from a path cell, heading off by "
              f"{report.heading_error_deg:.1f} deg, {report.mean_speed_m_s:.2f} m/s on average")
        if report.min_clearance_m is not None:
            print(f"closest to a wall or an obstacle: {report.min_clearance_m:.3f} m; contacts: "
                  f"{report.contacts} ({report.contacts_standing} while it stood); held up "
                  f"{report.blocked_events} times by {report.obstacles} obstacles that appeared and "
                  f"{report.people} people who walked across")
        if report.lost:
            print(report.lost)
    return 0 if report.arrived else 1
