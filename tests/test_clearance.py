"""Clearance: routes on a floor plan's course keep away from obstacles where there is room, at a
cost that falls off with distance, and still pass through doors; the learners and the oracle agree
on what a route costs."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gridcourier.errors import CourseError
from gridcourier.grid import Course
from gridcourier.places import MapFrame
from gridcourier.rl import qlearning
from gridcourier.rl.bfs import shortest_length
from gridcourier.rl.clearance import WEIGHT, cell_costs, cheapest_cost, route_cost
from gridcourier.rl.course import load_course

EXE = str(Path(sys.executable).parent / "gridcourier")


def framed(course: Course, clearance_m: float | None, cell_m: float = 0.1) -> Course:
    return course.with_changes(frame=MapFrame(cell_m=cell_m, clearance_m=clearance_m))


def random_course(rng: np.random.Generator, rows: int, cols: int, density: float) -> Course:
    blocked = rng.random((rows, cols)) < density
    blocked[0, 0] = blocked[-1, -1] = False
    obstacles = frozenset((int(r), int(c)) for r, c in np.argwhere(blocked))
    return Course(rows=rows, cols=cols, source=(0, 0), destination=(rows - 1, cols - 1), obstacles=obstacles)


def brute_costs(course: Course, clearance_m: float, cell_m: float) -> np.ndarray:
    """The same rule, the slow way: every cell against every blocked cell and the edge's cells."""
    blocked = [(r, c) for r in range(-1, course.rows + 1) for c in range(-1, course.cols + 1)
               if not course.in_bounds((r, c)) or (r, c) in course.obstacles]
    out = np.zeros((course.rows, course.cols))
    for r in range(course.rows):
        for c in range(course.cols):
            if (r, c) in course.obstacles:
                continue
            d = min(math.hypot(r - br, c - bc) for br, bc in blocked)
            extra = max(d - 0.5, 0.0) * cell_m
            out[r, c] = WEIGHT * max(0.0, 1.0 - extra / clearance_m) ** 2
    return out


def test_the_cost_falls_off_with_the_distance_from_the_nearest_obstacle_or_edge() -> None:
    rng = np.random.default_rng(7)
    for rows, cols, density, clearance, cell in ((9, 13, 0.1, 0.5, 0.1), (12, 7, 0.25, 0.3, 0.05),
                                                (6, 6, 0.0, 1.0, 0.3), (15, 15, 0.05, 0.8, 0.1)):
        course = random_course(rng, rows, cols, density)
        got = cell_costs(framed(course, clearance, cell))
        assert got is not None
        np.testing.assert_allclose(got, brute_costs(course, clearance, cell), atol=1e-12)


def test_no_clearance_means_no_costs_and_the_shortest_route() -> None:
    course = Course(rows=10, cols=30, source=(0, 0), destination=(0, 29))
    for plain in (course, framed(course, None), framed(course, 0.0)):
        assert cell_costs(plain) is None
        result, _ = qlearning.train(plain)
        assert result.path_length == shortest_length(plain) == 29 and result.optimal
        assert result.best_cost is None and "best_cost" not in result.summary()


def test_a_route_along_a_wall_moves_out_into_the_room_and_is_the_cheapest() -> None:
    """Source and destination against the top wall of an open 2 m x 4 m room: the shortest route
    hugs the wall; with 0.5 m of clearance the learned one keeps away from it on its way."""
    course = framed(Course(rows=20, cols=40, source=(0, 0), destination=(0, 39)), 0.5)
    result, _ = qlearning.train(course)
    assert result.optimal and result.converged
    assert result.best_cost == pytest.approx(cheapest_cost(course))
    assert result.path_cost == pytest.approx(route_cost(course, result.path or []))
    assert result.path_length is not None and result.path_length > 39
    middle = [r for r, c in result.path or [] if 10 <= c <= 30]
    assert min(middle) >= 4  # 0.45 m and more of room beyond the wall's cell
    summary = result.summary()
    assert summary["optimal"] is True and summary["best_cost"] == round(result.best_cost, 4)


def test_a_narrow_door_is_still_passed_through() -> None:
    """Two rooms joined by a door one cell wide: every way through it costs the same, so the
    route goes through it, as short a way as its costs allow."""
    rows, cols = 12, 25
    wall = {(r, 12) for r in range(rows) if r != 6}
    course = framed(Course(rows=rows, cols=cols, source=(6, 0), destination=(6, 24),
                           obstacles=frozenset(wall)), 0.5)
    costs = cell_costs(course)
    assert costs is not None and costs[6, 12] == pytest.approx(WEIGHT * (1 - 0.05 / 0.5) ** 2)
    result, _ = qlearning.train(course)
    assert result.optimal and result.path is not None and (6, 12) in result.path


def test_the_oracle_is_the_cheapest_over_random_courses() -> None:
    """Dijkstra against value iteration on the same costs, on random courses."""
    rng = np.random.default_rng(3)
    for _ in range(6):
        course = framed(random_course(rng, 14, 18, 0.2), 0.4)
        costs = cell_costs(course)
        assert costs is not None
        value = np.full((course.rows, course.cols), np.inf)
        value[course.destination] = 0.0
        for _ in range(course.rows * course.cols):
            before = value.copy()
            for r in range(course.rows):
                for c in range(course.cols):
                    if (r, c) in course.obstacles or (r, c) == course.destination:
                        continue
                    for nr, nc in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
                        if course.is_free((nr, nc)):
                            value[r, c] = min(value[r, c], 1.0 + costs[nr, nc] + before[nr, nc])
            if np.array_equal(np.nan_to_num(before, posinf=-1), np.nan_to_num(value, posinf=-1)):
                break
        want = value[course.source]
        got = cheapest_cost(course, costs)
        assert (got is None) == math.isinf(want)
        if got is not None:
            assert got == pytest.approx(want)
            result, _ = qlearning.train(course)
            assert result.optimal, (result.path_cost, got)


def test_the_dqn_learns_the_cheapest_route_too() -> None:
    pytest.importorskip("torch")
    from gridcourier.rl import dqn

    course = framed(Course(rows=8, cols=12, source=(0, 0), destination=(0, 11)), 0.3)
    result, _ = dqn.train(course, dqn.DQNConfig(seed=1))
    assert result.path is not None and result.optimal, result.summary()
    assert result.path_length is not None and result.path_length > 11


def test_the_course_file_keeps_its_clearance_and_bad_values_are_one_line(tmp_path: Path) -> None:
    course = framed(Course(rows=4, cols=5, source=(0, 0), destination=(3, 4)), 0.35)
    data = course.to_dict()
    assert data["map"]["clearance_m"] == 0.35
    assert Course.from_dict(json.loads(json.dumps(data))) == course
    for bad in (-0.1, 11, float("nan"), "wide", True):
        with pytest.raises(CourseError, match="clearance_m"):
            Course.from_dict({**data, "map": {**data["map"], "clearance_m": bad}})


def write_room(folder: Path) -> Path:
    """A 4 m x 2 m room as a map_server map (0.05 m pixels, walls one pixel thick)."""
    w, h = 80, 40
    rows = [[0 if x in (0, w - 1) or y in (0, h - 1) else 254 for x in range(w)] for y in range(h)]
    (folder / "room.pgm").write_bytes(b"P5\n%d %d\n255\n" % (w, h) + bytes(v for row in rows for v in row))
    yaml = folder / "room.yaml"
    yaml.write_text("image: room.pgm\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\nnegate: 0\n"
                    "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    return yaml


def test_course_import_sets_the_clearance_and_train_reports_the_costs(tmp_path: Path) -> None:
    yaml = write_room(tmp_path)
    out = tmp_path / "room.json"
    done = subprocess.run([EXE, "course", "import", str(yaml), "--cell", "0.1", "--clearance", "0.4",
                           "--source", "1,1", "--destination", "1,38", "--out", str(out)],
                          capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr
    course = load_course(out)
    assert course.frame is not None and course.frame.clearance_m == 0.4
    trained = subprocess.run([EXE, "train", str(out), "--algo", "q", "--json"], capture_output=True,
                             text=True, check=False)
    assert trained.returncode == 0, trained.stderr
    summary = json.loads(trained.stdout)
    assert summary["optimal"] is True and summary["path_cost"] == summary["best_cost"]
    assert summary["path_length"] > summary["bfs_length"] == 37
    off = subprocess.run([EXE, "course", "import", str(yaml), "--cell", "0.1", "--clearance", "0", "--out",
                          str(tmp_path / "plain.json")], capture_output=True, text=True, check=False)
    assert off.returncode == 0 and load_course(tmp_path / "plain.json").frame.clearance_m is None  # type: ignore[union-attr]
    bad = subprocess.run([EXE, "course", "import", str(yaml), "--cell", "0.1", "--clearance", "-1", "--out",
                          str(tmp_path / "bad.json")], capture_output=True, text=True, check=False)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "--clearance" in bad.stderr
    assert not (tmp_path / "bad.json").exists()


def test_the_coordinators_planner_guides_robots_along_the_routes_that_keep_their_distance(
        tmp_path: Path) -> None:
    from gridcourier.fleet.instance import read_map
    from gridcourier.fleet.lifelong import Lifelong, Task
    from gridcourier.fleet.schedule import Schedule

    def drive(course: Course) -> list[tuple[int, int]]:
        path = tmp_path / "course.json"
        path.write_text(json.dumps(course.to_dict()))
        graph = read_map(path)
        schedule = Schedule(graph.size)
        planner = Lifelong(graph, schedule)
        here = graph.index[course.source]
        schedule.join(0, here)
        planner.add_robot(0, 2)
        planner.add_task(Task("along the wall", here, graph.index[course.destination]))
        cells = [course.source]
        for _ in range(200):
            moves = planner.plan_step()
            if 0 in moves:
                cells.append(graph.cells[moves[0].dst])
            if planner.robots[0].finished:
                break
        assert cells[-1] == course.destination
        return cells

    room = Course(rows=20, cols=40, source=(0, 0), destination=(0, 39))
    assert drive(framed(room, None)) == [(0, c) for c in range(40)]  # no clearance: along the wall
    kept = drive(framed(room, 0.5))
    course = framed(room, 0.5)
    assert min(r for r, c in kept if 10 <= c <= 30) >= 4
    assert route_cost(course, kept) == pytest.approx(cheapest_cost(course), abs=0.05)  # costs to a 64th


def test_on_a_floor_plan_the_learner_finds_the_cheapest_route_not_a_discounted_one() -> None:
    """The example office at 0.15 m cells with 0.5 m of clearance: with the discount that keeps
    shortest paths optimal (0.993 here), Q-learning weighed the route's first moves over its last
    and settled 0.8 moves' worth dearer than the cheapest; undiscounted, as a course with clearance
    now learns, it finds the cheapest."""
    from gridcourier.rl.floorplan import import_map

    root = Path(__file__).resolve().parents[1]
    course = import_map(root / "examples" / "office.yaml", cell_m=0.15, robot_radius_m=0.15, margin_m=0.05,
                        clearance_m=0.5).course
    assert qlearning.auto_gamma(course) == 1.0
    result, _ = qlearning.train(course)
    assert result.optimal and result.path_cost == pytest.approx(result.best_cost)


def test_the_fleet_planner_keeps_robots_off_the_walls_where_there_is_room(tmp_path: Path) -> None:
    """``fleet solve`` on a floor plan's course with clearance: the paths (valid, checked by the
    validator that shares no code with the planner) cost less, clearance included, than the same
    robots planned for moves alone, and each robot alone in the room takes the cheapest route there
    is; the sum of costs is still in moves. Without clearance the plan is the plain one."""
    sys.path.insert(0, str(Path(__file__).parent))
    from mapf_check import check

    from gridcourier.fleet.distance import path_cost
    from gridcourier.fleet.instance import Instance, read_map
    from gridcourier.fleet.solve import solve

    rows, cols = 20, 36
    block = {(r, c) for r in range(7, 13) for c in range(12, 24)}
    room = Course(rows=rows, cols=cols, source=(0, 0), destination=(rows - 1, cols - 1),
                  obstacles=frozenset(block))
    robots = [((0, 0), (0, 35)), ((19, 0), (19, 35)), ((0, 35), (19, 0)), ((19, 35), (0, 0)),
              ((10, 0), (10, 35))]
    free = {(r, c) for r in range(rows) for c in range(cols)} - set(block)

    def planned(clearance_m: float | None, name: str) -> tuple[dict[str, object], object]:
        path = tmp_path / f"{name}.json"
        path.write_text(json.dumps(framed(room, clearance_m).to_dict()))
        graph = read_map(path)
        instance = Instance.build(graph, [(str(i), s, g) for i, (s, g) in enumerate(robots)])
        doc = solve(instance, time_limit=2.0, seed=1).to_dict()
        assert doc["solved"] and check(free, robots, doc) == []
        return doc, graph

    kept, graph = planned(0.5, "clearance")
    plain, _ = planned(None, "plain")
    assert "path_cost" not in plain and plain["sum_of_costs"] == plain["lower_bound"]
    extra = graph.extra  # type: ignore[attr-defined]
    assert extra is not None

    def cost(doc: dict[str, object]) -> float:
        paths = doc["paths"]
        assert isinstance(paths, list)
        return sum(path_cost([graph.index[tuple(c)] for c in p], extra) for p in paths) / 64  # type: ignore[attr-defined]

    assert kept["path_cost"] == pytest.approx(cost(kept), abs=1e-3)
    assert cost(kept) < cost(plain) - 5  # the walls kept off, where the plain plan hugged them
    assert kept["sum_of_costs"] >= kept["lower_bound"] == plain["lower_bound"]
    assert kept["path_cost"] >= kept["cost_bound"]  # type: ignore[operator]
    # a robot alone takes the cheapest route the learners' oracle knows
    lone = framed(room, 0.5).with_changes(source=(0, 0), destination=(0, 35))
    instance = Instance.build(graph, [("0", (0, 0), (0, 35))])  # type: ignore[arg-type]
    alone = solve(instance, time_limit=5.0, seed=1).to_dict()
    best = cheapest_cost(lone)  # (the planner's costs are in 64ths of a move: 35 moves, 1/128 each)
    assert alone["path_cost"] == pytest.approx(best, abs=0.3)
    assert route_cost(lone, [tuple(c) for c in alone["paths"][0]]) == pytest.approx(best, abs=0.3)
