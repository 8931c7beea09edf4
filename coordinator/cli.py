"""``gridcourier fleet serve``: the coordinator as a long-running service (systemd: gridcourier-fleet)."""

from __future__ import annotations

import argparse
import asyncio
import logging
from pathlib import Path

from gridcourier.coordinator.service import Coordinator, CoordinatorConfig
from gridcourier.fleet.instance import read_map
from gridcourier.mqtt_url import BrokerAddress
from gridcourier.signing import load_key

log = logging.getLogger(__name__)


def cmd_fleet_serve(args: argparse.Namespace) -> int:
    """Coordinate the robots on ``--course`` through the broker at ``--mqtt`` until stopped."""
    graph = read_map(args.course)
    address = BrokerAddress.parse(args.mqtt)
    config = CoordinatorConfig(name=args.name, robot_prefix=args.robot_prefix,
                               state_path=Path(args.state) if args.state else None,
                               lookahead=args.lookahead, quarter_turn_steps=args.quarter_turn_steps,
                               key=load_key(args.key) if args.key else None)
    coordinator = Coordinator(graph, config)
    log.info("coordinator %s on %s: %d free cells, %d robots known", args.name, address, graph.size,
             len(coordinator.core.names))
    try:
        asyncio.run(coordinator.run(address, address.tls_context(args.ca_file)))
    except KeyboardInterrupt:
        return 0
    return 0
