"""Handlers of the robot-side subcommands that need no network: ``decode`` and ``drive``."""

from __future__ import annotations

import argparse
import json

from gridcourier.decoder import decode
from gridcourier.errors import PlanError
from gridcourier.fields import check_fits
from gridcourier.grid import Cell, Direction
from gridcourier.protocol import Plan, load_plan
from gridcourier.runtime.config import DriveConfig, SensorConfig, load_course_json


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


def cmd_drive(args: argparse.Namespace) -> int:
    """``gridcourier drive``: drive one plan on the simulated robot, no network."""
    from gridcourier.runtime.hardware.sim import sim_params_for
    from gridcourier.runtime.hardware.sim_drive import drive_simulated
    from gridcourier.runtime.hardware.sim_sensors import FLOORS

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
    config = DriveConfig()
    if args.speed is not None:
        if not 0.1 <= args.speed <= 3.0:
            raise PlanError(f"--speed must be between 0.1 and 3, got {args.speed}")
        config = config.faster(args.speed)
    heading = start_heading(plan, args.heading)
    report = drive_simulated(list(plan.directions), start, heading, seed=args.seed,
                             use_pid=not args.no_pid, config=config, sensors=sensors,
                             params=sim_params_for(sensors, floor=FLOORS[args.floor]))
    if args.json:
        print(json.dumps(report.to_dict()))
    else:
        state = "arrived" if report.arrived else "did NOT arrive"
        print(f"{state}: {report.moves} moves in {report.seconds:.1f}s simulated with "
              f"{'encoders, ' + ', '.join(report.sensors) if report.sensors else 'encoders only'}, "
              f"{report.final_error_cells:.3f} cell from the destination, worst "
              f"{report.max_cell_error_cells:.3f} cell from a path cell, heading off by "
              f"{report.heading_error_deg:.1f} deg")
        if report.lost:
            print(report.lost)
    return 0 if report.arrived else 1
