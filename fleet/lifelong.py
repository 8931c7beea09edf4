"""Lifelong planning: tasks arrive while robots drive; one PIBT step at a time, turns included.

Each call to :meth:`Lifelong.plan_step` extends the plan by one time step for every robot at
once and queues the moves on the :class:`~gridcourier.fleet.schedule.Schedule`, which releases
them as the cells ahead clear. The step is PIBT's (priority inheritance with backtracking, the
engine of the League of Robot Runners' winning planners), with the swap for corridors and with
rotations forbidden, so that the schedule stays free of deadlocks.

Our robots turn in place, and a turn takes time: among cells as near the goal, a robot takes the
one it needs the least turning for (``quarter_turn_steps`` a quarter). The plan's steps do not
wait for turns: a schedule is executed by its order, not its clock, so a turning robot is a late
robot, and the one behind it waits for its ``move_done`` as it would for any other delay. (Plans
that stood still for each turn made PIBT change its mind mid-turn and loop in narrow aisles.)

Tasks are errands, a start then a goal. A robot that has planned its way to the end of one takes
the nearest waiting task; a task that arrives takes the nearest free robot. A free robot stays
where it finished, at the lowest priority, and PIBT pushes it aside when another needs the cell.
Time here is plan time: a robot that is late only makes the others wait for it.

A stop may wait (for a person's confirm, or some seconds; a task's ``waits``): when the plan
brings the robot there it *dwells*: it leaves the step-by-step planning, nobody is moved into its
cell (others wait for it there, as for a robot that is late), and the moves after the stop are
planned only once :meth:`Lifelong.lift` is called. A task whose goal waits is done when its dwell
is lifted.
"""

from __future__ import annotations

import random
from array import array
from collections import OrderedDict, deque
from collections.abc import Iterable
from dataclasses import dataclass, field

from gridcourier.errors import FleetError
from gridcourier.fleet.distance import UNREACHABLE, costs_to
from gridcourier.fleet.instance import Graph
from gridcourier.fleet.lacam import Pibt
from gridcourier.fleet.schedule import Move, Schedule

#: (row step, column step) -> heading code, as the wire has them: LEFT=0, UP=1, RIGHT=2, DOWN=3.
HEADING = {(0, -1): 0, (-1, 0): 1, (0, 1): 2, (1, 0): 3}


@dataclass
class Task:
    """An errand: drive to ``start``, then to ``goal`` (vertices)."""

    id: str
    start: int
    goal: int
    robot: int | None = None
    """who does it, once assigned"""
    stage: int = 0
    """0 on the way to the start, 1 on the way to the goal"""
    reached: int | None = None
    """the robot's move number that reaches the start (stage 1 from then on)"""
    finish: tuple[int, int] | None = None
    """(robot, move number): the task is done when that move is"""
    waits: tuple[str | float | None, str | float | None] = (None, None)
    """what the robot waits for at the start, at the goal: ``confirm``, seconds, or None"""
    held: bool = False
    """its goal reached in the plan, the confirm there not yet come"""


@dataclass(frozen=True)
class Dwell:
    """A robot held at a task's stop, after ``point`` moves, on ``cell``: until a person confirms,
    or for ``seconds``."""

    cell: int
    point: int
    task: str
    stage: int
    """0: the task's start, 1: its goal"""
    seconds: float | None = None
    """a timed stop's wait (the coordinator lifts it), None: until a person confirms"""


@dataclass
class RobotPlan:
    heading: int
    task: Task | None = None
    priority: float = 0.0
    finished: list[Task] = field(default_factory=list)
    """tasks planned to their end, for the caller to collect"""


def _seconds(wait: str | float | None) -> float | None:
    return None if wait == "confirm" or wait is None else float(wait)


class _Ranked(Pibt):
    """PIBT whose candidates are ranked by distance, then by the time the turn to face them takes."""

    def __init__(self, planner: Lifelong, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self.planner = planner
        self.headings: list[int] = []

    def rank(self, i: int, cands: list[int]) -> None:
        here, dist, turn = self.q_from[i], self.dist[i], self.planner.turn_steps
        h = self.headings[i]
        cands.sort(key=lambda v: (dist[v], 0 if v == here else turn(h, here, v)))


class Lifelong:
    """The planner a coordinator runs: robots, their headings and tasks, one step at a time."""

    def __init__(self, graph: Graph, schedule: Schedule, *, quarter_turn_steps: int = 1, seed: int = 0,
                 max_tables: int | None = None) -> None:
        if quarter_turn_steps < 0:
            raise FleetError(f"quarter_turn_steps must be 0 or more, got {quarter_turn_steps}")
        self.graph = graph
        self.schedule = schedule
        self.quarter_turn_steps = quarter_turn_steps
        self.rng = random.Random(seed)
        self.step = 0
        """the plan's time frontier: every robot's moves up to it are queued"""
        self.robots: dict[int, RobotPlan] = {}
        self.waiting: deque[Task] = deque()
        """tasks no robot has taken yet, oldest first"""
        self.blocked: set[int] = set()
        self.dwell: dict[int, Dwell] = {}
        """robots held at a stop (until a confirm, or for some seconds): not planned; nobody is
        moved into their cells"""
        self.failed_cells: set[int] = set()
        """what robots that stopped for good hold (``blocked`` is these and the dwells' cells)"""
        self._nbrs: list[list[int]] = graph.nbrs
        """the moves PIBT may make: none into a blocked cell"""
        self._far: set[int] = set()
        self._far_nbrs: list[list[int]] = graph.nbrs
        """what distances are measured around: the failed robots' cells only (a robot waiting at a
        stop is waited for, not planned around: recomputing every distance table each time one
        starts or ends a wait made a 200-robot plan step take half a second)"""
        self._tables: OrderedDict[int, array[int]] = OrderedDict()
        self._max_tables = max_tables or max(64, 30_000_000 // max(graph.size, 1))

    # -- robots and tasks

    def add_robot(self, robot: int, heading: int) -> None:
        """Plan for ``robot`` (already on the schedule), facing ``heading``."""
        if not 0 <= heading <= 3:
            raise FleetError(f"heading must be 0-3, got {heading}")
        self.robots[robot] = RobotPlan(heading=heading, priority=self.rng.random() / 2)
        self.take_task(robot)

    def remove_robot(self, robot: int) -> None:
        """Stop planning for ``robot``; its task, if it had one, goes back to the queue."""
        task = self.robots.pop(robot).task
        self.undwell(robot)
        if task is not None:
            task.robot, task.stage, task.reached = None, 0, None
            self.waiting.appendleft(task)

    def add_task(self, task: Task) -> None:
        """Queue ``task``; the nearest free robot takes it (else the next robot to free up)."""
        for cell, what in ((task.start, "start"), (task.goal, "goal")):
            if not 0 <= cell < self.graph.size:
                raise FleetError(f"task {task.id!r:.40} {what} is not a free cell of the map")
        free = [r for r, s in self.robots.items() if s.task is None and r not in self.dwell]
        if free:
            table = self.table(task.start)
            robot = min(free, key=lambda r: (table[self.schedule.end(r)], r))
            if table[self.schedule.end(robot)] < UNREACHABLE:
                self._assign(robot, task)
                return
        self.waiting.append(task)

    def block(self, cells: Iterable[int]) -> None:
        """Plan around ``cells`` from now on (what a robot that stopped for good holds)."""
        self.failed_cells |= set(cells)
        self._set_blocked()

    def unblock(self, cells: Iterable[int]) -> None:
        self.failed_cells -= set(cells)
        self._set_blocked()

    def _set_blocked(self) -> None:
        blocked = self.failed_cells | {d.cell for d in self.dwell.values()}
        if blocked == self.blocked:
            return
        self.blocked = blocked
        self._nbrs = [[w for w in ws if w not in blocked] for ws in self.graph.nbrs]
        if self.failed_cells != self._far:
            self._far = set(self.failed_cells)
            self._far_nbrs = [[w for w in ws if w not in self._far] for ws in self.graph.nbrs]
            self._tables.clear()

    def _assign(self, robot: int, task: Task) -> None:
        task.robot, task.stage = robot, 0
        self.robots[robot].task = task
        self._advance(robot)

    def take_task(self, robot: int) -> None:
        """Give a free ``robot`` the nearest waiting task it can reach, if there is one."""
        if not self.waiting:
            return
        here = self.schedule.end(robot)
        best, best_d = None, UNREACHABLE
        for task in self.waiting:
            d = self.table(task.start)[here]
            if d < best_d:
                best, best_d = task, d
        if best is not None:
            self.waiting.remove(best)
            self._assign(robot, best)

    def _advance(self, robot: int, move: Move | None = None) -> None:
        """Move ``robot``'s task on to its next stage where the plan reached its target."""
        state = self.robots[robot]
        task = state.task
        here = self.schedule.end(robot)
        sched = self.schedule
        seq = move.seq if move is not None else sched.done[robot] + len(sched.pending[robot]) - 1
        while task is not None and here == (task.start if task.stage == 0 else task.goal):
            if task.stage == 0:
                task.stage, task.reached = 1, seq
                if task.waits[0]:
                    self._hold(robot, Dwell(here, seq + 1, task.id, 0, _seconds(task.waits[0])))
                    return
                continue
            task.finish = (robot, seq)
            state.task = None
            state.finished.append(task)
            if task.waits[1]:
                task.held = True
                self._hold(robot, Dwell(here, seq + 1, task.id, 1, _seconds(task.waits[1])))
                return
            self.take_task(robot)
            task = state.task

    def _hold(self, robot: int, dwell: Dwell) -> None:
        self.dwell[robot] = dwell
        self._set_blocked()

    def lift(self, robot: int) -> Dwell:
        """``robot``'s stop is over (confirmed, or its time is up): plan it on (the task's next stage,
        or the next task; the caller marks a task whose goal this was no longer ``held``)."""
        dwell = self.dwell.pop(robot)
        self._set_blocked()
        if dwell.stage == 0:
            self._advance(robot)  # a task whose goal is its start is at its goal too
        elif self.robots[robot].task is None:
            self.take_task(robot)
        return dwell

    def undwell(self, robot: int) -> None:
        """Drop ``robot``'s dwell, confirmed or not (it failed, or its plan to the stop was cut)."""
        if self.dwell.pop(robot, None) is not None:
            self._set_blocked()

    def goal(self, robot: int) -> int:
        """Where ``robot`` heads now: its task's next stop, else (no task, or the stop cut off by
        robots that stopped for good) nowhere: where it stands."""
        state = self.robots[robot]
        task = state.task
        here = self.schedule.end(robot)
        if task is not None:
            target = task.start if task.stage == 0 else task.goal
            if self.table(target)[here] < UNREACHABLE:
                return target
        return here

    # -- the step

    def plan_step(self) -> dict[int, Move]:
        """Plan one more time step for every robot; robot -> the move queued (robots that wait
        have none)."""
        order_ids = sorted(r for r in self.robots if r not in self.dwell)
        if not order_ids:
            self.step += 1
            return {}
        sched = self.schedule
        q_from = [sched.end(r) for r in order_ids]
        goals = [self.goal(r) for r in order_ids]
        states = [self.robots[r] for r in order_ids]
        pibt = _Ranked(self, self._nbrs, [self.table(g) for g in goals], goals, rotations=False, rng=self.rng)
        pibt.headings = [s.heading for s in states]
        pibt.goals_hold = False
        order = sorted(range(len(order_ids)), key=lambda k: states[k].priority, reverse=True)
        q_to = pibt.step(q_from, order, strict=False) or list(q_from)
        self.step += 1
        moves: dict[int, Move] = {}
        for k, robot in enumerate(order_ids):
            if q_to[k] != q_from[k]:
                moves[robot] = sched.append(robot, q_to[k], self.step)
                states[k].heading = self.heading_of(q_from[k], q_to[k])
                self._advance(robot, moves[robot])
            state = states[k]
            at_goal = q_to[k] == goals[k]
            busy = state.task is not None and not at_goal
            state.priority = state.priority + 1 if busy else state.priority - int(state.priority)
        return moves

    def heading_of(self, u: int, v: int) -> int:
        (r0, c0), (r1, c1) = self.graph.cells[u], self.graph.cells[v]
        return HEADING[(r1 - r0, c1 - c0)]

    def turn_steps(self, heading: int, u: int, v: int) -> int:
        """Plan steps a robot facing ``heading`` at ``u`` turns before it can move to ``v``."""
        diff = (self.heading_of(u, v) - heading) % 4
        return (2 if diff == 2 else min(diff, 1)) * self.quarter_turn_steps

    # -- distances and parking

    def table(self, goal: int) -> array[int]:
        """Moves from every cell to ``goal`` around the blocked cells (cached, least recently used
        out); on a graph with clearance costs, what the cheapest way costs, in STEP units: robots
        are guided along the routes that keep their distance, and take the cheapest tasks.

        Kept as arrays of machine ints, not lists: the garbage collector walks every item of a
        list, and a thousand tables of a warehouse's cells made each full collection 40 ms, a
        pause in the middle of whichever batch of messages it fell on."""
        tables = self._tables
        found = tables.get(goal)
        if found is not None:
            tables.move_to_end(goal)
            return found
        dist = [UNREACHABLE] * self.graph.size
        extra = self.graph.extra
        if goal in self._far:
            pass
        elif extra is None:
            dist[goal] = 0
            queue = [goal]
            nbrs = self._far_nbrs
            for u in queue:
                du = dist[u] + 1
                for w in nbrs[u]:
                    if dist[w] == UNREACHABLE:
                        dist[w] = du
                        queue.append(w)
        else:  # a floor plan's clearance: what the cheapest way costs, in STEP units (Dijkstra),
            # counted from where a move into each cell begins (see costs_to)
            dist = costs_to(self._far_nbrs, extra, goal, ranked=True)
        table = tables[goal] = array("i", dist)
        if len(tables) > self._max_tables:
            tables.popitem(last=False)
        return table
