"""Home Assistant MQTT discovery: the robot appears on a dashboard, as one device, with no setup.

On each connection the robot publishes one retained device config (Home Assistant's device-based
discovery, 2024.11 and later) on ``homeassistant/device/<node>/config``: the device, the
``origin`` (this software) and the availability once, and its entities as ``components``:

- state (idle, driving, stopped, estop, fault, lost) and heading (left, up, right, down) as enum
  sensors with their ``options``;
- move and moves (move i of n), the cell, the plan, and a fault problem sensor, from ``state``;
- each side's speed (encoder ticks per second) and PID error, from ``telemetry``, as numeric
  sensors with a unit and ``state_class: measurement`` for dashboards and long-term statistics.

Entities get ``default_entity_id`` (the ``object_id`` it replaced stopped working in Home Assistant
2026.4). Ids: Home Assistant takes ``[a-zA-Z0-9_-]`` in a node id and lowercase letters, digits and
underscores in an entity id; robot ids allow more, so :func:`node_id` maps each robot id to a node
id that no other robot id maps to. Device identifiers carry an install id as well, so two robots
that both keep the default robot id on one Home Assistant stay two devices.

The per-entity configs of earlier versions (``homeassistant/<component>/<node>/<entity>/config``)
are cleared with empty retained messages, so an upgraded robot does not appear twice;
:func:`removal_messages` gives the empty retained message that removes a robot's device.
"""

from __future__ import annotations

import hashlib
import json
import socket
from pathlib import Path

from gridcourier import __version__
from gridcourier.homeassistant import device_topic, entity_id, legacy_topics, node_id, retained_topics
from gridcourier.protocol import STATES, topic

__all__ = ["discovery_messages", "entity_id", "install_id", "node_id", "removal_messages"]

ORIGIN = {"name": "gridcourier", "sw_version": __version__,
          "support_url": "https://github.com/gridcourier/gridcourier"}

HEADINGS = ("left", "up", "right", "down")

#: key -> (platform, name, source topic, value template, extra config)
COMPONENTS: dict[str, tuple[str, str, str, str, dict[str, object]]] = {
    "state": ("sensor", "State", "state", "{{ value_json.state }}",
              {"device_class": "enum", "options": list(STATES), "icon": "mdi:robot"}),
    "heading": ("sensor", "Heading", "state",
                "{{ ['left', 'up', 'right', 'down'][value_json.heading] if value_json.heading is "
                "not none else 'unknown' }}",
                {"device_class": "enum", "options": [*HEADINGS, "unknown"], "icon": "mdi:compass"}),
    "move": ("sensor", "Move", "state", "{{ value_json.move }}",
             {"state_class": "measurement", "icon": "mdi:routes"}),
    "moves": ("sensor", "Moves in plan", "state", "{{ value_json.moves }}",
              {"state_class": "measurement", "icon": "mdi:routes"}),
    "cell": ("sensor", "Cell", "state", "{{ value_json.cell | join(',') }}", {"icon": "mdi:grid"}),
    "plan": ("sensor", "Plan", "state", "{{ value_json.plan_id }}", {"icon": "mdi:map-marker-path"}),
    "fault": ("binary_sensor", "Fault", "state", "{{ 'ON' if value_json.fault else 'OFF' }}",
              {"device_class": "problem"}),
    "speed_left": ("sensor", "Left speed", "telemetry", "{{ value_json.speed_ticks_s[0] | round(1) }}",
                   {"unit_of_measurement": "ticks/s", "state_class": "measurement",
                    "icon": "mdi:speedometer"}),
    "speed_right": ("sensor", "Right speed", "telemetry", "{{ value_json.speed_ticks_s[1] | round(1) }}",
                    {"unit_of_measurement": "ticks/s", "state_class": "measurement",
                     "icon": "mdi:speedometer"}),
    "pid_error_left": ("sensor", "Left PID error", "telemetry", "{{ value_json.pid_error[0] | round(2) }}",
                       {"unit_of_measurement": "ticks/s", "state_class": "measurement"}),
    "pid_error_right": ("sensor", "Right PID error", "telemetry", "{{ value_json.pid_error[1] | round(2) }}",
                        {"unit_of_measurement": "ticks/s", "state_class": "measurement"}),
}

def install_id(machine_id: Path = Path("/etc/machine-id")) -> str:
    """Eight hex digits that tell this install from another: a hash of the machine id (never the
    id itself, which systemd asks not to expose), else of the host name."""
    try:
        seed = machine_id.read_text(encoding="ascii", errors="replace").strip()
    except OSError:
        seed = ""
    return hashlib.sha256(("gridcourier " + (seed or socket.gethostname())).encode()).hexdigest()[:8]


def device_config(robot_id: str, install: str) -> dict[str, object]:
    """The device config of ``robot_id`` (Home Assistant's device-based discovery schema)."""
    node = node_id(robot_id)
    components: dict[str, dict[str, object]] = {}
    for key, (platform, name, source, template, extra) in COMPONENTS.items():
        components[key] = {"platform": platform, "name": name, "unique_id": f"{node}_{install}_{key}",
                           "default_entity_id": entity_id(platform, node, key),
                           "state_topic": topic(robot_id, source), "value_template": template, **extra}
    return {
        "device": {"identifiers": [f"{node}_{install}"], "name": f"gridcourier {robot_id}",
                   "manufacturer": "gridcourier", "model": "skid-steer courier", "sw_version": __version__},
        "origin": ORIGIN,
        "availability": [{"topic": topic(robot_id, "availability"), "payload_available": "online",
                          "payload_not_available": "offline"}],
        "qos": 1,
        "components": components,
    }


def discovery_messages(robot_id: str, prefix: str = "homeassistant", *,
                       install: str | None = None) -> list[tuple[str, str]]:
    """(topic, payload) to publish retained on connect: the device config, then an empty payload
    for each per-entity config an earlier version left (Home Assistant removes those entities)."""
    config = device_config(robot_id, install or install_id())
    return [(device_topic(robot_id, prefix), json.dumps(config)),
            *((t, "") for t in legacy_topics(robot_id, prefix))]


def removal_messages(robot_id: str, prefix: str = "homeassistant") -> list[tuple[str, str]]:
    """(topic, empty payload) for every retained topic ``robot_id`` left: published retained, they
    remove its device from Home Assistant and its last state, availability and plan from the broker."""
    return [(t, "") for t in retained_topics(robot_id, prefix)]
