"""The fleet coordinator drives VDA 5050 vehicles: vehicles of vda5050-sdk (an implementation we did
not write) and our own runtime speaking VDA 5050, on a real broker."""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
from collections import deque
from pathlib import Path
from typing import Any

import pytest
from robots import make_linked, running
from vda_master import master
from waiting import until

from gridcourier.coordinator.service import Coordinator, CoordinatorConfig
from gridcourier.coordinator.vda import VdaFleet
from gridcourier.errors import FleetError
from gridcourier.fleet.instance import Graph
from gridcourier.grid import Cell, Course
from gridcourier.mqtt import connection, publish
from gridcourier.mqtt_url import BrokerAddress
from gridcourier.places import MapFrame
from gridcourier.protocol import FleetTask, fleet_topic

pytestmark = pytest.mark.timeout(180)

FRAME = MapFrame(cell_m=0.5, origin=(1.0, 2.0, 0.0))
COURSE = Course(rows=5, cols=7, source=(0, 0), destination=(4, 6), name="floor-1",
                obstacles=frozenset({(1, 1), (1, 3), (1, 5), (3, 1), (3, 3), (3, 5)}), frame=FRAME)
GRAPH = Graph.from_free([[(r, c) not in COURSE.obstacles for c in range(COURSE.cols)]
                         for r in range(COURSE.rows)], "floor-1")


class SdkVehicle:
    """A vehicle on vda5050-sdk's VehicleClient: it takes orders by the sdk's own acceptance rules and
    drives each released node in turn, a cell every ``step_s``, marking what it traversed. Every
    vehicle claims the cell it drives into in ``cells``: two at once is a collision."""

    def __init__(self, vda: Any, port: int, serial: str, cell: Cell, cells: dict[Cell, str],
                 collisions: list[str], step_s: float = 0.05) -> None:
        self.vda = vda
        self.serial = serial
        self.cell = cell
        self.cells, self.collisions = cells, collisions
        self.step_s = step_s
        self.client = vda.VehicleClient(vda.VehicleConfig(manufacturer="ACME", serial_number=serial,
                                                          broker_url=f"mqtt://127.0.0.1:{port}"))
        self.queue: deque[tuple[Any, Any]] = deque()
        self.last_seq = 0
        self.wake = asyncio.Event()
        self.orders = 0
        cells[cell] = serial

    def _place(self, cell: Cell) -> None:
        x, y = FRAME.centre_of(cell, COURSE.rows)
        self.client.update_position(x=x, y=y, theta=0.0, map_id="floor-1")

    async def start(self) -> None:
        await self.client.connect()
        self.client.on_order(self._order)
        self._place(self.cell)
        await self.client.publish_state()

    async def _order(self, order: Any) -> None:
        self.orders += 1
        edges = {e.end_node_id: e for e in order.edges}
        queued = {n.sequence_id for n, _ in self.queue}
        for node in order.nodes:
            if node.released and node.sequence_id > self.last_seq and node.sequence_id not in queued:
                self.queue.append((node, edges.get(node.node_id)))
        self.wake.set()

    async def drive(self) -> None:
        while True:
            await self.wake.wait()
            self.wake.clear()
            while self.queue:
                node, edge = self.queue.popleft()
                p = node.node_position
                cell = FRAME.cell_at(p.x, p.y, COURSE.rows)
                holder = self.cells.get(cell)
                if holder not in (None, self.serial):
                    self.collisions.append(f"{self.serial} drove into {cell}, held by {holder}")
                self.cells[cell] = self.serial
                self.client.publisher.set_driving(True)
                await asyncio.sleep(self.step_s)  # the time a cell takes to drive
                if self.cells.get(self.cell) == self.serial:
                    del self.cells[self.cell]
                self.cell = cell
                self._place(cell)
                if edge is not None:
                    self.client.mark_edge_traversed(edge.edge_id, edge.sequence_id)
                self.client.mark_node_traversed(node.node_id, node.sequence_id)
                self.last_seq = node.sequence_id
                self.client.publisher.set_driving(bool(self.queue))
                await self.client.publish_state()

    async def stop(self) -> None:
        with contextlib.suppress(Exception):
            await self.client.disconnect()


@contextlib.asynccontextmanager
async def coordinator_on(port: int, fleet: VdaFleet, tmp: Path | None = None):
    coordinator = Coordinator(GRAPH, CoordinatorConfig(robots=frozenset(), state_path=tmp), vda=fleet)
    ready = asyncio.Event()
    serving = asyncio.create_task(coordinator.run(BrokerAddress.parse(f"mqtt://127.0.0.1:{port}"),
                                                  ready=ready.set))
    try:
        await asyncio.wait_for(ready.wait(), 20)
        yield coordinator
    finally:
        serving.cancel()
        await asyncio.gather(serving, return_exceptions=True)


async def send_tasks(port: int, tasks: list[FleetTask]) -> None:
    async with connection(BrokerAddress.parse(f"mqtt://127.0.0.1:{port}")) as client:
        for task in tasks:
            await publish(client, fleet_topic("fleet", "tasks"), task.to_json(), qos=1)


async def test_the_coordinator_drives_sdk_vehicles_through_crossing_tasks_without_a_collision(
        broker: int) -> None:
    vda = pytest.importorskip("vda5050")
    starts = {"V1": (0, 0), "V2": (0, 6), "V3": (4, 0)}
    fleet = VdaFleet(GRAPH, FRAME, "floor-1", [f"ACME/{s}" for s in starts])
    cells: dict[Cell, str] = {}
    collisions: list[str] = []
    vehicles = [SdkVehicle(vda, broker, s, c, cells, collisions) for s, c in starts.items()]
    tasks = [FleetTask(id=f"t{i}", start=a, goal=b) for i, (a, b) in enumerate([
        ((0, 2), (4, 4)), ((4, 6), (0, 0)), ((2, 0), (2, 6)), ((2, 6), (2, 0)),
        ((4, 2), (0, 4)), ((0, 6), (4, 0))])]
    async with coordinator_on(broker, fleet) as coordinator:
        drivers = []
        try:
            for v in vehicles:
                await v.start()
                drivers.append(asyncio.create_task(v.drive()))
            await until(lambda: len(coordinator.core.names) == 3, 20, "the vehicles joined")
            assert sorted(coordinator.core.names) == ["vda5050.ACME.V1", "vda5050.ACME.V2", "vda5050.ACME.V3"]
            await send_tasks(broker, tasks)
            await until(lambda: coordinator.core.done_count == len(tasks), 120, "every task done")
            assert not coordinator.core.failed and coordinator.dropped == 0
            for v in vehicles:
                assert not v.client.publisher.snapshot().errors  # every order and update taken by their rules
        finally:
            for d in drivers:
                d.cancel()
            await asyncio.gather(*drivers, return_exceptions=True)
            for v in vehicles:
                await v.stop()
    assert not collisions, collisions
    assert all(v.orders >= 2 for v in vehicles), [v.orders for v in vehicles]  # orders and their updates


async def test_the_coordinator_drives_our_runtime_over_vda5050_and_every_message_validates(
        broker: int) -> None:
    robot = make_linked("courier-9", f"mqtt://127.0.0.1:{broker}", course=COURSE, vda5050="ACME/R1",
                        start_cell=(0, 0))
    fleet = VdaFleet(GRAPH, FRAME, "floor-1", ["ACME/R1"])
    async with master(broker) as m, running([robot]):
        # its first state is out before the coordinator listens (a state is not retained): the
        # coordinator asks for one (stateRequest) instead of waiting for the 30 s beat
        await m.until(lambda s: s["orderId"] == "", "its first state")
        async with coordinator_on(broker, fleet) as coordinator:
            await until(lambda: coordinator.core.names == ["vda5050.ACME.R1"], 10, "it joined")
            await send_tasks(broker, [FleetTask(id="far", start=(0, 4), goal=(4, 6))])
            await until(lambda: coordinator.core.done_count == 1, 90, "the task done")
            assert robot.service.cell == (4, 6)
            assert not coordinator.core.failed
            final = await m.until(lambda s: s["lastNodeId"] == "4,6", "the goal node")
            assert final["errors"] == [] and final["orderId"].startswith("fleet-")
            assert final["orderUpdateId"] >= 1  # the base grew by order updates
            # it refused none of the orders and updates
            assert not any(e["event"] == "plan_rejected" for e in robot.service.events)


async def test_a_vehicle_that_refuses_its_order_or_stops_is_an_obstacle_and_rejoins_once_idle(
        broker: int) -> None:
    robot = make_linked("courier-8", f"mqtt://127.0.0.1:{broker}", course=COURSE, vda5050="ACME/R2",
                        start_cell=(2, 0))
    fleet = VdaFleet(GRAPH, FRAME, "floor-1", ["ACME/R2"])
    async with running([robot]) as (service,), coordinator_on(broker, fleet) as coordinator:
        await until(lambda: coordinator.core.names == ["vda5050.ACME.R2"], 20, "it joined")
        await send_tasks(broker, [FleetTask(id="a", start=(2, 2), goal=(2, 6))])
        await until(lambda: service.state == "driving", 30, "driving")
        service.command("estop")
        index = coordinator.core.index["vda5050.ACME.R2"]
        await until(lambda: index in coordinator.core.failed, 20, "out of the fleet")
        service.command("resume")  # it drives on with the base it kept, then is idle: it joins again
        await until(lambda: index not in coordinator.core.failed, 60, "back in the fleet")
        await until(lambda: coordinator.core.done_count == 1, 90, "the task done after all")
        assert service.cell == (2, 6)


def test_vehicle_names_and_courses_are_checked() -> None:
    with pytest.raises(FleetError, match="MANUFACTURER/SERIAL"):
        VdaFleet(GRAPH, FRAME, "floor-1", ["ACME"])
    with pytest.raises(FleetError, match="twice"):
        VdaFleet(GRAPH, FRAME, "floor-1", ["ACME/R1", "ACME/R1"])
    with pytest.raises(FleetError, match="at most 56"):
        VdaFleet(GRAPH, FRAME, "floor-1", ["A" * 40 + "/" + "B" * 30])
    fleet = VdaFleet(GRAPH, FRAME, "floor-1", ["ACME/R1"])
    assert fleet.subscriptions() == ["uagv/v2/ACME/R1/state", "uagv/v2/ACME/R1/connection"]
    vehicle = fleet.vehicles["vda5050.ACME.R1"]
    vehicle.order_id, vehicle.start = "fleet-x", (0, 0)
    first = json.loads(fleet.order_of(vehicle, 0, [(0, 1), (0, 2)], at=(0, 0)) or "{}")
    assert [n["sequenceId"] for n in first["nodes"]] == [0, 2, 4] and first["orderUpdateId"] == 0
    assert fleet.order_of(vehicle, 1, [(0, 2)], at=(0, 1)) is None  # nothing new: nothing sent
    update = json.loads(fleet.order_of(vehicle, 1, [(0, 2), (0, 3)], at=(0, 1)) or "{}")
    assert [n["nodeId"] for n in update["nodes"]] == ["0,2", "0,3"]  # stitched at the base's end
    assert [n["sequenceId"] for n in update["nodes"]] == [4, 6] and update["orderUpdateId"] == 1
    assert update["edges"][0]["sequenceId"] == 5
    x, y = update["nodes"][1]["nodePosition"]["x"], update["nodes"][1]["nodePosition"]["y"]
    assert math.isclose(x, 1.0 + 3.5 * 0.5) and math.isclose(y, 2.0 + 4.5 * 0.5)
    # the base done (3 moves), the next release stitches at the cell the vehicle stands on
    done = json.loads(fleet.order_of(vehicle, 3, [(0, 4)], at=(0, 3)) or "{}")
    assert [(n["nodeId"], n["sequenceId"]) for n in done["nodes"]] == [("0,3", 6), ("0,4", 8)]


@pytest.mark.parametrize("course, message", [
    ("examples/warehouse.txt", "course is not valid JSON"),
    ("{tmp}/unnamed.json", "a course with a name"),
])
def test_fleet_serve_vda5050_needs_a_named_json_course(course: str, message: str, tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    from gridcourier.launch.main import main

    (tmp_path / "unnamed.json").write_text(json.dumps({"rows": 2, "cols": 2, "source": [0, 0],
                                                        "destination": [1, 1]}))
    root = Path(__file__).resolve().parents[1]
    path = course.format(tmp=tmp_path) if "{tmp}" in course else str(root / course)
    code = main(["fleet", "serve", "--mqtt", "mqtt://127.0.0.1:1", "--course", path, "--vda5050", "ACME/R1"])
    assert code == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


async def test_a_restarted_coordinator_takes_its_vehicles_up_from_its_state_file(broker: int,
                                                                                  tmp_path: Path) -> None:
    vda = pytest.importorskip("vda5050")
    state = tmp_path / "fleet.json"
    cells: dict[Cell, str] = {}
    collisions: list[str] = []
    vehicle = SdkVehicle(vda, broker, "V1", (0, 0), cells, collisions, step_s=0.2)
    fleet = VdaFleet(GRAPH, FRAME, "floor-1", ["ACME/V1"])
    await vehicle.start()
    driver = asyncio.create_task(vehicle.drive())
    try:
        async with coordinator_on(broker, fleet, state) as first:
            await until(lambda: first.core.names == ["vda5050.ACME.V1"], 20, "it joined")
            await send_tasks(broker, [FleetTask(id="long", start=(0, 6), goal=(4, 6))])
            await until(lambda: vehicle.last_seq >= 4, 30, "two moves done")
            order_id = fleet.vehicles["vda5050.ACME.V1"].order_id
        kept = json.loads(state.read_text())["vda5050"]["vda5050.ACME.V1"]
        assert kept["order_id"] == order_id and kept["update_id"] >= 0 and kept["last_message"]
        again = VdaFleet(GRAPH, FRAME, "floor-1", ["ACME/V1"])
        async with coordinator_on(broker, again, state) as second:
            assert second.core.names == ["vda5050.ACME.V1"]
            assert again.vehicles["vda5050.ACME.V1"].order_id == order_id  # the same order goes on
            await until(lambda: second.core.done_count == 1, 60, "the task done after the restart")
            assert not second.core.failed
    finally:
        driver.cancel()
        await asyncio.gather(driver, return_exceptions=True)
        await vehicle.stop()
    assert vehicle.cell == (4, 6) and not collisions
    assert not vehicle.client.publisher.snapshot().errors  # every update stitched on by its rules


def test_a_vehicle_that_lost_its_order_is_out_and_joins_again_in_a_new_one() -> None:
    """A vehicle that restarts faster than the broker notices (no CONNECTIONBROKEN) shows an empty
    order: it is an obstacle at once, never waited for, and joins again from rest."""
    fleet = VdaFleet(GRAPH, FRAME, "floor-1", ["ACME/V1"])
    coordinator = Coordinator(GRAPH, CoordinatorConfig(robots=frozenset()), vda=fleet)
    x, y = FRAME.centre_of((0, 0), COURSE.rows)

    def state(order_id: str, last: int = 0) -> bytes:
        return json.dumps({"headerId": 1, "timestamp": "2026-12-17T00:00:00.00Z", "version": "2.1.0",
                           "manufacturer": "ACME", "serialNumber": "V1", "orderId": order_id,
                           "orderUpdateId": 0, "lastNodeId": "", "lastNodeSequenceId": last,
                           "nodeStates": [], "edgeStates": [], "driving": False, "actionStates": [],
                           "errors": [], "operatingMode": "AUTOMATIC",
                           "batteryState": {"batteryCharge": 50, "charging": False},
                           "safetyState": {"eStop": "NONE", "fieldViolation": False},
                           "agvPosition": {"x": x, "y": y, "theta": 0.0, "mapId": "floor-1",
                                           "positionInitialized": True}}).encode()

    topic = "uagv/v2/ACME/V1/state"
    coordinator.handle(topic, state(""))
    vehicle = fleet.vehicles["vda5050.ACME.V1"]
    first = vehicle.order_id
    assert coordinator.core.names == ["vda5050.ACME.V1"] and first is not None
    coordinator.handle(topic, state(""))  # not taken yet: the order may still be on its way
    assert not coordinator.core.failed
    coordinator.handle(topic, state(first))  # taken
    assert vehicle.acknowledged and not coordinator.core.failed
    coordinator.handle(topic, state(""))  # then gone: restarted
    assert coordinator.core.failed == {0}
    coordinator.handle(topic, state(""))  # idle on a free cell: in again, with a new order
    assert not coordinator.core.failed and vehicle.order_id not in (None, first)
    assert coordinator.dropped == 0
