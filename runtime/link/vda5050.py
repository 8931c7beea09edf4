"""A VDA 5050 v2.1 vehicle: orders from any master control, beside our own topics, never instead.

The robot's own knowledge wins here as everywhere: an order's nodes are points in the course's
map frame (metres), each taken as the cell whose centre it is within its allowed deviation of,
and the cells must be free cells of the robot's own course, each a step from the last::

    order --> parsed (bounded, in the plan checker's process) --> for this vehicle, not retained
          --> new order (another orderId): the robot is idle, the first node is its cell
              update (same orderId): newer, and its first node is the base's last (stitched)
          --> every node on a free cell, a step from the one before; no action, no trajectory
          --> taken: the released base is driven as one plan, the horizon waits for an update
    rejected: a validationError / orderError / orderUpdateError in ``state`` (until an order is
              taken), and nothing moves

Instant actions: ``startPause`` (halt now), ``stopPause`` (drive on), ``cancelOrder`` (stop at the
next node, then ``FINISHED``), ``stateRequest``, ``factsheetRequest``; others fail. An e-stop is
ours (the ``cmd`` topic, the button) and beats everything: nothing of an order moves the robot
until our ``resume`` acknowledges it, and then it goes on with the base it kept (section 6.2: a
vehicle keeps its order).

``state`` goes out on every change (looked at every 0.1 s; the position alone is no change, it
flows on ``visualization``) and every ``state_interval_s`` (30 s at most) otherwise.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from gridcourier.errors import PlanError
from gridcourier.grid import Cell, cells_to_directions
from gridcourier.places import MapFrame
from gridcourier.protocol import Plan, utc_now_iso
from gridcourier.protocol.vda5050 import (
    MAX_ID_LEN,
    MAX_INSTANT_ACTIONS,
    MAX_ORDER_NODES,
    MAX_TOPIC_ELEMENT,
    MAX_VDA_BYTES,
    NO_ORDER_TO_CANCEL,
    ORDER_ERROR,
    ORDER_UPDATE_ERROR,
    VALIDATION_ERROR,
    Action,
    Edge,
    Headers,
    InstantActions,
    Node,
    Order,
    VdaError,
    error_entry,
)

if TYPE_CHECKING:
    from gridcourier.runtime.service import RobotService

log = logging.getLogger(__name__)

#: Signature of the sink for VDA 5050 messages: (topic name, JSON payload, QoS, retain).
VdaPublish = Callable[[str, str, int, bool], None]

#: How often the state is looked at for a change (seconds).
LOOK_S = 0.1

#: The longest time between two state messages the standard allows (seconds).
MAX_STATE_INTERVAL_S = 30.0

#: A node without ``allowedDeviationXY`` must lie this fraction of a cell from a cell's centre.
DEFAULT_DEVIATION_CELLS = 0.25

#: Orders waiting to be checked; more are refused (a flood must not delay the instant actions).
MAX_WAITING_ORDERS = 4

#: The slowest an edge's ``maxSpeed`` makes the robot drive, as a share of its cruise speed (below
#: this the wheels would stall in their deadband); the factsheet's ``speedMin``.
MIN_SPEED_FACTOR = 0.25

#: Action states kept (the newest), and errors shown at once.
MAX_ACTION_STATES = 100
MAX_ERRORS = 20

INSTANT_ACTIONS = {
    "startPause": "stop at once; the order is kept",
    "stopPause": "drive on with the order after a startPause",
    "cancelOrder": "stop at the next node and drop the rest of the order",
    "stateRequest": "send the state now",
    "factsheetRequest": "send the factsheet now",
}


@dataclass
class _Stop:
    """A node still to reach, and the cell it stands for."""

    node: Node
    cell: Cell


class VdaVehicle:
    """The VDA 5050 side of one robot: its order, its instant actions, and what it reports."""

    def __init__(self, host: RobotService, manufacturer: str, serial: str, *,
                 publish: VdaPublish | None = None, visualization_hz: float = 1.0,
                 state_interval_s: float = MAX_STATE_INTERVAL_S) -> None:
        course = host.course
        if course is None:
            raise PlanError("a VDA 5050 vehicle needs the robot's own course (its map)")
        self.host = host
        self.course = course
        self.frame = course.frame or MapFrame(cell_m=host.config.drive.cell_m)
        self.map_id = course.name or "course"
        """The ``mapId`` of the robot's map: the course's name."""
        self.manufacturer, self.serial = manufacturer, serial
        self.headers = Headers(manufacturer, serial)
        self.publish: VdaPublish = publish or (lambda *_: None)
        self.visualization_hz = visualization_hz
        self.state_interval_s = min(state_interval_s, MAX_STATE_INTERVAL_S)
        self.order_id = ""
        self.order_update_id = 0
        self.stops: list[_Stop] = []
        """Nodes not yet traversed, in order (the base first, then the horizon)."""
        self.edges: list[Edge] = []
        """Edges not yet traversed (edge ``k`` leads to ``stops[k]``)."""
        self.last_node_id = ""
        self.last_sequence_id = 0
        self.paused = False
        self.cancelled = False
        """The current order was cancelled: only a new order is taken."""
        self._cancelling: str | None = None
        """The ``cancelOrder`` action waiting for the robot to stop."""
        self._paused_stop = False
        """The robot was stopped by a ``startPause`` (``stopPause`` may then drive on)."""
        self.errors: deque[dict[str, Any]] = deque(maxlen=MAX_ERRORS)
        """Warnings: refused orders and actions, until an order is taken."""
        self.action_states: OrderedDict[str, dict[str, Any]] = OrderedDict()
        self.revision = 0
        self._waiting: deque[bytes] = deque()
        self._dropped = 0
        self._wake = asyncio.Event()
        self._state_now = False
        self.rejected = 0
        self.checked = 0
        """Orders checked so far (taken, ignored or refused)."""

    # -- what the robot is doing for the master ------------------------------------------------
    @property
    def plan_id(self) -> str:
        """The id of the plan the base is driven as."""
        return f"vda5050:{self.order_id}"

    @property
    def driving(self) -> bool:
        """Whether the robot drives this order's base now."""
        plan = self.host.plan
        return self.host.state == "driving" and plan is not None and plan.plan_id == self.plan_id

    @property
    def active(self) -> bool:
        """Whether the master drives this robot now (it takes no plan or job of its own)."""
        return bool(self.stops) or self.driving or self._cancelling is not None

    # -- messages in ---------------------------------------------------------------------------
    def on_message(self, name: str, payload: bytes, retained: bool) -> None:
        """An ``order`` or ``instantActions`` message's bytes; a bad one is reported, never raised."""
        if name == "order":
            if retained:
                self._refuse(VdaError(VALIDATION_ERROR, "a retained order is not taken: it would come again "
                                                        "at every reconnect"))
            elif len(self._waiting) >= MAX_WAITING_ORDERS:
                self._dropped += 1
                self._refuse(VdaError(VALIDATION_ERROR, f"orders came faster than they could be checked: "
                                                        f"{self._dropped} dropped unread"))
            else:
                self._waiting.append(payload)
                self._wake.set()
        elif name == "instantActions":
            self.on_instant_actions(payload, retained)

    async def run(self) -> None:
        """Check waiting orders, and publish the state on change and as a heartbeat, until cancelled."""
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._check_orders(), name="vda5050-orders")
            tg.create_task(self._report(), name="vda5050-state")

    async def _check_orders(self) -> None:
        while True:
            while self._waiting:
                payload = self._waiting.popleft()
                try:
                    order = await self.host._checker.check_vda_order(payload)
                except PlanError as exc:  # a VdaError, or the checker's own failure
                    self._refuse(exc if isinstance(exc, VdaError)
                                 else VdaError(VALIDATION_ERROR, f"order {exc}"))
                else:
                    self.take_order(order)
                self.checked += 1
            self._wake.clear()
            await self._wake.wait()

    def take_order(self, order: Order) -> bool:
        """Take a parsed order or order update, or report why not; True when taken."""
        try:
            taken = self._take(order)
        except VdaError as exc:
            self._refuse(exc)
            return False
        if taken:
            self._dropped = 0
            self.errors.clear()
            self._state_now = True
            self._drive()
        return taken

    def _refuse(self, exc: VdaError) -> None:
        self.rejected += 1
        log.warning("VDA 5050 %s: %s", exc.error_type, exc)
        self.errors.append(exc.to_wire())
        self.host.report("plan_rejected", source="vda5050", reason=f"{exc.error_type}: {exc}"[:500])
        self._state_now = True

    def _take(self, order: Order) -> bool:
        """Check ``order`` whole against the rules and the robot's course, then take it (False: a
        repeat, ignored); VdaError before anything changes."""
        ref = [("orderId", order.order_id)]
        header = order.header
        if (header.manufacturer, header.serial_number) != (self.manufacturer, self.serial):
            raise VdaError(VALIDATION_ERROR, f"order is for {header.manufacturer!r:.40}/"
                                             f"{header.serial_number!r:.40}, this vehicle is "
                                             f"{self.manufacturer}/{self.serial}", ref)
        host = self.host
        if order.order_id != self.order_id or not self.order_id:
            if host.state in ("estop", "fault", "lost"):
                being = {"estop": "in e-stop", "fault": "in a fault", "lost": "lost"}[host.state]
                raise VdaError(ORDER_ERROR, f"the robot is {being}: a new order waits for our resume", ref)
            if self.active:
                raise VdaError(ORDER_ERROR, f"the vehicle is still executing order {self.order_id!r:.40}: "
                                            "cancel it first (cancelOrder)", ref)
            if host.releases.epoch is not None:
                raise VdaError(ORDER_ERROR, "the robot drives for a gridcourier fleet coordinator", ref)
            if host.link_problem is not None:
                raise VdaError(ORDER_ERROR, f"{host.link_problem}; a new order waits until it is back", ref)
            if host.state == "driving" or host.jobs.current is not None:
                raise VdaError(ORDER_ERROR, "the robot is driving a plan or job of its own", ref)
            stops = self._stops(order.nodes, order)
            first = stops[0]
            if first.cell != host.cell:
                raise VdaError(ORDER_ERROR, f"the order starts at node {first.node.node_id!r:.40} (cell "
                                            f"{list(first.cell)}), but the vehicle stands on cell "
                                            f"{list(host.cell)}", [*ref, ("nodeId", first.node.node_id)])
            self._check_actions(order)
            self._check_speeds(order)
            self.order_id, self.order_update_id = order.order_id, order.order_update_id
            self.cancelled, self.revision = False, 0
            self.last_node_id, self.last_sequence_id = first.node.node_id, first.node.sequence_id
            self.stops, self.edges = stops[1:], list(order.edges)
            for key, done in list(self.action_states.items()):
                if done["actionStatus"] in ("FINISHED", "FAILED"):
                    del self.action_states[key]
            log.info("VDA 5050 order %r taken: %d nodes, %d released", order.order_id[:40], len(order.nodes),
                     len(order.base))
            return True
        if order.order_update_id < self.order_update_id:
            raise VdaError(ORDER_UPDATE_ERROR, f"order update {order.order_update_id} is older than the "
                                               f"current {self.order_update_id} (stale)",
                           [*ref, ("orderUpdateId", str(order.order_update_id))])
        if order.order_update_id == self.order_update_id:
            log.info("VDA 5050 order %r update %d again: ignored", order.order_id[:40], order.order_update_id)
            return False
        refs = [*ref, ("orderUpdateId", str(order.order_update_id))]
        if self.cancelled:
            raise VdaError(ORDER_UPDATE_ERROR, f"order {self.order_id!r:.40} was cancelled: send a new order",
                           refs)
        base = [s for s in self.stops if s.node.released]
        if base:
            end_id, end_seq, end_cell = base[-1].node.node_id, base[-1].node.sequence_id, base[-1].cell
        else:
            end_id, end_seq, end_cell = self.last_node_id, self.last_sequence_id, self._cell_at_last()
        head = order.nodes[0]
        if (head.node_id, head.sequence_id) != (end_id, end_seq):
            raise VdaError(ORDER_UPDATE_ERROR, f"order update starts at node {head.node_id!r:.40} "
                                               f"(sequenceId {head.sequence_id}), not at the end of the "
                                               f"base, {end_id!r:.40} ({end_seq}): a base is never changed",
                           [*refs, ("nodeId", head.node_id)])
        stops = self._stops(order.nodes, order, start=end_cell)
        self._check_actions(order, skip_first=True)
        self._check_speeds(order)
        if len(base) + len(stops) > MAX_ORDER_NODES:
            raise VdaError(ORDER_UPDATE_ERROR, f"the order would hold more than {MAX_ORDER_NODES} nodes",
                           refs)
        self.order_update_id = order.order_update_id
        self.stops = [*base, *stops[1:]]
        self.edges = [*self.edges[:len(base)], *order.edges]
        log.info("VDA 5050 order %r update %d taken: %d nodes ahead, %d released", order.order_id[:40],
                 order.order_update_id, len(self.stops), sum(s.node.released for s in self.stops))
        return True

    def _cell_at_last(self) -> Cell:
        """The cell of the last node traversed: where the robot stands (or will, at its boundary)."""
        host = self.host
        return host.next_cell if host.state == "driving" else host.cell

    def _stops(self, nodes: tuple[Node, ...], order: Order, start: Cell | None = None) -> list[_Stop]:
        """Each node's cell, checked: on the map, near a free cell's centre, each a step from the last."""
        ref = ("orderId", order.order_id)
        stops: list[_Stop] = []
        for k, node in enumerate(nodes):
            cell = self.cell_of(node, ref)
            if k == 0 and start is not None and cell != start:
                raise VdaError(ORDER_UPDATE_ERROR, f"order update's first node {node.node_id!r:.40} is on "
                                                   f"cell {list(cell)}, not the base's end {list(start)}",
                               [ref, ("nodeId", node.node_id)])
            if k and abs(cell[0] - stops[-1].cell[0]) + abs(cell[1] - stops[-1].cell[1]) != 1:
                edge = order.edges[k - 1].edge_id
                raise VdaError(ORDER_ERROR, f"edge {edge!r:.40} joins cells {list(stops[-1].cell)} and "
                                            f"{list(cell)}: this robot drives one cell at a time, to a "
                                            "neighbouring cell", [ref, ("edgeId", edge)])
            stops.append(_Stop(node, cell))
        return stops

    def cell_of(self, node: Node, ref: tuple[str, str]) -> Cell:
        """The free cell ``node`` stands for; VdaError (``orderError``) naming the node otherwise."""
        refs = [ref, ("nodeId", node.node_id)]
        p = node.position
        if p is None:
            places = self.course.place_map()
            if node.node_id in places:
                return places[node.node_id]
            raise VdaError(ORDER_ERROR, f"node {node.node_id!r:.40} has no nodePosition and is no place of "
                                        "this robot's course", refs)
        if p.map_id != self.map_id:
            raise VdaError(ORDER_ERROR, f"node {node.node_id!r:.40} is on map {p.map_id!r:.40}; this robot's "
                                        f"map is {self.map_id!r}", [*refs, ("mapId", p.map_id)])
        rows = self.course.rows
        cell = self.frame.cell_at(p.x, p.y, rows)
        if not self.course.in_bounds(cell):
            raise VdaError(ORDER_ERROR, f"node {node.node_id!r:.40} at ({p.x:g}, {p.y:g}) is off the course",
                           refs)
        cx, cy = self.frame.centre_of(cell, rows)
        allowed = DEFAULT_DEVIATION_CELLS * self.frame.cell_m if p.deviation_xy is None else p.deviation_xy
        off = math.hypot(p.x - cx, p.y - cy)
        if off > allowed + 1e-9:
            raise VdaError(ORDER_ERROR, f"node {node.node_id!r:.40} at ({p.x:g}, {p.y:g}) is {off:.3f} m "
                                        f"from the nearest cell centre ({cx:.3f}, {cy:.3f}), more than its "
                                        f"allowed deviation of {allowed:g} m", refs)
        if not self.course.is_free(cell):
            raise VdaError(ORDER_ERROR, f"node {node.node_id!r:.40} is on cell {list(cell)}, an obstacle",
                           refs)
        return cell

    @staticmethod
    def _check_actions(order: Order, *, skip_first: bool = False) -> None:
        """This robot has no actions on nodes or edges, and drives straight between cells."""
        ref = ("orderId", order.order_id)
        for node in order.nodes[1 if skip_first else 0:]:
            if node.actions:
                a = node.actions[0]
                raise VdaError(ORDER_ERROR, f"node {node.node_id!r:.40} has action {a.action_type!r:.40}: "
                                            "this vehicle has no node actions",
                               [ref, ("nodeId", node.node_id), ("actionId", a.action_id)])
        for edge in order.edges:
            if edge.actions:
                a = edge.actions[0]
                raise VdaError(ORDER_ERROR, f"edge {edge.edge_id!r:.40} has action {a.action_type!r:.40}: "
                                            "this vehicle has no edge actions",
                               [ref, ("edgeId", edge.edge_id), ("actionId", a.action_id)])
            if edge.trajectory:
                raise VdaError(ORDER_ERROR, f"edge {edge.edge_id!r:.40} has a trajectory: this vehicle "
                                            "drives straight from cell to cell",
                               [ref, ("edgeId", edge.edge_id), ("field", "trajectory")])

    @property
    def cruise_m_s(self) -> float:
        """The robot's top speed on a straight (its drive configuration)."""
        return self.host.config.drive.max_speed_m_s

    def _check_speeds(self, order: Order) -> None:
        """An edge may not ask for less than this robot's slowest steady speed (it would exceed it)."""
        slowest = MIN_SPEED_FACTOR * self.cruise_m_s
        for edge in order.edges:
            if edge.max_speed is not None and edge.max_speed < slowest - 1e-9:
                raise VdaError(ORDER_ERROR, f"edge {edge.edge_id!r:.40} has maxSpeed {edge.max_speed:g} "
                                            f"m/s; this vehicle drives no slower than {slowest:.3f} m/s "
                                            "(speedMin)",
                               [("orderId", order.order_id), ("edgeId", edge.edge_id), ("field", "maxSpeed")])

    # -- driving -------------------------------------------------------------------------------
    def _drive(self) -> None:
        """Drive the released base from the next cell boundary (extending or ending the plan under
        way there); a paused or stopped robot keeps it for later."""
        host = self.host
        if self.paused or host.state not in ("idle", "driving") or host.link_problem is not None:
            return  # a robot no e-stop could reach starts nothing
        if host.state == "driving" and not self.driving:
            return  # someone else's plan: orders are refused while one runs
        start = self._cell_at_last()
        ahead = [s.cell for s in self.stops if s.node.released]
        if self.driving:
            ahead = ahead[host.committed_in(ahead):]  # being driven to now
        if not ahead and not self.driving:
            return
        self.revision += 1
        plan = Plan(directions=tuple(cells_to_directions([start, *ahead])), plan_id=self.plan_id,
                    revision=self.revision, robot_id=host.robot_id, start=start, created_at=utc_now_iso())
        host._take(plan, 0)

    def speed_factor(self, cell: Cell) -> float:
        """The share of the robot's cruise speed allowed on the way into ``cell``: the ``maxSpeed``
        of the edge to the next node there (orders slower than ``MIN_SPEED_FACTOR`` are refused), else 1."""
        if not (self.stops and self.edges and self.stops[0].cell == cell):
            return 1.0
        limit = self.edges[0].max_speed
        if limit is None:
            return 1.0
        return max(MIN_SPEED_FACTOR, min(1.0, limit / self.cruise_m_s))

    def moved(self, cell: Cell) -> None:
        """A forward move of this order's plan ended on ``cell``: the next node is traversed."""
        if self.stops and self.stops[0].node.released and self.stops[0].cell == cell:
            node = self.stops.pop(0).node
            self.last_node_id, self.last_sequence_id = node.node_id, node.sequence_id
            if self.edges and self.edges[0].end_node_id == node.node_id:
                self.edges.pop(0)

    def resume(self) -> None:
        """Our ``resume`` acknowledged a stop or e-stop: drive on with the base (unless paused)."""
        self._paused_stop = False
        self._drive()

    def drive_on(self) -> None:
        """The command link is back: an idle robot drives the base it holds (a stopped one waits)."""
        self._drive()

    def operator_stopped(self) -> None:
        """Our ``stop``: a ``stopPause`` does not undo it (our ``resume`` does)."""
        self._paused_stop = False

    # -- instant actions -----------------------------------------------------------------------
    def on_instant_actions(self, payload: bytes, retained: bool) -> None:
        """Carry out the actions of an ``instantActions`` message, each reported in ``actionStates``."""
        try:
            if retained:
                raise VdaError(VALIDATION_ERROR, "retained instant actions are not carried out: they would "
                                                 "be again at every reconnect")
            message = InstantActions.from_json(payload)
            sender = message.header
            if (sender.manufacturer, sender.serial_number) != (self.manufacturer, self.serial):
                raise VdaError(VALIDATION_ERROR, f"instant actions are for {sender.manufacturer!r:.40}/"
                                                 f"{sender.serial_number!r:.40}, this vehicle is "
                                                 f"{self.manufacturer}/{self.serial}")
        except VdaError as exc:
            self._refuse(exc)
            return
        except PlanError as exc:
            self._refuse(VdaError(VALIDATION_ERROR, f"instantActions {exc}"))
            return
        for action in message.actions:
            self._instant(action)
        self._state_now = True

    def _action_state(self, action: Action, status: str, result: str | None = None) -> None:
        state: dict[str, Any] = {"actionId": action.action_id, "actionType": action.action_type,
                                 "actionStatus": status}
        if result:
            state["resultDescription"] = result[:200]
        self.action_states[action.action_id] = state
        self.action_states.move_to_end(action.action_id)
        while len(self.action_states) > MAX_ACTION_STATES:
            self.action_states.popitem(last=False)
        self._state_now = True

    def _instant(self, action: Action) -> None:
        kind, host = action.action_type, self.host
        log.info("VDA 5050 instant action %r (%r)", kind[:40], action.action_id[:40])
        if kind == "startPause":
            self.paused = True
            if self.driving:
                self._paused_stop = True
                host.stop_now("vda5050 startPause")
            self._action_state(action, "FINISHED")
        elif kind == "stopPause":
            self.paused = False
            if self._paused_stop and host.state == "stopped":
                host.state = "idle"
            self._paused_stop = False
            self._drive()
            self._action_state(action, "FINISHED")
        elif kind == "cancelOrder":
            self._cancel(action)
        elif kind == "stateRequest":
            self._action_state(action, "FINISHED")
            self.publish_state()
        elif kind == "factsheetRequest":
            self._action_state(action, "FINISHED")
            self.publish_factsheet()
        else:
            self._action_state(action, "FAILED", f"{kind!r:.40} is not an action of this vehicle")
            self.errors.append(error_entry("instantActionError", f"instant action {kind!r:.40} is not "
                                           "supported (see the factsheet)",
                                           [("actionId", action.action_id), ("actionType", kind)]))

    def _cancel(self, action: Action) -> None:
        host = self.host
        if not self.order_id or self.cancelled or not self.active:
            self._action_state(action, "FAILED", "no order to cancel")
            self.errors.append(error_entry(NO_ORDER_TO_CANCEL, "cancelOrder: the vehicle has no order to "
                                           "cancel", [("actionId", action.action_id)]))
            return
        # on its way to a node ahead: it stops there
        keep = host.committed_in([s.cell for s in self.stops]) if self.driving else 0
        self.stops, self.edges = self.stops[:keep], self.edges[:keep]
        self.cancelled = True
        self._cancelling = action.action_id
        self._action_state(action, "RUNNING")
        self._drive()  # the plan under way ends at the next boundary
        self._cancel_done()

    def _cancel_done(self) -> None:
        """``cancelOrder`` is FINISHED once the robot has stopped."""
        if self._cancelling is None or self.driving or self.host._pending is not None:
            return
        state = self.action_states.get(self._cancelling)
        self._cancelling = None
        self.stops, self.edges = [], []
        if state is not None:
            state["actionStatus"] = "FINISHED"
        self._state_now = True

    # -- reports -------------------------------------------------------------------------------
    def position(self) -> dict[str, Any]:
        """``agvPosition``: the pose estimate in the map's frame."""
        host = self.host
        pose = host.controller.pose
        x, y = self.frame.point_of(pose.x, pose.y, self.course.rows)
        theta = math.remainder(self.frame.origin[2] - pose.heading_rad, 2 * math.pi)
        initialized = host.fault_from_state is None and host.controller.lost is None
        return {"x": round(x, 4), "y": round(y, 4), "theta": round(theta, 4), "mapId": self.map_id,
                "positionInitialized": initialized}

    def _errors(self) -> list[dict[str, Any]]:
        host = self.host
        errors = list(self.errors)
        if host.state in ("fault", "lost") and host.fault:
            errors.append(error_entry("lost" if host.state == "lost" else "fault", host.fault, level="FATAL"))
        if host.link_problem:
            errors.append(error_entry("commandLinkDown", host.link_problem, level="FATAL"))
        return errors

    def state_fields(self) -> dict[str, Any]:
        """The state's content, less the header and the position (what a change is judged by)."""
        host = self.host
        node_states = []
        for s in self.stops:
            p = s.node.position
            entry: dict[str, Any] = {"nodeId": s.node.node_id, "sequenceId": s.node.sequence_id,
                                     "released": s.node.released}
            if p is not None:
                entry["nodePosition"] = {"x": p.x, "y": p.y, "mapId": p.map_id,
                                         **({"theta": p.theta} if p.theta is not None else {})}
            node_states.append(entry)
        edge_states = [{"edgeId": e.edge_id, "sequenceId": e.sequence_id, "released": e.released}
                       for e in self.edges]
        return {
            "orderId": self.order_id, "orderUpdateId": self.order_update_id,
            "lastNodeId": self.last_node_id, "lastNodeSequenceId": self.last_sequence_id,
            "nodeStates": node_states, "edgeStates": edge_states,
            "driving": host.state == "driving", "paused": self.paused,
            "actionStates": [dict(s) for s in self.action_states.values()],
            "batteryState": {"batteryCharge": 0.0, "charging": False},
            "operatingMode": "AUTOMATIC" if host.state not in ("fault", "lost") else "SERVICE",
            "errors": self._errors(),
            "information": [{"infoType": "batteryUnknown", "infoLevel": "INFO",
                             "infoDescription": "this robot has no battery sensor: batteryCharge is not "
                                                "measured"}],
            "safetyState": {"eStop": "REMOTE" if host.state == "estop" else "NONE", "fieldViolation": False},
        }

    def publish_state(self, fields: dict[str, Any] | None = None) -> None:
        """Send the state now."""
        fields = fields if fields is not None else self.state_fields()
        message = {**self.headers.next("state"), **fields, "agvPosition": self.position()}
        self.publish("state", json.dumps(message), 0, False)

    def publish_visualization(self) -> None:
        """Send the position."""
        message = {**self.headers.next("visualization"), "agvPosition": self.position()}
        self.publish("visualization", json.dumps(message), 0, False)

    def connection(self, state: str) -> str:
        """A ``connection`` message (``ONLINE``, ``OFFLINE`` or ``CONNECTIONBROKEN``)."""
        return json.dumps({**self.headers.next("connection"), "connectionState": state})

    def publish_factsheet(self) -> None:
        """Send the factsheet (retained: a master that comes later reads it too)."""
        self.publish("factsheet", json.dumps({**self.headers.next("factsheet"), **self.factsheet()}), 0, True)

    def on_connected(self) -> None:
        """The link is up: the factsheet and the state go out at once."""
        self.publish_factsheet()
        self._state_now = True

    def factsheet(self) -> dict[str, Any]:
        """What this robot is and can do, honestly (no load handling, no node or edge actions)."""
        host = self.host
        cell_m, speed = self.frame.cell_m, self.cruise_m_s
        interval = 1.0 / self.visualization_hz if self.visualization_hz else self.state_interval_s
        return {
            "typeSpecification": {
                "seriesName": "gridcourier",
                "seriesDescription": "gridcourier delivery robot: four-wheel skid-steer, drives from cell to "
                                     "cell of its course; carries what is put on it (no load handling)",
                "agvKinematic": "DIFF", "agvClass": "CARRIER", "maxLoadMass": 0.0,
                "localizationTypes": ["GRID"] if host.config.sensors.lines else [],
                "navigationTypes": ["VIRTUAL_LINE_GUIDED"],
            },
            "physicalParameters": {
                "speedMin": round(speed * MIN_SPEED_FACTOR, 3), "speedMax": round(speed, 3),
                "accelerationMax": round(speed / 0.5, 3), "decelerationMax": round(speed / 0.5, 3),
                "heightMax": round(cell_m, 3), "width": round(cell_m, 3), "length": round(cell_m, 3),
            },
            "protocolLimits": {
                "maxStringLens": {"msgLen": MAX_VDA_BYTES, "topicSerialLen": MAX_TOPIC_ELEMENT,
                                  "topicElemLen": MAX_TOPIC_ELEMENT, "idLen": MAX_ID_LEN,
                                  "idNumericalOnly": False},
                "maxArrayLens": {"order.nodes": MAX_ORDER_NODES, "order.edges": MAX_ORDER_NODES - 1,
                                 "node.actions": 0, "edge.actions": 0, "instantActions": MAX_INSTANT_ACTIONS,
                                 "state.nodeStates": MAX_ORDER_NODES, "state.edgeStates": MAX_ORDER_NODES - 1,
                                 "state.actionStates": MAX_ACTION_STATES, "state.errors": MAX_ERRORS + 2},
                "timing": {"minOrderInterval": 0.1, "minStateInterval": LOOK_S,
                           "defaultStateInterval": self.state_interval_s, "visualizationInterval": interval},
            },
            "protocolFeatures": {
                "optionalParameters": [
                    {"parameter": "order.nodes.nodePosition", "support": "SUPPORTED",
                     "description": "the node's cell on the course's map; without it, the nodeId must "
                                    "name a place of the course"},
                    {"parameter": "order.edges.maxSpeed", "support": "SUPPORTED",
                     "description": "kept on the edge; an edge slower than speedMin is refused"},
                    {"parameter": "order.nodes.nodePosition.allowedDeviationXY", "support": "SUPPORTED",
                     "description": f"a node must lie this close to a cell centre (default "
                                    f"{DEFAULT_DEVIATION_CELLS:g} of a cell)"},
                ],
                "agvActions": [{"actionType": kind, "actionDescription": text, "actionScopes": ["INSTANT"]}
                               for kind, text in INSTANT_ACTIONS.items()],
            },
            "agvGeometry": {},
            "loadSpecification": {},
        }

    async def _report(self) -> None:
        clock = self.host.clock
        last: dict[str, Any] | None = None
        beat = clock.now()
        next_t = beat
        shown = beat
        period = 1.0 / self.visualization_hz if self.visualization_hz else None
        while True:
            self._cancel_done()
            fields, now = self.state_fields(), clock.now()
            if self._state_now or fields != last or now - beat >= self.state_interval_s:
                self._state_now = False
                last, beat = fields, now
                self.publish_state(fields)
            if period is not None and now - shown >= period:
                shown = now
                self.publish_visualization()
            next_t += LOOK_S
            await clock.sleep_until(next_t)
