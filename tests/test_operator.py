"""The console's operator work without Textual: results, plans, signing, publishing, replanning."""

from __future__ import annotations

import json
from pathlib import Path

import httpx
import pytest
from blob_fixture import blob_server
from mosquitto import free_port

from gridcourier.console.operator import NotNow, Operator, run_training
from gridcourier.console.robots import RobotView
from gridcourier.console.settings import ConsoleSettings
from gridcourier.grid import Course, Direction, directions_to_cells
from gridcourier.mqtt import connection
from gridcourier.mqtt_url import BrokerAddress
from gridcourier.protocol import Plan, Telemetry, topic
from gridcourier.rl.qlearning import QConfig
from gridcourier.rl.training import Cancel
from gridcourier.signing import verify

OPEN = Course(rows=3, cols=4, source=(0, 0), destination=(0, 3))


def trained(course: Course = OPEN) -> Operator:
    operator = Operator()
    reports: list[object] = []
    result = run_training("q", course, QConfig(seed=0), Cancel(), reports.append, hz=1e9)
    assert result.optimal and reports, "q-learning reports progress and finds the shortest path"
    operator.record(result, trained_on=7)
    return operator


def test_a_result_is_publishable_only_on_the_revision_it_was_trained_on() -> None:
    operator = trained()
    settings = ConsoleSettings(mqtt="mqtt://127.0.0.1:1")
    with pytest.raises(NotNow, match="course changed since training"):
        operator.plan_to_publish(8, settings)
    with pytest.raises(NotNow, match="nowhere to publish"):
        operator.plan_to_publish(7, ConsoleSettings())
    plan = operator.plan_to_publish(7, settings)
    assert plan.directions == (Direction.RIGHT,) * 3 and plan.start == (0, 0)
    assert plan.robot_id == "courier-1" and plan.algo == "q" and plan.created_at
    with pytest.raises(NotNow, match="train first"):
        Operator().plan_to_publish(0, settings)


def test_progress_reports_are_throttled() -> None:
    reports: list[object] = []
    clock = iter(range(10**6)).__next__  # one "second" per call: every report passes at 1 Hz
    run_training("q", OPEN, QConfig(seed=0), Cancel(), reports.append, hz=1.0, clock=lambda: float(clock()))
    passed = len(reports)
    reports.clear()
    run_training("q", OPEN, QConfig(seed=0), Cancel(), reports.append, hz=1.0, clock=lambda: 0.0)
    assert passed > 1 and len(reports) == 1


async def test_publish_goes_to_the_broker_and_the_blob_server_signed(broker: int, tmp_path: Path) -> None:
    key = tmp_path / "plan.key"
    key.write_bytes(b"k" * 32)
    key.chmod(0o600)
    with blob_server() as base:
        url = f"mqtt://127.0.0.1:{broker}"
        settings = ConsoleSettings(mqtt=url, jsonblob=f"{base}/api/jsonBlob", key_file=str(key))
        operator = trained()
        plan = operator.plan_to_publish(7, settings)
        first = [o async for o in operator.publish(plan, settings)]
        assert [(o.target, o.ok) for o in first] == [("mqtt", True), ("jsonblob", True)]
        blob = operator.blob_url
        assert blob is not None and blob.startswith(f"{base}/api/jsonBlob/")
        again = [o async for o in operator.publish(plan, settings)]
        assert operator.blob_url == blob and all(o.ok for o in again)  # PUT to the same blob
        async with httpx.AsyncClient() as http:
            stored = Plan.from_dict((await http.get(blob)).json())
        verify(stored, b"k" * 32)
        async with connection(BrokerAddress.parse(url)) as client:
            await client.subscribe(topic("courier-1", "plan"), qos=1)
            async for msg in client.messages:  # the retained copy
                assert isinstance(msg.payload, bytes)
                assert json.loads(msg.payload)["plan_id"] == plan.plan_id
                break
        assert operator.publish_status == {"mqtt": "ok " + again[0].detail,
                                           "jsonblob": "ok " + blob}


async def test_each_target_fails_on_its_own() -> None:
    settings = ConsoleSettings(mqtt=f"mqtt://127.0.0.1:{free_port()}",
                               jsonblob=f"http://127.0.0.1:{free_port()}/api/jsonBlob")
    operator = trained()
    outcomes = [o async for o in operator.publish(operator.plan_to_publish(7, settings), settings)]
    assert [(o.target, o.ok) for o in outcomes] == [("mqtt", False), ("jsonblob", False)]
    assert operator.publish_status["jsonblob"].startswith("FAILED cannot reach")


def test_replanning_publishes_the_next_revision_from_the_robots_next_cell() -> None:
    operator = trained()
    plan = operator.plan_to_publish(7, ConsoleSettings(mqtt="mqtt://127.0.0.1:1"))
    view = RobotView("courier-1")
    assert not operator.blocked(view, frozenset({(0, 2)}))      # not seen driving: nothing to do
    view.apply(Telemetry(state="driving", cell=(0, 0), next_cell=(0, 1), heading=Direction.RIGHT,
                         plan_id=plan.plan_id), 1.0)
    assert operator.blocked(view, frozenset({(0, 2)})) and not operator.blocked(view, frozenset({(2, 2)}))
    draft = OPEN.with_changes(obstacles=frozenset({(0, 2)}))
    course = operator.replan_course(draft, view)
    assert course.source == (0, 1)
    result = run_training("q", course, QConfig(seed=0), Cancel(), lambda p: None)
    second = operator.replanned(result)
    assert second.plan_id == plan.plan_id and second.revision == 2 and second.start == (0, 1)
    cells = directions_to_cells((0, 1), second.directions)
    assert (0, 2) not in cells and cells[-1] == (0, 3) and len(cells) - 1 == 4


def test_no_replan_without_a_published_plan() -> None:
    with pytest.raises(NotNow, match="nothing to replan"):
        Operator().replan_course(OPEN, RobotView("courier-1"))
