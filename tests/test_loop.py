"""The whole loop against real servers: train, publish (MQTT or blob server), robots drive and arrive."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import pytest
from blob_fixture import blob_server
from mosquitto import free_port
from robots import make_linked, make_robot, run_until_arrived

from gridcourier.launch.main import main
from gridcourier.runtime.service import RobotService

COURSE = '{"rows": 3, "cols": 3, "source": [0, 0], "destination": [2, 2], "obstacles": [[1, 1]]}'



def trained_plan(tmp_path: Path) -> tuple[Path, Path]:
    course = tmp_path / "course.json"
    course.write_text(COURSE)
    plan = tmp_path / "plan.json"
    assert main(["train", str(course), "--algo", "q", "--out", str(plan)]) == 0
    return course, plan


def test_train_publish_mqtt_two_robots_drive_and_arrive(broker: int, tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    course, plan = trained_plan(tmp_path)
    url = f"mqtt://127.0.0.1:{broker}"
    capsys.readouterr()
    for robot in ("left-bot", "right-bot"):
        assert main(["publish", str(plan), "--course", str(course), "--mqtt", url, "--robot", robot]) == 0
        out = json.loads(capsys.readouterr().out)
        assert out["mqtt"] == "published" and out["robot_id"] == robot
    # The plans are retained: robots that connect afterwards still get them.
    async def go() -> list[tuple[RobotService, list[Any]]]:
        # (a robot takes retained work only with a state file, which tells it what it drove before)
        robots = [make_robot(name, url, state_file=str(tmp_path / f"{name}.json"))
                  for name in ("left-bot", "right-bot")]
        await run_until_arrived(robots)
        return robots

    for service, _ in asyncio.run(go()):
        assert service.cell == (2, 2)
        assert [e["event"] for e in service.events].count("plan_accepted") == 1


def test_train_publish_to_blob_server_robot_polls_and_arrives(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    _, plan = trained_plan(tmp_path)
    with blob_server() as base:
        capsys.readouterr()
        assert main(["publish", str(plan), "--jsonblob", f"{base}/api/jsonBlob"]) == 0
        blob_url = json.loads(capsys.readouterr().out)["jsonblob"]
        assert blob_url.startswith(f"{base}/api/jsonBlob/")

        async def go() -> RobotService:
            service, tasks = make_robot(poll_interval_s=0.2, jsonblob_url=blob_url)
            await run_until_arrived([(service, tasks)])
            return service

        service = asyncio.run(go())
        # Publishing again PUTs the same blob URL.
        assert main(["publish", str(plan), "--jsonblob", blob_url]) == 0
        assert json.loads(capsys.readouterr().out)["jsonblob"] == blob_url
    assert service.cell == (2, 2)
    names = [e["event"] for e in service.events]
    assert names[-1] == "arrived" and names.count("plan_accepted") == 1  # polled often, taken once


def run(argv: list[str]) -> int | str | None:
    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code


def test_publish_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _, plan = trained_plan(tmp_path)
    capsys.readouterr()
    assert run(["publish", str(plan)]) == 2
    assert "nothing to publish to" in capsys.readouterr().err
    port = free_port()
    assert run(["publish", str(plan), "--mqtt", f"mqtt://127.0.0.1:{port}"]) == 3  # network, not input
    err = capsys.readouterr().err
    assert f"cannot publish to mqtt://127.0.0.1:{port}" in err and err.count("\n") == 1
    assert run(["publish", str(plan), "--jsonblob", f"http://127.0.0.1:{port}/api/jsonBlob"]) == 3
    assert "cannot reach" in capsys.readouterr().err


def test_cmd_stops_a_driving_robot_and_is_one_line_when_the_broker_is_away(
        broker: int, capsys: pytest.CaptureFixture[str]) -> None:
    from gridcourier.grid import Direction
    from gridcourier.protocol import Plan

    url = f"mqtt://127.0.0.1:{broker}"

    async def go() -> RobotService:
        robot = make_linked("cmd-bot", url)
        service, link = robot.service, robot.link
        assert link is not None
        task = asyncio.create_task(service.run(robot.tasks))
        try:
            await asyncio.wait_for(link.subscribed.wait(), 20)  # both connections up: cmd is heard
            service.submit_plan(Plan(directions=(Direction.RIGHT,) * 2, plan_id="c1"), "test")
            while service.state != "driving":
                await asyncio.sleep(0.02)
            code = await asyncio.to_thread(main, ["cmd", "estop", "--mqtt", url, "--robot", "cmd-bot"])
            assert code == 0
            for _ in range(100):
                if service.state == "estop":
                    break
                await asyncio.sleep(0.02)
            return service
        finally:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)

    service = asyncio.run(go())
    assert service.state == "estop"
    assert json.loads(capsys.readouterr().out.splitlines()[-1]) == {
        "robot_id": "cmd-bot", "command": "estop", "sent": True, "answer": "accepted"}
    assert main(["cmd", "stop", "--mqtt", f"mqtt://127.0.0.1:{free_port()}"]) == 3
    err = capsys.readouterr().err
    assert err.startswith("gridcourier: error: cannot reach mqtt://127.0.0.1:") and err.count("\n") == 1
