r"""The traffic schedule: an action dependency graph, kept as each cell's order of passage.

Every robot has its moves in order; every cell has the order in which robots will hold it, a
queue of visits (Hönig et al., *Persistent and Robust Execution of MAPF Schedules in
Warehouses*, RA-L 2019). A visit is the robot and the number of the move that enters the cell::

    cell (3, 4):  [a#0] [b#7] [a#12]       a holds it now (entered before its move 0),
                   head                    b will enter it with its move 7, then a again

A robot's next move is *released* (it may drive it) when its visit is at the head of the target
cell's queue: every robot before it in that cell has reported ``move_done`` on the way out. Only
the head of a queue can be released, and a released visit stays at the head until its robot has
left the cell, so:

- no two robots ever hold one cell (a robot holds its cell, and from ``move_start`` to
  ``move_done`` both cells of its move: only the head is in a cell, or entering it);
- a released move never waits for anyone: its target is its robot's alone. Releases are never
  revoked, and the ends of the released segments are always distinct cells;
- nothing deadlocks, whatever the delays, when visits are queued in the order of one plan's time
  steps and no step moves robots in a cycle: each wait is for a move of an earlier step or of the
  same step further along a chain that ends at a cell left for good (:func:`acyclic` checks it).

Replanning (a robot that stopped for good, one that came back) drops every move not yet released
(:meth:`Schedule.cut`) and plans again from the ends of the released segments.

The schedule is pure and synchronous; it is a value the coordinator persists (:meth:`to_dict`) and
the console draws. Cells are graph vertices here.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from gridcourier.errors import FleetError

#: A visit: the robot, and the number of the move that enters the cell (the robot's ``done``
#: count minus one for the cell it stands on when it joins).
Visit = tuple[int, int]


@dataclass
class Move:
    """One planned move of one robot."""

    seq: int
    """The robot's move number (its ``move`` on the wire), counted from when it joined."""
    src: int
    dst: int
    step: int
    """The plan's time step the move ends at: visits are queued in this order."""


class Violation(FleetError):
    """A robot reported a move it was not released, or one out of order."""


class Schedule:
    """Every robot's planned moves and every cell's queue of visits; what is released, what is done."""

    def __init__(self, size: int) -> None:
        self.size = size
        self.queues: list[deque[Visit]] = [deque() for _ in range(size)]
        self.at: dict[int, int] = {}
        """robot -> the cell it stands on (its last ``move_done``)"""
        self.done: dict[int, int] = {}
        """robot -> moves done (the next move's number)"""
        self.released: dict[int, int] = {}
        """robot -> moves released (numbers below it may be driven)"""
        self.pending: dict[int, deque[Move]] = {}
        """robot -> its moves not yet done, released ones first"""
        self.moving: dict[int, int] = {}
        """robot -> the number of the move it reported starting and not yet finishing"""

    # -- robots

    def join(self, robot: int, cell: int, done: int = 0) -> None:
        """Put ``robot`` on ``cell`` (which nobody holds or is released into), ``done`` moves counted."""
        if robot in self.at:
            raise FleetError(f"robot {robot} is on the schedule already")
        if self.queues[cell]:
            raise FleetError(f"cell {cell} is held or promised to robot {self.queues[cell][0][0]}")
        self.at[robot] = cell
        self.done[robot] = self.released[robot] = done
        self.pending[robot] = deque()
        self.queues[cell].append((robot, done - 1))

    def leave(self, robot: int) -> None:
        """Take ``robot`` off the schedule with every visit of it, released ones too: a robot
        that has given up its release (it came back from a stop and reported itself idle)."""
        self.released[robot] = self.done[robot]
        self._drop_unreleased([robot])
        self.queues[self.at[robot]].remove((robot, self.done[robot] - 1))
        for table in (self.at, self.done, self.released, self.pending):
            del table[robot]
        self.moving.pop(robot, None)

    @property
    def robots(self) -> list[int]:
        return list(self.at)

    def end(self, robot: int) -> int:
        """Where ``robot`` will be after its last planned move."""
        pending = self.pending[robot]
        return pending[-1].dst if pending else self.at[robot]

    def released_end(self, robot: int) -> int:
        """Where ``robot`` will be after its last released move: where it stops if nothing more comes."""
        k = self.released[robot] - self.done[robot]
        return self.pending[robot][k - 1].dst if k else self.at[robot]

    def holds(self, robot: int) -> list[int]:
        """The cells ``robot`` holds now or is released into (an obstacle if it stops for good)."""
        k = self.released[robot] - self.done[robot]
        return [self.at[robot], *(m.dst for m in list(self.pending[robot])[:k])]

    # -- planning

    def append(self, robot: int, dst: int, step: int) -> Move:
        """Plan ``robot``'s next move, to ``dst``, ending at time ``step`` (never earlier than
        any move already queued into ``dst``)."""
        pending = self.pending[robot]
        move = Move(self.done[robot] + len(pending), self.end(robot), dst, step)
        pending.append(move)
        self.queues[dst].append((robot, move.seq))
        return move

    def cut(self, robots: Iterable[int] | None = None) -> None:
        """Drop the moves not yet released (of ``robots``, else of all): the plan starts again
        from the ends of the released segments."""
        self._drop_unreleased(self.robots if robots is None else list(robots))

    def _drop_unreleased(self, robots: Sequence[int]) -> None:
        cells: set[int] = set()
        for robot in robots:
            keep = self.released[robot] - self.done[robot]
            pending = self.pending[robot]
            while len(pending) > keep:
                cells.add(pending.pop().dst)
        chosen = set(robots)
        for v in cells:
            self.queues[v] = deque(visit for visit in self.queues[v]
                                   if visit[0] not in chosen or visit[1] < self.released[visit[0]])

    # -- execution

    def release(self, robots: Iterable[int] | None = None) -> dict[int, list[Move]]:
        """Release every move whose target cell's earlier visitors have all left; robot -> the
        moves newly released, in order."""
        out: dict[int, list[Move]] = {}
        for robot in self.robots if robots is None else robots:
            pending = self.pending[robot]
            k = self.released[robot] - self.done[robot]
            fresh = []
            while k < len(pending):
                move = pending[k]
                if self.queues[move.dst][0] != (robot, move.seq):
                    break
                fresh.append(move)
                k += 1
            if fresh:
                self.released[robot] += len(fresh)
                out[robot] = fresh
        return out

    def next_move(self, robot: int) -> Move | None:
        """The move ``robot`` drives next, if it is released."""
        if self.released[robot] > self.done[robot]:
            return self.pending[robot][0]
        return None

    def start(self, robot: int, seq: int, src: int, dst: int) -> bool:
        """``robot`` reported starting move ``seq`` from ``src`` to ``dst``; False for a repeat.

        Violation for a move that was not released or not the next one.
        """
        if self.moving.get(robot) == seq or seq < self.done[robot]:
            return False
        move = self.next_move(robot)
        if move is None or move.seq != seq or (move.src, move.dst) != (src, dst):
            raise Violation(f"robot {robot} started move {seq} {src}->{dst}, which was not released")
        self.moving[robot] = seq
        return True

    def finish(self, robot: int, seq: int, cell: int) -> Move | None:
        """``robot`` reported finishing move ``seq`` at ``cell``: the cell it left is free for the
        next visitor. The move, or None for a repeat."""
        if seq < self.done[robot]:
            return None
        move = self.next_move(robot)
        if move is None or move.seq != seq or move.dst != cell:
            raise Violation(f"robot {robot} finished move {seq} at {cell}, which was not released")
        self.moving.pop(robot, None)
        self.pending[robot].popleft()
        left = self.queues[move.src].popleft()
        if left[0] != robot:  # the invariant, checked where a broken one would first show
            raise FleetError(f"robot {robot} left cell {move.src}, held by robot {left[0]}")
        self.at[robot] = move.dst
        self.done[robot] += 1
        return move

    def waiting_for(self, robot: int) -> int | None:
        """The robot that ``robot``'s next planned (unreleased) move waits for, if any."""
        k = self.released[robot] - self.done[robot]
        pending = self.pending[robot]
        if k >= len(pending):
            return None
        head = self.queues[pending[k].dst][0]
        return head[0] if head[0] != robot else None

    # -- persistence

    def to_dict(self) -> dict[str, Any]:
        """The schedule as JSON-ready data (:meth:`from_dict` reads it back).

        Flat lists of integers (the coordinator writes this after nearly every batch, and
        nested objects took five times as long to build and encode):
        ``robots``: per robot ``robot, at, done, released, moving (-1: none), n`` then ``n`` pairs
        ``dst, step`` (its moves not yet done); ``queues``: per cell with visits ``cell, n`` then
        ``n`` pairs ``robot, move``."""
        robots: list[int] = []
        for r in self.robots:
            pending = self.pending[r]
            robots += (r, self.at[r], self.done[r], self.released[r], self.moving.get(r, -1), len(pending))
            for m in pending:
                robots += (m.dst, m.step)
        queues: list[int] = []
        for v, q in enumerate(self.queues):
            if q:
                queues += (v, len(q))
                for visit in q:
                    queues += visit
        return {"size": self.size, "flat": 1, "robots": robots, "queues": queues}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], size: int) -> Schedule:
        """Read :meth:`to_dict`'s data back (or the nested objects of earlier releases), checked
        against a graph of ``size`` cells; FleetError names what does not add up."""
        try:
            if data["size"] != size:
                raise FleetError(f"the schedule is for {data['size']!r:.20} cells, the course has {size}")
            schedule = cls(size)
            if data.get("flat") == 1:
                schedule._read_flat(data["robots"], data["queues"])
            else:
                for key, robot in data["robots"].items():
                    moves = [(m[0], m[1]) for m in robot["moves"]]
                    schedule._put(int(key), robot["at"], robot["done"], robot["released"],
                                  robot.get("moving"), moves)
                for key, visits in data["queues"].items():
                    schedule._queue(int(key), [(r, s) for r, s in visits])
        except (KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
            raise FleetError(f"the schedule is malformed: {exc!r:.80}") from exc
        schedule.check()
        return schedule

    def _read_flat(self, robots: Sequence[Any], queues: Sequence[Any]) -> None:
        if not isinstance(robots, list) or not isinstance(queues, list):
            raise FleetError("the schedule's robots and queues must be lists")
        for (r, at, done, released, moving), moves in _blocks(robots, 5, 0, "moves"):
            self._put(_int(r, "robot"), at, done, released, None if moving == -1 else moving, moves)
        for (v,), visits in _blocks(queues, 1, 1, "visits"):
            self._queue(_int(v, "cell"), visits)

    def _put(self, r: int, at: Any, done: Any, released: Any, moving: Any,
             moves: list[tuple[Any, Any]]) -> None:
        """One robot read back: where it stands, its counts, its moves not done (dst, step)."""
        if r in self.at:
            raise FleetError(f"robot {r} is in the schedule twice")
        at, done, released = (_int(x, k) for x, k in ((at, "at"), (done, "done"), (released, "released")))
        self.at[r], self.done[r], self.released[r] = _cell(at, self.size), done, released
        cell, pending = at, deque[Move]()
        for seq, (dst, step) in enumerate(moves, start=done):
            pending.append(Move(seq, cell, _cell(_int(dst, "dst"), self.size), _int(step, "step")))
            cell = dst
        self.pending[r] = pending
        if not done <= released <= done + len(pending):
            raise FleetError(f"robot {r}: {released} released, {done} done, {len(pending)} planned")
        if moving is not None:
            self.moving[r] = _int(moving, "moving")

    def _queue(self, v: int, visits: list[tuple[Any, Any]]) -> None:
        """One cell's visits read back, in order."""
        self.queues[_cell(v, self.size)] = deque((_int(r, "robot"), _int(s, "move")) for r, s in visits)

    def check(self) -> None:
        """FleetError unless every planned move has exactly one visit, in its robot's order."""
        expected: dict[Visit, int] = {}
        for r in self.robots:
            expected[(r, self.done[r] - 1)] = self.at[r]
            for m in self.pending[r]:
                expected[(r, m.seq)] = m.dst
        seen: dict[Visit, int] = {}
        for v, queue in enumerate(self.queues):
            last: dict[int, int] = {}
            for robot, seq in queue:
                if (robot, seq) in seen or last.get(robot, -2) >= seq:
                    raise FleetError(f"robot {robot}'s visits of cell {v} are out of order")
                seen[(robot, seq)] = v
                last[robot] = seq
        if seen != expected:
            raise FleetError("the cells' queues do not match the robots' moves")


def _blocks(items: list[Any], head: int, least: int,
            what: str) -> Iterator[tuple[list[Any], list[tuple[Any, Any]]]]:
    """Split a flat list into blocks of ``head`` numbers, a count ``n`` (at least ``least``) and
    ``n`` pairs; FleetError where a block does not add up."""
    i = 0
    while i < len(items):
        fields = items[i:i + head]
        n = _int(items[i + head], what)
        pairs = items[i + head + 1:i + head + 1 + 2 * n]
        if n < least or len(fields) != head or len(pairs) != 2 * n:
            raise FleetError(f"{fields[:1]!r:.20}: {n} {what}, {len(pairs)} numbers for them")
        yield fields, list(zip(pairs[0::2], pairs[1::2], strict=True))
        i += head + 1 + 2 * n


def _int(value: Any, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or abs(value) >= 2**53:
        raise FleetError(f"schedule field {what} is not an integer: {value!r:.40}")
    return value


def _cell(value: int, size: int) -> int:
    if not 0 <= value < size:
        raise FleetError(f"schedule cell {value} is not one of the course's {size}")
    return value


def dependencies(schedule: Schedule) -> dict[Visit, set[Visit]]:
    """The action dependency graph of the planned moves: move (robot, seq) -> the moves that must
    be done before it may start (its robot's previous move; the move that takes the target's
    previous visitor out of it)."""
    graph: dict[Visit, set[Visit]] = {}
    for r in schedule.robots:
        for m in schedule.pending[r]:
            graph[(r, m.seq)] = {(r, m.seq - 1)} if m.seq > schedule.done[r] else set()
    for queue in schedule.queues:
        for (before, enter_before), (robot, seq) in zip(queue, list(queue)[1:], strict=False):
            graph[(robot, seq)].add((before, enter_before + 1))  # the move out after that visit
    return graph


def acyclic(schedule: Schedule) -> bool:
    """Whether every planned move can be done, whatever the delays: the dependency graph has no
    cycle (Kahn's algorithm) and no move waits for a visitor that is never planned to leave."""
    graph = dependencies(schedule)
    waits: dict[Visit, int] = {}
    users: dict[Visit, list[Visit]] = {}
    for move, deps in graph.items():
        waits[move] = 0
        for d in deps:
            if d[1] < schedule.done[d[0]]:
                continue  # done already
            if d not in graph:
                return False  # waits for a robot to leave a cell it is never planned to leave
            waits[move] += 1
            users.setdefault(d, []).append(move)
    ready = [move for move, n in waits.items() if n == 0]
    seen = 0
    while ready:
        move = ready.pop()
        seen += 1
        for user in users.get(move, ()):
            waits[user] -= 1
            if waits[user] == 0:
                ready.append(user)
    return seen == len(graph)
