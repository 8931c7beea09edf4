"""The planner's compiled search (numba) against its Python twin: the same least arrival for every
robot on the same table, paths that keep every rule, arrays that always say what the table says
(after every add, remove and group replan, kept or not), and a planner that still works without it."""

from __future__ import annotations

import itertools
import json
import os
import random
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from mapf_check import check, free_cells

from gridcourier.fleet import lns
from gridcourier.fleet.distance import tables
from gridcourier.fleet.instance import Graph, Instance, random_robots, read_map
from gridcourier.fleet.solve import solve

pytest.importorskip("numba")
from gridcourier.fleet import sipp_jit

ROOT = Path(__file__).resolve().parents[1]


def courses(count: int, seed: int) -> Iterator[tuple[Graph, Instance]]:
    """Random courses, 20-35% blocked, with as many robots as leave room to move."""
    rng = random.Random(seed)
    made = 0
    while made < count:
        rows, cols = rng.randint(3, 12), rng.randint(3, 12)
        free = [[rng.random() > rng.uniform(0.2, 0.35) for _ in range(cols)] for _ in range(rows)]
        graph = Graph.from_free(free)
        if graph.size < 6:
            continue
        instance = Instance.build(graph, random_robots(graph, rng.randint(2, max(2, graph.size // 3)), made))
        if instance.unreachable() is None:
            made += 1
            yield graph, instance


def table(size: int, agents: int, compiled: bool) -> lns.Table:
    saved = lns._compiled
    lns._compiled = sipp_jit if compiled else False
    try:
        return lns.Table(size, agents)
    finally:
        lns._compiled = saved


def assert_mirrors(t: lns.Table) -> None:
    """The compiled search's arrays hold exactly the table's paths: each cell's times sorted, who,
    and the held goals."""
    occupancy = t.occupancy
    assert occupancy is not None
    for v, times in enumerate(t.times):
        n = int(occupancy.count[v])
        assert n == len(times), v
        assert occupancy.times[v, :n].tolist() == sorted(times), v
        assert occupancy.robots[v, :n].tolist() == [times[k] for k in sorted(times)], v
        assert int(occupancy.hold[v]) == t.hold.get(v, -1), v


def keeps_the_rules(t: lns.Table, path: list[int], nbrs: list[list[int]]) -> bool:
    """Whether ``path`` keeps clear of everyone in ``t``: moves along edges or waits, no shared cell,
    no swap, no held goal, and nobody on its last cell after it arrives."""
    for k, (v, w) in enumerate(itertools.pairwise(path)):
        if w != v and w not in nbrs[v]:
            return False
        j = t.who(k, w)
        if t.who(k + 1, w) is not None or (w != v and j is not None and t.who(k + 1, v) == j):
            return False
    return t.who(0, path[0]) is None and t.last_visit(path[-1]) < len(path) - 1


def test_the_compiled_search_finds_what_the_python_one_finds() -> None:
    """Robots planned one after another on both, some taken out and put back, some given a path
    with long waits (a cell's times outgrow the arrays' first room): the same earliest arrival
    every time, or both none."""
    rng = random.Random(3)
    calls = found = widest = 0
    for graph, instance in courses(120, 3):
        dist = tables(graph, instance.goals)
        slow, fast = table(graph.size, instance.agents, False), table(graph.size, instance.agents, True)
        horizon = graph.size + 20
        order = rng.sample(range(instance.agents), instance.agents)
        for n, i in enumerate(order):
            limit = None if rng.random() < 0.7 else dist[i][instance.starts[i]] + rng.randint(0, 4)
            a = lns.plan_one(graph.nbrs, instance.starts[i], instance.goals[i], dist[i], slow, horizon, limit)
            b = lns.plan_one(graph.nbrs, instance.starts[i], instance.goals[i], dist[i], fast, horizon, limit)
            calls += 1
            assert (a is None) == (b is None), (instance.starts[i], instance.goals[i])
            if a is None or b is None:
                break
            found += 1
            assert len(a) == len(b)
            assert b[0] == instance.starts[i] and b[-1] == instance.goals[i]
            assert keeps_the_rules(fast, b, graph.nbrs)
            waits = [a[0]] * rng.randint(9, 30) + a  # the same cell many times over
            if rng.random() < 0.3 and keeps_the_rules(slow, waits, graph.nbrs):
                a = waits
            slow.add(i, a)
            fast.add(i, a)
            if n and rng.random() < 0.3:
                j = order[rng.randrange(n)]
                if fast.paths[j]:
                    back = fast.paths[j]
                    slow.remove(j)
                    fast.remove(j)
                    if rng.random() < 0.5:
                        slow.add(j, back)
                        fast.add(j, back)
            assert_mirrors(fast)
        assert fast.occupancy is not None
        widest = max(widest, fast.occupancy.times.shape[1])
    assert found > 300 and calls > found  # both outcomes were seen many times
    assert widest > 8  # some cell's times outgrew the arrays' first room


@pytest.mark.parametrize("rotations", [True, False])
def test_group_replans_keep_the_arrays_true_whether_kept_or_not(rotations: bool) -> None:
    """The large neighbourhood search with its compiled replans: the arrays mirror the table after
    every replan, the paths stay valid, and the sum of costs never rises."""
    rng = random.Random(8)
    for graph, instance in courses(25, 8):
        if instance.agents < 3:
            continue
        first = solve(instance, time_limit=2.0, rotations=rotations, refine=False)
        assert first.solved
        dist = tables(graph, instance.goals)
        paths = [[graph.index[c] for c in p] for p in first.paths]
        saved = lns._compiled
        lns._compiled = sipp_jit
        try:
            refiner = lns.Refiner(graph.nbrs, instance.goals, dist, paths, rotations=rotations, seed=1)
        finally:
            lns._compiled = saved
        cost = sum(len(p) - 1 for p in refiner.paths)
        for _ in range(30):
            refiner.k = rng.choice(refiner.sizes)
            group = rng.choice((refiner._random, refiner._delayed, refiner._junction, refiner._passed))()
            if len(group) < 2:
                continue
            gain = refiner._replan(group)
            now = sum(len(p) - 1 for p in refiner.paths)
            assert now == cost - gain and gain >= 0
            cost = now
            assert_mirrors(refiner.table)
        free = {graph.cells[v] for v in range(graph.size)}
        robots = list(zip([graph.cells[s] for s in instance.starts], [graph.cells[g] for g in instance.goals],
                          strict=True))
        doc = {"solved": True, "paths": [[list(graph.cells[v]) for v in p] for p in refiner.paths],
               "sum_of_costs": cost, "lower_bound": first.lower_bound,
               "makespan": max(len(p) - 1 for p in refiner.paths)}
        assert check(free, robots, doc, rotations=rotations) == []


def test_the_planner_works_without_the_compiled_search(tmp_path: Path) -> None:
    """``GRIDCOURIER_FLEET_JIT=0`` (as where numba is not installed): the search in Python, the same
    contract."""
    map_path = ROOT / "bench" / "mapf" / "maze-32-32-2.map"
    robots = random_robots(read_map(map_path), 30, 4)
    (tmp_path / "robots.json").write_text(json.dumps([{"id": r, "start": list(s), "goal": list(g)}
                                                      for r, s, g in robots]))
    out = tmp_path / "paths.json"
    code = ("import sys; from gridcourier.fleet import lns; from gridcourier.launch.main import main; "
            "rc = main(sys.argv[1:]); assert lns.compiled() is None; sys.exit(rc)")
    done = subprocess.run([sys.executable, "-c", code, "fleet", "solve", str(map_path), "--robots",
                           str(tmp_path / "robots.json"), "--time-limit", "1", "--out", str(out), "--json"],
                          capture_output=True, text=True, env={**os.environ, "GRIDCOURIER_FLEET_JIT": "0"},
                          timeout=60)
    assert done.returncode == 0, done.stderr
    doc = json.loads(out.read_text())
    free = free_cells(map_path.read_text())
    assert doc["solved"] and check(free, [(s, g) for _, s, g in robots], doc) == []
    assert doc["search"]["lns_iterations"] > 0
