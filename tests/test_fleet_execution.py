"""Fleet execution, pure: the schedule (action dependency graph), lifelong planning, the simulation.

The guarantee under test: with any delays, no two robots ever hold one cell and nothing
deadlocks. Plans come from the real planner (part 1, rotations forbidden); delays are random;
the occupancy is rebuilt from the move events by a checker that knows nothing of the schedule.
"""

from __future__ import annotations

import json
import random
from pathlib import Path
from typing import Any

import pytest

from gridcourier.errors import FleetError
from gridcourier.fleet.coordination import Coordination
from gridcourier.fleet.instance import Graph, Instance, parse_text_map, random_robots, read_map
from gridcourier.fleet.kinematic import Delays, Occupancy
from gridcourier.fleet.lifelong import Lifelong, Task
from gridcourier.fleet.schedule import Schedule, Violation, acyclic
from gridcourier.fleet.simulate import SimConfig, simulate
from gridcourier.fleet.solve import solve

MAPS = Path(__file__).resolve().parents[1] / "bench" / "mapf"


def schedule_of(graph: Graph, paths: list[list[tuple[int, int]]]) -> Schedule:
    """The schedule of timed paths: robots on their starts, moves queued step by step."""
    schedule = Schedule(graph.size)
    vertex = [[graph.index[c] for c in p] for p in paths]
    for robot, path in enumerate(vertex):
        schedule.join(robot, path[0])
    for t in range(1, max(len(p) for p in vertex)):
        for robot, path in enumerate(vertex):
            if t < len(path) and path[t] != path[t - 1]:
                schedule.append(robot, path[t], t)
    return schedule


def execute(schedule: Schedule, rng: random.Random, p_delay: float) -> tuple[int, list[str]]:
    """Drive every planned move in random order with random delays; (ticks, collisions)."""
    occupancy = Occupancy()
    for robot in schedule.robots:
        occupancy.place(str(robot), schedule.at[robot])
    ticks = 0
    while any(schedule.pending[r] for r in schedule.robots):
        schedule.release()
        ready = [r for r in schedule.robots if schedule.next_move(r) is not None]
        assert ready, "deadlock: moves are planned and none can be released"
        rng.shuffle(ready)
        starting = [r for r in ready if rng.random() >= p_delay] or ready[:1]
        moves = []
        for r in starting:  # every chosen robot starts before any finishes: the worst overlap
            move = schedule.next_move(r)
            assert move is not None
            occupancy.start(str(r), move.src, move.dst)
            schedule.start(r, move.seq, move.src, move.dst)
            moves.append((r, move))
        for r, move in moves:
            occupancy.done(str(r), move.dst)
            schedule.finish(r, move.seq, move.dst)
        ticks += 1
    return ticks, occupancy.collisions


@pytest.mark.parametrize("name, agents", [("random-32-32-10", 60), ("room-32-32-4", 30),
                                          ("warehouse-10-20-10-2-1", 80)])
def test_a_rotation_free_plan_executes_with_any_delays_and_never_shares_a_cell(name: str,
                                                                               agents: int) -> None:
    graph = read_map(MAPS / f"{name}.map")
    instance = Instance.build(graph, random_robots(graph, agents, seed=3))
    result = solve(instance, time_limit=20, rotations=False, refine=False)
    assert result.solved
    for seed in range(3):
        schedule = schedule_of(graph, result.paths)
        assert acyclic(schedule)
        ticks, collisions = execute(schedule, random.Random(seed), p_delay=0.5)
        assert collisions == []
        assert ticks >= result.makespan
        assert all(schedule.at[r] == graph.index[p[-1]] for r, p in enumerate(result.paths))


def test_a_rotation_is_a_cycle_in_the_dependency_graph_and_nothing_can_be_released() -> None:
    graph = parse_text_map("..\n..")
    ring = [(0, 0), (0, 1), (1, 1), (1, 0)]
    paths = [[ring[k], ring[(k + 1) % 4]] for k in range(4)]  # four robots turn the ring a step
    schedule = schedule_of(graph, paths)
    assert not acyclic(schedule)
    assert schedule.release() == {}


def test_a_robot_that_never_leaves_a_cell_another_must_pass_is_caught() -> None:
    graph = parse_text_map("...")
    schedule = Schedule(graph.size)
    schedule.join(0, 1)  # stays in the middle for good
    schedule.join(1, 0)
    schedule.append(1, 1, 1)
    schedule.append(1, 2, 2)
    assert not acyclic(schedule)


def test_only_released_moves_may_be_driven_and_repeats_are_harmless() -> None:
    graph = parse_text_map("....")
    schedule = Schedule(graph.size)
    schedule.join(0, 1)
    schedule.join(1, 0)
    schedule.append(0, 2, 1)
    schedule.append(1, 1, 1)  # follows robot 0 into the cell it leaves
    assert {r: [m.dst for m in ms] for r, ms in schedule.release().items()} == {0: [2]}
    with pytest.raises(Violation):
        schedule.start(1, 0, 0, 1)  # not released: robot 0 has not left yet
    assert schedule.start(0, 0, 1, 2)
    assert not schedule.start(0, 0, 1, 2)  # QoS 1 delivers twice
    assert schedule.release() == {}  # started is not done: robot 0 still holds both cells
    schedule.finish(0, 0, 2)
    assert schedule.finish(0, 0, 2) is None
    assert [m.dst for m in schedule.release()[1]] == [1]


def test_the_schedule_survives_its_own_file_and_rejects_a_tampered_one() -> None:
    graph = read_map(MAPS / "random-32-32-10.map")
    instance = Instance.build(graph, random_robots(graph, 20, seed=1))
    schedule = schedule_of(graph, solve(instance, time_limit=10, rotations=False, refine=False).paths)
    schedule.release()
    schedule.start(0, 0, schedule.at[0], schedule.pending[0][0].dst)  # one robot under way
    data = json.loads(json.dumps(schedule.to_dict()))
    again = Schedule.from_dict(data, graph.size)
    assert again.to_dict() == schedule.to_dict() and again.moving == {0: 0}
    # the nested objects an earlier release wrote read back the same
    nested = {"size": graph.size, "robots": {
        str(r): {"at": schedule.at[r], "done": schedule.done[r], "released": schedule.released[r],
                 "moving": schedule.moving.get(r), "moves": [[m.dst, m.step] for m in schedule.pending[r]]}
        for r in schedule.robots},
        "queues": {str(v): [list(visit) for visit in q] for v, q in enumerate(schedule.queues) if q}}
    assert Schedule.from_dict(nested, graph.size).to_dict() == schedule.to_dict()
    robots, queues = data["robots"], data["queues"]
    tampered = [
        dict(data, robots=[*robots[:3], 10 ** 6, *robots[4:]]),  # the first robot released a million
        dict(data, robots=robots[:-1]),  # cut short
        dict(data, robots=[*robots[:5], -1, *robots[6:]]),  # a negative count of moves
        dict(data, robots=[*robots[:5], 10 ** 9, *robots[6:]]),  # more moves than numbers
        dict(data, robots=robots + robots[:6 + 2 * robots[5]]),  # a robot twice
        dict(data, robots=["0", *robots[1:]]),
        dict(data, queues=[*queues[:1], 0, *queues[2:]]),  # a cell with no visit
        dict(data, queues=queues[:-2]),  # a visit lost: the queues do not match the moves
        dict(data, robots={"0": 1}),
        {"size": graph.size, "robots": {"0": {"at": "x"}}, "queues": {}},
    ]
    for bad in tampered:
        with pytest.raises(FleetError):
            Schedule.from_dict(bad, graph.size)


@pytest.mark.parametrize("name, robots, tasks, delays", [
    ("random-32-32-10", 40, 300, Delays()),
    ("random-32-32-10", 30, 150, Delays(p=0.05, max_ticks=20)),
    ("warehouse-10-20-10-2-1", 50, 120, Delays(p=0.02, max_ticks=200)),
    ("maze-32-32-2", 12, 40, Delays(p=0.1, max_ticks=5)),
])
def test_lifelong_tasks_are_all_done_without_collision_or_deadlock(name: str, robots: int, tasks: int,
                                                                   delays: Delays) -> None:
    graph = read_map(MAPS / f"{name}.map")
    for seed in (0, 1):
        result = simulate(graph, SimConfig(robots=robots, tasks=tasks, delays=delays, seed=seed))
        assert result["collisions"] == 0, result["first_collision"]
        assert result["deadlocks"] == 0
        assert result["tasks_done"] == tasks, result


def test_a_robot_that_stops_for_good_is_planned_around_and_rejoins_when_it_is_back() -> None:
    graph = read_map(MAPS / "random-32-32-10.map")
    base = simulate(graph, SimConfig(robots=20, steps=400, seed=4))
    failing = simulate(graph, SimConfig(robots=20, steps=400, seed=4,
                                        failures=((50, 3, None), (80, 7, 200), (120, 11, None))))
    for result in (base, failing):
        assert result["collisions"] == 0 and result["deadlocks"] == 0, result
    assert failing["tasks_done"] > base["tasks_done"] // 2  # the others carried on


def test_the_coordinator_restarted_from_its_state_goes_on_as_if_nothing_happened() -> None:
    graph = read_map(MAPS / "warehouse-10-20-10-2-1.map")
    result = simulate(graph, SimConfig(robots=30, tasks=100, seed=5, delays=Delays(p=0.05, max_ticks=10),
                                       restart_at=(7, 40, 41, 150)))
    assert result["collisions"] == 0 and result["deadlocks"] == 0
    assert result["tasks_done"] == 100


def test_coordinator_state_that_does_not_fit_the_course_is_one_error() -> None:
    graph = read_map(MAPS / "random-32-32-10.map")
    core = Coordination(graph)
    core.join("a", 0, 2)
    data = core.to_dict()
    small = parse_text_map("....")
    with pytest.raises(FleetError):
        Coordination.from_dict(data, small)
    with pytest.raises(FleetError):
        Coordination.from_dict({**data, "version": 7}, graph)
    with pytest.raises(FleetError):
        Coordination.from_dict({"version": 1}, graph)


def test_two_robots_cannot_join_on_one_cell() -> None:
    graph = parse_text_map("...")
    core = Coordination(graph)
    core.join("a", 0, 2)
    with pytest.raises(FleetError):
        core.join("b", 0, 2)
    with pytest.raises(FleetError):
        core.join("a", 1, 2)
    assert core.names == ["a"] and "b" not in core.index  # the refused one left nothing behind
    core.join("b", 2, 0)  # and may join where there is room
    assert core.names == ["a", "b"] and core.robot_view("b")["cell"] == (0, 2)


def test_a_robot_that_claims_a_held_cell_is_refused_and_the_coordinator_goes_on() -> None:
    from gridcourier.coordinator.service import Coordinator, CoordinatorConfig
    from gridcourier.protocol import RobotState

    graph = parse_text_map("....")
    coordinator = Coordinator(graph, CoordinatorConfig())
    for robot in ("a", "b"):  # both say they stand on (0, 1)
        state = RobotState(robot_id=robot, state="idle", cell=(0, 1), heading=2)
        coordinator.handle(f"gridcourier/{robot}/state", state.to_json().encode())
    assert coordinator.core.names == ["a"] and coordinator.dropped == 1
    assert set(coordinator.summary()["robots"]) == {"a"}  # what the state topic shows still works


def test_the_retained_state_tells_a_coordinator_the_moves_it_missed_and_no_more() -> None:
    """A robot's retained state names its fleet epoch and the moves of it done: a coordinator back
    from a crash (the ``move_done`` events went to nobody) takes those moves as done; a claim past
    what was released takes the robot out; a state of another epoch, or behind, changes nothing."""
    from gridcourier.coordinator.service import Coordinator, CoordinatorConfig
    from gridcourier.protocol import FleetTask, RobotState, fleet_topic

    graph = parse_text_map("......")
    coordinator = Coordinator(graph, CoordinatorConfig())

    def state(robot: str, **fields: Any) -> None:
        message = RobotState(robot_id=robot, state="idle", heading=2, **fields)
        coordinator.handle(f"gridcourier/{robot}/state", message.to_json().encode())

    state("a", cell=(0, 0))
    state("b", cell=(0, 5))
    task = FleetTask(id="t", start=(0, 0), goal=(0, 3))
    coordinator.handle(fleet_topic("fleet", "tasks"), task.to_json().encode())
    core = coordinator.core
    core.settled()
    core.advance()
    a, epoch = core.index["a"], coordinator.epochs["a"]
    released = core.schedule.released[a]
    assert released >= 2 and core.schedule.done[a] == 0
    state("a", cell=(0, 1), fleet_epoch="another", fleet_done=1)  # another time in the fleet
    state("a", cell=(0, 0), fleet_epoch=epoch, fleet_done=0)  # nothing new
    assert core.schedule.done[a] == 0
    state("a", cell=(0, 2), fleet_epoch=epoch, fleet_done=2)  # two moves nobody heard of
    assert core.schedule.done[a] == 2 and core.robot_view("a")["cell"] == (0, 2)
    state("a", cell=(0, 1), fleet_epoch=epoch, fleet_done=1)  # an older state, delivered late
    assert core.schedule.done[a] == 2 and a not in core.failed
    state("b", cell=(0, 5), fleet_epoch=coordinator.epochs["b"], fleet_done=3)  # released nothing
    assert core.index["b"] in core.failed and core.schedule.done[core.index["b"]] == 0


def test_fleet_sim_over_a_real_broker_does_every_task_and_the_observer_sees_no_collision(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from mosquitto import mosquitto

    from gridcourier.launch.main import main

    with mosquitto(tmp_path) as port:
        args = ["fleet", "sim", str(MAPS / "random-32-32-10.map"), "--robots", "8", "--tasks", "20",
                "--delay-p", "0.05", "--delay-max", "4", "--seed", "3", "--mqtt", f"mqtt://127.0.0.1:{port}",
                "--robot-prefix", "sim", "--json"]
        assert main(args) == 0
        first = json.loads(capsys.readouterr().out)
        assert main([*args[:4], "5", *args[5:]]) == 0  # the same broker again, fewer robots: the
        again = json.loads(capsys.readouterr().out)    # first run's retained robots stay out of it
    for result in (first, again):
        assert result["collisions"] == 0 and result["deadlocks"] == 0, result
        assert result["tasks_done"] == 20 and result["dropped"] == 0 and result["refused"] == 0
        assert result["events"] > 0


def test_fleet_sim_refuses_what_it_cannot_do_in_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    from gridcourier.launch.main import main

    base = ["fleet", "sim", str(MAPS / "random-32-32-10.map"), "--robots", "4", "--tasks", "3"]
    assert main([*base[:4], "40", *base[5:], "--runtime", "full"]) == 2  # a handful of real runtimes
    assert main([*base, "--delay-p", "2"]) == 2
    assert main(["fleet", "sim", str(MAPS / "random-32-32-10.map"), "--robots", "4000", "--tasks", "3"]) == 2
    errors = [line for line in capsys.readouterr().err.splitlines() if line]
    assert len(errors) == 3 and all(line.startswith("gridcourier") for line in errors), errors


def test_lifelong_robots_bound_for_one_cell_do_not_swap_back_and_forth() -> None:
    # the corridor swap took them for robots that must pass each other (true when a robot stays
    # on its goal for good, not when it frees up there), backed them out and did it again for ever
    graph = parse_text_map(".######\n.......\n.######")
    schedule = Schedule(graph.size)
    planner = Lifelong(graph, schedule)
    a, b = graph.index[(1, 1)], graph.index[(1, 2)]
    for robot, cell in enumerate((a, b)):
        schedule.join(robot, cell)
        planner.add_robot(robot, 2)
    planner.add_task(Task("A", a, graph.index[(1, 4)]))
    planner.add_task(Task("B", b, graph.index[(1, 4)]))
    for _ in range(12):
        planner.plan_step()
    assert sorted(t.id for s in planner.robots.values() for t in s.finished) == ["A", "B"]
    assert acyclic(schedule)


@pytest.mark.parametrize("seed, lookahead", [(9, 4), (13, 4), (511, 2)])
def test_the_warehouse_runs_that_stalled_on_corridor_swaps_do_every_task(seed: int, lookahead: int) -> None:
    # bench_fleet_exec.py's seeds 9 (two robots bound for one cell), 13 (the one ahead bound for a
    # cell before the other's) and 511 (the one behind bound for a cell in the way of the other's
    # way back): lifelong PIBT swapped them back and forth and no task got done
    draw = random.Random(seed)
    delays = Delays(p=round(draw.uniform(0.0, 0.02), 4), max_ticks=draw.randint(1, 200))
    graph = read_map(MAPS / "warehouse-10-20-10-2-1.map")
    result = simulate(graph, SimConfig(robots=50, tasks=100, delays=delays, seed=seed, lookahead=lookahead))
    assert result["tasks_done"] == 100 and result["collisions"] == 0 and result["deadlocks"] == 0


def test_stops_that_wait_for_a_confirm_are_delays_like_any_other() -> None:
    # a third of the stops wait for a person (40 ticks once the robot stands there), with delays
    # and a coordinator restart: nothing collides or deadlocks, every task is done
    graph = read_map(MAPS / "warehouse-10-20-10-2-1.map")
    for seed in (0, 1):
        result = simulate(graph, SimConfig(robots=30, tasks=80, seed=seed, confirm_p=0.3, confirm_ticks=40,
                                           delays=Delays(p=0.02, max_ticks=50), restart_at=(60, 200)))
        assert result["collisions"] == 0 and result["deadlocks"] == 0, result
        assert result["tasks_done"] == 80 and result["confirms"] >= 20, result


def _drive_released(core: Coordination, name: str) -> None:
    """Robot ``name`` drives every move released to it, at once."""
    sched, robot = core.schedule, core.index[name]
    while sched.released[robot] > sched.done[robot]:
        move = sched.pending[robot][0]
        core.started(name, move.seq, move.src, move.dst)
        core.finished(name, move.seq, move.dst)


def test_a_robot_waits_at_a_confirm_stop_released_no_further_and_goes_on_once_confirmed() -> None:
    graph = parse_text_map("\n".join(["......", ".#..#.", "......"]))
    v = graph.index
    core = Coordination(graph)
    core.join("a", v[(0, 0)], 2)
    core.join("b", v[(2, 5)], 0)
    core.add_task("deliver", v[(0, 0)], v[(0, 3)], (None, "confirm"))
    core.add_task("cross", v[(2, 5)], v[(0, 2)])
    waits = []
    for _ in range(40):
        for release in core.advance():
            waits.append((release.robot, release.wait))
        for name in ("a", "b"):
            _drive_released(core, name)
    a = core.index["a"]
    point = core.planner.dwell[a].point
    assert core.schedule.at[a] == v[(0, 3)] and core.schedule.done[a] == point
    assert ("a", True) in waits and core.wait_of("a") == "confirm"
    assert "deliver" in core.tasks and core.tasks["deliver"].held  # not done before the confirm
    assert not core.schedule.pending[a]  # nothing planned past the stop
    assert "cross" not in core.tasks  # the other robot went round it
    assert core.confirmed("a", point - 1) is None  # a stale confirm changes nothing
    again = Coordination.from_dict(json.loads(json.dumps(core.to_dict())), graph)  # and a restart keeps it
    assert again.planner.dwell == core.planner.dwell and again.tasks["deliver"].held
    assert again.confirmed("a", point) == ["deliver"]
    assert again.wait_of("a") is None and again.done_count == 2 and not again.planner.blocked


def test_a_task_s_stops_wait_for_a_confirm_some_seconds_or_nothing_and_nothing_else() -> None:
    from gridcourier.errors import PlanError
    from gridcourier.protocol import FleetTask

    task = FleetTask.from_json('{"id": "t", "start": [0, 0], "goal": [1, 1], "waits": [30, "confirm"]}')
    assert task.waits == (30.0, "confirm") and FleetTask.from_json(task.to_json()) == task
    assert FleetTask.from_json('{"id": "t", "start": [0, 0], "goal": [1, 1], "waits": [0, null]}').waits == (
        None, None)
    for waits in ('[-1, null]', '[1e9, null]', '[true, null]', '["later", null]', '[null]', '"confirm"',
                  '[[30], null]'):
        with pytest.raises(PlanError, match="wait"):
            FleetTask.from_json(f'{{"id": "t", "start": [0, 0], "goal": [1, 1], "waits": {waits}}}')
