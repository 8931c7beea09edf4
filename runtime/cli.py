"""Handlers of the robot-side subcommands: ``decode`` and ``drive``."""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

from gridcourier.errors import CourseError, PlanError
from gridcourier.fileio import read_limited
from gridcourier.grid import Cell, Course, Direction
from gridcourier.protocol import MAX_PLAN_BYTES, Plan, check_fits, load_plan
from runtime.config import DriveConfig, RuntimeConfig
from runtime.decoder import decode
from runtime.hardware import Hardware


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


def _load_course(path: str) -> Course:
    """Read a JSON course (the robot has no text-map reader: that lives in rl)."""
    raw = read_limited(path, "course", MAX_PLAN_BYTES, CourseError)
    try:
        return Course.from_dict(json.loads(raw))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CourseError(f"{Path(path).name}: course is not valid JSON") from exc
    except CourseError as exc:
        raise CourseError(f"{Path(path).name}: {exc}") from exc


def cmd_drive(args: argparse.Namespace) -> int:
    """``gridcourier drive``: drive one plan on the simulated robot, no network."""
    from runtime.drive import drive_simulated

    plan = load_plan(args.plan)
    course = _load_course(args.course) if args.course else plan.course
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
        config = replace(config, cruise_ticks_s=config.cruise_ticks_s * args.speed,
                         turn_ticks_s=config.turn_ticks_s * args.speed)
    heading = start_heading(plan, args.heading)
    report = drive_simulated(list(plan.directions), start, heading, seed=args.seed,
                             use_pid=not args.no_pid, config=config)
    if args.json:
        print(json.dumps(report.to_dict()))
    else:
        state = "arrived" if report.arrived else "did NOT arrive"
        print(f"{state}: {report.moves} moves in {report.seconds:.1f}s simulated, "
              f"{report.final_error_cells:.3f} cell from the destination, worst "
              f"{report.max_cell_error_cells:.3f} cell from a path cell, heading off by "
              f"{report.heading_error_deg:.1f} deg")
    return 0 if report.arrived else 1



def cmd_runtime(args: argparse.Namespace) -> int:
    """``gridcourier runtime``: the robot service, until SIGTERM or SIGINT."""
    import asyncio
    import signal

    from gridcourier.errors import GridcourierError
    from runtime.config import load_runtime_config
    from runtime.drive import unwrap_group

    start_cell = None
    if args.course:
        start_cell = _load_course(args.course).source
    config = load_runtime_config(args.config, backend=args.backend, mqtt_url=args.mqtt,
                                 robot_id=args.robot, jsonblob_url=args.jsonblob, start_cell=start_cell,
                                 state_file=args.state_file, plan_key_file=args.key_file)

    async def serve() -> None:
        main_task = asyncio.current_task()
        assert main_task is not None
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, main_task.cancel)
        await run_service(config)

    try:
        asyncio.run(serve())
    except asyncio.CancelledError:
        return 0
    except BaseExceptionGroup as group:
        failure = unwrap_group(group)
        if not isinstance(failure, GridcourierError):
            raise
        raise failure from None
    return 0


async def run_service(config: RuntimeConfig) -> None:
    """Build the hardware and links that ``config`` names and run the service."""
    from runtime.clock import MonotonicClock
    from runtime.service import RobotService
    from runtime.state_store import StateStore

    clock = MonotonicClock()
    store = StateStore(config.state_file) if config.state_file else None
    saved = store.load() if store is not None else None
    hardware: Hardware
    if config.backend == "pigpio":
        from runtime.pigpio_backend import PigpioHardware

        hardware = PigpioHardware(config.pins, clock, host=config.pigpio_host, port=config.pigpio_port)
    else:
        from runtime.sim import SimRobot

        # the simulated robot stands where the last run left it
        cell, heading = (saved.cell, saved.heading) if saved else (config.start_cell, config.start_heading)
        hardware = SimRobot(clock, cell=cell, heading=Direction(heading))
    link = None
    try:
        service = RobotService(config, hardware, clock, store=store, saved=saved)
        link = service.connect_mqtt(config.mqtt_url) if config.mqtt_url else None
        extra = [link.run()] if link is not None else []
        if config.jsonblob_url:
            extra.append(service.poll_blob(config.jsonblob_url).run())
        await service.run(extra)
    finally:
        hardware.close()
        if link is not None:
            await link.goodbye()
