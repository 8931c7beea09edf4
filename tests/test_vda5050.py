"""VDA 5050 v2.1: our robot takes orders from a master control on a real broker.

Every message the robot publishes on the VDA 5050 topics is validated against the official 2.1
schema of its topic (:mod:`vda_master`); the robot is the simulated one, driven in real time.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
from collections.abc import AsyncIterator
from typing import Any

import pytest
from robots import make_linked, running
from vda_master import Master, instant, master, node_at, order_of, schema_problems

from gridcourier.errors import ConfigError, PlanError
from gridcourier.grid import Course
from gridcourier.launch.robot import Robot
from gridcourier.places import MapFrame
from gridcourier.protocol.vda5050 import Order, VdaError, parse_identity, vda_timestamp
from gridcourier.runtime.config import RuntimeConfig

pytestmark = pytest.mark.timeout(120)

#: A small floor: the grid's lower-left corner at (1.0, 2.0) in the map, cells of half a metre.
COURSE = Course(rows=5, cols=7, source=(0, 0), destination=(4, 6), name="floor-1",
                obstacles=frozenset({(1, 1), (2, 2)}), frame=MapFrame(cell_m=0.5, origin=(1.0, 2.0, 0.0)),
                places=(("dock", (1, 0)),))

#: 5 released nodes along the top row, then 3 horizon nodes down column 4.
ROUTE = [(0, 0), (0, 1), (0, 2), (0, 3), (0, 4), (1, 4), (2, 4), (3, 4)]


def vda_robot(port: int, **config: object):
    return make_linked("courier-1", f"mqtt://127.0.0.1:{port}", course=COURSE, vda5050="ACME/R1",
                       vda5050_visualization_hz=5.0, **config)


@contextlib.asynccontextmanager
async def robot_and_master(broker: int, **config: Any) -> AsyncIterator[tuple[Robot, Master]]:
    """A VDA 5050 robot running on the broker, and our master once the robot's first state is in."""
    robot = vda_robot(broker, **config)
    async with master(broker) as m, running([robot]):
        await m.until(lambda s: s["orderId"] == "", "a first state")
        yield robot, m


def moved(robot) -> int:
    """Forward moves the robot has reported."""
    return sum(1 for e in robot.service.events if e["event"] == "move_done")


# -- the wire, without a broker ---------------------------------------------------------------
def test_the_centre_of_a_cell_is_where_the_issue_puts_it_turned_by_the_origin_yaw() -> None:
    frame = MapFrame(cell_m=0.5, origin=(1.0, 2.0, 0.0))
    assert frame.centre_of((0, 0), 5) == pytest.approx((1.0 + 0.5 * 0.5, 2.0 + (5 - 0 - 0.5) * 0.5))
    assert frame.centre_of((4, 6), 5) == pytest.approx((1.0 + 6.5 * 0.5, 2.0 + 0.5 * 0.5))
    turned = MapFrame(cell_m=1.0, origin=(0.0, 0.0, math.pi / 2))
    x, y = turned.centre_of((0, 0), 2)  # local (0.5, 1.5) turned a quarter: (-1.5, 0.5)
    assert (x, y) == pytest.approx((-1.5, 0.5))
    assert turned.cell_at(x, y, 2) == (0, 0)


def test_an_order_is_read_whole_and_its_structure_checked() -> None:
    order = Order.from_json(json.dumps(order_of(COURSE, ROUTE, released=5)))
    assert [n.node_id for n in order.base] == ["n0-0", "n0-1", "n0-2", "n0-3", "n0-4"]
    assert len(order.nodes) == 8 and len(order.edges) == 7
    assert not schema_problems("order", order.to_dict())
    bad = order_of(COURSE, ROUTE, released=5)
    bad["edges"][2]["sequenceId"] = 9
    with pytest.raises(VdaError, match="edge 2 has sequenceId 9") as err:
        Order.from_json(json.dumps(bad))
    assert err.value.error_type == "validationError"
    late = order_of(COURSE, ROUTE, released=5)
    late["nodes"][6]["released"] = True
    late["edges"][5]["released"] = True
    with pytest.raises(VdaError, match="after the horizon began"):
        Order.from_json(json.dumps(late))


@pytest.mark.parametrize("payload, problem", [
    (b"", "not valid JSON"),
    (b"\xff\xfe", "not UTF-8"),
    (b"[]", "must be a JSON object"),
    (b'{"headerId": 1}', "field 'version'"),
    (json.dumps({**order_of(COURSE, ROUTE, released=5), "version": "3.0.0"}).encode(), "major 2"),
    (json.dumps({**order_of(COURSE, ROUTE, released=5), "orderUpdateId": -1}).encode(), "orderUpdateId"),
    (json.dumps({**order_of(COURSE, ROUTE, released=5), "nodes": []}).encode(), "no nodes"),
    (json.dumps({**order_of(COURSE, ROUTE, released=5), "edges": []}).encode(), "one fewer than nodes"),
    (json.dumps({**order_of(COURSE, ROUTE, released=5), "nodes": "x"}).encode(), "array"),
    (b'{"a": ' * 40 + b"1" + b"}" * 40, "nested too deeply"),
    (b"1" * 2_000_000, "bytes; the most is"),
])
def test_a_malformed_order_is_a_validation_error_never_a_traceback(payload: bytes, problem: str) -> None:
    with pytest.raises(VdaError, match=problem) as err:
        Order.from_json(payload)
    assert err.value.error_type == "validationError"


def test_identity_and_config_checks() -> None:
    assert parse_identity("ACME/R1") == ("ACME", "R1")
    for bad in ("ACME", "A/B/C", "ACME/R#1", "/R1", "ACME/" + "x" * 65):
        with pytest.raises(PlanError):
            parse_identity(bad)
    with pytest.raises(ConfigError, match="needs a broker"):
        RuntimeConfig(vda5050="ACME/R1", course=COURSE)
    with pytest.raises(ConfigError, match="own course"):
        RuntimeConfig(vda5050="ACME/R1", mqtt_url="mqtt://localhost")
    assert vda_timestamp().endswith("Z") and len(vda_timestamp()) == 24


# -- a robot on a broker ----------------------------------------------------------------------
@pytest.mark.asyncio
async def test_five_released_nodes_drive_exactly_those_then_an_update_drives_the_rest(broker: int) -> None:
    async with robot_and_master(broker) as (robot, m):
        online = m.state
        assert online["driving"] is False and online["nodeStates"] == []
        await m.send("order", order_of(COURSE, ROUTE, released=5))
        await m.until(lambda s: s["driving"], "driving")
        stopped = await m.until(lambda s: s["lastNodeId"] == "n0-4" and not s["driving"], "the base's end")
        assert [n["nodeId"] for n in stopped["nodeStates"]] == ["n1-4", "n2-4", "n3-4"]
        assert all(not n["released"] for n in stopped["nodeStates"])
        assert [e["edgeId"] for e in stopped["edgeStates"]] == ["e9", "e11", "e13"]
        assert robot.service.cell == (0, 4) and moved(robot) == 4
        # the horizon is not driven: the robot holds (the next state comes as a heartbeat or change)
        await m.send("instantActions", instant("stateRequest"))
        await m.until(lambda s: any(a["actionType"] == "stateRequest" for a in s["actionStates"]),
                      "the answer")
        assert robot.service.cell == (0, 4) and moved(robot) == 4
        # seen on the way: each node left nodeStates as it was reached, in order
        seen = [s["lastNodeId"] for s in m.states()]
        assert [n for i, n in enumerate(seen) if i == 0 or n != seen[i - 1]] == \
            ["", "n0-0", "n0-1", "n0-2", "n0-3", "n0-4"]
        update = order_of(COURSE, ROUTE[4:], released=4, update=1, first_seq=8)
        await m.send("order", update)
        done = await m.until(lambda s: s["lastNodeId"] == "n3-4" and not s["driving"], "the order's end")
        assert done["nodeStates"] == [] and done["edgeStates"] == [] and done["errors"] == []
        assert done["orderUpdateId"] == 1 and done["lastNodeSequenceId"] == 14
        assert robot.service.cell == (3, 4) and moved(robot) == 7
        pos = done["agvPosition"]
        cx, cy = COURSE.frame.centre_of((3, 4), COURSE.rows)  # type: ignore[union-attr]
        assert math.hypot(pos["x"] - cx, pos["y"] - cy) < 0.1 and pos["mapId"] == "floor-1"
        assert pos["theta"] == pytest.approx(-math.pi / 2, abs=0.15)  # facing down the map (DOWN)
        assert m.messages["visualization"] and m.messages["factsheet"]
        assert m.messages["connection"][0]["connectionState"] == "ONLINE"
    ids = [s["headerId"] for s in m.states()]
    assert ids == list(range(ids[0], ids[0] + len(ids)))  # counting per topic, none skipped
    # a clean exit leaves OFFLINE retained, for a master that comes later
    async with master(broker) as late:
        gone = await late.until_message("connection", lambda c: c["connectionState"] == "OFFLINE", "OFFLINE")
        assert late.retained["connection"] and gone["serialNumber"] == "R1"


@pytest.mark.asyncio
async def test_rule_breaking_orders_are_errors_in_state_and_nothing_moves(broker: int) -> None:
    async with robot_and_master(broker) as (robot, m):
        sim = robot.service.hw
        start = (sim.pose.x, sim.pose.y)
        cases: list[tuple[object, str]] = []
        off = order_of(COURSE, [(0, 0), (0, 1)], released=2, order_id="off")
        off["nodes"][1]["nodePosition"]["x"] = 50.0
        cases.append((off, "off the course"))
        wall = order_of(COURSE, [(0, 0), (0, 1), (1, 1)], released=3, order_id="wall")
        cases.append((wall, "an obstacle"))
        jump = order_of(COURSE, [(0, 0), (0, 2)], released=2, order_id="jump")
        cases.append((jump, "neighbouring cell"))
        far = order_of(COURSE, [(0, 0), (0, 1)], released=2, order_id="far")
        far["nodes"][1]["nodePosition"]["x"] += 0.2  # 0.2 m off the centre; 0.125 allowed by default
        cases.append((far, "allowed deviation"))
        tight = order_of(COURSE, [(0, 0), (0, 1)], released=2, order_id="tight")
        tight["nodes"][1]["nodePosition"]["x"] += 0.05
        tight["nodes"][1]["nodePosition"]["allowedDeviationXY"] = 0.01
        cases.append((tight, "allowed deviation"))
        other_map = order_of(COURSE, [(0, 0), (0, 1)], released=2, order_id="map")
        other_map["nodes"][1]["nodePosition"]["mapId"] = "floor-9"
        cases.append((other_map, "this robot's map"))
        elsewhere = order_of(COURSE, [(0, 1), (0, 2)], released=2, order_id="elsewhere")
        cases.append((elsewhere, "stands on cell"))
        action = order_of(COURSE, [(0, 0), (0, 1)], released=2, order_id="action")
        action["nodes"][1]["actions"] = [{"actionId": "a1", "actionType": "pick", "blockingType": "HARD"}]
        cases.append((action, "no node actions"))
        other_vehicle = order_of(COURSE, [(0, 0), (0, 1)], released=2, order_id="other", serial="R2")
        cases.append((other_vehicle, "this vehicle is ACME/R1"))
        cases.append((b"{not json", "not valid JSON"))
        cases.append((b"\x00" * 100, "not valid JSON"))
        for payload, problem in cases:
            await m.send("order", payload)  # type: ignore[arg-type]
            got = await m.until(lambda s, p=problem: any(p in e["errorDescription"] for e in s["errors"]),
                                f"an error naming {problem!r}")
            assert got["driving"] is False and got["orderId"] == ""
        types = {e["errorType"] for e in m.state["errors"]}
        assert types == {"orderError", "validationError"}
        assert robot.service.cell == (0, 0) and moved(robot) == 0
        assert not any(e["event"] == "move_start" for e in robot.service.events)
        assert robot.service.state == "idle" and (sim.pose.x, sim.pose.y) == start  # the wheels never turned
        # a good order is taken after all that, and clears the warnings; a node may name a place
        good = order_of(COURSE, [(0, 0), (1, 0)], released=2, order_id="good")
        del good["nodes"][1]["nodePosition"]
        good["nodes"][1]["nodeId"] = good["edges"][0]["endNodeId"] = "dock"
        await m.send("order", good)
        done = await m.until(lambda s: s["lastNodeId"] == "dock" and not s["driving"], "the good order done")
        assert done["errors"] == [] and robot.service.cell == (1, 0)


@pytest.mark.asyncio
async def test_a_retained_order_or_action_is_refused_it_would_come_at_every_reconnect(broker: int) -> None:
    async with master(broker) as m:
        await m.send("order", order_of(COURSE, [(0, 0), (0, 1)], released=2, order_id="kept"), retain=True)
        await m.send("instantActions", instant("startPause"), retain=True)
        robot = vda_robot(broker)
        async with running([robot]):
            got = await m.until(lambda s: len(s["errors"]) == 2, "both refused")
            assert all("retained" in e["errorDescription"] and e["errorType"] == "validationError"
                       for e in got["errors"])
            assert got["orderId"] == "" and got["paused"] is False and robot.service.state == "idle"
            assert moved(robot) == 0


@pytest.mark.asyncio
async def test_stale_and_base_changing_updates_are_refused_and_the_order_goes_on(broker: int) -> None:
    async with robot_and_master(broker) as (robot, m):
        await m.send("order", order_of(COURSE, ROUTE, released=3, update=2))
        await m.until(lambda s: s["lastNodeId"] == "n0-2" and not s["driving"], "the base's end")
        stale = order_of(COURSE, ROUTE[2:], released=6, update=1, first_seq=4)
        await m.send("order", stale)
        got = await m.until(lambda s: s["errors"], "the stale update refused")
        first = got["errors"][0]
        assert first["errorType"] == "orderUpdateError" and "stale" in first["errorDescription"]
        # restates n0-1: a changed base
        rebase = order_of(COURSE, ROUTE[1:], released=7, update=3, first_seq=2)
        await m.send("order", rebase)
        got = await m.until(lambda s: len(s["errors"]) == 2, "the changed base refused")
        assert got["errors"][1]["errorType"] == "orderUpdateError"
        assert "never changed" in got["errors"][1]["errorDescription"]
        busy = order_of(COURSE, [(0, 2), (0, 3)], released=2, order_id="order-2")
        await m.send("order", busy)  # a new order while this one still has a horizon
        got = await m.until(lambda s: len(s["errors"]) == 3, "the new order refused")
        third = got["errors"][2]
        assert third["errorType"] == "orderError" and "still executing" in third["errorDescription"]
        assert robot.service.cell == (0, 2) and moved(robot) == 2 and got["orderUpdateId"] == 2
        # the same update again is ignored (a master resending it), a good one is taken
        await m.send("order", order_of(COURSE, ROUTE, released=3, update=2))
        await m.send("order", order_of(COURSE, ROUTE[2:5], released=3, update=4, first_seq=4))
        done = await m.until(lambda s: s["lastNodeId"] == "n0-4" and not s["driving"], "the update driven")
        assert done["errors"] == [] and done["nodeStates"] == [] and robot.service.cell == (0, 4)


@pytest.mark.asyncio
async def test_cancel_order_stops_at_the_next_node_and_a_new_order_is_taken(broker: int) -> None:
    async with robot_and_master(broker) as (robot, m):
        await m.send("order", order_of(COURSE, ROUTE, released=8))
        await m.until(lambda s: s["lastNodeId"] == "n0-1", "the second node")
        await m.send("instantActions", instant("cancelOrder"))
        got = await m.until(lambda s: any(a["actionType"] == "cancelOrder" and a["actionStatus"] == "FINISHED"
                                          for a in s["actionStates"]), "the cancel finished")
        assert got["driving"] is False and got["nodeStates"] == [] and got["edgeStates"] == []
        assert got["orderId"] == "order-1"  # kept, as the standard says
        last = got["lastNodeId"]
        assert last in ("n0-2", "n0-3")  # the next node from where the cancel found it, no further
        cell = robot.service.cell
        assert cell == (0, int(last[-1])) and robot.service.state == "idle"
        # an update of the cancelled order is refused: a new order is the way on
        update = order_of(COURSE, [cell, (1, cell[1])], released=2, update=1, first_seq=2 * int(last[-1]))
        update["nodes"][0]["nodeId"] = last
        await m.send("order", update)
        got = await m.until(lambda s: any("cancelled" in e["errorDescription"] for e in s["errors"]),
                            "the update refused")
        assert got["errors"][-1]["errorType"] == "orderUpdateError" and robot.service.cell == cell
        # a second cancel: no order to cancel
        await m.send("instantActions", instant("cancelOrder"))
        got = await m.until(lambda s: any(e["errorType"] == "noOrderToCancel" for e in s["errors"]),
                            "the warning")
        assert got["actionStates"][-1]["actionStatus"] == "FAILED"
        # a new order from where it stands
        await m.send("order", order_of(COURSE, [cell, (1, cell[1])], released=2, order_id="order-2"))
        await m.until(lambda s: s["orderId"] == "order-2" and s["lastNodeId"] == f"n1-{cell[1]}"
                      and not s["driving"], "the new order done")


@pytest.mark.asyncio
async def test_pause_and_our_estop_which_beats_every_order_and_action(broker: int) -> None:
    async with robot_and_master(broker) as (robot, m):
        service = robot.service
        await m.send("order", order_of(COURSE, ROUTE[:5], released=5))
        await m.until(lambda s: s["lastNodeId"] == "n0-1", "the second node")
        await m.send("instantActions", instant("startPause"))
        paused = await m.until(lambda s: s["paused"] and not s["driving"], "paused")
        at = paused["lastNodeId"]
        await m.send("instantActions", instant("stopPause"))
        await m.until(lambda s: not s["paused"] and s["driving"], "driving again")
        # our e-stop: the motors stop, and nothing of the order moves the robot until our resume
        service.command("estop")
        estopped = await m.until(lambda s: s["safetyState"]["eStop"] == "REMOTE" and not s["driving"],
                                 "e-stop")
        moves = moved(robot)
        await m.send("instantActions", instant("stopPause", "startPause", "stopPause"))
        await m.until(lambda s: s["actionStates"][-1]["actionId"] == "stopPause-2", "the actions answered")
        await m.send("order", order_of(COURSE, [(0, 0), (1, 0)], released=2, order_id="other"))
        await m.until(lambda s: any("e-stop" in e["errorDescription"] for e in s["errors"]),
                      "the order refused")
        assert service.state == "estop" and moved(robot) == moves and not m.state["driving"]
        assert estopped["lastNodeId"] >= at
        service.command("resume")
        done = await m.until(lambda s: s["lastNodeId"] == "n0-4" and not s["driving"],
                             "the base done after resume")
        assert done["safetyState"]["eStop"] == "NONE" and service.cell == (0, 4)


@pytest.mark.asyncio
async def test_our_own_plans_wait_while_an_order_is_open_and_unknown_actions_fail(broker: int) -> None:
    async with robot_and_master(broker) as (robot, m):
        service = robot.service
        await m.send("order", order_of(COURSE, ROUTE, released=2))
        await m.until(lambda s: s["lastNodeId"] == "n0-1" and not s["driving"], "the base's end")
        from gridcourier.protocol import Plan
        assert not service.submit_plan(Plan(directions=(2,), start=(0, 1)), "test")
        assert any("VDA 5050 order" in e.get("reason", "") for e in service.events)
        await m.send("instantActions", instant("pick", "factsheetRequest"))
        got = await m.until(lambda s: any(a["actionType"] == "factsheetRequest" for a in s["actionStates"]),
                            "the actions answered")
        states = {a["actionType"]: a["actionStatus"] for a in got["actionStates"]}
        assert states["pick"] == "FAILED" and states["factsheetRequest"] == "FINISHED"
        assert any(e["errorType"] == "instantActionError" for e in got["errors"])
        assert len(m.messages["factsheet"]) >= 2
        sheet = m.messages["factsheet"][-1]
        assert {a["actionType"] for a in sheet["protocolFeatures"]["agvActions"]} == \
            {"startPause", "stopPause", "cancelOrder", "stateRequest", "factsheetRequest"}
        await m.send("instantActions", b'{"actions": 5}')
        await m.until(lambda s: any("instantActions" in e["errorDescription"] for e in s["errors"]),
                      "refused")
        assert service.cell == (0, 1)


@pytest.mark.asyncio
async def test_the_last_will_says_connection_broken_and_the_factsheet_validates() -> None:
    robot = vda_robot(1)  # never run: no broker needed
    for task in robot.tasks:
        task.close()
    vehicle = robot.service.vda
    assert vehicle is not None
    will = json.loads(vehicle.connection("CONNECTIONBROKEN"))
    assert not schema_problems("connection", will) and will["connectionState"] == "CONNECTIONBROKEN"
    assert not schema_problems("factsheet", {**vehicle.headers.next("factsheet"), **vehicle.factsheet()})
    node = node_at(COURSE, (0, 1), 0)
    assert (node["nodePosition"]["x"], node["nodePosition"]["y"]) == pytest.approx((1.75, 4.25))


@pytest.mark.asyncio
async def test_a_flood_of_orders_is_refused_past_a_few_and_instant_actions_still_act(broker: int) -> None:
    async with robot_and_master(broker) as (robot, m):
        big = order_of(COURSE, ROUTE, released=8)
        big["nodes"][0]["nodeDescription"] = "x" * 200_000
        for i in range(30):
            await m.send("order", {**big, "orderId": f"flood-{i}"})
        await m.send("instantActions", instant("startPause"))
        await m.until(lambda s: s["paused"], "paused despite the flood")
        await asyncio.wait_for(m.until(lambda s: s["orderId"].startswith("flood"), "one order taken"), 30)
        assert robot.service.state in ("idle", "stopped")


# -- a master we did not write ----------------------------------------------------------------
@pytest.mark.asyncio
async def test_the_vda5050_sdk_master_drives_our_robot_base_then_update_then_cancel(broker: int) -> None:
    """vda5050-sdk (PyPI, MIT): its MasterClient builds the orders (sequence ids, stitching), checks
    them against our factsheet and our state before sending, and reads our state back."""
    vda = pytest.importorskip("vda5050")
    frame = COURSE.frame
    assert frame is not None

    def point(cell: tuple[int, int]) -> dict[str, float]:
        x, y = frame.centre_of(cell, COURSE.rows)
        return {"x": x, "y": y}

    robot = vda_robot(broker)
    seen: list[object] = []
    config = vda.MasterConfig(broker_url=f"mqtt://127.0.0.1:{broker}", validate_messages=True)
    async with master(broker) as ours, running([robot]), vda.MasterClient(config) as mc:
        mc.on_state(lambda state, key: seen.append(state))
        await ours.until(lambda s: s["orderId"] == "", "a first state")
        builder = vda.OrderBuilder(order_id="sdk-1", manufacturer="ACME", serial_number="R1")
        for k, cell in enumerate(ROUTE):
            builder.add_node(f"s{k}", map_id="floor-1", **point(cell))
            if k:
                builder.add_edge(f"s{k - 1}", f"s{k}")
        order = builder.horizon_from("s5").build()
        result = await mc.dispatch(order, target="ACME/R1")
        assert result.accepted, result
        await ours.until(lambda s: s["lastNodeId"] == "s4" and not s["driving"], "the base's end")
        assert robot.service.cell == (0, 4)

        def their_view(session: object, node: str) -> bool:
            state = getattr(session, "state", None)
            return state is not None and state.last_node_id == node and not state.driving

        assert await mc.wait_for("ACME/R1", lambda sess: their_view(sess, "s4"), timeout=20)
        update = vda.OrderBuilder.from_order(order)
        for k, cell in enumerate(ROUTE[5:], start=5):  # s5, s6 released, s7 still a horizon
            update.add_node(f"s{k}", map_id="floor-1", released=k < 7, **point(cell))
            update.add_edge(f"s{k - 1}", f"s{k}", released=k < 7)
        result = await mc.dispatch(update.build(), target="ACME/R1")
        assert result.accepted, result
        await ours.until(lambda s: s["lastNodeId"] == "s6" and not s["driving"], "the update driven")
        assert robot.service.cell == (2, 4) and ours.state["errors"] == []
        assert [n["nodeId"] for n in ours.state["nodeStates"]] == ["s7"]
        await mc.pause("ACME/R1")
        await ours.until(lambda s: s["paused"], "paused by their master")
        await mc.resume("ACME/R1")
        await mc.cancel_order("ACME/R1")
        got = await ours.until(lambda s: any(a["actionType"] == "cancelOrder"
                                             and a["actionStatus"] == "FINISHED" for a in s["actionStates"]),
                               "their cancel finished")
        assert got["nodeStates"] == [] and not got["paused"]
        assert await mc.wait_for("ACME/R1", lambda sess: getattr(sess, "state", None) is not None
                                 and not sess.state.node_states, timeout=20)
        assert seen, "their master parsed none of our states"


@pytest.mark.asyncio
async def test_an_update_while_driving_extends_the_plan_and_a_lost_command_link_holds_the_robot(
        broker: int) -> None:
    async with robot_and_master(broker, command_link_timeout_s=0.5) as (robot, m):
        service = robot.service
        await m.send("order", order_of(COURSE, ROUTE, released=5))
        await m.until(lambda s: s["lastNodeId"] == "n0-1", "the second node")
        await m.send("order", order_of(COURSE, ROUTE[4:7], released=2, update=1, first_seq=8))
        done = await m.until(lambda s: s["lastNodeId"] == "n1-4" and not s["driving"], "the extension driven")
        # released on the way: the base grew at a cell boundary, the robot never stopped at n0-4
        assert [e["event"] for e in service.events].count("arrived") == 1
        assert [n["nodeId"] for n in done["nodeStates"]] == ["n2-4"]
        # our command connection down past its timeout: nothing new moves the robot
        service.command_link(False)
        down = await m.until(lambda s: any(e["errorType"] == "commandLinkDown" for e in s["errors"]),
                             "the link problem shown")
        assert any(e["errorLevel"] == "FATAL" for e in down["errors"])
        await m.send("order", order_of(COURSE, ROUTE[5:], released=3, update=2, first_seq=10))
        await m.until(lambda s: s["orderUpdateId"] == 2, "the update taken")
        await m.send("instantActions", instant("stateRequest"))
        held = await m.until(lambda s: any(a["actionType"] == "stateRequest" for a in s["actionStates"]),
                             "the answer")
        assert service.cell == (1, 4) and not held["driving"] and service.state == "idle"
        assert service._pending is None  # nothing waits to be driven either
        service.command_link(True)  # back: the idle robot drives the base it holds
        await m.until(lambda s: s["lastNodeId"] == "n3-4" and not s["driving"], "the base driven")
        assert service.cell == (3, 4)


@pytest.mark.parametrize("argv, message", [
    (["--vda5050", "ACME"], "MANUFACTURER/SERIAL"),
    (["--vda5050", "ACME/R#1"], "vda5050 serial"),
    (["--vda5050", "ACME/R1"], "needs a broker"),
    (["--vda5050", "ACME/R1", "--mqtt", "mqtt://127.0.0.1:1"], "own course"),
])
def test_runtime_vda5050_flag_errors_exit_2_with_one_line(argv: list[str], message: str,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    from gridcourier.launch.main import main

    try:
        code = main(["runtime", *argv])
    except SystemExit as exc:
        code = exc.code  # type: ignore[assignment]
    assert code == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_an_edges_max_speed_holds_on_that_edge_and_one_slower_than_speed_min_is_refused() -> None:
    from gridcourier.runtime.hardware.sim import SimRobot
    from gridcourier.runtime.link.intake import ThreadChecker
    from gridcourier.runtime.motion.clock import SimulatedClock
    from gridcourier.runtime.service import RobotService

    async def go() -> tuple[list[float], list[float], str]:
        clock = SimulatedClock()
        from gridcourier.runtime.config import DriveConfig
        from gridcourier.runtime.hardware.sim import SimParams

        sim = SimRobot(clock, cell=(0, 0), params=SimParams(cell_m=0.5))
        config = RuntimeConfig(course=COURSE, mqtt_url="mqtt://127.0.0.1:1", vda5050="ACME/R1",
                               drive=DriveConfig().for_cell(0.5))
        service = RobotService(config, sim, clock, checker=ThreadChecker)
        vehicle = service.vda
        assert vehicle is not None
        task = asyncio.create_task(service.run())
        await clock.sleep_until(0.1)
        slow = vehicle.cruise_m_s / 2
        order = order_of(COURSE, ROUTE[:4], released=4)
        order["edges"][1]["maxSpeed"] = slow  # (0, 1) -> (0, 2) at half speed
        too_slow = order_of(COURSE, ROUTE[:2], released=2, order_id="crawl")
        too_slow["edges"][0]["maxSpeed"] = vehicle.cruise_m_s * 0.1
        assert not vehicle.take_order(Order.from_json(json.dumps(too_slow)))
        reason = vehicle.errors[0]["errorDescription"]  # shown until an order is taken
        assert vehicle.take_order(Order.from_json(json.dumps(order)))
        free, limited = [], []
        while service.cell != (0, 3) or service.state != "idle":
            await clock.sleep_until(clock.now() + 0.02)
            speed = max(service.controller.speed)
            (limited if service.next_cell == (0, 2) and service.cell == (0, 1) else free).append(speed)
            assert clock.now() < 60, "the order was not driven"
        assert service.controller.speed_factor == 1.0  # back to its own speed after the order
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        return free, limited, reason

    free, limited, reason = asyncio.run(go())
    drive = RuntimeConfig().drive
    cruise = drive.max_speed_m_s * drive.ticks_per_m
    assert "speedMin" in reason
    assert max(free) > 0.8 * cruise  # the other edges at cruise
    # half the speed on that edge: its peak (the speed loop overshoots at the start of a move, as at
    # cruise) and its steady middle
    assert limited and max(limited) < 0.6 * max(free), (max(limited), max(free))
    middle = limited[len(limited) // 4: len(limited) // 2]
    assert 0.4 * cruise < sum(middle) / len(middle) < 0.6 * cruise, middle
