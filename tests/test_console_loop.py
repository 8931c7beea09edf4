"""The console against real servers: mosquitto, the blob server, simulated robots on the broker."""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import aiomqtt
import httpx
import pytest
from blob_fixture import blob_server
from console_helpers import text_of, train, wait_for
from mosquitto import free_port
from robots import BRISK, has_event, make_linked, running

from gridcourier.console.app import ConsoleApp
from gridcourier.console.settings import ConsoleSettings
from gridcourier.grid import Course, directions_to_cells
from gridcourier.runtime.hardware.sim import SimRobot
from gridcourier.runtime.service import RobotService

# The straight plan is RIGHT x3; blocking [0, 2] forces a detour through row 1.
OPEN = Course(rows=3, cols=4, source=(0, 0), destination=(0, 3), name="open")



def robots(url: str, *names: str,
           **config: Any) -> contextlib.AbstractAsyncContextManager[list[RobotService]]:
    """Simulated robot services on the broker, running beside the console in its loop."""
    return running([make_linked(name, url, **config) for name in names])


async def retained_plan(url_port: int, robot: str) -> dict[str, Any]:
    async with aiomqtt.Client("127.0.0.1", url_port) as client:
        await client.subscribe(f"gridcourier/{robot}/plan", qos=1)
        async with asyncio.timeout(5):
            async for msg in client.messages:
                return json.loads(bytes(msg.payload))  # type: ignore[arg-type]
    raise AssertionError("no retained plan")


async def publish_and_wait(pilot: Any, app: ConsoleApp, what: str) -> None:
    """Press p and wait until both targets have answered."""
    app.publish_status.clear()
    await pilot.press("p")
    await wait_for(pilot, lambda: len(app.publish_status) == 2, 20, what)


async def test_publish_to_mosquitto_and_blob_server_post_then_put(broker: int) -> None:
    with blob_server() as base:
        settings = ConsoleSettings(mqtt=f"mqtt://127.0.0.1:{broker}", robot="courier-9",
                                   jsonblob=f"{base}/api/jsonBlob")
        app = ConsoleApp(OPEN, settings=settings, torch_present=True)
        async with app.run_test(size=(100, 30)) as pilot:
            await wait_for(pilot, lambda: "mqtt: connected" in text_of(app, "#status"), 10, "broker")
            await train(pilot, app, "q")
            await publish_and_wait(pilot, app, "publish")
            assert app.publish_status["mqtt"].startswith("ok")
            assert app.blob_url is not None and app.blob_url.startswith(f"{base}/api/jsonBlob/")
            first_blob = app.blob_url
            plan = await retained_plan(broker, "courier-9")
            assert plan["array"] == ["2", "2", "2"] and plan["robot_id"] == "courier-9"
            async with httpx.AsyncClient() as http:
                stored = (await http.get(first_blob)).json()
            assert stored["plan_id"] == plan["plan_id"]
            # publishing again PUTs to the same blob
            await train(pilot, app, "q")
            await publish_and_wait(pilot, app, "second publish")
            assert app.blob_url == first_blob
            async with httpx.AsyncClient() as http:
                again = (await http.get(first_blob)).json()
            assert again["plan_id"] != plan["plan_id"] and again["plan_id"] == app.plan.plan_id  # type: ignore[union-attr]
            assert f"blob {first_blob}" in text_of(app, "#status")


@pytest.mark.reliability
async def test_publish_failures_are_notices_and_the_plan_is_kept() -> None:
    dead = free_port()
    settings = ConsoleSettings(mqtt=f"mqtt://127.0.0.1:{dead}", jsonblob=f"http://127.0.0.1:{dead}/api/jsonBlob")
    app = ConsoleApp(OPEN, settings=settings, torch_present=True)
    async with app.run_test(size=(100, 30)) as pilot:
        await wait_for(pilot, lambda: "OFFLINE" in text_of(app, "#status"), 10, "offline status")
        await train(pilot, app, "q")
        await publish_and_wait(pilot, app, "publish attempts")
        assert app.publish_status["mqtt"].startswith("FAILED")
        assert app.publish_status["jsonblob"].startswith("FAILED cannot reach")
        assert app.plan is not None and app.results["q"].optimal
        assert "p retries" in " ".join(n.message for n in app._notifications)


async def test_console_publishes_then_shows_the_robot_driving_and_arriving(broker: int) -> None:
    url = f"mqtt://127.0.0.1:{broker}"
    app = ConsoleApp(OPEN, settings=ConsoleSettings(mqtt=url, robot="courier-1"), torch_present=True)
    async with robots(url, "courier-1") as (robot,), app.run_test(size=(100, 30)) as pilot:
        await wait_for(pilot, lambda: app.watched() is not None and app.watched().online, 10, "online")
        await train(pilot, app, "q")
        await pilot.press("p")
        await wait_for(pilot, lambda: robot.state == "driving", 10, "driving")
        app.query_one("#side").active = "tab-robot"  # type: ignore[attr-defined]
        await wait_for(pilot, lambda: "state driving" in text_of(app, "#robot-status"), 5, "telemetry")
        assert "ONLINE" in text_of(app, "#robot-status") and "of 3" in text_of(app, "#robot-status")
        await wait_for(pilot, lambda: has_event(robot, "arrived"), 30, "arrival")
        await wait_for(pilot, lambda: app.grid.overlay.robot is not None
                       and app.grid.overlay.robot[0] == (0, 3), 5, "robot drawn at the destination")
        view = app.watched()
        assert view is not None and view.trail == [(0, 0), (0, 1), (0, 2), (0, 3)]
        assert len(view.duty_left) > 5 and max(view.duty_left) > 0.1   # PWM sparkline data
        assert any(e.event == "arrived" for e in view.events)


async def connect_train_publish(pilot: Any, app: ConsoleApp) -> None:
    """Wait for the broker, train Q-learning and press p."""
    await wait_for(pilot, lambda: app.watcher is not None and app.watcher.connected, 10, "broker")
    await train(pilot, app, "q")
    await pilot.press("p")


async def test_stop_estop_and_resume_keys_reach_the_robot(broker: int) -> None:
    url = f"mqtt://127.0.0.1:{broker}"
    app = ConsoleApp(OPEN, settings=ConsoleSettings(mqtt=url), torch_present=True)
    async with robots(url, "courier-1") as (robot,), app.run_test(size=(100, 30)) as pilot:
        await connect_train_publish(pilot, app)
        await wait_for(pilot, lambda: robot.state == "driving", 10, "driving", lambda: list(robot.events))
        await pilot.press("e")
        await wait_for(pilot, lambda: robot.state == "estop", 5, "e-stop")
        assert robot.hw.duty == (0.0, 0.0)  # type: ignore[attr-defined]
        await pilot.press("r")
        await wait_for(pilot, lambda: robot.state == "idle", 5, "resume")
        await pilot.press("x")
        await wait_for(pilot, lambda: robot.state == "stopped", 5, "stop")
        assert [e["reason"] for e in robot.events if e["event"] == "stopped"] == ["estop", "stop"]


async def test_live_replanning_switches_at_the_next_cell_and_arrives(broker: int) -> None:
    url = f"mqtt://127.0.0.1:{broker}"
    app = ConsoleApp(OPEN, settings=ConsoleSettings(mqtt=url), torch_present=True)
    # the robot is held on its way to [0, 1] until the replan has landed, however loaded the machine
    # (left to drive, a busy loop let it reach [0, 1] and go on into [0, 2]); it waits, no stall
    patient = replace(BRISK, stall_s=60.0)
    async with robots(url, "courier-1", drive=patient) as (robot,), app.run_test(size=(100, 30)) as pilot:
        sim = robot.hw
        assert isinstance(sim, SimRobot)
        sim.held = True
        await connect_train_publish(pilot, app)
        await wait_for(pilot, lambda: app.watched() is not None and app.watched().state == "driving"
                       and app.watched().next_cell == (0, 1), 10, "first move under way")
        await pilot.press("l", "l", "space")          # an obstacle on [0, 2], ahead of the robot
        await wait_for(pilot, lambda: any(e["event"] == "plan_accepted" and e.get("revision") == 2
                                          for e in robot.events), 60, "the replan taken",
                       lambda: list(robot.events))
        sim.held = False
        await wait_for(pilot, lambda: has_event(robot, "arrived"), 40, "arrival after the replan",
                       lambda: list(robot.events))
        arrived = [e for e in robot.events if e["event"] == "arrived"][-1]
        assert arrived["cell"] == [0, 3] and arrived["revision"] == 2
        driven = [tuple(e["cell"]) for e in robot.events if e["event"] == "move_done"]
        assert (0, 2) not in driven and driven[0] == (0, 1)
        assert app.plan is not None and app.plan.revision == 2 and app.plan.start == (0, 1)
        assert len(directions_to_cells((0, 1), app.plan.directions)) - 1 == 4  # the 4-move detour
        assert not has_event(robot, "plan_rejected")
        # the first plan was learned before the obstacle: p refuses it rather than resend it
        await pilot.press("p")
        await pilot.pause()
        assert any("retrain before publishing" in n.message for n in app._notifications)
        assert app.plan.revision == 2


async def test_two_robots_on_one_broker_the_console_picks_which(broker: int) -> None:
    url = f"mqtt://127.0.0.1:{broker}"
    app = ConsoleApp(OPEN, settings=ConsoleSettings(mqtt=url, robot="alpha"), torch_present=True)
    async with robots(url, "alpha", "beta") as (alpha, beta), app.run_test(size=(100, 30)) as pilot:
        await wait_for(pilot, lambda: set(app.book.ids()) >= {"alpha", "beta"}, 10, "both robots")
        await pilot.press("t")
        assert app.settings.robot == "beta"
        await train(pilot, app, "q")
        await pilot.press("p")
        await wait_for(pilot, lambda: has_event(beta, "arrived"), 30, "beta arrives",
                       detail=lambda: (app.publish_status, beta.state, list(beta.events)[-5:]))
        assert not has_event(alpha, "plan_accepted")
        assert "beta" in text_of(app, "#robot-status") and "1 other robot" in text_of(app, "#robot-status")


@pytest.mark.reliability
async def test_robot_offline_then_online_without_restarting_the_console(broker: int) -> None:
    url = f"mqtt://127.0.0.1:{broker}"
    app = ConsoleApp(OPEN, settings=ConsoleSettings(mqtt=url), torch_present=True)
    async with app.run_test(size=(100, 30)) as pilot:
        linked = make_linked("courier-1", url)
        link = linked.link
        assert link is not None
        task = asyncio.create_task(linked.service.run(linked.tasks))
        await wait_for(pilot, lambda: app.watched() is not None and app.watched().online, 10, "online")
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        await link.goodbye()
        await wait_for(pilot, lambda: app.watched().online is False, 10, "offline")  # type: ignore[union-attr]
        app.query_one("#side").active = "tab-robot"  # type: ignore[attr-defined]
        await wait_for(pilot, lambda: "OFFLINE" in text_of(app, "#robot-status"), 10, "OFFLINE shown",
                       detail=lambda: text_of(app, "#robot-status"))
        async with robots(url, "courier-1"):
            await wait_for(pilot, lambda: app.watched().online is True, 10, "online again")  # type: ignore[union-attr]


@pytest.mark.reliability
async def test_console_survives_both_links_dropping_and_coming_back(tmp_path: Path) -> None:
    from mosquitto import Broker

    from gridcourier.hub.blob_server import running

    broker = Broker(tmp_path, persistent=False)
    blob_port = free_port()
    settings = ConsoleSettings(mqtt=broker.url, jsonblob=f"http://127.0.0.1:{blob_port}/api/jsonBlob")
    app = ConsoleApp(OPEN, settings=settings, torch_present=True)
    async with app.run_test(size=(100, 30)) as pilot:
        await train(pilot, app, "q")
        await publish_and_wait(pilot, app, "failed publish")     # both links down
        assert all(v.startswith("FAILED") for v in app.publish_status.values())
        broker.start()
        try:
            with running(":memory:", port=blob_port):
                await wait_for(pilot, lambda: "mqtt: connected" in text_of(app, "#status"), 15, "broker back")
                await publish_and_wait(pilot, app, "publish")    # both links back: the plan goes out
                assert all(v.startswith("ok") for v in app.publish_status.values()), app.publish_status
                plan = await retained_plan(broker.port, "courier-1")
                assert plan["plan_id"] == app.plan.plan_id  # type: ignore[union-attr]
        finally:
            broker.stop()


async def test_a_robot_stuck_on_our_plan_has_what_holds_it_marked_and_is_replanned(broker: int) -> None:
    """A robot with range sensors (its own course, 0.1 m cells) drives the console's plan down a
    corridor, and someone stands in its way for good. Stuck, it says where; the console marks that
    cell an obstacle of the draft (an edit, undoable) and replans from the cell the robot stands
    on; the robot takes the revision (made on its own floor, with more in the way) and gives way
    to it, leaving its lane."""
    from gridcourier.launch.robot import assemble
    from gridcourier.places import MapFrame
    from gridcourier.runtime.config import DriveConfig, RuntimeConfig, SensorConfig
    from gridcourier.runtime.hardware.sim import sim_params_for
    from gridcourier.runtime.hardware.sim_world import Mover, SimWorld
    from gridcourier.runtime.motion.clock import MonotonicClock

    url = f"mqtt://127.0.0.1:{broker}"
    walls = {(0, c) for c in range(30)} | {(12, c) for c in range(30)}
    course = Course(rows=13, cols=30, source=(6, 1), destination=(6, 26), obstacles=frozenset(walls),
                    frame=MapFrame(cell_m=0.1), name="corridor")
    sensors = SensorConfig(range=True, stuck_s=1.0)
    clock = MonotonicClock()
    world = SimWorld.of_course(course)
    world.movers.append(Mover(15.5, 6.5, 1.0, 0.0, math.inf))  # someone in the way, for good
    sim = SimRobot(clock, cell=course.source, params=sim_params_for(sensors, cell_m=0.1), world=world,
                   sensors=sensors)
    config = RuntimeConfig(robot_id="courier-1", mqtt_url=url, course=course, start_cell=course.source,
                           drive=DriveConfig().for_cell(0.1), sensors=sensors)
    app = ConsoleApp(course, settings=ConsoleSettings(mqtt=url), torch_present=True)
    async with running([assemble(config, sim, clock)]) as (robot,), app.run_test(size=(120, 40)) as pilot:
        events = lambda: list(robot.events)  # noqa: E731
        await connect_train_publish(pilot, app)
        await wait_for(pilot, lambda: has_event(robot, "stuck"), 30, "the robot stuck", events)
        stuck = next(e for e in robot.events if e["event"] == "stuck")
        assert stuck["to"] == [6, 14]  # the cell of their near side
        told = lambda: (list(robot.events), [n.message for n in app._notifications])  # noqa: E731
        await wait_for(pilot, lambda: any(e["event"] == "plan_accepted" and e.get("revision") == 2
                                          for e in robot.events), 60, "the replan taken", told)
        assert (6, 14) in app.draft.obstacles
        assert any("marked as an obstacle" in n.message for n in app._notifications)
        assert app.plan is not None and app.plan.start[0] == 6 and app.plan.start[1] < 14
        off_lane = lambda: any(e["event"] == "move_done" and e["cell"][0] != 6 for e in robot.events)  # noqa: E731
        await wait_for(pilot, off_lane, 30, "the robot leaving its lane", events)
        assert not has_event(robot, "plan_rejected") and sim.contacts == 0
