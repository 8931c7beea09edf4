"""The coordinator's core: robots by name, tasks, the lifelong planner and the schedule, no I/O.

The MQTT coordinator (``gridcourier fleet serve``) and the fleet simulator are thin shells around
one :class:`Coordination`: they feed it the robots' reports (:meth:`join`, :meth:`started`,
:meth:`finished`, :meth:`fail`) and tasks, call :meth:`advance`, and send the releases it returns.
It plans a few steps ahead of the median robot (``lookahead``): far enough that a robot on time
has its next move released as soon as its cell clears, near enough that robots do not queue for
cells behind visits planned for late robots. On random-32-32-20 with 100 robots the tasks done in
500 ticks hardly depend on it (medians of 8 seeds: 488, 453, 471, 489 and 486 for 1, 2, 3, 4 and 6
steps); replanning every unreleased move each tick did worse. Its state is one JSON-ready value
(:meth:`to_dict`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from gridcourier.errors import FleetError
from gridcourier.fleet.instance import Graph
from gridcourier.fleet.lifelong import Dwell, Lifelong, RobotPlan, Task
from gridcourier.fleet.schedule import Schedule, Violation
from gridcourier.protocol.fleet import MAX_WAIT_S

#: The most tasks waiting or under way at once.
MAX_TASKS = 100_000


@dataclass(frozen=True)
class Release:
    """Moves ``first``, ``first + 1``, ... of a robot may be driven, to these cells in turn."""

    robot: str
    first: int
    cells: list[int]
    wait: bool = False
    """the robot waits at the last cell for a person's confirm"""


class Coordination:
    """Everything the coordinator knows and decides, as a value."""

    def __init__(self, graph: Graph, *, quarter_turn_steps: int = 1, lookahead: int = 4,
                 seed: int = 0) -> None:
        if not 1 <= lookahead <= 1000:
            raise FleetError(f"lookahead must be 1 to 1000 steps, got {lookahead}")
        self.graph = graph
        self.lookahead = lookahead
        self.schedule = Schedule(graph.size)
        self.planner = Lifelong(graph, self.schedule, quarter_turn_steps=quarter_turn_steps, seed=seed)
        self.names: list[str] = []
        self.index: dict[str, int] = {}
        self.failed: set[int] = set()
        self.planned: dict[int, list[Task]] = {}
        """robot -> tasks it has planned to the end of, not yet driven there, in order"""
        self.tasks: dict[str, Task] = {}
        self.done_count = 0
        """tasks done since the coordinator first started"""
        self._announced: set[tuple[int, int]] = set()
        """(robot, point) of the dwells a release has told the robot of"""

    # -- robots

    def join(self, name: str, cell: int, heading: int, done: int = 0) -> None:
        """``name`` stands on ``cell`` facing ``heading`` and takes part from now on."""
        robot = self.index.get(name)
        if robot is None:
            robot = len(self.names)
            self.schedule.join(robot, cell, done)  # first: a refusal (a held cell) leaves nothing behind
            self.names.append(name)
            self.index[name] = robot
        elif robot in self.failed:
            self._rejoin(robot, cell, done)
            self.planner.add_robot(robot, heading)
            return
        else:
            raise FleetError(f"robot {name!r:.40} has joined already")
        self.planned[robot] = []
        self.planner.add_robot(robot, heading)

    def fail(self, name: str) -> None:
        """``name`` stopped for good: it is an obstacle where it is and where it was released to,
        and the others are planned around it."""
        robot = self.index[name]
        if robot in self.failed:
            return
        self.failed.add(robot)
        self._replan(lambda: self._drop_robot(robot))

    def moves_planned(self, name: str) -> bool:
        """Whether moves are planned for ``name`` that it has not reported done."""
        return bool(self.schedule.pending[self.index[name]])

    def out(self, name: str) -> bool:
        """Whether ``name`` has stopped for good (the others are planned around it)."""
        return self.index[name] in self.failed

    def _drop_robot(self, robot: int) -> None:
        self.planner.remove_robot(robot)
        for t in reversed(self.planned[robot]):  # planned to its end, but it will not drive there
            t.robot, t.stage, t.reached, t.finish, t.held = None, 0, None, None, False
            self.planner.waiting.appendleft(t)
        self.planned[robot] = []
        self.planner.block(self.schedule.holds(robot))

    def _rejoin(self, robot: int, cell: int, done: int) -> None:
        """A failed robot is back, on ``cell`` with ``done`` moves done, its release dropped."""
        holds = self.schedule.holds(robot)
        if cell not in holds:
            raise FleetError(f"robot {self.names[robot]!r:.40} came back on cell {cell}, not one it held")
        self.planner.unblock(holds)
        self._replan(lambda: self._reset(robot, cell, done))
        self.failed.discard(robot)

    def _reset(self, robot: int, cell: int, done: int) -> None:
        self.schedule.leave(robot)
        self.schedule.join(robot, cell, done)

    def _replan(self, change: Callable[[], None]) -> None:
        """Drop every move not yet released, make ``change``, and plan again from the ends of
        the released segments."""
        self.schedule.cut()
        self._rewind()
        change()

    def _rewind(self) -> None:
        """After a cut: the tasks whose planned end was cut go back to their robots or the queue."""
        sched, planner = self.schedule, self.planner
        for robot in list(planner.robots):
            last = sched.done[robot] + len(sched.pending[robot]) - 1
            state = planner.robots[robot]
            planned = self.planned.get(robot, [])
            keep = [t for t in planned if t.finish is not None and t.finish[1] <= last]
            undone = [t for t in planned if t not in keep]
            current = state.task
            back = [*undone, *([current] if current is not None else [])]
            self.planned[robot] = keep
            state.task = None
            pending = sched.pending[robot]
            if pending:
                state.heading = planner.heading_of(pending[-1].src, pending[-1].dst)
            for k, t in enumerate(back):
                t.finish = None
                if k == 0:
                    t.robot = robot
                    t.stage = 1 if t.reached is not None and t.reached <= last else 0
                    state.task = t
                else:
                    t.robot, t.stage, t.reached = None, 0, None
                    planner.waiting.appendleft(t)
            for t in back:  # their stops are planned again: a goal's wait with them
                t.held = False
            dwell = planner.dwell.get(robot)
            if dwell is not None and dwell.point > last + 1:  # the stop was planned past the cut
                planner.undwell(robot)
            if state.task is None and robot not in planner.dwell:
                planner.take_task(robot)

    # -- tasks

    def add_task(self, task_id: str, start: int, goal: int,
                 waits: tuple[str | float | None, str | float | None] = (None, None)) -> None:
        """Queue an errand; ``waits``: what the robot waits for at its start, at its goal
        (``confirm``, seconds, None)."""
        if task_id in self.tasks:
            raise FleetError(f"task {task_id!r:.40} exists already")
        if len(self.tasks) >= MAX_TASKS:
            raise FleetError(f"{MAX_TASKS} tasks are open already")
        task = Task(task_id, start, goal, waits=waits)
        self.tasks[task_id] = task
        self.planner.add_task(task)

    # -- the robots' reports

    def started(self, name: str, seq: int, src: int, dst: int) -> None:
        """``name`` reported ``move_start``; Violation for a move it was not released."""
        self.schedule.start(self._robot(name), seq, src, dst)

    def finished(self, name: str, seq: int, cell: int) -> list[str]:
        """``name`` reported ``move_done``; the tasks that this finished."""
        robot = self._robot(name)
        self.schedule.finish(robot, seq, cell)
        return self._settle(robot)

    def _settle(self, robot: int) -> list[str]:
        out = []
        planned = self.planned.get(robot, [])
        done = self.schedule.done[robot]
        while planned and planned[0].finish is not None and planned[0].finish[1] < done:
            if planned[0].held:  # its goal waits for a confirm
                break
            task = planned.pop(0)
            del self.tasks[task.id]
            self.done_count += 1
            out.append(task.id)
        return out

    def confirmed(self, name: str, point: int) -> list[str] | None:
        """``name``'s stop after ``point`` moves is over (a person confirmed it, or its time is up):
        it is planned on. The tasks this finished; None when the robot does not wait there (a stale
        or repeated confirm)."""
        robot = self._robot(name)
        dwell = self.planner.dwell.get(robot)
        if dwell is None or dwell.point != point or self.schedule.done[robot] != point:
            return None
        self.planner.lift(robot)
        if dwell.stage == 1 and dwell.task in self.tasks:
            self.tasks[dwell.task].held = False
        return self._settle(robot)

    def wait_of(self, name: str) -> str | None:
        """``confirm`` when ``name``'s released moves end at a stop that waits for a person."""
        robot = self._robot(name)
        dwell = self.planner.dwell.get(robot)
        if dwell is None or dwell.seconds is not None or dwell.point != self.schedule.released[robot]:
            return None
        return "confirm"

    def _robot(self, name: str) -> int:
        robot = self.index.get(name)
        if robot is None:
            raise Violation(f"robot {name!r:.40} has not joined")
        return robot

    # -- planning and releasing

    def advance(self) -> list[Release]:
        """Plan ahead as far as ``lookahead`` asks, and release what has cleared."""
        sched, planner = self.schedule, self.planner
        active = sorted(planner.robots)
        if active:
            progress = sorted(sched.pending[r][0].step - 1 if sched.pending[r] else planner.step
                              for r in active)
            target = progress[len(progress) // 2] + self.lookahead
            while planner.step < target:
                planner.plan_step()
                for robot in active:
                    self._collect(robot)
        out = []
        dwell = {r: d for r, d in planner.dwell.items() if d.seconds is None}  # the robot's to wait out
        self._announced &= {(r, d.point) for r, d in dwell.items()}
        for robot, moves in sched.release().items():
            wait = robot in dwell and dwell[robot].point == sched.released[robot]
            if wait:
                self._announced.add((robot, dwell[robot].point))
            out.append(Release(self.names[robot], moves[0].seq, [m.dst for m in moves], wait))
        for robot, d in dwell.items():  # a stop reached with no move to release: tell it all the same
            if d.point == sched.released[robot] and (robot, d.point) not in self._announced:
                self._announced.add((robot, d.point))
                out.append(Release(self.names[robot], d.point, [], True))
        return out

    def _collect(self, robot: int) -> None:
        """Move the tasks the planner finished for ``robot`` onto its planned list."""
        finished = self.planner.robots[robot].finished
        if finished:
            self.planned[robot].extend(finished)
            finished.clear()

    def settled(self) -> list[str]:
        """Tasks finished by plans of no moves (a robot that was there already)."""
        out = []
        for robot in self.planner.robots:
            self._collect(robot)
            out.extend(self._settle(robot))
        return out

    # -- what the console and the checks read

    def open_tasks(self) -> int:
        """Tasks waiting or under way."""
        return len(self.tasks)

    def robot_view(self, name: str) -> dict[str, Any]:
        """One robot as the console shows it: cell, released segment, planned horizon, whom it waits for."""
        robot = self.index[name]
        sched = self.schedule
        k = sched.released[robot] - sched.done[robot]
        pending = list(sched.pending[robot])
        waits = sched.waiting_for(robot)
        task = self.planner.robots[robot].task if robot in self.planner.robots else None
        return {"cell": self.graph.cells[sched.at[robot]], "failed": robot in self.failed,
                "released": [self.graph.cells[m.dst] for m in pending[:k]],
                "horizon": [self.graph.cells[m.dst] for m in pending[k:]],
                "waits_for": self.names[waits] if waits is not None else None,
                "task": task.id if task is not None else None,
                "confirm": self.wait_of(name) is not None}

    def to_dict(self) -> dict[str, Any]:
        """Everything, JSON-ready, for the coordinator's crash-safe state file."""
        planner = self.planner
        open_tasks = {t.id: t for t in self.tasks.values()}
        return {
            "version": 1, "names": self.names, "failed": sorted(self.failed), "step": planner.step,
            "lookahead": self.lookahead, "blocked": sorted(planner.failed_cells),
            "dwell": {str(r): [d.cell, d.point, d.task, d.stage, d.seconds]
                      for r, d in planner.dwell.items()},
            "schedule": self.schedule.to_dict(),
            "robots": {str(r): {"heading": s.heading, "priority": s.priority,
                                "task": s.task.id if s.task else None} for r, s in planner.robots.items()},
            "planned": {str(r): [t.id for t in ts] for r, ts in self.planned.items()},
            "tasks": {i: {"start": t.start, "goal": t.goal, "robot": t.robot, "stage": t.stage,
                          "reached": t.reached, "finish": list(t.finish) if t.finish else None,
                          "waits": list(t.waits), "held": t.held}
                      for i, t in open_tasks.items()},
            "waiting": [t.id for t in planner.waiting], "done": self.done_count}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], graph: Graph, *, quarter_turn_steps: int = 1,
                  seed: int = 0) -> Coordination:
        """Read :meth:`to_dict`'s value back for ``graph``; FleetError says what does not fit."""
        try:
            if data.get("version") != 1:
                raise FleetError(f"coordinator state version {data.get('version')!r:.20} is not supported")
            core = cls(graph, quarter_turn_steps=quarter_turn_steps, lookahead=int(data["lookahead"]),
                       seed=seed + int(data["step"]))
            core.schedule = Schedule.from_dict(data["schedule"], graph.size)
            planner = core.planner
            planner.schedule = core.schedule
            planner.step = int(data["step"])
            core.names = [str(n) for n in data["names"]]
            core.index = {n: k for k, n in enumerate(core.names)}
            core.failed = {int(r) for r in data["failed"]}
            planner.block(int(v) for v in data["blocked"])
            for task_id, t in data["tasks"].items():
                task = Task(str(task_id), _vertex(t["start"], graph), _vertex(t["goal"], graph),
                            robot=t["robot"], stage=int(t["stage"]), reached=t["reached"],
                            finish=(int(t["finish"][0]), int(t["finish"][1])) if t["finish"] else None,
                            waits=(_wait(t["waits"][0]), _wait(t["waits"][1])) if "waits" in t
                            else (None, None),
                            held=t.get("held") is True)
                core.tasks[task.id] = task
            for key, r in data["robots"].items():
                robot = int(key)
                state = RobotPlan(heading=int(r["heading"]), priority=float(r["priority"]))
                state.task = core.tasks[r["task"]] if r["task"] is not None else None
                planner.robots[robot] = state
            core.planned = {int(k): [core.tasks[i] for i in ids] for k, ids in data["planned"].items()}
            planner.waiting.extend(core.tasks[i] for i in data["waiting"])
            core.done_count = int(data["done"])
            for key, (cell, point, task_id, stage, seconds) in data.get("dwell", {}).items():
                if int(key) not in planner.robots or str(task_id) not in core.tasks:
                    raise ValueError(f"a dwell of robot {key} for task {task_id!r:.40} not known")
                planner.dwell[int(key)] = Dwell(_vertex(cell, graph), int(point), str(task_id), int(stage),
                                                _wait_seconds(seconds) if seconds is not None else None)
            planner.block(())  # the dwells' cells are planned around
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise FleetError(f"coordinator state is malformed: {exc!r:.80}") from exc
        if set(core.schedule.robots) != set(range(len(core.names))):
            raise FleetError("coordinator state: the schedule's robots are not the named ones")
        return core


def _wait(value: Any) -> str | float | None:
    if value is None or value == "confirm":
        return None if value is None else "confirm"
    return _wait_seconds(value)


def _wait_seconds(value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value <= MAX_WAIT_S:
        raise FleetError(f"coordinator state: {value!r:.20} is not a stop's wait")
    return float(value)


def _vertex(value: Any, graph: Graph) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < graph.size:
        raise FleetError(f"coordinator state: {value!r:.20} is not a cell of the course")
    return value
