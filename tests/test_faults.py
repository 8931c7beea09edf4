"""Faults injected and survived: the broker restarting mid-route, blob outages, signals and restarts,
e-stop under load, corrupt saved files."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import signal
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import aiomqtt
import httpx
import pytest
from console_helpers import text_of, train, wait_for
from mosquitto import Broker
from robots import has_event, make_linked, make_robot
from waiting import until

from gridcourier.console.app import ConsoleApp
from gridcourier.console.settings import ConsoleSettings
from gridcourier.errors import CourseError, ModelError
from gridcourier.grid import Course, Direction
from gridcourier.mqtt import Backoff
from gridcourier.protocol import Plan, topic
from gridcourier.runtime.jobs.state_store import SavedState, StateStore
from gridcourier.runtime.link.blob_poller import BlobPoller

pytestmark = pytest.mark.reliability
EXE = str(Path(sys.executable).parent / "gridcourier")
LINE = Course(rows=1, cols=5, source=(0, 0), destination=(0, 4), name="line")
RIGHT4 = Plan(directions=(Direction.RIGHT,) * 4, plan_id="line-4", course=LINE, start=(0, 0))


async def publish(url: str, robot: str, plan: Plan) -> None:
    host, port = url.removeprefix("mqtt://").split(":")
    async with aiomqtt.Client(host, int(port)) as client:
        await client.publish(topic(robot, "plan"), plan.to_json(), qos=1, retain=True)


async def test_broker_dies_mid_route_robot_finishes_and_delivers_its_events_later(tmp_path: Path) -> None:
    broker = Broker(tmp_path)  # persistence on, like a real deployment
    broker.start()
    try:
        # a dashboard with a persistent session: QoS 1 events wait for it across the outage
        host, port = "127.0.0.1", broker.port
        async with aiomqtt.Client(host, port, identifier="dashboard", clean_session=False) as dash:
            await dash.subscribe(topic("courier-1", "event"), qos=1)
        linked = make_linked(mqtt_url=broker.url, backoff=Backoff(initial_s=0.5, max_s=1.0))
        service, link = linked.service, linked.link
        assert link is not None
        task = asyncio.create_task(service.run(linked.tasks))
        await asyncio.wait_for(link.subscribed.wait(), 20)  # live: a robot without a state file
        await publish(broker.url, "courier-1", RIGHT4)      # takes no retained plan
        await until(lambda: sum(e["event"] == "move_done" for e in service.events) >= 1, 20, "first move")
        broker.stop()                                              # the fault, mid-route
        await until(lambda: has_event(service, "arrived"), 30, "arrival with the broker down")
        assert not link.connected and service.cell == (0, 4)
        broker.start()
        await until(lambda: link.connected, 15, "reconnection")
        got: list[str] = []
        async with aiomqtt.Client(host, port, identifier="dashboard", clean_session=False) as dash:
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(5):
                    async for msg in dash.messages:
                        got.append(json.loads(msg.payload)["event"])  # type: ignore[arg-type]
                        if got[-1] == "arrived":
                            break
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        assert got.count("move_done") == 4 and got[-1] == "arrived", got  # nothing lost
    finally:
        broker.stop()


async def test_console_shows_offline_then_online_across_a_broker_restart(tmp_path: Path) -> None:
    broker = Broker(tmp_path, persistent=False)
    broker.start()
    linked = make_linked(mqtt_url=broker.url, backoff=Backoff(initial_s=0.25, max_s=0.5))
    service = linked.service
    robot_task = asyncio.create_task(service.run(linked.tasks))
    app = ConsoleApp(Course(rows=1, cols=3, source=(0, 0), destination=(0, 2)),
                     settings=ConsoleSettings(mqtt=broker.url), torch_present=True)
    try:
        async with app.run_test(size=(100, 30)) as pilot:
            await wait_for(pilot, lambda: app.watched() is not None and app.watched().online, 10, "online")
            broker.stop()
            await wait_for(pilot, lambda: "OFFLINE" in text_of(app, "#status"), 10, "link down")
            assert app.watched().online is False  # type: ignore[union-attr]
            broker.start()
            await wait_for(pilot, lambda: "mqtt: connected" in text_of(app, "#status"), 15, "link up")
            await wait_for(pilot, lambda: app.watched().online is True, 15, "robot online")  # type: ignore[union-attr]
            await train(pilot, app, "q")                 # and the loop still works, with no restart
            await pilot.press("p")
            await wait_for(pilot, lambda: has_event(service, "arrived"), 30, "arrival")
    finally:
        robot_task.cancel()
        await asyncio.gather(robot_task, return_exceptions=True)
        broker.stop()


async def test_blob_poller_keeps_the_last_good_plan_through_timeouts_with_backoff_and_jitter() -> None:
    bodies = [b'{"array": ["2"], "plan_id": "good"}', b"<html>502</html>", b'{"array": ["2",', b"TIMEOUT",
              b"TIMEOUT", b'{"array": ["2"], "plan_id": "good"}']
    calls = 0

    async def handler(request: httpx.Request) -> httpx.Response:
        nonlocal calls
        body = bodies[min(calls, len(bodies) - 1)]
        calls += 1
        if body == b"TIMEOUT":
            raise httpx.ReadTimeout("no answer", request=request)
        status = 500 if body.startswith(b"<html>") else 200
        return httpx.Response(status, content=body)

    got: list[Any] = []
    delays: list[float] = []

    async def on_document(document: Any) -> None:
        got.append(document)

    async def fake_sleep(seconds: float) -> None:
        delays.append(seconds)
        if len(delays) >= len(bodies):
            raise asyncio.CancelledError

    poller = BlobPoller("http://blob.test/api/jsonBlob/1", 1.0, on_document,
                        transport=httpx.MockTransport(handler), sleep=fake_sleep)
    with pytest.raises(asyncio.CancelledError):
        await poller.run()
    assert got == [{"array": ["2"], "plan_id": "good"}]          # the last good plan, taken once
    assert 0.9 <= delays[0] <= 1.1                               # healthy: the interval
    assert delays[1] > delays[0] * 1.5 and delays[3] > delays[2] * 1.5   # failures: backing off
    assert 0.9 <= delays[5] <= 1.1                               # recovered: the interval again
    assert len({round(d / 2 ** i, 6) for i, d in enumerate(delays[:5])}) > 1  # jittered


async def start_runtime(broker: Broker, state: Path, course: Path) -> asyncio.subprocess.Process:
    brisk = state.with_name("brisk.toml")  # a quicker simulated robot: the same moves, less waiting
    brisk.write_text("[drive]\nmax_speed_m_s = 0.55\nturn_speed_m_s = 0.35\n")
    return await asyncio.create_subprocess_exec(
        EXE, "runtime", "--config", str(brisk), "--backend", "sim", "--mqtt", broker.url, "--robot", "bot9",
        "--course", str(course), "--state-file", str(state), stdout=asyncio.subprocess.DEVNULL,
        stderr=asyncio.subprocess.PIPE)


def saved(state: Path) -> SavedState | None:
    try:
        return SavedState.from_json(state.read_text())
    except (OSError, ValueError):
        return None


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGKILL])
async def test_restart_after_a_signal_mid_move_resumes_without_redriving(tmp_path: Path,
                                                                          sig: signal.Signals) -> None:
    broker = Broker(tmp_path, persistent=False)
    broker.start()
    state, course = tmp_path / "state.json", tmp_path / "line.json"
    course.write_text(json.dumps(LINE.to_dict()))
    proc = await start_runtime(broker, state, course)
    try:
        await publish(broker.url, "bot9", replace(RIGHT4, robot_id="bot9"))  # retained: no wait for it
        await until(lambda: (s := saved(state)) is not None and s.done >= 2, 30, "two moves done")
        proc.send_signal(sig)
        code = await asyncio.wait_for(proc.wait(), 15)
        assert code == (-9 if sig == signal.SIGKILL else 0)
        before = saved(state)
        assert before is not None and not before.finished and before.cell == (0, before.done)
        events: list[dict[str, Any]] = []
        async with aiomqtt.Client("127.0.0.1", broker.port) as watch:
            await watch.subscribe(topic("bot9", "event"), qos=1)
            proc = await start_runtime(broker, state, course)
            async with asyncio.timeout(30):
                async for msg in watch.messages:
                    events.append(json.loads(msg.payload))  # type: ignore[arg-type]
                    if events[-1]["event"] == "arrived":
                        break
        accepted = [e for e in events if e["event"] == "plan_accepted"]
        assert accepted and accepted[0]["resumed_from"] == before.done
        moves = [e["move"] for e in events if e["event"] == "move_done"]
        assert moves == list(range(before.done, 4))                 # only the moves not yet done
        assert events[-1]["cell"] == [0, 4]
        # the state is written on its own thread: give the last write a moment to land
        await until(lambda: (s := saved(state)) is not None and s.finished, 5, "the final state")
        after = saved(state)
        assert after is not None and after.finished and after.cell == (0, 4)
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
        broker.stop()


async def test_estop_wins_within_100ms_while_plans_and_commands_flood_in(tmp_path: Path) -> None:
    broker = Broker(tmp_path, persistent=False)
    broker.start()
    linked = make_linked(mqtt_url=broker.url)
    service, link = linked.service, linked.link
    assert link is not None
    task = asyncio.create_task(service.run(linked.tasks))
    try:
        await asyncio.wait_for(link.subscribed.wait(), 20)
        await publish(broker.url, "courier-1", replace(RIGHT4, robot_id="courier-1"))
        await until(lambda: service.state == "driving" and max(map(abs, service.hw.duty)) > 0.05,  # type: ignore[attr-defined]
                    20, "driving")
        latencies: list[float] = []
        async with aiomqtt.Client("127.0.0.1", broker.port) as client:
            for _ in range(300):  # a flood of junk and foreign plans ahead of the e-stop
                await client.publish(topic("courier-1", "plan"), b'{"array": ["9"]}', qos=0)
                await client.publish(topic("courier-1", "cmd"), b'{"command": "dance"}', qos=0)
            t0 = time.perf_counter()
            await client.publish(topic("courier-1", "cmd"), b'{"command": "estop"}', qos=1)
            await until(lambda: service.hw.duty == (0.0, 0.0), 2, "motors off")  # type: ignore[attr-defined]
            latencies.append(time.perf_counter() - t0)
            await client.publish(topic("courier-1", "plan"), replace(RIGHT4, robot_id="courier-1").to_json(),
                                 qos=1)
            await asyncio.sleep(0.5)
        assert latencies[0] < 0.1, latencies
        assert service.state == "estop" and service.hw.duty == (0.0, 0.0)  # type: ignore[attr-defined]
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        broker.stop()


def test_corrupt_state_falls_back_to_the_previous_copy_and_keeps_the_bad_one(tmp_path: Path) -> None:
    store = StateStore(tmp_path / "state.json")
    store.save(SavedState(cell=(1, 1), heading=2))
    store.save(SavedState(cell=(1, 2), heading=2))
    (tmp_path / "state.json").write_text('{"version": 1, "cell": [1, ')   # truncated by a crash
    fresh = StateStore(tmp_path / "state.json")
    back = fresh.load()
    assert back is not None and back.cell == (1, 1)
    assert fresh.problem is not None and "is corrupt" in fresh.problem
    assert (tmp_path / "state.json.corrupt").read_text().startswith('{"version": 1')
    (tmp_path / "state.json.prev").write_text("\x00garbage")
    assert StateStore(tmp_path / "state.json").load() is None  # nothing good left: start fresh


async def test_service_reports_a_corrupt_state_file(tmp_path: Path) -> None:
    (tmp_path / "state.json").write_text("not json")
    service, _ = make_robot(state_file=str(tmp_path / "state.json"))
    assert "is corrupt" in (service.status().state_problem or "")
    assert service.cell == (0, 0)


def test_a_failed_save_keeps_the_last_good_course(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from gridcourier.rl.course import load_course, save_course

    path = tmp_path / "course.json"
    save_course(path, LINE)
    good = path.read_text()

    def full_disk(fd: int) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", full_disk)
    with pytest.raises(OSError):
        save_course(path, LINE.with_changes(obstacles={(0, 2)}))
    monkeypatch.undo()
    assert path.read_text() == good and load_course(path) == LINE
    assert [p.name for p in tmp_path.iterdir()] == ["course.json"]     # no temporary left behind


def test_truncated_course_and_model_files_are_clear_errors(tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    from gridcourier.launch.main import main
    from gridcourier.rl.course import load_course
    from gridcourier.rl.qlearning import QModel

    course = tmp_path / "c.json"
    course.write_text(json.dumps(LINE.to_dict())[:25])
    with pytest.raises(CourseError, match=r"c\.json"):
        load_course(course)
    course.write_text(json.dumps(LINE.to_dict()))
    model = tmp_path / "q.npz"
    out = str(tmp_path / "p.json")
    assert main(["train", str(course), "--algo", "q", "--model", str(model), "--out", out]) == 0
    model.write_bytes(model.read_bytes()[:40])
    with pytest.raises(ModelError, match="not a gridcourier Q model"):
        QModel.load(model)
    capsys.readouterr()
    assert main(["path", str(model)]) == 2
    assert capsys.readouterr().err.count("\n") == 1


async def test_service_keeps_driving_when_the_state_disk_fails(tmp_path: Path,
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    folder = tmp_path / "ro"
    folder.mkdir()
    service, _ = make_robot(state_file=str(folder / "state.json"))

    def broken(*_: object) -> None:
        raise OSError(30, "Read-only file system")

    monkeypatch.setattr(service.store, "save", broken)
    service.submit_document({"array": ["2"]}, "mqtt")
    task = asyncio.create_task(service.run())
    try:
        await until(lambda: has_event(service, "arrived"), 20, "arrival")
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
    assert service.cell == (0, 1)
