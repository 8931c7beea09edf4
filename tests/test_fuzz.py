"""Hypothesis fuzzing of every parser: each input is accepted or gets its own clear error; none
raises anything else, and none moves a motor.

``FUZZ_EXAMPLES`` inputs per test (the README's reliability table counts them).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import string
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from gridcourier.console.literal import literal
from gridcourier.console.robots import RobotView
from gridcourier.console.settings import load_settings
from gridcourier.console.telemetry_panel import describe
from gridcourier.errors import ConfigError, CourseError, GridcourierError, ModelError, PlanError
from gridcourier.grid import directions_to_cells
from gridcourier.hub.blob_server import BlobStore, create_app
from gridcourier.protocol import Command, Plan, RobotEvent, RobotState, check_robot_id, parse_robot_message
from gridcourier.rl.course import parse_course
from gridcourier.rl.qlearning import QModel
from gridcourier.runtime.config import DriveConfig, RuntimeConfig, load_runtime_config
from gridcourier.runtime.hardware.sim import SimParams, SimRobot
from gridcourier.runtime.jobs.state_store import SavedState
from gridcourier.runtime.link.intake import ThreadChecker
from gridcourier.runtime.motion.clock import SimulatedClock
from gridcourier.runtime.service import RobotService

pytestmark = pytest.mark.reliability

FUZZ_EXAMPLES = 300
fuzz = settings(max_examples=FUZZ_EXAMPLES, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.floats(allow_nan=False)
    | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=6) | st.dictionaries(st.text(max_size=10), inner, max_size=6),
    max_leaves=30)

VALID_PLAN = {"array": ["2", "2", "3"], "plan_id": "p", "revision": 1, "robot_id": "courier-1",
              "course": {"rows": 3, "cols": 3, "source": [0, 0], "destination": [1, 2]}, "start": [0, 0],
              "heading": 2, "algo": "q", "created_at": "2026-12-13T00:00:00Z"}
VALID_COURSE = {"rows": 3, "cols": 4, "source": [0, 0], "destination": [2, 3], "obstacles": [[1, 1]]}


def mutated(document: dict[str, Any]) -> st.SearchStrategy[dict[str, Any]]:
    """A valid document with some fields replaced by arbitrary values, or dropped."""
    return st.fixed_dictionaries({}, optional={k: st.just(v) | json_values for k, v in document.items()}) | \
        st.dictionaries(st.sampled_from(sorted(document)), json_values, max_size=4).map(
            lambda changes: {**document, **changes})


def as_bytes(value: Any) -> bytes:
    return json.dumps(value).encode()


#: Strings an attacker would put in any text field: markup, terminal escapes, controls, reordering.
HOSTILE_TEXT = ["[/]", "[b]", "[@click=app.robot('resume')]go[/]", "\x1b[2J", "\x1b]52;c;aGk=\x07",
                "\x1b]8;;http://x\x1b\\link\x1b]8;;\x1b\\", "\x00", "\t", "\u202eevil", "\x9b31m", "\ud800"]
hostile_text = (st.sampled_from(HOSTILE_TEXT) | st.text(st.characters(codec="utf-8"), max_size=40)
                | st.lists(st.sampled_from(HOSTILE_TEXT), min_size=1, max_size=4).map("".join))


def _nest(depth: int, kind: str, leaf: bytes) -> bytes:
    opening, closing = (b"[", b"]") if kind == "list" else (b'{"a":', b"}")
    return opening * depth + leaf + closing * depth


#: Structure, not only bytes: deep nesting, huge integers, non-finite numbers, duplicate keys,
#: hostile strings in real fields, padding up to and past the limits.
structured = st.one_of(
    st.builds(_nest, st.integers(5, 4000), st.sampled_from(["list", "dict"]),
              st.sampled_from([b"1", b'"2"', b""])),
    st.builds(lambda n, d: b'{"array": ' + _nest(d, "list", b'"2"') + b', "n": ' + b"9" * n + b"}",
              st.integers(1, 5000), st.integers(0, 8)),
    st.sampled_from([b"NaN", b"Infinity", b"-Infinity", b"1e999", b"-1e400"]).map(
        lambda v: b'{"array": ["2"], "revision": ' + v + b"}"),
    st.builds(lambda k: b'{"%s": ["2"], "%s": ["3"]}' % (k, k),
              st.sampled_from([b"array", b"plan_id", b"x"])),
    st.builds(lambda field, text: json.dumps({**VALID_PLAN, field: text}).encode(),
              st.sampled_from(["plan_id", "robot_id", "algo", "created_at", "signature"]), hostile_text),
    st.builds(lambda text: json.dumps({"command": text}).encode(), hostile_text),
    st.builds(lambda pad: b" " * pad + b'{"array": ["2"]}', st.integers(0, 70_000)),
)

payloads = (st.binary(max_size=300) | json_values.map(as_bytes) | mutated(VALID_PLAN).map(as_bytes)
            | st.text(alphabet=string.printable, max_size=200).map(str.encode) | structured)


@fuzz
@given(text=st.text(max_size=400) | json_values.map(json.dumps) | mutated(VALID_COURSE).map(json.dumps)
       | st.text(alphabet="SD.#\n; ", max_size=200))
def test_course_files(text: str) -> None:
    try:
        parse_course(text)
    except CourseError as exc:
        assert str(exc) and "\n" not in str(exc)


@fuzz
@given(payload=payloads)
def test_plan_documents(payload: bytes) -> None:
    try:
        plan = Plan.from_json(payload)
    except PlanError as exc:
        assert str(exc) and "\n" not in str(exc)
        return
    assert Plan.from_json(plan.to_json()) == plan  # what is accepted round-trips


@fuzz
@given(payload=payloads | st.sampled_from([b"estop", b'{"command": "stop"}', b'{"command": 3}']))
def test_command_payloads(payload: bytes) -> None:
    try:
        assert Command.from_json(payload).command in ("stop", "resume", "estop")
    except PlanError as exc:
        assert str(exc)


#: plans a robot at [0, 0] must take: bare arrays going right and down, and the full valid plan
good_plans = (st.lists(st.sampled_from(["2", "3", 2, 3]), min_size=1, max_size=4).map(
    lambda array: as_bytes({"array": array})) | st.just(as_bytes(VALID_PLAN)))


async def feed_a_robot(name: str, payload: bytes, checked: Callable[[RobotService], bool]
                       ) -> tuple[RobotService, SimRobot, bool, tuple[float, float]]:
    """A running robot at [0, 0] (encoder-PID loop and all) given ``payload`` on topic ``name``:
    once ``checked`` says it has been dealt with, a simulated second to act on it. Returns the
    service, its robot, whether a motor moved, and where the robot stood before."""
    clock = SimulatedClock()
    sim = SimRobot(clock, cell=(0, 0))
    start = (sim.pose.x, sim.pose.y)
    service = RobotService(RuntimeConfig(), sim, clock, checker=ThreadChecker)
    task = asyncio.create_task(service.run())
    await clock.sleep_until(0.1)
    await service.on_mqtt(name, payload)
    while not checked(service):                 # checked off the loop, in real time
        await asyncio.sleep(0.001)
    moved = False
    read_at = clock.now()
    while clock.now() < read_at + 1.0:          # time for the executor to act on whatever came
        await clock.sleep_until(clock.now() + 0.02)
        moved = moved or sim.duty != (0.0, 0.0)
    task.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await task
    return service, sim, moved, start


@fuzz
@given(name=st.sampled_from(["plan", "cmd", "telemetry", "other"]), payload=payloads | good_plans)
@example(name="plan", payload=as_bytes(VALID_PLAN))
def test_robot_mqtt_payloads_never_move_a_motor_unless_the_plan_is_good(name: str, payload: bytes) -> None:
    async def go() -> None:
        service, sim, moved, start = await feed_a_robot(name, payload, lambda s: s.intake_idle)
        accepted = [e for e in service.events if e["event"] == "plan_accepted"]
        if not accepted:
            assert not moved and service.plan is None and (sim.pose.x, sim.pose.y) == start
            return
        plan = Plan.from_json(payload)              # only a real plan, from this cell, is driven
        assert name == "plan" and len(accepted) == 1
        assert plan.start in (None, (0, 0)) and (plan.course is None or plan.start_cell == (0, 0))
        assert service.plan is not None and service.plan.directions == plan.directions
        assert service.cell in directions_to_cells((0, 0), plan.directions)
        assert sim.duty == (0.0, 0.0)               # stopped in finally

    asyncio.run(go())


VALID_JOB = {"version": 1, "kind": "job", "job_id": "j", "robot_id": "courier-1", "start": [0, 0],
             "created_at": "2026-12-13T00:00:00Z",
             "stops": [{"name": "a", "cell": [0, 2], "wait": "confirm", "array": ["2", "2"]},
                       {"cell": [1, 2], "wait": 1.5, "array": ["3"]}]}
job_stops = st.fixed_dictionaries({}, optional={"cell": json_values, "array": json_values,
                                                "wait": json_values, "name": json_values})


@fuzz
@given(payload=payloads | mutated(VALID_JOB).map(as_bytes)
       | st.lists(job_stops, max_size=3).map(lambda stops: as_bytes(VALID_JOB | {"stops": stops})))
@example(payload=as_bytes(VALID_JOB))
def test_job_payloads_never_move_a_motor_unless_the_job_is_good(payload: bytes) -> None:
    from gridcourier.jobs import Job

    def checked(service: RobotService) -> bool:
        return not payload or any(e["event"] in ("job_accepted", "job_rejected") for e in service.events)

    async def go() -> None:
        service, sim, moved, start = await feed_a_robot("job", payload, checked)
        accepted = [e for e in service.events if e["event"] == "job_accepted"]
        if not accepted:
            assert not moved and service.plan is None and (sim.pose.x, sim.pose.y) == start
            return
        job = Job.from_json(payload)                # only a real job, from this cell, is driven
        assert job.start == (0, 0) and len(accepted) == 1
        assert sim.duty == (0.0, 0.0)

    asyncio.run(go())


VDA_COURSE = {"rows": 3, "cols": 4, "source": [0, 0], "destination": [2, 3], "obstacles": [[1, 1]],
              "name": "floor", "map": {"cell_m": 0.5, "origin": [0.0, 0.0, 0.0]}}


def _vda_node(cell: tuple[int, int], seq: int) -> dict[str, Any]:
    return {"nodeId": f"n{seq}", "sequenceId": seq, "released": True, "actions": [],
            "nodePosition": {"x": 0.25 + 0.5 * cell[1], "y": 1.25 - 0.5 * cell[0], "mapId": "floor"}}


VALID_ORDER = {"headerId": 1, "timestamp": "2026-12-17T00:00:00.00Z", "version": "2.1.0",
               "manufacturer": "ACME", "serialNumber": "R1", "orderId": "o1", "orderUpdateId": 0,
               "nodes": [_vda_node((0, 0), 0), _vda_node((0, 1), 2), _vda_node((0, 2), 4)],
               "edges": [{"edgeId": f"e{s}", "sequenceId": s, "released": True, "startNodeId": f"n{s - 1}",
                          "endNodeId": f"n{s + 1}", "actions": []} for s in (1, 3)]}
VALID_INSTANT = {"headerId": 1, "timestamp": "2026-12-17T00:00:00.00Z", "version": "2.1.0",
                 "manufacturer": "ACME", "serialNumber": "R1",
                 "actions": [{"actionId": "a", "actionType": "startPause", "blockingType": "NONE"}]}
vda_nodes = st.lists(st.fixed_dictionaries({}, optional={"nodeId": json_values, "sequenceId": json_values,
                                                         "released": json_values, "actions": json_values,
                                                         "nodePosition": json_values}), max_size=3)


@fuzz
@given(name=st.sampled_from(["order", "instantActions"]),
       payload=payloads | mutated(VALID_ORDER).map(as_bytes) | mutated(VALID_INSTANT).map(as_bytes)
       | vda_nodes.map(lambda nodes: as_bytes(VALID_ORDER | {"nodes": nodes}))
       | st.builds(lambda field, text: as_bytes({**VALID_ORDER, field: text}),
                   st.sampled_from(["orderId", "manufacturer", "serialNumber", "version"]), hostile_text))
@example(name="order", payload=as_bytes(VALID_ORDER))
def test_vda5050_messages_never_move_a_motor_unless_the_order_is_good(name: str, payload: bytes) -> None:
    from gridcourier.grid import Course
    from gridcourier.protocol.vda5050 import Order

    async def go() -> None:
        clock = SimulatedClock()
        sim = SimRobot(clock, cell=(0, 0), params=SimParams(cell_m=0.5))
        start = (sim.pose.x, sim.pose.y)
        config = RuntimeConfig(course=Course.from_dict(VDA_COURSE), mqtt_url="mqtt://127.0.0.1:1",
                               vda5050="ACME/R1", drive=DriveConfig().for_cell(0.5))
        service = RobotService(config, sim, clock, checker=ThreadChecker)
        vehicle = service.vda
        assert vehicle is not None
        task = asyncio.create_task(service.run())
        await clock.sleep_until(0.1)
        vehicle.on_message(name, payload, False)
        while name == "order" and vehicle.checked + vehicle.rejected == 0:  # checked off the loop
            await asyncio.sleep(0.001)
        moved, read_at = False, clock.now()
        while clock.now() < read_at + 1.0:
            await clock.sleep_until(clock.now() + 0.02)
            moved = moved or sim.duty != (0.0, 0.0)
        json.dumps(vehicle.state_fields())  # the state it would publish is always JSON
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        if payload == as_bytes(VALID_ORDER):
            assert name != "order" or (vehicle.order_id == "o1" and moved)  # taken, and driven
        if not vehicle.order_id:
            assert not moved and service.plan is None and (sim.pose.x, sim.pose.y) == start
            assert all(e["errorDescription"] and "\n" not in e["errorDescription"] for e in vehicle.errors)
            return
        order = Order.from_json(payload)  # only a real order, from this cell, along the course
        assert name == "order" and order.header.serial_number == "R1"
        assert service.cell in [(0, 0), (0, 1), (0, 2)] and sim.duty == (0.0, 0.0)

    asyncio.run(go())


VALID_VDA_STATE = {"headerId": 1, "timestamp": "2026-12-17T00:00:00.00Z", "version": "2.1.0",
                   "manufacturer": "ACME", "serialNumber": "R1", "orderId": "", "orderUpdateId": 0,
                   "lastNodeId": "", "lastNodeSequenceId": 0, "nodeStates": [], "edgeStates": [],
                   "driving": False, "actionStates": [], "errors": [], "operatingMode": "AUTOMATIC",
                   "batteryState": {"batteryCharge": 50, "charging": False},
                   "safetyState": {"eStop": "NONE", "fieldViolation": False},
                   "agvPosition": {"x": 0.25, "y": 1.25, "theta": 0.0, "mapId": "floor",
                                   "positionInitialized": True}}


@fuzz
@given(name=st.sampled_from(["state", "connection"]),
       payload=payloads | mutated(VALID_VDA_STATE).map(as_bytes)
       | st.builds(lambda p: as_bytes(VALID_VDA_STATE | {"agvPosition": p}),
                   mutated(VALID_VDA_STATE["agvPosition"]))  # type: ignore[arg-type]
       | st.sampled_from([b'{"connectionState": "OFFLINE"}', b'{"connectionState": 5}']))
@example(name="state", payload=as_bytes(VALID_VDA_STATE))
def test_vda5050_vehicle_messages_at_the_coordinator(name: str, payload: bytes) -> None:
    from gridcourier.coordinator.service import Coordinator, CoordinatorConfig
    from gridcourier.coordinator.vda import VdaFleet
    from gridcourier.fleet.instance import Graph
    from gridcourier.places import MapFrame

    graph = Graph.from_free([[(r, c) != (1, 1) for c in range(4)] for r in range(3)], "floor")
    coordinator = Coordinator(graph, CoordinatorConfig(robots=frozenset()),
                              vda=VdaFleet(graph, MapFrame(cell_m=0.5), "floor", ["ACME/R1"]))
    coordinator.handle(f"uagv/v2/ACME/R1/{name}", payload)  # never raises: taken, or dropped and counted
    if coordinator.core.names:  # joined: only from a real, idle state on a free cell
        assert name == "state" and coordinator.dropped == 0
        assert coordinator.core.graph.cells[coordinator.core.schedule.at[0]] == (0, 0)


GOOD_TELEMETRY = {"state": "driving", "cell": [1, 2], "next_cell": [1, 3], "heading": 2, "ticks": [1, 2],
                  "duty": [0.1, 0.2], "pid_error": [0.5, 1.0], "move": 1, "moves": 3, "plan_id": "p",
                  "revision": 2, "fault": None, "signed_plans": True}
robot_texts = st.builds(lambda f, t: json.dumps({f: t, "event": "fault"}).encode(),
                        st.sampled_from(["state", "fault", "reason", "plan_id", "robot_id"]), hostile_text)


@fuzz
@given(name=st.sampled_from(["telemetry", "state", "event", "availability"]),
       payload=payloads | robot_texts | mutated(GOOD_TELEMETRY).map(as_bytes))
def test_console_robot_messages(name: str, payload: bytes) -> None:
    view = RobotView("courier-1")
    try:
        data = parse_robot_message(name, payload)
    except PlanError as exc:
        assert str(exc) and "\n" not in str(exc)
        return
    view.apply(data, 1.0)
    assert view.last_seen == 1.0
    shown = describe(view, 2.0)                                      # what the operator reads
    assert not any((ord(c) < 0x20 and c != "\n") or 0x7F <= ord(c) < 0xA0 or 0x202A <= ord(c) <= 0x202E
                   for c in shown), repr(shown)


@fuzz
@given(text=hostile_text)
def test_console_rendering_of_robot_text_is_literal(text: str) -> None:
    view = RobotView(text if check_id_ok(text) else "courier-1")
    view.apply(RobotState(state="fault", fault=text, plan_id=text), 1.0)
    view.apply(RobotEvent(event="plan_rejected", reason=text), 1.0)
    shown = describe(view, 2.0) + literal(text) + literal(text, oneline=True)
    assert "\x1b" not in shown and "\x07" not in shown and "\x00" not in shown and "\u202e" not in shown
    assert "\n" not in literal(text, oneline=True)


def check_id_ok(text: str) -> bool:
    try:
        check_robot_id(text)
    except PlanError:
        return False
    return True


def _blob_app(max_bytes: int = 2000) -> Any:
    return create_app(BlobStore(":memory:"), max_bytes=max_bytes, write_token="secret-token-123")


@fuzz
@given(method=st.sampled_from(["POST", "PUT", "GET", "DELETE", "PATCH"]),
       body=st.binary(max_size=3000) | json_values.map(as_bytes),
       headers=st.dictionaries(st.sampled_from(["Content-Type", "Authorization", "If-None-Match",
                                                "Content-Length", "X-Junk"]),
                               st.text(alphabet=string.printable.strip(), max_size=40), max_size=4),
       blob=st.sampled_from(["", "/abc", "/" + "f" * 24, "/../x", "/%00"]))
def test_blob_server_requests(method: str, body: bytes, headers: dict[str, str], blob: str) -> None:
    headers.pop("Content-Length", None)  # httpx sets the real one

    async def go() -> int:
        transport = httpx.ASGITransport(app=_blob_app())
        async with httpx.AsyncClient(transport=transport, base_url="http://blob") as client:
            response = await client.request(method, f"/api/jsonBlob{blob}", content=body, headers=headers)
            return response.status_code

    assert asyncio.run(go()) in (200, 201, 304, 400, 401, 403, 404, 405, 413, 415, 507)


@fuzz
@given(text=st.text(max_size=300) | st.builds(
    lambda k, v: f"{k} = {v}\n", st.sampled_from(["robot_id", "backend", "mqtt_url", "telemetry_hz",
                                                  "start_cell", "start_heading", "state_file", "drive",
                                                  "[drive]\nloop_hz", "[pins]\nena", "colour"]),
    st.sampled_from(['"x"', "0", "-1", "1e9", "[1, 2]", '"mqtt://h:1"', "true", "{}", '"left"'])))
def test_runtime_config_files(tmp_path: Path, text: str) -> None:
    path = tmp_path / "runtime.toml"
    path.write_text(text)
    try:
        load_runtime_config(str(path))
    except ConfigError as exc:
        assert str(exc) and "\n" not in str(exc).strip()


@fuzz
@given(text=st.text(max_size=200) | st.builds(lambda k, v: f"{k} = {v}\n",
                                               st.sampled_from(["mqtt", "robot", "jsonblob", "x"]),
                                               st.sampled_from(['"mqtt://h"', '"a/b"', "1", '"http://x"'])))
def test_console_config_files(tmp_path: Path, text: str) -> None:
    path = tmp_path / "console.toml"
    path.write_text(text)
    try:
        load_settings(path)
    except (ConfigError, PlanError) as exc:
        assert str(exc)


@fuzz
@given(payload=st.binary(max_size=300) | json_values.map(as_bytes)
       | mutated({"version": 1, "cell": [1, 2], "heading": 2, "plan_id": "p", "revision": 1, "done": 1,
                  "moves": 3, "created_at": None, "finished": False}).map(as_bytes))
def test_runtime_state_files(payload: bytes) -> None:
    try:
        state = SavedState.from_json(payload)
    except (ValueError, UnicodeDecodeError):
        return
    assert SavedState.from_json(state.to_json()) == state


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cut=st.integers(0, 2000), junk=st.binary(max_size=50))
def test_model_files(tmp_path: Path, cut: int, junk: bytes) -> None:
    from gridcourier.rl import qlearning
    from gridcourier.rl.course import parse_course as parse

    good = tmp_path / "good.npz"
    if not good.exists():
        qlearning.train(parse("S..\n.#D\n"))[1].save(good)
    bad = tmp_path / "bad.npz"
    bad.write_bytes(good.read_bytes()[:cut] + junk)
    try:
        QModel.load(bad)
    except ModelError as exc:
        assert "bad.npz" in str(exc)
    except GridcourierError as exc:  # a model whose course no longer validates
        assert str(exc)
