"""Home Assistant's names for a robot (part of the wire contract: its discovery topics).

Home Assistant takes ``[a-zA-Z0-9_-]`` in a node id and lowercase letters, digits and underscores
in an entity id; robot ids allow more (:func:`gridcourier.protocol.check_robot_id`), so
:func:`node_id` maps each robot id to a node id no other robot id maps to. The robot announces
itself under these names (``runtime/link/discovery.py``); the operator's ``gridcourier forget`` and a
robot whose id changed clear them (:func:`retained_topics`).
"""

from __future__ import annotations

import re

from gridcourier.protocol import check_robot_id, topic

PREFIX = "homeassistant"

_NODE_SAFE = re.compile(r"[a-zA-Z0-9-]")

#: The per-entity configs of versions before device-based discovery.
LEGACY = (("sensor", "state"), ("sensor", "cell"), ("sensor", "heading"), ("sensor", "move"),
          ("sensor", "plan"), ("binary_sensor", "fault"))


def node_id(robot_id: str) -> str:
    """``gridcourier_`` and ``robot_id`` in Home Assistant's node-id characters, one to one.

    Letters, digits and ``-`` stay; ``_`` becomes ``__``; anything else becomes ``_``, its code
    point in hex, and ``_``. So ``a-b``, ``a_b`` and ``a.b`` stay three devices (``a-b``,
    ``a__b``, ``a_2e_b``)."""
    out = []
    for ch in check_robot_id(robot_id):
        if _NODE_SAFE.fullmatch(ch):
            out.append(ch)
        elif ch == "_":
            out.append("__")
        else:
            out.append(f"_{ord(ch):x}_")
    return "gridcourier_" + "".join(out)


def entity_id(platform: str, node: str, key: str) -> str:
    """A ``default_entity_id``: ``<platform>.<node>_<key>`` in lowercase letters, digits and ``_``."""
    return f"{platform}." + re.sub(r"[^a-z0-9_]", "_", f"{node}_{key}".lower())


def device_topic(robot_id: str, prefix: str = PREFIX) -> str:
    """Where ``robot_id``'s device config lives (device-based discovery)."""
    return f"{prefix}/device/{node_id(robot_id)}/config"


def legacy_topics(robot_id: str, prefix: str = PREFIX) -> list[str]:
    """The per-entity config topics earlier versions used for ``robot_id`` (if it had a valid one)."""
    legacy_node = f"gridcourier_{robot_id}".replace("-", "_")
    if not re.fullmatch(r"[a-zA-Z0-9_-]+", legacy_node):
        return []
    return [f"{prefix}/{platform}/{legacy_node}/{key}/config" for platform, key in LEGACY]


def retained_topics(robot_id: str, prefix: str = PREFIX) -> list[str]:
    """Every retained topic a robot leaves on its broker: what to clear (an empty retained
    message each) when it is removed or renamed, so no dashboard keeps showing it."""
    return [device_topic(robot_id, prefix), *legacy_topics(robot_id, prefix),
            *(topic(robot_id, name) for name in ("availability", "state", "plan", "job"))]
