"""Coordinators that fail over to one another: the lease, the checkpoint, the takeover, a kill -9."""

from __future__ import annotations

import asyncio
import json
import sys
from pathlib import Path
from typing import Any

import pytest

from gridcourier.coordinator.failover import FENCE_SHARE, Failover, FailoverConfig, SteppedDown
from gridcourier.coordinator.service import Coordinator, CoordinatorConfig
from gridcourier.errors import FleetError
from gridcourier.fleet.instance import parse_text_map
from gridcourier.protocol import (
    Checkpoint,
    FleetTask,
    Lease,
    RobotEvent,
    RobotState,
    fleet_topic,
    utc_now_iso,
)
from gridcourier.signing import sign

ROOT = Path(__file__).resolve().parents[1]
LEASE = fleet_topic("fleet", "lease")
CHECKPOINT = fleet_topic("fleet", "checkpoint")
KEY = b"k" * 32


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def failover(name: str, clock: Clock, key: bytes | None = None, lease_s: float = 3.0) -> Failover:
    return Failover("fleet", FailoverConfig(instance=name, lease_s=lease_s), key, clock=clock)


def lease(holder: str, term: int, state: str = "active", key: bytes | None = None) -> bytes:
    message = Lease(holder=holder, term=term, state=state, created_at=utc_now_iso())
    return (sign(message, key) if key else message).to_json().encode()


def test_a_lease_is_free_when_its_holder_is_lost_or_silent_and_the_greater_claim_wins() -> None:
    clock = Clock()
    b = failover("b", clock)
    assert b.free_in() == 3.0  # nobody heard yet: a whole lease first, for a holder to show
    b.take(LEASE, lease("a", 4))
    clock.now += 2.9
    assert b.free_in() == pytest.approx(0.1)
    b.take(LEASE, lease("a", 4))  # renewed
    clock.now += 2.0
    assert b.free_in() == pytest.approx(1.0)
    b.take(LEASE, lease("c", 4, "lost"))  # a standby's last will is no news
    b.take(LEASE, lease("a", 3))  # nor is an older term's holder come back
    assert b.holder is not None and b.holder.holder == "a" and b.free_in() > 0
    b.take(LEASE, lease("a", 0, "lost"))  # the holder's own last will: free at once
    assert b.free_in() == 0
    claim = Lease.from_json(b.claim())
    assert claim.holder == "b" and claim.term == 5  # past every term heard
    b.take(LEASE, lease("b", 5))  # its own claim, back from the broker
    b.take(LEASE, lease("a", 5))  # a claim of the same term: the greater name wins, b's
    assert b.won() and b.active and b.term == 5
    # another instance claiming the same term with a greater name would have won instead
    c = failover("c", clock)
    c.take(LEASE, lease("a", 0, "lost"))
    clock.now += 3.0
    assert c.free_in() == 0
    c.claim()
    c.take(LEASE, lease("c", 1))
    c.take(LEASE, lease("d", 1))
    assert not c.won() and not c.active


def test_the_holder_stops_before_releasing_once_its_renewals_go_unanswered_or_another_holds() -> None:
    clock = Clock()
    a = failover("a", clock)
    clock.now += 3.0
    a.claim()
    a.take(LEASE, lease("a", 1))
    assert a.won()
    a.renewed(clock.now)
    a.fence()
    clock.now += FENCE_SHARE * 3.0 - 0.01
    a.fence()  # still surely its own: a standby waits a whole lease from the last renewal it heard
    clock.now += 0.02
    with pytest.raises(SteppedDown):
        a.fence()
    a.renewed(clock.now)
    a.take(LEASE, lease("z", 0))  # a lesser claim changes nothing
    a.take(CHECKPOINT, Checkpoint(holder="z", term=1, seq=9, state={}).to_json().encode())
    with pytest.raises(SteppedDown):
        a.take(LEASE, lease("b", 2))


def test_leases_and_checkpoints_from_the_wire_are_bounded_and_with_a_key_signed() -> None:
    clock = Clock()
    b = failover("b", clock, key=KEY)
    hostile = [b"", b"{", b"[]", b'{"kind": "lease", "holder": "a", "term": -1}',
               b'{"kind": "lease", "holder": "a b", "term": 1}', b'{"kind": "lease", "holder": "a", "x": 1}',
               b'{"kind": "release", "holder": "a"}', b'{"kind": "lease", "holder": "a", "state": "asleep"}',
               b'{"kind": "lease", "holder": "a", "term": 1e400}', b"\xff\xfe", b"[" * 100_000,
               lease("a", 1),  # unsigned
               lease("a", 1, key=b"x" * 32)]  # signed with another key
    for payload in hostile:
        assert b.take(LEASE, payload)
    assert b.holder is None and b.max_term == 0 and b.refused == len(hostile) - 1  # the empty one clears
    tampered = json.loads(lease("a", 1, key=KEY))
    tampered["term"] = 9
    b.take(LEASE, json.dumps(tampered).encode())
    assert b.holder is None and b.refused == len(hostile)
    b.take(LEASE, lease("a", 1, key=KEY))
    assert b.holder is not None and b.holder.rank == (1, "a")
    checkpoint = Checkpoint(holder="a", term=1, seq=3, state={"epochs": {}}, created_at=utc_now_iso())
    for payload in (checkpoint.to_json().encode(), b'{"kind": "checkpoint"}', b'{"kind": "checkpoint", '
                    b'"holder": "a", "term": 1, "seq": 1, "state": []}', b"{" * 20 + b"}" * 20):
        b.take(CHECKPOINT, payload)
    assert b.checkpoint is None
    b.take(CHECKPOINT, sign(checkpoint, KEY).to_json().encode())
    assert b.checkpoint is not None and b.checkpoint.rank == (1, 3)
    older = Checkpoint(holder="a", term=1, seq=2, state={"epochs": {}}, created_at=utc_now_iso())
    b.take(CHECKPOINT, sign(older, KEY).to_json().encode())  # late: the newest is kept
    assert b.checkpoint.rank == (1, 3)


GRAPH = """
........
........
........
"""


def _state(robot: str, cell: tuple[int, int], **fields: Any) -> tuple[str, bytes]:
    message = RobotState(robot_id=robot, state="idle", cell=cell, heading=2, **fields)
    return f"gridcourier/{robot}/state", message.to_json().encode()


Heard = list[tuple[str, Any]]
"""what the broker carried, in order: ("message", (topic, payload)) or ("checkpoint", state)"""


def _drive(coordinator: Coordinator, rounds: int, heard: Heard) -> None:
    """As the holder's flushes do: release (its state checkpointed first), then let every robot
    drive one released move a round, and take in its events."""
    core = coordinator.core
    for _ in range(rounds):
        core.settled()
        core.advance()
        heard.append(("checkpoint", json.loads(json.dumps(coordinator._state_dict()))))
        for name in core.names:
            robot = core.index[name]
            move = core.schedule.next_move(robot)
            if move is None or core.schedule.released[robot] <= core.schedule.done[robot]:
                continue
            src = core.robot_view(name)["cell"]
            dst = coordinator.graph.cells[move.dst]
            epoch = coordinator.epochs[name]
            for event in (RobotEvent(event="move_start", robot_id=name, move=move.seq, plan_id=epoch,
                                     from_cell=src, to=dst, ts=utc_now_iso()),
                          RobotEvent(event="move_done", robot_id=name, move=move.seq, plan_id=epoch, cell=dst,
                                     ts=utc_now_iso())):
                message = (f"gridcourier/{name}/event", event.to_json().encode())
                coordinator.handle(*message)
                heard.append(("message", message))


def test_a_standby_plays_on_the_checkpoint_what_it_heard_since_and_nothing_twice() -> None:
    """The holder takes in joins, tasks and moves, checkpointing before each release; the standby
    heard all of it, a few messages from just before the last checkpoint only after it (as the
    broker's order may give them), and none of what came after the holder died; taking over, it
    is where the holder was: the same robots, moves and tasks, none of them twice."""
    graph = parse_text_map(GRAPH)
    clock = Clock()
    holder = Coordinator(graph, CoordinatorConfig(failover=FailoverConfig(instance="a")))
    standby = Coordinator(graph, CoordinatorConfig(failover=FailoverConfig(instance="b")))
    assert standby.failover is not None
    standby.failover.clock = clock
    heard: Heard = []

    def take(message: tuple[str, bytes]) -> None:
        holder.handle(*message)
        heard.append(("message", message))

    for message in (_state("r1", (0, 0)), _state("r2", (2, 7)), _state("r3", (1, 3))):
        take(message)
    tasks = [(fleet_topic("fleet", "tasks"), FleetTask(id=f"t{k}", start=start, goal=goal).to_json().encode())
             for k, (start, goal) in enumerate([((0, 1), (2, 6)), ((2, 5), (0, 2)), ((1, 0), (1, 7))])]
    take(tasks[0])
    take(tasks[1])
    _drive(holder, 5, heard)
    take(tasks[2])
    _drive(holder, 9, heard)
    take(_state("r3", holder.core.robot_view("r3")["cell"], fleet_epoch=holder.epochs["r3"],
                fleet_done=holder.core.schedule.done[holder.core.index["r3"]]))
    assert holder.core.done_count >= 1 and sum(holder.core.schedule.done.values()) >= 10
    last = max(k for k, (kind, _) in enumerate(heard) if kind == "checkpoint")
    assert any(kind == "message" and item[0].endswith("/event") for kind, item in heard[last + 1:])  # moves
    # done since the last checkpoint
    order = [*heard[:last - 3], heard[last], *heard[last - 3:last], *heard[last + 1:]]
    seq = 0
    for kind, item in order:
        if kind == "checkpoint":
            seq += 1
            checkpoint = Checkpoint(holder="a", term=1, seq=seq, state=item, created_at=utc_now_iso())
            standby.failover.take(CHECKPOINT, checkpoint.to_json().encode())
        else:
            name, payload = item
            standby.failover.keep(name, payload, latest=name.endswith("/state"))
        clock.now += 0.01
    standby._take_over()
    mine, theirs = holder.core, standby.core
    assert standby.dropped == 0 and standby.epochs == holder.epochs
    assert theirs.names == mine.names and set(theirs.tasks) == set(mine.tasks)
    assert theirs.done_count == mine.done_count and not theirs.failed
    assert theirs.schedule.done == mine.schedule.done and theirs.schedule.released == mine.schedule.released
    assert not [e for e in standby._events if e["event"] in ("task_rejected", "robot_out")]


def test_the_events_a_checkpoint_was_to_be_followed_by_are_sent_by_whoever_takes_it_up() -> None:
    """The holder checkpoints a batch in which a task was done, and dies before it sends the
    batch's events: the standby, taking the checkpoint up, sends them (a task_done lost there left
    the task open for whoever waited for it, and a sim stalled at 299 of 300 tasks)."""
    graph = parse_text_map(GRAPH)
    holder = Coordinator(graph, CoordinatorConfig(failover=FailoverConfig(instance="a")))
    standby = Coordinator(graph, CoordinatorConfig(failover=FailoverConfig(instance="b")))
    assert standby.failover is not None
    holder.handle(*_state("r1", (0, 0)))
    task = FleetTask(id="t0", start=(0, 1), goal=(0, 3))
    holder.handle(fleet_topic("fleet", "tasks"), task.to_json().encode())
    _drive(holder, 8, [])
    done = [e for e in holder._events if e["event"] == "task_done"]
    assert holder.core.done_count == 1 and done == [{"event": "task_done", "id": "t0", "robot": "r1"}]
    state = json.loads(json.dumps(holder._state_dict(holder._events)))  # as _flush saves a batch
    checkpoint = Checkpoint(holder="a", term=1, seq=1, state=state, created_at=utc_now_iso())
    standby.failover.take(CHECKPOINT, checkpoint.to_json().encode())
    standby._take_over()
    assert standby.core.done_count == 1
    assert [e for e in standby._events if e["event"] == "task_done"] == done
    for outbox in ("x", [{"event": "launch_missiles"}], [{"event": "task_done", "id": "t" * 301}],
                   [{"event": "task_done", "id": ["t0"]}], [{"event": "robot_out"}] * 20_001):
        with pytest.raises(FleetError, match="outbox must be a list"):
            standby._restore({**state, "outbox": outbox}, "a state")


def test_a_checkpoint_whose_state_is_not_a_coordinators_is_refused_at_the_takeover() -> None:
    """A well-formed checkpoint (unsigned: no key) holding a state no coordinator wrote: the
    instance taking over refuses it in a log line and serves from what it has, never raising."""
    graph = parse_text_map(GRAPH)
    standby = Coordinator(graph, CoordinatorConfig(failover=FailoverConfig(instance="b")))
    assert standby.failover is not None
    standby.failover.keep(*_state("r1", (0, 0)), latest=True)
    for state in ({"epochs": "x"}, {"epochs": {"r9": "e"}, "core": {}}, {"epochs": {}, "outbox": "x"}):
        checkpoint = Checkpoint(holder="a", term=1, seq=1, state=state, created_at=utc_now_iso())
        standby.failover.checkpoint = None
        standby.failover.take(CHECKPOINT, checkpoint.to_json().encode())
        assert standby.failover.checkpoint is not None
        standby._take_over()
    assert standby.core.names == ["r1"]  # joined from the state it heard


def test_a_refusal_of_another_epoch_is_late_news_and_takes_no_robot_out() -> None:
    graph = parse_text_map(GRAPH)
    coordinator = Coordinator(graph, CoordinatorConfig())
    coordinator.handle(*_state("r1", (0, 0)))
    epoch = coordinator.epochs["r1"]

    def refused(plan_id: str | None) -> None:
        event = RobotEvent(event="plan_rejected", robot_id="r1", source="fleet", plan_id=plan_id,
                           reason="no", ts=utc_now_iso())
        coordinator.handle("gridcourier/r1/event", event.to_json().encode())

    refused("an-old-epoch")
    assert not coordinator.core.out("r1")
    refused(epoch)
    assert coordinator.core.out("r1")
    coordinator.handle(*_state("r1", (0, 0)))  # back, in a new epoch
    refused(epoch)  # the refusal, delivered again
    assert not coordinator.core.out("r1") and coordinator.epochs["r1"] != epoch
    refused(None)  # a robot that names no epoch: as before
    assert coordinator.core.out("r1")


@pytest.mark.parametrize("args", [["--instance", "a"], ["--failover", "--lease", "0"],
                                  ["--failover", "--instance", "a/b"]])
def test_fleet_serve_refuses_a_bad_failover_in_one_line(args: list[str],
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    from gridcourier.launch.main import main

    assert main(["fleet", "serve", "--mqtt", "mqtt://127.0.0.1:1", "--course", str(ROOT / "bench" / "mapf" /
                                                                                  "random-32-32-10.map"),
                 *args]) == 2
    errors = [line for line in capsys.readouterr().err.splitlines() if line]
    assert len(errors) == 1 and errors[0].startswith("gridcourier"), errors


def test_the_serving_coordinator_frozen_then_killed_mid_run_is_taken_over_and_every_task_done(
        tmp_path: Path) -> None:
    """In a ``fleet sim`` of 10 robots the serving coordinator's process is frozen (SIGSTOP: no last
    will), then the next one is killed (SIGKILL): each time a standby serves within 5 s, the frozen
    one woken stands down, nothing is released twice, nothing collides, every task is done."""
    from mosquitto import mosquitto

    sys.path.insert(0, str(ROOT / "bench"))
    from bench_coordinator_failover import failover_run

    with mosquitto(tmp_path) as port:
        url = f"mqtt://127.0.0.1:{port}"
        result = asyncio.run(failover_run([url], url, ROOT / "bench" / "mapf" / "warehouse-10-20-10-2-1.map",
                                          10, 40, 3, lease_s=1.0, kill_every=600, kills=2, freeze=True))
    assert result["kills"] == 2 and all(t < 5.0 for t in result["takeover_s"]), result
    assert result["frozen_stood_down_s"] is not None, result
    assert result["tasks_done"] == 40 and result["collisions"] == 0 and result["deadlocks"] == 0, result
    assert result["release_conflicts"] == 0 and result["refused"] == 0 and result["dropped"] == 0, result


def test_failover_config_is_checked() -> None:
    with pytest.raises(FleetError):
        FailoverConfig(instance="a", lease_s=float("nan"))
    with pytest.raises(FleetError):
        FailoverConfig(instance="")
