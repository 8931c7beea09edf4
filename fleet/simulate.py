"""The fleet simulation in one process, no broker: the coordinator's core and kinematic robots.

The same tick as ``gridcourier fleet sim``, without the wire: each tick every robot acts on what
it was released (:class:`~gridcourier.fleet.kinematic.KinematicRobot`), the occupancy check reads
the events, the coordinator takes them in and releases more. Fast enough for the thousand seeded
runs of the execution benchmark; the MQTT simulator is checked against it.
"""

from __future__ import annotations

import json
import random
import time
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from gridcourier.errors import FleetError
from gridcourier.fleet.coordination import Coordination
from gridcourier.fleet.instance import Graph
from gridcourier.fleet.kinematic import Delays, Event, KinematicRobot, Occupancy
from gridcourier.fleet.lifelong import HEADING


@dataclass(frozen=True, kw_only=True)
class SimConfig:
    """One simulation run."""

    robots: int
    tasks: int | None = None
    """run until this many random tasks are done (else ``steps`` ticks with tasks without end)"""
    steps: int | None = None
    delays: Delays = field(default_factory=Delays)
    seed: int = 0
    quarter_turn_ticks: int = 1
    lookahead: int = 4
    failures: tuple[tuple[int, int, int | None], ...] = ()
    """(tick, robot number from 1, tick it comes back or None): robots that stop for good"""
    restart_at: tuple[int, ...] = ()
    """ticks at which the coordinator's state is written out and read back, as after a crash"""
    stall_ticks: int | None = None
    """end a run in which no task was done for this many ticks (default: 2,000 plus ten of the
    longest delay)"""
    confirm_p: float = 0.0
    """the share of task stops (starts and goals) at which the robot waits for a person's confirm"""
    confirm_ticks: int = 30
    """ticks the person takes to confirm, from when the robot stands there waiting"""

    def __post_init__(self) -> None:
        if (self.tasks is None) == (self.steps is None):
            raise FleetError("give exactly one of tasks and steps")
        if not 1 <= self.robots <= 10_000:
            raise FleetError(f"robots must be 1 to 10,000, got {self.robots}")
        if self.tasks is not None and not 0 <= self.tasks <= 1_000_000:
            raise FleetError(f"tasks must be 0 to 1,000,000, got {self.tasks}")
        if self.steps is not None and not 0 <= self.steps <= 10_000_000:
            raise FleetError(f"steps must be 0 to 10,000,000, got {self.steps}")
        if not 0.0 <= self.confirm_p <= 1.0 or not 0 <= self.confirm_ticks <= 1_000_000:
            raise FleetError("confirm_p must be 0 to 1 and confirm_ticks 0 to 1,000,000")


def heading_table(graph: Graph) -> dict[tuple[int, int], int]:
    """(u, v) -> the heading that moving from ``u`` to its neighbour ``v`` needs."""
    out = {}
    for u, ws in enumerate(graph.nbrs):
        r0, c0 = graph.cells[u]
        for w in ws:
            r1, c1 = graph.cells[w]
            out[(u, w)] = HEADING[(r1 - r0, c1 - c0)]
    return out


def largest_component(graph: Graph) -> list[int]:
    comp = graph.components()
    sizes: dict[int, int] = {}
    for c in comp:
        sizes[c] = sizes.get(c, 0) + 1
    if not sizes:
        raise FleetError("the map has no free cell")
    biggest = max(sizes, key=lambda c: (sizes[c], -c))
    return [v for v, c in enumerate(comp) if c == biggest]


def placements(graph: Graph, robots: int, rng: random.Random) -> tuple[list[int], list[int]]:
    """Distinct start cells for ``robots`` in the map's largest connected part, and that part."""
    cells = largest_component(graph)
    if robots > len(cells) // 2:
        raise FleetError(f"{robots} robots do not fit: the map's largest connected part has "
                         f"{len(cells)} free cells (at most half may hold robots)")
    return rng.sample(cells, robots), cells


class TaskFeed:
    """Random errands on the free cells, fed so that about half again as many wait as there are robots."""

    def __init__(self, cells: Sequence[int], robots: int, total: int | None, rng: random.Random) -> None:
        self.cells = cells
        self.keep_open = robots + max(1, robots // 2)
        self.total = total
        self.rng = rng
        self.fed = 0

    def more(self, open_tasks: int, blocked: Collection[int] = frozenset()) -> list[tuple[str, int, int]]:
        """New tasks to keep enough open, none on a ``blocked`` cell."""
        out: list[tuple[str, int, int]] = []
        while open_tasks + len(out) < self.keep_open and (self.total is None or self.fed < self.total):
            start, goal = self.rng.sample(self.cells, 2)
            if start in blocked or goal in blocked:
                continue
            self.fed += 1
            out.append((f"t{self.fed}", start, goal))
        return out


def simulate(graph: Graph, config: SimConfig, *, clock: Any = time.perf_counter) -> dict[str, Any]:
    """Run ``config`` on ``graph``; the same JSON-ready summary as ``fleet sim``."""
    rng = random.Random(config.seed)
    starts, cells = placements(graph, config.robots, rng)
    heading_of = heading_table(graph)
    core = Coordination(graph, quarter_turn_steps=config.quarter_turn_ticks, lookahead=config.lookahead,
                        seed=config.seed)
    occupancy = Occupancy()
    names = [f"robot-{k + 1}" for k in range(config.robots)]
    robots = {}
    for name, cell in zip(names, starts, strict=True):
        heading = rng.randrange(4)
        robots[name] = KinematicRobot(cell, heading, heading_of=heading_of,
                                      quarter_turn_ticks=config.quarter_turn_ticks)
        core.join(name, cell, heading)
        occupancy.place(name, cell)
    feed = TaskFeed(cells, config.robots, config.tasks, random.Random(config.seed + 1))
    delay_rng = random.Random(config.seed + 2)
    confirm_rng = random.Random(config.seed + 3)
    confirms = 0
    confirming: dict[str, int] = {}
    """robot -> ticks it has stood waiting for a confirm"""
    stall = config.stall_ticks or 2000 + 10 * config.delays.max_ticks
    began = clock()
    release_s: list[float] = []
    ticks = idle = deadlocks = 0
    done = 0
    watch = Watch(robots)
    while True:
        for tick, number, back in config.failures:
            name = names[number - 1]
            if tick == ticks:
                robots[name].halted = True
                core.fail(name)
            elif back == ticks:
                robot = robots[name]
                robot.halted = False
                robot.released.clear()
                robot.next_seq = 0
                core.join(name, robot.cell, robot.heading)
        if ticks in config.restart_at:
            core = Coordination.from_dict(json.loads(json.dumps(core.to_dict())), graph,
                                          quarter_turn_steps=config.quarter_turn_ticks, seed=config.seed)
        for task_id, start, goal in feed.more(core.open_tasks(), core.planner.blocked):
            waits = tuple("confirm" if confirm_rng.random() < config.confirm_p else None for _ in range(2))
            core.add_task(task_id, start, goal, (waits[0], waits[1]))
        confirmed, finished = _confirm(core, robots, confirming, config.confirm_ticks)
        confirms += confirmed
        done += finished
        done += len(core.settled())
        t0 = clock()
        for release in core.advance():
            robots[release.robot].release(release.first, release.cells)
        release_s.append(clock() - t0)
        if ticks:
            watch.tick(core)  # after the releases its moves led to, as the MQTT simulation counts
        if config.tasks is not None and done >= config.tasks:
            break
        if config.steps is not None and ticks >= config.steps:
            break
        if watch.deadlocked(core):
            deadlocks = 1
            break
        ticks += 1
        events: list[tuple[str, Event]] = []
        for name, robot in robots.items():
            events.extend((name, e) for e in robot.tick(config.delays, delay_rng))
        before = done
        for name, (kind, seq, a, b) in events:
            if kind == "move_start":
                occupancy.start(name, a, b)
                core.started(name, seq, a, b)
            else:
                occupancy.done(name, a)
                done += len(core.finished(name, seq, a))
        idle = 0 if done > before else idle + 1
        if idle >= stall:
            break
    seconds = clock() - began
    release_s.sort()
    return {"robots": config.robots, "tasks_done": done, "tasks": config.tasks, "ticks": ticks,
            "seconds": round(seconds, 3), "collisions": len(occupancy.collisions),
            "deadlocks": deadlocks, "stalled": idle >= stall,
            "max_wait_ticks": watch.longest, "confirms": confirms,
            "p99_release_ms": round(1000 * percentile(release_s, 0.99), 3),
            "first_collision": occupancy.collisions[0] if occupancy.collisions else None}


def _confirm(core: Coordination, robots: Mapping[str, KinematicRobot], confirming: dict[str, int],
             ticks: int) -> tuple[int, int]:
    """The people at the stops: each robot waiting there for ``ticks`` is confirmed; (confirms,
    tasks done)."""
    done = confirms = 0
    for robot, dwell in list(core.planner.dwell.items()):
        name = core.names[robot]
        if core.schedule.done[robot] != dwell.point or _busy(robots[name]):
            continue  # not there yet
        confirming[name] = confirming.get(name, 0) + 1
        if confirming[name] > ticks:
            del confirming[name]
            confirms += 1
            done += len(core.confirmed(name, dwell.point) or [])
    return confirms, done


def percentile(values: Sequence[float], q: float) -> float:
    """The ``q`` quantile of sorted ``values`` (nearest rank), 0 for none."""
    return values[int(q * (len(values) - 1))] if values else 0.0


class FleetView(Protocol):
    """What :class:`Watch` asks of the coordinator's side, in this process or another."""

    def moves_planned(self, name: str) -> bool:
        """Whether moves are planned for robot ``name`` that it has not reported done."""

    def out(self, name: str) -> bool:
        """Whether robot ``name`` has stopped for good (the others are planned around it)."""


class Watch:
    """What both simulations watch a tick at a time: how long robots wait for a release, and
    whether the run is deadlocked."""

    def __init__(self, robots: Mapping[str, KinematicRobot]) -> None:
        self.robots = robots
        self.waits = dict.fromkeys(robots, 0)
        self.longest = 0
        """the most ticks in a row any robot had planned moves and none released"""

    def tick(self, fleet: FleetView) -> None:
        """Count a tick's waits: a robot with nothing to do now while moves are planned for it."""
        for name, robot in self.robots.items():
            waiting = not _busy(robot) and fleet.moves_planned(name)
            self.waits[name] = self.waits[name] + 1 if waiting else 0
            self.longest = max(self.longest, self.waits[name])

    def deadlocked(self, fleet: FleetView) -> bool:
        """Nobody delayed, moving, turning or released anything, yet moves are planned for a robot
        still taking part: nothing can ever be released again (releases follow only from moves done)."""
        if any(_busy(robot) for robot in self.robots.values()):
            return False
        return any(fleet.moves_planned(name) and not fleet.out(name) for name in self.robots)


def _busy(robot: KinematicRobot) -> bool:
    return bool(robot.delay_left or robot.busy_left or robot.moving or robot.released)
