"""VDA 5050 vehicles in the fleet: the coordinator drives any maker's vehicle by orders.

A vehicle named on ``fleet serve --vda5050 MANUFACTURER/SERIAL`` takes part like one of our robots,
under the name ``vda5050.<manufacturer>.<serial>``; only the wire differs::

    uagv/v2/<m>/<s>/state       idle, its position a free cell's centre on the course's map -> join
                                lastNodeSequenceId 2k  -> moves up to k - 1 done (move_done)
                                e-stop, a FATAL error, manual mode, our order refused -> an obstacle
                  /connection   OFFLINE or CONNECTIONBROKEN -> an obstacle
    the coordinator's release  -> order (update 0: the cell it joined at, then the released cells) or
                                  an order update stitched at the base's last node (no horizon: a
                                  vehicle holds one as an order still open, and could not join again
                                  after an e-stop)

Node ``sequenceId`` ``2k`` is the cell fleet move ``k - 1`` enters (``0``: where it joined), so the
vehicle's ``lastNodeSequenceId`` says how many moves it has done. Released moves are never
revoked, so a base never changes. A stop that waits for a person's confirm is not for these
vehicles (they have no ``confirm``); a timed stop is the coordinator's own and works for them too.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

from gridcourier.errors import FleetError, PlanError
from gridcourier.fleet.instance import Graph
from gridcourier.grid import Cell
from gridcourier.places import MapFrame
from gridcourier.protocol import check_robot_id
from gridcourier.protocol.vda5050 import (
    INTERFACE,
    MAJOR,
    ORDER_ERROR,
    ORDER_UPDATE_ERROR,
    VALIDATION_ERROR,
    Action,
    Edge,
    Header,
    Headers,
    InstantActions,
    Node,
    NodePosition,
    Order,
    VdaState,
    connection_state,
    parse_identity,
    vda_topic,
)

#: A vehicle counts as on a cell within this fraction of a cell of its centre.
ON_CELL = 0.25

#: Operating modes in which a master may drive the vehicle.
DRIVABLE_MODES = ("AUTOMATIC", "SEMIAUTOMATIC")

REFUSALS = (VALIDATION_ERROR, ORDER_ERROR, ORDER_UPDATE_ERROR)

#: The heading (0 LEFT, 1 UP, 2 RIGHT, 3 DOWN) nearest a map-frame angle, a quarter turn apart.
_HEADINGS = (2, 1, 0, 3)  # theta 0 faces +x (right), pi/2 faces +y (up the drawn grid)


@dataclass
class VdaVehicle:
    """One vehicle and what this coordinator has sent it."""

    manufacturer: str
    serial: str
    name: str
    headers: Headers
    order_id: str | None = None
    """The order of its time in the fleet (``fleet-<epoch>``); None before it joins."""
    update_id: int = -1
    """The newest order update sent (-1: none yet)."""
    base: int = 0
    """Fleet moves in the base sent (nodes ``2 .. 2 * base``)."""
    start: Cell | None = None
    """The cell it joined at (node ``0``)."""
    last_message: str | None = None
    """The newest order sent, to send again after a reconnect (the vehicle ignores a repeat)."""
    acknowledged: bool = False
    """Whether a state of the vehicle has shown this order: one that shows another after that
    means the vehicle lost it (a restart), and it is out until it joins again."""

    def to_dict(self) -> dict[str, Any]:
        """As the coordinator's state file keeps it."""
        return {"order_id": self.order_id, "update_id": self.update_id, "base": self.base,
                "start": list(self.start) if self.start else None, "last_message": self.last_message,
                "acknowledged": self.acknowledged}

    def restore(self, data: Any) -> None:
        """Take what the state file kept (checked: the file is outside input too)."""
        if not isinstance(data, dict):
            raise FleetError(f"state of VDA 5050 vehicle {self.name}: not an object")
        order_id, update_id, base, start = (data.get(k) for k in ("order_id", "update_id", "base", "start"))
        if not (order_id is None or isinstance(order_id, str)) or isinstance(update_id, bool) \
                or not isinstance(update_id, int) or isinstance(base, bool) or not isinstance(base, int) \
                or not (start is None or (isinstance(start, list) and len(start) == 2
                                          and all(isinstance(v, int) for v in start))):
            raise FleetError(f"state of VDA 5050 vehicle {self.name}: malformed")
        last = data.get("last_message")
        self.order_id, self.update_id, self.base = order_id, update_id, base
        self.start = (start[0], start[1]) if start else None
        self.last_message = last if isinstance(last, str) else None
        self.acknowledged = data.get("acknowledged") is True


def vehicle_name(manufacturer: str, serial: str) -> str:
    """The fleet's name for a vehicle: ``vda5050.<manufacturer>.<serial>``."""
    try:
        return check_robot_id(f"vda5050.{manufacturer}.{serial}")
    except PlanError:
        raise FleetError(f"VDA 5050 vehicle {manufacturer}/{serial}: manufacturer and serial together "
                         "must be at most 56 characters") from None


class VdaFleet:
    """The VDA 5050 vehicles of one coordinator: their topics, and orders made of releases."""

    def __init__(self, graph: Graph, frame: MapFrame, map_id: str, identities: list[str]) -> None:
        self.graph = graph
        self.frame = frame
        self.map_id = map_id
        self.vehicles: dict[str, VdaVehicle] = {}
        self._by_prefix: dict[str, VdaVehicle] = {}
        for text in identities:
            try:
                manufacturer, serial = parse_identity(text)
            except PlanError as exc:
                raise FleetError(str(exc)) from None
            name = vehicle_name(manufacturer, serial)
            if name in self.vehicles:
                raise FleetError(f"VDA 5050 vehicle {text} is named twice")
            vehicle = VdaVehicle(manufacturer, serial, name, Headers(manufacturer, serial))
            self.vehicles[name] = vehicle
            self._by_prefix[f"{INTERFACE}/{MAJOR}/{manufacturer}/{serial}"] = vehicle

    def subscriptions(self) -> list[str]:
        """The topics to hear the vehicles on."""
        return [vda_topic(v.manufacturer, v.serial, name) for v in self.vehicles.values()
                for name in ("state", "connection")]

    def message_of(self, topic: str) -> tuple[VdaVehicle, str] | None:
        """The vehicle and the topic name of a message, or None when it is none of theirs."""
        prefix, _, name = topic.rpartition("/")
        vehicle = self._by_prefix.get(prefix)
        return (vehicle, name) if vehicle is not None and name in ("state", "connection") else None

    @staticmethod
    def connection(payload: bytes) -> str:
        """A ``connection`` message's state (VdaError when malformed)."""
        return connection_state(payload)

    @staticmethod
    def state(payload: bytes) -> VdaState:
        """A ``state`` message (VdaError when malformed)."""
        return VdaState.from_json(payload)

    # -- what a state says ---------------------------------------------------------------------
    def joinable(self, state: VdaState) -> tuple[Cell, int] | str:
        """The free cell and heading a vehicle may join the fleet at, or why it may not (yet)."""
        p = state.position
        if p is None or not p.initialized:
            return "its position is not initialised"
        if p.map_id != self.map_id:
            return f"it is on map {p.map_id!r:.40}, not {self.map_id!r}"
        if state.driving or state.node_states:
            return "it is still driving an order"
        if (why := self.unfit(state)) is not None:
            return why
        cell = self.frame.cell_at(p.x, p.y, self.graph.rows)
        cx, cy = self.frame.centre_of(cell, self.graph.rows)
        if cell not in self.graph.index or math.hypot(p.x - cx, p.y - cy) > ON_CELL * self.frame.cell_m:
            return f"it is at ({p.x:g}, {p.y:g}), not on the centre of a free cell"
        turns = round(math.remainder(p.theta - self.frame.origin[2], 2 * math.pi) / (math.pi / 2)) % 4
        return cell, _HEADINGS[turns]

    @staticmethod
    def unfit(state: VdaState) -> str | None:
        """Why a vehicle cannot be driven now (an e-stop, a FATAL error, not in automatic), or None."""
        if state.estop != "NONE":
            return f"its e-stop is {state.estop}"
        fatal = [e for e in state.errors if e.level == "FATAL"]
        if fatal:
            return f"it reports a FATAL {fatal[0].error_type!r:.40}: {fatal[0].description!r:.100}"
        if state.operating_mode not in DRIVABLE_MODES:
            return f"it is in operating mode {state.operating_mode!r:.20}"
        return None

    @staticmethod
    def refusal(vehicle: VdaVehicle, state: VdaState) -> str | None:
        """Why the vehicle refused this coordinator's order, if it did."""
        if vehicle.order_id is None:
            return None
        for e in state.errors:
            if e.error_type in REFUSALS and ("orderId", vehicle.order_id) in e.references:
                return f"{e.error_type!r:.40}: {e.description!r:.200}"
        return None

    @staticmethod
    def lost_order(vehicle: VdaVehicle, state: VdaState) -> str | None:
        """Why the vehicle no longer holds this coordinator's order, if it does not (it showed it
        before and now shows another: a restart wiped it)."""
        if vehicle.order_id is None:
            return None
        if state.order_id == vehicle.order_id:
            vehicle.acknowledged = True
            return None
        if vehicle.acknowledged:
            return f"it lost its order {vehicle.order_id} (it shows {state.order_id!r:.40}: restarted?)"
        return None

    @staticmethod
    def moves_done(vehicle: VdaVehicle, state: VdaState) -> int | None:
        """Fleet moves the vehicle has done in this coordinator's order (None: another order)."""
        if vehicle.order_id is None or state.order_id != vehicle.order_id or state.last_sequence_id % 2:
            return None
        return state.last_sequence_id // 2

    # -- orders out ----------------------------------------------------------------------------
    def _node(self, cell: Cell, seq: int, released: bool) -> Node:
        x, y = self.frame.centre_of(cell, self.graph.rows)
        position = NodePosition(x=round(x, 6), y=round(y, 6), map_id=self.map_id,
                                deviation_xy=round(ON_CELL * self.frame.cell_m, 6))
        return Node(node_id=f"{cell[0]},{cell[1]}", sequence_id=seq, released=released, position=position)

    def order_of(self, vehicle: VdaVehicle, done: int, released: list[Cell], at: Cell) -> str | None:
        """The order update that releases ``released`` (the cells of moves ``done``, ``done + 1``,
        ...) to ``vehicle``, standing at (or bound for) ``at`` after ``done`` moves; None when it
        releases nothing new (the newest order again after a reconnect is :attr:`last_message`)."""
        if vehicle.order_id is None or vehicle.start is None:
            return None
        end = done + len(released)
        if end <= vehicle.base and vehicle.update_id >= 0:
            return None
        first = vehicle.base  # moves already in the base; they are never sent again
        if first == 0:
            stitch = vehicle.start
        elif first > done:
            stitch = released[first - done - 1]  # the base's last node, not reached yet
        else:
            stitch = at  # the base is done: the vehicle stands on its last node
        fresh = released[first - done:]
        cells = [stitch, *fresh]
        nodes = [self._node(c, 2 * (first + k), True) for k, c in enumerate(cells)]
        edges = [Edge(edge_id=f"{nodes[k].node_id}>{nodes[k + 1].node_id}",
                      sequence_id=nodes[k].sequence_id + 1, released=nodes[k + 1].released,
                      start_node_id=nodes[k].node_id,
                      end_node_id=nodes[k + 1].node_id) for k in range(len(nodes) - 1)]
        vehicle.update_id += 1
        vehicle.base = first + len(fresh)
        header = Header(**_header_fields(vehicle.headers.next("order")))
        order = Order(header=header, order_id=vehicle.order_id, order_update_id=vehicle.update_id,
                      nodes=tuple(nodes), edges=tuple(edges))
        vehicle.last_message = json.dumps(order.to_dict(), separators=(",", ":"))
        return vehicle.last_message

    def topic(self, vehicle: VdaVehicle) -> str:
        """The vehicle's ``order`` topic."""
        return vda_topic(vehicle.manufacturer, vehicle.serial, "order")

    def state_request(self, vehicle: VdaVehicle) -> tuple[str, str]:
        """A ``stateRequest`` instant action for ``vehicle`` (its ``state`` is not retained: a master
        that comes, or comes back, asks for it rather than wait for its next change or beat)."""
        header = Header(**_header_fields(vehicle.headers.next("instantActions")))
        action = Action(action_id=f"state-request-{header.header_id}", action_type="stateRequest")
        message = InstantActions(header=header, actions=(action,))
        return (vda_topic(vehicle.manufacturer, vehicle.serial, "instantActions"),
                json.dumps(message.to_dict(), separators=(",", ":")))


def _header_fields(wire: dict[str, Any]) -> dict[str, Any]:
    return {"header_id": wire["headerId"], "timestamp": wire["timestamp"], "version": wire["version"],
            "manufacturer": wire["manufacturer"], "serial_number": wire["serialNumber"]}
