"""The ``gridcourier`` command: one parser, subcommands loaded only when run.

Parsing needs nothing beyond the standard library, so ``gridcourier --help`` and the runtime's
commands work on a Pi that has neither numpy, torch nor textual installed.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Callable, Sequence
from typing import NoReturn

from gridcourier import __version__
from gridcourier.errors import GridcourierError, NetworkError

#: ``course new --kind`` (``gridcourier.rl.cli.NEW_COURSE_KINDS``; a test keeps them equal)
COURSE_KINDS = ("random", "spiral", "maze", "room", "u-trap")

Handler = Callable[[argparse.Namespace], int]

#: Optional third-party packages, with the extra that installs each.
OPTIONAL_PACKAGES = {"numpy": "rl", "PIL": "rl", "torch": "dqn", "textual": "console", "pigpio": "all",
                     "aiomqtt": "all", "httpx": "all", "starlette": "server", "uvicorn": "server",
                     "amqtt": "demo", "lgpio": "lgpio"}

#: Wiring faults the simulator can be built with (runtime.hardware.sim.WIRING_FAULTS; listed here so the
#: parser needs nothing beyond the standard library).
SIM_FAULTS = ("swapped-motor-left", "swapped-motor-right", "swapped-encoders", "dead-encoder-left",
              "dead-encoder-right", "disconnected-motor-left", "disconnected-motor-right", "gyro-upside-down")

#: Exit status for bad input (arguments, files, courses, plans).
EXIT_USAGE = 2

#: Exit status when a broker or server could not be reached or refused the request.
EXIT_NETWORK = 3

#: Options that fall back to the environment the console reads, on every command that has them
#: (a flag wins over the variable, the variable over a configuration file).
ENV_OPTIONS = {"mqtt": "GRIDCOURIER_MQTT", "robot": "GRIDCOURIER_ROBOT", "jsonblob": "GRIDCOURIER_JSONBLOB",
               "key_file": "GRIDCOURIER_KEY_FILE"}


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr and exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def _lazy(target: str) -> Handler:
    """A handler that imports ``module:function`` only when the subcommand runs."""

    def run(args: argparse.Namespace) -> int:
        module_name, func_name = target.split(":")
        handler: Handler = getattr(importlib.import_module(module_name), func_name)
        return handler(args)

    return run


def _add_course_commands(sub: argparse._SubParsersAction[_Parser]) -> None:
    course = sub.add_parser("course", help="make and show courses")
    course_sub = course.add_subparsers(dest="course_command", required=True, metavar="ACTION")
    new = course_sub.add_parser("new", help="generate a random solvable course")
    new.add_argument("--kind", choices=COURSE_KINDS, default="random",
                     help="random obstacles, or a deceptive course (square: --rows equal to --cols)")
    new.add_argument("--rows", type=int, required=True, help="number of rows")
    new.add_argument("--cols", type=int, required=True, help="number of columns")
    new.add_argument("--density", type=float,
                     help="share of cells blocked (0-0.9; random 0.2, room and u-trap 0.1 outside "
                          "their walls)")
    new.add_argument("--seed", type=int, default=0, help="random seed")
    new.add_argument("--name", help="course name")
    new.add_argument("--out", help="write here (.txt for a text map) instead of stdout")
    new.add_argument("--text", action="store_true", help="print a text map instead of JSON")
    new.set_defaults(handler=_lazy("gridcourier.rl.cli:cmd_course_new"))
    show = course_sub.add_parser("show", help="draw a course, with a plan's path if given")
    show.add_argument("course", metavar="COURSE", help="course file (JSON or text map)")
    show.add_argument("plan", metavar="PLAN", nargs="?", help="plan file whose path to draw")
    show.add_argument("--json", action="store_true", help="print the course and path as JSON")
    show.set_defaults(handler=_lazy("gridcourier.rl.cli:cmd_course_show"))
    imp = course_sub.add_parser("import", help="make a course from a floor plan (ROS map YAML, PGM or PNG)")
    imp.add_argument("map", metavar="MAP",
                     help="a map_server YAML, or a PGM/PNG image (then give --resolution)")
    imp.add_argument("--cell", type=float, required=True, metavar="METRES", help="side of one course cell")
    imp.add_argument("--robot-radius", type=float, default=0.0, metavar="METRES",
                     help="inflate obstacles by the robot's radius (default 0)")
    imp.add_argument("--margin", type=float, default=0.0, metavar="METRES",
                     help="and by this much more clearance (default 0)")
    imp.add_argument("--clearance", type=float, default=0.5, metavar="METRES",
                     help="routes keep this far from obstacles where there is room, at a cost that "
                          "falls off with distance (default 0.5; 0: the shortest routes)")
    imp.add_argument("--out", required=True, metavar="COURSE", help="write the course here (JSON)")
    imp.add_argument("--resolution", type=float, metavar="METRES", help="metres per pixel of a bare image")
    imp.add_argument("--origin", metavar="X,Y,YAW", help="a bare image's lower-left pose (default 0,0,0)")
    imp.add_argument("--places", metavar="FILE", help="named places (JSON or TOML): metres or cells")
    imp.add_argument("--source", metavar="WHERE", help="start: a place or ROW,COL (default: near the origin)")
    imp.add_argument("--destination", metavar="WHERE",
                     help="goal: a place or ROW,COL (default: the free cell farthest from the start)")
    imp.add_argument("--name", help="course name (default: the map's file name)")
    imp.add_argument("--json", action="store_true", help="print a one-object summary")
    imp.set_defaults(handler=_lazy("gridcourier.rl.cli:cmd_course_import"))
    export = course_sub.add_parser("export", help="draw a course (its floor plan too) as PNG or SVG")
    export.add_argument("course", metavar="COURSE", help="course file")
    export.add_argument("out", metavar="OUT", help="picture to write: .png or .svg")
    export.add_argument("--plan", metavar="PLAN", help="draw this plan's route")
    export.add_argument("--stops", metavar="WHERE,WHERE,...", help="mark these stops (places or ROW,COL)")
    export.add_argument("--job", metavar="JOB",
                        help="draw a job's legs and stops (a file from deliver --out)")
    export.add_argument("--trail", metavar="FILE",
                        help="draw a driven trail: a JSON list of [row, col] cells or [x, y] poses")
    export.add_argument("--json", action="store_true", help="print a one-object summary")
    export.set_defaults(handler=_lazy("gridcourier.console.cli:cmd_course_export"))


def _add_train_commands(sub: argparse._SubParsersAction[_Parser]) -> None:
    train = sub.add_parser("train", help="learn a path with Q-learning or DQN and write the plan")
    train.add_argument("course", metavar="COURSE", help="course file (JSON or text map)")
    train.add_argument("--algo", choices=("q", "dqn"), required=True, help="learner")
    train.add_argument("--seed", type=int, default=0, help="random seed")
    train.add_argument("--out", metavar="PLAN.json", help="write the plan here (else stdout)")
    train.add_argument("--model", metavar="PATH", help="save the trained model here")
    train.add_argument("--json", action="store_true", help="print a one-object summary")
    train.add_argument("--robot", metavar="ID", help="robot id to put in the plan")
    train.add_argument("--max-steps", type=int, help="budget of environment steps")
    train.add_argument("--progress", action="store_true", help="report progress on stderr")
    train.add_argument("--from", dest="start", metavar="WHERE",
                       help="start here: a place name or ROW,COL (default: the course's source)")
    train.add_argument("--to", dest="goal", metavar="WHERE",
                       help="end here: a place name or ROW,COL (default: the course's destination)")
    train.set_defaults(handler=_lazy("gridcourier.rl.cli:cmd_train"))
    path = sub.add_parser("path", help="re-derive the plan from a saved model, without training")
    path.add_argument("model", metavar="MODEL", help="model file written by train --model")
    path.add_argument("--out", metavar="PLAN.json", help="write the plan here (else stdout)")
    path.add_argument("--robot", metavar="ID", help="robot id to put in the plan")
    path.add_argument("--json", action="store_true", help="print a one-object summary")
    path.set_defaults(handler=_lazy("gridcourier.rl.cli:cmd_path"))


def _heading(text: str) -> object:
    from gridcourier.grid import Direction

    try:
        return Direction.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


def _add_robot_commands(sub: argparse._SubParsersAction[_Parser]) -> None:
    decode = sub.add_parser("decode", help="print the robot moves of a plan, one per line")
    decode.add_argument("plan", metavar="PLAN",
                        help="plan file (the paper's {\"array\": [...]} or a full plan)")
    decode.add_argument("--heading", type=_heading,
                        help="robot heading at the start: 0-3 or left/up/right/down")
    decode.set_defaults(handler=_lazy("gridcourier.runtime.cli:cmd_decode"))
    drive = sub.add_parser("drive", help="drive one plan on the simulated robot, no network")
    drive.add_argument("plan", metavar="PLAN", help="plan file")
    drive.add_argument("--course", metavar="COURSE", help="start at this course's source and check the plan")
    drive.add_argument("--backend", choices=("sim",), default="sim", help="robot backend (sim only)")
    drive.add_argument("--seed", type=int, default=0, help="simulator seed (motor imbalance, noise)")
    drive.add_argument("--no-pid", action="store_true", help="drive open loop, without the PID")
    drive.add_argument("--speed", type=float, metavar="FACTOR", help="scale cruise and turn speeds")
    drive.add_argument("--heading", type=_heading, help="robot heading at the start")
    drive.add_argument("--sensors", metavar="LIST", default="gyro,lines",
                       help="optional sensors to drive with: a comma-separated subset of gyro,lines,range, "
                            "or none (the encoders are always used; default gyro,lines)")
    drive.add_argument("--sim-obstacles", type=int, metavar="N",
                       help="N people or objects appear 0.3-2 m ahead of the robot at random moments and "
                            "clear again (needs a course)")
    drive.add_argument("--sim-people", type=int, metavar="N",
                       help="N people walk across the robot's way 0.3-2 m ahead, from 1-2 m to a side, at "
                            "0.8-1.4 m/s (needs a course)")
    drive.add_argument("--floor", choices=("default", "calibrated", "carpet"), default="default",
                       help="the simulated floor's turn slip and rolling (default: as hard as a real one)")
    drive.add_argument("--json", action="store_true", help="print one JSON object")
    drive.set_defaults(handler=_lazy("gridcourier.launch.drive:cmd_drive"))
    service = sub.add_parser("runtime", help="the robot service (plans over MQTT or jsonblob)")
    service.add_argument("--config", metavar="FILE", help="TOML configuration")
    service.add_argument("--backend", choices=("sim", "pigpio", "lgpio", "auto"),
                         help="robot backend (default: sim; auto: lgpio on a Pi 5 or without pigpiod)")
    service.add_argument("--mqtt", metavar="URL", help="broker, mqtt://[user:pass@]host[:port]")
    service.add_argument("--robot", metavar="ID", help="robot id")
    service.add_argument("--course", metavar="COURSE",
                         help="the robot's own course (JSON): it starts on its source; plans must stay on it")
    service.add_argument("--jsonblob", metavar="URL", help="poll this jsonblob-style URL for plans")
    service.add_argument("--state-file", metavar="PATH",
                         help="crash-safe state: last cell, heading, progress")
    service.add_argument("--key-file", metavar="PATH", help="accept only plans signed with this key")
    service.add_argument("--mqtt-password-file", metavar="PATH",
                         help="the broker password, from a file of its own (a systemd credential)")
    service.add_argument("--vda5050", metavar="MANUFACTURER/SERIAL",
                         help="also take VDA 5050 v2.1 orders on uagv/v2/MANUFACTURER/SERIAL/... (needs "
                              "--mqtt and --course)")
    service.set_defaults(handler=_lazy("gridcourier.launch.robot:cmd_runtime"))
    for name, help_text in (("calibrate", "measure ticks per cell and per turn, the deadband and top speed"),
                            ("doctor", "wiring self-test: each motor each way, the encoders, the e-stop")):
        tool = sub.add_parser(name, help=help_text)
        tool.add_argument("--backend", choices=("sim", "pigpio", "lgpio", "auto"),
                          help="robot backend (default: the configuration's)")
        tool.add_argument("--config", metavar="FILE", help="TOML configuration (the wiring and calibration)")
        tool.add_argument("--json", action="store_true", help="print one JSON object")
        tool.add_argument("--yes", action="store_true", help="no prompts (the simulator, scripts)")
        tool.add_argument("--seed", type=int, default=0, help="simulator seed (motor imbalance, noise)")
        tool.add_argument("--sim-fault", choices=SIM_FAULTS, help="on the simulator: wire it wrong, this way")
        if name == "calibrate":
            tool.add_argument("--write", action="store_true", help="save the result into --config FILE")
            tool.add_argument("--cell-m", type=float, metavar="METRES",
                              help="a cell's side, so distances can be answered in metres")
        tool.set_defaults(handler=_lazy(f"gridcourier.launch.tools:cmd_{name}"))
    readdress = sub.add_parser("range-address", help="give a TF-Luna range sensor its own I2C address "
                                                       "(one on the bus at a time)")
    readdress.add_argument("--to", required=True, metavar="ADDR", help="its new address (0x11 front, 0x12 "
                                                                      "left, 0x13 right by default)")
    readdress.add_argument("--from", dest="old", default="0x10", metavar="ADDR",
                           help="where it answers now (default: the factory's 0x10)")
    readdress.add_argument("--bus", type=int, metavar="N", help="the I2C bus (default: [sensors] range_bus)")
    readdress.add_argument("--backend", choices=("sim", "pigpio", "lgpio", "auto"),
                           help="robot backend (default: the configuration's)")
    readdress.add_argument("--config", metavar="FILE", help="TOML configuration (the backend's daemon)")
    readdress.add_argument("--json", action="store_true", help="print one JSON object")
    readdress.set_defaults(handler=_lazy("gridcourier.launch.tools:cmd_range_address"))
    off = sub.add_parser("motors-off", help="zero every motor pin on the configured backend (ExecStopPost)")
    off.add_argument("--config", metavar="FILE", help="TOML configuration (the backend and the wiring)")
    off.add_argument("--backend", choices=("sim", "pigpio", "lgpio", "auto"), help="override the backend")
    off.add_argument("--json", action="store_true", help="print one JSON object")
    off.set_defaults(handler=_lazy("gridcourier.launch.robot:cmd_motors_off"))


def _add_server_commands(sub: argparse._SubParsersAction[_Parser]) -> None:
    publish = sub.add_parser("publish", help="publish a plan to a robot over MQTT and/or a blob server")
    publish.add_argument("plan", metavar="PLAN", help="plan file")
    publish.add_argument("--course", metavar="COURSE", help="check the plan against this course")
    publish.add_argument("--mqtt", metavar="URL", help="broker, mqtt://[user:pass@]host[:port]")
    publish.add_argument("--robot", metavar="ID", help="robot id (default: the plan's, else courier-1)")
    publish.add_argument("--jsonblob", metavar="URL",
                         help="POST to a .../api/jsonBlob collection or PUT to a blob URL "
                              "(write token from $GRIDCOURIER_BLOB_TOKEN)")
    publish.add_argument("--key-file", metavar="PATH", help="sign the plan with this key (HMAC-SHA256)")
    publish.set_defaults(handler=_lazy("gridcourier.console.cli:cmd_publish"))
    cmd = sub.add_parser("cmd", help="send stop, estop or resume, a job's confirm or cancel, or where a "
                                     "robot is (relocate) (MQTT)")
    cmd.add_argument("command", choices=("stop", "estop", "resume", "confirm", "cancel", "relocate"),
                     help="what the robot should do")
    cmd.add_argument("--mqtt", metavar="URL", help="broker, mqtt[s]://[user:pass@]host[:port] (required)")
    cmd.add_argument("--robot", metavar="ID", help="robot id (default courier-1)")
    cmd.add_argument("--job", metavar="ID", help="confirm/cancel: only if this is the robot's current job")
    cmd.add_argument("--stop", type=int, metavar="N",
                     help="confirm: only if the job waits at stop N (0-based)")
    cmd.add_argument("--at", metavar="WHERE", help="relocate: where the robot is, a place of its course or "
                     "ROW,COL (with range sensors: near there; it turns once and finds itself)")
    cmd.add_argument("--heading", metavar="DIR", help="relocate: the way it faces, left/up/right/down "
                     "(needed without range sensors)")
    cmd.add_argument("--radius", type=float, metavar="METRES",
                     help="relocate: how far from --at it may be (default 1; 0: exactly there)")
    cmd.add_argument("--timeout", type=float, metavar="SECONDS",
                     help="how long to wait for the robot's answer (default 5; relocate: 60, to its end); "
                          "exit 0 only if it took the command (relocate: found itself), 1 if it refused, "
                          "3 if nobody answered")
    deliver = sub.add_parser("deliver", help="plan a delivery of stops on a course and send it to a robot")
    deliver.add_argument("course", metavar="COURSE", nargs="?",
                         help="course file (its places name the stops); not with --job")
    deliver.add_argument("--stops", metavar="WHERE,WHERE,...",
                         help="stops in order: place names or ROW,COL cells (required unless --job)")
    deliver.add_argument("--wait", metavar="confirm|SECONDS[,...]",
                         help="at each stop: wait for a confirm command (default) or this many seconds; "
                              "one for every stop, or one per stop (confirm,10,0); with --fleet the "
                              "default is 0 (the robot goes on)")
    deliver.add_argument("--job", metavar="JOB.json",
                         help="send this prepared job (from deliver --out) instead of learning one")
    deliver.add_argument("--mqtt", metavar="URL",
                         help="broker, mqtt[s]://[user:pass@]host[:port] (required unless --out)")
    deliver.add_argument("--robot", metavar="ID", help="robot id (default courier-1)")
    deliver.add_argument("--fleet", metavar="NAME",
                         help="give the delivery to this fleet coordinator (fleet serve --name; usually "
                              "fleet), which picks the robot: two stops, a pickup then a drop-off")
    deliver.add_argument("--out", metavar="JOB.json", help="also write the job here (without --mqtt: only)")
    deliver.add_argument("--from", dest="start", metavar="WHERE",
                         help="where the robot is (default: its retained state, else the course's source)")
    deliver.add_argument("--algo", choices=("q", "dqn"), default="q", help="learner for the legs")
    deliver.add_argument("--seed", type=int, default=0, help="random seed")
    deliver.add_argument("--key-file", metavar="PATH", help="sign the job with this key (HMAC-SHA256)")
    deliver.add_argument("--follow", action="store_true",
                         help="stay until the job ends, printing each of its events as a JSON line")
    deliver.add_argument("--timeout", type=float, default=3600.0, help="seconds --follow waits at most")
    deliver.add_argument("--json", action="store_true", help="print a one-object summary")
    deliver.set_defaults(handler=_lazy("gridcourier.console.cli:cmd_deliver"))
    cmd.set_defaults(handler=_lazy("gridcourier.console.cli:cmd_robot_command"))
    forget = sub.add_parser("forget", help="clear a removed robot's retained topics (Home Assistant too)")
    forget.add_argument("--mqtt", metavar="URL", help="broker, mqtt[s]://[user:pass@]host[:port] (required)")
    forget.add_argument("--robot", metavar="ID", help="the robot to forget (required)")
    forget.set_defaults(handler=_lazy("gridcourier.console.cli:cmd_forget"))
    console = sub.add_parser("console", help="the operator console: edit, train, publish, watch (Textual)")
    console.add_argument("course", metavar="COURSE", nargs="?", help="course file (default: a sample)")
    console.add_argument("--mqtt", metavar="URL", help="broker, mqtt[s]://[user:pass@]host[:port] "
                         "(else $GRIDCOURIER_MQTT or the config file)")
    console.add_argument("--robot", metavar="ID", help="robot to publish to and watch")
    console.add_argument("--fleet", metavar="NAME",
                         help="give new jobs (a pickup and a drop-off) to this fleet coordinator, which "
                              "picks the robot (fleet serve --name; usually fleet)")
    console.add_argument("--jsonblob", metavar="URL", help="jsonblob collection or blob URL")
    console.add_argument("--web", action="store_true",
                         help="serve the console to browsers (textual-serve) instead of this terminal")
    console.add_argument("--host", default="127.0.0.1", help="with --web: address to listen on")
    console.add_argument("--port", type=int, default=8000, help="with --web: port to listen on")
    console.add_argument("--allow-host", action="append", metavar="NAME",
                         help="with --web: another name the browser may reach it by (repeatable)")
    console.add_argument("--max-sessions", type=int, metavar="N",
                         help="with --web: consoles open at once, at most (default 4)")
    console.set_defaults(handler=_lazy("gridcourier.console.cli:cmd_console"))
    demo = sub.add_parser("demo", help="all on this machine: broker, blob server, simulated robot, console")
    demo.add_argument("course", metavar="COURSE", nargs="?", help="course (default: examples/warehouse.txt)")
    demo.add_argument("--mqtt", metavar="URL", help="use this broker instead of the embedded one")
    demo.add_argument("--robots", type=int, default=1, help="simulated robots, courier-1..N (1-8)")
    demo.add_argument("--headless", action="store_true",
                      help="no console: train, publish, wait for arrival, print one JSON object")
    demo.add_argument("--algo", choices=("q", "dqn"), default="q", help="learner for --headless")
    demo.add_argument("--timeout", type=float, default=120.0, help="seconds --headless waits for arrival")
    demo.add_argument("--speed", type=float, default=1.0, metavar="FACTOR",
                      help="scale the simulated robots' cruise and turn speeds (0.1-3)")
    demo.set_defaults(handler=_lazy("gridcourier.launch.demo:cmd_demo"))
    blob = sub.add_parser("blob-server", help="a jsonblob.com-compatible server with SQLite storage")
    blob.add_argument("--host", default="127.0.0.1", help="address to listen on")
    blob.add_argument("--port", type=int, default=8080, help="port to listen on")
    blob.add_argument("--db", default="gridcourier-blobs.sqlite3", help="SQLite file (':memory:' for none)")
    blob.add_argument("--token-file", metavar="PATH",
                      help="require this write token for POST, PUT and DELETE (or $GRIDCOURIER_BLOB_TOKEN)")
    blob.add_argument("--max-bytes", type=int, default=1_000_000, help="largest blob accepted")
    blob.add_argument("--base-url", metavar="URL",
                      help="public address for Location headers (default http://HOST:PORT)")
    blob.add_argument("--cors-origin", metavar="ORIGINS",
                      help="origins browsers may call from, comma-separated ('' for none; default * with "
                           "a write token, none without)")
    blob.add_argument("--max-blobs", type=int, default=1000, help="most blobs stored (default 1000)")
    blob.add_argument("--max-total-bytes", type=int, default=200_000_000,
                      help="most bytes stored in all (default 200 MB)")
    blob.set_defaults(handler=_lazy("gridcourier.hub.blob_server:cmd_blob_server"))
    cluster = sub.add_parser("cluster", help="a clustered broker on this machine: NATS nodes, MQTT on each")
    cluster.add_argument("--nodes", type=int, default=3, help="how many nodes (default 3)")
    cluster.add_argument("--dir", required=True,
                         help="where the nodes keep their configs, logs and JetStream")
    cluster.add_argument("--json", action="store_true", help="print one JSON object with the MQTT URLs")
    cluster.set_defaults(handler=_lazy("gridcourier.hub.cluster:cmd_cluster"))
    completion = sub.add_parser("completion", help="print a shell completion script (bash, zsh, fish)")
    completion.add_argument("shell", choices=("bash", "zsh", "fish"), help="the shell")
    completion.set_defaults(handler=_lazy("gridcourier.launch.completion:cmd_completion"))


def _add_fleet_commands(sub: argparse._SubParsersAction[_Parser]) -> None:
    fleet = sub.add_parser("fleet", help="plan many robots on one map at once")
    fleet_sub = fleet.add_subparsers(dest="fleet_command", required=True, metavar="ACTION")
    solve = fleet_sub.add_parser("solve", help="collision-free paths for every robot (LaCAM and LNS, or CBS)")
    solve.add_argument("map", help="a course (JSON or text map) or a MovingAI .map file")
    who = solve.add_mutually_exclusive_group(required=True)
    who.add_argument("--scen", help="a MovingAI .scen file (with --agents: its first N robots)")
    who.add_argument("--robots", help='JSON [{"id": ..., "start": [row, col], "goal": [row, col]}, ...]')
    solve.add_argument("--agents", type=int, help="how many robots of --scen")
    solve.add_argument("--time-limit", type=float, default=10.0,
                       help="seconds in all (default 10): the first solution, then improving it")
    solve.add_argument("--optimal", action="store_true",
                       help="the least sum of costs, proven (conflict-based search; a few robots)")
    solve.add_argument("--no-rotations", action="store_true",
                       help="no cycle of robots moving into each other's cells (plans robots will drive)")
    solve.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    solve.add_argument("--out", required=True, help="where to write PATHS.json")
    solve.add_argument("--json", action="store_true", help="print a JSON summary")
    solve.set_defaults(handler=_needs_agents(_lazy("gridcourier.fleet.cli:cmd_fleet_solve")))
    show = fleet_sub.add_parser("show", help="a fleet solution on its map, stepping through time (Textual)")
    show.add_argument("map", help="the map the solution was planned on")
    show.add_argument("paths", help="PATHS.json from fleet solve")
    show.set_defaults(handler=_lazy("gridcourier.console.cli:cmd_fleet_show"))
    watch = fleet_sub.add_parser("watch", help="a fleet coordinator's robots, live, on the map (Textual)")
    watch.add_argument("map", help="the coordinator's course: JSON, text map or MovingAI .map")
    watch.add_argument("--mqtt", help="broker URL (default: GRIDCOURIER_MQTT)")
    watch.add_argument("--fleet", default="fleet", help="the coordinator's name (default fleet)")
    watch.add_argument("--ca-file", help="CA certificate for mqtts://")
    watch.set_defaults(handler=_lazy("gridcourier.console.cli:cmd_fleet_watch"))
    scen = fleet_sub.add_parser("scen", help="a MovingAI .scen of random starts and goals for a map")
    scen.add_argument("map", help="a course (JSON or text map) or a MovingAI .map file")
    scen.add_argument("--agents", type=int, required=True, help="how many robots")
    scen.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    scen.add_argument("--out", required=True, help="where to write the .scen")
    scen.add_argument("--json", action="store_true", help="print a JSON summary")
    scen.set_defaults(handler=_lazy("gridcourier.fleet.cli:cmd_fleet_scen"))
    _add_fleet_service_commands(fleet_sub)


def _add_fleet_service_commands(fleet_sub: argparse._SubParsersAction[_Parser]) -> None:
    serve = fleet_sub.add_parser("serve", help="the fleet coordinator: releases moves so robots never meet")
    serve.add_argument("--mqtt", required=True, help="broker URL, mqtt://host:1883 or mqtts://...")
    serve.add_argument("--course", required=True, help="the course: JSON, text map or MovingAI .map")
    serve.add_argument("--state", help="crash-safe state file (kept across restarts)")
    serve.add_argument("--name", default="fleet", help="the coordinator's name in its topics (default fleet)")
    serve.add_argument("--robot-prefix", help="take part only robots whose id starts with this")
    serve.add_argument("--lookahead", type=int, default=4, help="plan steps ahead of the robots (default 4)")
    serve.add_argument("--quarter-turn-steps", type=int, default=1,
                       help="plan steps a quarter turn takes (default 1)")
    serve.add_argument("--key", help="sign releases with this key file (robots that take only signed plans)")
    serve.add_argument("--ca-file", help="CA certificate for mqtts://")
    serve.add_argument("--failover", action="store_true",
                       help="one of several coordinators of this fleet (one per host): serve while "
                            "holding the lease on the broker, stand by otherwise")
    serve.add_argument("--instance", help="this coordinator's name in the lease (default: the host's "
                                          "name and a few random characters)")
    serve.add_argument("--lease", type=float, default=3.0, metavar="SECONDS",
                       help="with --failover: a standby takes over after this long without a renewal "
                            "(default 3; at once when the holder's connection dies)")
    serve.add_argument("--vda5050", action="append", metavar="MANUFACTURER/SERIAL",
                       help="also drive this VDA 5050 vehicle by orders (repeat for more; the course "
                            "must be a named JSON course: its name is the mapId)")
    serve.set_defaults(handler=_lazy("gridcourier.coordinator.cli:cmd_fleet_serve"))
    sim = fleet_sub.add_parser("sim", help="the coordinator and N simulated robots through a real broker")
    sim.add_argument("map", help="a course (JSON or text map) or a MovingAI .map file")
    sim.add_argument("--robots", type=int, required=True, help="how many robots")
    until = sim.add_mutually_exclusive_group(required=True)
    until.add_argument("--tasks", type=int, help="random tasks to do (the run ends when all are done)")
    until.add_argument("--steps", type=int, help="ticks to run, tasks without end")
    sim.add_argument("--delay-p", type=float, default=0.0, help="each tick, the chance a robot is delayed")
    sim.add_argument("--delay-max", type=int, default=1, help=
                     "a delay lasts 1 to this many ticks (default 1)")
    sim.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    sim.add_argument("--mqtt", help="broker URL (default: an embedded broker)")
    sim.add_argument("--robot-prefix", default="robot", help="robot ids are PREFIX-1..N (default robot)")
    sim.add_argument("--runtime", choices=("kinematic", "full"), default="kinematic",
                     help="kinematic robots (default), or the real runtime on the simulator backend")
    sim.add_argument("--json", action="store_true", help="print one JSON object")
    sim.set_defaults(handler=_lazy("gridcourier.launch.fleet_sim:cmd_fleet_sim"))


def _needs_agents(handler: Handler) -> Handler:
    """``--scen`` needs ``--agents``; ``--robots`` takes none."""

    def run(args: argparse.Namespace) -> int:
        if args.scen is not None and args.agents is None:
            print("gridcourier fleet solve: error: --scen needs --agents N", file=sys.stderr)
            return EXIT_USAGE
        if args.robots is not None and args.agents is not None:
            print("gridcourier fleet solve: error: --agents goes with --scen, not --robots", file=sys.stderr)
            return EXIT_USAGE
        return handler(args)

    return run


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser."""
    parser = _Parser(prog="gridcourier",
                     description="Plan grid courses with Q-learning or DQN and drive a robot along them.")
    parser.add_argument("--version", action="version", version=f"gridcourier {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND",
                                parser_class=_Parser)
    _add_train_commands(sub)
    _add_course_commands(sub)
    _add_robot_commands(sub)
    _add_server_commands(sub)
    _add_fleet_commands(sub)
    parser.add_argument("-q", "--quiet", action="store_true", help="errors only")
    _verbosity_after(sub)
    return parser


def _verbosity_after(sub: argparse._SubParsersAction[_Parser]) -> None:
    """``-v`` and ``-q`` after the subcommand too (``gridcourier runtime -v``), on every level."""
    for child in sub.choices.values():
        child.add_argument("-v", "--verbose", action="count", default=0, dest="verbose_after",
                           help="more logging (-vv: debug)")
        child.add_argument("-q", "--quiet", action="store_true", dest="quiet_after", help="errors only")
        for action in child._actions:
            if isinstance(action, argparse._SubParsersAction):
                _verbosity_after(action)


def _journal() -> bool:
    """Whether standard error is systemd's journal (``JOURNAL_STREAM`` names its device and inode)."""
    stream = os.environ.get("JOURNAL_STREAM", "")
    try:
        device, inode = (int(part) for part in stream.split(":"))
        info = os.fstat(sys.stderr.fileno())
    except (ValueError, OSError, AttributeError):
        return False
    return (info.st_dev, info.st_ino) == (device, inode)


def _set_up_logging(args: argparse.Namespace) -> None:
    """Warnings by default, ``-v`` info, ``-vv`` debug, ``-q`` errors only. Into the journal: no
    timestamp of our own (the journal has one) and info by default, so a service's news is there;
    ``gridcourier runtime`` gives its info by default in a terminal too."""
    journal = _journal()
    # a service says what it is doing (connected, ready, each plan) by default, as in the journal
    service = getattr(args, "command", None) == "runtime"
    verbose = args.verbose + getattr(args, "verbose_after", 0) + (1 if journal or service else 0)
    quiet = args.quiet or getattr(args, "quiet_after", False)
    if quiet:
        level = logging.ERROR
    else:
        level = logging.DEBUG if verbose > 1 else logging.INFO if verbose else logging.WARNING
    fmt = "%(levelname)s %(name)s: %(message)s"
    logging.basicConfig(level=level, format=fmt if journal else "%(asctime)s " + fmt)


def _from_environment(args: argparse.Namespace) -> None:
    """Fill ``--mqtt``, ``--robot``, ``--jsonblob`` and ``--key-file`` left out from ``ENV_OPTIONS``."""
    for name, variable in ENV_OPTIONS.items():
        if hasattr(args, name) and getattr(args, name) is None and os.environ.get(variable):
            setattr(args, name, os.environ[variable])


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``gridcourier`` command; return its exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    _set_up_logging(args)
    _from_environment(args)
    try:
        return int(args.handler(args))
    except NetworkError as exc:
        print(f"gridcourier: error: {exc}", file=sys.stderr)
        return EXIT_NETWORK
    except GridcourierError as exc:
        print(f"gridcourier: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except ModuleNotFoundError as exc:
        missing = (exc.name or "").split(".")[0]
        if missing not in OPTIONAL_PACKAGES:
            raise
        print(f"gridcourier: error: this command needs {missing}, which is not installed "
              f"(pip install 'gridcourier[{OPTIONAL_PACKAGES[missing]}]')", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"gridcourier: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("gridcourier: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
