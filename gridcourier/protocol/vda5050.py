"""VDA 5050 v2.1 on the wire: the standard interface between driverless vehicles and fleet control.

A gridcourier robot can take orders from any VDA 5050 master control, beside our own topics
(:mod:`gridcourier.runtime.link.vda5050`). Its topics, for ``--vda5050 MANUFACTURER/SERIAL``::

    uagv/v2/<manufacturer>/<serial>/order           master -> robot   nodes and edges to drive
                                   /instantActions  master -> robot   startPause, cancelOrder, ...
                                   /state           robot -> master   on every change, every 30 s at least
                                   /visualization   robot -> master   the position, at a set rate
                                   /connection      robot -> master   ONLINE / OFFLINE, retained;
                                                                      CONNECTIONBROKEN as the last will
                                   /factsheet       robot -> master   what this robot is and can do

Every message starts with the standard header (``headerId`` counting per topic, ``timestamp``,
``version``, ``manufacturer``, ``serialNumber``). The parsers here are bounded and strict about
the fields the robot acts on (a clear :class:`VdaError` naming the field, never a traceback) and
let fields it does not use pass, as the standard's schemas do. An order's structure is checked
whole: node and edge sequence ids interleave (nodes even, edges odd, consecutive), edge ``k``
joins nodes ``k`` and ``k + 1``, and the released base comes before the horizon. Whether the
nodes lie on the robot's course is the robot's to judge, against its own map.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

from gridcourier.errors import PlanError
from gridcourier.untrusted import load_json

#: The protocol version spoken (``version`` in every header).
VERSION = "2.1.0"

#: The first two topic levels: interface name and major version.
INTERFACE = "uagv"
MAJOR = "v2"

VDA_TOPICS = ("order", "instantActions", "state", "visualization", "connection", "factsheet")

#: The largest order or instant-actions message taken (the factsheet's ``msgLen``).
MAX_VDA_BYTES = 1_000_000

#: Most nodes in one order (and edges: one fewer), actions in one instantActions message.
MAX_ORDER_NODES = 1000
MAX_INSTANT_ACTIONS = 50

#: Longest id (``orderId``, ``nodeId``, ``actionId`` ...) taken (the factsheet's ``idLen``).
MAX_ID_LEN = 100

#: Longest manufacturer or serial number (a topic level).
MAX_TOPIC_ELEMENT = 64

#: Deepest nesting taken: order > nodes > node > actions > action > parameters > parameter > value.
MAX_VDA_DEPTH = 10

UINT32 = 2**32

#: A topic level: the standard's serial number characters (no ``/``, ``$``, ``+`` or ``#``).
_TOPIC_ELEMENT = re.compile(r"[A-Za-z0-9_.:-]+")

#: The error types a vehicle reports when it refuses an order (section 6.6.4).
VALIDATION_ERROR = "validationError"
ORDER_ERROR = "orderError"
ORDER_UPDATE_ERROR = "orderUpdateError"
NO_ORDER_TO_CANCEL = "noOrderToCancel"


class VdaError(PlanError):
    """A message refused, as the standard reports it: an ``errorType`` and the fields at fault."""

    def __init__(self, error_type: str, description: str, references: Sequence[tuple[str, str]] = ()) -> None:
        super().__init__(description)
        self.error_type = error_type
        self.references = tuple(references)

    def to_wire(self, level: str = "WARNING") -> dict[str, Any]:
        """The entry of the state's ``errors`` array."""
        return error_entry(self.error_type, str(self), self.references, level)


def error_entry(error_type: str, description: str, references: Sequence[tuple[str, str]] = (),
                level: str = "WARNING") -> dict[str, Any]:
    """One entry of the state's ``errors`` array (the description cut to 500 characters)."""
    entry: dict[str, Any] = {"errorType": error_type, "errorLevel": level,
                             "errorDescription": description[:500]}
    if references:
        entry["errorReferences"] = [{"referenceKey": k, "referenceValue": str(v)[:MAX_ID_LEN]}
                                    for k, v in references]
    return entry


def check_topic_element(value: object, what: str) -> str:
    """A manufacturer or serial number fit to be a topic level."""
    if not isinstance(value, str) or not 1 <= len(value) <= MAX_TOPIC_ELEMENT \
            or not _TOPIC_ELEMENT.fullmatch(value):
        raise PlanError(f"{what} must be 1-{MAX_TOPIC_ELEMENT} of A-Z a-z 0-9 _ . : -, got {value!r:.80}")
    return value


def parse_identity(text: str) -> tuple[str, str]:
    """``(manufacturer, serial)`` from ``MANUFACTURER/SERIAL`` (``--vda5050``)."""
    if not isinstance(text, str) or text.count("/") != 1:
        raise PlanError(f"vda5050 must be MANUFACTURER/SERIAL, got {text!r:.80}")
    manufacturer, serial = text.split("/")
    return (check_topic_element(manufacturer, "vda5050 manufacturer"),
            check_topic_element(serial, "vda5050 serial"))


def vda_topic(manufacturer: str, serial: str, name: str) -> str:
    """``uagv/v2/<manufacturer>/<serial>/<name>``."""
    if name not in VDA_TOPICS:
        raise ValueError(f"unknown VDA 5050 topic {name!r}; they are {', '.join(VDA_TOPICS)}")
    return f"{INTERFACE}/{MAJOR}/{manufacturer}/{serial}/{name}"


def vda_timestamp(now: datetime | None = None) -> str:
    """ISO 8601 UTC to the millisecond, ``Z``-suffixed (``2017-04-15T11:40:03.123Z``)."""
    now = now or datetime.now(UTC)
    return now.astimezone(UTC).strftime("%Y-%m-%dT%H:%M:%S.") + f"{now.microsecond // 1000:03d}Z"


class Headers:
    """The header of each message sent: ``headerId`` counts per topic, from 0."""

    def __init__(self, manufacturer: str, serial: str) -> None:
        self.manufacturer = manufacturer
        self.serial = serial
        self._next: dict[str, int] = {}

    def next(self, topic: str) -> dict[str, Any]:
        """The header for the next message on ``topic``."""
        header_id = self._next.get(topic, 0)
        self._next[topic] = (header_id + 1) % UINT32
        return {"headerId": header_id, "timestamp": vda_timestamp(), "version": VERSION,
                "manufacturer": self.manufacturer, "serialNumber": self.serial}


# -- the fields ---------------------------------------------------------------------------------
def _invalid(what: str, problem: str, references: Sequence[tuple[str, str]] = ()) -> VdaError:
    return VdaError(VALIDATION_ERROR, f"{what} {problem}", references)


def _text(data: Mapping[str, Any], key: str, what: str, *, optional: bool = False,
          limit: int = MAX_ID_LEN, empty: bool = False, free: bool = False) -> str | None:
    """A string field; an id or a name (not ``free`` text) must be printable: no control
    character, no lone surrogate (it would reach logs, plan ids and screens)."""
    value = data.get(key)
    if value is None and optional:
        return None
    if not isinstance(value, str) or len(value) > limit or (not value and not empty):
        raise _invalid(what, f"field {key!r} must be a string of {0 if empty else 1}-{limit} characters, "
                             f"got {value!r:.60}")
    if not free and not _printable(value):
        raise _invalid(what, f"field {key!r} must be printable text, got {value!r:.60}")
    return value


def _printable(value: str) -> bool:
    if not value.isprintable():
        return False
    try:
        value.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def _uint32(data: Mapping[str, Any], key: str, what: str) -> int:
    value = data.get(key)
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < UINT32:
        raise _invalid(what, f"field {key!r} must be a whole number 0 to {UINT32 - 1}, got {value!r:.40}")
    return value


def _number(data: Mapping[str, Any], key: str, what: str, *, optional: bool = False,
            low: float = -1e9, high: float = 1e9) -> float | None:
    value = data.get(key)
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or not low <= value <= high:
        raise _invalid(what, f"field {key!r} must be a number from {low:g} to {high:g}, got {value!r:.40}")
    return float(value)


def _flag(data: Mapping[str, Any], key: str, what: str) -> bool:
    value = data.get(key)
    if not isinstance(value, bool):
        raise _invalid(what, f"field {key!r} must be true or false, got {value!r:.40}")
    return value


def _list(data: Mapping[str, Any], key: str, what: str, limit: int, *, optional: bool = False) -> list[Any]:
    value = data.get(key)
    if value is None and optional:
        return []
    if not isinstance(value, list) or len(value) > limit:
        size = f" of {len(value)}" if isinstance(value, list) else ""
        raise _invalid(what, f"field {key!r} must be an array of at most {limit} items, got "
                             f"{type(value).__name__}{size}")
    return value


def _object(value: object, what: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise _invalid(what, f"must be a JSON object, got {type(value).__name__}")
    return value


BLOCKING_TYPES = ("NONE", "SOFT", "HARD")


@dataclass(frozen=True)
class Header:
    """A received message's header."""

    header_id: int
    timestamp: str
    version: str
    manufacturer: str
    serial_number: str

    @classmethod
    def of(cls, data: Mapping[str, Any], what: str) -> Header:
        """The header of ``data``, every field checked."""
        version = _text(data, "version", what, limit=20)
        assert version is not None
        if not re.fullmatch(r"2\.\d+(\.\d+)?", version):
            raise _invalid(what, f"is version {version!r:.20}; this robot speaks {VERSION} (major 2)")
        return cls(header_id=_uint32(data, "headerId", what),
                   timestamp=_text(data, "timestamp", what, limit=40) or "",
                   version=version,
                   manufacturer=_text(data, "manufacturer", what, limit=MAX_TOPIC_ELEMENT) or "",
                   serial_number=_text(data, "serialNumber", what, limit=MAX_TOPIC_ELEMENT) or "")

    def to_dict(self) -> dict[str, Any]:
        """The header's fields as they go on the wire."""
        return {"headerId": self.header_id, "timestamp": self.timestamp, "version": self.version,
                "manufacturer": self.manufacturer, "serialNumber": self.serial_number}


@dataclass(frozen=True)
class Action:
    """An action of an order's node or edge, or an instant action."""

    action_id: str
    action_type: str
    blocking_type: str = "NONE"
    parameters: tuple[tuple[str, Any], ...] = ()

    @classmethod
    def of(cls, value: object, what: str) -> Action:
        """The action in ``value``."""
        data = _object(value, what)
        action_id = _text(data, "actionId", what) or ""
        blocking = data.get("blockingType")
        if blocking not in BLOCKING_TYPES:
            raise _invalid(what, f"field 'blockingType' must be one of {', '.join(BLOCKING_TYPES)}, got "
                                 f"{blocking!r:.20}", [("actionId", action_id)])
        params = []
        for i, item in enumerate(_list(data, "actionParameters", what, 100, optional=True)):
            p = _object(item, f"{what} parameter {i}")
            if "value" not in p:
                raise _invalid(what, f"parameter {i} has no 'value'", [("actionId", action_id)])
            params.append((_text(p, "key", f"{what} parameter {i}") or "", p["value"]))
        return cls(action_id=action_id, action_type=_text(data, "actionType", what) or "",
                   blocking_type=str(blocking), parameters=tuple(params))

    def to_dict(self) -> dict[str, Any]:
        """As it goes on the wire."""
        data: dict[str, Any] = {"actionId": self.action_id, "actionType": self.action_type,
                                "blockingType": self.blocking_type}
        if self.parameters:
            data["actionParameters"] = [{"key": k, "value": v} for k, v in self.parameters]
        return data


def _actions(data: Mapping[str, Any], what: str) -> tuple[Action, ...]:
    return tuple(Action.of(a, f"{what} action {i}") for i, a in enumerate(_list(data, "actions", what, 100)))


@dataclass(frozen=True)
class NodePosition:
    """Where a node lies in a map's frame (metres, radians)."""

    x: float
    y: float
    map_id: str
    theta: float | None = None
    deviation_xy: float | None = None
    """``allowedDeviationXY``: how far from the point the vehicle counts as on the node."""

    def to_dict(self) -> dict[str, Any]:
        """As it goes on the wire."""
        data: dict[str, Any] = {"x": self.x, "y": self.y, "mapId": self.map_id}
        if self.theta is not None:
            data["theta"] = self.theta
        if self.deviation_xy is not None:
            data["allowedDeviationXY"] = self.deviation_xy
        return data


@dataclass(frozen=True)
class Node:
    """A node of an order."""

    node_id: str
    sequence_id: int
    released: bool
    position: NodePosition | None = None
    actions: tuple[Action, ...] = ()

    @classmethod
    def of(cls, value: object, what: str) -> Node:
        """The node in ``value``."""
        data = _object(value, what)
        node_id = _text(data, "nodeId", what) or ""
        position = None
        if data.get("nodePosition") is not None:
            where = f"{what} nodePosition"
            p = _object(data["nodePosition"], where)
            position = NodePosition(x=_number(p, "x", where) or 0.0, y=_number(p, "y", where) or 0.0,
                                    map_id=_text(p, "mapId", where) or "",
                                    theta=_number(p, "theta", where, optional=True, low=-math.pi,
                                                  high=math.pi),
                                    deviation_xy=_number(p, "allowedDeviationXY", where, optional=True,
                                                         low=0.0))
        return cls(node_id=node_id, sequence_id=_uint32(data, "sequenceId", what),
                   released=_flag(data, "released", what), position=position, actions=_actions(data, what))

    def to_dict(self) -> dict[str, Any]:
        """As it goes on the wire."""
        data: dict[str, Any] = {"nodeId": self.node_id, "sequenceId": self.sequence_id,
                                "released": self.released, "actions": [a.to_dict() for a in self.actions]}
        if self.position is not None:
            data["nodePosition"] = self.position.to_dict()
        return data


@dataclass(frozen=True)
class Edge:
    """An edge of an order: the way from one node to the next."""

    edge_id: str
    sequence_id: int
    released: bool
    start_node_id: str
    end_node_id: str
    actions: tuple[Action, ...] = ()
    max_speed: float | None = None
    trajectory: bool = False
    """Whether the edge names a trajectory (this robot drives straight from cell to cell)."""

    @classmethod
    def of(cls, value: object, what: str) -> Edge:
        """The edge in ``value``."""
        data = _object(value, what)
        return cls(edge_id=_text(data, "edgeId", what) or "", sequence_id=_uint32(data, "sequenceId", what),
                   released=_flag(data, "released", what),
                   start_node_id=_text(data, "startNodeId", what) or "",
                   end_node_id=_text(data, "endNodeId", what) or "", actions=_actions(data, what),
                   max_speed=_number(data, "maxSpeed", what, optional=True, low=0.0),
                   trajectory=data.get("trajectory") is not None)

    def to_dict(self) -> dict[str, Any]:
        """As it goes on the wire (a trajectory is not kept)."""
        data: dict[str, Any] = {"edgeId": self.edge_id, "sequenceId": self.sequence_id,
                                "released": self.released, "startNodeId": self.start_node_id,
                                "endNodeId": self.end_node_id, "actions": [a.to_dict() for a in self.actions]}
        if self.max_speed is not None:
            data["maxSpeed"] = self.max_speed
        return data


def _message(payload: bytes | str, what: str, *, max_bytes: int = MAX_VDA_BYTES,
             max_depth: int = MAX_VDA_DEPTH) -> Mapping[str, Any]:
    """The JSON object in ``payload``; a ``validationError`` naming what is wrong otherwise."""
    try:
        data = load_json(payload, what, max_bytes=max_bytes, max_depth=max_depth)
    except PlanError as exc:
        raise _invalid(what, f"cannot be read: {exc}") from None
    return _object(data, what)


@dataclass(frozen=True)
class Order:
    """An order or order update: nodes and edges, the released base first, then the horizon."""

    header: Header
    order_id: str
    order_update_id: int
    nodes: tuple[Node, ...]
    edges: tuple[Edge, ...]
    zone_set_id: str | None = None

    @classmethod
    def from_json(cls, payload: bytes | str) -> Order:
        """The order in ``payload``; VdaError (``validationError``) naming what is wrong."""
        what = "order"
        data = _message(payload, what)
        header = Header.of(data, what)
        order_id = _text(data, "orderId", what) or ""
        ref = [("orderId", order_id)]
        nodes = tuple(Node.of(n, f"order node {i}") for i, n in
                      enumerate(_list(data, "nodes", what, MAX_ORDER_NODES)))
        edges = tuple(Edge.of(e, f"order edge {i}") for i, e in
                      enumerate(_list(data, "edges", what, MAX_ORDER_NODES - 1)))
        order = cls(header=header, order_id=order_id, order_update_id=_uint32(data, "orderUpdateId", what),
                    nodes=nodes, edges=edges, zone_set_id=_text(data, "zoneSetId", what, optional=True))
        order._check_structure(ref)
        return order

    def _check_structure(self, ref: list[tuple[str, str]]) -> None:
        nodes, edges = self.nodes, self.edges
        if not nodes:
            raise _invalid("order", "has no nodes (one node is the least)", ref)
        if len(edges) != len(nodes) - 1:
            raise _invalid("order", f"has {len(nodes)} nodes and {len(edges)} edges; edges must join "
                                    "consecutive nodes (one fewer than nodes)", ref)
        first = nodes[0].sequence_id
        if first % 2:
            raise _invalid("order", f"starts at sequenceId {first}: nodes have even sequence ids",
                           [*ref, ("nodeId", nodes[0].node_id)])
        for k, node in enumerate(nodes):
            if node.sequence_id != first + 2 * k:
                raise _invalid("order", f"node {k} has sequenceId {node.sequence_id}, expected "
                                        f"{first + 2 * k}",
                               [*ref, ("nodeId", node.node_id)])
        for k, edge in enumerate(edges):
            refs = [*ref, ("edgeId", edge.edge_id)]
            if edge.sequence_id != first + 2 * k + 1:
                raise _invalid("order", f"edge {k} has sequenceId {edge.sequence_id}, expected "
                                        f"{first + 2 * k + 1}", refs)
            if (edge.start_node_id, edge.end_node_id) != (nodes[k].node_id, nodes[k + 1].node_id):
                raise _invalid("order", f"edge {edge.edge_id!r:.40} joins {edge.start_node_id!r:.40} to "
                                        f"{edge.end_node_id!r:.40}, not node {k} to node {k + 1}", refs)
            if edge.released != nodes[k + 1].released:
                raise _invalid("order", f"edge {edge.edge_id!r:.40} is released={edge.released} but the "
                                        f"node it leads to is released={nodes[k + 1].released}", refs)
        if not nodes[0].released:
            raise _invalid("order", "has an unreleased first node: the base starts the order", ref)
        released = [n.released for n in nodes]
        base = released.index(False) if False in released else len(nodes)
        if any(released[base:]):
            late = nodes[base + released[base:].index(True)]
            raise _invalid("order", f"releases node {late.node_id!r:.40} after the horizon began: the base "
                                    "comes first", [*ref, ("nodeId", late.node_id)])

    @property
    def base(self) -> tuple[Node, ...]:
        """The released nodes."""
        return tuple(n for n in self.nodes if n.released)

    def to_dict(self) -> dict[str, Any]:
        """As it goes on the wire."""
        data: dict[str, Any] = {**self.header.to_dict(), "orderId": self.order_id,
                                "orderUpdateId": self.order_update_id,
                                "nodes": [n.to_dict() for n in self.nodes],
                                "edges": [e.to_dict() for e in self.edges]}
        if self.zone_set_id is not None:
            data["zoneSetId"] = self.zone_set_id
        return data


@dataclass(frozen=True)
class InstantActions:
    """Actions to carry out at once."""

    header: Header
    actions: tuple[Action, ...]

    @classmethod
    def from_json(cls, payload: bytes | str) -> InstantActions:
        """The instant actions in ``payload``; VdaError (``validationError``) naming what is wrong."""
        what = "instantActions"
        data = _message(payload, what)
        header = Header.of(data, what)
        actions = tuple(Action.of(a, f"instant action {i}")
                        for i, a in enumerate(_list(data, "actions", what, MAX_INSTANT_ACTIONS)))
        return cls(header=header, actions=actions)

    def to_dict(self) -> dict[str, Any]:
        """As it goes on the wire."""
        return {**self.header.to_dict(), "actions": [a.to_dict() for a in self.actions]}


#: The most node and edge states, errors and action states read from one vehicle state.
MAX_STATE_ITEMS = 2000

#: The largest state message read from a vehicle.
MAX_STATE_BYTES = 2_000_000

#: A map frame's cell side, metres, for a course without one (as the robot's ``[sensors] cell_m``).
DEFAULT_CELL_M = 0.30

CONNECTION_STATES = ("ONLINE", "OFFLINE", "CONNECTIONBROKEN")
ESTOP_STATES = ("AUTOACK", "MANUAL", "REMOTE", "NONE")


@dataclass(frozen=True)
class AgvPosition:
    """Where a vehicle says it is."""

    x: float
    y: float
    theta: float
    map_id: str
    initialized: bool


@dataclass(frozen=True)
class VehicleError:
    """One entry of a vehicle's ``errors``."""

    error_type: str
    level: str
    references: tuple[tuple[str, str], ...] = ()
    description: str = ""


@dataclass(frozen=True)
class VdaState:
    """What a master needs of a vehicle's ``state``, read strictly and boundedly (the rest is let
    pass: a vehicle may say more than this master uses)."""

    header: Header
    order_id: str
    order_update_id: int
    last_node_id: str
    last_sequence_id: int
    node_states: tuple[tuple[str, int, bool], ...]
    """``(nodeId, sequenceId, released)`` of each node still to go."""
    driving: bool
    paused: bool
    position: AgvPosition | None
    errors: tuple[VehicleError, ...]
    estop: str
    operating_mode: str

    @classmethod
    def from_json(cls, payload: bytes | str) -> VdaState:
        """The state in ``payload``; VdaError (``validationError``) naming what is wrong."""
        what = "state"
        data = _message(payload, what, max_bytes=MAX_STATE_BYTES)
        nodes = []
        for i, item in enumerate(_list(data, "nodeStates", what, MAX_STATE_ITEMS)):
            node = _object(item, f"state node {i}")
            where = f"state node {i}"
            nodes.append((_text(node, "nodeId", where) or "", _uint32(node, "sequenceId", where),
                          _flag(node, "released", where)))
        errors = []
        for i, item in enumerate(_list(data, "errors", what, MAX_STATE_ITEMS)):
            where = f"state error {i}"
            entry = _object(item, where)
            refs = []
            for j, ref in enumerate(_list(entry, "errorReferences", where, 100, optional=True)):
                r = _object(ref, f"{where} reference {j}")
                refs.append((_text(r, "referenceKey", where, limit=200) or "",
                             _text(r, "referenceValue", where, limit=200, empty=True) or ""))
            errors.append(VehicleError(error_type=_text(entry, "errorType", where, limit=200) or "",
                                       level=_text(entry, "errorLevel", where, limit=20) or "",
                                       references=tuple(refs),
                                       description=_text(entry, "errorDescription", where, optional=True,
                                                         limit=2000, empty=True, free=True) or ""))
        position = None
        if data.get("agvPosition") is not None:
            where = "state agvPosition"
            p = _object(data["agvPosition"], where)
            position = AgvPosition(x=_number(p, "x", where) or 0.0, y=_number(p, "y", where) or 0.0,
                                   theta=_number(p, "theta", where, low=-2 * math.pi,
                                                 high=2 * math.pi) or 0.0,
                                   map_id=_text(p, "mapId", where, empty=True) or "",
                                   initialized=_flag(p, "positionInitialized", where))
        safety = _object(data.get("safetyState"), "state safetyState")
        estop = safety.get("eStop")
        if estop not in ESTOP_STATES:
            raise _invalid(what, f"safetyState.eStop must be one of {', '.join(ESTOP_STATES)}, got "
                                 f"{estop!r:.20}")
        return cls(header=Header.of(data, what),
                   order_id=_text(data, "orderId", what, empty=True) or "",
                   order_update_id=_uint32(data, "orderUpdateId", what),
                   last_node_id=_text(data, "lastNodeId", what, empty=True) or "",
                   last_sequence_id=_uint32(data, "lastNodeSequenceId", what), node_states=tuple(nodes),
                   driving=_flag(data, "driving", what),
                   paused=bool(data.get("paused")) if isinstance(data.get("paused"), bool) else False,
                   position=position, errors=tuple(errors), estop=str(estop),
                   operating_mode=_text(data, "operatingMode", what, limit=20) or "")


def connection_state(payload: bytes | str) -> str:
    """``connectionState`` of a ``connection`` message; VdaError when it has none."""
    what = "connection"
    data = _message(payload, what, max_bytes=64_000, max_depth=4)
    state = data.get("connectionState")
    if state not in CONNECTION_STATES:
        raise _invalid(what, f"connectionState must be one of {', '.join(CONNECTION_STATES)}, got "
                             f"{state!r:.30}")
    return str(state)
