"""The fleet coordinator: a thin MQTT shell around :class:`~gridcourier.fleet.coordination.Coordination`.

::

    robots' retained state ---> join (a robot on the course, idle)   estop/fault/lost/offline ---> fail
    move_start / move_done ---> the schedule                          tasks topic ---> the task queue
                                   |
                  after each batch of messages: plan ahead, release, write the state file,
                  then publish: releases (gridcourier/<id>/release), task events, the fleet's state

The state file is written before anything it promises is sent, so a coordinator that crashes and
restarts never releases a cell twice; while it is down the robots hold at the ends of their
released segments, and they go on when it is back (it sends every outstanding release again).
A message that does not parse, or a robot that reports a move it was not released, is logged and
counted; a robot caught moving unreleased becomes an obstacle like a failed one.

With ``failover`` (``fleet serve --failover``), coordinators on several hosts share the fleet: one
holds a lease on the broker and serves, sending its state as a retained checkpoint before the
releases it covers; the others stand by and the first to find the lease free takes over from the
newest checkpoint (:mod:`gridcourier.coordinator.failover`).
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import logging
import ssl
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gridcourier.coordinator.failover import RENEW_SHARE, Failover, FailoverConfig, SteppedDown
from gridcourier.coordinator.vda import VdaFleet, VdaVehicle
from gridcourier.errors import FleetError, PlanError
from gridcourier.fileio import atomic_write_text
from gridcourier.fleet.coordination import Coordination
from gridcourier.fleet.instance import MAX_ROBOTS, Graph
from gridcourier.mqtt import (
    Backoff,
    MqttError,
    connection,
    failover_window,
    keep_connected,
    last_will,
    publish,
    subscribe,
)
from gridcourier.mqtt_url import BrokerAddress, Brokers
from gridcourier.protocol import (
    FleetTask,
    Release,
    RobotEvent,
    RobotState,
    check_robot_id,
    fleet_topic,
    parse_robot_message,
    topic,
    utc_now_iso,
)
from gridcourier.signing import sign
from gridcourier.untrusted import load_json_file

log = logging.getLogger(__name__)

#: Robot states after which a robot is an obstacle until it reports ``idle`` again.
STOPPED_FOR_GOOD = ("estop", "fault", "lost")

#: The most state-file bytes read back at a restart.
MAX_STATE_BYTES = 64_000_000

#: The longest a batch of messages is taken in before what it caused is planned, saved and sent.
MAX_BATCH_S = 0.02

#: The most task ids remembered as taken in: a standby that takes over plays again the tasks it
#: heard lately, and those the checkpoint it took up had taken in already are not new.
RECENT_TASKS = 4096

#: The fleet's events a saved state may hold as not surely sent (its batch's, see _save).
MAX_OUTBOX = 20_000
#: What those events may be.
OUTBOX_EVENTS = ("task_queued", "task_rejected", "task_done", "robot_out")


def _outbox_event(event: object) -> bool:
    """Whether ``event`` (from a saved state) is a fleet event as the coordinator sends them."""
    if not isinstance(event, dict) or len(event) > 8 or event.get("event") not in OUTBOX_EVENTS:
        return False
    for key, value in event.items():
        if not isinstance(key, str) or len(key) > 40:
            return False
        if value is not None and not (isinstance(value, str) and len(value) <= 300) and not (
                isinstance(value, int) and not isinstance(value, bool)):
            return False
    return True


@dataclass(frozen=True, kw_only=True)
class CoordinatorConfig:
    """How the coordinator runs."""

    name: str = "fleet"
    """Its topics are ``gridcourier-fleet/<name>/...``."""
    robot_prefix: str | None = None
    """Take part only robots whose id starts with this (all robots on the course when None)."""
    robots: frozenset[str] | None = None
    """Take part only these robots (with ``robot_prefix``, robots matching both)."""
    state_path: Path | None = None
    """The crash-safe state file; None keeps the state in memory only."""
    lookahead: int = 4
    """Plan steps planned ahead of the robots."""
    quarter_turn_steps: int = 1
    """Plan steps a quarter turn takes (a U-turn twice that)."""
    key: bytes | None = None
    """Sign releases with this key, as the robots that take only signed plans require."""
    seed: int = 0
    state_interval_s: float = 1.0
    """Publish the retained fleet state at most this often."""
    failover: FailoverConfig | None = None
    """Serve only while holding the fleet's lease, standing by otherwise (None: serve alone)."""

    def __post_init__(self) -> None:
        check_robot_id(self.name)
        if not 0 <= self.state_interval_s <= 3600:
            raise FleetError(f"state_interval_s must be 0 to 3600, got {self.state_interval_s}")


class Coordinator:
    """Joins robots, takes tasks, releases moves; one broker session at a time."""

    def __init__(self, graph: Graph, config: CoordinatorConfig, *,
                 clock: Callable[[], float] = time.perf_counter, vda: VdaFleet | None = None) -> None:
        """``vda``: VDA 5050 vehicles to drive beside our robots (:mod:`gridcourier.coordinator.vda`)."""
        self.graph = graph
        self.config = config
        self.clock = clock
        self.vda = vda
        self.epochs: dict[str, str] = {}
        self.recent_tasks: collections.OrderedDict[str, None] = collections.OrderedDict()
        """the ids of the last tasks taken in (see RECENT_TASKS)"""
        self.failover = (Failover(config.name, config.failover, config.key)
                         if config.failover is not None else None)
        self.role = "active" if self.failover is None else "standby"
        """``standby`` while another instance holds the lease (``progress`` is told of a change)"""
        self._events: list[dict[str, Any]] = []
        """the fleet's events of this batch, sent after its releases (a restored state's outbox first)"""
        self.core = self._load() or Coordination(graph, quarter_turn_steps=config.quarter_turn_steps,
                                                 lookahead=config.lookahead, seed=config.seed)
        self.handled = 0
        """robot and task messages taken in"""
        self.flushed = 0
        """of those, how many the last finished flush had taken in: everything they caused is
        published (a simulator's barrier waits for it)"""
        self.sent: dict[str, int] = {}
        """robot -> releases published to it"""
        self.events_sent = 0
        """fleet events published"""
        self.dropped = 0
        """messages refused as malformed or impossible"""
        self.release_ms: list[float] = []
        """per batch that released something: first message in to last release out"""
        self.progress = asyncio.Condition()
        self._batch_began: float | None = None
        self._dirty: set[str] = set()
        self._state_at = -1e9
        self._state_due = False
        self._flushing = asyncio.Lock()
        """one flush at a time: the message loop's, the stop timers' (their awaits would interleave)"""
        self._dwell_since: dict[tuple[int, int], float] = {}
        """(robot, move count) of a timed stop -> when the robot stood there"""
        self._vda_asks: list[tuple[str, str]] = []
        """stateRequests to send with the next flush (VDA 5050 vehicles just heard ONLINE)"""
        self._timers = asyncio.Event()
        """set after each flush: the stop timers look again"""
        self._saved_at = -1e9
        self._saved_handled = 0
        self._replaying = False
        """taking in what a standby heard, on top of the checkpoint it took over from"""

    # -- state file

    def _load(self) -> Coordination | None:
        path = self.config.state_path
        if path is None or not path.exists():
            return None
        data = load_json_file(path, "coordinator state", max_bytes=MAX_STATE_BYTES, max_depth=8,
                              error=FleetError)
        return self._restore(data, path.name)

    def _restore(self, data: object, source: str) -> Coordination:
        """Take up a saved state (the state file's, or a checkpoint's); FleetError names what is wrong."""
        if not isinstance(data, dict) or not isinstance(data.get("epochs"), dict):
            raise FleetError(f"{source}: not a coordinator state")
        core = Coordination.from_dict(data.get("core", {}), self.graph,
                                      quarter_turn_steps=self.config.quarter_turn_steps,
                                      seed=self.config.seed)
        epochs = {str(k): str(v) for k, v in data["epochs"].items()}
        if set(epochs) != set(core.names):
            raise FleetError(f"{source}: the epochs do not match the robots")
        kept = data.get("vda5050", {})
        recent = data.get("recent_tasks", [])
        outbox = data.get("outbox", [])
        if not isinstance(outbox, list) or len(outbox) > MAX_OUTBOX or not all(map(_outbox_event, outbox)):
            raise FleetError(f"{source}: outbox must be a list of at most {MAX_OUTBOX} fleet events")
        if not isinstance(kept, dict):
            raise FleetError(f"{source}: vda5050 must be an object")
        if (not isinstance(recent, list) or len(recent) > RECENT_TASKS
                or not all(isinstance(t, str) for t in recent)):
            raise FleetError(f"{source}: recent_tasks must be a list of at most {RECENT_TASKS} task ids")
        for name, vehicle in (self.vda.vehicles.items() if self.vda else ()):
            if name in kept:
                vehicle.restore(kept[name])
        self.epochs = epochs
        self.recent_tasks = collections.OrderedDict.fromkeys(recent)
        # the events its batch was about to send when it was saved: sent again (the consumers take
        # a repeat of an event as nothing new, and a lost task_done would leave a task open for them)
        self._events = [dict(event) for event in outbox] + self._events
        log.info("coordinator: took up %d robots and %d tasks from %s", len(core.names), core.open_tasks(),
                 source)
        return core

    def _state_dict(self, outbox: list[dict[str, Any]] | None = None) -> dict[str, Any]:
        state: dict[str, Any] = {"epochs": self.epochs, "core": self.core.to_dict(),
                                 "recent_tasks": list(self.recent_tasks), "outbox": outbox or []}
        if self.vda is not None:
            state["vda5050"] = {name: v.to_dict() for name, v in self.vda.vehicles.items()}
        return state

    async def _save(self, client: Any, outbox: list[dict[str, Any]]) -> None:
        """The state file, and with failover the checkpoint, acknowledged: before what it covers is
        sent. ``outbox``: the fleet's events to be sent once it is saved (and the releases are), kept
        in it: whoever takes it up sends them again, for they may not have gone out."""
        self._saved_at, self._saved_handled = self.clock(), self.handled
        if self.config.state_path is None and self.failover is None:
            return
        state = self._state_dict(outbox[-MAX_OUTBOX:])
        if self.config.state_path is not None:
            atomic_write_text(self.config.state_path, json.dumps(state, separators=(",", ":")))
        if self.failover is not None:
            self.failover.fence()  # the lease is still surely this instance's
            await publish(client, self.failover.checkpoint_topic, self.failover.checkpoint_of(state), qos=1,
                          retain=True)

    # -- messages in

    def handle(self, name: str, payload: bytes) -> None:
        """Take in one message on topic ``name``; a bad one is logged and counted, never raised."""
        if self._batch_began is None:
            self._batch_began = self.clock()
        self.handled += 1
        self._take_in(name, payload)

    def _take_in(self, name: str, payload: bytes) -> None:
        try:
            self._handle(name, payload)
        except (PlanError, FleetError) as exc:
            self.dropped += 1
            log.warning("coordinator: dropped a message on %r: %s", name[:100], exc)

    def _handle(self, name: str, payload: bytes) -> None:
        if name == fleet_topic(self.config.name, "tasks"):
            self._task(FleetTask.from_json(payload))
            return
        if self.vda is not None and (found := self.vda.message_of(name)) is not None:
            if payload:
                self._vda_message(*found, payload)
            return
        parts = name.split("/")
        if len(parts) != 3 or parts[0] != "gridcourier":
            return
        robot = check_robot_id(parts[1])
        if self.config.robot_prefix is not None and not robot.startswith(self.config.robot_prefix):
            return
        if self.config.robots is not None and robot not in self.config.robots:
            return
        if not payload:
            return  # a retained message cleared
        report = parse_robot_message(parts[2], payload)
        if isinstance(report, RobotState):
            self._state(robot, report)
        elif isinstance(report, RobotEvent):
            self._event(robot, report)
        elif report == "offline" and robot in self.core.index:
            self._fail(robot, "went offline")

    def _task(self, task: FleetTask) -> None:
        if self._replaying and task.id in self.recent_tasks:
            return  # the checkpoint had it
        try:
            start, goal = (self.graph.vertex(c, what) for c, what in ((task.start, "task start"),
                                                                     (task.goal, "task goal")))
            self.core.add_task(task.id, start, goal, task.waits)
        except FleetError as exc:  # the sender hears why, on the fleet's events
            self._events.append({"event": "task_rejected", "id": task.id, "reason": str(exc)[:300]})
            raise
        self.recent_tasks[task.id] = None
        if len(self.recent_tasks) > RECENT_TASKS:
            self.recent_tasks.popitem(last=False)
        self._events.append({"event": "task_queued", "id": task.id})

    def _state(self, robot: str, state: RobotState) -> None:
        known = robot in self.core.index
        failed = known and self.core.index[robot] in self.core.failed
        if state.state in STOPPED_FOR_GOOD:
            if known and not failed:
                self._fail(robot, f"reported {state.state}")
            return
        if known and not failed and state.fleet_epoch is not None and state.fleet_done is not None \
                and state.fleet_epoch == self.epochs.get(robot):
            # moves done while this coordinator was away (their events went to nobody)
            self._caught_up(robot, state.fleet_done, f"says it has done {state.fleet_done} moves")
            return
        if state.cell is None or (known and not failed):
            return
        if state.state != "idle":
            return  # joins (and rejoins) only from rest, its old release given up
        cell = self.graph.vertex(state.cell, f"{robot}'s cell")
        self.core.join(robot, cell, int(state.heading) if state.heading is not None else 0)
        self.epochs[robot] = uuid.uuid4().hex[:16]
        self._dirty.add(robot)
        log.info("coordinator: %s %s at %s", robot, "rejoined" if failed else "joined", state.cell)

    def _event(self, robot: str, event: RobotEvent) -> None:
        if robot not in self.core.index:
            return
        if event.event == "plan_rejected" and event.source == "fleet":
            # the robot will not drive what it was released (it restarted and lost its epoch, or
            # its own map disagrees): an obstacle until it reports itself idle, in a new epoch; a
            # refusal that names another epoch is of another time in the fleet (played again)
            if event.plan_id is not None and event.plan_id != self.epochs.get(robot):
                return
            if self.core.index[robot] not in self.core.failed:
                self._fail(robot, f"refused its release: {event.reason or 'no reason given'}")
            return
        if event.event == "command_accepted" and event.command == "confirm":
            # a person confirmed the robot at its task's stop: plan it on (a stale confirm, of
            # another epoch or another stop, changes nothing)
            if event.plan_id == self.epochs.get(robot) and event.move is not None:
                for task_id in self.core.confirmed(robot, event.move) or []:
                    self._events.append({"event": "task_done", "id": task_id, "robot": robot})
            return
        if event.event not in ("move_start", "move_done"):
            return
        if event.plan_id != self.epochs.get(robot) or event.move is None:
            return  # from another time in the fleet
        if self.core.index[robot] in self.core.failed:
            return
        try:
            if event.event == "move_start":
                if event.from_cell is None or event.to is None:
                    raise PlanError("move_start without from and to")
                self.core.started(robot, event.move, self.graph.vertex(event.from_cell, "from"),
                                  self.graph.vertex(event.to, "to"))
            else:
                if event.cell is None:
                    raise PlanError("move_done without cell")
                for task_id in self.core.finished(robot, event.move, self.graph.vertex(event.cell, "cell")):
                    self._events.append({"event": "task_done", "id": task_id, "robot": robot})
        except FleetError as exc:
            self._fail(robot, f"reported a move it was not released: {exc}")
            raise

    def _vda_message(self, vehicle: VdaVehicle, kind: str, payload: bytes) -> None:
        """A VDA 5050 vehicle's ``state`` or ``connection``: it joins, moves on, or is out."""
        assert self.vda is not None
        name, core = vehicle.name, self.core
        in_fleet = name in core.index and core.index[name] not in core.failed
        if kind == "connection":
            state = self.vda.connection(payload)
            if state != "ONLINE" and in_fleet:
                self._fail(name, f"its VDA 5050 connection is {state}")
            elif state == "ONLINE":  # its first state may have gone out before we listened
                self._vda_asks.append(self.vda.state_request(vehicle))
            return
        report = self.vda.state(payload)
        if not in_fleet:
            where = self.vda.joinable(report)
            if isinstance(where, str):
                log.debug("coordinator: %s does not join: %s", name, where)
                return
            cell, heading = where
            core.join(name, self.graph.vertex(cell, f"{name}'s cell"), heading)
            self.epochs[name] = uuid.uuid4().hex[:16]
            vehicle.order_id, vehicle.update_id, vehicle.base = f"fleet-{self.epochs[name]}", -1, 0
            vehicle.start, vehicle.last_message, vehicle.acknowledged = cell, None, False
            self._dirty.add(name)
            log.info("coordinator: VDA 5050 vehicle %s joined at %s", name, list(cell))
            return
        why = (self.vda.unfit(report) or self.vda.refusal(vehicle, report)
               or self.vda.lost_order(vehicle, report))
        if why is not None:
            self._fail(name, why)
            return
        done = self.vda.moves_done(vehicle, report)
        if done is None:
            return  # not yet on this coordinator's order
        self._caught_up(name, done, f"reported node {report.last_node_id!r:.40} (sequenceId "
                                    f"{report.last_sequence_id})")

    def _caught_up(self, name: str, done: int, what: str) -> None:
        """``name`` has done ``done`` moves of its epoch: those not heard of are done now (a robot
        that claims more than it was released is out)."""
        core = self.core
        robot, sched = core.index[name], core.schedule
        while sched.done[robot] < done:
            move = sched.next_move(robot)
            if move is None or sched.released[robot] <= sched.done[robot]:
                self._fail(name, f"{what}, past what it was released")
                return
            for task_id in core.finished(name, move.seq, move.dst):
                self._events.append({"event": "task_done", "id": task_id, "robot": name})

    def _vda_resends(self) -> list[tuple[str, str]]:
        """Each VDA 5050 vehicle's newest order again (at a new session): lost while this
        coordinator was away, it is taken now; a vehicle that had it ignores a repeat."""
        if self.vda is None:
            return []
        out = []
        for vehicle in self.vda.vehicles.values():
            robot = self.core.index.get(vehicle.name)
            if vehicle.last_message is not None and robot is not None and robot not in self.core.failed:
                out.append((self.vda.topic(vehicle), vehicle.last_message))
        return out

    def _vda_orders(self, dirty: list[str]) -> list[tuple[str, str]]:
        """The order updates that carry the new releases of the VDA 5050 vehicles among ``dirty``."""
        if self.vda is None:
            return []
        out = []
        for name in dirty:
            vehicle = self.vda.vehicles.get(name)
            if vehicle is None:
                continue
            view = self.core.robot_view(name)
            robot = self.core.index[name]
            payload = self.vda.order_of(vehicle, self.core.schedule.done[robot], view["released"],
                                        at=view["cell"])
            if payload is not None:
                out.append((self.vda.topic(vehicle), payload))
        return out

    def _fail(self, robot: str, why: str) -> None:
        log.warning("coordinator: %s %s; the others are planned around it", robot, why)
        self.core.fail(robot)
        self._events.append({"event": "robot_out", "robot": robot, "reason": why[:200]})

    # -- messages out

    def release_of(self, robot: str) -> Release:
        """Every released move ``robot`` has not reported done, as one message."""
        sched = self.core.schedule
        r = self.core.index[robot]
        k = sched.released[r] - sched.done[r]
        cells = tuple(self.graph.cells[m.dst] for m in list(sched.pending[r])[:k])
        release = Release(robot_id=robot, epoch=self.epochs[robot], first=sched.done[r], cells=cells,
                          wait=self.core.wait_of(robot), created_at=utc_now_iso())
        return sign(release, self.config.key) if self.config.key else release

    async def flush(self, client: Any) -> None:
        """Plan, release, save, then publish what changed."""
        async with self._flushing:
            await self._flush(client)
        self._timers.set()

    async def _flush(self, client: Any) -> None:
        core = self.core
        handled = self.handled
        for task_id in core.settled():
            self._events.append({"event": "task_done", "id": task_id})
        for release in core.advance():
            self._dirty.add(release.robot)
        for robot in core.names:  # a failed robot gets no more; what it had stays its own
            if core.index[robot] in core.failed:
                self._dirty.discard(robot)
        dirty, self._dirty = sorted(self._dirty), set()
        orders = self._vda_orders(dirty)  # before the save: what is sent is what the file says
        events, self._events = self._events, []
        asks, self._vda_asks = self._vda_asks, []
        # A batch that sends nothing is not saved: what it changed is the robots' progress (each
        # robot's retained state tells it again, see _state; a standby plays again what it heard)
        # and plans not yet released. Saving the whole state after every few events was a third of
        # the work at 200 robots. With failover, progress is checkpointed once a lease anyway.
        progress = (self.failover is not None and self.handled > self._saved_handled
                    and self.clock() - self._saved_at >= self.failover.config.lease_s)
        if dirty or orders or events or asks or progress:
            await self._save(client, events)
        vda = self.vda.vehicles if self.vda is not None else {}
        # side by side: each waits for its acknowledgement, and one robot's need not wait for another's
        releases = [(topic(robot, "release"), self.release_of(robot).to_json()) for robot in dirty
                    if robot not in vda] + orders + asks
        await asyncio.gather(*(publish(client, name, payload, qos=1) for name, payload in releases))
        for robot in dirty:
            self.sent[robot] = self.sent.get(robot, 0) + 1
        if dirty and self._batch_began is not None:
            self.release_ms.append(1000 * (self.clock() - self._batch_began))
        self._batch_began = None
        # the fleet's news after the releases, side by side too: each publish goes on the wire as
        # it is called, so they keep their order
        news = fleet_topic(self.config.name, "events")
        payloads = [json.dumps({"version": 1, **event}, separators=(",", ":")) for event in events]
        await asyncio.gather(*(publish(client, news, payload, qos=1) for payload in payloads))
        self.events_sent += len(events)
        if self.clock() - self._state_at >= self.config.state_interval_s:
            await self._publish_state(client)
        else:  # sent a moment ago: the state beat sends this batch's news once the interval is up
            self._state_due = True
        self.flushed = handled
        async with self.progress:
            self.progress.notify_all()

    async def _publish_state(self, client: Any) -> None:
        self._state_at, self._state_due = self.clock(), False
        await publish(client, fleet_topic(self.config.name, "state"), json.dumps(self.summary()),
                      qos=1, retain=True)

    def _lift_timed(self) -> tuple[bool, float | None]:
        """Lift the timed stops whose time is up (counted from when the robot stood there); whether
        one was, and the seconds to the next one's end (None: none is running)."""
        core, now = self.core, self.clock()
        lifted, due, live = False, None, set()
        for robot, dwell in list(core.planner.dwell.items()):
            if dwell.seconds is None or core.schedule.done[robot] != dwell.point or robot in core.failed:
                continue  # a person's confirm, or not there yet
            key = (robot, dwell.point)
            live.add(key)
            left = self._dwell_since.setdefault(key, now) + dwell.seconds - now
            if left > 0:
                due = left if due is None else min(due, left)
                continue
            name = core.names[robot]
            for task_id in core.confirmed(name, dwell.point) or []:
                self._events.append({"event": "task_done", "id": task_id, "robot": name})
            lifted = True
        self._dwell_since = {k: v for k, v in self._dwell_since.items() if k in live}
        return lifted, due

    async def _stop_timers(self, client: Any) -> None:
        """Robots at timed stops go on when their time is up."""
        while True:
            self._timers.clear()
            lifted, due = self._lift_timed()
            if lifted:
                await self.flush(client)
                continue
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._timers.wait(), due)

    async def _state_beat(self, client: Any) -> None:
        """Send the state held back by the interval, once it is up (no batch may come for long)."""
        while True:
            await asyncio.sleep(max(self.config.state_interval_s, 0.05))
            if self._state_due:
                await self._publish_state(client)

    def summary(self) -> dict[str, Any]:
        """What the fleet state topic carries: every robot, the task queue."""
        core = self.core
        return {"version": 1, "name": self.config.name, "ts": utc_now_iso(), "tasks_open": core.open_tasks(),
                "tasks_waiting": len(core.planner.waiting), "tasks_done": core.done_count,
                "robots": {name: _cells(core.robot_view(name)) for name in core.names}}

    # -- the session

    async def session(self, address: BrokerAddress | Brokers, tls: ssl.SSLContext | None = None,
                      ready: Callable[[], None] | None = None) -> None:
        """One broker session: subscribe (with failover, stand by until this instance holds the
        lease), send every outstanding release again, serve."""
        failover = self.failover
        will = last_will(failover.lease_topic, failover.will()) if failover is not None else None
        async with connection(address, tls, logger=log, keepalive=10, will=will) as client:
            # a batch's releases go out side by side: one per robot in flight is expected, not news
            client.pending_calls_threshold = MAX_ROBOTS
            inbox = _Inbox(client) if failover is not None else None
            try:
                await self._serve(client, inbox, ready)
            finally:
                if inbox is not None:
                    await inbox.close()

    async def _serve(self, client: Any, inbox: _Inbox | None, ready: Callable[[], None] | None) -> None:
        failover = self.failover
        if failover is not None:
            failover.stand_by()
            await subscribe(client, failover.lease_topic, qos=1)
            await subscribe(client, failover.checkpoint_topic, qos=1)
        for name in ("state", "event", "availability"):
            await subscribe(client, f"gridcourier/+/{name}", qos=1)
        await subscribe(client, fleet_topic(self.config.name, "tasks"), qos=1)
        for name in self.vda.subscriptions() if self.vda is not None else ():
            await subscribe(client, name, qos=1)
        if failover is not None and inbox is not None:
            await self._set_role("standby")
            await self._stand_by(client, inbox)
            await client.unsubscribe(failover.checkpoint_topic)  # its own, from now on
        for order_topic, order in self._vda_resends():
            await publish(client, order_topic, order, qos=1)
        if self.vda is not None:  # their states are not retained: ask for them
            self._vda_asks += [self.vda.state_request(v) for v in self.vda.vehicles.values()]
        self._dirty.update(n for n in self.core.names if self.core.index[n] not in self.core.failed)
        self.role = "active"
        await self.flush(client)
        if ready is not None:
            ready()
        background = [asyncio.create_task(self._state_beat(client)),
                      asyncio.create_task(self._stop_timers(client))]
        if failover is not None and inbox is not None:
            background.append(asyncio.create_task(self._renew(client)))
            for task in background:  # a step down (or a lost broker) in any of them ends the session
                task.add_done_callback(inbox.fail_with)
        try:
            if inbox is None:
                async for message in client.messages:
                    await self._serve_one(client, message, len(client.messages))
            else:
                while True:
                    message = await inbox.get()
                    if message is not None:
                        await self._serve_one(client, message, len(inbox))
        finally:
            for task in background:
                task.cancel()
            await asyncio.gather(*background, return_exceptions=True)

    async def _serve_one(self, client: Any, message: Any, waiting: int) -> None:
        """Take in one message; at the end of a batch, flush."""
        name = str(message.topic)
        payload = message.payload if isinstance(message.payload, bytes) else b""
        if self.failover is None or not self.failover.take(name, payload):
            self.handle(name, payload)
        # a batch ends when nothing more is waiting (a lease's message may be the last), or when it
        # has taken its time (under a steady stream the queue never empties, and nothing would be sent)
        began = self._batch_began
        if began is not None and (waiting == 0 or self.clock() - began >= MAX_BATCH_S):
            await self.flush(client)

    async def _set_role(self, role: str) -> None:
        self.role = role
        async with self.progress:
            self.progress.notify_all()

    async def _stand_by(self, client: Any, inbox: _Inbox) -> None:
        """Keep what is heard until the lease is free, claim it; once the claim stands, take up the
        newest checkpoint and play on it what was heard since."""
        failover = self.failover
        assert failover is not None
        while True:
            wait = failover.free_in()
            if wait > 0:
                self._keep(await inbox.get(wait))
                continue
            sent = failover.clock()
            await publish(client, failover.lease_topic, failover.claim(), qos=1, retain=True)
            until = failover.clock() + failover.settle_s
            while (left := until - failover.clock()) > 0:
                self._keep(await inbox.get(left))
            if failover.won():
                failover.renewed(sent)
                break
            log.info("failover: %s lost the claim to %s", failover.me,
                     failover.holder.holder if failover.holder is not None else "nobody heard")
        self._take_over()

    def _keep(self, message: Any) -> None:
        """A standby's message: the lease's and the checkpoints', else one to play again at a takeover."""
        if message is None:
            return
        failover = self.failover
        assert failover is not None
        name = str(message.topic)
        payload = message.payload if isinstance(message.payload, bytes) else b""
        if failover.take(name, payload):
            return
        self.handled += 1
        parts = name.split("/")
        failover.keep(name, payload, latest=len(parts) == 3 and parts[0] == "gridcourier"
                      and parts[2] in ("state", "availability"))

    def _take_over(self) -> None:
        """This instance holds the lease now: the newest checkpoint, then what was heard since."""
        failover = self.failover
        assert failover is not None
        checkpoint = failover.checkpoint
        if checkpoint is not None:
            try:
                self.core = self._restore(dict(checkpoint.state), f"the checkpoint of {checkpoint.holder} "
                                          f"(term {checkpoint.term}, number {checkpoint.seq})")
                self._dwell_since = {}
            except FleetError as exc:  # retained: raised, it would stop every instance that took over
                log.warning("failover: refused a checkpoint, serving from what this instance has: %s", exc)
        replay = failover.replay()
        self._replaying = True
        try:
            for name, payload in replay:
                self._take_in(name, payload)
        finally:
            self._replaying = False
        log.info("failover: %s serves in term %d (%d messages played again)", failover.me, failover.term,
                 len(replay))

    async def _renew(self, client: Any) -> None:
        """The holder renews its lease (a renewal not acknowledged in time fences it, see flush)."""
        failover = self.failover
        assert failover is not None
        while True:
            await asyncio.sleep(RENEW_SHARE * failover.config.lease_s)
            failover.fence()  # frozen a while (its host): another may hold the lease by now
            sent = failover.clock()
            try:
                await publish(client, failover.lease_topic, failover.lease().to_json(), qos=1, retain=True)
            except MqttError as exc:
                log.warning("failover: renewing the lease failed: %s", exc)
                continue
            failover.renewed(sent)

    async def run(self, address: BrokerAddress | Brokers, tls: ssl.SSLContext | None = None,
                  ready: Callable[[], None] | None = None) -> None:
        """Serve through broker restarts (and, with failover, through other instances' turns),
        until cancelled."""

        def lost(exc: Exception, wait_s: float) -> None:
            if isinstance(exc, SteppedDown):
                log.warning("coordinator: stepped down (%s); standing by again in %.1f s", exc, wait_s)
            else:
                log.warning("coordinator: broker %s lost (%s); again in %.1f s", address, exc, wait_s)

        await keep_connected(lambda: self.session(address, tls, ready), backoff=Backoff(), on_lost=lost,
                             failover_s=failover_window(address))


class _Inbox:
    """A session's messages through a queue that a timeout may wait on: aiomqtt's own iterator
    loses the message that a cancel lands on as it arrives."""

    def __init__(self, client: Any) -> None:
        self._client = client
        self._queue: asyncio.Queue[Any] = asyncio.Queue()
        self._reader = asyncio.create_task(self._read())

    async def _read(self) -> None:
        try:
            async for message in self._client.messages:
                self._queue.put_nowait(message)
        except MqttError as exc:
            self._queue.put_nowait(exc)

    def __len__(self) -> int:
        return self._queue.qsize() + len(self._client.messages)

    def fail_with(self, task: asyncio.Task[Any]) -> None:
        """A task of the session ended: its error (an MqttError) ends the session too."""
        if not task.cancelled() and isinstance(task.exception(), MqttError):
            self._queue.put_nowait(task.exception())

    async def get(self, timeout: float | None = None) -> Any:
        """The next message; None after ``timeout`` seconds; the session's MqttError once it is lost."""
        try:
            item = await asyncio.wait_for(self._queue.get(), timeout)
        except TimeoutError:
            return None
        if isinstance(item, MqttError):
            self._queue.put_nowait(item)  # lost for good: every later call says so too
            raise item
        return item

    async def close(self) -> None:
        self._reader.cancel()
        await asyncio.gather(self._reader, return_exceptions=True)


#: The most horizon cells a robot shows in the fleet state (the console draws a few steps ahead).
STATE_HORIZON = 32


def _cells(view: dict[str, Any]) -> dict[str, Any]:
    """A robot's view as the fleet state carries it (:class:`gridcourier.protocol.FleetState`)."""
    return dict(view, cell=list(view["cell"]), released=[list(c) for c in view["released"]],
                horizon=[list(c) for c in view["horizon"][:STATE_HORIZON]])



