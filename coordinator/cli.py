"""``gridcourier fleet serve``: the coordinator as a long-running service (systemd: gridcourier-fleet)."""

from __future__ import annotations

import argparse
import asyncio
import logging
from pathlib import Path

from gridcourier.coordinator.failover import FailoverConfig, default_instance
from gridcourier.coordinator.service import Coordinator, CoordinatorConfig
from gridcourier.coordinator.vda import VdaFleet
from gridcourier.errors import CourseError, FleetError
from gridcourier.fleet.instance import Graph, read_map
from gridcourier.grid import MAX_COURSE_BYTES, Course
from gridcourier.mqtt_url import Brokers
from gridcourier.places import MapFrame
from gridcourier.protocol.vda5050 import DEFAULT_CELL_M
from gridcourier.signing import load_key
from gridcourier.untrusted import load_json_file

log = logging.getLogger(__name__)


def vda_fleet(course_path: str, graph: Graph, identities: list[str]) -> VdaFleet | None:
    """The VDA 5050 vehicles named by ``--vda5050``, on the course's map (its name is the ``mapId``)."""
    if not identities:
        return None
    data = load_json_file(course_path, "course", max_bytes=MAX_COURSE_BYTES, max_depth=4, error=FleetError)
    try:
        course = Course.from_dict(data)
    except CourseError as exc:
        raise FleetError(f"--vda5050 needs a course file (JSON): {exc}") from None
    if not course.name:
        raise FleetError("--vda5050 needs a course with a name: it is the map's mapId")
    frame = course.frame or MapFrame(cell_m=DEFAULT_CELL_M)
    return VdaFleet(graph, frame, course.name, identities)


def cmd_fleet_serve(args: argparse.Namespace) -> int:
    """Coordinate the robots on ``--course`` through the broker at ``--mqtt`` until stopped."""
    graph = read_map(args.course)
    address = Brokers.parse(args.mqtt)
    if args.instance and not args.failover:
        raise FleetError("--instance names a coordinator among several: it needs --failover")
    failover = FailoverConfig(instance=args.instance or default_instance(), lease_s=args.lease) \
        if args.failover else None
    config = CoordinatorConfig(name=args.name, robot_prefix=args.robot_prefix,
                               state_path=Path(args.state) if args.state else None,
                               lookahead=args.lookahead, quarter_turn_steps=args.quarter_turn_steps,
                               key=load_key(args.key) if args.key else None, failover=failover)
    coordinator = Coordinator(graph, config, vda=vda_fleet(args.course, graph, args.vda5050 or []))
    log.info("coordinator %s on %s: %d free cells, %d robots known%s", args.name, address, graph.size,
             len(coordinator.core.names),
             f"; instance {failover.instance}, standing by for the lease" if failover is not None else "")
    try:
        asyncio.run(coordinator.run(address, address.tls_context(args.ca_file)))
    except KeyboardInterrupt:
        return 0
    return 0
