"""One entry point: plan every robot of an instance at once, and say how well it went.

The default is LaCAM for a first solution (complete: it finds one whenever one exists, and proves
there is none when its search runs dry), then large neighbourhood search on the sum of costs until
the time limit or the lower bound. ``optimal`` runs conflict-based search instead: the least sum
of costs, proven, or nothing.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from gridcourier.fleet.cbs import cbs
from gridcourier.fleet.distance import costs_to, path_cost, sum_of_costs, tables
from gridcourier.fleet.instance import STEP, Cell, Instance
from gridcourier.fleet.lacam import lacam
from gridcourier.fleet.lns import Refiner, prioritized


@dataclass
class Result:
    solved: bool
    paths: list[list[Cell]]
    """one per robot, in input order: a cell per time step from its start to its last arrival"""
    sum_of_costs: int
    makespan: int
    lower_bound: int
    seconds: float
    solver: str
    rotations: bool = True
    """planned with rotations allowed (else no cycle of moves anywhere)"""
    optimal: bool = False
    """the sum of costs is proven the least there is"""
    unsolvable: str | None = None
    """why no plan exists, when that is proven"""
    first: dict[str, Any] = field(default_factory=dict)
    """the first solution's sum of costs and time, and the search's counts"""
    path_cost: float | None = None
    """on a map with clearance costs: what the paths cost, in moves (each move 1 plus its
    clearance cost, each wait 1), the objective planned for; its least is ``cost_bound``"""
    cost_bound: float | None = None

    def to_dict(self) -> dict[str, Any]:
        doc: dict[str, Any] = {
            "solved": self.solved, "paths": [[list(c) for c in p] for p in self.paths],
            "sum_of_costs": self.sum_of_costs, "makespan": self.makespan,
            "lower_bound": self.lower_bound, "seconds": round(self.seconds, 4), "solver": self.solver,
            "optimal": self.optimal, "rotations": self.rotations}
        if self.unsolvable is not None:
            doc["unsolvable"] = self.unsolvable
        if self.path_cost is not None:
            doc["path_cost"], doc["cost_bound"] = self.path_cost, self.cost_bound
        doc["search"] = dict(self.first)
        return doc


def trim(path: Sequence[int], goal: int) -> list[int]:
    """``path`` up to the robot's last arrival at ``goal`` (it waits there afterwards)."""
    end = len(path)
    while end > 1 and path[end - 1] == goal and path[end - 2] == goal:
        end -= 1
    return list(path[:end])


def solve(instance: Instance, *, time_limit: float = 10.0, optimal: bool = False, rotations: bool = True,
          seed: int = 0, refine: bool = True, clock: Callable[[], float] = time.perf_counter) -> Result:
    """Plan ``instance`` within ``time_limit`` seconds (from the call, the distance tables included);
    ``refine=False`` stops at the first solution.

    On a map with clearance costs (a floor plan's course, :attr:`Graph.extra`) the fast planner
    lowers the paths' cost, clearance included, as the learners do: PIBT ranks by the cheapest
    cost to go and the large neighbourhood search replans for cost (``path_cost``); the sum of
    costs is still reported in moves. ``optimal`` (CBS) plans for moves alone."""
    began = clock()
    deadline = began + time_limit
    graph = instance.graph
    solver = "cbs" if optimal else "lacam+lns"
    info: dict[str, Any] = {}

    def result(paths: list[list[int]] | None, **more: Any) -> Result:
        cells = [[graph.cells[v] for v in p] for p in paths] if paths else []
        found = paths or []
        if costs is not None and graph.extra is not None and paths is not None:
            more["path_cost"] = round(sum(path_cost(p, graph.extra) for p in found) / STEP, 3)
            least = sum(c[s] for c, s in zip(costs, instance.starts, strict=True))
            more["cost_bound"] = round(least / STEP, 3)
        return Result(solved=paths is not None, paths=cells, sum_of_costs=sum_of_costs(found),
                      makespan=max((len(p) - 1 for p in found), default=0), lower_bound=bound,
                      seconds=clock() - began, solver=solver, rotations=rotations, first=info, **more)

    bound = 0
    costs: list[list[int]] | None = None
    reason = instance.unreachable()
    if reason is not None:
        return result(None, unsolvable=reason)
    dist = tables(graph, instance.goals)
    bound = sum(d[s] for d, s in zip(dist, instance.starts, strict=True))
    if optimal:
        found = cbs(graph.nbrs, instance.starts, instance.goals, dist, deadline=deadline,
                    rotations=rotations, clock=clock)
        info["nodes"] = found.nodes
        return result(found.paths, optimal=found.paths is not None)
    ranks: Sequence[Sequence[int]] = dist
    if graph.extra is not None:  # clearance: ranked and refined by cost (see the docstring)
        costs = [costs_to(graph.nbrs, graph.extra, g) for g in instance.goals]
        ranks = [costs_to(graph.nbrs, graph.extra, g, ranked=True) for g in instance.goals]
    outcome = lacam(graph.nbrs, instance.starts, instance.goals, ranks, deadline=deadline,
                    rotations=rotations, seed=seed, clock=clock)
    info["nodes"] = outcome.nodes
    if outcome.configs is None:
        if outcome.exhausted:
            return result(None, unsolvable="no plan exists: every configuration the robots can reach "
                                           "was searched")
        return result(None)
    paths = [trim([c[i] for c in outcome.configs], g) for i, g in enumerate(instance.goals)]
    info["first_sum_of_costs"] = sum_of_costs(paths)
    info["first_seconds"] = round(clock() - began, 4)
    if not refine or (costs is None and info["first_sum_of_costs"] == bound):
        return result(paths, optimal=info["first_sum_of_costs"] == bound)  # (at the lower bound: optimal)
    if costs is None:
        # prioritized planning's first success is often far cheaper than LaCAM's; a share of the time
        started = clock()
        share = started + (deadline - started) / 10
        others = prioritized(graph.nbrs, instance.starts, instance.goals, dist, rotations=rotations,
                             deadline=share, clock=clock)
        info["prioritized_seconds"] = round(clock() - started, 4)
        if others is not None:
            info["prioritized_sum_of_costs"] = sum_of_costs(others)
            if info["prioritized_sum_of_costs"] < info["first_sum_of_costs"]:
                paths = others
    refiner = Refiner(graph.nbrs, instance.goals, dist, paths, rotations=rotations, seed=seed,
                      extra=graph.extra, costs=costs)
    refiner.run(deadline, clock)
    info["lns_iterations"] = refiner.iterations
    info["lns_improvements"] = refiner.improvements
    paths = refiner.paths
    return result(paths, optimal=sum_of_costs(paths) == bound)
