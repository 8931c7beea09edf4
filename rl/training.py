"""What the two learners share: progress reports, the stop rule, cancellation and the result."""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from gridcourier.grid import Cell, Course, Direction, cells_to_directions
from gridcourier.rl.bfs import shortest_length
from gridcourier.rl.clearance import cell_costs, cheapest_cost, route_cost


@dataclass(frozen=True)
class Progress:
    """One progress report, sent at every stop-rule check."""

    algo: str
    episode: int
    """Episodes finished so far (all parallel agents together)."""
    steps: int
    """Environment steps taken so far."""
    epsilon: float
    """Exploration rate now."""
    mean_return: float | None
    """Mean return of the episodes finished since the last report, None if none finished."""
    path_length: int | None
    """Length of the greedy path from the source, None while it does not arrive."""
    elapsed_s: float
    """Wall seconds since training began."""


ProgressCallback = Callable[[Progress], None]


@dataclass(frozen=True)
class CurvePoint:
    """A point of the learning curve."""

    steps: int
    episode: int
    mean_return: float | None
    path_length: int | None


@dataclass
class StopRule:
    """Stop once the greedy path arrives and its length holds over ``patience`` checks in a row.

    It never looks at the true shortest path: a learner cannot know it, and a DQN that keeps
    switching between equally short paths is done, so the length is what must settle, not the path.
    ``clock`` is the learner's own measure of value propagation (Q-learning: replay sweeps; each
    carries the destination's value one move back). With ``span_per_move`` set, the length must also
    have held for that many clock ticks per move of the path, so a path whose far end has not yet
    felt the destination's value is not taken as settled.
    """

    patience: int
    span_per_move: float = 0.0
    _last: tuple[int, float | None] | None = None
    _streak: int = 0
    _since: float = 0.0

    def update(self, path_length: int | None, clock: float = 0.0, cost: float | None = None) -> bool:
        """Record a check's greedy path length (and, on a course with clearance, its cost: a
        cheaper way of the same length is a change too); True when training should stop."""
        if path_length is None:
            self._last, self._streak = None, 0
            return False
        key = (path_length, None if cost is None else round(cost, 6))
        if key == self._last:
            self._streak += 1
        else:
            self._last, self._streak, self._since = key, 1, clock
        held = clock - self._since >= self.span_per_move * path_length
        return self._streak >= self.patience and held


class Cancel:
    """A thread-safe flag a caller sets to stop training early (the result is still returned)."""

    def __init__(self) -> None:
        self._event = threading.Event()

    def set(self) -> None:
        """Ask the learner to stop at its next check."""
        self._event.set()

    def is_set(self) -> bool:
        """Whether a stop was asked for."""
        return self._event.is_set()


@dataclass(frozen=True)
class TrainResult:
    """What a training run produced."""

    algo: str
    course: Course
    path: list[Cell] | None
    """Greedy path cells from source to destination, None if the policy does not arrive."""
    episodes: int
    steps: int
    seconds: float
    converged: bool
    """Whether the stop rule ended training (as opposed to the budget or a cancel)."""
    cancelled: bool
    bfs_length: int | None
    curve: list[CurvePoint] = field(default_factory=list)
    config: dict[str, Any] = field(default_factory=dict)
    path_cost: float | None = None
    """On a course with clearance (:mod:`rl.clearance`): what the learned path costs."""
    best_cost: float | None = None
    """On a course with clearance: the cheapest route's cost (Dijkstra, after training)."""

    @property
    def directions(self) -> list[Direction]:
        """The path as a direction array (empty if there is no path or source is destination)."""
        return cells_to_directions(self.path) if self.path else []

    @property
    def path_length(self) -> int | None:
        """Number of moves on the learned path, None without one."""
        return len(self.path) - 1 if self.path is not None else None

    @property
    def optimal(self) -> bool:
        """Whether the learned path is as short as the BFS optimum (checked after training); on a
        course with clearance, as cheap as the cheapest route (float32 values: to a millionth)."""
        if self.best_cost is not None:
            return self.path_cost is not None and self.path_cost <= self.best_cost * (1 + 1e-6) + 1e-9
        return self.path_length is not None and self.path_length == self.bfs_length

    def summary(self) -> dict[str, Any]:
        """A one-object summary for ``--json`` output."""
        return {
            "algo": self.algo,
            "episodes": self.episodes,
            "steps": self.steps,
            "seconds": round(self.seconds, 6),
            "path_length": self.path_length,
            "bfs_length": self.bfs_length,
            "optimal": self.optimal,
            "converged": self.converged,
            "cancelled": self.cancelled,
            **({} if self.best_cost is None else {
                "path_cost": None if self.path_cost is None else round(self.path_cost, 4),
                "best_cost": round(self.best_cost, 4)}),
        }


def finish(
    algo: str,
    course: Course,
    path: list[Cell] | None,
    *,
    episodes: int,
    steps: int,
    seconds: float,
    converged: bool,
    cancelled: bool,
    curve: list[CurvePoint],
    config: dict[str, Any],
) -> TrainResult:
    """Build the result, comparing against BFS (and the cheapest route, on a course with
    clearance) only now that training is over."""
    costs = cell_costs(course)
    return TrainResult(
        algo=algo,
        course=course,
        path=path,
        episodes=episodes,
        steps=steps,
        seconds=seconds,
        converged=converged,
        cancelled=cancelled,
        bfs_length=shortest_length(course),
        curve=curve,
        config=config,
        path_cost=None if costs is None or path is None else route_cost(course, path, costs),
        best_cost=None if costs is None else cheapest_cost(course, costs),
    )
