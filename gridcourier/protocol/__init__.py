"""The wire contract between the console and the robot (stdlib only, versioned), in both directions.

::

    plans.py     console -> robot   the plan (the paper's direction array and its metadata),
                                    when it was made, loading plan files
    commands.py  console -> robot   commands, and the topic names both sides share
    fleet.py     coordinator -> robot  releases (moves a robot may drive); the coordinator's topics
    reports.py   robot -> console   telemetry, the retained state, events, availability

Everything is imported from here (``from gridcourier.protocol import Plan``); the modules only
keep each part short enough to read.
"""

from gridcourier.protocol.commands import (
    COMMANDS,
    EVENTS,
    MAX_MESSAGE_BYTES,
    TOPICS,
    Command,
    check_robot_id,
    topic,
)
from gridcourier.protocol.fleet import (
    FLEET_ROOT,
    FLEET_TOPICS,
    MAX_RELEASE_MOVES,
    Checkpoint,
    FleetRobot,
    FleetState,
    FleetTask,
    Lease,
    Release,
    fleet_topic,
)
from gridcourier.protocol.plans import (
    CONTENT_ID_PREFIX,
    MAX_CLOCK_SKEW_S,
    MAX_PLAN_BYTES,
    MAX_PLAN_COURSE_OBSTACLES,
    MAX_PLAN_DEPTH,
    MAX_PLAN_MOVES,
    PROTOCOL_VERSION,
    Plan,
    content_id,
    course_reference,
    digest_field,
    future_problem,
    load_document,
    load_plan,
    parse_time,
    utc_now_iso,
)
from gridcourier.protocol.reports import (
    AVAILABILITY,
    STATES,
    RobotEvent,
    RobotReport,
    RobotState,
    Telemetry,
    parse_robot_message,
)

__all__ = [
    "AVAILABILITY",
    "COMMANDS",
    "CONTENT_ID_PREFIX",
    "EVENTS",
    "FLEET_ROOT",
    "FLEET_TOPICS",
    "MAX_CLOCK_SKEW_S",
    "MAX_MESSAGE_BYTES",
    "MAX_PLAN_BYTES",
    "MAX_PLAN_COURSE_OBSTACLES",
    "MAX_PLAN_DEPTH",
    "MAX_PLAN_MOVES",
    "MAX_RELEASE_MOVES",
    "PROTOCOL_VERSION",
    "STATES",
    "TOPICS",
    "Checkpoint",
    "Command",
    "FleetRobot",
    "FleetState",
    "FleetTask",
    "Lease",
    "Plan",
    "Release",
    "RobotEvent",
    "RobotReport",
    "RobotState",
    "Telemetry",
    "check_robot_id",
    "content_id",
    "course_reference",
    "digest_field",
    "fleet_topic",
    "future_problem",
    "load_document",
    "load_plan",
    "parse_robot_message",
    "parse_time",
    "topic",
    "utc_now_iso",
]
