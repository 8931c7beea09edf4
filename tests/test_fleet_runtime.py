"""The coordinator with real runtimes: simulated robots (the simulator backend) on mosquitto.

Four robots cross one corridor; one of them is held at a stop of its task until a person
confirms it (the others go on meanwhile), another is stopped and resumed on the way. An
observer of its own on the broker rebuilds every robot's occupancy from the move events and the
retained states alone.
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import pytest
from mosquitto import mosquitto
from robots import make_linked, running
from waiting import until

from gridcourier.coordinator.service import Coordinator, CoordinatorConfig
from gridcourier.fleet.instance import parse_text_map
from gridcourier.fleet.kinematic import Occupancy
from gridcourier.grid import Course, Direction
from gridcourier.jobs import Job, Stop
from gridcourier.mqtt import connection, publish, subscribe
from gridcourier.mqtt_url import BrokerAddress
from gridcourier.protocol import (
    Command,
    FleetTask,
    Plan,
    Release,
    RobotEvent,
    RobotState,
    fleet_topic,
    parse_robot_message,
    topic,
    utc_now_iso,
)
from gridcourier.runtime.jobs.refusals import job_key

MAP = ["...#...",
       "...#...",
       ".......",  # the one way across: (2, 3)
       "...#...",
       "...#..."]

ROUTES = {"fr-1": ((0, 1), (4, 5)), "fr-2": ((4, 5), (0, 1)), "fr-3": ((1, 0), (3, 6)),
          "fr-4": ((3, 6), (1, 0))}


def floor() -> tuple[Any, Course]:
    """MAP as the coordinator's graph and as the robots' course."""
    walls = frozenset((r, c) for r, row in enumerate(MAP) for c, ch in enumerate(row) if ch == "#")
    return parse_text_map("\n".join(MAP)), Course(rows=len(MAP), cols=len(MAP[0]), source=(0, 0),
                                                   destination=(4, 6), obstacles=walls)


class Observer:
    """Occupancy from what the robots say on the broker, nothing from the coordinator."""

    def __init__(self, graph: Any) -> None:
        self.graph = graph
        self.occupancy = Occupancy()
        self.done: set[str] = set()
        self.moves = 0

    def take(self, name: str, payload: bytes) -> None:
        parts = name.split("/")
        if parts[0] != "gridcourier":
            event = json.loads(payload)
            if event.get("event") == "task_done":
                self.done.add(event["id"])
            return
        if parts[1] not in ROUTES or parts[2] not in ("state", "event") or not payload:
            return
        report = parse_robot_message(parts[2], payload)
        index = self.graph.index
        if isinstance(report, RobotState) and report.cell is not None and parts[1] not in self.occupancy.at:
            self.occupancy.place(parts[1], index[report.cell])
        elif isinstance(report, RobotEvent) and report.event == "move_start":
            assert report.from_cell is not None and report.to is not None and report.ts is not None
            assert len(report.ts) == len("2026-12-17T10:00:00.123456Z")  # microseconds
            self.occupancy.start(parts[1], index[report.from_cell], index[report.to])
        elif isinstance(report, RobotEvent) and report.event == "move_done" and report.cell is not None:
            self.moves += 1
            self.occupancy.done(parts[1], index[report.cell])


async def stop_all(tasks: list[asyncio.Task[None]]) -> None:
    """Cancel ``tasks`` and wait for them to end."""
    for task in tasks:
        task.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)


async def watch(address: BrokerAddress, observer: Observer) -> None:
    """Feed ``observer`` every robot's state and events and the fleet's events, until cancelled."""
    async with connection(address, keepalive=10) as client:
        for which in ("state", "event"):
            await subscribe(client, f"gridcourier/+/{which}", qos=1)
        await subscribe(client, fleet_topic("fleet", "events"), qos=1)
        async for message in client.messages:
            payload = message.payload if isinstance(message.payload, bytes) else b""
            observer.take(str(message.topic), payload)


@pytest.mark.timeout(180)
async def test_four_runtimes_cross_one_corridor_one_held_at_a_confirm_stop_none_ever_shares_a_cell(
        tmp_path: Path) -> None:
    graph, course = floor()
    with mosquitto(tmp_path) as port:
        url = f"mqtt://127.0.0.1:{port}"
        address = BrokerAddress.parse(url)
        robots = [make_linked(name, url, start_cell=start, course=course, seed=k)
                  for k, (name, (start, _)) in enumerate(ROUTES.items())]
        coordinator = Coordinator(graph, CoordinatorConfig(robots=frozenset(ROUTES),
                                                           state_path=tmp_path / "fleet.json"))
        observer = Observer(graph)

        tasks = [asyncio.create_task(watch(address, observer))]
        try:
            tasks.append(asyncio.create_task(coordinator.run(address)))
            async with running(robots) as services:
                await until(lambda: len(coordinator.core.names) == 4, 20, "every robot joined")
                await until(lambda: len(observer.occupancy.at) == 4, 20, "the observer saw every robot")
                async with connection(address, keepalive=10) as client:
                    for name, (start, goal) in ROUTES.items():  # fr-2 waits at its pickup for a person
                        waits = ("confirm", None) if name == "fr-2" else (None, None)
                        await publish(client, fleet_topic("fleet", "tasks"),
                                      FleetTask(id=name, start=start, goal=goal, waits=waits).to_json(),
                                      qos=1)
                    held, stopped = services[1], services[2]
                    await until(lambda: held.releases.waiting, 60, "fr-2 waiting at its pickup")
                    at = held.cell
                    assert held.status().waiting == "confirm"
                    await publish(client, topic("fr-3", "cmd"), Command(command="confirm").to_json(), qos=1)
                    await until(lambda: any(e["event"] == "command_rejected" and e.get("command") == "confirm"
                                            for e in stopped.events), 10,
                                "fr-3 refusing a confirm it does not wait for")
                    await until(lambda: stopped.releases.done >= 1, 60, "fr-3 under way")
                    await publish(client, topic("fr-3", "cmd"), Command(command="stop").to_json(), qos=1)
                    await until(lambda: stopped.state == "stopped", 10, "fr-3 stopped on the way")
                    await publish(client, topic("fr-3", "cmd"), Command(command="resume").to_json(), qos=1)
                    await until(lambda: observer.done >= {"fr-3", "fr-4"}, 90,
                                "the others going on meanwhile")
                    assert held.cell == at and held.releases.waiting  # held means held
                    # fr-1's goal is the cell fr-2 waits on
                    assert "fr-2" not in observer.done and "fr-1" not in observer.done
                    await publish(client, topic("fr-2", "cmd"), Command(command="confirm").to_json(), qos=1)
                    await until(lambda: observer.done == set(ROUTES), 120, "every robot arrived")
                    accepted = [e for e in held.events if e["event"] == "command_accepted"]
                    assert accepted and accepted[-1]["command"] == "confirm"
                    assert accepted[-1]["plan_id"] == coordinator.epochs["fr-2"]
                for service, (name, (_, goal)) in zip(services, ROUTES.items(), strict=True):
                    assert service.cell == goal, name
        finally:
            await stop_all(tasks)
    assert observer.occupancy.collisions == []
    assert observer.moves >= sum(abs(a[0] - b[0]) + abs(a[1] - b[1]) for a, b in ROUTES.values())
    assert coordinator.dropped == 0


async def test_a_release_that_leaves_the_robots_course_or_comes_retained_moves_nothing() -> None:
    course = Course(rows=3, cols=3, source=(0, 0), destination=(2, 2), obstacles=frozenset({(1, 1)}))
    robot = make_linked("lone-1", None, start_cell=(0, 0), course=course)
    async with running([robot]) as (service,):
        bad = [Release(robot_id="lone-1", epoch="e1", first=0, cells=((0, 1), (1, 1))),  # a wall
               Release(robot_id="lone-2", epoch="e1", first=0, cells=((0, 1),)),  # another robot's
               Release(robot_id="lone-1", epoch="e1", first=0, cells=((1, 0), (2, 0), (2, 1)))]
        await service.on_mqtt("release", bad[0].to_json().encode())
        await service.on_mqtt("release", bad[1].to_json().encode())
        await service.on_mqtt("release", bad[2].to_json().encode(), retained=True)
        await service.on_mqtt("release", b'{"kind": "release", "cells": [[0, 1]]}')
        await service.on_mqtt("release", json.dumps({**bad[2].to_dict(), "wait": "later"}).encode())
        rejected = [e for e in service.events
                    if e["event"] == "plan_rejected" and e.get("source") == "fleet"]
        assert len(rejected) == 5 and service.state == "idle" and service.cell == (0, 0)
        assert "wait" in rejected[-1]["reason"]
        # a refusal names the epoch refused, where the release says one (a coordinator tells a
        # late one, of another time in the fleet, from a refusal of its robot's epoch now)
        assert [e.get("plan_id") for e in rejected] == ["e1", "e1", None, None, None]
        await service.on_mqtt("release", bad[2].to_json().encode())  # the same, live: it drives
        await until(lambda: service.cell == (2, 1) and service.state == "idle", 30,
                    "the released moves driven")
        starts = [e for e in service.events if e["event"] == "move_start"]
        assert [(e["from"], e["to"], e["move"]) for e in starts] == [
            ([0, 0], [1, 0], 0), ([1, 0], [2, 0], 1), ([2, 0], [2, 1], 2)]
        more = Release(robot_id="lone-1", epoch="e1", first=1, cells=((2, 0), (2, 1), (2, 2)))
        await service.on_mqtt("release", more.to_json().encode())  # repeats what it knows, adds one
        await until(lambda: service.cell == (2, 2), 30, "the one new move driven")
        assert [e["move"] for e in service.events if e["event"] == "move_done"] == [0, 1, 2, 3]
        for stale in ("2020-01-01T00:00:00Z", "2999-01-01T00:00:00Z"):  # a replay; a clock far ahead
            late = Release(robot_id="lone-1", epoch="e1", first=4, cells=((2, 1),), created_at=stale)
            await service.on_mqtt("release", late.to_json().encode())
            assert service.events[-1]["event"] == "plan_rejected" and service.releases.cells == []
        told = len(service.events)  # a late repeat of moves it knows (from a coordinator that lost
        again = Release(robot_id="lone-1", epoch="e1", first=2, cells=((2, 1), (2, 2)),  # its lease)
                        created_at="2020-01-01T00:00:00Z")
        await service.on_mqtt("release", again.to_json().encode())
        assert len(service.events) == told and service.releases.refused == 7 and service.cell == (2, 2)
        # in a fleet, a plan or a job of its own would move it behind the coordinator's back
        assert not service.submit_plan(Plan(directions=(Direction.LEFT,)), "mqtt")
        job = Job(stops=(Stop(cell=(2, 1), directions=(Direction.LEFT,), wait="time", wait_s=0.0),),
                  start=(2, 2), robot_id="lone-1", created_at=utc_now_iso())
        await service.on_mqtt("job", job.to_json().encode())
        await until(lambda: service.events[-1]["event"] == "job_rejected", 10, "the job refused")
        assert "fleet" in service.events[-1]["reason"] and service.cell == (2, 2)
        assert service.refusals.reason(job_key(job)) is None  # out of the fleet it may be taken
        service.command("estop")  # out of the fleet: its own again after resume
        service.command("resume")
        assert service.releases.epoch is None
        assert service.submit_plan(Plan(directions=(Direction.LEFT,)), "mqtt")


async def test_a_timed_stop_holds_the_robot_for_its_seconds_then_it_goes_on(tmp_path: Path) -> None:
    from gridcourier.protocol import parse_time

    graph, course = floor()
    with mosquitto(tmp_path) as port:
        url = f"mqtt://127.0.0.1:{port}"
        robot = make_linked("tw-1", url, start_cell=(4, 0), course=course)
        coordinator = Coordinator(graph, CoordinatorConfig(robots=frozenset({"tw-1"})))
        serving = asyncio.create_task(coordinator.run(BrokerAddress.parse(url)))
        try:
            async with running([robot]) as (service,), connection(BrokerAddress.parse(url)) as client:
                await until(lambda: coordinator.core.names == ["tw-1"], 20, "the robot joined")
                await publish(client, fleet_topic("fleet", "tasks"),
                              FleetTask(id="timed", start=(2, 0), goal=(2, 2), waits=(1.5, None)).to_json(),
                              qos=1)
                await until(lambda: coordinator.core.done_count == 1, 90, "the task done")
                assert service.cell == (2, 2)
        finally:
            serving.cancel()
            await asyncio.gather(serving, return_exceptions=True)
    events = list(service.events)
    arrived = next(e for e in events if e["event"] == "move_done" and e["cell"] == [2, 0])
    left = next(e for e in events if e["event"] == "move_start" and e["from"] == [2, 0])
    held = parse_time(left["ts"]) - parse_time(arrived["ts"])  # type: ignore[operator]
    assert held.total_seconds() >= 1.5, held


async def test_a_confirm_stop_holds_the_robot_until_confirmed_and_a_missed_answer_is_said_again() -> None:
    course = Course(rows=3, cols=3, source=(0, 0), destination=(2, 2), obstacles=frozenset({(1, 1)}))
    robot = make_linked("stop-1", None, start_cell=(0, 0), course=course)

    def release(cells: tuple[tuple[int, int], ...], wait: str | None) -> bytes:
        return Release(robot_id="stop-1", epoch="e1", first=0, cells=cells, wait=wait,
                       created_at=utc_now_iso(micro=True)).to_json().encode()

    def answers(move: int) -> int:
        return sum(1 for e in service.events if e["event"] == "command_accepted"
                   and e.get("command") == "confirm" and e.get("plan_id") == "e1" and e.get("move") == move)

    async with running([robot]) as (service,):
        service.command("confirm")  # nothing waits yet: refused
        assert service.events[-1]["event"] == "command_rejected"
        await service.on_mqtt("release", release(((0, 1), (1, 1)), "confirm"))  # into a wall: refused whole
        assert service.events[-1]["event"] == "plan_rejected" and service.releases.hold is None
        await service.on_mqtt("release", release(((0, 1), (0, 2)), "confirm"))
        await until(lambda: service.releases.waiting, 30, "the robot waiting at the stop")
        assert service.cell == (0, 2) and service.status().waiting == "confirm"
        arrived = [e for e in service.events if e["event"] == "arrived_at"]
        assert arrived[-1]["waiting"] == "confirm" and arrived[-1]["move"] == 2
        await service.on_mqtt("release", release(((0, 1), (0, 2), (1, 2)), None))  # more, past the stop
        assert service.state == "idle" and service.releases.waiting  # the stop holds it all the same
        service.command("confirm")
        assert answers(2) == 1
        await until(lambda: service.cell == (1, 2) and service.state == "idle", 30, "driven on")
        await service.on_mqtt("release", release(((0, 1), (0, 2), (1, 2)), "confirm"))  # a stop here
        assert service.releases.waiting
        service.command("confirm")
        assert answers(3) == 1 and not service.releases.waiting
        # the coordinator missed that answer and releases the same stop again: said again, no wait
        await service.on_mqtt("release", release(((0, 1), (0, 2), (1, 2)), "confirm"))
        assert answers(3) == 2 and not service.releases.waiting and service.cell == (1, 2)


def test_fleet_sim_with_the_full_runtime_holds_robots_and_never_shares_a_cell(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from gridcourier.launch.main import main

    course = tmp_path / "corridor.txt"
    course.write_text("\n".join(MAP) + "\n")
    with mosquitto(tmp_path) as port:
        assert main(["fleet", "sim", str(course), "--robots", "3", "--tasks", "2", "--runtime", "full",
                     "--delay-p", "0.02", "--delay-max", "10", "--seed", "2", "--mqtt",
                     f"mqtt://127.0.0.1:{port}", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["runtime"] == "full" and result["tasks_done"] == 2, result
    assert result["collisions"] == 0 and result["deadlocks"] == 0 and result["malformed"] == 0
    assert result["events"] > 0


async def test_deliver_to_the_fleet_is_done_by_the_robot_it_picks_and_a_bad_one_is_refused(
        tmp_path: Path) -> None:
    import sys

    graph, course = floor()
    plan_file = tmp_path / "floor.json"
    plan_file.write_text(json.dumps(course.to_dict()))
    other = tmp_path / "other.json"  # a floor whose (0, 3) is free: the fleet's has a wall there
    other.write_text(json.dumps(Course(rows=5, cols=7, source=(0, 0), destination=(4, 6)).to_dict()))

    async def deliver(*args: str) -> tuple[int, str, str]:
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "gridcourier.launch", "deliver", *args, "--mqtt", url, "--json",
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
        out, err = await proc.communicate()
        return proc.returncode or 0, out.decode(), err.decode()

    with mosquitto(tmp_path) as port:
        url = f"mqtt://127.0.0.1:{port}"
        code, _, err = await deliver(str(plan_file), "--fleet", "fleet", "--stops", "0,0,4,6",
                                     "--timeout", "1")
        assert code == 3 and "did not answer" in err  # nobody serves that fleet yet
        code, _, err = await deliver(str(plan_file), "--fleet", "fleet", "--stops", "0,0,4,6",
                                     "--wait", "confirm,100000")
        assert code == 2 and "86400" in err and err.count("\n") == 1
        robot = make_linked("dl-1", url, start_cell=(4, 0), course=course)
        coordinator = Coordinator(graph, CoordinatorConfig(robots=frozenset({"dl-1"})))
        serving = asyncio.create_task(coordinator.run(BrokerAddress.parse(url)))
        try:
            async with running([robot]) as (service,):
                await until(lambda: coordinator.core.names == ["dl-1"], 20, "the robot joined")
                code, out, err = await deliver(str(plan_file), "--fleet", "fleet", "--stops", "0,0,4,6",
                                               "--follow", "--timeout", "120")
                assert code == 0, err
                summary = json.loads(out)
                assert summary["answer"] == "task_done" and summary["robot_id"] == "dl-1"
                assert service.cell == (4, 6)
                code, out, err = await deliver(str(other), "--fleet", "fleet", "--stops", "0,3,4,6")
                assert code == 1 and json.loads(out)["answer"] == "task_rejected"
                assert "obstacle" in err and err.count("\n") == 1
        finally:
            serving.cancel()
            await asyncio.gather(serving, return_exceptions=True)


async def test_the_fleet_watch_shows_every_robot_its_release_and_whom_it_waits_for(tmp_path: Path) -> None:
    from gridcourier.console.fleet_watch import FleetWatchApp

    graph = parse_text_map("\n".join(MAP))
    coordinator = Coordinator(graph, CoordinatorConfig())
    core = coordinator.core
    core.join("left", graph.index[(2, 1)], 2)
    core.join("right", graph.index[(2, 5)], 0)
    core.join("out", graph.index[(0, 6)], 0)
    core.add_task("across", graph.index[(2, 1)], graph.index[(2, 6)])
    core.fail("out")
    core.advance()
    with mosquitto(tmp_path) as port:
        url = f"mqtt://127.0.0.1:{port}"
        async with connection(BrokerAddress.parse(url), keepalive=10) as client:
            await publish(client, fleet_topic("fleet", "state"), b'{"robots": {"x": {"cell": "nowhere"}}}',
                          qos=1)  # malformed: skipped
            await publish(client, fleet_topic("fleet", "state"), json.dumps(coordinator.summary()), qos=1,
                          retain=True)
        app = FleetWatchApp(graph, url)
        async with app.run_test(size=(70, 14)) as pilot:
            await until(lambda: app.state is not None, 10, "the coordinator's state")
            grid = app.grid
            assert app.picked == "left" and grid.overlay.robot is not None and grid.overlay.robot[0] == (2, 1)
            assert set(grid.overlay.others) == {(2, 5), (0, 6)}
            view = core.robot_view("left")
            assert view["released"] or view["horizon"]  # it has somewhere to go
            status = str(app.query_one("#status").render())
            assert "3 robots" in status and "task across" in status and "tasks 1 open" in status
            await pilot.press("t")  # "out" comes next, by name
            assert app.picked == "out"
            assert "out (an obstacle)" in str(app.query_one("#status").render())


async def test_a_robot_that_lost_its_epoch_is_taken_out_and_joins_again(tmp_path: Path) -> None:
    # as after a restart faster than the broker noticed: the coordinator's next release names an
    # epoch the robot does not know; it refuses it, and the coordinator plans around it until it
    # is back in a new epoch
    graph, course = floor()
    with mosquitto(tmp_path) as port:
        url = f"mqtt://127.0.0.1:{port}"
        robot = make_linked("ep-1", url, start_cell=(0, 0), course=course, state_interval_s=0.5)
        coordinator = Coordinator(graph, CoordinatorConfig(robots=frozenset({"ep-1"})))
        serving = asyncio.create_task(coordinator.run(BrokerAddress.parse(url)))
        try:
            async with running([robot]) as (service,), connection(BrokerAddress.parse(url)) as client:
                await until(lambda: coordinator.core.names == ["ep-1"], 20, "the robot joined")
                first = coordinator.epochs["ep-1"]
                await publish(client, fleet_topic("fleet", "tasks"),
                              FleetTask(id="far", start=(0, 0), goal=(4, 6)).to_json(), qos=1)
                await until(lambda: service.releases.done >= 1, 60, "the robot under way")
                service.releases.forget()  # what a restart does to it
                await until(lambda: coordinator.epochs["ep-1"] != first, 60, "a new epoch")
                await until(lambda: service.cell == (4, 6), 90, "the robot at the task's goal all the same")
                # the coordinator counts the task done when the robot's last move_done reaches it
                await until(lambda: coordinator.core.done_count == 1, 30, "the task counted done")
        finally:
            serving.cancel()
            await asyncio.gather(serving, return_exceptions=True)


@pytest.mark.timeout(180)
async def test_robots_that_drive_on_while_the_coordinator_is_down_are_taken_up_where_they_are(
        tmp_path: Path) -> None:
    """The coordinator stops (its process killed) while robots drive what it released; they finish
    it, say so to nobody, and hold. Started again from its state file it must learn where they are
    now, not wait for ever for news it missed."""
    graph, course = floor()
    chosen = {name: ROUTES[name] for name in ("fr-1", "fr-2")}
    with mosquitto(tmp_path) as port:
        url = f"mqtt://127.0.0.1:{port}"
        address = BrokerAddress.parse(url)
        robots = [make_linked(name, url, start_cell=start, course=course, seed=k)
                  for k, (name, (start, _)) in enumerate(chosen.items())]
        config = CoordinatorConfig(robots=frozenset(chosen), state_path=tmp_path / "fleet.json")
        first = Coordinator(graph, config)
        observer = Observer(graph)

        tasks = [asyncio.create_task(watch(address, observer))]
        try:
            down = asyncio.create_task(first.run(address))
            async with running(robots) as services:
                await until(lambda: len(first.core.names) == 2, 20, "both robots joined")
                async with connection(address, keepalive=10) as client:
                    for name, (start, goal) in chosen.items():
                        await publish(client, fleet_topic("fleet", "tasks"),
                                      FleetTask(id=name, start=start, goal=goal).to_json(), qos=1)
                lead = services[0]
                await until(lambda: lead.releases.done >= 1 and lead.state == "driving"
                            and lead.next_cell != lead.cell, 60, "fr-1 under way, between two cells")
                down.cancel()  # as a kill would: nothing more is saved or said
                await asyncio.gather(down, return_exceptions=True)
                knew = first.core.schedule.done[first.core.index["fr-1"]]
                await until(lambda: all(not s.releases.driving for s in services), 60,
                            "both robots holding at the end of what they were released")
                assert lead.releases.done > knew  # it drove on, and nobody heard it
                second = Coordinator(graph, config)
                tasks.append(asyncio.create_task(second.run(address)))
                await until(lambda: observer.done == set(chosen), 90, "every task done after the restart")
                for service, (name, (_, goal)) in zip(services, chosen.items(), strict=True):
                    assert service.cell == goal, name
        finally:
            await stop_all(tasks)
    assert observer.occupancy.collisions == []
