"""The robot service against a real mosquitto: plans in, events and telemetry out, commands obeyed."""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import socket
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import aiomqtt
import pytest
from robots import make_linked, make_robot, running, start_on_broker
from waiting import until

from gridcourier.grid import Course
from gridcourier.mqtt import Backoff
from gridcourier.protocol import Plan, parse_time, topic
from gridcourier.runtime.hardware.sim import SimRobot
from gridcourier.runtime.link.discovery import install_id
from gridcourier.runtime.service import RobotService


async def start_robot(port: int, robot: str = "r1") -> tuple[RobotService, SimRobot, asyncio.Task[None]]:
    on = await start_on_broker(port, robot, seed=1)
    return on.service, on.sim, on.task


async def collect(client: aiomqtt.Client, until: Any, timeout_s: float) -> list[tuple[str, Any]]:
    seen: list[tuple[str, Any]] = []
    async with asyncio.timeout(timeout_s):
        async for msg in client.messages:
            payload = msg.payload.decode() if isinstance(msg.payload, bytes) else str(msg.payload)
            try:
                body: Any = json.loads(payload)
            except json.JSONDecodeError:
                body = payload
            seen.append((str(msg.topic), body))
            if until(seen):
                return seen
    return seen


def test_plan_over_mqtt_is_driven_to_arrival(broker: int) -> None:
    async def go() -> None:
        service, sim, task = await start_robot(broker)
        async with aiomqtt.Client("127.0.0.1", broker) as client:
            await client.subscribe("gridcourier/r1/#", qos=1)
            course = Course(rows=2, cols=3, source=(0, 0), destination=(0, 2))
            plan = Plan(directions=(2, 2), course=course, start=(0, 0), robot_id="r1")  # type: ignore[arg-type]
            await client.publish(topic("r1", "plan"), plan.to_json(), qos=1, retain=True)

            def arrived(seen: list[tuple[str, Any]]) -> bool:
                return any(t.endswith("/event") and b.get("event") == "arrived" for t, b in seen)

            seen = await collect(client, arrived, 15)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        names = [b.get("event") for t, b in seen if t.endswith("/event")]
        assert names[0] == "plan_accepted" and "arrived" in names and names.count("move_done") == 2
        assert ("gridcourier/r1/availability", "online") in seen
        telemetry = [b for t, b in seen if t.endswith("/telemetry")]
        assert telemetry and {"cell", "pose", "ticks", "duty", "pid_error", "state"} <= set(telemetry[-1])
        assert service.cell == (0, 2)
        assert abs(sim.pose.x - 2.5) < 0.15 and sim.duty == (0.0, 0.0)

    asyncio.run(go())


@pytest.mark.reliability
def test_estop_command_stops_the_motors(broker: int) -> None:
    async def go() -> None:
        service, sim, task = await start_robot(broker, "r2")
        async with aiomqtt.Client("127.0.0.1", broker) as client:
            plan = Plan(directions=(2, 2, 2, 2), start=(0, 0))  # type: ignore[arg-type]
            await client.publish(topic("r2", "plan"), plan.to_json(), qos=1)
            for _ in range(200):
                if sim.duty != (0.0, 0.0):
                    break
                await asyncio.sleep(0.01)
            assert sim.duty != (0.0, 0.0)
            loop = asyncio.get_running_loop()
            sent = loop.time()
            await client.publish(topic("r2", "cmd"), '{"command": "estop"}', qos=1)
            while sim.duty != (0.0, 0.0) and loop.time() - sent < 1.0:
                await asyncio.sleep(0.001)
            assert sim.duty == (0.0, 0.0)
            assert loop.time() - sent < 0.1
            # it stays stopped: the control loop keeps running (a positive signal that time for a
            # wrong restart passed), and the motors stay at zero throughout
            stopped_at = service.clock.now()
            while (service.controller.healthy_at or 0.0) < stopped_at + 0.3:
                assert sim.duty == (0.0, 0.0)
                await asyncio.sleep(0.01)
            assert service.state == "estop" and sim.duty == (0.0, 0.0)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task

    asyncio.run(go())


@pytest.mark.reliability
def test_bad_and_foreign_plans_are_rejected_with_a_reason(broker: int) -> None:
    async def go() -> None:
        _, _, task = await start_robot(broker, "r3")
        async with aiomqtt.Client("127.0.0.1", broker) as client:
            await client.subscribe("gridcourier/r3/event", qos=1)
            await client.publish(topic("r3", "plan"), '{"array": ["7"]}', qos=1)
            await client.publish(topic("r3", "plan"), Plan(directions=(), robot_id="other").to_json(), qos=1)
            await client.publish(topic("r3", "plan"),
                                 Plan(directions=(), start=(4, 4), plan_id="p9").to_json(), qos=1)
            seen = await collect(client, lambda s: len(s) >= 3, 5)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        reasons = [b["reason"] for _, b in seen]
        assert "not a direction code 0-3: '7'" in reasons[0]
        assert "plan is for robot 'other'" in reasons[1]
        assert "plan starts at [4, 4] but the robot is at [0, 0]" in reasons[2]

    asyncio.run(go())


def test_home_assistant_discovery_configs_are_retained(broker: int) -> None:
    async def go() -> list[tuple[str, Any]]:
        async with aiomqtt.Client("127.0.0.1", broker) as client:  # what an older version left
            await client.publish("homeassistant/sensor/gridcourier_ha_bot/state/config", b"{}", qos=1,
                                 retain=True)
        _, _, task = await start_robot(broker, "ha-bot")
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        async with aiomqtt.Client("127.0.0.1", broker) as client:
            await client.publish("sentinel/end", b"end", qos=1, retain=True)
            await client.subscribe("homeassistant/#", qos=1)
            # a broker sends each subscription's retained messages in turn: the sentinel's come last
            await client.subscribe("sentinel/end", qos=1)
            return await collect(client, lambda s: s[-1][0] == "sentinel/end", 5)

    configs = dict(asyncio.run(go())[:-1])
    assert list(configs) == ["homeassistant/device/gridcourier_ha-bot/config"]  # the old one cleared
    config = configs["homeassistant/device/gridcourier_ha-bot/config"]
    assert config["device"]["identifiers"] == [f"gridcourier_ha-bot_{install_id()}"]
    assert config["availability"][0]["topic"] == "gridcourier/ha-bot/availability"
    assert config["components"]["state"]["state_topic"] == "gridcourier/ha-bot/state"
    assert config["components"]["speed_left"]["state_topic"] == "gridcourier/ha-bot/telemetry"


def test_state_is_sent_on_change_with_a_heartbeat_and_every_message_says_when(
        broker: int, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Retained state goes out when it changes and as a heartbeat, not every second; telemetry,
    state and events carry the wall-clock time; systemd hears what the robot is doing."""
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(tmp_path / "notify"))
    sock.settimeout(5)
    monkeypatch.setenv("NOTIFY_SOCKET", str(tmp_path / "notify"))

    async def go() -> tuple[list[tuple[str, Any]], list[tuple[str, Any]]]:
        robot = make_linked("ts-bot", f"mqtt://127.0.0.1:{broker}", state_interval_s=1.0)
        async with aiomqtt.Client("127.0.0.1", broker) as client:
            await client.subscribe("gridcourier/ts-bot/#", qos=1)
            async with running([robot]) as (service,):
                before = time.monotonic()
                idle = await collect(client, lambda s: time.monotonic() - before > 2.5, 4)
                service.command("estop")
                stopped = await collect(client, lambda s: any(
                    t.endswith("/state") and m["state"] == "estop" for t, m in s), 2)
        return idle, stopped

    idle, stopped = asyncio.run(go())
    states = [m for t, m in idle if t.endswith("/state")]
    assert 2 <= len(states) <= 4  # the first, then a heartbeat a second (10 Hz telemetry meanwhile)
    assert len([m for t, m in idle if t.endswith("/telemetry")]) >= 15
    assert {m["state"] for m in states} == {"idle"}
    now = datetime.now(UTC)
    for t, m in idle + stopped:
        if isinstance(m, dict):
            sent = parse_time(m["ts"])
            assert sent is not None and abs((now - sent).total_seconds()) < 10, (t, m)
    assert any(t.endswith("/event") and m["event"] == "stopped" for t, m in stopped)
    sock.setblocking(False)
    told = []
    with contextlib.suppress(BlockingIOError):
        while True:
            told.append(sock.recv(4096).decode())
    sock.close()
    statuses = [s for s in told if s.startswith("STATUS=")]
    assert "READY=1" in told
    assert statuses == ["STATUS=idle at [0, 0]", "STATUS=e-stop at [0, 0]; resume to go on"], told


def test_the_status_line_says_what_the_robot_is_doing() -> None:
    async def go() -> None:
        service, _ = make_robot("line-bot")
        assert service.summary() == "idle at [0, 0]"
        service.state, service.move_index, service.moves_total = "driving", 2, 12
        assert service.summary() == "driving move 3 of 12, at [0, 0]"
        service.state, service.fault = "fault", "motor stall on the left"
        assert service.summary() == "fault: motor stall on the left"

    asyncio.run(go())


def test_a_second_runtime_with_the_same_robot_id_is_reported(
        broker: int, caplog: pytest.LogCaptureFixture, tmp_path: Path) -> None:
    """The client id is kept beside the state file, so a second runtime of the same robot (the same
    configuration started twice) has it too; the two keep taking the session from each other, and
    that is reported, not left silent."""
    async def go() -> tuple[Any, Any]:
        url = f"mqtt://127.0.0.1:{broker}"
        state = str(tmp_path / "state.json")
        first = make_linked("dup-bot", url, backoff=Backoff(initial_s=0.1, max_s=0.3), state_file=state)
        second = make_linked("dup-bot", url, backoff=Backoff(initial_s=0.1, max_s=0.3), state_file=state)
        assert first.link is not None and second.link is not None
        assert first.link.client_id == second.link.client_id
        assert first.link.client_id.startswith("gridcourier-dup-bot-")
        tasks = [asyncio.create_task(r.service.run(r.tasks)) for r in (first, second)]
        try:
            await until(lambda: first.link.duplicate_suspected or second.link.duplicate_suspected, 30,
                        "the duplicate reported")
        finally:
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
        return first.link, second.link

    with caplog.at_level(logging.ERROR, logger="gridcourier.runtime.link.mqtt_link"):
        asyncio.run(go())
    assert any("another client seems to use MQTT client id gridcourier-dup-bot-" in r.message
               for r in caplog.records)



def test_a_clean_exit_says_offline_on_the_robots_own_connection(broker: int) -> None:
    async def go() -> tuple[bool, list[str]]:
        heard: list[str] = []
        async with aiomqtt.Client("127.0.0.1", broker) as client:
            await client.subscribe("gridcourier/bye-bot/availability", qos=1)
            on = await start_on_broker(broker, "bye-bot")

            async def listen() -> None:
                async for msg in client.messages:
                    heard.append(bytes(msg.payload).decode() if isinstance(msg.payload, bytes) else "")
                    if heard[-1] == "offline":
                        return

            listener = asyncio.create_task(listen())
            await until(lambda: "online" in heard, 10, "online")
            on.task.cancel()  # as SIGTERM does
            await asyncio.gather(on.task, return_exceptions=True)
            await asyncio.wait_for(listener, 5)
        return on.link.said_offline, heard

    said, heard = asyncio.run(go())
    assert said and heard[-1] == "offline"


async def _retained(port: int, pattern: str) -> dict[str, bytes]:
    """Every retained message under ``pattern`` now (a sentinel marks the end of the lot)."""
    got: dict[str, bytes] = {}
    async with aiomqtt.Client("127.0.0.1", port) as client:
        await client.publish("sentinel/end", b"end", qos=1, retain=True)
        await client.subscribe(pattern, qos=1)
        await client.subscribe("sentinel/end", qos=1)
        async with asyncio.timeout(5):
            async for msg in client.messages:
                if str(msg.topic) == "sentinel/end":
                    return got
                got[str(msg.topic)] = bytes(msg.payload) if isinstance(msg.payload, bytes) else b""
    return got


def test_a_renamed_robot_clears_what_its_old_name_left(broker: int, tmp_path: Path) -> None:
    """The state file remembers the robot id; started under a new one, the runtime clears the old
    id's retained topics (Home Assistant device, state, availability, plan)."""
    from gridcourier.runtime.jobs.state_store import SavedState, StateStore

    async def go() -> tuple[dict[str, bytes], dict[str, bytes]]:
        url = f"mqtt://127.0.0.1:{broker}"
        async with running([make_linked("old-name", url)]):
            pass  # running() returns once both connections are up: announced by then
        before = await _retained(broker, "#")
        store = StateStore(tmp_path / "state.json")
        store.save(SavedState(cell=(0, 0), heading=2, robot_id="old-name"))
        renamed = assemble_with_state("new-name", url, store)
        async with running([renamed]):
            await until(lambda: renamed.link is not None and renamed.link.previous_id is None, 10,
                        "the old name cleared")
        return before, await _retained(broker, "#")

    before, after = asyncio.run(go())
    assert "homeassistant/device/gridcourier_old-name/config" in before
    assert "gridcourier/old-name/availability" in before
    assert not [t for t in after if "old-name" in t]
    assert "homeassistant/device/gridcourier_new-name/config" in after


def assemble_with_state(robot: str, url: str, store: Any) -> Any:
    from gridcourier.launch.robot import assemble
    from gridcourier.runtime.config import RuntimeConfig
    from gridcourier.runtime.motion.clock import MonotonicClock

    clock = MonotonicClock()
    saved = store.load()
    return assemble(RuntimeConfig(robot_id=robot, mqtt_url=url, state_file=str(store.path)),
                    SimRobot(clock, seed=1), clock, store=store, saved=saved)


def test_forget_clears_a_removed_robots_retained_topics(broker: int) -> None:
    from gridcourier.launch.main import main

    async def announce() -> None:
        async with running([make_linked("gone-bot", f"mqtt://127.0.0.1:{broker}")]):
            pass

    asyncio.run(announce())
    assert any("gone-bot" in t for t in asyncio.run(_retained(broker, "#")))
    assert main(["forget", "--mqtt", f"mqtt://127.0.0.1:{broker}", "--robot", "gone-bot"]) == 0
    assert not [t for t in asyncio.run(_retained(broker, "#")) if "gone-bot" in t]
