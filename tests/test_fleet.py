"""The fleet planner: every solution checked by an independent validator (tests/mapf_check.py), the
optimal mode against a brute-force joint search and against pymapf's CBS, both rule sets, and the
command's contract (its file, its exit statuses, one line for each bad input)."""

from __future__ import annotations

import heapq
import itertools
import json
import os
import random
import subprocess
import sys
from pathlib import Path

import pytest
from mapf_check import bfs_length, check, free_cells

from gridcourier.fleet.instance import Graph, Instance, random_robots
from gridcourier.fleet.solve import solve
from gridcourier.launch.main import main

ROOT = Path(__file__).resolve().parents[1]
MAPS = ROOT / "bench" / "mapf"
Cell = tuple[int, int]


def text_map(rows: int, cols: int, density: float, rng: random.Random) -> str:
    """Our text map: '#' walls, '.' free (the ends are drawn separately)."""
    return "\n".join("".join("#" if rng.random() < density else "." for _ in range(cols))
                     for _ in range(rows))


def graph_of(text: str) -> Graph:
    return Graph.from_free([[ch != "#" for ch in row] for row in text.splitlines()])


def robots_on(free: set[Cell], count: int, rng: random.Random) -> list[tuple[Cell, Cell]]:
    """Random distinct starts and distinct goals, each goal reachable from its start."""
    cells = sorted(free)
    while True:
        starts, goals = rng.sample(cells, count), rng.sample(cells, count)
        if all(bfs_length(free, s, g) is not None for s, g in zip(starts, goals, strict=True)):
            return list(zip(starts, goals, strict=True))


def brute_force(free: set[Cell], robots: list[tuple[Cell, Cell]], rotations: bool) -> int | None:
    """The least sum of costs by Dijkstra over joint states (every robot's cell, and which robots
    have stopped on their goals for good); None if no joint plan exists within the state space."""
    goals = tuple(g for _, g in robots)
    n = len(robots)

    def moves(cell: Cell) -> list[Cell]:
        r, c = cell
        return [x for x in ((r, c), (r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)) if x in free]

    cells0 = tuple(s for s, _ in robots)
    home = [i for i in range(n) if robots[i][0] == robots[i][1]]
    best: dict[tuple[tuple[Cell, ...], tuple[bool, ...]], int] = {}
    heap = []
    for k in range(len(home) + 1):  # a robot that starts on its goal may stay there, or not
        for stop in itertools.combinations(home, k):
            state = (cells0, tuple(i in stop for i in range(n)))
            best[state] = 0
            heap.append((0, state))
    while heap:
        cost, state = heapq.heappop(heap)
        if cost > best[state]:
            continue
        cells, done = state
        if all(done):
            return cost
        options = [[cells[i]] if done[i] else moves(cells[i]) for i in range(n)]
        for nxt in itertools.product(*options):
            if len(set(nxt)) < n:
                continue
            if any(nxt[i] == cells[j] and nxt[j] == cells[i] and i != j for i in range(n) for j in range(n)):
                continue
            if not rotations:
                moving = {cells[i]: nxt[i] for i in range(n) if nxt[i] != cells[i]}
                cyclic = False
                for a in moving:
                    seen, b = set(), a
                    while b in moving and b not in seen:
                        seen.add(b)
                        b = moving[b]
                    if b == a:
                        cyclic = True
                        break
                if cyclic:
                    continue
            step = sum(1 for i in range(n) if not done[i])
            # each robot on its goal may stop there for good (or go on: both are states)
            at_goal = [i for i in range(n) if not done[i] and nxt[i] == goals[i]]
            for k in range(len(at_goal) + 1):
                for stop in itertools.combinations(at_goal, k):
                    flags = tuple(done[i] or i in stop for i in range(n))
                    key = (tuple(nxt), flags)
                    if cost + step < best.get(key, 1 << 30):
                        best[key] = cost + step
                        heapq.heappush(heap, (cost + step, key))
    return None


def solved(text: str, robots: list[tuple[Cell, Cell]], **kwargs: object) -> dict:
    graph = graph_of(text)
    instance = Instance.build(graph, [(str(i), s, g) for i, (s, g) in enumerate(robots)])
    result = solve(instance, **kwargs)  # type: ignore[arg-type]
    return result.to_dict()


@pytest.mark.parametrize("rotations", [True, False])
def test_optimal_mode_matches_a_brute_force_joint_search(rotations: bool) -> None:
    rng = random.Random(7 if rotations else 8)
    checked = 0
    for trial in range(40):
        text = text_map(4, 5, 0.2, rng)
        free = free_cells(text)
        if len(free) < 8:
            continue
        robots = robots_on(free, 2 + trial % 2, rng)
        want = brute_force(free, robots, rotations)
        doc = solved(text, robots, optimal=True, rotations=rotations, time_limit=30)
        if want is None:
            assert not doc["solved"], text
            continue
        assert doc["solved"] and doc["optimal"], (text, robots)
        assert check(free, robots, doc, rotations=rotations) == []
        assert doc["sum_of_costs"] == want, (text, robots)
        checked += 1
    assert checked >= 25


@pytest.mark.parametrize("rotations", [True, False])
def test_optimal_mode_sends_a_robot_off_its_goal_for_one_that_must_pass_it(rotations: bool) -> None:
    """Target conflicts: A's goal is the only way to B's, so A must make way, in a side pocket, and
    come back after B has passed; a third robot bound the other way through the same corridor.
    Brute force agrees."""
    text = "......\n#.#.#.\n"
    free = free_cells(text)
    for robots in ([((0, 3), (0, 4)), ((0, 0), (1, 5))],
                   [((0, 3), (0, 4)), ((0, 0), (1, 5)), ((0, 1), (0, 5))]):
        want = brute_force(free, robots, rotations)
        assert want is not None
        doc = solved(text, robots, optimal=True, rotations=rotations, time_limit=30)
        assert doc["solved"] and doc["optimal"], robots
        assert check(free, robots, doc, rotations=rotations) == []
        assert doc["sum_of_costs"] == want > doc["lower_bound"], robots


def test_a_robot_waiting_long_for_another_to_pass_its_goal_is_proven_at_eight_robots() -> None:
    """A 16x16 course, 30% blocked: one robot's goal is the door to another's, which comes 30 steps
    later; split a time step at a time, as plain CBS does, that wait took more than 60 s unproven
    (the optimum 26 moves above the lower bound). Target reasoning proves it in a few nodes."""
    rng = random.Random(8007)
    text = "\n".join("".join("#" if rng.random() < 0.3 else "." for _ in range(16)) for _ in range(16))
    graph = graph_of(text)
    robots = random_robots(graph, 8, 7)
    instance = Instance.build(graph, robots)
    optimum = solve(instance, optimal=True, time_limit=10)
    assert optimum.solved and optimum.optimal and optimum.first["nodes"] < 1000
    pairs = [(s, g) for _, s, g in robots]
    assert check(free_cells(text), pairs, optimum.to_dict()) == []
    assert optimum.sum_of_costs >= optimum.lower_bound + 20
    assert solve(instance, time_limit=2, seed=1).sum_of_costs >= optimum.sum_of_costs


def test_a_pair_that_cannot_keep_both_costs_raises_the_bound_at_once() -> None:
    """An open 16x16 course, 8 robots, no rotations: the optimum is one over the lower bound, and
    two robots' shortest paths cross in many places at equal cost, each split moving the crossing
    and none raising the cost (plain improved CBS: over 30 s, unproven). Their MDDs show that no
    two of their paths keep clear of each other, so the root's bound is already the optimum."""
    text = "\n".join("." * 16 for _ in range(16))
    graph = graph_of(text)
    robots = random_robots(graph, 8, 60056)
    instance = Instance.build(graph, robots)
    optimum = solve(instance, optimal=True, time_limit=10, rotations=False)
    assert optimum.solved and optimum.optimal and optimum.first["nodes"] < 1000
    assert optimum.sum_of_costs > optimum.lower_bound
    pairs = [(s, g) for _, s, g in robots]
    assert check(free_cells(text), pairs, optimum.to_dict(), rotations=False) == []
    assert solve(instance, time_limit=2, seed=1, rotations=False).sum_of_costs >= optimum.sum_of_costs


def test_a_full_ring_turns_only_where_rotations_are_allowed() -> None:
    """Four robots on a 2x2 ring each want the next cell round: with rotations it is one step
    each; without, nothing on a full ring can move, which the fast planner proves."""
    text = "..\n.."
    robots = [((0, 0), (0, 1)), ((0, 1), (1, 1)), ((1, 1), (1, 0)), ((1, 0), (0, 0))]
    free = free_cells(text)
    with_rot = solved(text, robots, optimal=True, time_limit=30)
    assert with_rot["sum_of_costs"] == brute_force(free, robots, True) == 4
    assert check(free, robots, with_rot) == []
    assert check(free, robots, with_rot, rotations=False) != []  # the validator sees the rotation
    assert brute_force(free, robots, False) is None
    without = solved(text, robots, rotations=False, time_limit=30)
    assert not without["solved"] and "every configuration" in without["unsolvable"]
    # one robot fewer leaves a cell to move into: the three follow each other round
    three = robots[:3]
    doc = solved(text, three, optimal=True, rotations=False, time_limit=30)
    assert doc["sum_of_costs"] == brute_force(free, three, False) == 3
    assert check(free, three, doc, rotations=False) == []


def test_pymapf_agrees_on_small_instances() -> None:
    """pymapf's CBS, a second opinion from another code base, finds the same optimum."""
    pymapf = pytest.importorskip("pymapf")
    rng = random.Random(3)
    for _ in range(15):
        text = text_map(6, 6, 0.2, rng)
        free = free_cells(text)
        if len(free) < 12:
            continue
        robots = robots_on(free, 4, rng)
        grid = pymapf.GridMap([[1 if ch == "#" else 0 for ch in row] for row in text.splitlines()])
        problem = pymapf.MAPFProblem(grid, [pymapf.Agent(f"a{i}", s, g) for i, (s, g) in enumerate(robots)])
        theirs = pymapf.solve(problem, "cbs")
        ours = solved(text, robots, optimal=True, time_limit=30)
        assert ours["solved"] and theirs is not None
        assert ours["sum_of_costs"] == theirs.sum_of_costs, (text, robots)


@pytest.mark.parametrize("rotations", [True, False])
def test_the_fast_planner_is_valid_on_crowded_random_courses(rotations: bool) -> None:
    rng = random.Random(11)
    for trial in range(6):
        text = text_map(12, 14, 0.2, rng)
        free = free_cells(text)
        robots = robots_on(free, 10 + 8 * trial, rng)
        doc = solved(text, robots, rotations=rotations, time_limit=0.3, seed=trial)
        assert doc["solved"], trial
        assert check(free, robots, doc, rotations=rotations) == []
        assert doc["sum_of_costs"] >= doc["lower_bound"]


@pytest.mark.parametrize("rotations", [True, False])
def test_movingai_maps_with_hundreds_of_robots(rotations: bool) -> None:
    """A warehouse's one-wide aisles (PIBT alone pushes robots to and fro there for ever) and a
    maze, at densities of the benchmark."""
    for name, count in (("warehouse-10-20-10-2-1", 200), ("maze-32-32-2", 100)):
        text = (MAPS / f"{name}.map").read_text()
        free = free_cells(text)
        graph = Graph.from_free([[ch in ".G" for ch in row] for row in text.splitlines()[4:]])
        rng = random.Random(5)
        component = _largest(free)
        starts, goals = rng.sample(component, count), rng.sample(component, count)
        robots = list(zip(starts, goals, strict=True))
        instance = Instance.build(graph, [(str(i), s, g) for i, (s, g) in enumerate(robots)])
        doc = solve(instance, time_limit=1.5, rotations=rotations).to_dict()
        assert doc["solved"], name
        assert check(free, robots, doc, rotations=rotations) == [], name


def _largest(free: set[Cell]) -> list[Cell]:
    best: list[Cell] = []
    seen: set[Cell] = set()
    for cell in sorted(free):
        if cell in seen:
            continue
        part, stack = [], [cell]
        seen.add(cell)
        while stack:
            r, c = stack.pop()
            part.append((r, c))
            for nxt in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
                if nxt in free and nxt not in seen:
                    seen.add(nxt)
                    stack.append(nxt)
        best = max(best, part, key=len)
    return sorted(best)


def test_an_instance_with_no_plan_is_proven_unsolvable(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    """Two robots that must pass each other in a dead-end corridor cannot; a goal in another room
    cannot be reached. Both are answers (exit 0, solved false, unsolvable says why)."""
    course = tmp_path / "corridor.txt"
    course.write_text("S..D\n")
    robots = tmp_path / "robots.json"
    robots.write_text(json.dumps([{"id": "a", "start": [0, 0], "goal": [0, 2]},
                                  {"id": "b", "start": [0, 2], "goal": [0, 0]}]))
    out = tmp_path / "paths.json"
    assert main(["fleet", "solve", str(course), "--robots", str(robots), "--out", str(out), "--json"]) == 0
    doc = json.loads(out.read_text())
    assert doc["solved"] is False and "every configuration" in doc["unsolvable"]
    assert "unsolvable" in capsys.readouterr().err
    course.write_text("S.#.D\n")
    robots.write_text(json.dumps([{"id": "a", "start": [0, 0], "goal": [0, 4]}]))
    assert main(["fleet", "solve", str(course), "--robots", str(robots), "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["solved"] is False and "cannot reach" in doc["unsolvable"]


def test_running_out_of_time_is_exit_0_and_not_solved(tmp_path: Path) -> None:
    out = tmp_path / "paths.json"
    status = main(["fleet", "solve", str(MAPS / "random-32-32-10.map"), "--scen",
                   str(MAPS / "random-32-32-10-random-1.scen"), "--agents", "400", "--time-limit", "0.000001",
                   "--out", str(out)])
    assert status == 0
    doc = json.loads(out.read_text())
    assert doc["solved"] is False and doc["paths"] == [] and "unsolvable" not in doc
    assert doc["lower_bound"] > 0


def test_the_command_writes_the_paths_file_it_promises(tmp_path: Path) -> None:
    """Through the installed command: a MovingAI map and scenario, PATHS.json as the issue gives it."""
    out = tmp_path / "paths.json"
    exe = str(Path(sys.executable).parent / "gridcourier")
    run = subprocess.run([exe, "fleet", "solve", str(MAPS / "random-32-32-10.map"), "--scen",
                          str(MAPS / "random-32-32-10-random-1.scen"), "--agents", "60", "--time-limit", "1",
                          "--seed", "3", "--no-rotations", "--out", str(out), "--json"],
                         capture_output=True, text=True, timeout=120, env=os.environ)
    assert run.returncode == 0, run.stderr
    summary = json.loads(run.stdout)
    doc = json.loads(out.read_text())
    assert {"solved", "paths", "sum_of_costs", "makespan", "lower_bound", "seconds", "solver"} <= set(doc)
    assert summary["solved"] and summary["robots"] == 60 and "paths" not in summary
    assert doc["rotations"] is False and doc["solver"] == "lacam+lns" and len(doc["ids"]) == 60
    text = (MAPS / "random-32-32-10.map").read_text()
    lines = (MAPS / "random-32-32-10-random-1.scen").read_text().splitlines()[1:61]
    robots = [((int(f[5]), int(f[4])), (int(f[7]), int(f[6]))) for f in (x.split("\t") for x in lines)]
    assert check(free_cells(text), robots, doc, rotations=False) == []


BAD = [
    ([{"start": [0, 0], "goal": [0, 3]}, {"start": [0, 0], "goal": [0, 2]}], "start on one cell"),
    ([{"start": [0, 0], "goal": [0, 3]}, {"start": [0, 1], "goal": [0, 3]}], "have one goal"),
    ([{"start": [0, 0], "goal": [1, 1]}], "on an obstacle"),
    ([{"start": [0, 0], "goal": [9, 1]}], "off the 2x4 map"),
    ([{"start": [0, 0], "goal": [0, True]}], "must be [row, col]"),
    ([{"start": [0, 0], "goal": [0, 1], "speed": 3}], "nothing else"),
    ({"start": [0, 0]}, "a JSON list"),
    ([{"id": "a", "start": [0, 0], "goal": [0, 1]}, {"id": "a", "start": [0, 2], "goal": [0, 3]}],
     "two robots are called 'a'"),
]


@pytest.mark.parametrize(("robots", "message"), BAD)
def test_bad_robots_are_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                            robots: object, message: str) -> None:
    course = tmp_path / "c.txt"
    course.write_text("S..D\n.#..\n")
    path = tmp_path / "robots.json"
    path.write_text(json.dumps(robots))
    out = tmp_path / "paths.json"
    assert main(["fleet", "solve", str(course), "--robots", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err
    assert not out.exists()


@pytest.mark.parametrize(("map_text", "scen", "agents", "message"), [
    ("type octile\nheight 2\nwidth 3\nmap\n...\n..\n", None, 1, "row 1 has 2 cells"),
    ("type octile\nheight 2\nwidth 3\nmap\n...\n.x.\n", None, 1, "no MovingAI terrain"),
    ("type octile\nheight 99999999\nwidth 3\nmap\n", None, 1, "height"),
    ("type hex\nheight 1\nwidth 1\nmap\n.\n", None, 1, "only 'octile'"),
    ("type octile\nheight 2000\nwidth 2000\nmap\n" + ("." * 2000 + "\n") * 2000, None, 1,
     "the most is 1,100,000"),
    (None, "version 2\n", 1, "not 'version 1'"),
    (None, "version 1\n0\tm.map\t4\t2\t0\t0\t3\t0\t3\n", 2, "has 1 robots; --agents asked for 2"),
    (None, "version 1\n0\tm.map\t5\t5\t0\t0\t3\t0\t3\n", 1, "for a 5x5 map"),
    (None, "version 1\n0\tm.map\t4\t2\tzero\t0\t3\t0\t3\n", 1, "not a whole number"),
    (None, "version 1\n0\tm.map\t4\t2\t0\t0\n", 1, "has 6 fields"),
    (None, "version 1\n0\tm.map\t4\t2\t1\t1\t3\t0\t3\n", 1, "on an obstacle"),
])
def test_bad_maps_and_scenarios_are_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                        map_text: str | None, scen: str | None, agents: int,
                                                        message: str) -> None:
    m = tmp_path / "m.map"
    m.write_text(map_text or "type octile\nheight 2\nwidth 4\nmap\n....\n.@..\n")
    s = tmp_path / "s.scen"
    s.write_text(scen or "version 1\n0\tm.map\t3\t2\t0\t0\t2\t0\t2\n")
    out = tmp_path / "paths.json"
    status = main(["fleet", "solve", str(m), "--scen", str(s), "--agents", str(agents), "--out", str(out)])
    err = capsys.readouterr().err
    assert status == 2 and err.count("\n") == 1 and message in err, err


def test_a_fifo_and_missing_agents_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fifo = tmp_path / "robots.json"
    os.mkfifo(fifo)
    course = tmp_path / "c.txt"
    course.write_text("S..D\n")
    out = str(tmp_path / "p.json")
    assert main(["fleet", "solve", str(course), "--robots", str(fifo), "--out", out]) == 2
    assert "not a regular file" in capsys.readouterr().err
    assert main(["fleet", "solve", str(course), "--scen", str(fifo), "--out", out]) == 2
    assert "--scen needs --agents" in capsys.readouterr().err
    assert main(["fleet", "solve", str(course), "--robots", str(fifo), "--time-limit", "nan",
                 "--out", out]) == 2
    assert "--time-limit" in capsys.readouterr().err


def test_a_generated_scenario_reads_back_as_movingai(tmp_path: Path) -> None:
    scen = tmp_path / "room.scen"
    assert main(["fleet", "scen", str(MAPS / "room-32-32-4.map"), "--agents", "30", "--seed", "4",
                 "--out", str(scen)]) == 0
    lines = scen.read_text().splitlines()
    assert lines[0] == "version 1" and len(lines) == 31
    text = (MAPS / "room-32-32-4.map").read_text()
    free = free_cells(text)
    for line in lines[1:]:
        f = line.split("\t")
        assert f[1] == "room-32-32-4.map" and (f[2], f[3]) == ("32", "32")
        start, goal = (int(f[5]), int(f[4])), (int(f[7]), int(f[6]))
        assert start in free and goal in free and bfs_length(free, start, goal) == int(f[8])
    out = tmp_path / "p.json"
    assert main(["fleet", "solve", str(MAPS / "room-32-32-4.map"), "--scen", str(scen), "--agents", "30",
                 "--time-limit", "0.5", "--out", str(out)]) == 0
    assert json.loads(out.read_text())["solved"]


async def test_the_console_steps_through_a_fleet_solution(tmp_path: Path) -> None:
    """Every robot drawn where the solution has it at each step; the keys step, jump and pick."""
    from gridcourier.console.fleet_view import FleetApp
    from gridcourier.fleet.instance import read_map, read_paths

    course = tmp_path / "c.txt"
    course.write_text("......\n.##...\n......\n")
    robots = tmp_path / "robots.json"
    robots.write_text(json.dumps([{"id": "left", "start": [0, 0], "goal": [2, 5]},
                                  {"id": "right", "start": [2, 5], "goal": [0, 0]},
                                  {"id": "still", "start": [1, 4], "goal": [1, 4]}]))
    out = tmp_path / "paths.json"
    assert main(["fleet", "solve", str(course), "--robots", str(robots), "--optimal", "--out", str(out)]) == 0
    graph = read_map(course)
    solution = read_paths(out, graph)
    app = FleetApp(graph, solution)
    async with app.run_test(size=(60, 12)) as pilot:
        grid = app.grid
        assert app.t == 0 and grid.overlay.robot is not None and grid.overlay.robot[0] == (0, 0)
        assert set(grid.overlay.others) == {(2, 5), (1, 4)}
        await pilot.press("right", "right")
        assert app.t == 2
        assert grid.overlay.robot[0] == solution["paths"][0][2]
        await pilot.press("end")
        assert app.t == app.span == solution["makespan"]
        assert grid.overlay.robot[0] == (2, 5) and set(grid.overlay.others) == {(0, 0), (1, 4)}
        await pilot.press("t")
        assert app.picked == 1 and grid.overlay.robot[0] == (0, 0)
        await pilot.press("home")
        assert app.t == 0 and grid.overlay.robot[0] == (2, 5)
        status = str(app.query_one("#status").render())
        assert "step 0/" in status and "3 robots" in status and "robot right" in status
        await pilot.press("space")  # plays to the end, then stops
        while app.playing:
            await pilot.pause(0.05)
        assert app.t == app.span and grid.overlay.robot[0] == (0, 0)


def test_a_hostile_paths_file_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    course = tmp_path / "c.txt"
    course.write_text("....\n.#..\n")
    paths = tmp_path / "paths.json"
    for doc, message in (({"paths": [[[0, 0], [0, 2]]]}, "jumps"), ({"paths": [[[1, 1]]]}, "obstacle"),
                         ({"paths": [[[0, "x"]]]}, "[row, col]"), ([1], "no 'paths' list")):
        paths.write_text(json.dumps(doc))
        assert main(["fleet", "show", str(course), str(paths)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err, err
    # numbers of the wrong kind are left out, never divided by
    paths.write_text(json.dumps({"paths": [[[0, 0]]], "sum_of_costs": "many", "lower_bound": True,
                                 "solver": 3, "ids": [7]}))
    from gridcourier.fleet.instance import read_map, read_paths

    got = read_paths(paths, read_map(course))
    assert got["ids"] == ["0"] and not {"sum_of_costs", "lower_bound", "solver"} & set(got)
    course.write_text("#.#\n")
    paths.write_text(json.dumps({"paths": []}))
    assert main(["fleet", "show", str(course), str(paths)]) == 2
    assert "fewer than two free cells" in capsys.readouterr().err
