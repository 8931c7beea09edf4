"""Handler of ``gridcourier publish``: send a plan file to a robot over MQTT and/or a blob server."""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import sys
import uuid
from dataclasses import replace
from pathlib import Path
from typing import Any

from gridcourier.errors import ConfigError, PlanError
from gridcourier.grid import Cell, Course, Direction
from gridcourier.jobs import Job
from gridcourier.protocol import CONTENT_ID_PREFIX, course_reference, load_plan, utc_now_iso
from gridcourier.protocol.commands import MAX_RELOCATE_RADIUS_M


def cmd_publish(args: argparse.Namespace) -> int:
    """``gridcourier publish``: publish a plan; prints one JSON object with where it went."""
    from gridcourier.console.links import publish_blob, publish_mqtt

    if not args.mqtt and not args.jsonblob:
        raise PlanError("nothing to publish to: give --mqtt URL and/or --jsonblob URL")
    plan = load_plan(args.plan)
    if args.course:
        from gridcourier.rl.course import load_course

        course = load_course(args.course)
        start = plan.start_on(course)
        if plan.course is None and plan.course_digest is None:
            floor, digest = course_reference(course)
            plan = replace(plan, course=floor, course_digest=digest, start=start)
    robot = args.robot or plan.robot_id or "courier-1"
    if plan.robot_id != robot:
        plan = replace(plan, robot_id=robot)
    # a publication is unique and ordered: a file without its own id gets one, and every plan
    # leaves with the time it was made, which a robot holding a key insists on (replays)
    if plan.plan_id.startswith(CONTENT_ID_PREFIX):
        plan = replace(plan, plan_id=uuid.uuid4().hex)
    if plan.created_at is None:
        plan = replace(plan, created_at=utc_now_iso())
    if args.key_file:
        from gridcourier.signing import load_key, sign

        plan = sign(plan, load_key(args.key_file))
    result: dict[str, object] = {"plan_id": plan.plan_id, "revision": plan.revision, "robot_id": robot,
                                 "signed": plan.signature is not None}

    async def go() -> None:
        if args.mqtt:
            await publish_mqtt(plan, args.mqtt, robot)
            result["mqtt"] = "published"
        if args.jsonblob:
            token = os.environ.get("GRIDCOURIER_BLOB_TOKEN") or None
            result["jsonblob"] = await publish_blob(plan, args.jsonblob, token=token)

    asyncio.run(go())
    print(json.dumps(result))
    return 0


def cmd_console(args: argparse.Namespace) -> int:
    """``gridcourier console``: the operator console (a Textual app in this terminal)."""
    from gridcourier.console.app import ConsoleApp, default_course
    from gridcourier.console.settings import load_settings, log_to_file
    from gridcourier.rl.course import load_course

    settings = load_settings(mqtt=args.mqtt, robot=args.robot, jsonblob=args.jsonblob,
                             fleet=getattr(args, "fleet", None))
    course = load_course(args.course) if args.course else default_course()
    if getattr(args, "web", False):
        from gridcourier.console.web import serve

        return serve(args, settings)
    app = ConsoleApp(course, settings=settings, course_path=args.course)
    log_file = log_to_file()  # never a log line drawn over the console's screen
    app.run()
    print(f"console closed (log: {log_file})")
    return 0


def cmd_fleet_show(args: argparse.Namespace) -> int:
    """``gridcourier fleet show``: a fleet solution on its map, step by step."""
    from gridcourier.console.fleet_view import FleetApp
    from gridcourier.fleet.instance import read_map, read_paths

    graph = read_map(args.map)
    FleetApp(graph, read_paths(args.paths, graph)).run()
    return 0


def cmd_fleet_watch(args: argparse.Namespace) -> int:
    """``gridcourier fleet watch``: a fleet coordinator's robots, live, on the map."""
    from gridcourier.console.fleet_watch import FleetWatchApp
    from gridcourier.fleet.instance import read_map
    from gridcourier.protocol import check_robot_id

    if not args.mqtt:
        raise ConfigError("fleet watch needs a broker: give --mqtt URL or set GRIDCOURIER_MQTT")
    check_robot_id(args.fleet)
    FleetWatchApp(read_map(args.map), args.mqtt, args.fleet, ca_file=args.ca_file).run()
    return 0


def cmd_robot_command(args: argparse.Namespace) -> int:
    """``gridcourier cmd``: send a command and wait for the robot's answer; prints one JSON object.

    Exit 0 only when the robot took it; 1 when it refused (the reason on standard error too); 3
    when nobody answered within ``--timeout`` (a mistyped robot id, a robot offline).
    """
    from gridcourier.console.links import send_command
    from gridcourier.console.literal import literal

    if not args.mqtt:
        raise ConfigError("cmd needs a broker: give --mqtt URL or set GRIDCOURIER_MQTT")
    robot = args.robot or "courier-1"
    job_id, stop = getattr(args, "job", None), getattr(args, "stop", None)
    at, heading = getattr(args, "at", None), getattr(args, "heading", None)
    radius = getattr(args, "radius", None)
    relocate = args.command == "relocate"
    timeout_s = getattr(args, "timeout", None)
    timeout_s = timeout_s if timeout_s is not None else 60.0 if relocate else 5.0
    if not 0 < timeout_s <= 600:
        raise ConfigError(f"--timeout must be between 0 and 600 seconds, got {timeout_s:g}")
    if relocate and not at:
        raise ConfigError("cmd relocate needs --at: a place of the robot's course or ROW,COL")
    if not relocate and (at or heading is not None or radius is not None):
        raise ConfigError("--at, --heading and --radius go with relocate only")
    facing = None
    if heading is not None:
        try:
            facing = Direction.parse(heading)
        except ValueError as exc:
            raise ConfigError(f"--heading: {exc}") from None
    if radius is not None and not 0 <= radius <= MAX_RELOCATE_RADIUS_M:
        raise ConfigError(f"--radius must be 0-{MAX_RELOCATE_RADIUS_M:g} metres, got {radius:g}")
    answer = asyncio.run(send_command(args.mqtt, robot, args.command, job_id=job_id, stop=stop,
                                      timeout_s=timeout_s, at=at, heading=facing, radius_m=radius))
    summary: dict[str, Any] = {"robot_id": robot, "command": args.command, "sent": True}
    summary |= ({"job_id": job_id} if job_id else {}) | ({"stop": stop} if stop is not None else {})
    if relocate and answer is not None and answer.event != "command_rejected":
        placed = answer.event == "relocated"
        print(json.dumps(summary | {"answer": "relocated" if placed else "lost", "reason": answer.reason}
                         | ({"cell": list(answer.cell), "heading": answer.heading.name}
                            if placed and answer.cell is not None and answer.heading is not None else {})))
        if not placed:
            why = literal(answer.reason or "", oneline=True, limit=300)
            print(f"gridcourier: error: {robot} could not relocate: {why}", file=sys.stderr)
        return 0 if placed else 1
    if answer is None:
        print(json.dumps(summary | {"answer": None}))
        print(f"gridcourier: error: {robot} did not answer {args.command} within {timeout_s:g} s "
              "(is the robot id right, and is it online?)", file=sys.stderr)
        return 3
    taken = answer.event == "command_accepted"
    print(json.dumps(summary | {"answer": "accepted" if taken else "rejected"}
                     | ({} if taken else {"reason": answer.reason})))
    if not taken:
        why = literal(answer.reason or "", oneline=True, limit=300)
        print(f"gridcourier: error: {robot} refused {args.command}: {why}", file=sys.stderr)
    return 0 if taken else 1


#: Seconds ``deliver`` (without ``--follow``) waits for the robot to take or refuse the job.
JOB_ANSWER_S = 10.0


def cmd_deliver(args: argparse.Namespace) -> int:
    """``gridcourier deliver``: learn each leg of a delivery (or take a prepared job, ``--job``) and
    send the job to the robot; exit 0 once the robot took it (with ``--follow``: once it is done)."""
    if args.fleet is not None:
        return _deliver_to_fleet(args)
    if not args.mqtt and not args.out:
        raise ConfigError("deliver needs a broker (--mqtt URL or GRIDCOURIER_MQTT) or a file (--out)")
    if args.follow and not args.mqtt:
        raise ConfigError("deliver --follow needs a broker: give --mqtt URL")
    if args.job is not None and (args.course is not None or args.stops is not None):
        raise ConfigError("deliver --job FILE sends a prepared job: give no COURSE and no --stops with it")
    if args.job is None and (args.course is None or args.stops is None):
        raise ConfigError("deliver needs a COURSE and --stops (or --job FILE, a job written earlier)")
    job, summary = _prepared_job(args) if args.job is not None else _learned_job(args)
    if args.key_file:
        from gridcourier.signing import load_key, sign

        job = sign(job, load_key(args.key_file))
    summary["signed"] = job.signature is not None
    if args.out:
        from gridcourier.fileio import atomic_write_text

        atomic_write_text(args.out, job.to_json() + "\n")
        summary["out"] = args.out
    if not args.mqtt:
        print(json.dumps(summary) if args.json else
              f"job {job.job_id}: {summary['moves']} moves -> {args.out}")
        return 0
    return _send_job(args, job, summary)


def _deliver_to_fleet(args: argparse.Namespace) -> int:
    """``deliver --fleet NAME``: one errand (a pickup, then a drop-off) to a fleet coordinator, which
    picks the robot and plans it with the rest; exit 0 once queued (``--follow``: done), 1 refused,
    3 when the coordinator said nothing in time."""
    from gridcourier.console.deliveries import fleet_task_of
    from gridcourier.console.links import fleet_task
    from gridcourier.protocol import check_robot_id
    from gridcourier.rl.course import load_course

    check_robot_id(args.fleet)
    if not args.mqtt:
        raise ConfigError("deliver --fleet needs a broker: give --mqtt URL")
    if args.job is not None or args.out or args.robot or args.key_file or args.start:
        raise ConfigError("deliver --fleet takes a COURSE, --stops and --wait only (the fleet picks the "
                          "robot)")
    if args.course is None or args.stops is None:
        raise ConfigError("deliver --fleet needs a COURSE and --stops PICKUP,DROPOFF")
    task = fleet_task_of(load_course(args.course), args.stops, args.wait if args.wait is not None else "0",
                         uuid.uuid4().hex[:16])
    summary: dict[str, Any] = {"fleet": args.fleet, "task_id": task.id, "start": list(task.start),
                               "goal": list(task.goal), "waits": list(task.waits)}
    ends = ("task_done", "task_rejected") if args.follow else ("task_queued", "task_rejected")
    wait_s = args.timeout if args.follow else min(args.timeout, JOB_ANSWER_S)
    answer = asyncio.run(fleet_task(args.mqtt, args.fleet, task, ends, timeout_s=wait_s))
    if answer is None:
        print(f"gridcourier: error: fleet {args.fleet!r} did not answer (is fleet serve running on this "
              "broker?)", file=sys.stderr)
        return 3
    summary["answer"] = answer.get("event")
    if answer.get("robot") is not None:
        summary["robot_id"] = str(answer["robot"])[:64]
    print(json.dumps(summary) if args.json else f"task {task.id}: {summary['answer']} by fleet {args.fleet}")
    if answer.get("event") == "task_rejected":
        from gridcourier.console.literal import literal

        print(f"gridcourier: error: fleet {args.fleet} refused the delivery: "
              f"{literal(str(answer.get('reason', '')), oneline=True, limit=300)}", file=sys.stderr)
        return 1
    return 0


def _learned_job(args: argparse.Namespace) -> tuple[Job, dict[str, Any]]:
    """The job of ``args.stops`` on ``args.course``, each leg learned, and its summary."""
    from gridcourier.console.deliveries import plan_job, stop_requests
    from gridcourier.console.links import robot_state
    from gridcourier.places import resolve_where
    from gridcourier.rl.cli import run_training
    from gridcourier.rl.course import load_course

    robot = args.robot or "courier-1"
    course = load_course(args.course)
    requests = stop_requests(course, args.stops, args.wait if args.wait is not None else "confirm")
    if args.start is not None:
        start, origin = resolve_where(course, args.start, "--from"), "--from"
    elif not args.mqtt:
        start, origin = course.source, "course source"
    else:
        state = asyncio.run(robot_state(args.mqtt, robot))
        if state is not None and state.cell is not None and course.is_free(state.cell):
            start, origin = state.cell, "robot state"
        else:
            start, origin = course.source, "course source"

    def learn(leg: Course) -> list[Cell] | None:
        result, _ = run_training(leg, args.algo, args.seed, None, False)
        return result.path

    job = plan_job(course, start, requests, learn, robot_id=robot)
    return job, _job_summary(job, robot, origin, [r.where for r in requests])


def _prepared_job(args: argparse.Namespace) -> tuple[Job, dict[str, Any]]:
    """The job in ``args.job`` (``deliver --out`` wrote it), sent as a new delivery: a new id and the
    time now, so a robot that took work since does not refuse it as a replay. A signed job with no
    ``--key-file`` to sign it again goes as it is."""
    from gridcourier.jobs import load_job

    job = load_job(args.job)
    robot = args.robot or job.robot_id or "courier-1"
    if job.robot_id not in (None, robot):
        raise ConfigError(f"{Path(args.job).name} is a job for robot {job.robot_id!r}, not {robot!r}")
    if job.signature is None or args.key_file:
        job = replace(job, job_id=uuid.uuid4().hex, created_at=utc_now_iso(), robot_id=robot, signature=None)
    return job, _job_summary(job, robot, args.job, [s.label for s in job.stops])


def _job_summary(job: Job, robot: str, start_from: str, wheres: list[str]) -> dict[str, Any]:
    """What ``deliver`` prints of ``job``: each stop as the operator named it (``wheres``)."""
    return {"job_id": job.job_id, "robot_id": robot, "start": list(job.start), "start_from": start_from,
            "stops": [{"where": where, "cell": list(s.cell), "name": s.name,
                       "wait": "confirm" if s.wait == "confirm" else s.wait_s, "moves": len(s.directions)}
                      for where, s in zip(wheres, job.stops, strict=True)],
            "moves": sum(len(s.directions) for s in job.stops)}


def _send_job(args: argparse.Namespace, job: Job, summary: dict[str, Any]) -> int:
    """Publish ``job`` and wait for the robot to take or refuse it (``--follow``: to finish it)."""
    from gridcourier.console.links import follow_job, publish_job
    from gridcourier.console.literal import literal
    from gridcourier.protocol import RobotEvent

    robot = summary["robot_id"]
    if not args.follow:
        answer = asyncio.run(follow_job(args.mqtt, robot, job.job_id, lambda e: None,
                                        ready=lambda: publish_job(job, args.mqtt, robot),
                                        timeout_s=min(args.timeout, JOB_ANSWER_S),
                                        ends=("job_accepted", "job_rejected")))
        taken = answer.event == "job_accepted"
        summary["answer"] = "accepted" if taken else "rejected"
        if not taken:
            summary["reason"] = answer.reason
        print(json.dumps(summary) if args.json else
              f"job {job.job_id}: {len(job.stops)} stops, {summary['moves']} moves, taken by {robot}"
              if taken else f"job {job.job_id}: refused by {robot}")
        if not taken:
            print(f"gridcourier: error: {robot} refused job {job.job_id}: "
                  f"{literal(answer.reason or '', oneline=True, limit=300)}", file=sys.stderr)
        return 0 if taken else 1
    print(json.dumps(summary | {"event": "sent"}), flush=True)

    def show(event: RobotEvent) -> None:
        print(event.to_json(), flush=True)

    end = asyncio.run(follow_job(args.mqtt, robot, job.job_id, show,
                                 ready=lambda: publish_job(job, args.mqtt, robot), timeout_s=args.timeout))
    return 0 if end.event == "job_done" else 1


def cmd_forget(args: argparse.Namespace) -> int:
    """``gridcourier forget``: clear every retained topic a removed robot left on the broker (its
    Home Assistant device, state, availability and plan); prints one JSON object."""
    from gridcourier.console.links import clear_retained
    from gridcourier.homeassistant import retained_topics

    if not args.mqtt:
        raise ConfigError("forget needs a broker: give --mqtt URL or set GRIDCOURIER_MQTT")
    if not args.robot:
        raise ConfigError("forget needs the robot: give --robot ID or set GRIDCOURIER_ROBOT")
    topics = retained_topics(args.robot)
    asyncio.run(clear_retained(args.mqtt, topics))
    print(json.dumps({"robot_id": args.robot, "cleared": topics}))
    return 0


def _trail(path: str) -> list[tuple[float, float]]:
    """A trail file: a JSON list of ``[row, col]`` cells, or of ``{"x", "y"}`` poses (cell units)."""
    from gridcourier.untrusted import load_json_file

    data = load_json_file(path, "trail", max_bytes=16_000_000, max_depth=3)
    points: list[tuple[float, float]] = []
    if not isinstance(data, list):
        raise PlanError("a trail must be a JSON list of [row, col] cells or {\"x\", \"y\"} poses")
    for item in data:
        if (isinstance(item, list) and len(item) == 2
                and all(isinstance(v, int) and not isinstance(v, bool) for v in item)):
            points.append((item[0] + 0.5, item[1] + 0.5))
        elif (isinstance(item, dict) and all(isinstance(item.get(k), (int, float))
                                             and not isinstance(item.get(k), bool) for k in ("x", "y"))):
            points.append((float(item["y"]), float(item["x"])))
        else:
            raise PlanError(f"trail entry {item!r:.60} is neither [row, col] nor {{\"x\", \"y\"}}")
    return points


def cmd_course_export(args: argparse.Namespace) -> int:
    """``gridcourier course export``: the course, its route, stops and trail as PNG or SVG."""
    from pathlib import Path

    from gridcourier.console.export import export_svg
    from gridcourier.fileio import atomic_write_bytes
    from gridcourier.grid import directions_to_cells
    from gridcourier.jobs import load_job
    from gridcourier.places import resolve_where, split_stops
    from gridcourier.rl.course import load_course

    course = load_course(args.course)
    route: list[Cell] = []
    if args.plan:
        plan = load_plan(args.plan)
        route = directions_to_cells(plan.start_on(course), plan.directions)
    stops = [(where, resolve_where(course, where, "stop")) for where in split_stops(args.stops)] \
        if args.stops else []
    if getattr(args, "job", None):
        job = load_job(args.job)
        for i, stop in enumerate(job.stops):
            if course.walk_error(job.leg_start(i), stop.directions) is not None:
                raise PlanError(f"job stop {i} ({stop.label}) does not fit {Path(args.course).name}")
            leg = directions_to_cells(job.leg_start(i), stop.directions)
            route.extend(leg if not route else leg[1:])
            stops.append((stop.label, stop.cell))
    trail = _trail(args.trail) if args.trail else []
    out = Path(args.out)
    if out.suffix.lower() == ".svg":
        cells = [(int(r), int(c)) for r, c in trail]
        export_svg(out, course, route, cells)
        summary: dict[str, Any] = {"out": str(out), "format": "svg"}
    elif out.suffix.lower() == ".png":
        from gridcourier.rl.picture import draw_course

        picture = draw_course(course, route=route, stops=stops, trail=trail,
                              course_dir=Path(args.course).parent)
        atomic_write_bytes(out, picture.png)
        summary = {"out": str(out), "format": "png", "width": picture.width, "height": picture.height,
                   "px_per_cell": picture.px_per_cell, "floor_plan": picture.floor_plan}
    else:
        raise PlanError(f"cannot tell the picture format of {out.name!r}: name it .png or .svg")
    summary |= {"route_moves": max(0, len(route) - 1), "stops": len(stops)}
    print(json.dumps(summary) if args.json else f"exported {out}")
    return 0
