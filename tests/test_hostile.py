"""Hostile input, as an attacker on the broker, a blob URL or a file would send it: nothing crashes,
the robot stays on its own course, replays are refused, and robot text stays text on the console."""

from __future__ import annotations

import asyncio
import json
import socket
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
from blob_fixture import blob_server
from console_helpers import text_of, wait_for
from mosquitto import Broker
from robots import has_event, make_linked, make_robot, running
from waiting import until

from gridcourier.console.app import ConsoleApp
from gridcourier.console.messages import RobotMessage
from gridcourier.console.settings import ConsoleSettings
from gridcourier.errors import ConfigError, PlanError
from gridcourier.grid import Course, Direction
from gridcourier.mqtt import Backoff, connection
from gridcourier.mqtt_url import BrokerAddress
from gridcourier.protocol import (
    Command,
    Plan,
    RobotEvent,
    RobotState,
    Telemetry,
    check_robot_id,
    parse_robot_message,
    topic,
)
from gridcourier.runtime.config import RuntimeConfig, load_runtime_config
from gridcourier.runtime.jobs.state_store import SavedState, StateStore
from gridcourier.runtime.service import RobotService
from gridcourier.signing import sign

pytestmark = pytest.mark.reliability

DEEP = b'{"array": ' + b"[" * 5000 + b"]" * 5000 + b"}"
HUGE_INT = b'{"array": [' + b"9" * 5000 + b"]}"
HOSTILE_DOCUMENTS = [DEEP, HUGE_INT, b"[" * 100_000, b'{"array": ["2"], "revision": ' + b"1" * 4000 + b"}",
                     b'{"array": ["2"], "array": ["3"]}', b'{"array": [NaN]}', b'{"array": [1e999]}',
                     b'{"array": ["2"]}\xff', b'{"command": ' + b"[" * 3000]
COURSE = Course(rows=3, cols=4, source=(0, 0), destination=(2, 3), obstacles=frozenset({(0, 2), (1, 1)}))
KEY = b"k" * 32


async def checked(service: RobotService, name: str, payload: bytes) -> None:
    """Hand ``payload`` to the running service as its MQTT link would, and wait until it is read."""
    before = len(service.events)
    await service.on_mqtt(name, payload)
    await until(lambda: service.intake_idle and (name != "cmd" or len(service.events) > before), 20,
                f"the robot to read a {name} message")


async def test_one_message_never_kills_the_runtime_keyed_or_not(tmp_path: Path) -> None:
    key = tmp_path / "plan.key"
    key.write_bytes(KEY)
    key.chmod(0o600)
    plain, _ = make_robot("plain")
    keyed, _ = make_robot("keyed", plan_key_file=str(key))
    async with running([(plain, []), (keyed, [])]):
        for robot in (plain, keyed):
            for payload in HOSTILE_DOCUMENTS:
                await checked(robot, "plan", payload)
                await checked(robot, "cmd", payload)
            reasons = [e.get("reason", "") for e in robot.events if e["event"] in ("plan_rejected",
                                                                                  "command_rejected")]
            assert len(reasons) == 2 * len(HOSTILE_DOCUMENTS)
            assert all(r and "\n" not in r and len(r) < 300 for r in reasons), reasons
            # and it still drives a good plan afterwards
            good = sign(Plan(directions=(Direction.RIGHT,), plan_id=f"after-{robot.config.robot_id}",
                             created_at="2026-12-15T00:00:00Z"), KEY)
            await checked(robot, "plan", good.to_json().encode())
        await until(lambda: has_event(plain, "arrived") and has_event(keyed, "arrived"), 20,
                    "arrival after the hostile messages")


async def test_a_non_ascii_signature_is_a_rejection_not_a_crash(tmp_path: Path) -> None:
    key = tmp_path / "plan.key"
    key.write_bytes(KEY)
    key.chmod(0o600)
    robot, _ = make_robot(plan_key_file=str(key))
    doc = {"array": ["2"], "plan_id": "x", "created_at": "2026-12-15T00:00:00Z",
           "signature": "hmac-sha256:" + "é" * 64}
    async with running([(robot, [])]):
        await checked(robot, "plan", json.dumps(doc).encode())
    assert [e["reason"] for e in robot.events if e["event"] == "plan_rejected"] == \
        ["plan signature does not match: changed after signing, or signed with another key"]


async def test_the_robots_own_course_wins_over_every_plan() -> None:
    robot, _ = make_robot(course=COURSE, start_cell=COURSE.source)
    other = COURSE.with_changes(obstacles=frozenset())
    async with running([(robot, [])]):
        await checked(robot, "plan", b'{"array": ["2", "2"]}')                     # into obstacle [0, 2]
        await checked(robot, "plan", Plan(directions=(Direction.RIGHT,) * 3, course=other,
                                          plan_id="lie").to_json().encode())       # an obstacle-free copy
        await checked(robot, "plan", b'{"array": ["1"]}')                          # off the grid
        await checked(robot, "plan", b'{"array": ["3", "3", "2", "2", "2"]}')      # a good one
    reasons = [e["reason"] for e in robot.events if e["event"] == "plan_rejected"]
    assert "enters obstacle [0, 2]" in reasons[0]
    assert "plan was made for another course" in reasons[1]
    assert "leaves the grid" in reasons[2]
    accepted = [e for e in robot.events if e["event"] == "plan_accepted"]
    assert len(accepted) == 1 and accepted[0]["moves"] == 5


async def test_without_any_course_a_plan_still_cannot_drive_to_a_negative_cell() -> None:
    robot, _ = make_robot()
    async with running([(robot, [])]):
        await checked(robot, "plan", b'{"array": ["0"]}')
    assert "leaves every grid, to [0, -1]" in robot.events[-1]["reason"]
    assert robot.cell == (0, 0) and robot.plan is None


async def test_a_saved_cell_off_the_course_is_reported_not_replaced(tmp_path: Path) -> None:
    state = tmp_path / "state.json"
    StateStore(state).save(SavedState(cell=(1, 1), heading=2))              # an obstacle of COURSE
    robot, _ = make_robot(course=COURSE, start_cell=COURSE.source, state_file=str(state))
    assert robot.state == "fault" and "saved position [1, 1] is not a free cell" in (robot.fault or "")
    assert not robot.submit_plan(Plan(directions=(Direction.DOWN,)), "test")
    robot.command("resume")                                                  # placed at the start by hand
    assert robot.state == "idle" and robot.cell == (0, 0)
    assert robot.submit_plan(Plan(directions=(Direction.DOWN,)), "test")


async def test_the_papers_bare_plan_is_driven_once_across_a_broker_restart(tmp_path: Path) -> None:
    broker = Broker(tmp_path, persistent=True)   # keeps the retained plan, as a production broker does
    broker.start()
    try:
        address = BrokerAddress.parse(broker.url)
        async with connection(address) as client:
            await client.publish(topic("courier-1", "plan"), b'{"array": ["2"]}', qos=1, retain=True)
        linked = make_linked("courier-1", broker.url, backoff=Backoff(initial_s=0.2, max_s=0.5),
                             state_file=str(tmp_path / "state.json"))  # it takes retained work
        service, link = linked.service, linked.link
        assert link is not None
        async with running([(service, linked.tasks)]):
            await until(lambda: has_event(service, "arrived"), 20, "the first drive")
            broker.stop()
            await until(lambda: link.failures > 0, 20, "the link to notice")
            broker.start()
            await until(link.subscribed.is_set, 20, "the link to subscribe again (the plan comes again)")
            # a positive signal: a junk command sent after the new subscription comes back rejected,
            # and the intake has read everything before it
            async with connection(address) as client:
                await client.publish(topic("courier-1", "cmd"), b"bogus", qos=1)
            await until(lambda: has_event(service, "command_rejected") and service.intake_idle, 20,
                        "the robot to read what the new session delivered")
        accepted = [e for e in service.events if e["event"] == "plan_accepted"]
        assert len(accepted) == 1 and service.cell == (0, 1)
    finally:
        broker.stop()


def test_a_bare_plan_has_an_id_from_its_content() -> None:
    a, b = Plan.from_json(b'{"array": ["2"]}'), Plan.from_json(b'{"array": [2]}')
    assert a.plan_id == Plan.from_json(b'{"array": ["2"]}').plan_id
    assert a.plan_id != Plan.from_json(b'{"array": ["3"]}').plan_id
    assert a.plan_id.startswith("c-") and b.plan_id.startswith("c-")


async def test_a_signed_plan_without_created_at_is_refused(tmp_path: Path) -> None:
    key = tmp_path / "plan.key"
    key.write_bytes(KEY)
    key.chmod(0o600)
    robot, _ = make_robot(plan_key_file=str(key))
    async with running([(robot, [])]):
        await checked(robot, "plan", sign(Plan(directions=(Direction.RIGHT,), plan_id="p"), KEY)
                      .to_json().encode())
    assert "no readable created_at" in robot.events[-1]["reason"]


def test_the_cli_publish_always_stamps_created_at(tmp_path: Path, broker: int,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    from gridcourier.launch.main import main

    plan = tmp_path / "plan.json"
    plan.write_text('{"array": ["2"]}')
    assert main(["publish", str(plan), "--mqtt", f"mqtt://127.0.0.1:{broker}"]) == 0
    out = json.loads(capsys.readouterr().out)
    got = subprocess.run(["mosquitto_sub", "-p", str(broker), "-t", "gridcourier/courier-1/plan", "-C", "1",
                          "-W", "5"], capture_output=True, text=True, check=True).stdout
    sent = json.loads(got)
    assert sent["created_at"] and sent["plan_id"] == out["plan_id"] and not sent["plan_id"].startswith("c-")


@pytest.mark.parametrize("robot_id", ["a\tb", "a\x00b", "a b", "a/b", "a+b", "#", "", "x" * 65, "a\nb",
                                      "\x1b[2J"])
def test_robot_ids_follow_the_mqtt_topic_rules(robot_id: str) -> None:
    with pytest.raises(PlanError):
        check_robot_id(robot_id)
    with pytest.raises(ConfigError):
        RuntimeConfig(robot_id=robot_id)
    with pytest.raises((ConfigError, PlanError)):
        ConsoleSettings(robot=robot_id)


def test_robot_text_is_parsed_typed_and_bounded() -> None:
    with pytest.raises(PlanError):
        parse_robot_message("telemetry", b'{"cell": ' + b"[" * 3000)
    with pytest.raises(PlanError):
        parse_robot_message("state", b'{"move": ' + b"9" * 400 + b"}")
    with pytest.raises(PlanError):
        parse_robot_message("availability", b"\x1b]52;c;aGk=\x07")
    with pytest.raises(PlanError):
        Command.from_json(b"estop\xff")


async def test_the_console_shows_robot_text_literally_and_it_carries_no_action() -> None:
    app = ConsoleApp(COURSE, settings=ConsoleSettings(), torch_present=False)
    sent: list[str] = []

    async with app.run_test(size=(100, 30)) as pilot:
        app.action_robot = lambda command: sent.append(command)  # type: ignore[method-assign]
        hostile = "[/] [@click=app.robot('resume')]click[/] \x1b]52;c;aGk=\x07 \x1b]8;;http://x\x1b\\ \x1b[2J"
        app.post_message(RobotMessage("courier-1", "state", RobotState(state="fault", fault=hostile)))
        rejected = RobotEvent(event="plan_rejected", reason=hostile)
        app.post_message(RobotMessage("courier-1", "event", rejected))
        app.post_message(RobotMessage("courier-1", "telemetry", Telemetry(state="fault", cell=(0, 0))))
        await wait_for(pilot, lambda: "FAULT" in text_of(app, "#robot-status"), 10, "the fault shown")
        status = text_of(app, "#robot-status")
        assert "[@click=app.robot('resume')]" in status and "\x1b" not in status and "\x07" not in status
        shown = [n.message for n in app._notifications]
        assert shown and all("\x1b" not in m and "[@click=app.robot('resume')]" in m for m in shown)
        await pilot.click("#robot-status")
        await pilot.pause()
        assert sent == [] and app.is_running


async def test_the_watcher_drops_bad_messages_and_stays_connected(broker: int) -> None:
    url = f"mqtt://127.0.0.1:{broker}"
    app = ConsoleApp(COURSE, settings=ConsoleSettings(mqtt=url), torch_present=False)
    async with app.run_test(size=(100, 30)) as pilot:
        await wait_for(pilot, lambda: app.watcher is not None and app.watcher.connected, 10, "connected")
        async with connection(BrokerAddress.parse(url)) as client:
            for payload in (b'{"cell": ' + b"[" * 5000, b'{"state": "' + b"x" * 70_000 + b'"}',
                            b'{"heading": [[[[[[[[[[1]]]]]]]]]]}', b"\xff\xfe"):
                await client.publish(topic("courier-1", "telemetry"), payload)
            good = Telemetry(state="idle", cell=(0, 1)).to_json()
            await client.publish(topic("courier-1", "telemetry"), good)
        await wait_for(pilot, lambda: app.watched() is not None and app.watched().cell == (0, 1), 10,  # type: ignore[union-attr]
                       "the good message after the bad ones")
        assert app.watcher is not None and app.watcher.connected and app.watcher.dropped == 4


async def test_an_estop_key_press_sends_even_when_the_watcher_is_down(broker: int) -> None:
    url = f"mqtt://127.0.0.1:{broker}"
    linked = make_linked("courier-1", url)
    robot = linked.service
    app = ConsoleApp(COURSE, settings=ConsoleSettings(mqtt=url), torch_present=False)
    async with running([linked]), app.run_test(size=(100, 30)) as pilot:
        await wait_for(pilot, lambda: app.watcher is not None and app.watcher.connected, 10, "connected")
        app.workers.cancel_group(app, "watch")          # the watcher's link is gone
        app.watcher = None
        await pilot.press("e")
        await until(lambda: robot.state == "estop", 10, "the e-stop to reach the robot")


def test_the_blob_server_head_never_writes_and_bodies_are_bounded() -> None:
    with blob_server(base_url="http://blobs.example:8080") as base, httpx.Client(base_url=base) as http:
        made = http.post("/api/jsonBlob", content=b'{"array": ["2"]}', headers={"Host": "evil.example"})
        assert made.status_code == 201
        assert made.headers["Location"].startswith("http://blobs.example:8080/api/jsonBlob/")
        path = "/api/jsonBlob/" + made.headers["Location"].rsplit("/", 1)[1]
        head = http.request("HEAD", path, content=b'{"array": ["3"]}')
        assert head.status_code == 200 and http.get(path).json() == {"array": ["2"]}
        for body in (DEEP, HUGE_INT, b"[NaN]", b'{"a": Infinity}', b'{"a": 1, "a": 2}', b"\xff"):
            answer = http.put(path, content=body)
            assert answer.status_code == 400, body[:20]
            assert "Traceback" not in answer.text and len(answer.text) < 400
        assert http.request("PATCH", path, content=b"{}").status_code == 405
        assert http.get(path).json() == {"array": ["2"]}


def test_the_blob_server_times_out_a_body_that_never_comes() -> None:
    with blob_server(body_timeout_s=0.5) as base:
        host, port = base.removeprefix("http://").split(":")
        with socket.create_connection((host, int(port)), timeout=10) as sock:
            sock.sendall(b"POST /api/jsonBlob HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                         b"Content-Length: 100\r\n\r\n{")
            answer = sock.recv(4096)
        assert answer.startswith(b"HTTP/1.1 408")


def run_cli(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "gridcourier.launch", *args], capture_output=True,
                          text=True, cwd=cwd, check=False, timeout=60)


@pytest.mark.parametrize("content", [DEEP, HUGE_INT, b'{"rows": 1e999}', b"\xff\xfe"])
def test_hostile_files_are_one_line_errors_from_every_command(tmp_path: Path, content: bytes) -> None:
    bad = tmp_path / "bad.json"
    bad.write_bytes(content)
    for args in (["course", "show", str(bad)], ["decode", str(bad)], ["drive", str(bad)],
                 ["train", str(bad), "--algo", "q"], ["path", str(bad)]):
        done = run_cli(*args, cwd=tmp_path)
        assert done.returncode == 2 and done.stderr.count("\n") == 1, (args, done.stderr[-500:])
        assert "Traceback" not in done.stderr


async def test_config_and_state_file_mistakes_are_named(tmp_path: Path) -> None:
    toml = tmp_path / "runtime.toml"
    toml.write_bytes(b'robot_id = "caf\xe9"\n')
    with pytest.raises(ConfigError, match="is not UTF-8"):
        load_runtime_config(str(toml))
    folder = tmp_path / "state"
    folder.mkdir()
    with pytest.raises(ConfigError, match="is a directory"):
        make_robot(state_file=str(folder))
    assert folder.is_dir() and not (tmp_path / "state.corrupt").exists()
    done = run_cli("demo", "--headless", "--timeout", "nan", cwd=tmp_path)
    assert done.returncode == 2 and "--timeout" in done.stderr and done.stderr.count("\n") == 1
    for key in ("plan_key_file", "mqtt_password_file", "state_file", "mqtt_ca_file"):
        toml.write_text(f'robot_id = "r1"\n{key} = 5\n')  # a number would stat file descriptor 5
        with pytest.raises(ConfigError, match=f"{key} must be a file path"):
            load_runtime_config(str(toml))
    done = run_cli("runtime", "--config", str(toml), cwd=tmp_path)
    assert done.returncode == 2 and "Traceback" not in done.stderr and done.stderr.count("\n") == 1


def test_a_failed_save_names_the_file_not_a_temporary_one(tmp_path: Path) -> None:
    from gridcourier.fileio import atomic_write_text

    target = tmp_path / "no-such-folder" / "course.json"
    with pytest.raises(OSError) as caught:
        atomic_write_text(target, "{}")
    assert caught.value.filename == str(target) and ".tmp" not in str(caught.value)


def test_saved_files_get_the_usual_mode_and_settings_stay_private(tmp_path: Path) -> None:
    import stat
    import subprocess
    import sys

    # a fresh process with a known umask: courses, plans and pictures are shared files (0644 under
    # umask 022, as the editor or cp would make them), an existing file keeps its mode, and what may
    # hold a password (the console's settings) or the robot's own state is owner-only
    code = ("import os, sys\nos.umask(0o022)\nfrom gridcourier.fileio import atomic_write_text\n"
            "d = sys.argv[1]\natomic_write_text(d + '/course.json', '{}')\n"
            "open(d + '/shared.json', 'w').close(); os.chmod(d + '/shared.json', 0o664)\n"
            "atomic_write_text(d + '/shared.json', '{}')\n"
            "atomic_write_text(d + '/settings.toml', 'x', private=True)\n")
    subprocess.run([sys.executable, "-c", code, str(tmp_path)], check=True)
    modes = {name: stat.S_IMODE((tmp_path / name).stat().st_mode)
             for name in ("course.json", "shared.json", "settings.toml")}
    assert modes == {"course.json": 0o644, "shared.json": 0o664, "settings.toml": 0o600}


async def test_a_plan_flood_is_dropped_and_reported_once_while_commands_go_first() -> None:
    from gridcourier.runtime.link.plan_intake import MAX_PENDING

    robot, _ = make_robot()
    async with running([(robot, [])]):
        for i in range(200):
            await robot.on_mqtt("plan", b'{"array": ["9"], "plan_id": "junk-%d"}' % i)
        await robot.on_mqtt("cmd", b"estop")                       # taken at once, not queued
        assert robot.state == "estop"
        await until(lambda: robot.intake_idle, 20, "the intake to catch up")
    rejected = [e for e in robot.events if e["event"] == "plan_rejected"]
    dropped = [e for e in rejected if "dropped unread" in e["reason"]]
    assert len(dropped) == 1 and len(rejected) <= MAX_PENDING + 2
    counted = int(dropped[0]["reason"].split()[0])
    assert counted + len(rejected) - 1 == 200                      # every plan is accounted for


def test_the_robots_course_comes_from_its_configuration_or_the_flag(tmp_path: Path) -> None:
    course = tmp_path / "course.json"
    course.write_text(json.dumps(COURSE.to_dict()))
    toml = tmp_path / "runtime.toml"
    toml.write_text(f"course_file = {str(course)!r}\n")
    from_file = load_runtime_config(str(toml))
    assert from_file.course == COURSE and from_file.start_cell == COURSE.source
    other = tmp_path / "other.json"
    other.write_text(json.dumps(COURSE.with_changes(obstacles=frozenset()).to_dict()))
    assert load_runtime_config(str(toml), course_file=str(other)).course.obstacles == frozenset()  # type: ignore[union-attr]
    with pytest.raises(ConfigError, match="not a free cell"):
        RuntimeConfig(course=COURSE, start_cell=(1, 1))


@pytest.mark.parametrize("delay_ms", [0, 1, 3, 10, 30])
async def test_a_cancelled_link_stops_whenever_the_cancel_lands(broker: int, delay_ms: int) -> None:
    """Regression: a cancel that aiomqtt turned into an MqttError while connecting was taken for a
    lost connection, and the link reconnected forever instead of stopping."""
    from gridcourier.runtime.link.mqtt_link import MqttLink

    async def nothing(name: str, payload: bytes) -> None:
        return None

    for _ in range(5):
        link = MqttLink(f"mqtt://127.0.0.1:{broker}", "cancel-bot", nothing)
        task = asyncio.create_task(link.run())
        await asyncio.sleep(delay_ms / 1000)
        task.cancel()
        done, _ = await asyncio.wait([task], timeout=10)
        assert done, f"the link did not stop after a cancel {delay_ms} ms in"
