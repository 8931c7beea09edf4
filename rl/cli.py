"""Handlers of the learning subcommands: ``train``, ``path``, ``course new`` and ``course show``."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from gridcourier.errors import CourseError, MapError, ModelError
from gridcourier.fileio import atomic_write_text
from gridcourier.grid import Cell, Course, directions_to_cells
from gridcourier.places import resolve_where
from gridcourier.protocol import Plan, load_plan
from gridcourier.rl.course import course_json, load_course, render_map, require_solvable, save_course
from gridcourier.rl.generate import maze_course, random_course, room_course, spiral_course, u_trap_course
from gridcourier.rl.training import Progress, TrainResult


def _emit(text: str, out: str | None) -> None:
    """Write ``text`` to the file ``out`` atomically, or to stdout."""
    if out:
        atomic_write_text(out, text)
    else:
        sys.stdout.write(text)


def _print_progress(p: Progress) -> None:
    length = "-" if p.path_length is None else str(p.path_length)
    print(f"{p.algo} episode {p.episode} steps {p.steps} epsilon {p.epsilon:.3f} "
          f"path {length} elapsed {p.elapsed_s:.2f}s", file=sys.stderr)


def run_training(course: Course, algo: str, seed: int, max_steps: int | None,
                 progress: bool) -> tuple[TrainResult, Any]:
    """Train ``algo`` on ``course``; returns the result and the model."""
    callback = _print_progress if progress else None
    extra: dict[str, Any] = {"seed": seed}
    if max_steps is not None:
        extra["max_steps"] = max_steps
    if algo == "q":
        from gridcourier.rl import qlearning

        return qlearning.train(course, qlearning.QConfig(**extra), on_progress=callback)
    from gridcourier.rl import dqn

    return dqn.train(course, dqn.DQNConfig(**extra), on_progress=callback)


def with_ends(course: Course, start: str | None, goal: str | None) -> Course:
    """``course`` with its source and destination moved to ``start`` and ``goal`` (place names or
    ``ROW,COL``), checked to be connected."""
    if start is None and goal is None:
        return course
    source = resolve_where(course, start, "--from") if start is not None else course.source
    destination = resolve_where(course, goal, "--to") if goal is not None else course.destination
    return require_solvable(course.with_changes(source=source, destination=destination))


def cmd_train(args: argparse.Namespace) -> int:
    """``gridcourier train``: learn a path and write its plan."""
    course = with_ends(load_course(args.course), getattr(args, "start", None), getattr(args, "goal", None))
    result, model = run_training(course, args.algo, args.seed, args.max_steps, args.progress)
    if args.model:
        model.save(args.model)
    if result.path is None:
        print(f"gridcourier: error: {args.algo} found no path in {result.steps} steps "
              "(raise --max-steps)", file=sys.stderr)
        if args.json:
            print(json.dumps(result.summary()))
        return 1
    plan = Plan.for_path(course, result.path, algo=args.algo, robot_id=args.robot)
    if args.json:
        if args.out:
            _emit(json.dumps(plan.to_dict()) + "\n", args.out)
        summary = result.summary() | {"plan_id": plan.plan_id, "array": plan.array}
        print(json.dumps(summary))
    else:
        _emit(json.dumps(plan.to_dict()) + "\n", args.out)
        if args.out:
            print(f"{args.algo}: {result.path_length} moves (shortest {result.bfs_length}) in "
                  f"{result.seconds:.3f}s, {result.episodes} episodes -> {args.out}", file=sys.stderr)
    return 0


def load_model(path: str) -> Any:
    """Load a Q table or a DQN model written by ``train --model`` (told apart by content)."""
    import zipfile

    try:
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
    except FileNotFoundError as exc:
        raise ModelError(f"model file {path!r} does not exist") from exc
    except (zipfile.BadZipFile, OSError) as exc:
        raise ModelError(f"model file {path!r} is not a gridcourier model") from exc
    if "q.npy" in names:
        from gridcourier.rl.qlearning import QModel

        return QModel.load(path)
    from gridcourier.rl.dqn import DQNModel

    return DQNModel.load(path)


def cmd_path(args: argparse.Namespace) -> int:
    """``gridcourier path``: re-derive a plan from a saved model."""
    model = load_model(args.model)
    algo = "q" if type(model).__name__ == "QModel" else "dqn"
    path = model.greedy_path()
    if path is None:
        print(f"gridcourier: error: the model in {args.model!r} does not reach the destination",
              file=sys.stderr)
        return 1
    plan = Plan.for_path(model.course, path, algo=algo, robot_id=args.robot)
    if args.json:
        if args.out:
            _emit(json.dumps(plan.to_dict()) + "\n", args.out)
        print(json.dumps({"algo": algo, "path_length": len(path) - 1, "array": plan.array,
                          "plan_id": plan.plan_id}))
    else:
        _emit(json.dumps(plan.to_dict()) + "\n", args.out)
    return 0


#: What ``course new --kind`` makes: random obstacles, or a square course that fools a heuristic
NEW_COURSE_KINDS = ("random", "spiral", "maze", "room", "u-trap")


def new_course(kind: str, rows: int, cols: int, density: float | None, seed: int,
               name: str | None = None) -> Course:
    """The course ``course new`` makes (``density`` None: the kind's own)."""
    if kind == "random":
        return random_course(rows, cols, 0.2 if density is None else density, seed, name=name)
    if kind not in NEW_COURSE_KINDS:
        raise CourseError(f"unknown course kind {kind!r}: one of {', '.join(NEW_COURSE_KINDS)}")
    if rows != cols:
        raise CourseError(f"a {kind} course is square: --rows and --cols must be equal, "
                          f"got {rows} and {cols}")
    if kind in ("spiral", "maze"):
        if density is not None:
            raise CourseError(f"a {kind} course has no --density: its walls are all it has")
        return spiral_course(rows, name=name) if kind == "spiral" else maze_course(rows, seed, name=name)
    make = room_course if kind == "room" else u_trap_course
    return make(rows, seed, density=0.1 if density is None else density, name=name)


def cmd_course_new(args: argparse.Namespace) -> int:
    """``gridcourier course new``: a seeded solvable course, random or deceptive."""
    course = new_course(args.kind, args.rows, args.cols, args.density, args.seed, name=args.name)
    if args.out:
        save_course(args.out, course)
    else:
        sys.stdout.write(render_map(course) if args.text else course_json(course))
    return 0


def cmd_course_show(args: argparse.Namespace) -> int:
    """``gridcourier course show``: draw a course, with a plan's path when one is given."""
    course = load_course(args.course)
    cells: list[Cell] = []
    if args.plan:
        plan = load_plan(args.plan)
        cells = directions_to_cells(plan.start_on(course), plan.directions)
    if args.json:
        print(json.dumps({"course": course.to_dict(), "path": [list(c) for c in cells]}))
    else:
        sys.stdout.write(render_map(course, cells))
    return 0


def _origin(text: str | None) -> tuple[float, float, float]:
    if text is None:
        return (0.0, 0.0, 0.0)
    parts = text.split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) not in (2, 3):
        raise MapError(f"--origin must be X,Y or X,Y,YAW in metres and radians, got {text!r:.40}")
    return (values[0], values[1], values[2] if len(values) == 3 else 0.0)


def cmd_course_import(args: argparse.Namespace) -> int:
    """``gridcourier course import``: a floor plan becomes a course (with its places)."""
    from pathlib import Path

    from gridcourier.rl.floorplan import import_map, read_places_file

    places = read_places_file(args.places) if args.places else None
    report = import_map(args.map, cell_m=args.cell, robot_radius_m=args.robot_radius, margin_m=args.margin,
                        clearance_m=args.clearance, resolution_m=args.resolution, origin=_origin(args.origin),
                        places=places,
                        source=args.source, destination=args.destination, name=args.name,
                        course_dir=Path(args.out).parent)
    course = require_solvable(report.course)
    save_course(args.out, course)
    summary = report.summary()
    if report.unreachable:
        shown = ", ".join(repr(name) for name in report.unreachable[:8])
        more = f" and {len(report.unreachable) - 8} more" if len(report.unreachable) > 8 else ""
        print(f"gridcourier: warning: {len(report.unreachable)} places cannot be reached from the source "
              f"{list(course.source)}: {shown}{more} (a door narrower than the robot and its margin? a "
              "smaller --robot-radius, --margin or --cell may open it)", file=sys.stderr)
    if args.json:
        print(json.dumps(summary | {"out": args.out}))
    else:
        print(f"{args.map}: {course.rows}x{course.cols} cells of {args.cell:g} m, {summary['free']} free, "
              f"{len(course.places)} places -> {args.out}", file=sys.stderr)
    return 0
