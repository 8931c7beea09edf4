"""Home Assistant MQTT discovery: the robot's sensors appear on a dashboard with no manual setup.

On each connection the robot publishes, retained, one config per entity under
``homeassistant/<component>/gridcourier_<robot>/<entity>/config``. Every entity reads the retained
``state`` topic and shares the ``availability`` topic, so it shows unavailable when the robot's
last will fires.
"""

from __future__ import annotations

import json

from gridcourier import __version__
from gridcourier.protocol import topic

#: (component, entity, name, value template, extra config)
ENTITIES: tuple[tuple[str, str, str, str, dict[str, object]], ...] = (
    ("sensor", "state", "State", "{{ value_json.state }}", {"icon": "mdi:robot"}),
    ("sensor", "cell", "Cell", "{{ value_json.cell | join(',') }}", {"icon": "mdi:grid"}),
    ("sensor", "heading", "Heading", "{{ ['left', 'up', 'right', 'down'][value_json.heading] }}",
     {"icon": "mdi:compass"}),
    ("sensor", "move", "Move", "{{ value_json.move }}/{{ value_json.moves }}", {"icon": "mdi:routes"}),
    ("sensor", "plan", "Plan", "{{ value_json.plan_id }}", {"icon": "mdi:map-marker-path"}),
    ("binary_sensor", "fault", "Fault", "{{ 'ON' if value_json.fault else 'OFF' }}",
     {"device_class": "problem"}),
)


def discovery_messages(robot_id: str, prefix: str = "homeassistant") -> list[tuple[str, str]]:
    """(topic, JSON payload) for each entity of ``robot_id``."""
    node = f"gridcourier_{robot_id}".replace("-", "_")
    device = {"identifiers": [node], "name": f"gridcourier {robot_id}", "manufacturer": "gridcourier",
              "model": "skid-steer courier", "sw_version": __version__}
    out = []
    for component, entity, name, template, extra in ENTITIES:
        config = {"name": name, "unique_id": f"{node}_{entity}", "object_id": f"{node}_{entity}",
                  "state_topic": topic(robot_id, "state"), "value_template": template,
                  "availability_topic": topic(robot_id, "availability"),
                  "payload_available": "online", "payload_not_available": "offline",
                  "device": device, **extra}
        out.append((f"{prefix}/{component}/{node}/{entity}/config", json.dumps(config)))
    return out
