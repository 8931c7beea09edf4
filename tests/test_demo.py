"""``gridcourier demo`` and the embedded broker it runs: the console-to-robot loop on amqtt."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
from pathlib import Path

import pytest
from console_helpers import text_of, train, wait_for
from robots import has_event, make_linked, make_robot
from waiting import until

from gridcourier.console.app import ConsoleApp
from gridcourier.console.settings import ConsoleSettings
from gridcourier.grid import Course
from gridcourier.hub.broker import embedded_broker
from gridcourier.launch.main import main
from gridcourier.protocol import topic

SHORT = '{"rows": 2, "cols": 3, "source": [0, 0], "destination": [0, 2], "name": "short"}'


async def test_console_to_robot_through_the_embedded_broker() -> None:
    course = Course(rows=2, cols=3, source=(0, 0), destination=(1, 2))
    async with embedded_broker() as url:
        service, extra = make_robot("courier-1", url)
        robot_task = asyncio.create_task(service.run(extra))
        app = ConsoleApp(course, settings=ConsoleSettings(mqtt=url), torch_present=True)
        try:
            async with app.run_test(size=(100, 30)) as pilot:
                await wait_for(pilot, lambda: app.watched() is not None and app.watched().online, 10,
                               "online")
                await train(pilot, app, "q")
                await pilot.press("p")
                await wait_for(pilot, lambda: has_event(service, "arrived"), 30, "arrival")
                await wait_for(pilot, lambda: app.watched().cell == (1, 2), 5, "console sees it")  # type: ignore[union-attr]
                assert "mqtt: connected" in text_of(app, "#status")
        finally:
            robot_task.cancel()
            await asyncio.gather(robot_task, return_exceptions=True)


def test_demo_headless_trains_publishes_and_the_robot_arrives(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    course = tmp_path / "short.json"
    course.write_text(SHORT)
    assert main(["demo", str(course), "--headless", "--timeout", "60", "--speed", "1.8"]) == 0
    out, err = capsys.readouterr()
    summary = json.loads(out)
    assert summary["arrived"] is True and summary["cell"] == [0, 2]
    # it says what it is doing meanwhile (it was silent until the end), on stderr
    steps = [line for line in err.splitlines() if line.startswith("demo: ")]
    assert [s.split()[1] for s in steps] == ["starting", "broker", "training", "plan"], err
    assert summary["optimal"] and summary["moves"] == 2
    assert summary["mqtt"].startswith("mqtt://127.0.0.1:")
    assert "/api/jsonBlob/" in summary["blob_url"]


def test_demo_against_a_given_broker_with_two_robots(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    from mosquitto import mosquitto

    course = tmp_path / "short.json"
    course.write_text(SHORT)
    with mosquitto(tmp_path) as port:
        url = f"mqtt://127.0.0.1:{port}"
        assert main(["demo", str(course), "--headless", "--mqtt", url, "--robots", "2",
                     "--speed", "1.8"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["mqtt"] == url and summary["arrived"]
    # two robots are a fleet: distinct cells, deliveries through the coordinator, no shared cell
    assert summary["robots"] == 2 and summary["tasks_done"] == summary["tasks"] == 4
    assert summary["collisions"] == 0


def test_demo_bad_arguments_are_one_line_errors(tmp_path: Path) -> None:
    done = subprocess.run([sys.executable, "-m", "gridcourier.launch", "demo", "--robots", "0", "--headless"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and done.stderr.strip() == "gridcourier: error: --robots must be 1-8, got 0"
    done = subprocess.run([sys.executable, "-m", "gridcourier.launch", "demo", str(tmp_path / "none.json")],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "none.json" in done.stderr and done.stderr.count("\n") == 1


async def send_raw(url: str, topic_name: str, payload: bytes) -> None:
    """Publish ``payload`` once (QoS 1) on the embedded broker, retrying a dropped connection."""
    from gridcourier.mqtt import MqttError, connection
    from gridcourier.mqtt_url import BrokerAddress

    for attempt in range(5):
        try:
            async with connection(BrokerAddress.parse(url)) as client:
                await client.publish(topic_name, payload, qos=1)
            return
        except MqttError:  # the embedded broker can drop a connection as it opens
            if attempt == 4:
                raise
            await asyncio.sleep(0.3)


@pytest.mark.reliability
async def test_a_robot_ignores_other_robots_plans_even_when_the_broker_hands_them_out() -> None:
    from gridcourier.console.links import publish_mqtt
    from gridcourier.grid import Direction
    from gridcourier.protocol import Plan

    async with embedded_broker() as url:
        alpha_robot = make_linked("alpha", url)
        alpha, alpha_link = alpha_robot.service, alpha_robot.link
        assert alpha_link is not None
        alpha_task = asyncio.create_task(alpha.run(alpha_robot.tasks))
        try:
            await asyncio.wait_for(alpha_link.subscribed.wait(), 20)
            await publish_mqtt(Plan(directions=(Direction.RIGHT,), plan_id="for-alpha"), url, "alpha")
            await until(lambda: has_event(alpha, "arrived"), 20, "alpha to arrive")
            # amqtt gives a new session the retained messages of every subscribed topic, alpha's
            # plan included; beta must not take it (it carries no robot id to reject it by)
            beta_robot = make_linked("beta", url)
            beta, beta_link = beta_robot.service, beta_robot.link
            assert beta_link is not None
            beta_task = asyncio.create_task(beta.run(beta_robot.tasks))
            await asyncio.wait_for(beta_link.subscribed.wait(), 20)
            # a positive signal first: a junk command sent after beta subscribed comes back as
            # command_rejected, so whatever the broker handed out on subscribing has been seen
            await send_raw(url, topic("beta", "cmd"), b"not-a-command")
            await until(lambda: has_event(beta, "command_rejected"), 20, "beta to reject the junk command")
            beta_task.cancel()
            await asyncio.gather(beta_task, return_exceptions=True)
            assert not has_event(beta, "plan_accepted", "plan_rejected") and beta.cell == (0, 0)
        finally:
            alpha_task.cancel()
            await asyncio.gather(alpha_task, return_exceptions=True)


async def test_the_embedded_broker_refuses_a_packet_larger_than_a_robot_takes() -> None:
    """amqtt took a packet of any size and handed it whole to the robot, which refused it only then."""
    import aiomqtt

    from gridcourier.protocol import MAX_PLAN_BYTES

    async with embedded_broker() as url:
        port = int(url.rsplit(":", 1)[1])
        async with aiomqtt.Client("127.0.0.1", port) as listener:
            await listener.subscribe("gridcourier/r/plan", qos=1)
            try:
                async with aiomqtt.Client("127.0.0.1", port) as sender:
                    await sender.publish("gridcourier/r/plan", b"y" * (MAX_PLAN_BYTES + 8192), qos=1,
                                         timeout=5)
                refused = False
            except aiomqtt.MqttError:
                refused = True
            async with aiomqtt.Client("127.0.0.1", port) as sender:
                await sender.publish("gridcourier/r/plan", b"x" * MAX_PLAN_BYTES, qos=1)
            async with asyncio.timeout(10):
                async for msg in listener.messages:
                    got = len(msg.payload)  # type: ignore[arg-type]
                    break
    assert refused and got == MAX_PLAN_BYTES
