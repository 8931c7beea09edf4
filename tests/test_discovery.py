"""Home Assistant discovery configs hold what Home Assistant's documentation requires of each."""

from __future__ import annotations

import json
import re
from pathlib import Path

from hypothesis import given
from hypothesis import strategies as st

from gridcourier.protocol import STATES, check_robot_id
from gridcourier.runtime.link.discovery import (
    discovery_messages,
    entity_id,
    install_id,
    node_id,
    removal_messages,
)

NODE = re.compile(r"[a-zA-Z0-9_-]+")  # node and object ids in a discovery topic
ENTITY = re.compile(r"(sensor|binary_sensor)\.[a-z0-9_]+")  # a default_entity_id: a whole entity id
#: Fields each platform requires or forbids together, from Home Assistant's MQTT sensor docs.
STATE_CLASSES = {"measurement", "total", "total_increasing", "measurement_angle"}

robot_ids = st.text(st.characters(codec="utf-8", exclude_categories=("Cc", "Cs", "Zs", "Zl", "Zp")),
                    min_size=1, max_size=64).filter(
    lambda s: s.isprintable() and not any(c.isspace() or c in "/+#" for c in s))


def test_the_device_config_has_what_home_assistant_requires() -> None:
    (config_topic, payload), *legacy = discovery_messages("courier-1", install="0123abcd")
    assert config_topic == "homeassistant/device/gridcourier_courier-1/config"
    config = json.loads(payload)
    assert config["device"]["identifiers"] == ["gridcourier_courier-1_0123abcd"]
    assert config["origin"]["name"] == "gridcourier" and config["origin"]["sw_version"]
    assert config["availability"] == [{"topic": "gridcourier/courier-1/availability",
                                       "payload_available": "online", "payload_not_available": "offline"}]
    assert "object_id" not in payload  # no longer honoured (Home Assistant 2026.4)
    unique = [c["unique_id"] for c in config["components"].values()]
    assert len(set(unique)) == len(unique)
    for key, component in config["components"].items():
        assert NODE.fullmatch(key)
        assert component["platform"] in ("sensor", "binary_sensor")
        assert component["state_topic"] in ("gridcourier/courier-1/state", "gridcourier/courier-1/telemetry")
        assert component["value_template"] and component["name"]
        assert ENTITY.fullmatch(component["default_entity_id"])
        assert component["default_entity_id"].startswith(component["platform"] + ".")
        if component.get("device_class") == "enum":  # an enum sensor: options, no unit, no state class
            assert component["options"] and "unit_of_measurement" not in component
            assert "state_class" not in component
        if "state_class" in component:
            assert component["state_class"] in STATE_CLASSES
        if component["platform"] == "binary_sensor":
            assert "unit_of_measurement" not in component and "state_class" not in component
    assert config["components"]["state"]["options"] == list(STATES)
    assert config["components"]["speed_left"]["unit_of_measurement"] == "ticks/s"
    old = (("sensor", "state"), ("sensor", "cell"), ("sensor", "heading"), ("sensor", "move"),
           ("sensor", "plan"), ("binary_sensor", "fault"))
    assert legacy == [(f"homeassistant/{platform}/gridcourier_courier_1/{key}/config", "")
                      for platform, key in old]


def test_ids_that_look_alike_stay_apart() -> None:
    assert len({node_id("a-b"), node_id("a_b"), node_id("a.b"), node_id("a b".replace(" ", "·"))}) == 4
    assert node_id("a.b") == "gridcourier_a_2e_b"
    assert removal_messages("a.b") == [("homeassistant/device/gridcourier_a_2e_b/config", ""),
                                       ("gridcourier/a.b/availability", ""), ("gridcourier/a.b/state", ""),
                                       ("gridcourier/a.b/plan", ""), ("gridcourier/a.b/job", "")]


def decode(node: str) -> str:
    """The robot id back from its node id: proof that no two robot ids share one."""
    text, out, i = node.removeprefix("gridcourier_"), [], 0
    while i < len(text):
        if text[i] != "_":
            out.append(text[i])
            i += 1
        elif text[i + 1] == "_":
            out.append("_")
            i += 2
        else:
            end = text.index("_", i + 1)
            out.append(chr(int(text[i + 1:end], 16)))
            i = end + 1
    return "".join(out)


@given(a=robot_ids)
def test_every_robot_id_gets_a_valid_node_id_of_its_own(a: str) -> None:
    check_robot_id(a)
    assert NODE.fullmatch(node_id(a))
    assert ENTITY.fullmatch(entity_id("sensor", node_id(a), "state"))
    assert decode(node_id(a)) == a


def test_two_installs_with_the_default_robot_id_are_two_devices(tmp_path: Path) -> None:
    one, two = tmp_path / "one", tmp_path / "two"
    one.write_text("4f1c0a5e9d7b4c3a8e2f6b1d0c9a7e5f\n")
    two.write_text("0a9b8c7d6e5f40312f1e0d9c8b7a6958\n")
    assert install_id(one) != install_id(two)
    assert install_id(one) == install_id(one) and re.fullmatch(r"[0-9a-f]{8}", install_id(one))
    assert "4f1c0a5e" not in install_id(one)  # a hash, never the machine id itself
    configs = [json.loads(discovery_messages("courier-1", install=install_id(p))[0][1]) for p in (one, two)]
    assert configs[0]["device"]["identifiers"] != configs[1]["device"]["identifiers"]
