"""Several brokers (``--mqtt URL,URL``): a client on a broker that dies goes on on the next one."""

from __future__ import annotations

import asyncio
import time
from pathlib import Path
from typing import Any

import pytest
from mosquitto import Broker
from robots import make_linked, running
from waiting import until

from gridcourier.console.links import RobotWatcher
from gridcourier.errors import ConfigError
from gridcourier.mqtt import Backoff, connection, publish
from gridcourier.mqtt_url import Brokers
from gridcourier.protocol import Plan, topic

pytestmark = pytest.mark.timeout(120)


def test_a_list_of_brokers_is_read_whole() -> None:
    brokers = Brokers.parse("mqtt://bot:pw@a:1883, mqtt://b:1884,mqtt://c")
    assert [(a.host, a.port, a.username, a.password) for a in brokers.addresses] == \
        [("a", 1883, "bot", "pw"), ("b", 1884, "bot", "pw"), ("c", 1883, "bot", "pw")]  # one login for all
    assert str(brokers) == "mqtt://bot@a:1883,mqtt://bot@b:1884,mqtt://bot@c:1883"  # no password shown
    first = brokers.current
    brokers.lost(first)
    assert brokers.current == brokers.addresses[1] and brokers.order()[-1] == first
    brokers.took(brokers.addresses[2])
    assert brokers.order() == [brokers.addresses[2], brokers.addresses[0], brokers.addresses[1]]
    assert brokers.with_password("new").addresses[1].password == "new"
    for bad, message in (("mqtt://a,", "empty entry"), ("mqtt://a,mqtts://b", "all be mqtt:// or all mqtts://"),
                         (",".join(["mqtt://a"] * 17), "at most 16"), ("mqtt://a,http://b", "mqtt://host")):
        with pytest.raises(ConfigError, match=message):
            Brokers.parse(bad)


async def test_the_robot_and_the_console_go_on_on_the_next_broker_when_theirs_is_killed(
        tmp_path: Path) -> None:
    a, b = Broker(tmp_path, persistent=False), Broker(tmp_path, persistent=False)
    a.start()
    b.start()
    both = f"{a.url},{b.url}"
    fast = Backoff(initial_s=0.1, max_s=0.5)
    robot = make_linked("fo-1", both, backoff=fast, state_file=str(tmp_path / "fo-1.json"))  # takes retained
    plans: list[bytes] = []
    assert robot.link is not None
    took = robot.link.on_message

    async def counted(name: str, payload: bytes, retained: bool) -> None:
        await took(name, payload, retained)
        if name == "plan":
            plans.append(payload)

    robot.link.on_message = counted
    seen: list[tuple[str, str]] = []
    links: list[bool] = []

    def on_message(robot_id: str, name: str, data: Any) -> None:
        seen.append((robot_id, name))

    watcher = RobotWatcher(both, on_message, lambda up, why: links.append(up), backoff=fast)
    watching = asyncio.create_task(watcher.run())
    try:
        async with running([robot]) as (service,):
            link = robot.link
            assert link is not None
            await until(lambda: watcher.connected and ("fo-1", "state") in seen, 20, "the console sees it")
            assert link.address.current.port == a.port and watcher.address.current.port == a.port
            a.kill()
            killed = time.monotonic()
            await until(lambda: link.subscribed.is_set() and link.address.current.port == b.port, 20,
                        "the robot on the next broker")
            robot_back = time.monotonic() - killed
            seen.clear()
            await until(lambda: watcher.connected and ("fo-1", "state") in seen, 20, "the console on it too")
            assert watcher.address.current.port == b.port and False in links
            async with connection(Brokers.parse(b.url)) as client:
                await publish(client, topic("fo-1", "plan"), Plan(directions=(2, 2)).to_json(), qos=1,
                              retain=True)
            await until(lambda: service.cell == (0, 2) and service.state == "idle", 30, "the plan driven")
            assert robot_back < 10, robot_back
            # on another broker than before, it asks again for its retained plan a little later (a
            # cluster node that has just taken over may have missed one): the plan it has driven
            # comes again and is not driven twice
            await until(lambda: link.refreshes >= 1 and len(plans) >= 2, 30, "the plan asked for again")
            assert plans[0] == plans[1] and [e["event"] for e in service.events].count("plan_accepted") == 1
            assert service.cell == (0, 2) and service.state == "idle"
    finally:
        watching.cancel()
        await asyncio.gather(watching, return_exceptions=True)
        a.stop()
        b.stop()
